"""
Benchmark the core: batch inverse dynamics against Pinocchio called per sample.

Run by hand (``make benchmark`` or ``python benchmarks/bench_core.py``).  In
one run it measures, on the same random states:

* ``inverse_dynamics`` on a batch of 10^6 samples (τ and every term, B(q));
* Pinocchio per sample: rnea + crba + computeGeneralizedGravity +
  nonLinearEffects (the same quantities), on ``--pinocchio-samples`` states;
* the latency of one single-sample ``inverse_dynamics`` call;
* the peak memory (max RSS) of a fresh process doing the 10^6 batch.
"""

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'test'))

from oracles import pinocchio_prr  # noqa: E402
from prr_dynamics_ros import load_robot  # noqa: E402

MEMORY_CHILD = '''
import resource, sys, numpy as np
sys.path.insert(0, {root!r})
from prr_dynamics_ros import load_robot
rng = np.random.default_rng(0)
q, qd, qdd = (rng.uniform(-3, 3, ({n}, 3)) for _ in range(3))
model = load_robot()
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
model.inverse_dynamics(q, qd, qdd)
print(before, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
'''


def states(count: int, seed: int = 0):
    """Return random (q, qd, qdd) of shape (count, 3)."""
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-3, 3, (count, 3)) for _ in range(3))


def bench_batch(model, count: int, repeats: int) -> float:
    """Return the best wall time [s] of one batch call over ``repeats``."""
    q, qd, qdd = states(count)
    best = float('inf')
    for _ in range(repeats):
        start = time.perf_counter()
        model.inverse_dynamics(q, qd, qdd)
        best = min(best, time.perf_counter() - start)
    return best


def bench_pinocchio(count: int) -> float:
    """Return the wall time [s] of the four Pinocchio calls on ``count`` samples."""
    import pinocchio as pin

    pmodel = pinocchio_prr()
    data = pmodel.createData()
    q, qd, qdd = states(count)
    start = time.perf_counter()
    for k in range(count):
        pin.rnea(pmodel, data, q[k], qd[k], qdd[k])
        pin.crba(pmodel, data, q[k])
        pin.computeGeneralizedGravity(pmodel, data, q[k])
        pin.nonLinearEffects(pmodel, data, q[k], qd[k])
    return time.perf_counter() - start


def bench_single(model, calls: int) -> list[float]:
    """Return per-call latencies [s] of single-sample inverse_dynamics."""
    q, qd, qdd = states(calls, seed=1)
    latencies = []
    for k in range(calls):
        args = (q[k], qd[k], qdd[k])
        start = time.perf_counter()
        model.inverse_dynamics(*args)
        latencies.append(time.perf_counter() - start)
    return latencies


def peak_memory(count: int) -> tuple[float, float]:
    """Return (max RSS before, max RSS after) [MiB] of a fresh process doing one batch."""
    root = str(Path(__file__).resolve().parent.parent)
    out = subprocess.run([sys.executable, '-c', MEMORY_CHILD.format(root=root, n=count)],
                         capture_output=True, text=True, check=True).stdout.split()
    return int(out[0]) / 1024, int(out[1]) / 1024


def main() -> int:
    """Run the benchmark and print figures and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=1_000_000)
    parser.add_argument('--pinocchio-samples', type=int, default=200_000)
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    print(f'machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
          f'Python {platform.python_version()}, numpy {np.__version__}; '
          f'load average {os.getloadavg()[0]:.2f}')
    model = load_robot()
    batch = bench_batch(model, args.samples, args.repeats)
    pin_time = bench_pinocchio(args.pinocchio_samples)
    single = bench_single(model, 20_000)
    before, after = peak_memory(args.samples)
    batch_rate = args.samples / batch
    pin_rate = args.pinocchio_samples / pin_time
    print(f'batch inverse_dynamics ({args.samples} samples, best of {args.repeats}): '
          f'{batch:.3f} s = {batch_rate:,.0f} samples/s ({1e6 / batch_rate:.3f} µs/sample)')
    print(f'pinocchio per sample, rnea+crba+gravity+nle ({args.pinocchio_samples} samples): '
          f'{pin_time:.3f} s = {pin_rate:,.0f} samples/s ({1e6 / pin_rate:.3f} µs/sample)')
    print(f'ratio batch / pinocchio loop: {batch_rate / pin_rate:.1f}x  (target >= 20x)')
    print(f'single-sample inverse_dynamics: median {statistics.median(single) * 1e6:.1f} µs, '
          f'p99 {np.percentile(single, 99) * 1e6:.1f} µs  (target <= 30 µs)')
    print(f'peak memory of a {args.samples}-sample batch: max RSS {after:.0f} MiB '
          f'({before:.0f} MiB before the call)  (target < 1024 MiB)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
