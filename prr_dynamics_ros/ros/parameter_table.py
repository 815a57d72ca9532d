"""
The node's parameter table of doc/node.md, generated from what the node declares.

    python -m prr_dynamics_ros.ros.parameter_table                       # print it
    python -m prr_dynamics_ros.ros.parameter_table --write doc/node.md   # (make doc)
    python -m prr_dynamics_ros.ros.parameter_table --check doc/node.md

Each row is one parameter of ``inverse_dynamics_node``: the names and
defaults of :func:`.parameters.declared_defaults` (what the node declares),
the description and unit of :data:`.parameters.DESCRIPTIONS`, the range and
"read at start" of :func:`.parameters.descriptor` (what ``ros2 param
describe`` shows), and rclpy's own parameters.  The table goes between
:data:`BEGIN` and :data:`END` in the page; ``--check`` exits 1 when the
page's table is not the generated one.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any, Sequence

from ..params.node import EFFORT_SETTINGS, RCLPY_PARAMETERS
from ..params.prr import FRICTION_KINDS, ROBOT_PARAMETERS
from ..params.robot import PAYLOAD_PARAMETERS, URDF_PARAMETERS
from . import description
from .parameters import declared_defaults, DESCRIPTIONS, descriptor, MODEL_PARAMETERS

BEGIN = '<!-- parameters:begin -->'
END = '<!-- parameters:end -->'
#: How to regenerate the table (said in the page and by --check).
COMMAND = 'python -m prr_dynamics_ros.ros.parameter_table --write doc/node.md (make doc)'
#: rclpy's parameters of every node: (type, default, description, change).
RCLPY = {
    'use_sim_time': ('bool', False, 'the node clock follows /clock (a bag played with '
                     '`ros2 bag play --clock`): recording log times, /diagnostics stamps; the '
                     'estimators use the header stamps either way', 'runtime'),
    'start_type_description_service': ('bool', True, 'rclpy offers ~/get_type_description',
                                       'read only'),
}
_FRICTION = tuple(f'friction.{kind}' for kind in FRICTION_KINDS)
_ESTIMATOR = ('estimator', 'max_gap', 'acceleration_cutoff', 'position_resolution',
              'velocity_noise', 'stamp_jitter', 'snap_noise')
_IO = ('input_qos_depth', 'output_qos_depth', 'publish_coriolis_matrix', 'record_bag',
       'record_storage', 'tool_wrench_timeout', 'warn_throttle_period', 'executor')
#: (heading, names) in the order of the page; a node setting in no group goes to the last.
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ('Robot: the PRR', tuple(n for n in ROBOT_PARAMETERS if n not in _FRICTION)),
    ('Friction (PRR and URDF robots)', _FRICTION),
    ('Payload on the tip link', tuple(PAYLOAD_PARAMETERS)),
    ('Robot: URDF', (*URDF_PARAMETERS, description.PARAMETER)),
    ('Estimator', _ESTIMATOR),
    ('Measured effort', (*EFFORT_SETTINGS, 'payload_window')),
    ('Input, outputs, recording', _IO),
)
#: Element type of the parameters whose default is an empty list (doubles otherwise).
_EMPTY_LISTS = {'fixed_joints': 'string[]'}
_TYPES = {bool: 'bool', int: 'integer', float: 'double', str: 'string'}


def _type(name: str, value: Any) -> str:
    if isinstance(value, list):
        if not value:
            return _EMPTY_LISTS.get(name, 'double[]')
        return f'{_TYPES[type(value[0])]}[]'
    return _TYPES[type(value)]


def _literal(value: Any) -> str:
    """Write a default as a params file writes it."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return f"'{value}'" if not value else value
    if isinstance(value, list):
        return '[' + ', '.join(_literal(v) for v in value) + ']'
    return repr(value)


def _number(value: float) -> str:
    return f'{value:g}'


def _range(name: str) -> str:
    """Return the declared range, as ``ros2 param describe`` gives it ('' for none)."""
    described = descriptor(name)
    ranges = list(described.integer_range) or list(described.floating_point_range)
    if not ranges:
        return ''
    low, high = ranges[0].from_value, ranges[0].to_value
    if math.isinf(high) or high == 2**31 - 1:
        return f'≥ {_number(low)}'
    return f'{_number(low)} to {_number(high)}'


