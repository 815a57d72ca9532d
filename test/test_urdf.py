"""The URDF loader: robots from URDF against Pinocchio, the PRR URDF, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from urdf_oracle import (PANDA, PANDA_FINGERS, ROBOTS, UR5, pinocchio_model, pinocchio_terms,
                         prune, random_urdf)
from prr_dynamics_ros import ConfigError, load_robot
from prr_dynamics_ros.core.robot.urdf import describe, rpy_matrix, urdf_chain
from prr_dynamics_ros.params.robot import load_urdf
from prr_dynamics_ros.core.errors import UrdfError

# Many random structures: the numpy kernels (test_compiled.py runs the same oracles
# compiled).
pytestmark = pytest.mark.usefixtures('numpy_kernels')

REPO = Path(__file__).resolve().parent.parent
PRR_URDF = REPO / 'urdf' / 'prr.urdf'
PRR_GRAVITY = (-9.81, 0.0, 0.0)
EARTH = (0.0, 0.0, -9.81)
STATES = 500


def states(n: int, count: int = STATES, seed: int = 0, scale: float = 3.0):
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-scale, scale, (count, n)) for _ in range(3))


def assert_close(actual, expected, rtol, what):
    """Agree to ``rtol`` relative to the largest magnitude of the expected values."""
    scale = max(1.0, float(np.abs(expected).max()))
    error = float(np.abs(actual - expected).max())
    assert error <= rtol * scale, f'{what}: error {error:.3g} (scale {scale:.3g})'


def check_against_pinocchio(model, pmodel, seed=0, rtol=1e-8):
    assert model.joint_names == list(pmodel.names)[1:]
    q, qd, qdd = states(model.dof, seed=seed)
    ours = model.inverse_dynamics(q, qd, qdd)
    tau, mass, cor, grav = pinocchio_terms(pmodel, q, qd, qdd)
    assert_close(ours.torque - ours.friction, tau, rtol, 'torque')
    assert_close(ours.mass_matrix, mass, rtol, 'B')
    assert_close(ours.coriolis, cor, rtol, 'C q̇')
    assert_close(ours.gravity, grav, rtol, 'G')
    assert_close(ours.inertia, np.einsum('nij,nj->ni', mass, qdd), rtol, 'B q̈')
    # Pinocchio reads <dynamics damping friction> too; its RNEA leaves friction out.
    expected = pmodel.damping * qd + pmodel.friction * np.sign(qd)
    np.testing.assert_allclose(ours.friction, expected, rtol=1e-12, atol=1e-12)
    return ours


# --- the PRR as a URDF ------------------------------------------------------------------


def test_prr_urdf_equals_the_configured_prr():
    urdf = load_urdf(PRR_URDF, gravity=PRR_GRAVITY)
    config = load_robot()
    assert urdf.joint_names == config.joint_names == ['joint1', 'joint2', 'joint3']
    assert [j.type for j in urdf.chain.joints] == ['prismatic', 'revolute', 'revolute']
    q, qd, qdd = states(3, count=1000, seed=1)
    a, b = urdf.inverse_dynamics(q, qd, qdd), config.inverse_dynamics(q, qd, qdd)
    for term in ('torque', 'inertia', 'coriolis', 'gravity', 'friction', 'mass_matrix'):
        assert_close(getattr(a, term), getattr(b, term), 1e-12, term)


def test_prr_urdf_against_pinocchio():
    check_against_pinocchio(load_urdf(PRR_URDF, gravity=PRR_GRAVITY),
                            pinocchio_model(PRR_URDF, PRR_GRAVITY))


def test_prr_urdf_physical_checks_from_the_model_document():
    model = load_urdf(PRR_URDF, gravity=PRR_GRAVITY)
    horizontal = model.inverse_dynamics([0.3, math.pi / 2, 0.0], [0.0] * 3, [0.0] * 3)
    np.testing.assert_allclose(horizontal.gravity, [0.0, 981.0, 245.25], atol=1e-9)
    hanging = model.inverse_dynamics([0.3, 0.0, 0.0], [0.0] * 3, [0.0] * 3)
    np.testing.assert_allclose(hanging.gravity, 0.0, atol=1e-9)
    assert model.chain.joints[0].lower == -1.0 and model.chain.joints[0].upper == 1.0
    assert urdf_chain(PRR_URDF).links[-1] == ('link3', 'tool')


def test_prr_urdf_is_installed(colcon_install):
    installed = colcon_install.prefix / 'share' / 'prr_dynamics_ros' / 'urdf' / 'prr.urdf'
    assert installed.read_bytes() == PRR_URDF.read_bytes()


# --- real robots from example-robot-data ------------------------------------------------


@pytest.mark.parametrize('name', ['ur5_robot', 'ur10_robot', 'ur3_robot'])
def test_ur_arms_against_pinocchio(name):
    path = ROBOTS / 'ur_description' / 'urdf' / f'{name}.urdf'
    model = load_urdf(path)
    assert model.dof == 6
    check_against_pinocchio(model, pinocchio_model(path, EARTH))


def test_ur5_chain_limits_and_merged_frames():
    found = urdf_chain(UR5)
    assert found.robot_name == 'ur5'
    assert (found.root_link, found.tip_link) == ('world', 'wrist_3_link')
    assert found.links[0] == ('world', 'base_link', 'base')
    assert set(found.links[-1]) == {'wrist_3_link', 'ee_link', 'tool0'}
    assert found.dropped_links == ()
    pmodel = pinocchio_model(UR5, EARTH)
    np.testing.assert_array_equal([j.lower for j in found.chain.joints],
                                  pmodel.lowerPositionLimit)
    np.testing.assert_array_equal([j.upper for j in found.chain.joints],
                                  pmodel.upperPositionLimit)
    assert 'shoulder_pan_joint: revolute, axis [0 0 1], mass 3.7 kg' in describe(found.chain)
    np.testing.assert_array_equal([j.velocity for j in found.chain.joints],
                                  pmodel.velocityLimit)


def test_velocity_limits_of_every_moving_joint_kind():
    # <limit velocity> is read for revolute, prismatic and continuous joints alike; a joint
    # without it has no velocity limit.
    text = robot(link('base'), link('l1', inertial()), link('l2', inertial()),
                 link('l3', inertial()), link('l4', inertial()),
                 joint('j1', 'base', 'l1', extra='<limit lower="-1" upper="1" velocity="2.5"/>'),
                 joint('j2', 'l1', 'l2', kind='prismatic',
                       extra='<limit lower="0" upper="0.3" effort="5" velocity="0.25"/>'),
                 joint('j3', 'l2', 'l3', kind='continuous',
                       extra='<limit effort="5" velocity="4"/>'),
                 joint('j4', 'l3', 'l4'))
    joints = urdf_chain(text).chain.joints
    assert [j.velocity for j in joints] == [2.5, 0.25, 4.0, math.inf]
    assert (joints[2].lower, joints[2].upper) == (-math.inf, math.inf)
    assert 'limits [-1, 1] rad, velocity 2.5 rad/s' in describe(urdf_chain(text).chain)


def test_ur5_sub_chain_between_root_and_tip():
    model = load_urdf(UR5, root_link='shoulder_link', tip_link='wrist_1_link', gravity=(1, 2, 3))
    assert model.joint_names == ['shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint']
    text = prune(UR5, {'shoulder_link', 'upper_arm_link', 'forearm_link', 'wrist_1_link'})
    check_against_pinocchio(model, pinocchio_model(text, (1, 2, 3)))


def test_panda_with_fingers_fixed_against_pinocchio():
    model = load_urdf(PANDA, fixed_joints=PANDA_FINGERS)
    assert model.joint_names == [f'panda_joint{i}' for i in range(1, 8)]
    check_against_pinocchio(model, pinocchio_model(PANDA, EARTH, locked=PANDA_FINGERS))


@pytest.mark.parametrize('tip', ['panda_link8', 'panda_hand'])
def test_panda_cut_at_the_flange_against_pinocchio(tip):
    found = urdf_chain(PANDA, tip_link=tip)
    assert set(found.dropped_links) >= {'panda_leftfinger', 'panda_rightfinger',
                                        'panda_hand_tcp'}
    kept = {name for body in found.links for name in body}
    assert kept.isdisjoint(found.dropped_links)
    check_against_pinocchio(load_urdf(PANDA, tip_link=tip),
                            pinocchio_model(prune(PANDA, kept), EARTH))


@pytest.mark.parametrize('seed', range(6))
def test_random_chains_against_pinocchio(seed):
    text, names = random_urdf(seed, joints=3 + seed)
    gravity = (0.5, -3.0, -9.0)
    model = load_urdf(text, gravity=gravity)
    assert model.joint_names == names
    assert [j.type for j in model.chain.joints][:3] == ['revolute', 'prismatic', 'revolute']
    check_against_pinocchio(model, pinocchio_model(text, gravity), seed=seed)


def test_single_sample_equals_batch_for_a_urdf_robot():
    model = load_urdf(PANDA, fixed_joints=PANDA_FINGERS)
    q, qd, qdd = states(7, count=5, seed=3)
    batch = model.inverse_dynamics(q, qd, qdd)
    for k in range(5):
        single = model.inverse_dynamics(q[k], qd[k], qdd[k])
        np.testing.assert_allclose(single.torque, batch.torque[k], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(single.mass_matrix, batch.mass_matrix[k], rtol=1e-13,
                                   atol=1e-12)


def test_string_and_file_give_the_same_robot():
    text = UR5.read_text()
    q, qd, qdd = states(6, count=20)
    a = load_urdf(text).inverse_dynamics(q, qd, qdd)
    b = load_urdf(str(UR5)).inverse_dynamics(q, qd, qdd)
    np.testing.assert_array_equal(a.torque, b.torque)


def test_robot_description_forms():
    text = UR5.read_text()
    # A BOM or leading blank lines, as a parameter may carry, are still XML text.
    assert load_urdf('\ufeff\n  ' + text).joint_names == load_urdf(UR5).joint_names
    # One joint name is accepted for fixed_joints, as well as a list.
    assert load_urdf(PANDA, fixed_joints='panda_finger_joint1',
                     tip_link='panda_leftfinger').dof == 7
    with pytest.raises(UrdfError, match="cannot read URDF file '/': Is a directory"):
        load_urdf('/')


def test_continuous_joint_has_no_limits_and_axis_is_normalised():
    text, _ = random_urdf(0, joints=3)
    joints = urdf_chain(text).chain.joints
    assert (joints[2].lower, joints[2].upper) == (-math.inf, math.inf)
    assert (joints[0].lower, joints[0].upper) == (-2.0, 2.5)
    for joint in joints:
        assert math.isclose(float(np.linalg.norm(joint.axis)), 1.0, rel_tol=1e-15)


def test_rpy_is_fixed_axis_roll_pitch_yaw():
    r, p, y = 0.3, -1.1, 2.0
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(rpy_matrix(r, p, y), rz @ ry @ rx, atol=1e-15)
    # Quarter turns are exact: R_1^0 of the PRR.
    assert rpy_matrix(math.pi / 2, 0.0, math.pi).tolist() == [[-1, 0, 0], [0, 0, 1], [0, 1, 0]]


# --- bad input ---------------------------------------------------------------------------


def robot(*elements: str) -> str:
    return '<robot name="bad">' + ''.join(elements) + '</robot>'


def link(name: str, inertial: str = '') -> str:
    return f'<link name="{name}">{inertial}</link>'


def joint(name: str, parent: str, child: str, kind: str = 'revolute', extra: str = '') -> str:
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><axis xyz="0 0 1"/>{extra}</joint>')


def inertial(mass='1.0', ixx='1', iyy='1', izz='1', ixy='0') -> str:
    return (f'<inertial><mass value="{mass}"/><inertia ixx="{ixx}" ixy="{ixy}" ixz="0" '
            f'iyy="{iyy}" iyz="0" izz="{izz}"/></inertial>')


ARM = (link('base'), link('l1', inertial()), link('l2', inertial()),
       joint('j1', 'base', 'l1'), joint('j2', 'l1', 'l2'))

BAD = {
    'malformed XML': (robot(*ARM)[:-3], {}, 'is not well-formed XML'),
    'not a robot': ('<model/>', {}, 'root element must be <robot>, got <model>'),
    'DOCTYPE': ('<!DOCTYPE robot [<!ENTITY x "y">]>' + robot(*ARM), {},
                'DOCTYPE declarations are not accepted'),
    'xacro': ('<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="r">'
              '<xacro:property name="a" value="1"/></robot>', {}, 'expand it with xacro'),
    'missing tip link': (robot(*ARM), {'tip_link': 'hand'},
                         "tip_link 'hand' is not a link of the URDF"),
    'missing root link': (robot(*ARM), {'root_link': 'world'},
                          "root_link 'world' is not a link of the URDF"),
    'unreachable tip': (robot(*ARM), {'root_link': 'l1', 'tip_link': 'base'},
                        "tip_link 'base' is not reachable from root_link 'l1'"),
    'branched': (robot(*ARM, link('l3', inertial()), joint('j3', 'l1', 'l3')), {},
                 "the chain branches at link 'l1' (joints 'j2', 'j3'): give tip_link"),
    'negative mass': (robot(link('base'), link('l1', inertial(mass='-2')),
                            joint('j1', 'base', 'l1')), {},
                      "link 'l1' <inertial>: mass must be > 0"),
    'zero mass with inertia': (robot(link('base'), link('l1', inertial(mass='0')),
                                     joint('j1', 'base', 'l1')), {},
                               "link 'l1' <inertial>: mass must be > 0"),
    'inertia not positive definite': (
        robot(link('base'), link('l1', inertial(ixx='1', iyy='1', izz='1', ixy='2')),
              joint('j1', 'base', 'l1')), {},
        "link 'l1' <inertial>: the inertia tensor must be positive definite"),
    'zero inertia with mass': (
        robot(link('base'), link('l1', inertial(ixx='0', iyy='0', izz='0')),
              joint('j1', 'base', 'l1')), {},
        "link 'l1' <inertial>: the inertia tensor must be positive definite"),
    'floating joint': (robot(link('base'), link('l1', inertial()),
                             joint('j1', 'base', 'l1', kind='floating')), {},
                       "joint 'j1': unsupported joint type 'floating'"),
    'planar joint': (robot(link('base'), link('l1', inertial()),
                           joint('j1', 'base', 'l1', kind='planar')), {},
                     "joint 'j1': unsupported joint type 'planar'"),
    'unknown joint type': (robot(link('base'), link('l1', inertial()),
                                 joint('j1', 'base', 'l1', kind='ball')), {},
                           "joint 'j1': unknown joint type 'ball'"),
    'loop': (robot(*ARM, joint('j3', 'l2', 'base')), {},
             'the joints form a loop through link'),
    'two parents': (robot(*ARM, link('l3'), joint('j3', 'l3', 'l2')), {},
                    "link 'l2' has two parents: joints 'j2' and 'j3'"),
    'undefined link': (robot(link('base'), joint('j1', 'base', 'ghost')), {},
                       "joint 'j1': child link 'ghost' is not a <link> of the robot"),
    'missing parent': (robot(link('base'), link('l1'),
                             '<joint name="j1" type="fixed"><child link="l1"/></joint>'), {},
                       "joint 'j1': missing <parent link=\"...\">"),
    'bad origin': (robot(link('base'), link('l1', inertial()),
                         joint('j1', 'base', 'l1', extra='<origin xyz="0 1"/>')), {},
                   "joint 'j1' <origin xyz>: expected 3 finite numbers, got '0 1'"),
    'non-finite number': (robot(link('base'), link('l1', inertial(mass='nan')),
                                joint('j1', 'base', 'l1')), {},
                          "link 'l1' <inertial> <mass> value: expected 1 finite numbers"),
    'zero axis': (robot(link('base'), link('l1', inertial()),
                        joint('j1', 'base', 'l1').replace('0 0 1', '0 0 0')), {},
                  "joint 'j1': <axis xyz> must be a non-zero vector"),
    'limits inverted': (robot(link('base'), link('l1', inertial()),
                              joint('j1', 'base', 'l1', extra='<limit lower="1" upper="-1"/>')),
                        {}, "joint 'j1' <limit>: lower 1 is above upper -1"),
    'no moving joint': (robot(link('base'), link('l1'), joint('j1', 'base', 'l1', 'fixed')),
                        {}, 'no revolute, continuous or prismatic joint'),
    'two roots': (robot(*ARM, link('other')), {}, 'the URDF has 2 root links (base, other)'),
    'duplicate link': (robot(*ARM, link('l1')), {}, "link 'l1' is defined twice"),
    'unknown fixed joint': (robot(*ARM), {'fixed_joints': ['j9']},
                            "fixed_joints: no joint named 'j9'"),
    'bad gravity': (robot(*ARM), {'gravity': [0, 0]}, 'gravity must be 3 finite numbers'),
    'missing file': ('/nonexistent/robot.urdf', {},
                     "cannot read URDF file '/nonexistent/robot.urdf'"),
    'negative velocity limit': (robot(link('base'), link('l1', inertial()),
                                      joint('j1', 'base', 'l1',
                                            extra='<limit lower="-1" upper="1" '
                                                  'velocity="-2"/>')),
                                {}, "joint 'j1' <limit>: velocity must be >= 0, got -2"),
    'negative damping': (robot(link('base'), link('l1', inertial()),
                               joint('j1', 'base', 'l1', extra='<dynamics damping="-1"/>')),
                         {}, "joint 'j1' <dynamics>: damping and friction must be >= 0"),
}


@pytest.mark.parametrize('case', BAD)
def test_bad_input_is_one_clear_error(case):
    source, arguments, message = BAD[case]
    with pytest.raises(UrdfError) as error:
        load_urdf(source, **arguments)
    assert message in str(error.value)
    assert isinstance(error.value, ConfigError) and isinstance(error.value, ValueError)


def test_malformed_xml_reports_the_position():
    with pytest.raises(UrdfError, match=r'URDF string is not well-formed XML: .* at line 2'):
        load_urdf('<robot name="r">\n<link name="a"></robot>')


def test_massless_links_are_accepted():
    # No <inertial>, or mass 0 with a zero tensor (the dummy frames of real URDFs).
    zero = '<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" ' \
           'iyz="0" izz="0"/></inertial>'
    limit = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
    text = robot(link('base'), link('l1', inertial()), link('l2', zero),
                 joint('j1', 'base', 'l1', extra=limit),
                 joint('j2', 'l1', 'l2', kind='prismatic', extra=limit))
    model = load_urdf(text)
    assert model.chain.joints[1].link.mass == 0.0
    check_against_pinocchio(model, pinocchio_model(text, EARTH))


def test_bad_urdf_file(tmp_path):
    path = tmp_path / 'robot.urdf'
    path.write_bytes(b'\xff\xfe<robot/>')
    with pytest.raises(UrdfError, match='is not UTF-8 text'):
        load_urdf(path)
