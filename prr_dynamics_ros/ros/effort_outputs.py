"""
The live node's measured-effort outputs: τ_ext, the tip wrench, the collision flag.

They are ``~/external_torque``, ``~/external_wrench`` and ``~/collision``.

Built from the node settings of :data:`..params.node.NODE_SETTINGS`
(``effort_kind``, ``external_method``, ``observer_gain``,
``collision_thresholds``, ``collision_filter``, ``collision_duration``,
``collision_hold``, ``wrench_damping``); the computation is
:class:`~..core.effort.external.ExternalTorqueStage` (the flag:
:class:`~..core.effort.collision.CollisionDetector`), run inside the live
pipeline.  Per sample with efforts, :meth:`EffortOutputs.publish` publishes
τ_ext (a JointState like the terms) and the tip wrench (WrenchStamped,
``frame_id`` = the tip link), and on every change of the collision flag a
std_msgs/Bool, with one WARN naming the joints and torques at its onset.
The recording gets each topic when it is first published.
"""

from __future__ import annotations

from typing import Any, Callable

from std_msgs.msg import Bool
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from .. import schema
from ..core.effort.collision import collision_thresholds, CollisionDetector
from ..core.effort.external import EFFORT_KINDS, EXTERNAL_METHODS, ExternalTorqueStage
from ..core.errors import ConfigError
from ..core.model import RobotModel
from ..params.values import at_least
from ..params.node import COLLISION_TIMING
from ..io.messages import OutputEncoder, WrenchEncoder
from .recording import Recording

_TYPES = {schema.JOINT_STATE_TYPE: JointState, schema.WRENCH_STAMPED_TYPE: WrenchStamped,
          schema.BOOL_TYPE: Bool}


def effort_stage(values: dict[str, Any], model: RobotModel) -> ExternalTorqueStage | None:
    """Return the external-torque stage the settings ask for (``None``: effort ignored)."""
    kind = values['effort_kind']
    if kind not in EFFORT_KINDS:
        raise ConfigError(f'effort_kind must be one of {", ".join(EFFORT_KINDS)}'
                          f', got {kind!r}')
    method = values['external_method']
    if method not in EXTERNAL_METHODS:
        raise ConfigError(f'external_method must be one of '
                          f'{", ".join(EXTERNAL_METHODS)}, got {method!r}')
    gain = at_least('observer_gain', values['observer_gain'], 0.0, strict=True)
    damping = at_least('wrench_damping', values['wrench_damping'], 0.0, strict=False)
    timing = {keyword: values[name] for name, keyword in COLLISION_TIMING.items()}
    try:
        thresholds = collision_thresholds(values['collision_thresholds'] or [],
                                          model.dof)
        CollisionDetector([], model.dof, **timing)   # checks the timing settings
    except (ValueError, TypeError) as error:
        raise ConfigError(str(error)) from None
    if kind == 'ignore':
        return None
    return ExternalTorqueStage(model, kind, method, gain, thresholds, damping, **timing)


class EffortOutputs:
    """Publishers (and recording) of the effort outputs of one node."""

    def __init__(self, node: Node, stage: ExternalTorqueStage, encoder: OutputEncoder,
                 depth: int, recording: Recording | None,
                 warn: Callable[[str], None]) -> None:
        self.stage = stage
        self.encoder = encoder
        self.wrenches = WrenchEncoder(stage.model.tip_link)
        self.recording = recording
        self.warn = warn
        self.node = node
        qos = QoSProfile(depth=depth)
        self._depth = depth
        names = [schema.EXTERNAL_TORQUE, schema.EXTERNAL_WRENCH]
        if stage.thresholds:
            names.append(schema.COLLISION)
        self.publishers = {name: node.create_publisher(_TYPES[msgtype], f'~/{name}', qos)
                           for name, msgtype in schema.effort_types(names)}
        self._types = dict(schema.effort_types(names))
        self._connections: dict[str, Any] = {}
        self._flag: bool | None = None
        #: Samples with τ_ext published, and collisions flagged.
        self.published = 0
        self.collisions = 0

    def _send(self, name: str, data: bytes, received: int) -> None:
        self.publishers[name].publish(data)
        if self.recording is not None:
            connection = self._connections.get(name)
            if connection is None:
                connection = self._connections[name] = self.recording.add_topic(
                    self.publishers[name].topic_name, self._types[name], self._depth)
            self.recording.write(connection, data, received)

    def publish(self, sec: int, nanosec: int, frame_id: str, sample: Any,
                received: int) -> None:
        """Publish τ_ext, the wrench and a collision change of one sample (``received`` ns)."""
        tau = sample.external
        self._send(schema.EXTERNAL_TORQUE,
                   self.encoder.encode_external(sec, nanosec, frame_id, sample.q, sample.qd,
                                                tau), received)
        self._send(schema.EXTERNAL_WRENCH,
                   self.wrenches.encode(sec, nanosec, self.stage.wrench),
                   received)
        self.published += 1
        stage = self.stage
        if stage.thresholds and stage.colliding is not self._flag:
            was, self._flag = self._flag, stage.colliding
            self._send(schema.COLLISION, serialize_message(Bool(data=stage.colliding)),
                       received)
            names = stage.model.joint_names
            if stage.colliding:
                self.collisions += 1
                filtered = stage.filtered
                self.warn('collision at ' + ', '.join(
                    f'{names[i]} (|τ_ext| {abs(filtered[i]):.3g} > {stage.thresholds[i]:.3g})'
                    for i in stage.over) + f' at stamp {sec}.{nanosec:09d} s')
            elif was:
                self.node.get_logger().info(f'collision cleared at stamp {sec}.{nanosec:09d} s')

    def summary(self) -> str:
        """Say what was published."""
        return f'external torque: {self.published} samples, {self.collisions} collisions'
