"""
``identify_dynamics``: the robot's inertial parameters and friction from its own recordings.

Reads the JointState topic of each BAG (measured efforts: the total joint
torques, as ``compare_effort`` reads them; a sample repeating the one
before, a held sample, is left out), estimates q̇ with the offline
estimator, builds the window equations (:mod:`..core.identification.equations`:
no q̈) and fits every body's 10 inertial parameters, physically consistent,
with a prior toward the URDF's, and each joint's viscous, Coulomb and
offset friction (:mod:`..core.identification.dynamics`).  Prints, per
joint, the RMS error, NRMSE (RMS error over the standard deviation of the
measured torque) and R² of the nominal and the identified model, on the
training samples and on the validation ones (``--validate BAG...``, or the
last ``--holdout`` fraction of each BAG); the condition number of the
equations; each base parameter (a combination of the inertial parameters)
with its nominal and identified value, its standard error and whether the
data identified it or the prior gave it; the friction with standard errors;
each body's consistency.

``--output PARAMS.yaml`` is a params file for the node (``--params-file``)
and the offline tools (``--config``): the robot's parameters with
``urdf_file`` naming the URDF written beside it (``--output-urdf``, default
PARAMS with ``.urdf``: the input URDF with the identified ``<inertial>`` of
each body on its chain link, the fixed links merged into it without theirs)
and ``friction.viscous``, ``friction.coulomb`` and ``friction.offset``.  A
payload (``--payload-*`` or the config's ``payload.*``) is part of the
identified tip body and is not written again.

Exit codes: 0 done, 1 bad or unreadable input (no efforts, too little
motion, a joint that never moves), 2 bad usage or config, 130/143 on
SIGINT/SIGTERM; then nothing is written.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from .cli import (add_robot_arguments, check_output_directory, robot_from_arguments, Staged,
                  warner, write_outputs)
from .effort_data import EffortData, load_effort
from .figures import joint_panels
from .identify_friction import nest, robot_parameters
from ..core.errors import ConfigError, UrdfError
from ..core.identification.consistent import PRIOR_WEIGHT
from ..core.identification.dynamics import DynamicsFit, fit_dynamics, IDENTIFIED
from ..core.identification.equations import (Equations, MIN_SPEED, stack, WINDOW,
                                             window_equations)
from ..core.model import RobotModel
from ..core.robot import urdf
from ..core.robot.inertial import body_names, inconsistency, PER_BODY
from ..core.robot.urdf_writer import with_inertials
from ..io.bags import BagError
from ..params.files import NODE_NAME
from ..params.robot import PAYLOAD_PARAMETERS, resolve_path
from ..schema import force_unit, JOINT_STATES_BAG

PROG = 'identify_dynamics'
PLOT_FORMATS = ('.png', '.pdf', '.svg')


def _source_text(parameters: Mapping[str, Any]) -> str:
    """Return the URDF text of the robot's parameters; ConfigError for the PRR."""
    description = parameters.get('robot_description') or ''
    if isinstance(description, str) and description.strip():
        return description
    location = parameters.get('urdf_file') or ''
    if not isinstance(location, str) or not location.strip():
        raise ConfigError('identify_dynamics needs a URDF robot, to write the identified '
                          'inertials into: give --urdf FILE, or a --config that sets '
                          'urdf_file or robot_description')
    path = resolve_path(location)
    try:
        return Path(path).read_text(encoding='utf-8-sig')
    except OSError as error:
        raise ConfigError(f'cannot read URDF file {path!r}: {error.strerror}') from None
    except UnicodeDecodeError as error:
        raise ConfigError(f'URDF file {path!r} is not UTF-8 text: {error.reason}') from None


def _parsed(parameters: Mapping[str, Any], text: str) -> urdf.UrdfChain:
    """Return the chain of ``text`` as the robot's parameters choose it."""
    return urdf.urdf_chain(text, parameters.get('root_link') or None,
                           parameters.get('tip_link') or None,
                           parameters.get('urdf_gravity', urdf.DEFAULT_GRAVITY),
                           parameters.get('fixed_joints') or ())


