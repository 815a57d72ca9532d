"""The physical sanity facts of the model specification (necessary, not sufficient)."""

import math

import numpy as np

from oracles import config_of, DEFAULTS, random_states
from prr_dynamics_ros import load_robot

ZERO = np.zeros(3)


def test_mass_matrix_symmetric_positive_definite_and_b11_constant():
    q, _, _ = random_states(2000, seed=10, scale=10.0)
    mass = load_robot().inverse_dynamics(q, np.zeros_like(q), np.zeros_like(q)).mass_matrix
    np.testing.assert_allclose(mass, np.swapaxes(mass, 1, 2), rtol=0, atol=1e-12)
    assert np.linalg.eigvalsh(mass).min() > 0.0
    np.testing.assert_allclose(mass[:, 0, 0], 150.0, rtol=0, atol=1e-12)


def test_gravity_hanging_is_zero():
    for d1 in (-2.0, 0.0, 0.7):
        gravity = load_robot().inverse_dynamics([d1, 0.0, 0.0], ZERO, ZERO).gravity
        np.testing.assert_allclose(gravity, 0.0, atol=1e-12)


def test_gravity_horizontal_arm():
    gravity = load_robot().inverse_dynamics([0.3, math.pi / 2, 0.0], ZERO, ZERO).gravity
    # G2 = g (m2 lc2 + m3 (a2 + lc3)) = 9.81 (25 + 75); G3 = g m3 lc3 = 9.81 * 25.
    np.testing.assert_allclose(gravity, [0.0, 981.0, 245.25], rtol=0, atol=1e-9)


def test_joint1_feels_no_gravity():
    q, _, _ = random_states(1000, seed=11, scale=10.0)
    gravity = load_robot().inverse_dynamics(q, 0 * q, 0 * q).gravity
    np.testing.assert_allclose(gravity[:, 0], 0.0, atol=1e-9)


def _no_gravity_model():
    config = config_of(DEFAULTS)
    config['gravity'] = [0.0, 0.0, 0.0]
    return load_robot(config)


def test_kinetic_energy_conserved_without_gravity_and_torque():
    model = _no_gravity_model()
    q, qd, _ = random_states(16, seed=12, scale=1.5)

    def acceleration(q, qd):
        d = model.inverse_dynamics(q, qd, np.zeros_like(q))
        return np.linalg.solve(d.mass_matrix, -d.coriolis[..., None])[..., 0]

    def energy(q, qd):
        mass = model.inverse_dynamics(q, qd, np.zeros_like(q)).mass_matrix
        return 0.5 * np.einsum('ni,nij,nj->n', qd, mass, qd)

    start = energy(q, qd)
    dt = 1e-3
    for _ in range(2000):  # 2 s of RK4
        k1q, k1v = qd, acceleration(q, qd)
        k2q, k2v = qd + dt / 2 * k1v, acceleration(q + dt / 2 * k1q, qd + dt / 2 * k1v)
        k3q, k3v = qd + dt / 2 * k2v, acceleration(q + dt / 2 * k2q, qd + dt / 2 * k2v)
        k4q, k4v = qd + dt * k3v, acceleration(q + dt * k3q, qd + dt * k3v)
        q = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qd = qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    np.testing.assert_allclose(energy(q, qd), start, rtol=1e-8)


def test_passivity_of_the_coriolis_term():
    # q̇ᵀ(Ḃ − 2C)q̇ = 0 for the C of Christoffel symbols (and for any valid C·q̇).
    model = _no_gravity_model()
    q, qd, _ = random_states(500, seed=13)
    h = 1e-6
    zero = np.zeros_like(q)
    b_plus = model.inverse_dynamics(q + h * qd, zero, zero).mass_matrix
    b_minus = model.inverse_dynamics(q - h * qd, zero, zero).mass_matrix
    b_dot = (b_plus - b_minus) / (2 * h)
    coriolis = model.inverse_dynamics(q, qd, zero).coriolis
    lhs = np.einsum('ni,nij,nj->n', qd, b_dot, qd)
    rhs = 2 * np.einsum('ni,ni->n', qd, coriolis)
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-5 * np.abs(rhs).max())
