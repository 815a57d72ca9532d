"""
``excitation_trajectory``: a periodic joint trajectory that makes the dynamics identifiable.

Optimises a finite Fourier series per joint (Swevers et al. 1997) for the
condition number of the base regressor stacked over one period
(:mod:`..core.identification.excitation`: the criterion, the scaling of
its columns, and how the rest and limit constraints hold exactly), starting
and ending at rest at ``--start`` (default: the middle of the position
limits), within the position and velocity limits of the URDF (or
``--limit``/``--velocity-limit``) and ``--acceleration-limit`` (URDF has
none; default :data:`DEFAULT_ACCELERATION`).  Prints its condition number
beside that of a random multi-sine of the same bounds, period and
harmonics, and each joint's use of its limits.  ``--output FILE.csv``
writes the trajectory at ``--rate`` Hz (:mod:`..io.trajectory_csv`:
``time``, ``q.<joint>``, ``qd.<joint>``, ``qdd.<joint>``, exact
derivatives) over ``--duration`` s (``--periods`` periods), for
``identify_dynamics`` and ``trajectory_publisher -p csv_file:=FILE``;
``--publish TOPIC`` sends it as one trajectory_msgs/JointTrajectory to a
``joint_trajectory_controller`` (``.../joint_trajectory``), points at
``--publish-rate`` Hz.  Self-collision and torque limits are not checked:
look at the motion (e.g. in simulation) before running it on a robot.

Exit codes: 0 done, 1 no trajectory excites the robot within the bounds, a
file that cannot be written, or no subscriber to ``--publish`` (the CSV is
written then), 2 bad usage or config.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .cli import (add_robot_arguments, check_output_directory, report_stop,
                  robot_from_arguments, Staged, stop_signals, write_outputs)
from ..core.errors import ConfigError, ExcitationError
from ..core.identification import excitation
from ..core.identification.excitation import Bounds, ExcitationProblem
from ..io.trajectory_csv import rows_for, write_trajectory_csv
from ..schema import MOTION_UNITS

PROG = 'excitation_trajectory'
#: Acceleration limit of every joint when none is given [rad/s² or m/s²].
DEFAULT_ACCELERATION = 5.0
#: Rates [Hz] of the CSV and of the published points, and the wait for a subscriber [s].
RATE = 1000.0
PUBLISH_RATE = 100.0
WAIT = 10.0
#: The JOINT that sets a limit of every joint without its own.
ALL = 'all'


def joint_bounds(joints: Sequence[Any], position: dict[str, tuple[float, float]],
                 velocity: dict[str, float], acceleration: dict[str, float]) -> Bounds:
    """
    Return the :class:`Bounds` of chain ``joints``: their URDF limits, replaced where given.

    ``position``, ``velocity``, ``acceleration`` map a joint name (or
    :data:`ALL`, below a joint's own) to the limit to use instead of the
    joint's ``lower``/``upper`` and ``velocity`` (acceleration: instead of
    :data:`DEFAULT_ACCELERATION`).  Raises :class:`ConfigError` naming
    every joint without a limit, or an unknown joint.
    """
    names = [joint.name for joint in joints]
    for option, given in (('--limit', position), ('--velocity-limit', velocity),
                          ('--acceleration-limit', acceleration)):
        unknown = sorted(set(given) - set(names) - {ALL})
        if unknown:
            raise ConfigError(f'{option}: no joint named {unknown[0]!r} (the joints: '
                              f'{", ".join(names)}; or {ALL})')

    def pick(given: dict, name: str, default: Any) -> Any:
        return given.get(name, given.get(ALL, default))

    lower, upper, speed, accel = [], [], [], []
    for joint in joints:
        low, high = pick(position, joint.name, (joint.lower, joint.upper))
        lower.append(low)
        upper.append(high)
        speed.append(pick(velocity, joint.name, joint.velocity))
        accel.append(pick(acceleration, joint.name, DEFAULT_ACCELERATION))
    missing = [name for name, low, high in zip(names, lower, upper)
               if not (math.isfinite(low) and math.isfinite(high))]
    if missing:
        raise ConfigError(f'no position limits for {_joints(missing)} (give --limit JOINT '
                          'LOWER UPPER)')
    slow = [name for name, v in zip(names, speed) if not math.isfinite(v)]
    if slow:
        raise ConfigError(f'no velocity limit for {_joints(slow)} (give --velocity-limit '
                          'JOINT V)')
    return Bounds(tuple(names), np.array(lower), np.array(upper), np.array(speed),
                  np.array(accel))


def _joints(names: Sequence[str]) -> str:
    return ('joint ' if len(names) == 1 else 'joints ') + ', '.join(names)


def _limits(pairs: Sequence[Sequence[str]] | None, option: str,
            count: int) -> dict[str, Any]:
    """Parse repeated ``option JOINT VALUE...`` into {joint: value(s)}; ConfigError if bad."""
    found: dict[str, Any] = {}
    for pair in pairs or []:
        name, *texts = pair
        try:
            values = [float(text) for text in texts]
        except ValueError:
            raise ConfigError(f'{option} {" ".join(pair)}: expected a joint and {count} '
                              'number' + ('s' if count > 1 else '')) from None
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f'{option} {" ".join(pair)}: the values must be finite')
        if name in found:
            raise ConfigError(f'{option}: joint {name!r} given twice')
        found[name] = tuple(values) if count > 1 else values[0]
    return found


def plan(args: argparse.Namespace, model: Any) -> tuple[ExcitationProblem, int]:
    """Return the problem the options describe and the CSV's sample intervals."""
    if not args.duration > 0:
        raise ConfigError(f'--duration must be > 0 s, got {args.duration:g}')
    if args.periods < 1:
        raise ConfigError(f'--periods must be >= 1, got {args.periods}')
    if not args.rate > 0:
        raise ConfigError(f'--rate must be > 0 Hz, got {args.rate:g}')
    if not args.publish_rate > 0:
        raise ConfigError(f'--publish-rate must be > 0 Hz, got {args.publish_rate:g}')
    if not args.wait >= 0:
        raise ConfigError(f'--wait must be >= 0 s, got {args.wait:g}')
    for option, value in (('--starts', args.starts), ('--iterations', args.iterations)):
        if value < 1:
            raise ConfigError(f'{option} must be >= 1, got {value}')
    if not args.max_time > 0:
        raise ConfigError(f'--max-time must be > 0 s, got {args.max_time:g}')
    if args.seed < 0:
        raise ConfigError(f'--seed must be >= 0, got {args.seed}')
    if args.harmonics < 2:
        raise ConfigError(f'--harmonics must be >= 2, got {args.harmonics}')
    rows = rows_for(args.duration, args.rate)
    if args.publish is not None:
        from ..ros.joint_trajectory import topic_error

        rows_for(args.duration, args.publish_rate)
        error = topic_error(args.publish)
        if error:
            raise ConfigError(f'--publish {args.publish!r}: {error}')
    bounds = joint_bounds(model.chain.joints, _limits(args.limit, '--limit', 2),
                          _limits(args.velocity_limit, '--velocity-limit', 1),
                          _limits(args.acceleration_limit, '--acceleration-limit', 1))
    if args.start is None:
        start = bounds.middle
    elif len(args.start) != model.dof:
        raise ConfigError(f'--start needs {model.dof} values ({", ".join(model.joint_names)}), '
                          f'got {len(args.start)}')
    else:
        start = np.array(args.start)
    problem = ExcitationProblem(model, bounds, start, args.duration / args.periods,
                                args.harmonics, friction=not args.no_friction)
    return problem, rows


