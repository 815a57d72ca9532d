"""
``identify_friction``: per-joint viscous and Coulomb friction from a recording's measured effort.

Fits τ_measured − τ_rigid-body = b·q̇ + c·sign(q̇) (+ o with ``--offset``)
per joint by least squares over the recording, averaged over windows of
``--window`` s (:func:`..core.identification.friction.fit_friction_windows`: the
inertia term from B(q) and the change of q̇ over each window, no q̈); q̇
from the offline estimator; ``--held-effort`` integrates the efforts as
torques held from their stamp to the next sample.  Prints each coefficient
with its standard error and the fit's R² and RMS;
``--output FILE.yaml`` writes a params file that ``--params-file`` (the
node) and ``--config`` (the offline tools) accept: the robot's parameters
with ``friction.viscous`` and ``friction.coulomb`` (and with ``--offset``
``friction.offset``) replaced (for a URDF robot they override the URDF's
``<dynamics>``).

Exit codes: 0 done, 1 bad or unreadable input (or a motion that does not
separate the coefficients), 2 bad usage or config.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import yaml

from .cli import (add_robot_arguments, check_output_directory, robot_from_arguments, Staged,
                  warner, write_outputs)
from .effort_data import add_effort_bag_arguments, load_effort
from ..core.identification.friction import fit_friction_windows, FrictionFit, WINDOW
from ..core.errors import ConfigError
from ..params.files import default_config_path, NODE_NAME, read_parameters
from ..core.model import RobotModel
from ..io.bags import BagError
from ..schema import force_unit

PROG = 'identify_friction'
#: Samples slower than this (and their windows) are left out [rad/s or m/s]: near a
#: reversal sign(q̇) of the estimated q̇ is uncertain, and a joint may stick.
MIN_SPEED = 0.1


def nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Turn dotted parameter names into the nested mapping of a params file."""
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        *parents, leaf = name.split('.')
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def robot_parameters(args: argparse.Namespace) -> dict[str, Any]:
    """Return the robot's parameters (flat, as in a params file) that the options name."""
    if args.config is not None:
        return read_parameters(args.config)
    if args.urdf is None:
        return read_parameters(default_config_path())
    values: dict[str, Any] = {'urdf_file': str(Path(args.urdf).resolve())
                              if '://' not in args.urdf else args.urdf}
    if args.root_link:
        values['root_link'] = args.root_link
    if args.tip_link:
        values['tip_link'] = args.tip_link
    if args.fixed_joints:
        values['fixed_joints'] = list(args.fixed_joints)
    if args.gravity:
        values['urdf_gravity'] = list(args.gravity)
    return values


def params_file(parameters: Mapping[str, Any], fits: Sequence[FrictionFit],
                offset: bool = False) -> str:
    """
    Return the params file: ``parameters`` with the fitted friction.

    Negative viscous and Coulomb fits are written as 0; with ``offset`` the
    fitted offsets are written too (``friction.offset``, either sign).
    """
    values = dict(parameters)
    values['friction.viscous'] = [round(max(0.0, f.viscous), 6) for f in fits]
    values['friction.coulomb'] = [round(max(0.0, f.coulomb), 6) for f in fits]
    if offset:
        values['friction.offset'] = [round(f.offset, 6) for f in fits]
    header = ('# Friction identified by identify_friction (viscous [N s/m, N m s/rad], '
              'Coulomb [N, N m]' + (', offset [N, N m]' if offset else '')
              + '; negative viscous and Coulomb fits written as 0)\n')
    return header + yaml.safe_dump({NODE_NAME: {'ros__parameters': nest(values)}},
                                   sort_keys=False, default_flow_style=None)


