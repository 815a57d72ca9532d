"""
Benchmark URDF robots against Pinocchio called once per sample from Python.

Run by hand (``python benchmarks/bench_urdf.py``).  For a 6-joint arm (UR5)
and a 7-joint arm (Panda, fingers fixed), both loaded from example-robot-data
URDFs, it measures in one run, on the same random states:

* ``load_urdf`` (parsing and compiling the kernels);
* ``inverse_dynamics`` on a batch (τ and every term, B(q)), compiled (C;
  in threads, one per core, and in one) and with the numpy kernels (the fallback
  without a C compiler, the in-run baseline of the compiled ones);
* Pinocchio called once per sample from Python: rnea + crba +
  computeGeneralizedGravity + nonLinearEffects (the same quantities), on the
  first ``--pinocchio-samples`` of the same states, and the same calls on a
  one-joint model (about the Python call overhead, which dominates this
  baseline);
* the latency of one single-sample ``inverse_dynamics`` call, both paths;
* what a fresh process spends loading the robot: numpy kernels, first start
  (compiling) and second start (from the kernel cache); and the whole
  ``process_bag`` command over a 1 s bag of the robot, the same three ways.

The batch and Pinocchio runs alternate, round by round, and the best round of
each counts (``benchmarks/common.py``).
"""

import argparse
import os
import sys
import time

from common import command_startup, compare, machine, startup
from urdf_oracle import configuration, PANDA, PANDA_FINGERS, pinocchio_model, UR5
from prr_dynamics_ros.core.codegen.cache import cache_directory
from prr_dynamics_ros.params.robot import load_urdf

ROBOTS = {'UR5 (6 joints)': (UR5, {}),
          'Panda (7 joints)': (PANDA, {'fixed_joints': PANDA_FINGERS})}
VARIABLES = {UR5: 'UR5', PANDA: 'PANDA'}
GRAVITY = (0.0, 0.0, -9.81)


def main() -> int:
    """Run the benchmark and print figures and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=500_000)
    parser.add_argument('--pinocchio-samples', type=int, default=50_000)
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    print(machine())
    for name, (path, options) in ROBOTS.items():
        variable = VARIABLES[path]
        start = time.perf_counter()
        model = load_urdf(path, gravity=GRAVITY, **options)
        model.load_kernels()
        print(f'{name}: load_urdf {(time.perf_counter() - start) * 1e3:.0f} ms in this process '
              f'(kernel cache {cache_directory()})')
        pmodel = pinocchio_model(path, GRAVITY, locked=tuple(options.get('fixed_joints', ())))
        compare(model, pmodel, args.samples, args.pinocchio_samples, args.repeats,
                targets=(8, 20), configuration=configuration)
        startup(f'from urdf_oracle import {variable}, PANDA_FINGERS\n'
                'from prr_dynamics_ros import load_urdf\n'
                f'model = load_urdf({variable}, **{options!r})', 'load_urdf')
        fixed = list(options.get('fixed_joints', ()))
        command_startup(['--urdf', str(path), '--gravity', *map(str, GRAVITY),
                         *(['--fixed-joints', *fixed] if fixed else [])], model.joint_names)
    print(f'load average at the end {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
