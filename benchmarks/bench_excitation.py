"""
Excitation trajectories: the optimised condition number against random multi-sines; runtime.

For the PRR (its URDF), the UR5 and the Panda (fingers fixed): the URDF's
position and velocity limits, 5 rad/s² (m/s²) for every joint, the start at
the middle of the limits, one period of ``--period`` s with ``--harmonics``
harmonics.  The baseline, in the same run: ``--random`` random multi-sines
of the same bounds, period and harmonics (what the optimiser starts from).
cond(W) (:mod:`prr_dynamics_ros.core.identification.excitation`: the base
regressor and the friction columns, scaled by their RMS over random states
within the bounds) over one period at 1 kHz.  The runtime is also given in
criterion evaluations (one value and gradient, timed in the same run), which
the machine's load changes less.

    python benchmarks/bench_excitation.py
    python benchmarks/bench_excitation.py --robots panda --starts 8 --iterations 200

Run by hand (``make bench-excitation``); the figures go in doc/excitation.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from common import machine, ROOT
from prr_dynamics_ros import load_urdf
from prr_dynamics_ros.core.identification.excitation import (Bounds, ExcitationProblem,
                                                             optimise)
from urdf_oracle import PANDA, PANDA_FINGERS, UR5

ROBOTS = {
    'prr': lambda: load_urdf(ROOT / 'urdf' / 'prr.urdf', gravity=(-9.81, 0.0, 0.0)),
    'ur5': lambda: load_urdf(UR5),
    'panda': lambda: load_urdf(PANDA, fixed_joints=PANDA_FINGERS),
}
ACCELERATION = 5.0


def bounds_of(model) -> Bounds:
    joints = model.chain.joints
    return Bounds(tuple(model.joint_names), [j.lower for j in joints],
                  [j.upper for j in joints], [j.velocity for j in joints],
                  [ACCELERATION] * model.dof)


def evaluation_time(problem: ExcitationProblem, repeats: int = 15) -> float:
    """Return the median time [s] of one criterion value and gradient."""
    x = problem.random(np.random.default_rng(99))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        problem.log_condition(x)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--robots', nargs='+', default=list(ROBOTS), choices=list(ROBOTS))
    parser.add_argument('--period', type=float, default=10.0)
    parser.add_argument('--harmonics', type=int, default=5)
    parser.add_argument('--starts', type=int, default=4)
    parser.add_argument('--iterations', type=int, default=100)
    parser.add_argument('--random', type=int, default=50)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    print(machine())
    print(f'period {args.period:g} s, {args.harmonics} harmonics, {args.starts} starts of up '
          f'to {args.iterations} SLSQP iterations, seed {args.seed}; cond(W) over one period '
          'at 1 kHz')
    head = (f'{"robot":<7}{"params":>8}{"vars":>6}{"random median":>15}{"random best":>13}'
            f'{"optimised":>11}{"median/opt":>12}{"per start":>26}{"time s":>9}'
            f'{"evals":>8}{"1 eval ms":>11}{"load":>6}')
    print(head)
    print('-' * len(head))
    for name in args.robots:
        model = ROBOTS[name]()
        bounds = bounds_of(model)
        problem = ExcitationProblem(model, bounds, bounds.middle, args.period, args.harmonics)
        samples = int(round(args.period * 1000))
        rng = np.random.default_rng([args.seed, 1000])
        random = [problem.condition(problem.trajectory(problem.random(rng)), samples)
                  for _ in range(args.random)]
        one = evaluation_time(problem)
        start = time.perf_counter()
        found = optimise(problem, args.seed, args.starts, args.iterations, max_time=3600.0)
        seconds = time.perf_counter() - start
        optimised = problem.condition(found.trajectory, samples)
        median = statistics.median(random)
        per_start = ' '.join(f'{c:.3g}' for c in found.per_start)
        columns = problem.base.rank + 2 * model.dof
        print(f'{name:<7}{columns:>8}{problem.variables:>6}{median:>15.3g}{min(random):>13.3g}'
              f'{optimised:>11.3g}{median / optimised:>12.1f}{per_start:>26}{seconds:>9.1f}'
              f'{seconds / one:>8.0f}{one * 1e3:>11.1f}{os.getloadavg()[0]:>6.1f}')


if __name__ == '__main__':
    main()
