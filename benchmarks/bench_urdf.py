"""
Benchmark URDF robots: batch inverse dynamics against Pinocchio called per sample.

Run by hand (``python benchmarks/bench_urdf.py``).  For a 6-joint arm (UR5)
and a 7-joint arm (Panda, fingers fixed), both loaded from example-robot-data
URDFs, it measures in one run, on the same random states:

* ``load_urdf`` (parsing and compiling the kernels);
* ``inverse_dynamics`` on a batch (τ and every term, B(q));
* Pinocchio per sample: rnea + crba + computeGeneralizedGravity +
  nonLinearEffects (the same quantities), on the first
  ``--pinocchio-samples`` of the same states;
* the latency of one single-sample ``inverse_dynamics`` call.

The batch and Pinocchio runs alternate, round by round, and the best round of
each counts, so that a load change on a shared machine hits both.
"""

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'test'))

from urdf_oracle import configuration, PANDA, PANDA_FINGERS, pinocchio_model, UR5  # noqa: E402
from prr_dynamics_ros.urdf import load_urdf  # noqa: E402

ROBOTS = {'UR5 (6 joints)': (UR5, {}),
          'Panda (7 joints)': (PANDA, {'fixed_joints': PANDA_FINGERS})}
GRAVITY = (0.0, 0.0, -9.81)


def states(count: int, n: int, seed: int = 0):
    """Return random (q, qd, qdd) of shape (count, n)."""
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-3, 3, (count, n)) for _ in range(3))


def bench_batch(model, q, qd, qdd) -> float:
    """Return the wall time [s] of one batch call."""
    start = time.perf_counter()
    model.inverse_dynamics(q, qd, qdd)
    return time.perf_counter() - start


def bench_pinocchio(pmodel, q, qd, qdd) -> float:
    """Return the wall time [s] of the four Pinocchio calls, sample by sample."""
    import pinocchio as pin

    data = pmodel.createData()
    configurations = [configuration(pmodel, qk) for qk in q]
    start = time.perf_counter()
    for k in range(len(q)):
        qk = configurations[k]
        pin.rnea(pmodel, data, qk, qd[k], qdd[k])
        pin.crba(pmodel, data, qk)
        pin.computeGeneralizedGravity(pmodel, data, qk)
        pin.nonLinearEffects(pmodel, data, qk, qd[k])
    return time.perf_counter() - start


def bench_single(model, calls: int) -> list[float]:
    """Return per-call latencies [s] of single-sample inverse_dynamics."""
    q, qd, qdd = states(calls, model.dof, seed=1)
    latencies = []
    for k in range(calls):
        args = (q[k], qd[k], qdd[k])
        start = time.perf_counter()
        model.inverse_dynamics(*args)
        latencies.append(time.perf_counter() - start)
    return latencies


def main() -> int:
    """Run the benchmark and print figures and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=500_000)
    parser.add_argument('--pinocchio-samples', type=int, default=50_000)
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    print(f'machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
          f'Python {platform.python_version()}, numpy {np.__version__}; '
          f'load average {os.getloadavg()[0]:.2f}')
    for name, (path, options) in ROBOTS.items():
        start = time.perf_counter()
        model = load_urdf(path, gravity=GRAVITY, **options)
        loading = time.perf_counter() - start
        pmodel = pinocchio_model(path, GRAVITY, locked=tuple(options.get('fixed_joints', ())))
        q, qd, qdd = states(args.samples, model.dof)
        count = args.pinocchio_samples
        # Rounds alternate the two, so that a load change on a shared machine
        # hits both; the best round of each counts.
        batch = min(bench_batch(model, q, qd, qdd) for _ in range(args.repeats))
        pin_time = float('inf')
        for _ in range(args.repeats):
            pin_time = min(pin_time, bench_pinocchio(pmodel, q[:count], qd[:count],
                                                     qdd[:count]))
            batch = min(batch, bench_batch(model, q, qd, qdd))
        single = bench_single(model, 5_000)
        batch_rate = args.samples / batch
        pin_rate = count / pin_time
        print(f'{name}: load_urdf {loading * 1e3:.0f} ms, '
              f'{model._dynamics.operations} operations per sample')
        print(f'  batch inverse_dynamics ({args.samples} samples, best of {2 * args.repeats}): '
              f'{batch_rate:,.0f} samples/s ({1e6 / batch_rate:.3f} µs/sample)')
        print(f'  pinocchio per sample, rnea+crba+gravity+nle ({count} samples, best of '
              f'{args.repeats}): {pin_rate:,.0f} samples/s ({1e6 / pin_rate:.3f} µs/sample)')
        print(f'  ratio batch / pinocchio loop: {batch_rate / pin_rate:.1f}x  (target >= 10x)')
        print(f'  single-sample inverse_dynamics: median {statistics.median(single) * 1e6:.1f} '
              f'µs, p99 {np.percentile(single, 99) * 1e6:.1f} µs')
    print(f'load average at the end {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
