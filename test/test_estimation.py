"""The derivative estimators: finite differences are second order, smoothing has its noise gain."""

import math

import numpy as np
import pytest

from prr_dynamics_ros.core.estimation.settings import OFFLINE_METHODS
from prr_dynamics_ros.core.estimation.offline import (BackwardDifference, ChunkedDerivatives,
                                                      central_difference, estimate_derivatives,
                                                      polynomial_kernels)


def _times(step, seed):
    rng = np.random.default_rng(seed)
    return np.cumsum(step * rng.uniform(0.7, 1.3, int(2.0 / step)))


def _central_error(step):
    t = _times(step, seed=1)
    x = np.stack([np.sin(3 * t), np.cos(2 * t)], axis=1)
    exact = np.stack([3 * np.cos(3 * t), -2 * np.sin(2 * t)], axis=1)
    error = np.abs(central_difference(t, x) - exact)
    return error[1:-1].max(), error[[0, -1]].max()


def test_central_difference_is_second_order_inside_and_at_the_ends():
    coarse, fine = _central_error(0.01), _central_error(0.005)
    for c, f in zip(coarse, fine):
        assert 3.0 < c / f < 5.5  # halving dt divides the error by ~4


def test_central_difference_exact_on_quadratics_and_shapes():
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.6])
    np.testing.assert_allclose(central_difference(t, 2 * t ** 2 - t), 4 * t - 1, atol=1e-12)
    assert central_difference(t, np.zeros((5, 3))).shape == (5, 3)


@pytest.mark.parametrize('t, x, message', [
    ([0.0, 1.0], [0.0, 1.0], 'at least 3 samples'),
    ([0.0, 1.0, 1.0], [0.0, 1.0, 2.0], 'strictly increasing'),
    ([0.0, 1.0, 2.0], [0.0, 1.0], 'one row per time'),
])
def test_central_difference_rejects_bad_input(t, x, message):
    with pytest.raises(ValueError, match=message):
        central_difference(t, x)


def _backward_error(step):
    estimator = BackwardDifference()
    worst = 0.0
    for t in _times(step, seed=2):
        derivative = estimator.update(t, np.array([math.sin(3 * t)]))
        if derivative is not None:
            worst = max(worst, abs(derivative[0] - 3 * math.cos(3 * t)))
    return worst


def test_backward_difference_is_second_order():
    assert 3.0 < _backward_error(0.01) / _backward_error(0.005) < 5.5


def test_backward_difference_warm_up_gap_and_order():
    estimator = BackwardDifference(max_gap=0.05)
    line = [estimator.update(t, np.array([2.0 * t])) for t in (0.0, 0.01, 0.02, 0.03)]
    assert line[0] is None and line[1] is None
    np.testing.assert_allclose(line[2], [2.0])
    np.testing.assert_allclose(line[3], [2.0])
    assert estimator.update(0.2, np.array([0.4])) is None  # gap: restart
    assert estimator.update(0.21, np.array([0.42])) is None
    np.testing.assert_allclose(estimator.update(0.22, np.array([0.44])), [2.0])
    with pytest.raises(ValueError, match='does not increase'):
        estimator.update(0.22, np.array([0.44]))


def test_low_pass_filter_reduces_noise():
    rng = np.random.default_rng(3)
    t = np.arange(2000) * 1e-3
    noisy = 1e-4 * rng.standard_normal(t.size)
    raw, filtered = BackwardDifference(), BackwardDifference(cutoff=20.0)
    out_raw = [raw.update(ti, np.array([xi])) for ti, xi in zip(t, noisy)][2:]
    out_filtered = [filtered.update(ti, np.array([xi])) for ti, xi in zip(t, noisy)][2:]
    assert np.std(out_filtered) < 0.2 * np.std(out_raw)


@pytest.mark.parametrize('kwargs', [{'max_gap': 0.0}, {'cutoff': -1.0}, {'cutoff': math.inf}])
def test_bad_estimator_settings(kwargs):
    with pytest.raises(ValueError):
        BackwardDifference(**kwargs)


# --- offline smoothing: ChunkedDerivatives / estimate_derivatives -----------------------

T0 = 1_700_000_000_000_000_000


def _sine(t, freq=0.5, amplitude=1.0):
    w = 2 * np.pi * freq
    return (amplitude * np.sin(w * t), amplitude * w * np.cos(w * t),
            -amplitude * w * w * np.sin(w * t))


