"""
The node's health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray), once a second.

Three statuses (four when recording), named ``<node>: <task>`` with the
robot as ``hardware_id``, as diagnostic_updater names them:

* ``<node>: joint_states input``: the conventions of diagnostic_updater's
  FrequencyStatus and TimeStampStatus: events in the window and since
  start-up, the window's duration and the actual frequency (Hz), the input
  age (s since the last message arrived) and the latest timestamp delay (the
  node clock minus the last header stamp, s).  OK while messages arrive;
  WARN when none came for :data:`STALE_WARN` s (or none yet); ERROR after
  :data:`STALE_ERROR` s.
* ``<node>: outputs``: samples published (in the window and since start-up),
  drops per reason (:class:`schema.Drop`), the processing time of the
  JointState callback (p50, p99, max in the window, ms).  WARN when samples
  were dropped in the window, naming the reasons.
* ``<node>: model``: where the robot comes from, its joints, the payload,
  and the estimator (method, restarts, samples warming up).
* ``<node>: recording`` (with ``record_bag``): the bag, messages written,
  the last flush.  ERROR once a write failure stopped it
  (:mod:`.recording`).

The JointState callback only stores two numbers per message
(:meth:`Diagnostics.record`); the statistics are computed by the 1 Hz timer,
on the steady clock (it runs with sim time too).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile

from .. import schema

#: The topic, absolute as diagnostic_aggregator expects it.
DIAGNOSTICS_TOPIC = '/diagnostics'
#: Publishing period [s].
PERIOD = 1.0
#: Input age [s] after which the input is stale: WARN, then ERROR.
STALE_WARN = 0.5
STALE_ERROR = 5.0
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def _status(level: bytes, name: str, hardware_id: str, message: str,
            values: dict[str, Any]) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, hardware_id=hardware_id, message=message,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


class Diagnostics:
    """
    Collect the node's figures and publish them on ``/diagnostics`` every :data:`PERIOD`.

    ``node`` is the InverseDynamicsNode: its ``pipeline``, ``source``,
    ``settings`` and ``subscription`` are read at each publication, so a
    model swapped at runtime is reported from the next one.
    """

    def __init__(self, node: Any) -> None:
        self.node = node
        self.durations: list[int] = []
        self.received = 0
        self.last_received_ns = 0
        self.last_stamp_ns = 0
        self._started_ns = time.monotonic_ns()
        self._window_start_ns = self._started_ns
        self._window_received = 0
        self._window_processed = node.pipeline.processed
        self._window_dropped = sum(node.pipeline.dropped.values())
        self.publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                               QoSProfile(depth=10))
        self.timer = node.create_timer(PERIOD, self.publish,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))

    def record(self, received_ns: int, stamp_ns: int, done_ns: int) -> None:
        """Count one input message (monotonic receive and finish times, header stamp; ns)."""
        self.received += 1
        self.last_received_ns = received_ns
        self.last_stamp_ns = stamp_ns
        self.durations.append(done_ns - received_ns)

    def statuses(self) -> list[DiagnosticStatus]:
        """Compute the statuses over the window since the last call."""
        node, pipeline = self.node, self.node.pipeline
        now = time.monotonic_ns()
        window = max(now - self._window_start_ns, 1) * 1e-9
        received = self.received - self._window_received
        processed = pipeline.processed - self._window_processed
        dropped_total = sum(pipeline.dropped.values())
        dropped = dropped_total - self._window_dropped
        durations, self.durations = self.durations, []
        self._window_start_ns, self._window_received = now, self.received
        self._window_processed, self._window_dropped = pipeline.processed, dropped_total
        prefix = node.get_name()
        hardware = node.model_name()
        topic = node.subscription.topic_name

        age = (now - (self.last_received_ns or self._started_ns)) * 1e-9
        values = {'Events in window': received, 'Events since startup': self.received,
                  'Duration of window (s)': f'{window:.3f}',
                  'Actual frequency (Hz)': f'{received / window:.1f}',
                  'Input age (s)': f'{age:.3f}' if self.received else 'no message yet',
                  'Stale after (s)': f'{STALE_WARN:g} WARN, {STALE_ERROR:g} ERROR'}
        if self.received:
            delay = (node.get_clock().now().nanoseconds - self.last_stamp_ns) * 1e-9
            values['Latest timestamp delay (s)'] = f'{delay:.6f}'
        if not self.received:
            level = ERROR if age > STALE_ERROR else WARN
            message = (f'no message on {topic} yet: check that the robot driver publishes '
                       f'it (ros2 topic info {topic}) or remap joint_states')
        elif age > STALE_WARN:
            level = ERROR if age > STALE_ERROR else WARN
            message = (f'input stale: no message on {topic} for {age:.1f} s; is the publisher '
                       f'running?')
        else:
            level, message = OK, f'receiving {topic} at {received / window:.1f} Hz'
        inputs = _status(level, f'{prefix}: joint_states input', hardware, message, values)

        values = {'Published in window': processed, 'Published since startup':
                  pipeline.processed, 'Warming up since startup': pipeline.warming}
        values.update({f'Dropped: {reason.reason}': pipeline.dropped[reason]
                       for reason in schema.DROP_REASONS})
        if durations:
            ms = np.percentile(np.asarray(durations, dtype=float) * 1e-6, [50, 99, 100])
            values.update({'Processing time p50 (ms)': f'{ms[0]:.3f}',
                           'Processing time p99 (ms)': f'{ms[1]:.3f}',
                           'Processing time max (ms)': f'{ms[2]:.3f}'})
        if dropped:
            reasons = ', '.join(reason.reason for reason in schema.DROP_REASONS
                                if pipeline.dropped[reason])
            level, message = WARN, (f'{dropped} input samples dropped in the last '
                                    f'{window:.1f} s ({reasons}): see the node log for which')
        elif received and not processed:
            level, message = WARN, 'input arrives but nothing was published (warming up?)'
        else:
            level, message = OK, f'{processed} samples published in the last {window:.1f} s'
        outputs = _status(level, f'{prefix}: outputs', hardware, message, values)

        values = {'Source': node.source_text(), 'Joints': ', '.join(pipeline.joint_names),
                  'Payload': node.payload_text(),
                  'Estimator': getattr(pipeline, 'estimator', 'finite_difference'),
                  'Estimator restarts': pipeline.restarts,
                  'Max gap (s)': f'{node.settings["max_gap"]:g}',
                  'Acceleration cutoff (Hz)': f'{node.settings["acceleration_cutoff"]:g}'}
        values.update(node.extra_diagnostics())
        model = _status(OK, f'{prefix}: model', hardware,
                        f'{len(pipeline.joint_names)} joints from {node.source_text()}', values)
        if node.recording is None:
            return [inputs, outputs, model]
        healthy, message, values = node.recording.status()
        recording = _status(OK if healthy else ERROR, f'{prefix}: recording', hardware, message,
                            values)
        return [inputs, outputs, model, recording]

    def publish(self) -> None:
        """Publish the statuses (timer callback)."""
        message = DiagnosticArray(status=self.statuses())
        message.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(message)
