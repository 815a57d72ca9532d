"""
One trajectory_msgs/JointTrajectory for a ``joint_trajectory_controller``, published once.

:func:`publish_trajectory` is what ``excitation_trajectory --publish TOPIC``
runs (rclpy is imported only then).  The controller's ``~/joint_trajectory``
subscription is reliable and volatile: a message published before it is
matched is lost, so the publisher waits for a subscriber, up to a timeout,
publishes, and waits until the subscriber acknowledged the message.  The
header stamp is zero (the controller starts the trajectory when it receives
it) and the points carry positions, velocities and accelerations, from
their first ``time_from_start`` > 0: the controller interpolates from its
current state to the first point, so the robot must already be at rest at
the trajectory's start.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import rclpy
from builtin_interfaces.msg import Duration as DurationMsg
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.exceptions import InvalidTopicNameException
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_topic_name import validate_topic_name
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

#: The QoS of the controller's subscription: reliable, volatile.
QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
NODE_NAME = 'excitation_trajectory'
#: How often the match is looked at while waiting for a subscriber [s].
POLL = 0.02


@dataclass(frozen=True)
class Delivery:
    """What publishing did: ``subscribers`` matched (0: not published), ``acknowledged`` by all."""

    subscribers: int
    acknowledged: bool
    points: int


def topic_error(topic: str) -> str | None:
    """Return why ``topic`` is not a valid ROS 2 topic name (None if it is)."""
    try:
        validate_topic_name(topic)
    except InvalidTopicNameException as error:
        return str(error).splitlines()[0].rstrip(':')
    return None


def trajectory_message(names: Sequence[str], times: np.ndarray, q: np.ndarray,
                       qd: np.ndarray, qdd: np.ndarray) -> JointTrajectory:
    """Return the JointTrajectory of samples ``times`` (N,) [s] > 0 and states (N, n) each."""
    message = JointTrajectory(joint_names=list(names))
    points = []
    for t, position, velocity, acceleration in zip(times.tolist(), q.tolist(), qd.tolist(),
                                                   qdd.tolist()):
        sec, nanosec = divmod(int(round(t * 1e9)), 10**9)
        points.append(JointTrajectoryPoint(
            positions=position, velocities=velocity, accelerations=acceleration,
            time_from_start=DurationMsg(sec=sec, nanosec=nanosec)))
    message.points = points
    return message


def publish_trajectory(topic: str, message: JointTrajectory, wait: float) -> Delivery:
    """
    Publish ``message`` once on ``topic``, waiting up to ``wait`` s for a subscriber.

    Then waits up to ``wait`` s more for the acknowledgement.  rclpy runs in
    its own context without its signal handlers (the caller's stop
    handling stays), and is shut down before returning or raising.
    """
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(NODE_NAME, context=context)
        try:
            publisher = node.create_publisher(JointTrajectory, topic, QOS)
            deadline = time.monotonic() + wait
            while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
                time.sleep(POLL)
            subscribers = publisher.get_subscription_count()
            if subscribers < 1:
                return Delivery(0, False, 0)
            publisher.publish(message)
            acknowledged = publisher.wait_for_all_acked(Duration(seconds=wait))
            return Delivery(subscribers, bool(acknowledged), len(message.points))
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
