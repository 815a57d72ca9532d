"""
External torques against a simulation: Pinocchio's forward dynamics of a pushed UR5.

The arm tracks a smooth motion by computed torque (Pinocchio's own model); a
known force acts on the tip link for 0.6 s, the controller unaware of it.
The package's model and estimators only see q, q̇ and the motor torques, as
a real robot would report them.
"""

from __future__ import annotations

import numpy as np
from prr_dynamics_ros.core.effort.collision import collisions
from prr_dynamics_ros.core.effort.external import (contact_wrench, ExternalTorqueStream,
                                                   measured_total_torque)
from prr_dynamics_ros.core.effort.observer import momentum_observer, MomentumObserver
from pinocchio_sim import DT, simulate
from prr_dynamics_ros.core.dynamics.kinematics import geometric_jacobian
from prr_dynamics_ros.params.robot import load_urdf
import pytest
from urdf_oracle import UR5

PUSH = (0.7, 1.3)                       # s
FORCE = np.array([30.0, -20.0, 40.0])   # N, at the tip link origin, in the base frame
#: The motion's centre: elbow bent, wrist away from its singularities.
HOME = np.array([0.0, -1.0, 1.5, -1.0, 1.2, 0.5])


@pytest.fixture(scope='module')
def pushed_ur5():
    """Simulate 2 s of the UR5 pushed at its tip during PUSH."""
    run = simulate(UR5, (0, 0, -9.81), 2.0, HOME, np.linspace(0.2, 0.4, 6),
                   np.linspace(0.3, 0.8, 6),
                   force=lambda t: FORCE if PUSH[0] <= t < PUSH[1] else None)
    return run.t, run.q, run.qd, run.tau, run.tau_ext


def _first_order(times: np.ndarray, x: np.ndarray, gain: float) -> np.ndarray:
    """Return the exact response of K/(s + K) to x held constant over each interval."""
    out = np.zeros_like(x)
    for k in range(1, len(times)):
        decay = np.exp(-gain * (times[k] - times[k - 1]))
        out[k] = decay * out[k - 1] + (1 - decay) * x[k - 1]
    return out


def test_observer_follows_the_push_through_its_first_order_lag(pushed_ur5):
    times, q, qd, tau, tau_ext = pushed_ur5
    model = load_urdf(UR5, gravity=(0, 0, -9.81))
    terms = model.inverse_dynamics(q, qd, np.zeros_like(q))
    gain = 100.0
    estimate = momentum_observer(times, terms.mass_matrix, qd, tau, terms.coriolis,
                                 terms.gravity, terms.friction, gain)
    expected = _first_order(times, tau_ext, gain)
    peak = np.abs(tau_ext).max(axis=0)
    # what is left is the sample-and-hold of the discretisation: a few % of a step's
    # size within one sample of the push's edges, far less elsewhere
    error = np.abs(estimate - expected).max(axis=0)
    assert np.all(error <= 0.05 * peak.max()), error / peak.max()
    assert np.sqrt(np.mean((estimate - expected) ** 2)) <= 0.005 * peak.max()


def test_live_observer_equals_the_batch(pushed_ur5):
    times, q, qd, tau, _ = pushed_ur5
    model = load_urdf(UR5, gravity=(0, 0, -9.81))
    terms = model.inverse_dynamics(q, qd, np.zeros_like(q))
    batch = momentum_observer(times, terms.mass_matrix, qd, tau, terms.coriolis,
                              terms.gravity, terms.friction)
    live = MomentumObserver(model.dof)
    rows = [live.update(float(t), m.ravel().tolist(), v.tolist(), u.tolist(), c.tolist(),
                        g.tolist(), f.tolist())
            for t, m, v, u, c, g, f in zip(times, terms.mass_matrix, qd, tau, terms.coriolis,
                                           terms.gravity, terms.friction)]
    np.testing.assert_allclose(rows, batch, rtol=0, atol=1e-9 * np.abs(batch).max())


def test_direct_residual_with_exact_acceleration_is_the_external_torque(pushed_ur5):
    times, q, qd, tau, tau_ext = pushed_ur5
    model = load_urdf(UR5, gravity=(0, 0, -9.81))
    # the torque is held over each sample period, so the forward difference is the
    # interval's mean acceleration, which changes only as fast as the state does
    qdd = np.diff(qd, axis=0) / DT
    residual = model.inverse_dynamics(q[:-1], qd[:-1], qdd).torque - tau[:-1]
    np.testing.assert_allclose(residual, tau_ext[:-1], atol=2e-3 * np.abs(tau_ext).max())


