"""The public API: shapes, batch against single samples, friction, input checks."""

import numpy as np
import pytest

from oracles import config_of, DEFAULTS, random_states
from prr_dynamics_ros import Dynamics, load_robot
from prr_dynamics_ros.core.dynamics.kernels import CHUNK
from prr_dynamics_ros.core.robot.prr import report_trajectory


def test_joint_names_and_dof():
    model = load_robot()
    assert model.joint_names == ['joint1', 'joint2', 'joint3']
    assert model.dof == 3


def test_single_sample_shapes():
    d = load_robot().inverse_dynamics([0.1, 0.2, 0.3], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    assert isinstance(d, Dynamics)
    for name in Dynamics.TERMS:
        assert getattr(d, name).shape == (3,)
    assert d.mass_matrix.shape == (3, 3)


def test_batch_equals_single_samples_across_chunks():
    model = load_robot()
    count = CHUNK + 37  # more than one chunk
    q, qd, qdd = random_states(count, seed=20)
    batch = model.inverse_dynamics(q, qd, qdd)
    for name in (*Dynamics.TERMS, 'mass_matrix'):
        assert getattr(batch, name).shape[0] == count
    assert batch.torque.shape == (count, 3) and batch.mass_matrix.shape == (count, 3, 3)
    for k in (0, 1, CHUNK - 1, CHUNK, count - 1):
        single = model.inverse_dynamics(q[k], qd[k], qdd[k])
        for name in (*Dynamics.TERMS, 'mass_matrix'):
            np.testing.assert_allclose(getattr(batch, name)[k], getattr(single, name),
                                       rtol=1e-13, atol=1e-12, err_msg=name)


def test_inputs_are_not_modified_and_lists_accepted():
    model = load_robot()
    q, qd, qdd = random_states(10, seed=21)
    copies = [a.copy() for a in (q, qd, qdd)]
    model.inverse_dynamics(q, qd, qdd)
    for original, copy in zip((q, qd, qdd), copies):
        np.testing.assert_array_equal(original, copy)
    from_lists = model.inverse_dynamics(q.tolist(), qd.tolist(), qdd.tolist())
    np.testing.assert_array_equal(from_lists.torque, model.inverse_dynamics(q, qd, qdd).torque)


@pytest.mark.parametrize('shapes', [((3,), (3,), (2,)), ((4, 3), (4, 3), (3,)),
                                    ((2,), (2,), (2,)), ((1, 2, 3),) * 3])
def test_bad_shapes_are_rejected_clearly(shapes):
    with pytest.raises(ValueError, match=r'q, qd and qdd must all have shape \(3,\)'):
        load_robot().inverse_dynamics(*(np.zeros(s) for s in shapes))


def test_friction_is_its_own_term_and_zero_by_default():
    q, qd, qdd = random_states(200, seed=22)
    plain = load_robot().inverse_dynamics(q, qd, qdd)
    np.testing.assert_array_equal(plain.friction, 0.0)
    config = config_of(DEFAULTS)
    viscous, coulomb = np.array([2.0, 0.5, 0.25]), np.array([10.0, 3.0, 1.0])
    config['friction'] = {'viscous': viscous.tolist(), 'coulomb': coulomb.tolist()}
    rubbed = load_robot(config).inverse_dynamics(q, qd, qdd)
    expected = viscous * qd + coulomb * np.sign(qd)
    np.testing.assert_allclose(rubbed.friction, expected, rtol=1e-15)
    np.testing.assert_allclose(rubbed.torque, plain.torque + expected, rtol=0, atol=1e-9)
    for name in ('inertia', 'coriolis', 'gravity', 'mass_matrix'):
        np.testing.assert_array_equal(getattr(rubbed, name), getattr(plain, name))
    single = load_robot(config).inverse_dynamics(q[0], qd[0], qdd[0])
    np.testing.assert_allclose(single.friction, expected[0], rtol=1e-15)


def test_report_trajectory_derivatives():
    t = np.linspace(0.0, 7.0, 7001)
    q, qd, qdd = report_trajectory(t)
    np.testing.assert_allclose(q[:, 0], np.sin(t))
    np.testing.assert_allclose(q[:, 1], np.cos(2 * t))
    np.testing.assert_allclose(q[:, 2], np.sin(3 * t))
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[1:-1], qd[1:-1], atol=1e-4)
    np.testing.assert_allclose(np.gradient(qd, t, axis=0)[1:-1], qdd[1:-1], atol=1e-3)