def params_file(parameters: Mapping[str, Any], urdf_path: Path, fit: DynamicsFit) -> str:
    """Return the params file: ``parameters`` with the identified URDF and friction."""
    values = {name: value for name, value in parameters.items()
              if name not in ('robot_description', 'urdf_file', *PAYLOAD_PARAMETERS)}
    values = {'urdf_file': str(urdf_path.resolve()), **values}
    n = len(fit.noise)
    values['friction.viscous'] = [round(float(v), 6) for v in fit.friction[:n]]
    values['friction.coulomb'] = [round(float(v), 6) for v in fit.friction[n:2 * n]]
    values['friction.offset'] = [round(float(v), 6) for v in fit.friction[2 * n:]]
    header = ('# Dynamics identified by identify_dynamics: urdf_file holds the identified '
              'inertials (a payload carried while recording is part of the last body);\n'
              '# friction viscous [N s/m, N m s/rad], Coulomb [N, N m], offset [N, N m]\n')
    return header + yaml.safe_dump({NODE_NAME: {'ros__parameters': nest(values)}},
                                   sort_keys=False, default_flow_style=None)


def _recording(bag: Path, topic: str, model: RobotModel, window: float, min_speed: float
               ) -> tuple[EffortData, Equations]:
    data = load_effort(bag, topic, model, drop_repeated=True, report=warner(PROG))
    try:
        equations = window_equations(model, data.time, data.q, data.qd, data.measured,
                                     window, min_speed)
    except ValueError as error:
        raise BagError(f'{str(bag)!r}: {error}') from None
    return data, equations


def report(model: RobotModel, identified: RobotModel, fit: DynamicsFit,
           training: Sequence[tuple[EffortData, np.ndarray]],
           validation: Sequence[tuple[EffortData, np.ndarray]]) -> dict[str, Any]:
    """Return the report of the identification (JSON-ready)."""
    n = model.dof
    names = model.joint_names
    sets = {'training': training, 'validation': validation}
    figures: dict[str, Any] = {}
    for label, parts in sets.items():
        if not parts:
            continue
        figures[label] = {}
        for kind, robot in (('nominal', model), ('identified', identified)):
            squares = np.zeros(n)
            spread = np.zeros(n)
            count = 0
            for data, rows in parts:
                torque = robot.inverse_dynamics(data.q[rows], data.qd[rows],
                                                data.qdd[rows]).torque
                squares += np.sum((torque - data.measured[rows]) ** 2, axis=0)
                spread += np.sum((data.measured[rows] - data.measured[rows].mean(0)) ** 2, 0)
                count += int(np.count_nonzero(rows))
            rms = np.sqrt(squares / count)
            with np.errstate(divide='ignore', invalid='ignore'):
                nrmse = np.sqrt(squares / spread)
            figures[label][kind] = {'rms': rms.tolist(), 'nrmse': nrmse.tolist(),
                                    'r_squared': (1 - nrmse ** 2).tolist(), 'samples': count}
    parameter_names = body_names(names)
    bodies = fit.inertial.reshape(n, PER_BODY)
    nominal = model.inertial_parameters.reshape(n, PER_BODY)
    return {
        'joints': names,
        'units': [force_unit(joint.type) for joint in model.chain.joints],
        'errors': figures,
        'condition_number': fit.condition,
        'noise': fit.noise.tolist(),
        'equations_per_joint': fit.rows.tolist(),
        'solver': fit.solver, 'status': fit.status,
        'base_parameters': [
            {'combination': text, 'nominal': float(b0), 'identified': float(b),
             'standard_error': float(se), 'source': 'data' if ok else 'prior'}
            for text, b0, b, se, ok in zip(fit.base.describe(parameter_names),
                                           fit.base_nominal, fit.base_values,
                                           fit.base_errors, fit.identified)],
        'friction': {kind: [{'value': float(fit.friction[k * n + j]),
                             'standard_error': float(fit.friction_errors[k * n + j])}
                            for j in range(n)]
                     for k, kind in enumerate(('viscous', 'coulomb', 'offset'))},
        'bodies': [{'joint': name, 'nominal_mass': float(p0[0]), 'mass': float(p[0]),
                    'com': (p[1:4] / p[0]).tolist(), 'consistent': inconsistency(p) is None}
                   for name, p0, p in zip(names, nominal, bodies)],
    }


