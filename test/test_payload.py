"""
The payload on the tip link against Pinocchio, where it is appended as a body of its own.

Pinocchio's ``appendBodyToJoint`` adds the payload's spatial inertia at its
placement on the last joint's body, with its own code; the package adds it to
the tip link's inertial with the parallel-axis theorem
(``chain.combine_inertials``).  Bad payload values are refused with their name.
"""

from __future__ import annotations

import numpy as np
import pytest

from prr_dynamics_ros.core.robot.chain import combine_inertials, Link, Transform, with_payload
from prr_dynamics_ros.core.errors import ConfigError
from prr_dynamics_ros.params.files import default_config_path, read_parameters
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.params.robot import payload
from prr_dynamics_ros.tools.cli import add_robot_arguments, robot_from_arguments
from urdf_oracle import pinocchio_model, pinocchio_terms, UR5

MASS, COM, INERTIA = 2.5, [0.03, -0.02, 0.11], [0.02, 0.001, -0.002, 0.03, 0.0015, 0.015]


def _tensor(six):
    xx, xy, xz, yy, yz, zz = six
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def _states(n, count=200, seed=3):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-3, 3, (count, n)) for _ in range(3))


def test_ur5_payload_against_pinocchio_appended_body():
    import argparse

    import pinocchio as pin

    parser = argparse.ArgumentParser()
    add_robot_arguments(parser)
    robot = robot_from_arguments(parser.parse_args(
        ['--urdf', str(UR5), '--payload-mass', str(MASS), '--payload-com', *map(str, COM),
         '--payload-inertia', *map(str, INERTIA)]))
    oracle = pinocchio_model(UR5, [0, 0, -9.81])
    # The package's tip frame is the URDF child link of the last joint: the joint frame.
    body = pin.Inertia(MASS, np.array(COM), _tensor(INERTIA))
    oracle.appendBodyToJoint(oracle.njoints - 1, body, pin.SE3.Identity())
    q, qd, qdd = _states(robot.dof)
    tau, mass, coriolis, gravity = pinocchio_terms(oracle, q, qd, qdd)
    dynamics = robot.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(dynamics.torque - dynamics.friction, tau, atol=1e-8, rtol=0)
    np.testing.assert_allclose(dynamics.mass_matrix, mass, atol=1e-8, rtol=0)
    np.testing.assert_allclose(dynamics.gravity, gravity, atol=1e-8, rtol=0)
    plain = robot_from_arguments(parser.parse_args(['--urdf', str(UR5)]))
    assert not np.allclose(plain.inverse_dynamics(q, qd, qdd).torque, dynamics.torque)


def test_payload_adds_to_the_link_and_never_replaces_it():
    link = Link(3.0, [0.1, 0.0, 0.0], np.diag([0.1, 0.2, 0.3]))
    load = Link(1.0, [0.4, 0.0, 0.0], np.diag([0.01, 0.01, 0.01]))
    merged = combine_inertials([(link, Transform()), (load, Transform())])
    assert merged.mass == 4.0
    np.testing.assert_allclose(merged.com, [0.175, 0, 0])
    # about the common COM: each own inertia + m·d² on y and z (d = 0.075 and 0.225 m)
    shift = 3.0 * 0.075**2 + 1.0 * 0.225**2
    np.testing.assert_allclose(merged.inertia, np.diag([0.11, 0.21 + shift, 0.31 + shift]))


def test_prr_params_payload_equals_the_cli_options():
    import argparse

    parameters = read_parameters(default_config_path())
    parameters.update({'payload.mass': MASS, 'payload.com': COM, 'payload.inertia': INERTIA})
    from_params = load_robot(parameters)
    parser = argparse.ArgumentParser()
    add_robot_arguments(parser)
    from_options = robot_from_arguments(parser.parse_args(
        ['--payload-mass', str(MASS), '--payload-com', *map(str, COM),
         '--payload-inertia', *map(str, INERTIA)]))
    q, qd, qdd = _states(3)
    np.testing.assert_array_equal(from_params.inverse_dynamics(q, qd, qdd).torque,
                                  from_options.inverse_dynamics(q, qd, qdd).torque)
    tip = load_robot().chain
    expected = with_payload(tip, payload(parameters))
    assert from_params.chain.joints[-1].link.mass == expected.joints[-1].link.mass == 52.5


@pytest.mark.parametrize('values, message', [
    ({'payload.mass': float('nan')}, 'payload.mass must be finite'),
    ({'payload.mass': -1.0}, 'payload.mass must be >= 0'),
    ({'payload.com': [0.0, float('inf'), 0.0]}, 'payload.com[1] must be finite'),
    ({'payload.com': [0.0, 0.0]}, 'payload.com must be a list of 3'),
    ({'payload.inertia': [1.0, 0.0, 0.0, -1.0, 0.0, 1.0]}, 'must be positive definite'),
    ({'payload.inertia': [1.0, 2.0, 0.0, 1.0, 0.0, 1.0]}, 'must be positive definite'),
])
def test_bad_payload_refused(values, message):
    with pytest.raises(ConfigError, match=message.replace('[', r'\[').replace(']', r'\]')):
        payload(values)
