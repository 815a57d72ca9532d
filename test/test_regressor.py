"""
The parameters as data: π, the regressor, the friction regressor and the Coriolis matrix.

Pinocchio is the oracle (its own URDF parser, ``computeJointTorqueRegressor``,
``computeCoriolisMatrix`` and ``Inertia.toDynamicParameters``), on UR5 and the
Panda, for one sample and for batches, on the compiled and the numpy kernels.
"""

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from oracles import config_of, DEFAULTS, pinocchio_prr, random_states
from urdf_oracle import configuration, PANDA, PANDA_FINGERS, pinocchio_model, UR5
from prr_dynamics_ros import ConfigError, load_robot, load_urdf
from prr_dynamics_ros.core.codegen import compiled
from prr_dynamics_ros.core.robot import inertial
from prr_dynamics_ros.core.robot.chain import Link, with_payload

ARMS = {'ur5': (UR5, ()), 'panda': (PANDA, PANDA_FINGERS)}


@pytest.fixture(params=['compiled', 'numpy'])
def path(request, monkeypatch):
    """Run a test on the compiled kernels and on the numpy ones."""
    monkeypatch.setenv(compiled.COMPILE_ENV, '1' if request.param == 'compiled' else '0')
    return request.param


def arm(name: str):
    urdf, locked = ARMS[name]
    model = load_urdf(urdf, fixed_joints=locked)
    return model, pinocchio_model(urdf, model.chain.gravity, locked)


def states(model, count: int, seed: int):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-3, 3, (count, model.dof)), rng.normal(0, 2, (count, model.dof)),
            rng.normal(0, 5, (count, model.dof)))