def table(result: Mapping[str, Any]) -> str:
    """Return the report as text: errors per joint, parameters, friction, bodies."""
    names, units = result['joints'], result['units']
    lines = []
    for label, figures in result['errors'].items():
        nominal, identified = figures['nominal'], figures['identified']
        lines.append(f'{label} ({identified["samples"]} samples): per joint, nominal → '
                     'identified')
        head = f'  {"joint":<22}{"RMS":>22}{"NRMSE":>20}{"R²":>18}'
        lines += [head, '  ' + '-' * (len(head) - 2)]
        for j, name in enumerate(names):
            lines.append(
                f'  {name:<22}{nominal["rms"][j]:>9.3g} → {identified["rms"][j]:<8.3g}'
                f'{units[j]:<4}{100 * nominal["nrmse"][j]:>7.1f}% → '
                f'{100 * identified["nrmse"][j]:<6.1f}%  {nominal["r_squared"][j]:>7.3f} → '
                f'{identified["r_squared"][j]:<7.3f}')
    base = result['base_parameters']
    data = sum(1 for b in base if b['source'] == 'data')
    lines.append(f'condition number of the weighted base regressor (unit columns): '
                 f'{result["condition_number"]:.3g}; {data} of {len(base)} base parameters '
                 f'identified (standard error ≤ {100 * IDENTIFIED:g} % of their size), the '
                 f'others from the prior')
    lines.append(f'  {"base parameter":<58}{"nominal":>11}{"identified":>12}{"± s.e.":>10}'
                 '  source')
    for b in base:
        text = b['combination'] if len(b['combination']) <= 56 else \
            b['combination'][:53] + '...'
        lines.append(f'  {text:<58}{b["nominal"]:>11.4g}{b["identified"]:>12.4g}'
                     f'{b["standard_error"]:>10.2g}  {b["source"]}')
    lines.append(f'  {"friction":<22}{"viscous (/s)":>20}{"Coulomb":>20}{"offset":>20}'
                 f'{"noise σ":>10}')
    friction = result['friction']
    for j, name in enumerate(names):
        cells = ''.join(f'{friction[k][j]["value"]:>10.4g} ± '
                        f'{friction[k][j]["standard_error"]:<7.2g}'
                        for k in ('viscous', 'coulomb', 'offset'))
        lines.append(f'  {name:<22}{cells}{result["noise"][j]:>10.3g}  [{units[j]}]')
    lines.append('  body of               mass nominal → identified [kg]   consistent')
    for body in result['bodies']:
        lines.append(f'  {body["joint"]:<22}{body["nominal_mass"]:>12.4g} → '
                     f'{body["mass"]:<12.4g}     {"yes" if body["consistent"] else "NO"}')
    lines.append(f'NRMSE: RMS error over the standard deviation of the measured torque; '
                 f'standard errors of the data alone (weighted least squares of the base '
                 f'parameters); solver {result["solver"]} ({result["status"]}).')
    return '\n'.join(lines)


def plot(model: RobotModel, identified: RobotModel, data: EffortData, rows: np.ndarray,
         output: Path) -> None:
    """Draw measured, nominal and identified torque per joint over ``rows`` of ``data``."""
    nominal, fitted = (robot.inverse_dynamics(data.q[rows], data.qd[rows],
                                              data.qdd[rows]).torque
                       for robot in (model, identified))
    joint_panels(model, data.time[rows],
                 [('measured', data.measured[rows], {'lw': 1.0, 'color': 'k'}),
                  ('nominal URDF', nominal, {'lw': 0.8, 'alpha': 0.8}),
                  ('identified', fitted, {'lw': 0.8, 'alpha': 0.9})], output, height=1.9)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description='Identify the inertial parameters (physically consistent) and '
                               'the friction of a robot from the measured efforts of its '
                               'recorded JointState topics.')
    parser.add_argument('bags', metavar='BAG', type=Path, nargs='+',
                        help='rosbag2 bag or ROS 1 .bag of an exciting motion')
    parser.add_argument('--topic', default=JOINT_STATES_BAG,
                        help=f'JointState topic with total joint torques as efforts '
                             f'(default: {JOINT_STATES_BAG})')
    parser.add_argument('--output', type=Path, required=True, metavar='PARAMS.yaml',
                        help='write the params file of the identified robot')
    parser.add_argument('--output-urdf', type=Path, metavar='FILE',
                        help='write the identified URDF here (default: PARAMS with .urdf)')
    check = parser.add_mutually_exclusive_group()
    check.add_argument('--validate', type=Path, nargs='+', metavar='BAG', default=[],
                       help='recordings to validate on (not fitted)')
    check.add_argument('--holdout', type=float, metavar='FRACTION',
                       help='validate on the last FRACTION of each BAG\'s duration (not '
                            'fitted)')
    parser.add_argument('--json', type=Path, metavar='FILE', help='write the report as JSON')
    parser.add_argument('--plot', type=Path, metavar='FILE',
                        help='draw measured, nominal and identified torques of the '
                             'validation (else training) samples (.png, .pdf or .svg)')
    fit = parser.add_argument_group('the fit')
    fit.add_argument('--window', type=float, default=WINDOW, metavar='S',
                     help=f'average the equations over windows of S seconds (default: '
                          f'{WINDOW:g})')
    fit.add_argument('--min-speed', type=float, default=MIN_SPEED, metavar='V',
                     help='leave out a joint\'s equation in windows with a sample slower '
                          f'than V (default: {MIN_SPEED:g})')
    fit.add_argument('--prior-weight', type=float, default=PRIOR_WEIGHT, metavar='W',
                     help='weight of the prior toward the URDF\'s inertials (0: none; '
                          f'default: {PRIOR_WEIGHT:g})')
    add_robot_arguments(parser)
    return parser