def _change(name: str) -> str:
    if 'read at start' in descriptor(name).additional_constraints:
        return 'read at start'
    return 'runtime, rebuilds the model' if name in MODEL_PARAMETERS else 'runtime'


def _cell(text: str) -> str:
    """Return a description as a table cell (its "read at start" is the change column's)."""
    for said in (' (read at start)', '; read at start', ' read at start;'):
        text = text.replace(said, '')
    return text.replace('|', '\\|').replace('\n', ' ')


def rows() -> list[tuple[str, list[tuple[str, ...]]]]:
    """
    Return (heading, rows) per group; a row is the cells of one parameter.

    Cells: name, type, default, unit, range, change (``read at start``,
    ``runtime``, ``runtime, rebuilds the model`` or ``read only``),
    description.
    """
    defaults = declared_defaults()
    grouped = [name for _, names in GROUPS for name in names]
    missing = [name for name in grouped if name not in defaults]
    if missing:
        raise KeyError(f'grouped but not declared by the node: {missing}')
    other = tuple(name for name in defaults if name not in grouped)
    groups = [*GROUPS, ('Other settings', other)] if other else list(GROUPS)
    table = []
    for heading, names in groups:
        cells = []
        for name in names:
            text, unit, _, _ = DESCRIPTIONS.get(name, ('node setting', '', None, None))
            cells.append((f'`{name}`', _type(name, defaults[name]),
                          f'`{_literal(defaults[name])}`', unit, _range(name), _change(name),
                          _cell(text)))
        table.append((heading, cells))
    cells = []
    for name in RCLPY_PARAMETERS:
        kind, default, text, change = RCLPY[name]
        cells.append((f'`{name}`', kind, f'`{_literal(default)}`', '', '', change, _cell(text)))
    table.append(('rclpy', cells))
    return table


def parameter_names() -> list[str]:
    """Every parameter name the table lists, in its order."""
    return [cells[0].strip('`') for _, group in rows() for cells in group]


def parameter_table() -> str:
    """Return the Markdown of every node parameter: a table per group, under a heading each."""
    lines = []
    for heading, group in rows():
        lines += [f'### {heading}', '',
                  '| parameter | type | default | unit | range | change | description |',
                  '|---|---|---|---|---|---|---|']
        lines += ['| ' + ' | '.join(cells) + ' |' for cells in group]
        lines.append('')
    return '\n'.join(lines)


def block() -> str:
    """Return the table between its markers, with the note that it is generated."""
    return (f'{BEGIN}\n<!-- generated from the node\'s declarations: do not edit here; '
            f'regenerate with {COMMAND} -->\n\n{parameter_table()}\n{END}')


def embedded(page: str) -> str:
    """Return the block between the markers in ``page`` (ValueError when they are missing)."""
    start, end = page.find(BEGIN), page.find(END)
    if start < 0 or end < start:
        raise ValueError(f'no {BEGIN} ... {END} in the page')
    return page[start:end + len(END)]


def embed(page: str) -> str:
    """Return ``page`` with the block between its markers replaced by the generated one."""
    return page.replace(embedded(page), block(), 1)


def main(args: Sequence[str] | None = None) -> int:
    """Print the table, write it into a page, or check a page's (exit 1: it differs)."""
    parser = argparse.ArgumentParser(prog='parameter_table', description=__doc__.split('\n')[1])
    action = parser.add_mutually_exclusive_group()
    action.add_argument('--write', metavar='PAGE', type=Path,
                        help=f'replace the table between {BEGIN} and {END} in PAGE')
    action.add_argument('--check', metavar='PAGE', type=Path,
                        help="exit 1 when PAGE's table is not the generated one")
    options = parser.parse_args(args)
    page = options.write or options.check
    if page is None:
        print(parameter_table())
        return 0
    text = page.read_text(encoding='utf-8')
    try:
        current = embedded(text)
    except ValueError as error:
        print(f'parameter_table: {page}: {error}', file=sys.stderr)
        return 2
    if options.check:
        if current != block():
            print(f'parameter_table: the table of {page} is not the node\'s: regenerate it '
                  f'with {COMMAND}', file=sys.stderr)
            return 1
        return 0
    if current != block():
        page.write_text(embed(text), encoding='utf-8')
        print(f'parameter_table: {page} updated')
    return 0


if __name__ == '__main__':
    sys.exit(main())
