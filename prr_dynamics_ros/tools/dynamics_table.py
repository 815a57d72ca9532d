"""``dynamics_table``: τ and its terms along the report's test trajectory, as a table."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence, TextIO

import numpy as np

from ..core.errors import ConfigError
from ..core.model import RobotModel
from ..params.robot import load_robot
from ..core.robot.prr import AMPLITUDES, report_trajectory
from ..schema import force_unit, published_terms


def format_table(model: RobotModel, times: Sequence[float]) -> str:
    """Render τ, inertia, Coriolis, gravity (and friction) per joint at ``times`` [s]."""
    t = np.asarray(times, dtype=float)
    dynamics = model.inverse_dynamics(*report_trajectory(t))
    terms = published_terms(model)
    header = f"{'t [s]':>7} {'joint':<8} {'unit':<4}" + ''.join(f'{n:>12}' for n in terms)
    lines = [header, '-' * len(header)]
    for k, instant in enumerate(t):
        for j, joint in enumerate(model.chain.joints):
            values = ''.join(f'{round(getattr(dynamics, n)[k, j], 3) + 0.0:12.3f}' for n in terms)
            lines.append(f'{instant:7.3f} {joint.name:<8} {force_unit(joint.type):<4}{values}')
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None, out: TextIO | None = None) -> int:
    """Print the table to ``out`` (default: standard output); exit 2 on a bad config."""
    out = sys.stdout if out is None else out
    parser = argparse.ArgumentParser(
        prog='dynamics_table',
        description='Inverse dynamics of the PRR arm along the report trajectory '
                    'q1 = sin t, q2 = cos 2t, q3 = sin 3t.')
    parser.add_argument('--config',
                        help='ROS 2 params file (default: config/prr.yaml); a URDF robot it '
                             'names must have 3 joints')
    parser.add_argument('--times', type=float, nargs='+',
                        default=[0.0, np.pi / 4, np.pi / 2, np.pi, 3 * np.pi / 2],
                        help='instants in seconds (default: 0, π/4, π/2, π, 3π/2)')
    args = parser.parse_args(argv)
    try:
        model = load_robot(args.config)
    except ConfigError as error:
        parser.exit(2, f'dynamics_table: error: {error}\n')
    if model.dof != len(AMPLITUDES):
        parser.exit(2, f'dynamics_table: error: the report trajectory moves {len(AMPLITUDES)} '
                       f'joints; the robot of {args.config} has {model.dof}\n')
    print('Inverse dynamics along q1 = sin t, q2 = cos 2t, q3 = sin 3t '
          '(torque = inertia + coriolis + gravity + friction)', file=out)
    print(format_table(model, args.times), file=out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