def _check_arguments(args: argparse.Namespace) -> None:
    if not args.window > 0:
        raise ConfigError(f'--window must be > 0, got {args.window:g}')
    if not args.min_speed >= 0:
        raise ConfigError(f'--min-speed must be >= 0, got {args.min_speed:g}')
    if not args.prior_weight >= 0:
        raise ConfigError(f'--prior-weight must be >= 0, got {args.prior_weight:g}')
    if args.holdout is not None and not 0 < args.holdout < 1:
        raise ConfigError(f'--holdout must be between 0 and 1, got {args.holdout:g}')
    if args.plot is not None and args.plot.suffix.lower() not in PLOT_FORMATS:
        raise ConfigError(f'--plot {str(args.plot)!r} must end in {", ".join(PLOT_FORMATS)}')


def identify(args: argparse.Namespace, staged: Staged) -> None:
    """Do the work of the command line ``args``, writing its outputs through ``staged``."""
    _check_arguments(args)
    began = time.perf_counter()
    model = robot_from_arguments(args)
    parameters = robot_parameters(args)
    text = _source_text(parameters)
    urdf_path = args.output_urdf or args.output.with_suffix('.urdf')
    for option, target in (('--output', args.output), ('--output-urdf', urdf_path),
                           ('--json', args.json), ('--plot', args.plot)):
        check_output_directory(option, target, BagError)
    chain = _parsed(parameters, text)
    if chain.chain.joint_names != model.joint_names:
        raise ConfigError(f'the URDF\'s chain {chain.chain.joint_names} is not the robot\'s '
                          f'{model.joint_names}')
    training, validation, parts = [], [], []
    for bag in args.bags:
        data, equations = _recording(bag, args.topic, model, args.window, args.min_speed)
        if args.holdout is None:
            training.append((data, np.ones(len(data.time), bool)))
            parts.append(equations)
            continue
        split = (1 - args.holdout) * data.time[-1]
        training.append((data, data.time < split))
        validation.append((data, data.time >= split))
        parts.append(equations.select(equations.start + equations.duration <= split))
    for bag in args.validate:
        data = load_effort(bag, args.topic, model, drop_repeated=True, report=warner(PROG))
        validation.append((data, np.ones(len(data.time), bool)))
    try:
        fit = fit_dynamics(model, stack(parts), args.prior_weight)
    except ValueError as error:
        raise BagError(f'cannot identify the dynamics: {error}') from None
    identified = model.with_parameters(fit.inertial, fit.friction)
    written = with_inertials(text, chain.links, fit.inertial)
    try:
        check = _parsed(parameters, written)
    except UrdfError as error:
        raise BagError(f'the identified URDF does not read back: {error}') from None
    if not np.allclose(RobotModel(check.chain).inertial_parameters, fit.inertial,
                       rtol=1e-9, atol=1e-12):
        raise BagError('the identified URDF does not read back as the identified bodies')
    result = report(model, identified, fit, training, validation)
    result['seconds'] = time.perf_counter() - began
    result['repeated_samples_left_out'] = sum(data.repeated for data, _ in training)
    print(table(result))
    staged.file(urdf_path).write_text(written, encoding='utf-8')
    staged.file(args.output).write_text(params_file(parameters, urdf_path, fit),
                                        encoding='utf-8')
    if args.json is not None:
        staged.file(args.json).write_text(json.dumps(result, indent=2) + '\n',
                                          encoding='utf-8')
    if args.plot is not None:
        data, rows = (validation or training)[0]
        plot(model, identified, data, rows, staged.file(args.plot))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool; return the exit code."""
    args = _parser().parse_args(argv)
    code = write_outputs(PROG, lambda staged: identify(args, staged),
                         (BagError, ConfigError, OSError))
    if code == 0:
        print(f'{PROG}: wrote {args.output} and '
              f'{args.output_urdf or args.output.with_suffix(".urdf")}')
    return code


if __name__ == '__main__':
    sys.exit(main())