def test_contact_wrench_recovers_the_applied_force(pushed_ur5):
    times, q, _, _, tau_ext = pushed_ur5
    chain = load_urdf(UR5, gravity=(0, 0, -9.81)).chain
    during = (times > PUSH[0] + 0.01) & (times < PUSH[1] - 0.01)
    wrench = contact_wrench(geometric_jacobian(chain, q[during]), tau_ext[during])
    np.testing.assert_allclose(wrench[:, :3], np.broadcast_to(FORCE, (during.sum(), 3)),
                               atol=1e-3 * np.linalg.norm(FORCE))
    np.testing.assert_allclose(wrench[:, 3:], 0.0, atol=1e-3 * np.linalg.norm(FORCE))


def test_collision_flag_only_during_the_push(pushed_ur5):
    times, _, _, _, tau_ext = pushed_ur5
    flags = collisions(tau_ext, np.full(6, 1.0))
    inside = (times >= PUSH[0]) & (times < PUSH[1])
    assert flags[inside].all() and not flags[~inside].any()
    assert not collisions(tau_ext, np.zeros(6)).any()   # 0: not watched


def test_measured_total_torque_by_effort_kind():
    gravity = np.array([1.0, -2.0, 3.0])
    effort = np.array([10.0, 20.0, 30.0])
    np.testing.assert_array_equal(measured_total_torque(effort, gravity, 'total'), effort)
    np.testing.assert_array_equal(
        measured_total_torque(effort, gravity, 'gravity_compensated'), [11.0, 18.0, 33.0])
    with pytest.raises(ValueError, match='effort kind'):
        measured_total_torque(effort, gravity, 'ignore')


@pytest.fixture(scope='module')
def pushed_throughout():
    """Simulate 4 s of the UR5 pushed at its tip all along."""
    run = simulate(UR5, (0, 0, -9.81), 4.0, HOME, np.linspace(0.2, 0.4, 6),
                   np.linspace(0.3, 0.8, 6), force=lambda t: FORCE)
    return run.t, run.q, run.qd, run.tau, run.tau_ext


@pytest.mark.parametrize('cut', ['gap', 'no effort'])
@pytest.mark.parametrize('chunks', [1, 2])
def test_offline_observer_restarts_after_a_break_as_the_live_one(pushed_throughout, cut,
                                                                 chunks):
    """
    2 s missing from the recording (or 2 s of samples without effort): the observer restarts.

    After the break the offline estimate is the live observer's after its
    reset: r = 0 at the first sample, then the lag towards the push again
    (gain 10/s: a 0.1 s time constant, so a carried-over state would show the
    whole push at once).
    """
    times, q, qd, tau, tau_ext = pushed_throughout
    model = load_urdf(UR5, gravity=(0, 0, -9.81))
    gain = 10.0
    missing = (times >= 1.0) & (times < 3.0)
    keep = ~missing if cut == 'gap' else np.ones(len(times), bool)
    effort = tau.copy()
    if cut == 'no effort':
        effort[missing] = np.nan
    stamps = np.round(times[keep] * 1e9).astype(np.int64)
    q, qd, effort, tau_ext = q[keep], qd[keep], effort[keep], tau_ext[keep]
    stream = ExternalTorqueStream(model, 'total', 'observer', gain=gain)
    edges = np.linspace(0, len(stamps), chunks + 1).astype(int)
    has, estimate = [], []
    for begin, end in zip(edges[:-1], edges[1:]):
        rows = slice(begin, end)
        dynamics = model.inverse_dynamics(q[rows], qd[rows], np.zeros_like(q[rows]))
        part = stream.push(stamps[rows], q[rows], qd[rows], dynamics, effort[rows])
        has.append(part[0])
        estimate.append(part[1])
    has, estimate = np.concatenate(has), np.concatenate(estimate)
    after = np.flatnonzero(has & (stamps >= 3.0e9))
    assert after[0] == np.flatnonzero(stamps >= 3.0e9)[0]
    first = estimate[np.searchsorted(np.flatnonzero(has), after[0])]
    push = np.linalg.norm(tau_ext[after[0]])
    assert np.linalg.norm(first) <= 0.5 * push, np.linalg.norm(first) / push
    live = MomentumObserver(model.dof, gain)   # as reset by the live pipeline at the break
    terms = model.inverse_dynamics(q, qd, np.zeros_like(q))
    expected = [live.update(stamps[k] * 1e-9, terms.mass_matrix[k].ravel().tolist(),
                            qd[k].tolist(), effort[k].tolist(), terms.coriolis[k].tolist(),
                            terms.gravity[k].tolist(), terms.friction[k].tolist())
                for k in after]
    got = estimate[np.searchsorted(np.flatnonzero(has), after)]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6 * np.abs(expected).max())
