"""
``compare_effort``: the model's joint torque against the measured effort of a recording.

Per joint: the RMSE, MAE and R² of τ_model against τ_measured, the lag
between them (from their cross-correlation; positive: the measurement comes
later), and each term's share of the torque (its RMS over the sum of the
terms' RMS).  Printed as a table; ``--json FILE`` writes the figures,
``--plot FILE.png`` draws model, measured and their difference
τ_ext = τ_model − τ_measured per joint.  With ``--collision-thresholds``,
the collisions that the node's detector
(:class:`~..core.effort.collision.CollisionDetector`, the offline persistence of
``process_bag``) flags on that τ_ext: when each starts and ends, the joints
over their threshold at its onset and each joint's peak |τ_ext| during it.

Exit codes: 0 done, 1 bad or unreadable input, 2 bad usage or config.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .cli import (add_robot_arguments, check_output_directory, robot_from_arguments, Staged,
                  warner, write_outputs)
from .effort_data import add_effort_bag_arguments, EffortData, load_effort
from .figures import joint_panels
from .bag_processing import add_collision_arguments, collision_options
from ..core.effort.collision import CollisionDetector
from ..core.errors import ConfigError
from ..core.model import RobotModel
from ..io.bags import BagError
from ..schema import force_unit, published_terms, TERMS

PROG = 'compare_effort'
PLOT_FORMATS = ('.png', '.pdf', '.svg')
#: Largest lag searched [s].
MAX_LAG = 0.2


def lag(model: np.ndarray, measured: np.ndarray, period: float, reach: int) -> float:
    """
    Delay [s] of ``measured`` behind ``model`` (both (N,)), from their cross-correlation.

    The shift (up to ±``reach`` samples of ``period`` s) that maximises the
    correlation of the mean-free signals, refined by a parabola through the
    peak; 0 for a constant signal.
    """
    x = model - model.mean()
    y = measured - measured.mean()
    reach = min(reach, len(x) // 4)
    if not (np.any(x) and np.any(y)) or reach < 1:
        return 0.0
    body = slice(reach, len(x) - reach)
    shifts = np.arange(-reach, reach + 1)
    correlation = np.array([x[body] @ y[reach + k:len(y) - reach + k] for k in shifts])
    i = int(np.argmax(correlation))
    shift = 0.0
    if 0 < i < len(shifts) - 1:
        a, b, c = correlation[i - 1:i + 2]
        if a - 2 * b + c:
            shift = 0.5 * (a - c) / (a - 2 * b + c)
    return float((shifts[i] + shift) * period)


def collision_events(time: np.ndarray, tau_ext: np.ndarray, detector: CollisionDetector,
                     joint_names: Sequence[str]) -> list[dict[str, Any]]:
    """
    Return the collisions ``detector`` flags on τ_ext (N, n) at ``time`` (N,) [s] (JSON-ready).

    Each: ``start_s``, ``end_s`` (the flag's rise and fall; ``None``: still set
    at the end), ``joints`` over their threshold at the onset, and ``peak``:
    per joint the largest |τ_ext| while flagged (N or N·m).
    """
    stamps = np.round(time * 1e9).astype(np.int64)
    flags, over = detector.push_detailed(stamps, tau_ext, end_ns=stamps[-1])
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(np.int8), [0]])))
    events = []
    for start, stop in zip(edges[::2], edges[1::2]):
        events.append({
            'start_s': float(time[start]),
            'end_s': float(time[stop]) if stop < len(time) else None,
            'joints': [joint_names[j] for j in np.flatnonzero(over[start])],
            'peak': {name: float(v) for name, v in
                     zip(joint_names, np.abs(tau_ext[start:stop]).max(axis=0))}})
    return events


def compare(data: EffortData, model: RobotModel,
            detector: CollisionDetector | None = None) -> dict[str, Any]:
    """
    Return the per-joint figures of model against measured torque (JSON-ready).

    With a ``detector``, ``collisions`` lists what it flags on
    τ_ext = τ_model − τ_measured (:func:`collision_events`).
    """
    torque, measured = data.dynamics.torque, data.measured
    difference = torque - measured
    period = float(np.median(np.diff(data.time)))
    terms = [t for t in published_terms(model) if t != 'torque']
    joints = []
    for j, (name, joint) in enumerate(zip(model.joint_names, model.chain.joints)):
        spread = float(np.sum((measured[:, j] - measured[:, j].mean()) ** 2))
        residual = float(np.sum(difference[:, j] ** 2))
        sizes = {t: float(np.sqrt(np.mean(getattr(data.dynamics, t)[:, j] ** 2)))
                 for t in terms}
        total = sum(sizes.values())
        joints.append({
            'joint': name, 'unit': force_unit(joint.type),
            'rmse': float(np.sqrt(np.mean(difference[:, j] ** 2))),
            'mae': float(np.mean(np.abs(difference[:, j]))),
            'r_squared': 1.0 - residual / spread if spread > 0 else float('nan'),
            'lag_s': lag(torque[:, j], measured[:, j], period, int(MAX_LAG / period)),
            'peak_measured': float(np.abs(measured[:, j]).max()),
            'share': {t: (v / total if total > 0 else 0.0) for t, v in sizes.items()},
        })
    report = {'samples': int(len(data.time)), 'messages': data.messages,
              'dropped': dict(data.dropped), 'duration_s': float(data.time[-1]),
              'joints': joints}
    if detector is not None:
        report['collisions'] = collision_events(data.time, difference, detector,
                                                model.joint_names)
    return report


def table(report: dict[str, Any]) -> str:
    """Return the report as a text table, one row per joint."""
    terms = list(report['joints'][0]['share'])
    head = (f'{"joint":<16}{"unit":>5}{"RMSE":>10}{"MAE":>10}{"R²":>8}{"lag ms":>9}'
            + ''.join(f'{t[:9]:>10}' for t in terms))
    rows = [head, '-' * len(head)]
    for j in report['joints']:
        rows.append(f'{j["joint"]:<16}{j["unit"]:>5}{j["rmse"]:>10.4g}{j["mae"]:>10.4g}'
                    f'{j["r_squared"]:>8.3f}{1e3 * j["lag_s"]:>9.2f}'
                    + ''.join(f'{100 * j["share"][t]:>9.1f}%' for t in terms))
    dropped = ', '.join(f'{n} {r}' for r, n in report['dropped'].items()) or 'none'
    rows.append(f'{report["samples"]} samples with efforts of {report["messages"]} messages, '
                f'{report["duration_s"]:.2f} s; dropped: {dropped}.  Shares: RMS of each term '
                'over the sum of the terms\' RMS; lag > 0: the measurement comes later.')
    if 'collisions' in report:
        rows.append(f'collisions flagged: {len(report["collisions"])}')
        for event in report['collisions']:
            end = 'the end' if event['end_s'] is None else f'{event["end_s"]:.3f} s'
            rows.append(f'  {event["start_s"]:.3f} s until {end}, at '
                        + ', '.join(f'{name} (peak |τ_ext| {event["peak"][name]:.3g})'
                                    for name in event['joints']))
    return '\n'.join(rows)


def plot(data: EffortData, model: RobotModel, output: Path) -> None:
    """Draw model, measured and their difference per joint over time into ``output``."""
    torque = data.dynamics.torque
    label = next(t.label for t in TERMS if t.name == 'torque')
    joint_panels(model, data.time, [(f'model {label}', torque, {'lw': 1.0}),
                                    ('measured', data.measured, {'lw': 0.8, 'alpha': 0.8}),
                                    ('τ_ext = model − measured', torque - data.measured,
                                     {'lw': 0.8})], output)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description='Compare the model\'s joint torque with the measured effort of '
                               'a recorded JointState topic, per joint.')
    add_effort_bag_arguments(parser)
    parser.add_argument('--json', type=Path, metavar='FILE', help='write the figures as JSON')
    parser.add_argument('--plot', type=Path, metavar='FILE',
                        help='draw model, measured and difference (.png, .pdf or .svg)')
    add_collision_arguments(parser.add_argument_group(
        'collisions on τ_ext (the detector of the node and process_bag)'))
    add_robot_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool; return the exit code."""
    args = _parser().parse_args(argv)
    if args.plot is not None and args.plot.suffix.lower() not in PLOT_FORMATS:
        print(f'{PROG}: error: --plot {str(args.plot)!r} must end in '
              f'{", ".join(PLOT_FORMATS)}', file=sys.stderr)
        return 2

    def work(staged: Staged) -> None:
        model = robot_from_arguments(args)
        for option, target in (('--json', args.json), ('--plot', args.plot)):
            check_output_directory(option, target, BagError)
        collision = collision_options(args, model.dof)
        detector = CollisionDetector(collision['collision_thresholds'], model.dof,
                                     collision['collision_filter'],
                                     collision['collision_duration'],
                                     collision['collision_hold']) \
            if collision['collision_thresholds'] else None
        data = load_effort(args.bag, args.topic, model, args.effort_kind,
                           report=warner(PROG))
        report = compare(data, model, detector)
        print(table(report))
        if args.json is not None:
            staged.file(args.json).write_text(json.dumps(report, indent=2) + '\n',
                                              encoding='utf-8')
        if args.plot is not None:
            plot(data, model, staged.file(args.plot))

    return write_outputs(PROG, work, (BagError, ConfigError, OSError))


if __name__ == '__main__':
    sys.exit(main())
