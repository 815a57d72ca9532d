"""
``identify_payload``: the payload on the tip link from a recording's measured effort.

Fits the 10 inertial parameters of a payload on the tip link, the rest of
the model fixed (:mod:`..core.identification.payload`): τ_measured −
τ_model = Y_tip·(π_payload − π_current), averaged over windows of
``--window`` s (the inertia term from B(q) and the change of q̇, no q̈; the
model evaluated every ``--step`` s within a window); q̇ from the offline
estimator.  The payload the robot options or ``--config`` give (``payload.*``,
``--payload-*``) is replaced by the fit, which does not depend on it.  When
the motion does not excite the inertia, the mass and centre of mass of a
point mass are fitted (and the output says so); when it does not determine
those either (a static pose gives the mass and the centre of mass across
gravity only), nothing is fitted.  Prints the fit with standard errors;
``--output FILE.yaml`` writes a params file that ``--params-file`` (the node)
and ``--config`` (the offline tools) accept: the robot's parameters with
``payload.mass``, ``payload.com`` and ``payload.inertia`` replaced.

Exit codes: 0 done, 1 bad or unreadable input (no efforts, a motion that
does not determine the payload), 2 bad usage or config.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from .cli import (add_robot_arguments, check_output_directory, robot_from_arguments, Staged,
                  write_outputs)
from .effort_data import add_effort_bag_arguments, load_effort
from .identify_friction import nest, robot_parameters
from ..core.errors import ConfigError, IdentificationError
from ..core.identification.payload import identify_payload, PayloadFit, STEP, WINDOW
from ..core.model import RobotModel
from ..core.robot.chain import Link
from ..io.bags import BagError
from ..params.files import NODE_NAME, read_parameters
from ..params.robot import payload, PAYLOAD_PARAMETERS

PROG = 'identify_payload'


def current_payload(args: argparse.Namespace) -> Link:
    """Return the payload the options give the model: ``--payload-*``, else ``--config``'s."""
    given = {'payload.mass': args.payload_mass, 'payload.com': args.payload_com,
             'payload.inertia': args.payload_inertia}
    if any(value is not None for value in given.values()):
        return payload({name: PAYLOAD_PARAMETERS[name] if value is None else value
                        for name, value in given.items()})
    return payload(read_parameters(args.config) if args.config is not None else {})


def params_file(parameters: Mapping[str, Any], fit: PayloadFit) -> str:
    """Return the params file: ``parameters`` (flat) with the fitted ``payload.*``."""
    values = {name: value for name, value in parameters.items()
              if name not in PAYLOAD_PARAMETERS}
    values.update(fit.parameter_values())
    header = (f'# Payload identified by {PROG} ({fit.fitted}): mass [kg], centre of mass [m] '
              f'and inertia about it [kg m^2, ixx ixy ixz iyy iyz izz] in the tip link '
              f'frame\n')
    return header + yaml.safe_dump({NODE_NAME: {'ros__parameters': nest(values)}},
                                   sort_keys=False, default_flow_style=None)


def identify(bag: str | Path, topic: str, model: RobotModel, current: Link,
             effort_kind: str = 'total', window: float = WINDOW,
             step: float = STEP) -> PayloadFit:
    """
    Fit the payload on ``model``'s tip link (which holds ``current``) to ``topic`` of ``bag``.

    Raises :class:`BagError` for an unreadable recording, one without
    efforts, or a motion that does not determine the payload.
    """
    data = load_effort(bag, topic, model, effort_kind)
    try:
        return identify_payload(model, data.time, data.q, data.qd, data.measured, current,
                                window, step)
    except IdentificationError as error:
        raise BagError(f'cannot identify the payload: {error}') from None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description='Identify the payload on the tip link (mass, centre of mass, '
                               'inertia) from the measured effort of a recorded JointState '
                               'topic.')
    add_effort_bag_arguments(parser)
    parser.add_argument('--window', type=float, default=WINDOW, metavar='S',
                        help=f'fit the means over windows of S seconds (default: {WINDOW:g})')
    parser.add_argument('--step', type=float, default=STEP, metavar='S',
                        help='evaluate the model every S seconds within a window (0: every '
                             f'sample; default: {STEP:g})')
    parser.add_argument('--output', type=Path, metavar='FILE.yaml',
                        help="write the robot's params file with the fitted payload")
    add_robot_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool; return the exit code."""
    args = _parser().parse_args(argv)

    def work(staged: Staged) -> None:
        if not args.window > 0:
            raise ConfigError(f'--window must be > 0, got {args.window:g}')
        if not args.step >= 0:
            raise ConfigError(f'--step must be >= 0, got {args.step:g}')
        model = robot_from_arguments(args)
        current = current_payload(args)
        parameters = robot_parameters(args) if args.output is not None else {}
        check_output_directory('--output', args.output, BagError)
        fit = identify(args.bag, args.topic, model, current, args.effort_kind, args.window,
                       args.step)
        print(fit.describe())
        if args.output is not None:
            staged.file(args.output).write_text(params_file(parameters, fit), encoding='utf-8')

    code = write_outputs(PROG, work, (BagError, ConfigError, OSError))
    if code == 0 and args.output is not None:
        print(f'{PROG}: wrote {args.output}')
    return code


if __name__ == '__main__':
    sys.exit(main())
