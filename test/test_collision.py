"""
The collision detector (core.effort.collision.CollisionDetector): its rule, and its two forms.

The rule is checked on hand-made residuals whose flags follow from the
definition (low-pass, persistence to raise, hold to clear, settle, restarts);
the per-sample form (the node's) and the vectorised form (process_bag's,
chunk by chunk) must give the same flags on noise with steps and a gap.
"""

from __future__ import annotations

import numpy as np
from prr_dynamics_ros.core.effort.collision import CollisionDetector
import pytest

MS = 1_000_000   # ns


def _steps(count: int, n: int = 2, jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (np.arange(count) * MS + np.round(jitter * MS * rng.standard_normal(count))
            ).astype(np.int64) + 10**18


def _both(detector_args: dict, stamps: np.ndarray, tau: np.ndarray, cuts=()):
    """Return the flags of the per-sample form, and of the vectorised one cut at ``cuts``."""
    single = CollisionDetector(**detector_args)
    one = np.array([single.update(int(s), t.tolist()) for s, t in zip(stamps, tau)])
    chunked = CollisionDetector(**detector_args)
    edges = [0, *cuts, len(stamps)]
    many = np.concatenate([chunked.push(stamps[a:b], tau[a:b])
                           for a, b in zip(edges[:-1], edges[1:])])
    assert single.colliding == chunked.colliding and single.over == chunked.over
    np.testing.assert_allclose(single.filtered, chunked.filtered, rtol=1e-9, atol=1e-12)
    return one, many


def test_persistence_raises_and_hold_clears_without_filter():
    stamps = _steps(1000)
    tau = np.zeros((1000, 2))
    tau[300:306, 0] = 5.0          # 6 samples (5 ms) above: shorter than the persistence
    tau[500:700, 1] = -5.0         # a push on joint 2
    tau[720:723, 1] = 5.0          # its rebound 20 ms after the end: within the hold
    args = {'thresholds': [1.0, 1.0], 'dof': 2, 'filter': 0.0, 'duration': 0.010,
            'hold': 0.050, 'settle': 0.2}
    one, many = _both(args, stamps, tau, cuts=(1, 305, 510, 511, 722))
    np.testing.assert_array_equal(one, many)
    rises = np.flatnonzero(np.diff(one.astype(int)) > 0) + 1
    falls = np.flatnonzero(np.diff(one.astype(int)) < 0) + 1
    # above at 500..509 is 9 ms; at 510 it has been 10 ms; clear 50 ms after the last above
    assert rises.tolist() == [510] and falls.tolist() == [723 + 50]


def test_settle_unwatched_joints_gap_and_end():
    stamps = _steps(1000)
    tau = np.zeros((1000, 2))
    tau[:150, 0] = 5.0             # during the settle time: not armed
    tau[:, 1] = 100.0              # not watched (threshold 0)
    tau[950:, 0] = 5.0             # at the recording's end
    args = {'thresholds': [1.0, 0.0], 'dof': 2, 'filter': 0.0, 'duration': 0.010,
            'hold': 0.050, 'settle': 0.2}
    one, many = _both(args, stamps, tau)
    assert not one[:950].any() and one[-1] and np.array_equal(one, many)
    # offline, the end is known: its last settle seconds are not armed either
    ended = CollisionDetector(**args).push(stamps, tau, end_ns=stamps[-1])
    assert not ended.any()
    # a gap longer than max_gap restarts: the settle time applies again
    gapped = stamps.copy()
    gapped[500:] += 10**9
    tau[500:600, 0] = 5.0
    one, many = _both(args, gapped, tau, cuts=(400, 500, 501))
    assert not one[500:950].any() and np.array_equal(one, many)


@pytest.mark.parametrize('filter_', [0.0, 0.005])
def test_per_sample_and_chunked_forms_agree_on_noise(filter_):
    rng = np.random.default_rng(3)
    count = 4000
    stamps = _steps(count, 3, jitter=0.05)
    stamps[2500:] += 2 * 10**9     # a restart
    tau = rng.standard_normal((count, 3))
    tau[800:1000, 1] += 4.0
    tau[1500:1504, 0] += 10.0
    tau[3000:3300, 2] -= 6.0
    args = {'thresholds': [3.0, 3.0, 3.0], 'dof': 3, 'filter': filter_}
    one, many = _both(args, stamps, tau, cuts=(1, 2, 799, 1502, 2499, 2500, 3100))
    np.testing.assert_array_equal(one, many)
    rises = np.flatnonzero(np.diff(one.astype(int)) > 0) + 1
    assert len(rises) == 2 and 810 <= rises[0] < 850 and 3010 <= rises[1] < 3030, rises


def test_filter_delays_a_step_by_its_crossing_time():
    stamps = _steps(400, 1)
    tau = np.where(np.arange(400) >= 250, 2.0, 0.0)[:, None]
    flags = CollisionDetector([1.0], 1, filter=0.005, duration=0.0, settle=0.0).push(
        stamps, tau)
    # y_k = a y_(k−1) + (1 − a) x_k, a = exp(−1 ms / 5 ms): from the step's first sample,
    # y = 2 (1 − a^(m+1)) exceeds 1 for m + 1 ≥ ln 2 / 0.2 = 3.47, i.e. m = 3
    assert np.flatnonzero(flags)[0] == 250 + 3


@pytest.mark.parametrize('keyword', ['filter', 'duration', 'hold'])
def test_bad_settings_raise(keyword):
    for value in (-0.1, float('nan'), float('inf'), True, 'x'):
        with pytest.raises(ValueError, match=f'collision_{keyword} must be'):
            CollisionDetector([1.0], 1, **{keyword: value})
    with pytest.raises(ValueError, match='collision_thresholds must be'):
        CollisionDetector([1.0, -1.0], 2)
