"""τ, every term and B(q) against two independent oracles: a Lagrangian and Pinocchio."""

import numpy as np
import pytest

from oracles import (config_of, DEFAULTS, lagrange_prr, pinocchio_prr, random_parameters,
                     random_states)
from prr_dynamics_ros import load_robot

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
    pin = pytest.importorskip('pinocchio')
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


def test_torque_is_the_sum_of_its_terms():
    model = load_robot()
    q, qd, qdd = random_states(1000, seed=3)
    d = model.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(d.torque, d.inertia + d.coriolis + d.gravity + d.friction,
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(d.inertia, np.einsum('nij,nj->ni', d.mass_matrix, qdd),
                               rtol=0, atol=1e-9)
