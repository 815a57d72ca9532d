"""
Known wrenches on the robot: ``~/tool_wrench`` in, included in τ, ``~/wrench_torque`` out.

A geometry_msgs/WrenchStamped on ``~/tool_wrench`` is the wrench the
environment applies to the robot (a force/torque sensor's reading of the
load, a known tool force), at the origin of the link its header's
``frame_id`` names (the tip link when empty) and in that link's frame.
While it applies, each sample's τ includes −Jᵀ·w (τ = τ_rnea − Jᵀ·w, as
Pinocchio's ``fext``), and that term is published on ``~/wrench_torque``
(sensor_msgs/JointState, ``effort``, with the input's header).  It is
applied before the effort stage: τ_ext on ``~/external_torque`` (and the
collision flag) is what the environment applies beyond the known wrench, and
``~/torque`` − measured effort stays τ_ext (``direct``).  A wrench
older than ``tool_wrench_timeout`` (s, by arrival on the steady clock) stops
being applied, with a warning.  A wrench with NaN/inf or an unknown frame is
refused with a warning; the previous one stays until it times out.
"""

from __future__ import annotations

import math
import time
from typing import Any

from geometry_msgs.msg import WrenchStamped
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from .. import schema
from ..core.dynamics.wrench import body_wrench, link_frames


class WrenchInput:
    """The node's known wrench: subscription, expiry, and the per-sample term."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.applied: tuple[int, Any, Any, int] | None = None
        self.received = 0
        self.refused = 0
        self.publisher = node.create_publisher(JointState, f'~/{schema.WRENCH_TORQUE.name}',
                                               QoSProfile(depth=node.settings[
                                                   'output_qos_depth']))
        self.subscription = node.create_subscription(
            WrenchStamped, f'~/{schema.TOOL_WRENCH}', self._on_wrench, QoSProfile(depth=10))

    def _on_wrench(self, message: WrenchStamped) -> None:
        node = self.node
        force, torque = message.wrench.force, message.wrench.torque
        values = (force.x, force.y, force.z, torque.x, torque.y, torque.z)
        frames = link_frames(node.source.chain, node.model.chain)
        frame = message.header.frame_id
        if not all(map(math.isfinite, values)):
            key, reason = 'wrench-not-finite', 'NaN or inf value'
        elif frame not in frames:
            links = ', '.join(sorted(name for name in frames if name))
            key, reason = 'wrench-frame', f'unknown frame {frame!r} (links: {links})'
        else:
            body, f, mu = body_wrench(frames[frame], values[:3], values[3:])
            first = self.applied is None
            self.applied = (body, f, mu, time.monotonic_ns())
            self.received += 1
            if first:
                node.get_logger().info(
                    f'applying the wrench of {self.subscription.topic_name} on '
                    f'{frame or "the tip link"} (body {body}): τ includes −Jᵀw, published on '
                    f'{self.publisher.topic_name}')
            return
        self.refused += 1
        node._throttled(key, f'refused a wrench on {self.subscription.topic_name}: {reason}; '
                             f'{self.refused} refused so far')

    def current(self) -> tuple[int, Any, Any] | None:
        """Return the wrench to apply, (body, force, moment), or ``None`` (expired: warned)."""
        if self.applied is None:
            return None
        body, f, mu, arrived = self.applied
        age = (time.monotonic_ns() - arrived) * 1e-9
        if age > self.node.settings['tool_wrench_timeout']:
            self.applied = None
            self.node.get_logger().warning(
                f'the wrench of {self.subscription.topic_name} is {age:.2f} s old (timeout '
                f'{self.node.settings["tool_wrench_timeout"]:g} s): no longer applied')
            return None
        return body, f, mu

    def publish(self, sample: Any, sec: int, nanosec: int, frame_id: str) -> None:
        """Publish ``sample``'s −Jᵀw (:attr:`~..core.live.LiveSample.wrench_torque`)."""
        message = JointState(name=self.node.model.joint_names, position=sample.q,
                             velocity=sample.qd, effort=sample.wrench_torque)
        message.header.stamp.sec, message.header.stamp.nanosec = sec, nanosec
        message.header.frame_id = frame_id
        self.publisher.publish(message)

    def diagnostics(self) -> dict[str, str]:
        """Return the counts for the diagnostics."""
        return {'Wrench applied': 'yes' if self.applied is not None else 'no',
                'Wrenches received': str(self.received),
                'Wrenches refused': str(self.refused)}
