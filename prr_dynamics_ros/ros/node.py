"""
``inverse_dynamics_node``: JointState in; torque, its terms and B(q) out.

Subscribes to ``joint_states`` (relative, so it can be remapped), matches the
joints by name, estimates q̇ and q̈ with a causal estimator over the header stamps
(``estimator``: a Kalman filter by default, or backward differences;
doc/estimation.md), and publishes, with
the input's header, ``~/torque``, ``~/inertia``, ``~/coriolis``,
``~/gravity`` (``~/friction`` when friction is configured) as JointState and
``~/mass_matrix`` as Float64MultiArray (conventions: :mod:`..io.messages`).
With ``record_bag`` set it also writes its input and outputs to a bag
(:mod:`.recording`: flushed every second, stopped, not the node, by a write
failure).

Parameters: every robot parameter of ``config/prr.yaml`` (defaults from the
installed copy), the node settings in :data:`NODE_SETTINGS`, and the URDF
parameters of :data:`robot_source.URDF_PARAMETERS`: with ``robot_description``
or ``urdf_file`` set, the robot comes from that URDF instead of the PRR
parameters (:mod:`..params.robot`).
"""

from __future__ import annotations

import array
import dataclasses
import gc
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Sequence

import rclpy
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from .. import schema
from ..core import live
from ..core.errors import ConfigError
from ..core.dynamics.kernels import kernels_ready
from ..core.model import RobotModel
from ..io.bag_writer import RecordingError, STORAGES
from ..io.messages import DecodedJointState, JointStateDecoder, OutputEncoder
from ..params import robot as robot_source
from ..params.files import NODE_NAME
from ..params.node import EFFORT_SETTINGS, MAX_PAYLOAD_WINDOW, NODE_SETTINGS, RCLPY_PARAMETERS
from ..params.values import at_least, at_most
from . import (callbacks, description, diagnostics, feedforward, parameters, rclpy_adapter,
               shutdown, wrench_input)
from .recording import Recording
from .effort_outputs import effort_stage, EffortOutputs
from .payload_service import PayloadService

EXECUTORS = ('events', 'single_threaded')
#: Settings that a runtime change applies without rebuilding the pipeline (the others can
#: only change at start, or configure the estimators).
_NOT_PIPELINE = ('warn_throttle_period', 'tool_wrench_timeout', 'input_qos_depth',
                 'output_qos_depth', 'record_bag', 'record_storage', 'executor',
                 'payload_window')
#: Exit code for invalid parameters (as the other tools).
EXIT_INVALID = 2
#: s between two looks for kernels compiled off the executor thread.
COMPILE_POLL = 0.05


@dataclass(frozen=True)
class Built:
    """
    What a parameter set gives the node: its settings, and what changed.

    ``source``: the new robot (``None``: unchanged); ``pipeline``: new estimators
    (``None``: unchanged); ``pending``: the new robot with its compiled kernels,
    still to be compiled (``source`` then runs numpy kernels meanwhile).
    """

    settings: dict[str, Any]
    source: robot_source.RobotSource | None = None
    pipeline: live.LivePipeline | None = None
    pending: robot_source.RobotSource | None = None


def plain_value(value: Any) -> Any:
    """Parameter value as plain Python (lists instead of array.array or tuples)."""
    return list(value) if isinstance(value, (array.array, tuple)) else value


def parameter_values(node: Node, defaults: dict[str, Any], undeclared: dict[str, Any]
                     ) -> dict[str, Any]:
    """
    Every parameter of ``node`` and every override of an ``undeclared`` name, by name.

    Values are plain Python.  An empty list from the command line or a
    params file comes without a type (unset): it is an empty list for
    parameters whose default is a list.  The undeclared names are kept so
    that the validation reports them as unknown.
    """
    values = {}
    for name in node.list_parameters([], 0).names:
        value = plain_value(node.get_parameter(name).value)
        values[name] = [] if value is None and isinstance(defaults.get(name), list) else value
    for name, value in undeclared.items():
        values.setdefault(name, plain_value(value))
    return {name: value for name, value in values.items()
            if not name.startswith('qos_overrides.')}