def test_local_polynomial_noise_is_the_kernel_gain():
    # On uniform stamps the grid is the stamps, so q̈ is the FIR filter k applied to q.  For
    # white position noise of σ the error is then σ·‖k‖₂ (bias of a degree-5 fit on a 0.5 Hz
    # sine: ~(ωh)⁶ ≈ 1e-6 of the peak, nothing beside it).  The RMS over N samples of noise
    # correlated over the 161-sample window has a relative spread of about 1/√(2N/161) ≈ 9 %
    # for N = 10 000, so ±30 % is a 3-σ band.
    period = 1e-3
    count = 10_000
    stamps = T0 + np.arange(count) * 1_000_000
    t = np.arange(count) * period
    q, qd, qdd = _sine(t)
    sigma = 1e-4
    noisy = q + sigma * np.random.default_rng(4).standard_normal(count)
    _, estimate = estimate_derivatives(stamps, noisy[:, None])
    kernels = polynomial_kernels([80], 161, 5, 0.0, period)
    gains = np.linalg.norm(kernels[0, :, 0], axis=1)  # q̇ and q̈ from positions
    inner = slice(200, -200)
    rms = np.sqrt(np.mean((estimate[inner, 0] - qdd[inner]) ** 2))
    assert 0.7 < rms / (sigma * gains[1]) < 1.3
    velocity, _ = estimate_derivatives(stamps, noisy[:, None])
    rms = np.sqrt(np.mean((velocity[inner, 0] - qd[inner]) ** 2))
    assert 0.7 < rms / (sigma * gains[0]) < 1.3


def test_local_polynomial_on_irregular_stamps_drops_and_ends():
    # Exact values on irregular true times (±30 %, 1 % dropped): what is left is the cubic
    # interpolation onto the grid (~(ω dt)⁴ ≈ 1e-9 of the signal) and the fit's bias, largest
    # at the ends where the window is one-sided: (ωh)⁶/6! with h = 0.16 s, ω = π: 1e-6 of the
    # peak.  1e-4 of the peak bounds both with room.
    rng = np.random.default_rng(5)
    steps = rng.integers(700_000, 1_300_000, 6000)
    stamps = T0 + np.cumsum(steps)
    stamps = stamps[rng.random(len(stamps)) > 0.01]
    t = (stamps - T0) * 1e-9
    q, qd, qdd = _sine(t)
    for measured in (True, False):
        velocity, acceleration = estimate_derivatives(stamps, q[:, None],
                                                      qd[:, None] if measured else None)
        assert np.abs(acceleration[:, 0] - qdd).max() < 1e-4 * np.abs(qdd).max()
        assert np.abs(velocity[:, 0] - qd).max() < 1e-4 * np.abs(qd).max()


def test_gaps_split_segments_and_short_segments():
    rng = np.random.default_rng(6)
    a = T0 + np.arange(1000) * 1_000_000
    b = a[-1] + 600_000_000 + np.arange(40) * 1_000_000  # after a gap > 0.5 s: 40 samples
    c = b[-1] + 700_000_000 + np.arange(2) * 1_000_000  # two isolated samples
    d = c[-1] + 900_000_000 + np.arange(1500) * 1_000_000
    stamps = np.concatenate([a, b, c, d])
    q = rng.normal(size=(len(stamps), 2))
    parts = [slice(0, 1000), slice(1000, 1040), slice(1040, 1042), slice(1042, None)]
    # a quadratic on the 40-sample segment, fitted exactly by the short-segment polynomial
    tb = (b - b[0]) * 1e-9
    q[parts[1]] = np.stack([3 * tb ** 2 - tb, -tb ** 2], axis=1) + 5.0
    estimator = ChunkedDerivatives(2)
    estimator.push(stamps, q, np.zeros_like(q), np.zeros(len(stamps), bool))
    _, qd, qdd = estimator.pop(final=True)
    assert estimator.isolated == 2 and estimator.pending == 0
    for part, times in zip(parts, (a, b, c, d)):
        if part == parts[2]:
            slope = (q[1041] - q[1040]) / 1e-3
            np.testing.assert_allclose(qd[part], [slope, slope])
            assert not qdd[part].any()
            continue
        alone_qd, alone_qdd = estimate_derivatives(times, q[part])
        np.testing.assert_array_equal(qdd[part], alone_qdd)
        np.testing.assert_array_equal(qd[part], alone_qd)
    np.testing.assert_allclose(qdd[parts[1]], [[6.0, -2.0]] * 40, atol=1e-6)
    np.testing.assert_allclose(qd[parts[1]], np.stack([6 * tb - 1, -2 * tb], 1), atol=1e-8)