def usage_table(bounds: Bounds, units: Sequence[str], q: np.ndarray, qd: np.ndarray,
                qdd: np.ndarray) -> str:
    """Return each joint's range, peak speed and peak acceleration beside its limits."""
    head = f'{"joint":<22}{"position range":>34}{"peak velocity":>24}{"peak acceleration":>26}'
    rows = [head, '-' * len(head)]
    for i, (name, unit) in enumerate(zip(bounds.names, units)):
        span = f'[{q[:, i].min():.3g}, {q[:, i].max():.3g}] of [{bounds.lower[i]:.3g}, ' \
               f'{bounds.upper[i]:.3g}]'
        speed = f'{np.abs(qd[:, i]).max():.3g} of {bounds.velocity[i]:.3g}'
        accel = f'{np.abs(qdd[:, i]).max():.3g} of {bounds.acceleration[i]:.3g}'
        rows.append(f'{name:<22}{span:>34}{speed:>24}{accel:>26}  [{unit}]')
    return '\n'.join(rows)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description='Optimise a periodic excitation trajectory (a Fourier series per '
                               'joint) for the identification of the robot\'s dynamics. '
                               'Self-collision is not checked.')
    parser.add_argument('--duration', type=float, required=True, metavar='S',
                        help='length of the trajectory, s (--periods periods)')
    parser.add_argument('--periods', type=int, default=1, metavar='N',
                        help='periods in --duration, to average over (default: 1)')
    parser.add_argument('--harmonics', type=int, default=excitation.HARMONICS, metavar='L',
                        help=f'harmonics per joint (default: {excitation.HARMONICS})')
    parser.add_argument('--start', type=float, nargs='+', metavar='Q',
                        help='the rest configuration at both ends, one value per joint '
                             '(default: the middle of the position limits)')
    limits = parser.add_argument_group(
        'limits (JOINT is a joint name, or "all" for every joint without its own)')
    limits.add_argument('--limit', nargs=3, action='append', metavar=('JOINT', 'LOWER', 'UPPER'),
                        help='position limits instead of the URDF\'s')
    limits.add_argument('--velocity-limit', nargs=2, action='append', metavar=('JOINT', 'V'),
                        help='velocity limit instead of the URDF\'s')
    limits.add_argument('--acceleration-limit', nargs=2, action='append',
                        metavar=('JOINT', 'A'),
                        help=f'acceleration limit (default: {DEFAULT_ACCELERATION:g})')
    search = parser.add_argument_group('search')
    search.add_argument('--no-friction', action='store_true',
                        help='condition the rigid-body base regressor only, without the '
                             'viscous and Coulomb friction columns')
    search.add_argument('--seed', type=int, default=0, help='random seed (default: 0)')
    search.add_argument('--starts', type=int, default=excitation.STARTS, metavar='N',
                        help=f'random starts (default: {excitation.STARTS})')
    search.add_argument('--iterations', type=int, default=excitation.ITERATIONS, metavar='N',
                        help=f'SLSQP iterations per start (default: {excitation.ITERATIONS})')
    search.add_argument('--max-time', type=float, default=excitation.MAX_TIME, metavar='S',
                        help='time for the search in all, s; the best so far is kept '
                             f'(default: {excitation.MAX_TIME:g})')
    out = parser.add_argument_group('output')
    out.add_argument('--output', type=Path, metavar='FILE.csv', help='write the trajectory')
    out.add_argument('--rate', type=float, default=RATE, metavar='HZ',
                     help=f'samples per second of the CSV (default: {RATE:g})')
    out.add_argument('--publish', metavar='TOPIC',
                     help='publish it as one JointTrajectory (e.g. '
                          '/joint_trajectory_controller/joint_trajectory); needs ROS 2')
    out.add_argument('--publish-rate', type=float, default=PUBLISH_RATE, metavar='HZ',
                     help=f'points per second of the JointTrajectory (default: '
                          f'{PUBLISH_RATE:g})')
    out.add_argument('--wait', type=float, default=WAIT, metavar='S',
                     help=f'wait for a subscriber to --publish, s (default: {WAIT:g})')
    add_robot_arguments(parser)
    return parser


