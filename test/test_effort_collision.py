"""
The collision flag against MuJoCo: bench_effort's case, short, with its threshold rule.

MuJoCo simulates the UR5 tracking a multi-sine, pushed at its tip link for
0.6 s, the controller unaware (``benchmarks/bench_effort.py``'s simulation
and sensor model: 17-bit positions, σ 0.01 rad/s velocities, stamp jitter,
lost messages, efforts with 1 % noise).  The thresholds are 3× the RMS of
τ_ext in a second run of the same motion without the push and with another
noise realisation, per joint; the flag is the node's detector with its
defaults (live: the stage inside the LivePipeline; offline: process_bag's
persistence).  No collision may be flagged outside the push, in either run,
and the push must be flagged within 30 ms of its start.
"""

from __future__ import annotations

import importlib
from pathlib import Path
import sys

import numpy as np
from prr_dynamics_ros.core.effort.collision import (COLLISION_SETTLE, CollisionDetector,
                                                    OFFLINE_COLLISION_DURATION)
import pytest

# Skipped without the simulator only (test_package fails for it: it is a test dependency);
# an ImportError anywhere else, in the benchmark or the package, fails.
pytest.importorskip('mujoco', reason='MuJoCo is missing: pip install -r requirements-test.txt')
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'benchmarks'))
bench = importlib.import_module('bench_effort')

DURATION = 3.0
PUSH = (1.2, 1.8)     # s


@pytest.fixture(scope='module')
def runs():
    """Simulate the pushed and the noise-only run: their times [s] and sensor streams."""
    t, q, qd, tau, _ = bench.simulate(DURATION, PUSH)
    quiet = bench.simulate(DURATION, None)
    pushed = bench.stream(t, q, qd, tau, seed=1)
    noise_only = bench.stream(*quiet[:4], seed=2)
    return (t, pushed), (quiet[0], noise_only)


def _onsets(flags: np.ndarray) -> np.ndarray:
    return np.flatnonzero(flags & ~np.concatenate([[False], flags[:-1]]))


@pytest.mark.parametrize('path', ['offline', 'live'])
@pytest.mark.parametrize('method', ['direct', 'observer'])
def test_no_false_flag_and_detection_within_30_ms(runs, path, method):
    model = bench.truth.package_model(bench.ROBOT)
    (t, (sensors, effort)), (t_quiet, (quiet, quiet_effort)) = runs
    ts, ts_quiet = t[sensors.rows], t_quiet[quiet.rows]
    if path == 'offline':
        noise = bench.offline(model, quiet, quiet_effort, method)[0]
        thresholds = 3 * np.sqrt(np.mean(noise[ts_quiet > COLLISION_SETTLE] ** 2, axis=0))
        estimate = bench.offline(model, sensors, effort, method)[0]

        def detect(stamps, tau):
            return CollisionDetector(thresholds, model.dof,
                                     duration=OFFLINE_COLLISION_DURATION).push(
                stamps, tau, end_ns=stamps[-1])

        flags = detect(sensors.stamp_ns, estimate)
        quiet_flags = detect(quiet.stamp_ns, noise)
    else:
        noise = bench.online(model, quiet, quiet_effort, method)[0]
        settled = np.isfinite(noise).all(axis=1) & (ts_quiet > COLLISION_SETTLE)
        thresholds = 3 * np.sqrt(np.mean(noise[settled] ** 2, axis=0))
        _, flags, _, _ = bench.online(model, sensors, effort, method, thresholds.tolist())
        _, quiet_flags, _, _ = bench.online(model, quiet, quiet_effort, method,
                                            thresholds.tolist())
    assert not quiet_flags.any(), ts_quiet[_onsets(quiet_flags)]
    rises = _onsets(flags)
    assert len(rises) == 1, ts[rises]
    assert abs(ts[rises[0]] - PUSH[0]) <= 0.030, ts[rises[0]]
    # set through the push, cleared once the estimators have recovered after it
    assert flags[(ts > PUSH[0] + 0.03) & (ts < PUSH[1])].all()
    assert not flags[ts > PUSH[1] + 0.3].any()
