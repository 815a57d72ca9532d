"""τ, every term and B(q) against two independent oracles: a Lagrangian and Pinocchio."""

import importlib.util
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pytest

from oracles import (config_of, DEFAULTS, lagrange_prr, pinocchio_prr, random_parameters,
                     random_states)
from urdf_oracle import configuration, PANDA, PANDA_FINGERS, pinocchio_model
from prr_dynamics_ros import load_robot
from prr_dynamics_ros.core.dynamics.rnea import rnea_recursion
from prr_dynamics_ros.params.robot import load_urdf

CASES = [pytest.param(DEFAULTS, id='report-parameters'),
         pytest.param(random_parameters(7), id='random-parameters')]


@pytest.mark.parametrize('params', CASES)
def test_matches_lagrangian(params):
    model = load_robot(config_of(params))
    q, qd, qdd = random_states(1000, seed=1)
    tau, inertia, coriolis, gravity, mass = lagrange_prr(q, qd, qdd, params)
    got = model.inverse_dynamics(q, qd, qdd)
    for name, expected in [('torque', tau), ('inertia', inertia), ('coriolis', coriolis),
                           ('gravity', gravity), ('mass_matrix', mass)]:
        np.testing.assert_allclose(getattr(got, name), expected, rtol=0, atol=1e-9,
                                   err_msg=name)


@pytest.mark.parametrize('params', CASES)
def test_matches_pinocchio(params):
    import pinocchio as pin

    pmodel = pinocchio_prr(params)
    data = pmodel.createData()
    model = load_robot(config_of(params))
    q, qd, qdd = random_states(1000, seed=2)
    got = model.inverse_dynamics(q, qd, qdd)
    for k in range(len(q)):
        tau = pin.rnea(pmodel, data, q[k], qd[k], qdd[k])
        mass = pin.crba(pmodel, data, q[k])
        mass = np.triu(mass) + np.triu(mass, 1).T
        gravity = pin.computeGeneralizedGravity(pmodel, data, q[k])
        nle = pin.nonLinearEffects(pmodel, data, q[k], qd[k])
        np.testing.assert_allclose(got.torque[k], tau, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.mass_matrix[k], mass, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.gravity[k], gravity, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.coriolis[k], nle - gravity, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.inertia[k], mass @ qdd[k], rtol=0, atol=1e-9)


@pytest.mark.parametrize('arm', ['prr', 'prr-random-parameters', 'panda'])
def test_torque_against_one_newton_euler_pass_and_pinocchio_rnea(arm):
    # The kernels give τ as B·q̈ + C·q̇ + G (+ friction). Here it meets one full
    # RNEA(q, q̇, q̈) with gravity: the recursion itself, run on arrays, and
    # pinocchio.rnea, sample by sample.
    import pinocchio as pin

    if arm == 'panda':
        model = load_urdf(PANDA, fixed_joints=PANDA_FINGERS)
        pmodel = pinocchio_model(PANDA, model.chain.gravity, locked=PANDA_FINGERS)
    else:
        params = random_parameters(8) if arm == 'prr-random-parameters' else DEFAULTS
        model, pmodel = load_robot(config_of(params)), pinocchio_prr(params)
    rng = np.random.default_rng(3)
    q, qd, qdd = (rng.uniform(-3.0, 3.0, (2000, model.dof)) for _ in range(3))
    got = model.inverse_dynamics(q, qd, qdd)
    torque = got.torque - got.friction
    chain = model.chain
    direct = np.stack(rnea_recursion(chain, q.T, qd.T, qdd.T, tuple(chain.gravity)), axis=1)
    np.testing.assert_allclose(torque, direct, rtol=0, atol=1e-9)
    data = pmodel.createData()
    expected = np.array([pin.rnea(pmodel, data, configuration(pmodel, q[k]), qd[k], qdd[k])
                         for k in range(len(q))])
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-9)


def test_the_oracles_are_installed_and_declared():
    # The oracles are test dependencies: missing, the suite fails instead of skipping.
    for module in ('pinocchio', 'sympy'):
        assert importlib.util.find_spec(module), (
            f'{module} is missing: pip install -r requirements-test.txt')
    assert PANDA.is_file(), 'example-robot-data is missing: pip install -r requirements-test.txt'
    package = ElementTree.parse(Path(__file__).resolve().parent.parent / 'package.xml')
    declared = {e.text for e in package.getroot().findall('test_depend')}
    assert {'pinocchio', 'example-robot-data'} <= declared
    assert 'python3-sympy' in declared | {e.text for e in package.getroot().findall('exec_depend')}