def _depth(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f'{name} must be an integer >= 1, got {value!r}')
    return value


def _choice(name: str, value: Any, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ConfigError(f'{name} must be one of {", ".join(choices)}, got {value!r}')
    return value


def _positive(name: str, value: Any, allow_empty: bool = False) -> float | list[float]:
    """Check one number > 0 or a list of them (one per joint; checked against the robot later)."""
    if not isinstance(value, list):
        return at_least(name, value, 0.0, strict=True)
    if not value and not allow_empty:
        raise ConfigError(f'{name} must be a number > 0 or one per joint, got []')
    return [at_least(f'{name}[{i}]', v, 0.0, strict=True) for i, v in enumerate(value)]


def estimator_options(settings: dict[str, Any]) -> dict[str, Any]:
    """Return the keyword arguments of :class:`live.LivePipeline` for the estimator settings."""
    if settings['estimator'] != 'kalman':
        return {'estimator': settings['estimator']}
    options = {name: settings[name] for name in
               ('estimator', 'velocity_noise', 'stamp_jitter', 'snap_noise')}
    if settings['position_resolution']:
        options['position_resolution'] = settings['position_resolution']
    return options


def validate_settings(values: dict[str, Any]) -> dict[str, Any]:
    """Check the node settings; raise :class:`model.ConfigError` naming the bad one."""
    checked = {
        'input_qos_depth': _depth('input_qos_depth', values['input_qos_depth']),
        'output_qos_depth': _depth('output_qos_depth', values['output_qos_depth']),
        'max_gap': at_least('max_gap', values['max_gap'], 0.0, strict=True),
        'acceleration_cutoff': at_least('acceleration_cutoff',
                                        values['acceleration_cutoff'], 0.0, strict=False),
        'record_storage': _choice('record_storage', values['record_storage'], tuple(STORAGES)),
        'warn_throttle_period': at_least('warn_throttle_period',
                                         values['warn_throttle_period'], 0.0, strict=False),
        'executor': _choice('executor', values['executor'], EXECUTORS),
        'estimator': _choice('estimator', values['estimator'], live.LIVE_METHODS),
        'position_resolution': _positive('position_resolution', values['position_resolution'],
                                         allow_empty=True),
        'velocity_noise': _positive('velocity_noise', values['velocity_noise']),
        'stamp_jitter': at_least('stamp_jitter', values['stamp_jitter'], 0.0,
                                 strict=False),
        'snap_noise': _positive('snap_noise', values['snap_noise']),
        'tool_wrench_timeout': at_least('tool_wrench_timeout',
                                        values['tool_wrench_timeout'], 0.0, strict=True),
        'payload_window': at_most('payload_window', at_least(
            'payload_window', values['payload_window'], 0.0, strict=True), MAX_PAYLOAD_WINDOW),
    }
    if not isinstance(values['publish_coriolis_matrix'], bool):
        raise ConfigError(f'publish_coriolis_matrix must be true or false, got '
                          f'{values["publish_coriolis_matrix"]!r}')
    checked['publish_coriolis_matrix'] = values['publish_coriolis_matrix']
    if not isinstance(values['record_bag'], str):
        raise ConfigError(f'record_bag must be a path (string), got '
                          f'{values["record_bag"]!r}')
    checked['record_bag'] = values['record_bag']
    return checked


class InverseDynamicsNode(Node):
    """
    The live inverse-dynamics node, complete once constructed.

    The constructor declares and validates the parameters (raising
    :class:`model.ConfigError` or :class:`bag_writer.RecordingError`), then
    creates the publishers, the recording and, last, the subscription.
    ``arguments`` are the process's arguments as given to ``rclpy.init``
    (``None``: ``sys.argv``), for the public fallback of :mod:`.rclpy_adapter`.
    """

    def __init__(self, node_name: str = NODE_NAME,
                 arguments: Sequence[str] | None = None, **kwargs: Any) -> None:
        # Parameters are declared here, not from the overrides: rclpy cannot declare an
        # override without a type (an empty list, as in "fixed_joints: []").
        super().__init__(node_name, **kwargs)
        defaults = parameters.declared_defaults()
        for name, default in defaults.items():
            if not self.has_parameter(name):
                try:
                    self.declare_parameter(name, default, parameters.descriptor(name))
                except InvalidParameterValueException as error:
                    raise ConfigError(f'{name}: {error}') from None
        undeclared, self.overrides_path = rclpy_adapter.undeclared_overrides(
            self, sys.argv if arguments is None else arguments)
        values = parameter_values(self, defaults, undeclared)
        self.settings = validate_settings(values)
        #: The joint_states messages waiting (processed at once until main() defers them).
        self.backlog = callbacks.Backlog(self._take, self.settings['input_qos_depth'])
        self._effort_values = {name: values[name] for name in EFFORT_SETTINGS}
        self.description_source = description.check_source(values)
        self.started = False
        self._description_text = ''
        self._last_warning: dict[object, float] = {}
        self._restarts = 0
        self._generation = 0   # counts the runtime changes, so that a late compilation yields
        self._compiled: tuple[int, robot_source.RobotSource] | None = None
        self._compile_timer = None
        self.runtime = parameters.RuntimeParameters(self, values, defaults, self._build,
                                                    self._apply)
        if self.description_source == 'topic':
            self.description = description.DescriptionSubscriber(self, self._on_description)
            return
        self._start(robot_source.from_parameters(values,
                                                 ignored=(*NODE_SETTINGS, *RCLPY_PARAMETERS)))

    def _start(self, source: robot_source.RobotSource) -> None:
        """Build the model's pipeline, publishers, recording and, last, the subscription."""
        settings = self.settings
        self.source = source
        if source.chain is not None:
            self.get_logger().info(source.describe())
        self.model = model = source.model
        model.load_kernels()  # compiled (or loaded) now, not at the first sample
        self.pipeline = self._new_pipeline(model, settings)
        terms = schema.published_terms(model)
        self.encoder = OutputEncoder(model.joint_names, terms)
        self.decoder = JointStateDecoder()
        qos = QoSProfile(depth=settings['output_qos_depth'])
        self._output_publishers = [self.create_publisher(JointState, f'~/{term}', qos)
                                   for term in terms]
        self._output_publishers.append(
            self.create_publisher(Float64MultiArray, f'~/{schema.MASS_MATRIX}', qos))
        self.recording, self._input_connection, self._recordings = self._open_recording(
            [msgtype for _, msgtype in schema.output_types(terms)])
        self._coriolis = None
        if settings['publish_coriolis_matrix']:
            model.coriolis_values([0.0] * model.dof, [0.0] * model.dof)  # its kernel, now
            publisher = self.create_publisher(Float64MultiArray,
                                              f'~/{schema.CORIOLIS_MATRIX}', qos)
            connection = None if self.recording is None else self.recording.add_topic(
                publisher.topic_name, schema.MASS_MATRIX_TYPE, settings['output_qos_depth'])
            self._coriolis = (publisher, connection)
        stage = self.pipeline.external
        self.effort = None if stage is None else EffortOutputs(
            self, stage, self.encoder, settings['output_qos_depth'], self.recording,
            self.get_logger().warning)
        self.diagnostics = diagnostics.Diagnostics(self)
        self.feedforward = feedforward.Feedforward(self)
        self.payload_service = PayloadService(self, settings['payload_window'])
        self.wrench = wrench_input.WrenchInput(self)
        # Last, so that no input waits in the queue while the rest is set up.
        # Raw: the messages arrive as CDR bytes, decoded here (JointStateDecoder) and
        # recorded as they came.
        # Not guarded: push only appends (or calls _take, which handles its exceptions).
        self.subscription = super().create_subscription(
            JointState, schema.JOINT_STATES, self.backlog.push,
            QoSProfile(depth=settings['input_qos_depth']), raw=True)
        self.get_logger().info(
            f'inverse dynamics of {model.dof} joints {model.joint_names} '
            f'(estimator {settings["estimator"]}, '
            f'{"compiled" if model.compiled else "numpy"} kernels): '
            f'{self.subscription.topic_name} -> '
            f'{", ".join(p.topic_name for p in self._output_publishers)}'
            + (f', {self._coriolis[0].topic_name}' if self._coriolis else '')
            + (f'; with efforts ({stage.kind}, {stage.method}): '
               f'{", ".join(p.topic_name for p in self.effort.publishers.values())}'
               if stage else '')
            + (f'; recording to {self.recording.path}' if self.recording else ''))
        self.started = True

    def create_subscription(self, msg_type: Any, topic: str, callback: Any, qos_profile: Any,
                            **kwargs: Any) -> Any:
        """Create a subscription whose callback raises no unexpected exception (guarded)."""
        return super().create_subscription(
            msg_type, topic, callbacks.guarded(callback, topic, self._throttled), qos_profile,
            **kwargs)

    def create_timer(self, timer_period_sec: float, callback: Any, *args: Any,
                     **kwargs: Any) -> Any:
        """Create a timer whose callback raises no unexpected exception (guarded)."""
        return super().create_timer(
            timer_period_sec, callbacks.guarded(callback, 'timer', self._throttled), *args,
            **kwargs)

    def _on_description(self, text: str) -> None:
        """Build the robot of a robot_description from the topic (ConfigError if unusable)."""
        previous, self._description_text = self._description_text, text
        try:
            if not self.started:
                self._start(robot_source.from_parameters(
                    self._with_description(self.runtime.values),
                    ignored=(*NODE_SETTINGS, *RCLPY_PARAMETERS)))
                return
            built = self._build(self.runtime.values, True)
        except ConfigError:
            self._description_text = previous
            raise
        self._apply(parameters.Change(('robot_description (topic)',), self.runtime.values,
                                      built, True))

    def _with_description(self, values: dict[str, Any]) -> dict[str, Any]:
        """``values`` with the robot_description of the topic, when that is the source."""
        if self.description_source != 'topic':
            return values
        return {**values, 'robot_description': self._description_text}

    def _open_recording(self, output_types: list[str]
                        ) -> tuple[Recording | None, Any, list[Any]]:
        """Return the recording, the input's connection and the outputs' (None, [] if off)."""
        if not self.settings['record_bag']:
            return None, None, []
        try:
            recording = Recording(self, self.settings['record_bag'],
                                  self.settings['record_storage'])
            connection = recording.add_topic(self.resolve_topic_name(schema.JOINT_STATES),
                                             schema.JOINT_STATE_TYPE,
                                             self.settings['input_qos_depth'])
            recordings = [recording.add_topic(publisher.topic_name, msgtype,
                                              self.settings['output_qos_depth'])
                          for publisher, msgtype in zip(self._output_publishers, output_types)]
            recording.start()
        except RecordingError as error:
            raise RecordingError(f'record_bag: {error}') from None
        return recording, connection, recordings

    def _new_pipeline(self, model: RobotModel, settings: dict[str, Any]
                      ) -> live.LivePipeline:
        """
        Return the per-sample pipeline of ``model``: the estimator of ``settings``.

        With its external-torque stage when efforts are used (those settings are read at
        start, :data:`..params.node.EFFORT_SETTINGS`).  ConfigError for a bad setting.
        """
        try:
            return live.LivePipeline(model, settings['max_gap'],
                                     settings['acceleration_cutoff'],
                                     external=effort_stage(self._effort_values, model),
                                     **estimator_options(settings))
        except ValueError as error:  # a per-joint list of the wrong length
            raise ConfigError(str(error)) from None

    def _build(self, values: dict[str, Any], model_changed: bool) -> Built:
        """
        Check a whole parameter set; return its settings, its robot and its pipeline.

        The robot only if the model changed, the pipeline only if the estimator's
        settings did (both built here, so that a bad value is refused); ``None`` else.
        A robot of a new structure whose kernels are not compiled yet comes with
        numpy kernels, and as ``pending`` with the compiled ones, to be built off
        the executor thread (:meth:`_apply`).
        """
        settings = validate_settings(values)
        description.check_source(values)
        if not self.started:
            robot_source.payload(values)
            return Built(settings)
        source = pending = None
        if model_changed:
            source = robot_source.from_parameters(self._with_description(values),
                                                  ignored=(*NODE_SETTINGS, *RCLPY_PARAMETERS))
            model = source.model
            if model.joint_names != self.model.joint_names:
                raise ConfigError(f'the new robot has joints {model.joint_names}, the '
                                  f'running one {self.model.joint_names}: restart the '
                                  f'node to change joints')
            if schema.published_terms(model) != schema.published_terms(self.model):
                raise ConfigError(
                    'the change would add or remove the friction output topic: restart the '
                    'node with friction set (a tiny value keeps the topic) to change that')
            if not kernels_ready(model.chain):
                pending = source
                source = dataclasses.replace(source, model=RobotModel(
                    model.chain, model.tip_link, compiled=False))
        else:
            robot_source.payload(values)
        # Every setting but these few configures the pipeline (the estimator).
        estimator_changed = any(settings[name] != self.settings.get(name) for name in settings
                                if name not in _NOT_PIPELINE)
        pipeline = (self._new_pipeline(source.model if source else self.model, settings)
                    if estimator_changed else None)
        return Built(settings, source, pipeline, pending)

    def _apply(self, change: parameters.Change) -> None:
        """Install a validated parameter change (in the executor thread, between samples)."""
        built = change.built
        if not self.started:
            self.settings = built.settings
            return
        old = self.pipeline
        self._generation += 1
        if built.source is not None:
            self.source, self.model = built.source, built.source.model
        if built.pipeline is not None:
            pipeline = built.pipeline
            pipeline.dropped, pipeline.restarts = old.dropped, old.restarts
            pipeline.warming, pipeline.processed = old.warming, old.processed
            self.pipeline = pipeline
            if self.effort is not None:
                self.effort.stage = pipeline.external
        else:   # the estimators keep their state: the next sample uses the new model
            self._use_model(self.model)
        self.settings = built.settings
        self.payload_service.resize(built.settings['payload_window'])
        self.get_logger().info(
            f'parameters changed at runtime: {", ".join(change.names)}'
            + (f'; model rebuilt ({self.source_text()}, payload {self.payload_text()})'
               if built.source is not None else '')
            + ('; estimators restarted' if built.pipeline is not None else '')
            + ('; numpy kernels until the new structure is compiled'
               if built.pending is not None else ''))
        if built.pending is not None:
            self._compile(built.pending)

    def _use_model(self, model: RobotModel) -> None:
        """Hand ``model`` to the running pipeline and its effort stage (their state kept)."""
        self.pipeline.model = model
        if self.pipeline.external is not None:
            self.pipeline.external.model = model

    def _compile(self, pending: robot_source.RobotSource) -> None:
        """
        Compile the kernels of ``pending`` in a thread; install it when they are ready.

        The thread only compiles (and loads) the library; a timer of the node, in
        the executor thread, installs the model between two samples, unless a
        later change came first.
        """
        generation = self._generation

        def compile_kernels() -> None:
            try:
                pending.model.load_kernels()
            finally:
                self._compiled = (generation, pending)

        threading.Thread(target=compile_kernels, name='prr_dynamics_compile', daemon=True).start()
        if self._compile_timer is None:
            self._compile_timer = self.create_timer(COMPILE_POLL, self._install_compiled)

    def _install_compiled(self) -> None:
        """Timer callback: install a model whose kernels a thread has compiled."""
        ready, self._compiled = self._compiled, None
        if ready is None:
            return
        generation, source = ready
        if generation == self._generation:
            self.source, self.model = source, source.model
            self._use_model(source.model)
            self.get_logger().info(
                'compiled kernels of the new robot installed' if source.model.compiled
                else 'the new robot keeps the numpy kernels (compilation failed: see above)')
        self._compile_timer.cancel()
        self.destroy_timer(self._compile_timer)
        self._compile_timer = None

    def model_name(self) -> str:
        """Name of the robot (the URDF's, or ``PRR``)."""
        chain = self.source.chain
        return chain.robot_name if chain is not None else 'PRR'

    def source_text(self) -> str:
        """Where the robot comes from, in words."""
        if self.source.source is None:
            return 'the PRR parameters'
        return f'{self.source.source} ({self.source.location})'

    def payload_text(self) -> str:
        """Describe the payload on the tip link in words."""
        return robot_source.describe_payload(self.source.payload)

    def extra_diagnostics(self) -> dict[str, str]:
        """Figures of the optional inputs for the model status (feedforward)."""
        return {**self.feedforward.diagnostics(), **self.wrench.diagnostics()}

    def _take(self, data: bytes) -> None:
        """Process one joint_states message; drop it as an internal error if that raises."""
        if self.backlog.overflowed:
            self._overloaded(self.backlog.take_overflowed())
        try:
            self._on_joint_state(data)
        except callbacks.FATAL:
            raise
        except Exception as error:
            if not self.context.ok():   # publishing while rclpy shuts down
                raise
            reason = schema.Drop.INTERNAL_ERROR
            self.pipeline.dropped[reason] += 1
            self.pipeline.restart()   # the estimators may hold half of the sample
            self._throttled(('sample', *callbacks.where(error)),
                            f'dropped a joint_states message ({reason.reason}: unexpected '
                            f'{callbacks.describe(error)}); {self.pipeline.dropped[reason]} '
                            f'dropped for this reason; the node goes on')

    def _overloaded(self, count: int) -> None:
        """Count ``count`` messages dropped because the backlog was full."""
        reason = schema.Drop.OVERLOAD
        self.pipeline.dropped[reason] += count
        self._throttled(reason, f'dropped a joint_states message ({reason.reason}: the input '
                                f'comes faster than the node processes it, '
                                f'{self.backlog.capacity} messages wait); '
                                f'{self.pipeline.dropped[reason]} dropped for this reason')

    def _on_joint_state(self, data: bytes) -> None:
        started = time.monotonic_ns()
        recording = self.recording
        if recording is not None:
            received = self.get_clock().now().nanoseconds
            recording.write(self._input_connection, data, received)
        try:
            message = self.decoder.decode(data)
        except ValueError as error:
            reason = schema.Drop.UNDECODABLE
            self.pipeline.dropped[reason] += 1
            self._throttled(reason, f'dropped a joint_states message ({reason.reason}: {error}); '
                                    f'{self.pipeline.dropped[reason]} dropped for this reason')
            return
        stamp = message.sec * 1_000_000_000 + message.nanosec
        result = self.pipeline.process(stamp, message.name, message.position, message.velocity,
                                       message.effort, self.wrench.current())
        if result.__class__ is live.LiveSample:
            if result.wrench_torque is not None:
                self.wrench.publish(result, message.sec, message.nanosec, message.frame_id)
            outputs = self.encoder.encode(message.sec, message.nanosec, message.frame_id,
                                          result.q, result.qd, result.terms, result.mass_matrix)
            for publisher, output in zip(self._output_publishers, outputs):
                publisher.publish(output)
            if recording is not None:
                for connection, output in zip(self._recordings, outputs):
                    recording.write(connection, output, received)
            if self._coriolis is not None:
                self._publish_coriolis(result, recording, received if recording else 0)
            if result.external is not None:
                self.effort.publish(message.sec, message.nanosec, message.frame_id, result,
                                    received if recording is not None else 0)
                self.payload_service.record(stamp, result)
        elif result is not None:
            self._warn(result, message)
        if self.pipeline.restarts != self._restarts:
            self._restarts = self.pipeline.restarts
            self._throttled('restart', 'estimators restarted after a gap of more than '
                            f'{self.settings["max_gap"]:g} s between stamps (or a switch '
                            f'between measured and estimated velocities); '
                            f'{self._restarts} restarts so far', warning=False)
        self.diagnostics.record(started, stamp, time.monotonic_ns())

    def _publish_coriolis(self, result: live.LiveSample, recording: Recording | None,
                          received: int) -> None:
        """Publish (and record) C(q, q̇) of a sample on ``~/coriolis_matrix``."""
        publisher, connection = self._coriolis
        data = self.encoder.encode_matrix(self.model.coriolis_values(result.q, result.qd))
        publisher.publish(data)
        if recording is not None:
            recording.write(connection, data, received)

    def _warn(self, reason: schema.Drop, message: DecodedJointState) -> None:
        detail = ''
        if reason is schema.Drop.MISSING_JOINT:
            detail = f': {", ".join(self.pipeline.missing_joints(message.name))}'
        elif reason is schema.Drop.MISMATCHED_LENGTHS:
            detail = (f': {len(message.name)} names, {len(message.position)} positions, '
                      f'{len(message.velocity)} velocities, {len(message.effort)} efforts')
        elif reason is schema.Drop.NON_INCREASING_STAMP:
            detail = f': {message.sec}.{message.nanosec:09d} s'
        self._throttled(reason, f'dropped a joint_states message ({reason.reason}{detail}); '
                                f'{self.pipeline.dropped[reason]} dropped for this reason')

    def _throttled(self, key: object, text: str, warning: bool = True) -> None:
        now = time.monotonic()
        if now - self._last_warning.get(key, -math.inf) >= self.settings['warn_throttle_period']:
            self._last_warning[key] = now
            if warning:
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)

    def close(self) -> str:
        """Close the bag (index and metadata written); return a summary of the run."""
        if not self.started:
            return 'no robot_description received: nothing computed'
        summary = []
        # Received but not processed: the node stops (dropped as overload, so that the counts
        # add up to what arrived).
        self.pipeline.dropped[schema.Drop.OVERLOAD] += (self.backlog.take_overflowed()
                                                        + self.backlog.clear())
        if self.recording is not None:
            summary.append(self.recording.close())
        dropped = {k.reason: v for k, v in self.pipeline.dropped.items() if v}
        summary.append(
            f'{self.pipeline.processed} samples published, {self.pipeline.warming} '
            f'warming up, dropped: {dropped or "none"}, restarts: {self.pipeline.restarts}'
            + (f'; {self.effort.summary()}' if self.effort is not None else ''))
        return '; '.join(summary)


