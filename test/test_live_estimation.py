"""The live estimators of LivePipeline: the Kalman filter's gain, noise, lag and warm-up."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_discrete_lyapunov

from prr_dynamics_ros.core.effort.external import ExternalTorqueStage
from prr_dynamics_ros.core.estimation.held import HeldSamples
from prr_dynamics_ros.core.estimation.live import FloatKalman, kalman_gain
from prr_dynamics_ros.core.estimation.settings import DEFAULT_ESTIMATOR, SNAP_NOISE
from prr_dynamics_ros.core.live import LivePipeline, LiveSample
from prr_dynamics_ros.core.estimation.settings import REVOLUTE_RESOLUTION
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.core.robot.prr import report_trajectory
from prr_dynamics_ros.schema import Drop

REPO = Path(__file__).resolve().parent.parent

NAMES = ['joint1', 'joint2', 'joint3']
T0 = 1_700_000_000_000_000_000


def _transition(h):
    return np.array([[1, h, h * h / 2, h ** 3 / 6], [0, 1, h, h * h / 2], [0, 0, 1, h],
                     [0, 0, 0, 1.0]])


def test_gain_is_the_limit_of_the_kalman_recursion():
    # The Riccati recursion run to convergence, written out here (Van Loan's process noise
    # of white snap: Q_ij = s h^(7-i-j) / ((7-i-j) (3-i)! (3-j)!), states 0..3).
    h, s, sq, sv = 1e-3, 1e4, 1e-5, 0.01
    transition = _transition(h)
    process = np.array([[s * h ** (7 - i - j)
                         / ((7 - i - j) * math.factorial(3 - i) * math.factorial(3 - j))
                         for j in range(4)] for i in range(4)])
    for velocity in (True, False):
        observe = np.eye(4)[:2 if velocity else 1]
        noise = np.diag([sq ** 2, sv ** 2][:len(observe)])
        covariance = np.eye(4)
        for _ in range(20000):
            prior = transition @ covariance @ transition.T + process
            gain = prior @ observe.T @ np.linalg.inv(observe @ prior @ observe.T + noise)
            covariance = (np.eye(4) - gain @ observe) @ prior
        got = np.array(kalman_gain(h, sq, sv if velocity else None, s))
        np.testing.assert_allclose(got, gain, rtol=1e-6)


def test_kalman_noise_is_the_filter_noise_gain():
    # On a cubic (constant jerk: the model has no error) with white measurement noise the
    # estimate error e obeys e' = A e + K v, A = (I − K H) F, so its steady covariance Σ
    # solves Σ = A Σ Aᵀ + K R Kᵀ.  The measured RMS of q̈ must be √Σ₂₂ to within the spread
    # of an RMS over ~20 000 samples correlated over ~50 (±~7 %): ±25 %.
    h, count = 1e-3, 20_000
    sq, sv = 2e-5, 0.01
    estimator = FloatKalman([sq * math.sqrt(12)], [sv], [SNAP_NOISE], stamp_jitter=0)
    rng = np.random.default_rng(2)
    t = np.arange(count) * h
    q = 0.3 + 0.5 * t - 0.2 * t ** 2 + 0.05 * t ** 3
    qd = 0.5 - 0.4 * t + 0.15 * t ** 2
    qdd = -0.4 + 0.3 * t
    zq = q + sq * rng.standard_normal(count)
    zv = qd + sv * rng.standard_normal(count)
    out = [estimator.update(T0 + k * 1_000_000, [zq[k]], [zv[k]]) for k in range(count)]
    got = np.array([o[1][0] if o else np.nan for o in out])
    gain = np.array(kalman_gain(h, sq, sv, SNAP_NOISE))
    a = (np.eye(4) - gain @ np.eye(4)[:2]) @ _transition(h)
    sigma = solve_discrete_lyapunov(a, gain @ np.diag([sq ** 2, sv ** 2]) @ gain.T,
                                    method='bilinear')
    rms = np.sqrt(np.mean((got[2000:] - qdd[2000:]) ** 2))
    assert 0.75 < rms / math.sqrt(sigma[2, 2]) < 1.25


def test_kalman_response_to_a_sine_is_its_transfer_function():
    # On uniform samples the filter is linear, time-invariant: x_k = A x_{k-1} + K z_k with
    # A = (I − K H) F, so for z_k = [1, iω]·e^{iωkh} the q̈ estimate is
    # G(ω) = e₂ᵀ (I − A e^{−iωh})⁻¹ K [1, iω] against the true −ω².  The simulated 2 Hz
    # response must match it (amplitude and phase), and its lag −arg(G/−ω²)/ω ≤ 20 ms.
    h = 1e-3
    estimator = FloatKalman([REVOLUTE_RESOLUTION], [0.01], [SNAP_NOISE])
    w = 2 * math.pi * 2.0
    t = np.arange(6000) * h
    out = [estimator.update(T0 + k * 1_000_000, [math.sin(w * tk)], [w * math.cos(w * tk)])
           for k, tk in enumerate(t)]
    qdd = np.array([o[1][0] for o in out[2:]])
    body = t[2:] > 2.0
    basis = np.stack([np.sin(w * t[2:][body]), np.cos(w * t[2:][body])], 1)
    (s, c), *_ = np.linalg.lstsq(basis, qdd[body] / -(w * w), rcond=None)
    measured = complex(s, c)  # relative response: amplitude and phase lead
    gain = np.array(kalman_gain(h, estimator.position_noise[0], 0.01, SNAP_NOISE))
    a = (np.eye(4) - gain @ np.eye(4)[:2]) @ _transition(h)
    response = (np.linalg.solve(np.eye(4) - a * np.exp(-1j * w * h), gain @ [1.0, 1j * w])[2]
                / -(w * w))
    assert abs(measured - response) < 1e-3
    assert 0.0 < -np.angle(response) / w < 0.020


def test_kalman_pipeline_warm_up_restarts_and_bad_samples():
    model = load_robot()
    pipeline = LivePipeline(model, max_gap=0.01, estimator=DEFAULT_ESTIMATOR)
    assert pipeline.estimator == 'kalman'
    step = 1_000_000
    q, qd = (0.1, 0.2, 0.3), (1.0, 2.0, 3.0)
    results = [pipeline.process(k * step, NAMES, q, qd) for k in range(1, 5)]
    assert results[:2] == [None, None] and all(isinstance(r, LiveSample)
                                               for r in results[2:])
    assert pipeline.process(5 * step, NAMES, q, (0.0, 1e200, 0.0)) == Drop.NOT_FINITE_RESULT
    # the bad sample is in the filter's state: it restarts (2 warm-up samples)
    assert [pipeline.process(k * step, NAMES, q, qd) is None for k in (6, 7, 8)] == [
        True, True, False]
    # without velocities: 4 warm-up samples (the finite-difference start), then filtered
    outputs = [pipeline.process((9 + k) * step, NAMES, q, ()) for k in range(6)]
    assert [o is None for o in outputs] == [True] * 4 + [False] * 2
    assert pipeline.restarts == 1 and pipeline.warming == 2 + 2 + 4
    np.testing.assert_allclose(outputs[-1].qd, 0.0, atol=1e-9)
    np.testing.assert_allclose(outputs[-1].qdd, 0.0, atol=1e-6)


def test_kalman_period_change_derives_the_gain_again():
    estimator = FloatKalman([1e-5], [0.01], [SNAP_NOISE])
    stamp = T0
    for k in range(400):
        stamp += 1_000_000 if k < 200 else 4_000_000  # 1 kHz, then 250 Hz
        estimator.update(stamp, [0.0], [0.0])
        if k == 199:
            assert estimator.period == pytest.approx(1e-3)
    assert estimator.period == pytest.approx(4e-3, rel=0.25)


@pytest.mark.parametrize('estimator, bound', [('kalman', 0.03), ('finite_difference', 0.005)])
def test_clean_report_trajectory_after_warm_up(estimator, bound):
    # the report's trajectory with exact velocities: maximum error after 0.3 s
    model = load_robot()
    pipeline = LivePipeline(model, estimator=estimator)
    t = np.arange(0.0, 2 * math.pi, 1e-3)
    q, qd, qdd = report_trajectory(t)
    exact = model.inverse_dynamics(q, qd, qdd).torque
    peak = np.abs(exact).max(0)
    worst = np.zeros(3)
    for k in range(len(t)):
        result = pipeline.process(T0 + k * 1_000_000, NAMES, q[k].tolist(), qd[k].tolist())
        if result is not None and t[k] >= 0.3:
            worst = np.maximum(worst, np.abs(np.array(result.terms['torque']) - exact[k]))
    assert np.all(worst / peak <= bound), worst / peak


@pytest.mark.parametrize('hole', [0.02, 0.2])
def test_kalman_restarts_after_lost_messages(hole):
    # Holes shorter than max_gap (messages lost under load, seen over DDS): extrapolating
    # the state over them and the period drift that followed gave torques 10-1000 times
    # the peak; the state is re-seeded instead (q̈ held over the hole, so the first
    # torques after it are off by what q̈ changed, within the peak) and is back within the
    # clean bound 0.3 s on, with no output lost.
    model = load_robot()
    pipeline = LivePipeline(model, estimator='kalman')
    t = np.arange(0.0, 2 * math.pi, 1e-3)
    q, qd, qdd = report_trajectory(t)
    exact = model.inverse_dynamics(q, qd, qdd).torque
    peak = np.abs(exact).max(0)
    holes = [(1.0 + 1.5 * i, 1.0 + 1.5 * i + hole) for i in range(3)]
    worst, settled = np.zeros(3), np.zeros(3)
    for k in range(len(t)):
        if any(begin <= t[k] < end for begin, end in holes):
            continue
        result = pipeline.process(T0 + k * 1_000_000, NAMES, q[k].tolist(), qd[k].tolist())
        if result is not None:
            error = np.abs(np.array(result.terms['torque']) - exact[k])
            worst = np.maximum(worst, error)
            if t[k] >= 0.3 and not any(end <= t[k] < end + 0.3 for _, end in holes):
                settled = np.maximum(settled, error)
    assert pipeline.restarts == 0 and pipeline.warming == 2   # no new warm-up
    assert np.all(worst / peak <= 1.5), worst / peak
    assert np.all(settled / peak <= 0.03), settled / peak


def test_acceleration_cutoff_filters_the_kalman_output():
    model = load_robot()
    rng = np.random.default_rng(3)
    plain = LivePipeline(model, estimator='kalman')
    filtered = LivePipeline(model, acceleration_cutoff=5.0, estimator='kalman')
    out = {id(plain): [], id(filtered): []}
    for k in range(3000):
        qd = (0.01 * rng.standard_normal(3)).tolist()
        for pipeline in (plain, filtered):
            result = pipeline.process(T0 + k * 1_000_000, NAMES, [0.0, 0.0, 0.0], qd)
            if result is not None and k > 500:
                out[id(pipeline)].append(result.qdd)
    assert np.std(out[id(filtered)]) < 0.5 * np.std(out[id(plain)])


@pytest.mark.parametrize('kwargs, match', [
    ({'estimator': 'magic'}, 'estimator must be one of'),
    ({'estimator': 'finite_difference', 'snap_noise': 1.0}, 'no options'),
    ({'snap_noise': 1.0}, 'no options'),
    ({'estimator': 'kalman', 'bogus': 1.0}, 'unknown kalman options'),
    ({'estimator': 'kalman', 'snap_noise': -1.0}, 'snap_noise'),
    ({'estimator': 'kalman', 'position_resolution': [1e-5, 1e-5]}, 'position_resolution'),
    ({'estimator': 'kalman', 'stamp_jitter': math.nan}, 'stamp_jitter'),
])
def test_bad_live_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LivePipeline(load_robot(), **kwargs)


FIRST_SAMPLES = '''
import sys
sys.path.insert(0, {repo!r})
from prr_dynamics_ros.core.estimation.live import FloatKalman
kalman = FloatKalman([1e-4] * 7, [0.01] * 7, [1e4] * 7)
before = set(sys.modules)
estimates = [kalman.update(k * 1_000_000, [0.001 * k] * 7, [1.0] * 7) for k in range(1, 20)]
assert estimates[-1] is not None
print(sorted(set(sys.modules) - before))
'''


def test_the_kalman_filters_first_samples_import_nothing():
    # The gains are solved at the first samples (scipy's DARE solver): what that needs is
    # imported when the filter is made, at the node's start, not in the callback of the
    # first message (0.16 s there).
    out = subprocess.run([sys.executable, '-c', FIRST_SAMPLES.format(repo=str(REPO))],
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == '[]'


def _held_stream(fraction: float, seed: int = 3):
    """Return the report trajectory with a ``fraction`` of messages repeating the one before."""
    t = np.arange(0.0, 2 * math.pi, 1e-3)
    q, qd, qdd = report_trajectory(t)
    sent_q, sent_qd = q.copy(), qd.copy()
    repeat = np.flatnonzero(np.random.default_rng(seed).random(len(t)) < fraction)
    for k in repeat[repeat > 0]:    # in order: a run of held samples repeats one sample
        sent_q[k], sent_qd[k] = sent_q[k - 1], sent_qd[k - 1]
    held = np.zeros(len(t), bool)
    held[repeat[repeat > 0]] = True
    return t, q, qd, qdd, sent_q, sent_qd, held


@pytest.mark.parametrize('estimator, bound', [('kalman', 0.03), ('finite_difference', 0.02)])
@pytest.mark.parametrize('velocities', [True, False])
def test_held_samples_are_dropped_not_taken_as_a_stop(estimator, bound, velocities):
    # A driver that re-sends its last values on a new stamp when no new ones came: taken as
    # measurements, each such sample is a stop and a restart of the motion (torque errors of
    # 150-400 % of the peak with the Kalman filter).  A sample whose values all equal the
    # sample's before while the joints move is dropped ('held sample'); the others keep the
    # clean bound of test_clean_report_trajectory_after_warm_up (the differences: the O(h)
    # of the double difference over the uneven steps around a dropped sample).
    model = load_robot()
    t, q, qd, qdd, sent_q, sent_qd, held = _held_stream(0.03)
    exact = model.inverse_dynamics(q, qd, qdd).torque
    peak = np.abs(exact).max(0)
    pipeline = LivePipeline(model, estimator=estimator)
    worst, dropped = np.zeros(3), []
    for k in range(len(t)):
        result = pipeline.process(T0 + k * 1_000_000, NAMES, sent_q[k].tolist(),
                                  sent_qd[k].tolist() if velocities else [])
        if result is Drop.HELD:
            dropped.append(k)
        elif result is not None and t[k] >= 0.3:
            worst = np.maximum(worst, np.abs(np.array(result.terms['torque']) - exact[k]))
    moving = held & (np.abs(qd).max(1) * 1e-3 > 3 * REVOLUTE_RESOLUTION)
    assert set(np.flatnonzero(moving)) <= set(dropped) <= set(np.flatnonzero(held))
    assert pipeline.dropped[Drop.HELD] == len(dropped) > 100
    assert np.all(worst / peak <= bound), worst / peak


def test_repeated_values_at_rest_or_slow_are_not_held_samples():
    # At rest, or slower than an encoder count per period, equal values are what the
    # encoders read: every sample is used.  A joint that stops dead between two samples
    # loses at most a few samples (HELD_LIMIT) before its stop is taken.
    model = load_robot()
    pipeline = LivePipeline(model, estimator='kalman')
    quantum = REVOLUTE_RESOLUTION
    for k in range(2000):
        slow = quantum * math.floor(0.4 * k)     # 0.4 encoder counts per period
        pipeline.process(T0 + k * 1_000_000, NAMES, [0.5, slow, 0.1], [])
    assert pipeline.dropped[Drop.HELD] == 0 and pipeline.processed == 2000 - 4   # warm-up
    stop = LivePipeline(model, estimator='kalman')
    for k in range(2000):
        position = 0.5 * min(k, 1000) * 1e-3          # 0.5 rad/s, then stopped dead
        stop.process(T0 + k * 1_000_000, NAMES, [position, 0.0, 0.0], [])
    assert 1 <= stop.dropped[Drop.HELD] <= 3
    assert stop.processed == 2000 - 4 - stop.dropped[Drop.HELD]


def test_offline_held_samples_are_the_live_ones():
    # One rule, two forms: the live pipeline's (one sample at a time) and HeldSamples'
    # (vectorised, over chunks of any size).  A stream with every case: held runs of 1-5
    # while moving, slow quantised motion, a dead stop, a long gap, velocities that come
    # and go, efforts repeated or not.
    model = load_robot()
    rng = np.random.default_rng(11)
    quantum = REVOLUTE_RESOLUTION
    count = 6000
    t = np.cumsum(rng.uniform(0.8e-3, 1.2e-3, count))
    t[3000:] += 0.7                                    # a gap longer than max_gap (0.5 s)
    speed = np.where(t < 2.0, 1.0, np.where(t < 4.0, 0.02, 0.0))   # moving, slow, stopped
    q = quantum * np.floor(np.cumsum(speed * np.diff(t, prepend=0.0))[:, None]
                           * [[1.0, -0.5, 2.0]] / quantum)
    qd = np.repeat(speed[:, None], 3, axis=1)
    effort = rng.normal(size=(count, 3))
    starts = np.flatnonzero(rng.random(count) < 0.03)
    for start, length in zip(starts, rng.integers(1, 6, len(starts))):
        for k in range(max(start, 1), min(start + length, count)):
            q[k], qd[k], effort[k] = q[k - 1], qd[k - 1], effort[k - 1]
    has = (np.arange(count) // 700) % 3 != 2            # velocities come and go
    with_effort = (np.arange(count) // 900) % 4 != 3
    stamps = (T0 + np.round(t * 1e9)).astype(np.int64)
    stage = ExternalTorqueStage(model, 'total', 'direct')
    pipeline = LivePipeline(model, estimator='kalman', external=stage,
                            position_resolution=quantum)
    live = np.array([pipeline.process(int(stamps[k]), NAMES, q[k].tolist(),
                                      qd[k].tolist() if has[k] else [],
                                      effort[k].tolist() if with_effort[k] else [])
                     is Drop.HELD for k in range(count)])
    marker = HeldSamples([quantum] * 3, max_gap=0.5)
    cuts = np.sort(rng.choice(np.arange(1, count), 40, replace=False))
    offline = np.concatenate([
        marker.mark(stamps[a:b], q[a:b], qd[a:b], has[a:b],
                    np.where(with_effort[a:b, None], effort[a:b], np.nan))
        for a, b in zip([0, *cuts], [*cuts, count])])
    assert live.sum() > 100 and np.count_nonzero(speed == 0.02) > 1000
    np.testing.assert_array_equal(offline, live)