def report(model: Any, problem: ExcitationProblem, found: excitation.Excitation,
           args: argparse.Namespace, states: Sequence[np.ndarray], seconds: float) -> str:
    """Return what the tool prints about the trajectory it found."""
    trajectory = found.trajectory
    per_period = max(1, round(trajectory.period * args.rate))
    optimised = problem.condition(trajectory, per_period)
    baseline = problem.condition(found.baseline, per_period)
    friction = '' if args.no_friction else f' + {2 * model.dof} friction'
    start = ', '.join(f'{v:.4g}' for v in problem.start)
    lines = [
        f'{PROG}: {model.dof} joints, {problem.base.rank} base parameters{friction}; period '
        f'{trajectory.period:g} s × {args.periods}, {problem.harmonics} harmonics, rest at '
        f'start [{start}]',
        f'condition number over one period at {args.rate:g} Hz (columns scaled by their RMS '
        'over random states within the bounds):',
        f'  optimised            {optimised:10.4g}',
        f'  random multi-sine    {baseline:10.4g}   (same bounds, period and harmonics; seed '
        f'{args.seed})',
        f'search: {found.starts} of {found.starts_planned} starts, {seconds:.1f} s'
        + ('; stopped by --max-time (the best so far is kept)' if found.out_of_time else ''),
        usage_table(problem.bounds, [', '.join(MOTION_UNITS[j.type])
                                     for j in model.chain.joints], *states),
        'self-collision and torque limits are not checked: look at the motion before running '
        'it on a robot']
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool; return the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.output is None and args.publish is None:
        parser.error('give --output FILE.csv, --publish TOPIC or both')
    found: dict[str, Any] = {}

    def work(staged: Staged) -> None:
        model = robot_from_arguments(args)
        problem, rows = plan(args, model)
        check_output_directory('--output', args.output, ConfigError)
        began = time.monotonic()
        result = excitation.optimise(problem, args.seed, args.starts, args.iterations,
                                     args.max_time)
        seconds = time.monotonic() - began
        times = np.arange(rows + 1) / args.rate
        states = result.trajectory.evaluate(times)
        beyond = excitation.check_samples(problem.bounds, *states)
        if beyond:  # the constraints hold for every t (module docstring): a bug if not
            raise ExcitationError('the trajectory exceeds its limits: ' + '; '.join(beyond))
        print(report(model, problem, result, args, states, seconds))
        if args.output is not None:
            write_trajectory_csv(staged.file(args.output), model.joint_names, times, *states)
        found.update(trajectory=result.trajectory, names=model.joint_names, samples=rows + 1)

    with stop_signals():  # from the end of write_outputs' to the end of publishing
        try:
            code = write_outputs(PROG, work, (ConfigError, ExcitationError, OSError),
                                 'not published' if args.publish else '')
            if code == 0 and args.output is not None:
                print(f'{PROG}: wrote {args.output} ({found["samples"]} samples at '
                      f'{args.rate:g} Hz)', flush=True)
            if code == 0 and args.publish is not None:
                code = publish(args, found['names'], found['trajectory'])
        except KeyboardInterrupt as interrupt:
            code = report_stop(PROG, interrupt, 'not published' if args.publish else '')
    return code


def publish(args: argparse.Namespace, names: Sequence[str], trajectory: Any) -> int:
    """Publish the trajectory on ``--publish``; return the exit code (1 if nobody listened)."""
    from ..ros.joint_trajectory import publish_trajectory, trajectory_message

    intervals = rows_for(args.duration, args.publish_rate)
    times = np.arange(1, intervals + 1) / args.publish_rate
    message = trajectory_message(names, times, *trajectory.evaluate(times))
    delivery = publish_trajectory(args.publish, message, args.wait)
    if delivery.subscribers == 0:
        print(f'{PROG}: error: no subscriber on {args.publish} within {args.wait:g} s; '
              'not published', file=sys.stderr)
        return 1
    print(f'{PROG}: published {delivery.points} points on {args.publish} to '
          f'{delivery.subscribers} subscriber(s)'
          + ('' if delivery.acknowledged else ' (not acknowledged within --wait)'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