def main(args: Sequence[str] | None = None) -> int:
    """
    Run the node until SIGINT or SIGTERM (exit 0); exit 2 with one FATAL line on a bad parameter.

    On the signal the callback in progress completes, then the bag is closed,
    the node destroyed and rclpy shut down (:mod:`.shutdown`).  An error that
    stops the node (:data:`.callbacks.FATAL`), or a bag that cannot be
    closed, is one FATAL line and exit 1, after the same shutdown.  A
    recording stopped by a write failure while the node ran (its ERROR line
    said so then, :mod:`.recording`) ends the node with exit 1 too: its bag
    is not complete.
    """
    with shutdown.StopRequest() as stop:
        node = shutdown.start_node('inverse_dynamics_node', NODE_NAME, args,
                                   lambda: InverseDynamicsNode(arguments=args),
                                   (ConfigError, RecordingError))
        if node is None:
            return EXIT_INVALID
        executor, executor_path = rclpy_adapter.make_executor(node, node.settings['executor'])
        if rclpy_adapter.queues_events(executor):
            node.backlog.defer_to(executor.create_task)
        node.get_logger().info(f'rclpy: {node.overrides_path}; {executor_path}')
        # Everything built so far lives as long as the node: keep it out of the
        # garbage collector's full passes (15 ms each, a latency spike otherwise).
        gc.collect()
        gc.freeze()
        logger = rclpy.logging.get_logger(NODE_NAME)
        code = 0
        try:
            shutdown.spin(node, executor, stop)
        except callbacks.FATAL as error:   # the errors the callbacks do not survive
            logger.fatal(f'stopped: {callbacks.describe(error)}')
            code = 1
        finally:
            try:
                logger.info(node.close())
                if node.started and node.recording is not None and node.recording.failure:
                    code = 1
            except RecordingError as error:
                logger.fatal(str(error))
                code = 1
            finally:   # whatever closing raised
                executor.shutdown()
                node.destroy_node()
                rclpy.try_shutdown()
        return code


if __name__ == '__main__':
    sys.exit(main())
