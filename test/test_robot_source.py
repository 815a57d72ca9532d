"""
Which robot a parameter set names (robot_source), package:// URIs, and --config with a URDF.

No ROS process here: the same functions the node calls, on the parameters a
params file holds, and the offline tools' robot options.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
import yaml

from prr_dynamics_ros.params import robot as robot_source
from prr_dynamics_ros.tools.cli import add_robot_arguments, robot_from_arguments
from prr_dynamics_ros.core.errors import ConfigError
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.params.files import read_parameters
from prr_dynamics_ros.params.prr import validate_parameters
from prr_dynamics_ros.params.robot import load_urdf, resolve_path
from prr_dynamics_ros.core.errors import UrdfError
from urdf_oracle import UR5

REPO = Path(__file__).resolve().parent.parent
PRR_URDF = REPO / 'config' / 'prr_urdf.yaml'
PRR_URI = 'package://prr_dynamics_ros/urdf/prr.urdf'


def states(n: int, count: int = 50, seed: int = 6):
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-2, 2, (count, n)) for _ in range(3))


def assert_same_dynamics(a, b, n: int) -> None:
    q, qd, qdd = states(n)
    left, right = a.inverse_dynamics(q, qd, qdd), b.inverse_dynamics(q, qd, qdd)
    for term in ('torque', 'inertia', 'coriolis', 'gravity', 'mass_matrix'):
        np.testing.assert_allclose(getattr(left, term), getattr(right, term),
                                   rtol=0, atol=1e-12, err_msg=term)


def _params_file(path: Path, values: dict) -> Path:
    path.write_text(yaml.safe_dump({'inverse_dynamics': {'ros__parameters': values}}))
    return path


def test_params_file_the_node_declares_loads_in_the_offline_tools(context, tmp_path, capsys):
    """Every parameter the real node declares (as ``ros2 param dump`` writes them)."""
    from prr_dynamics_ros.ros.node import InverseDynamicsNode, parameter_values
    node = InverseDynamicsNode(context=context)
    try:
        values = parameter_values(node, {}, {})
    finally:
        node.destroy_node()
    assert {'record_bag', 'use_sim_time', 'urdf_file', 'link2.mass'} <= set(values)
    path = _params_file(tmp_path / 'dump.yaml', {**values, 'record_bag': 'out/bag'})
    assert_same_dynamics(load_robot(path), load_robot(), 3)
    assert_same_dynamics(robot_options('--config', str(path)), load_robot(), 3)
    from prr_dynamics_ros.tools import dynamics_table, symbolic
    assert dynamics_table.main(['--config', str(path), '--times', '0']) == 0
    assert symbolic.main(['--config', str(path), '--json', '--numeric']) == 0
    assert '"tau"' in capsys.readouterr().out


def test_node_settings_are_named_once_for_node_and_offline_tools(tmp_path, monkeypatch):
    """A setting added to the registry (as the node declares it) loads offline, unchanged."""
    from prr_dynamics_ros.params import node as node_settings
    values = {**read_parameters(REPO / 'config' / 'prr.yaml'), 'new_setting': 3}
    path = _params_file(tmp_path / 'node.yaml', values)
    for load in (load_robot, lambda p: robot_options('--config', str(p))):
        with pytest.raises(ConfigError, match="unknown parameter 'new_setting'"):
            load(path)
    monkeypatch.setitem(node_settings.NODE_SETTINGS, 'new_setting', 1)
    assert_same_dynamics(load_robot(path), load_robot(), 3)
    assert_same_dynamics(robot_options('--config', str(path)), load_robot(), 3)


def test_extra_names_come_from_the_caller():
    values = {**read_parameters(REPO / 'config' / 'prr.yaml'), 'record_bag': ''}
    with pytest.raises(ConfigError, match="unknown parameter 'record_bag'"):
        validate_parameters(values)
    with pytest.raises(ConfigError, match="unknown parameter 'record_bag'"):
        robot_source.from_parameters(values)
    assert validate_parameters(values, ignored={'record_bag'})['link2.mass'] == 50.0
    assert robot_source.from_parameters(values, ignored={'record_bag'}).source is None
    urdf = {'urdf_file': PRR_URI, 'record_bag': '', 'use_sim_time': True}
    with pytest.raises(ConfigError, match="unknown parameter 'record_bag'"):
        robot_source.from_parameters(urdf, ignored={'use_sim_time'})
    model = robot_source.from_parameters(urdf, ignored={'record_bag', 'use_sim_time'}).model
    assert model.joint_names == ['joint1', 'joint2', 'joint3']


def test_prr_urdf_params_file_is_the_builtin_prr():
    values = read_parameters(PRR_URDF)
    assert values['fixed_joints'] == [] and values['urdf_gravity'] == [-9.81, 0.0, 0.0]
    source = robot_source.from_parameters(values)
    assert source.source == 'urdf_file' and source.chain.robot_name == 'prr'
    assert source.model.joint_names == ['joint1', 'joint2', 'joint3']
    assert source.model.chain.joints[0].lower == -1.0  # the URDF's limits: not the PRR config
    assert_same_dynamics(source.model, load_robot(), 3)
    text = source.describe()
    assert text.startswith("robot 'prr' from urdf_file (package://prr_dynamics_ros/urdf/prr.urdf")
    assert 'joint2: revolute, axis [0 0 1]' in text and 'are ignored' in text


def test_robot_description_with_prr_parameters_present():
    defaults = read_parameters(REPO / 'config' / 'prr.yaml')
    values = {**defaults, 'robot_description': UR5.read_text(), 'tip_link': 'tool0',
              'fixed_joints': ['wrist_3_joint'], 'urdf_gravity': [0, 0, -9.8]}
    source = robot_source.from_parameters(values)
    expected = load_urdf(UR5, tip_link='tool0', fixed_joints=['wrist_3_joint'],
                         gravity=[0.0, 0.0, -9.8])
    assert source.model.joint_names == expected.joint_names and source.model.dof == 5
    assert_same_dynamics(source.model, expected, 5)
    assert source.location == f'URDF string, {len(UR5.read_text())} characters'
    assert 'fixed at 0: wrist_3_joint' in source.describe()


def test_prr_parameters_alone_give_the_prr():
    source = robot_source.from_parameters(read_parameters(REPO / 'config' / 'prr.yaml'))
    assert source.source is None and source.chain is None and source.describe() == ''
    assert_same_dynamics(source.model, load_robot(), 3)


@pytest.mark.parametrize('changes, message', [
    ({'robot_description': '<robot/>', 'urdf_file': 'x.urdf'}, 'both set'),
    ({'urdf_file': 'x.urdf', 'robot_description': 5}, 'robot_description must be a string'),
    ({'robot_description': 'robot.urdf'}, 'robot_description must be URDF XML text'),
    ({'urdf_file': '<robot/>'}, 'urdf_file must be a file path'),
    ({'urdf_file': str(UR5), 'fixed_joints': [1]}, 'fixed_joints must be a list'),
    ({'urdf_file': str(UR5), 'urdf_gravity': [0, 0, True]}, 'urdf_gravity must be 3'),
    ({'urdf_file': str(UR5), 'urdf_gravity': [0.0, float('nan'), 0.0]}, 'urdf_gravity'),
    ({'urdf_file': str(UR5), 'link2.mas': 1.0}, "unknown parameter 'link2.mas'"),
    ({'urdf_file': str(UR5), 'root_link': 'nowhere'},
     "urdf_file: root_link 'nowhere' is not a link"),
    ({'robot_description': '<robot name="r"><link name="a"/></robot>'},
     'robot_description: no revolute, continuous or prismatic joint'),
    ({'urdf_file': 'package://prr_dynamics_ros'}, 'urdf_file: '),
    ({'urdf_gravity': [0.0, 0.0, -9.81], 'root_link': 'base'},
     'root_link applies to URDF robots only'),
    ({'urdf_gravity': [0.0, 0.0, -9.0]}, 'urdf_gravity applies to URDF robots only'),
])
def test_bad_parameters(changes, message):
    values = {**read_parameters(REPO / 'config' / 'prr.yaml'), **changes}
    with pytest.raises(ConfigError) as raised:
        robot_source.from_parameters(values)
    assert message in str(raised.value)


def test_resolve_path_in_source_tree_and_install(colcon_install, monkeypatch):
    """From the source checkout its own files win; an installed copy: test_config.py."""
    assert resolve_path('robot.urdf') == 'robot.urdf'
    assert resolve_path('file:///tmp/robot.urdf') == '/tmp/robot.urdf'
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    assert resolve_path(PRR_URI) == str(REPO / 'urdf' / 'prr.urdf')
    with pytest.raises(UrdfError, match='no_such_package'):
        resolve_path('package://no_such_package/robot.urdf')
    monkeypatch.setenv('AMENT_PREFIX_PATH', colcon_install.env['AMENT_PREFIX_PATH'])
    assert resolve_path(PRR_URI) == str(REPO / 'urdf' / 'prr.urdf')
    with pytest.raises(UrdfError, match='prr_dynamics_ros/urdf/none.urdf.*there is no'):
        resolve_path('package://prr_dynamics_ros/urdf/none.urdf')
    with pytest.raises(UrdfError, match="package 'no_such_package' not found"):
        resolve_path('package://no_such_package/robot.urdf')
    for bad in ('package://', 'package://prr_dynamics_ros', 'package:///urdf/prr.urdf'):
        with pytest.raises(UrdfError, match='package://PACKAGE/PATH'):
            resolve_path(bad)


def robot_options(*argv: str):
    parser = argparse.ArgumentParser()
    add_robot_arguments(parser)
    return robot_from_arguments(parser.parse_args(list(argv)))


def test_offline_options_take_package_uri_and_urdf_params_file():
    by_uri = robot_options('--urdf', PRR_URI, '--gravity', '-9.81', '0', '0')
    assert by_uri.chain.joints[0].lower == -1.0
    assert_same_dynamics(by_uri, load_robot(), 3)
    by_config = robot_options('--config', str(PRR_URDF))
    assert by_config.chain.joints[0].lower == -1.0
    assert_same_dynamics(by_config, load_robot(), 3)
    assert robot_options('--config', str(REPO / 'config' / 'prr.yaml')).chain.joints[0].lower \
        == -np.inf
    with pytest.raises(UrdfError, match='no_such_package'):
        robot_options('--urdf', 'package://no_such_package/robot.urdf')


def test_dynamics_table_takes_a_urdf_params_file(tmp_path, capsys):
    from prr_dynamics_ros.tools import dynamics_table
    assert dynamics_table.main(['--config', str(PRR_URDF), '--times', '0.5']) == 0
    from_urdf = capsys.readouterr().out
    assert dynamics_table.main(['--times', '0.5']) == 0
    assert from_urdf == capsys.readouterr().out
    ur5 = _params_file(tmp_path / 'ur5.yaml', {'urdf_file': str(UR5)})
    with pytest.raises(SystemExit) as exit_:
        dynamics_table.main(['--config', str(ur5)])
    assert exit_.value.code == 2
    assert 'the report trajectory moves 3 joints; the robot of' in capsys.readouterr().err
