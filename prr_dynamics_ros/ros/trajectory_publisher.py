"""
``trajectory_publisher``: the report's test trajectory, or a CSV's, as JointState messages.

The report's: q1 = A1 sin t, q2 = A2 cos 2t, q3 = A3 sin 3t with their exact
velocities; a CSV's (``csv_file``, :mod:`..io.trajectory_csv`, e.g. from
``excitation_trajectory``): its joints, q and q̇ at t interpolated between
its rows, from its first row to its last.  t [s] is the node-clock time
since the first message (so the first message is at t = 0), and each
message is stamped with the node clock.  A CSV's last row is published when
t reaches it, then the publisher exits 0.

Parameters: ``csv_file`` (default '': the report trajectory),
``amplitudes`` (A1 m, A2 rad, A3 rad; default [1, 1, 1]), ``rate`` (Hz,
default 1000), ``duration`` (s; > 0: publish for t in [0, duration] then
exit 0; 0 = until stopped, or a CSV's end), ``joint_names`` (the report
trajectory's; default from ``config/prr.yaml``; a CSV names its joints),
``frame_id`` (default ''), ``wait_for_subscribers`` (start only once that
many subscriptions are matched; default 0), and ``executor`` (as the node's).
"""

from __future__ import annotations

import sys
from typing import Any, Sequence

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from ..core.errors import ConfigError
from ..io.trajectory_csv import read_trajectory_csv, TrajectoryTable
from ..params.files import default_config_path, read_parameters
from ..params.values import at_least, numbers

from .. import schema
from . import rclpy_adapter, shutdown
from .node import EXECUTORS, EXIT_INVALID, plain_value
from ..core.robot.prr import AMPLITUDES, report_trajectory

NODE_NAME = 'trajectory_publisher'


class TrajectoryPublisher(Node):
    """Publish the report's or a CSV's trajectory at ``rate`` Hz; :attr:`done` once over."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        joint_names = read_parameters(default_config_path())['joint_names']
        flexible = ParameterDescriptor(dynamic_typing=True)
        defaults = {'amplitudes': list(AMPLITUDES), 'rate': 1000.0, 'duration': 0.0,
                    'joint_names': list(joint_names), 'frame_id': '',
                    'wait_for_subscribers': 0, 'qos_depth': 100, 'executor': 'events',
                    'csv_file': ''}
        for name, value in defaults.items():
            self.declare_parameter(name, value, flexible)
        values = {name: plain_value(self.get_parameter(name).value) for name in defaults}
        self.amplitudes = numbers('amplitudes', values['amplitudes'], 3).tolist()
        self.rate = at_least('rate', values['rate'], 0.0, strict=True)
        self.duration = at_least('duration', values['duration'], 0.0, strict=False)
        names = values['joint_names']
        if (not isinstance(names, list) or len(names) != 3
                or not all(isinstance(n, str) and n for n in names) or len(set(names)) != 3):
            raise ConfigError(f'joint_names must be 3 distinct non-empty strings, '
                              f'got {names!r}')
        self.joint_names = names
        self.table = self._table(values['csv_file'], names != list(joint_names))
        if self.table is not None:
            self.joint_names = list(self.table.names)
        self.frame_id = values['frame_id']
        if not isinstance(self.frame_id, str):
            raise ConfigError(f'frame_id must be a string, got {self.frame_id!r}')
        self.wait_for = values['wait_for_subscribers']
        if isinstance(self.wait_for, bool) or not isinstance(self.wait_for, int) \
                or self.wait_for < 0:
            raise ConfigError(f'wait_for_subscribers must be an integer >= 0, '
                              f'got {self.wait_for!r}')
        depth = values['qos_depth']
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
            raise ConfigError(f'qos_depth must be an integer >= 1, got {depth!r}')
        if values['executor'] not in EXECUTORS:
            raise ConfigError(f'executor must be one of {", ".join(EXECUTORS)}, '
                              f'got {values["executor"]!r}')
        self.executor_name = values['executor']
        self.publisher = self.create_publisher(JointState, schema.JOINT_STATES,
                                               QoSProfile(depth=depth))
        self.start_ns: int | None = None
        self.count = 0
        self.done = False
        self.timer = self.create_timer(1.0 / self.rate, self._tick)

    @staticmethod
    def _table(csv_file: Any, named: bool) -> TrajectoryTable | None:
        """Return the CSV trajectory of ``csv_file`` (None if ''); ConfigError if bad."""
        if not isinstance(csv_file, str):
            raise ConfigError(f'csv_file must be a path, got {csv_file!r}')
        if not csv_file:
            return None
        if named:
            raise ConfigError('joint_names is the report trajectory\'s: the CSV of csv_file '
                              'names its joints')
        return read_trajectory_csv(csv_file)

    def _describe(self) -> str:
        if self.table is None:
            return (f'q1 = {self.amplitudes[0]:g} sin t, q2 = {self.amplitudes[1]:g} cos 2t, '
                    f'q3 = {self.amplitudes[2]:g} sin 3t')
        return (f'{self.table.source} ({len(self.table.names)} joints, '
                f'{self.table.duration:g} s)')

    def _tick(self) -> None:
        if self.done:
            return
        now = self.get_clock().now()
        if self.start_ns is None:
            if self.publisher.get_subscription_count() < self.wait_for:
                return
            self.start_ns = -1  # the first message goes out at the next tick
            self.get_logger().info(
                f'publishing {self._describe()} on {self.publisher.topic_name} at '
                f'{self.rate:g} Hz' + (f' for {self.duration:g} s' if self.duration else ''))
            return
        if self.start_ns < 0:
            self.start_ns = now.nanoseconds
        t = (now.nanoseconds - self.start_ns) * 1e-9
        if self.duration and t > self.duration:
            self.done = True
            self.timer.cancel()
            return
        if self.table is None:
            q, qd, _ = report_trajectory(t, self.amplitudes)
        else:
            if t >= self.table.duration:  # its last row, then done
                t = self.table.duration
                self.done = True
                self.timer.cancel()
            q, qd = self.table.sample(t)
        message = JointState(name=self.joint_names, position=q.tolist(), velocity=qd.tolist())
        message.header.stamp = now.to_msg()
        message.header.frame_id = self.frame_id
        self.publisher.publish(message)
        self.count += 1


def main(args: Sequence[str] | None = None) -> int:
    """
    Publish until ``duration`` is over or SIGINT/SIGTERM (exit 0); exit 2 on an invalid parameter.

    Once ``duration`` is over it waits (up to 5 s) until the subscribers
    acknowledged every message; on a signal it stops at once (:mod:`.shutdown`).
    """
    with shutdown.StopRequest() as stop:
        node = shutdown.start_node(NODE_NAME, NODE_NAME, args, TrajectoryPublisher,
                                   (ConfigError,))
        if node is None:
            return EXIT_INVALID
        executor, executor_path = rclpy_adapter.make_executor(node, node.executor_name)
        node.get_logger().info(f'rclpy: {executor_path}')
        try:
            shutdown.spin(node, executor, stop, until=lambda: node.done)
            if node.done:  # delivered before exit: the last messages are not lost
                node.publisher.wait_for_all_acked(Duration(seconds=5))
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.logging.get_logger(NODE_NAME).info(f'published {node.count} messages')
            rclpy.try_shutdown()
        return 0


if __name__ == '__main__':
    sys.exit(main())