@pytest.mark.parametrize('method', OFFLINE_METHODS)
def test_chunked_equals_one_pass(method):
    rng = np.random.default_rng(7)
    count = 6000
    stamps = T0 + np.cumsum(rng.integers(900_000, 1_100_000, count))
    stamps[3000:] += 2 * 10**9  # a gap
    t = (stamps - T0) * 1e-9
    q = np.stack([np.sin(t), np.cos(3 * t), 0.1 * t], 1) + 1e-5 * rng.normal(size=(count, 3))
    qd = np.stack([np.cos(t), -3 * np.sin(3 * t), 0.1 + 0 * t], 1)
    measured = np.ones(count, bool)
    measured[4500:] = False  # a switch to positions only
    one = ChunkedDerivatives(3, method=method)
    one.push(stamps, q, qd, measured)
    expected = one.pop(final=True)
    chunked = ChunkedDerivatives(3, method=method)
    parts = []
    edges = np.unique(np.concatenate([[0, count], rng.integers(0, count, 70)]))
    for begin, end in zip(edges[:-1], edges[1:]):
        chunked.push(stamps[begin:end], q[begin:end], qd[begin:end], measured[begin:end])
        parts.append(chunked.pop())
        assert chunked.pending <= (end + 400 if method == 'local_polynomial' else end)
    parts.append(chunked.pop(final=True))
    assert chunked.pending == 0
    for k, want in enumerate(expected):
        got = np.concatenate([p[k] for p in parts])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * max(1.0, np.abs(want).max()))


def test_finite_difference_method_is_todays_central_difference():
    # what process_bag computed before issue 10 (its own class, now this method)
    rng = np.random.default_rng(11)
    count = 500
    stamps = np.cumsum(rng.integers(500_000, 1_500_000, count)) + 10**18
    q = rng.normal(size=(count, 2))
    qd_measured = rng.normal(size=(count, 2))
    measured = rng.random(count) < 0.7
    t = (stamps - stamps[0]) * 1e-9
    qd = np.where(measured[:, None], qd_measured, central_difference(t, q))
    qdd = central_difference(t, qd)
    derivatives = ChunkedDerivatives(2, method='finite_difference', max_gap=math.inf)
    parts = []
    edges = np.unique(np.concatenate([[0, count], rng.integers(0, count, 60)]))
    for begin, end in zip(edges[:-1], edges[1:]):
        derivatives.push(stamps[begin:end], q[begin:end], qd_measured[begin:end],
                         measured[begin:end])
        parts.append(derivatives.pop())
    parts.append(derivatives.pop(final=True))
    for k, expected in enumerate((q, qd, qdd)):
        np.testing.assert_array_equal(np.concatenate([p[k] for p in parts]), expected)


def test_velocities_are_fused_when_positions_are_coarse():
    # 10-bit positions (σ_q = 6e-3/√12 = 1.8e-3 rad) and σ_v = 0.01 rad/s: the q̇ samples
    # carry most of the information on q̈, so fusing them must beat positions alone.
    rng = np.random.default_rng(8)
    stamps = T0 + np.arange(8000) * 1_000_000
    t = np.arange(8000) * 1e-3
    q, qd, qdd = _sine(t, freq=1.0)
    resolution = 2 * np.pi / 2 ** 10
    coarse = (np.round(q / resolution) * resolution)[:, None]
    noisy = (qd + 0.01 * rng.standard_normal(len(t)))[:, None]
    fused = estimate_derivatives(stamps, coarse, noisy, position_resolution=resolution)[1]
    alone = estimate_derivatives(stamps, coarse, position_resolution=resolution)[1]
    error = [np.sqrt(np.mean((x[:, 0] - qdd) ** 2)) for x in (fused, alone)]
    assert error[0] < 0.5 * error[1]


@pytest.mark.parametrize('kwargs', [{'method': 'spline'}, {'max_gap': 0.0},
                                    {'half_window': 0.0}, {'degree': 1},
                                    {'position_resolution': [1e-5]},
                                    {'velocity_noise': -1.0}])
def test_bad_offline_settings(kwargs):
    with pytest.raises(ValueError):
        ChunkedDerivatives(2, **kwargs)


def test_offline_input_errors():
    with pytest.raises(ValueError, match='at least 3'):
        estimate_derivatives([1, 2], np.zeros((2, 1)))
    with pytest.raises(ValueError, match='increasing'):
        estimate_derivatives([1, 3, 2, 4], np.zeros((4, 1)))
