"""``robot_description_source``: its choices and what each requires of the URDF parameters."""

from __future__ import annotations

import pytest

from prr_dynamics_ros.core.errors import ConfigError
from prr_dynamics_ros.ros.description import check_source


@pytest.mark.parametrize('values, source', [
    ({}, 'parameter'),
    ({'robot_description_source': 'file', 'urdf_file': 'robot.urdf'}, 'file'),
    ({'robot_description_source': 'topic', 'robot_description': '', 'urdf_file': ''},
     'topic'),
])
def test_accepted(values, source):
    assert check_source(values) == source


@pytest.mark.parametrize('values, message', [
    ({'robot_description_source': 'tropic'}, 'must be one of parameter, topic, file'),
    ({'robot_description_source': 'file', 'urdf_file': ' '}, 'set urdf_file'),
    ({'robot_description_source': 'topic', 'urdf_file': 'robot.urdf'}, 'leave'),
    ({'robot_description_source': 'topic', 'robot_description': '<robot/>'}, 'leave'),
])
def test_refused(values, message):
    with pytest.raises(ConfigError, match=message):
        check_source(values)
