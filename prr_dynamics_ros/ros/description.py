"""
``robot_description`` from its topic, as robot_state_publisher publishes it.

With ``robot_description_source`` = ``topic`` the node subscribes to
``robot_description`` (std_msgs/String; a relative name, so it can be
remapped; transient-local durability, so a description published before the
node started arrives too).  Until the first one arrives the node computes
nothing; it logs once that it waits.  Each later description rebuilds the
model (built in the callback, swapped in between two samples); a bad one
(not URDF, not a serial chain to the configured ``tip_link``, other joints)
is logged and ignored, and the previous model stays.

``parameter`` (the default) takes the robot from the parameters as before;
``file`` requires ``urdf_file``.
"""

from __future__ import annotations

from typing import Any, Callable

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from ..core.errors import ConfigError

#: The parameter and its choices; the first is the default.
PARAMETER = 'robot_description_source'
SOURCES = ('parameter', 'topic', 'file')
#: The topic (relative: remappable) and its QoS, robot_state_publisher's.
TOPIC = 'robot_description'
QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                 reliability=ReliabilityPolicy.RELIABLE)


def check_source(values: dict[str, Any]) -> str:
    """Check ``robot_description_source`` against the URDF parameters; return it."""
    source = values.get(PARAMETER, SOURCES[0])
    if source not in SOURCES:
        raise ConfigError(f'{PARAMETER} must be one of {", ".join(SOURCES)}, got {source!r}')
    if source == 'file' and not str(values.get('urdf_file', '')).strip():
        raise ConfigError(f'{PARAMETER} is file: set urdf_file to the URDF file')
    if source == 'topic' and any(str(values.get(name, '')).strip()
                                 for name in ('robot_description', 'urdf_file')):
        raise ConfigError(f'{PARAMETER} is topic: leave robot_description and urdf_file '
                          f'unset (the URDF comes from the {TOPIC} topic)')
    return source


class DescriptionSubscriber:
    """
    Hand each robot_description the topic brings to ``receive(text)``.

    ``receive`` raises :class:`ConfigError` for a description it cannot
    use; that is logged (an error) and the description ignored.
    """

    def __init__(self, node: Any, receive: Callable[[str], None]) -> None:
        self.node = node
        self.receive = receive
        self.received = 0
        self.refused = 0
        self.subscription = node.create_subscription(String, TOPIC, self._on_description, QOS)
        node.get_logger().info(f'waiting for the robot description on '
                               f'{self.subscription.topic_name} (transient local); nothing '
                               f'is computed until it arrives')

    def _on_description(self, message: String) -> None:
        self.received += 1
        try:
            self.receive(message.data)
        except ConfigError as error:
            self.refused += 1
            self.node.get_logger().error(
                f'ignored a robot_description from {self.subscription.topic_name}: {error}; '
                f'the previous model stays')
