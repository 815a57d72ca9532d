"""The geometric Jacobian against Pinocchio's frame Jacobian and against differentiated poses."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from prr_dynamics_ros import load_robot
from prr_dynamics_ros.core.dynamics.kinematics import (geometric_jacobian, joint_frames,
                                                       wrench_torque)
from prr_dynamics_ros.params.robot import load_urdf
import pytest
from urdf_oracle import configuration, pinocchio_model, UR5

RNG = np.random.default_rng(11)


def _numeric_jacobian(chain, q: np.ndarray, link: int, point: np.ndarray) -> np.ndarray:
    """Columns of the point's velocity and the frame's angular velocity by central differences."""
    h = 1e-6
    n = chain.dof
    out = np.zeros((6, n))
    for i in range(n):
        step = np.zeros(n)
        step[i] = h
        (r_plus, p_plus), (r_minus, p_minus) = (
            (frames[0][0, link], frames[1][0, link] + frames[0][0, link] @ point)
            for frames in (joint_frames(chain, q + step), joint_frames(chain, q - step)))
        out[:3, i] = (p_plus - p_minus) / (2 * h)
        # the skew part of dR·Rᵀ is the angular velocity
        w = (r_plus - r_minus) / (2 * h) @ joint_frames(chain, q)[0][0, link].T
        out[3:, i] = [w[2, 1], w[0, 2], w[1, 0]]
    return out


@pytest.mark.parametrize('robot', ['prr', 'ur5'])
def test_jacobian_equals_differentiated_poses(robot):
    chain = (load_robot() if robot == 'prr' else load_urdf(UR5, gravity=(0, 0, -9.81))).chain
    for _ in range(20):
        q = RNG.uniform(-3, 3, chain.dof)
        link = int(RNG.integers(1, chain.dof + 1))
        point = RNG.normal(size=3) * 0.2
        np.testing.assert_allclose(geometric_jacobian(chain, q, link, point),
                                   _numeric_jacobian(chain, q, link, point), atol=1e-7)


def test_tip_jacobian_equals_pinocchio_frame_jacobian():
    chain = load_urdf(UR5, gravity=(0, 0, -9.81)).chain
    model = pinocchio_model(UR5, (0, 0, -9.81))
    data = model.createData()
    frame = model.getFrameId('wrist_3_link')
    q = RNG.uniform(-np.pi, np.pi, (50, chain.dof))
    ours = geometric_jacobian(chain, q)
    for k in range(len(q)):
        theirs = pin.computeFrameJacobian(model, data, configuration(model, q[k]), frame,
                                          pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(ours[k], theirs, atol=1e-12)


def test_wrench_torque_equals_pinocchio_rnea_with_external_force():
    """τ(q, q̇, q̈) − τ(q, q̇, q̈, f_ext) is the torque the wrench produces, Jᵀ w."""
    chain = load_urdf(UR5, gravity=(0, 0, -9.81)).chain
    model = pinocchio_model(UR5, (0, 0, -9.81))
    data = model.createData()
    last = model.njoints - 1    # wrist_3_joint: its frame is wrist_3_link's
    for _ in range(20):
        q, qd, qdd = RNG.normal(size=(3, chain.dof))
        force, moment = RNG.normal(size=(2, 3)) * 10
        fext = [pin.Force.Zero() for _ in range(model.njoints)]
        fext[last] = pin.Force(force, moment)
        qk = configuration(model, q)
        expected = (pin.rnea(model, data, qk, qd, qdd)
                    - pin.rnea(model, data, qk, qd, qdd, fext))
        np.testing.assert_allclose(wrench_torque(chain, q, force, moment), expected,
                                   atol=1e-9)


def test_batch_equals_single_and_bad_shapes():
    chain = load_robot().chain
    q = RNG.normal(size=(7, 3))
    batch = geometric_jacobian(chain, q, 2)
    for k in range(len(q)):
        np.testing.assert_array_equal(batch[k], geometric_jacobian(chain, q[k], 2))
    with pytest.raises(ValueError, match=r'q must have shape \(3,\) or \(N, 3\)'):
        geometric_jacobian(chain, np.zeros(4))
    with pytest.raises(ValueError, match='link must be 1..3'):
        geometric_jacobian(chain, np.zeros(3), 0)


@pytest.mark.parametrize('frame, reference', [('world', pin.LOCAL_WORLD_ALIGNED),
                                              ('local', pin.LOCAL)])
def test_model_jacobian_equals_pinocchio_frame_jacobian(frame, reference):
    robot = load_urdf(UR5, gravity=(0, 0, -9.81))
    model = pinocchio_model(UR5, (0, 0, -9.81))
    data = model.createData()
    frame_id = model.getFrameId(robot.tip_link)
    q = RNG.uniform(-np.pi, np.pi, (30, robot.dof))
    batch = robot.jacobian(q, frame=frame)
    assert batch.shape == (30, 6, robot.dof)
    for k in range(len(q)):
        theirs = pin.computeFrameJacobian(model, data, configuration(model, q[k]), frame_id,
                                          reference)
        np.testing.assert_allclose(batch[k], theirs, atol=1e-12)
        np.testing.assert_allclose(robot.jacobian(q[k], frame=frame), batch[k], atol=1e-14)
    assert robot.tip_link == 'wrist_3_link' and load_robot().tip_link == 'link3'
    with pytest.raises(ValueError, match="frame must be 'world' or 'local'"):
        robot.jacobian(q[0], frame='base')