@pytest.mark.parametrize('name', ARMS)
def test_inertial_parameters_are_pinocchios(name):
    model, pmodel = arm(name)
    expected = np.concatenate([pmodel.inertias[i].toDynamicParameters()
                               for i in range(1, pmodel.njoints)])
    np.testing.assert_allclose(model.inertial_parameters, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize('name', ARMS)
def test_regressor_against_pinocchio(name, path):
    model, pmodel = arm(name)
    assert model.compiled == (path == 'compiled')
    data = pmodel.createData()
    q, qd, qdd = states(model, 40, seed=2)
    batch = model.regressor(q, qd, qdd)
    assert batch.shape == (40, model.dof, 10 * model.dof)
    for k in range(len(q)):
        expected = pin.computeJointTorqueRegressor(pmodel, data, configuration(pmodel, q[k]),
                                                   qd[k], qdd[k])
        np.testing.assert_allclose(batch[k], expected, rtol=0, atol=1e-9)
        if k < 3:
            np.testing.assert_allclose(model.regressor(q[k], qd[k], qdd[k]), expected,
                                       rtol=0, atol=1e-9)
    # τ − friction = Y·π, whatever the friction
    torque = model.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(batch @ model.inertial_parameters,
                               torque.torque - torque.friction, rtol=0, atol=1e-9)


@pytest.mark.parametrize('name', ARMS)
def test_coriolis_matrix_against_pinocchio(name, path):
    model, pmodel = arm(name)
    data = pmodel.createData()
    q, qd, _ = states(model, 40, seed=3)
    batch = model.coriolis_matrix(q, qd)
    assert batch.shape == (40, model.dof, model.dof)
    for k in range(len(q)):
        expected = pin.computeCoriolisMatrix(pmodel, data, configuration(pmodel, q[k]), qd[k])
        np.testing.assert_allclose(batch[k], expected, rtol=0, atol=1e-9)
        if k < 3:
            np.testing.assert_allclose(model.coriolis_matrix(q[k], qd[k]), expected,
                                       rtol=0, atol=1e-9)


def test_coriolis_matrix_of_the_prr_skew_and_the_coriolis_term(path):
    # Independent of Pinocchio: Ḃ − 2C is skew-symmetric, with Ḃ differenced along a
    # motion, and C·q̇ is the breakdown's Coriolis term.
    model = load_robot(config_of(dict(DEFAULTS, a2=0.7, lc3=0.3, m3=12.0)))
    q, qd, _ = random_states(20, seed=4)
    c = model.coriolis_matrix(q, qd)
    np.testing.assert_allclose(np.einsum('kij,kj->ki', c, qd),
                               model.inverse_dynamics(q, qd, np.zeros_like(q)).coriolis,
                               rtol=1e-12, atol=1e-9)
    h = 1e-6
    b_dot = (model.inverse_dynamics(q + h * qd, qd, qd).mass_matrix
             - model.inverse_dynamics(q - h * qd, qd, qd).mass_matrix) / (2 * h)
    skew = b_dot - 2 * c
    np.testing.assert_allclose(skew, -np.swapaxes(skew, 1, 2), rtol=0, atol=1e-6)
    pmodel = pinocchio_prr(dict(DEFAULTS, a2=0.7, lc3=0.3, m3=12.0))
    data = pmodel.createData()
    for k in range(len(q)):
        np.testing.assert_allclose(c[k], pin.computeCoriolisMatrix(pmodel, data, q[k], qd[k]),
                                   rtol=0, atol=1e-9)


def test_friction_regressor_and_the_friction_term():
    params = dict(DEFAULTS, viscous=[0.3, 0.2, 0.1], coulomb=[1.0, 0.5, 0.25],
                  offset=[-2.0, 0.5, 1.5])
    model = load_robot(config_of(params))
    np.testing.assert_array_equal(model.friction_parameters,
                                  [0.3, 0.2, 0.1, 1.0, 0.5, 0.25, -2.0, 0.5, 1.5])
    q, qd, qdd = random_states(30, seed=5)
    qd[0] = [0.0, -1.0, 2.0]
    y = model.friction_regressor(qd)
    assert y.shape == (30, 3, 9)
    by_hand = (np.array([0.3, 0.2, 0.1]) * qd + np.array([1.0, 0.5, 0.25]) * np.sign(qd)
               + np.array([-2.0, 0.5, 1.5]))
    np.testing.assert_allclose(y @ model.friction_parameters, by_hand, rtol=1e-14)
    terms = model.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(terms.friction, by_hand, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(terms.torque, model.regressor(q, qd, qdd)
                               @ model.inertial_parameters + by_hand, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize('name', ARMS)
def test_a_model_from_parameters_shares_the_kernels(name, monkeypatch):
    # with_parameters: a new π (here with a payload's parameters added to the tip's),
    # friction and gravity, equal to the model built from the same chain the long way,
    # with the same compiled library and nothing compiled.
    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    model, _ = arm(name)
    load = Link(2.0, [0.01, -0.02, 0.05], np.diag([0.01, 0.02, 0.015]))
    pi = model.inertial_parameters
    n = model.dof
    pi[-10:] += inertial.link_parameters(load)
    friction = np.concatenate([np.full(n, 0.5), np.full(n, 1.0), np.linspace(-1, 1, n)])
    changed = model.with_parameters(pi, friction, [0.0, 1.0, -9.0])
    assert changed.kernels is model.kernels
    np.testing.assert_allclose(changed.inertial_parameters, pi, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(changed.friction_parameters, friction)
    long_way = with_payload(model.chain, load)
    long_way = replace(long_way, gravity=np.array([0.0, 1.0, -9.0]), joints=tuple(
        replace(j, damping=0.5, friction=1.0, offset=friction[2 * n + i])
        for i, j in enumerate(long_way.joints)))
    q, qd, qdd = states(model, 10, seed=6)
    got = changed.inverse_dynamics(q, qd, qdd)
    want = type(model)(long_way, compiled=False).inverse_dynamics(q, qd, qdd)
    for field in got._fields:
        np.testing.assert_allclose(getattr(got, field), getattr(want, field),
                                   rtol=1e-11, atol=1e-9, err_msg=field)


def test_bad_inputs_get_one_clear_error():
    model = load_robot()
    q = np.zeros(3)
    with pytest.raises(ValueError, match=r'regressor: the inputs must all have shape \(3,\)'):
        model.regressor(q, q, np.zeros(4))
    with pytest.raises(ValueError, match='coriolis_matrix'):
        model.coriolis_matrix(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ConfigError, match=r'shape \(30,\) \(10 per joint, 3 joints\)'):
        model.with_parameters(np.zeros(29))
    with pytest.raises(ConfigError, match='finite'):
        model.with_parameters(np.full(30, np.nan))
    bad = model.inertial_parameters
    bad[10] = -1.0   # joint2's mass
    with pytest.raises(ConfigError, match="joint 'joint2'.*mass -1 kg is not > 0"):
        model.with_parameters(bad)
    with pytest.raises(ConfigError, match='friction must be 9 finite values'):
        model.with_parameters(friction=np.zeros(8))
    with pytest.raises(ConfigError, match='viscous and Coulomb friction must be >= 0'):
        model.with_parameters(friction=[-1.0] + [0.0] * 8)
    with pytest.raises(ConfigError, match='gravity must be 3 finite values'):
        model.with_parameters(gravity=[0.0, 0.0])


def test_physical_consistency():
    # Oracle: a body made of point masses is consistent whatever they are; the checks
    # find a negative mass, an inertia about the centre of mass that is not positive
    # semidefinite, and principal moments that break the triangle inequality.
    rng = np.random.default_rng(7)
    for _ in range(50):
        masses = rng.uniform(0.1, 2.0, 6)
        points = rng.normal(0, 0.3, (6, 3))
        m = masses.sum()
        first = masses @ points
        inertia = sum(mk * (pk @ pk * np.eye(3) - np.outer(pk, pk))
                      for mk, pk in zip(masses, points))
        pi = np.array([m, *first, inertia[0, 0], inertia[0, 1], inertia[1, 1], inertia[0, 2],
                       inertia[1, 2], inertia[2, 2]])
        assert inertial.inconsistency(pi) is None
        link = inertial.link_of(pi)
        np.testing.assert_allclose(inertial.link_parameters(link), pi, rtol=1e-12, atol=1e-14)
    assert inertial.inconsistency(np.zeros(10)) is None  # massless
    negative = inertial.link_parameters(Link(1.0, [0, 0, 0], np.eye(3)))
    negative[0] = -1.0
    assert 'mass -1 kg is not > 0' in inertial.inconsistency(negative)
    assert 'triangle inequality' in inertial.inconsistency(
        inertial.link_parameters(Link(1.0, [0.1, 0, 0], np.diag([1.0, 1.0, 3.0]))))
    assert 'not positive semidefinite' in inertial.inconsistency(
        inertial.link_parameters(Link(1.0, [0, 0.2, 0], np.diag([1.0, -0.5, 1.0]))))