def table(names: Sequence[str], units: Sequence[str], fits: Sequence[FrictionFit],
          offset: bool) -> str:
    """Return the fits as a text table, one row per joint, with standard errors."""
    head = (f'{"joint":<16}{"viscous (/s)":>22}{"Coulomb":>20}'
            + (f'{"offset":>20}' if offset else '') + f'{"R²":>8}{"RMS":>10}{"windows":>9}')
    rows = [head, '-' * len(head)]
    for name, unit, f in zip(names, units, fits):
        rows.append(f'{name:<16}{f.viscous:>11.4g} ± {f.viscous_error:<8.2g}'
                    f'{f.coulomb:>9.4g} ± {f.coulomb_error:<8.2g}'
                    + (f'{f.offset:>9.4g} ± {f.offset_error:<8.2g}' if offset else '')
                    + f'{f.r_squared:>8.3f}{f.rms:>10.3g}{f.windows:>9d}  [{unit}]')
    rows.append('± one standard error (of independent window residuals); R² and RMS of the '
                'fit to the window means of τ_measured − τ_rigid-body.')
    return '\n'.join(rows)


def identify(bag: str | Path, topic: str, model: RobotModel, effort_kind: str = 'total',
             offset: bool = False, min_speed: float = MIN_SPEED, window: float = WINDOW,
             held: bool = False, report: Callable[[str], None] | None = None
             ) -> list[FrictionFit]:
    """
    Fit the friction of ``model``'s joints to the efforts of ``topic`` in ``bag``.

    ``held``: the efforts are torques held from their stamp to the next
    sample (a controller's commands), not instantaneous measurements.
    Raises :class:`BagError` for an unreadable recording or a motion that
    does not separate the coefficients; ``report`` gets the line about a
    recording that was not closed (:func:`.effort_data.load_effort`).
    """
    data = load_effort(bag, topic, model, effort_kind, report=report)
    known = data.measured - data.dynamics.coriolis - data.dynamics.gravity
    effort = None
    if held:
        effort = data.measured - (data.dynamics.gravity if effort_kind == 'gravity_compensated'
                                  else 0.0)
        known = known - effort
    try:
        return fit_friction_windows(data.time, data.qd, data.dynamics.mass_matrix, known,
                                    offset, min_speed, window, effort)
    except ValueError as error:
        raise BagError(f'cannot identify friction: {error}') from None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description='Identify per-joint viscous and Coulomb friction from the '
                               'measured effort of a recorded JointState topic.')
    add_effort_bag_arguments(parser)
    parser.add_argument('--offset', action='store_true',
                        help='also fit a constant offset per joint (a sensor bias)')
    parser.add_argument('--min-speed', type=float, default=MIN_SPEED, metavar='V',
                        help='leave out the windows with a sample slower than V '
                             f'(default: {MIN_SPEED:g})')
    parser.add_argument('--window', type=float, default=WINDOW, metavar='S',
                        help=f'fit the means over windows of S seconds (default: {WINDOW:g})')
    parser.add_argument('--held-effort', action='store_true',
                        help='the efforts are torques held from their stamp to the next '
                             'sample (a controller\'s commands at the sampling rate), not '
                             'instantaneous measurements')
    parser.add_argument('--output', type=Path, metavar='FILE.yaml',
                        help='write the robot\'s params file with the fitted friction')
    add_robot_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool; return the exit code."""
    args = _parser().parse_args(argv)

    def work(staged: Staged) -> None:
        if not args.min_speed >= 0:
            raise ConfigError(f'--min-speed must be >= 0, got {args.min_speed:g}')
        if not args.window > 0:
            raise ConfigError(f'--window must be > 0, got {args.window:g}')
        model = robot_from_arguments(args)
        parameters = robot_parameters(args) if args.output is not None else {}
        check_output_directory('--output', args.output, BagError)
        fits = identify(args.bag, args.topic, model, args.effort_kind, args.offset,
                        args.min_speed, args.window, args.held_effort, warner(PROG))
        units = [force_unit(joint.type) for joint in model.chain.joints]
        print(table(model.joint_names, units, fits, args.offset))
        if args.output is not None:
            staged.file(args.output).write_text(params_file(parameters, fits, args.offset),
                                                encoding='utf-8')

    code = write_outputs(PROG, work, (BagError, ConfigError, OSError))
    if code == 0 and args.output is not None:
        print(f'{PROG}: wrote {args.output}')
    return code


if __name__ == '__main__':
    sys.exit(main())
