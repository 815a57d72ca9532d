"""
Benchmark the core's batch against Pinocchio called once per sample from Python.

Run by hand (``make bench-core`` or ``python benchmarks/bench_core.py``).  In
one run it measures, on the same random states:

* ``inverse_dynamics`` on a batch of 10^6 samples (τ and every term, B(q)),
  compiled (C; in its threads, one per core, and in one) and with the numpy kernels
  (the fallback without a C compiler, the in-run baseline of the compiled ones);
* Pinocchio called once per sample from Python: rnea + crba +
  computeGeneralizedGravity + nonLinearEffects (the same quantities), on
  ``--pinocchio-samples`` states, and the same calls on a one-joint model
  (about the Python call overhead, which dominates this baseline);
* the latency of one single-sample ``inverse_dynamics`` call, both paths
  (target ≤ 5 µs compiled);
* what a fresh process spends loading the robot: numpy kernels, first start
  (compiling) and second start (from the kernel cache); and the whole
  ``process_bag`` command over a 1 s bag, the same three ways;
* the peak memory (max RSS) of a fresh process doing the 10^6 batch.
"""

import argparse
import os
import subprocess
import sys

from common import command_startup, compare, machine, ROOT, startup
from oracles import pinocchio_prr
from prr_dynamics_ros import load_robot

MEMORY_CHILD = '''
import resource, sys, numpy as np
sys.path.insert(0, {root!r})
from prr_dynamics_ros import load_robot
rng = np.random.default_rng(0)
q, qd, qdd = (rng.uniform(-3, 3, ({n}, 3)) for _ in range(3))
model = load_robot()
model.inverse_dynamics(q, qd, qdd)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
'''


def peak_memory(count: int) -> float:
    """Return the max RSS [MiB] of a fresh process that builds ``count`` states and one batch."""
    out = subprocess.run([sys.executable, '-c', MEMORY_CHILD.format(root=str(ROOT), n=count)],
                         capture_output=True, text=True, check=True).stdout
    return int(out) / 1024


def main() -> int:
    """Run the benchmark and print figures and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=1_000_000)
    parser.add_argument('--pinocchio-samples', type=int, default=200_000)
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    print(machine())
    # First, while this process is small: a child's max RSS starts from its parent's size
    # at the fork.
    memory = peak_memory(args.samples)
    print('PRR (3 joints):')
    compare(load_robot(), pinocchio_prr(), args.samples, args.pinocchio_samples, args.repeats,
            targets=(5, 40))
    startup('from prr_dynamics_ros import load_robot\nmodel = load_robot()', 'load_robot()')
    command_startup([], load_robot().joint_names)
    print(f'  peak memory of a process with a {args.samples}-sample batch (inputs, outputs '
          f'and interpreter): max RSS {memory:.0f} MiB  (target < 1024 MiB)')
    print(f'load average at the end {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
