"""
The node's feedforward for planned trajectories: ``~/trajectory`` in, ``~/trajectory_torque`` out.

A trajectory_msgs/JointTrajectory comes in (positions, and velocities and
accelerations per point); the same message goes out with ``effort`` filled
at every point: τ of the running model at the planned q, q̇, q̈, computed in
one batch (:func:`core.feedforward.feedforward`), with the input's header.
Points without accelerations are differentiated over ``time_from_start``,
and the log says so.  A trajectory with missing joints, mismatched lengths,
NaN or non-increasing times is refused with a warning; nothing is published.
Typed rclpy messages: trajectories come at a low rate.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rclpy.qos import QoSProfile
from trajectory_msgs.msg import JointTrajectory

from ..core.feedforward import feedforward
from ..core.errors import TrajectoryError

#: Input and output topics (private: under the node's name).
TRAJECTORY = '~/trajectory'
TRAJECTORY_TORQUE = '~/trajectory_torque'


def trajectory_arrays(message: JointTrajectory) -> dict[str, Any]:
    """
    Return the arrays of a JointTrajectory: times (N,) [s] and positions etc. (N, n).

    Velocities or accelerations are ``None`` when no point has them; points
    that disagree are left ragged for :func:`feedforward` to refuse.
    """
    points = message.points
    times = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in points]

    def field(name: str) -> Any:
        rows = [list(getattr(p, name)) for p in points]
        if not any(rows):
            return None
        if len({len(row) for row in rows}) != 1:
            raise TrajectoryError(f'{name}: points of different lengths (mismatched lengths)')
        return rows

    positions = [list(p.positions) for p in points]
    if len({len(row) for row in positions}) > 1:
        raise TrajectoryError('positions: points of different lengths (mismatched lengths)')
    return {'joint_names': list(message.joint_names), 'times': times,
            'positions': positions or np.zeros((0, len(message.joint_names))),
            'velocities': field('velocities'), 'accelerations': field('accelerations')}


class Feedforward:
    """The node's trajectory subscription and feedforward publisher."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.computed = 0
        self.refused = 0
        qos = QoSProfile(depth=10)
        self.publisher = node.create_publisher(JointTrajectory, TRAJECTORY_TORQUE, qos)
        self.subscription = node.create_subscription(JointTrajectory, TRAJECTORY,
                                                     self._on_trajectory, qos)

    def _on_trajectory(self, message: JointTrajectory) -> None:
        try:
            result = feedforward(self.node.model, **trajectory_arrays(message))
        except TrajectoryError as error:
            self.refused += 1
            self.node._throttled('trajectory', f'refused a trajectory on '
                                 f'{self.subscription.topic_name}: {error}; nothing published '
                                 f'({self.refused} refused so far)')
            return
        if result.differentiated:
            self.node._throttled('trajectory-differentiated', (
                f'trajectory without {" and ".join(result.differentiated)}: differentiated '
                f'over time_from_start'), warning=False)
        for point, effort in zip(message.points, result.effort):
            point.effort = effort.tolist()
        self.publisher.publish(message)
        self.computed += 1

    def diagnostics(self) -> dict[str, str]:
        """Return the counts for the diagnostics."""
        return {'Trajectories computed': str(self.computed),
                'Trajectories refused': str(self.refused)}
