"""
Which robot a set of node parameters describes: the built-in PRR or a URDF robot.

The node and the offline tools' ``--config`` read the same parameters.  When
``robot_description`` (URDF XML text, as robot_state_publisher takes it) or
``urdf_file`` (a path, a ``package://PACKAGE/PATH`` or a ``file://`` URI) is
set, the robot comes from that URDF, with the chain from ``root_link`` to
``tip_link`` ('' = the default chain), the ``fixed_joints`` locked at 0 and
``urdf_gravity`` (m/s², in the URDF root link's frame); the PRR parameters of
``config/prr.yaml`` are then ignored.  Otherwise the robot is the PRR and the
URDF-only parameters must keep their defaults.  No ROS imports here.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from dataclasses import dataclass
from typing import Any, Collection, Iterable, Mapping

import numpy as np

from ..core.errors import ConfigError, UrdfError
from ..core.model import RobotModel
from ..core.robot import urdf
from ..core.robot.chain import Link, with_payload
from .files import (default_config_path, flatten, package_defaults, package_file, PACKAGE,
                    read_parameters, share_directory)
from .node import node_only_parameters
from .prr import chain_of, FRICTION_KINDS, friction_values, ROBOT_PARAMETERS, validate_parameters
from .values import inertia_tensor, number, numbers

#: The URDF parameters and their defaults ('' = off / default chain).
URDF_PARAMETERS: dict[str, Any] = {
    'robot_description': '',
    'urdf_file': '',
    'root_link': '',
    'tip_link': '',
    'fixed_joints': [],
    'urdf_gravity': list(urdf.DEFAULT_GRAVITY),
}
#: The payload on the tip link and its defaults (none): mass [kg], centre of mass [m] in
#: the tip link's frame, inertia about that centre [kg·m²] as [ixx, ixy, ixz, iyy, iyz, izz].
PAYLOAD_PARAMETERS: dict[str, Any] = {
    'payload.mass': 0.0,
    'payload.com': [0.0, 0.0, 0.0],
    'payload.inertia': [0.0] * 6,
}
#: The parameters that select a URDF robot.
SOURCES = ('robot_description', 'urdf_file')
_PREVIEW = 60


@dataclass(frozen=True)
class RobotSource:
    """
    The robot a parameter set describes.

    ``source`` is ``'robot_description'`` or ``'urdf_file'`` for a URDF robot
    (``chain`` then holds what :func:`urdf.urdf_chain` read), ``None`` for
    the built-in PRR.
    """

    model: RobotModel
    source: str | None = None
    location: str = ''
    chain: urdf.UrdfChain | None = None
    fixed_joints: tuple[str, ...] = ()
    payload: Link = Link(0.0, np.zeros(3), np.zeros((3, 3)))

    def describe(self) -> str:
        """Say where a URDF robot came from and list its joints ('' for the PRR)."""
        chain = self.chain
        if chain is None:
            return ''
        gravity = ' '.join(f'{g:g}' for g in chain.chain.gravity)
        joints = f'{self.model.dof} joint{"s" if self.model.dof != 1 else ""}'
        lines = [f'robot {chain.robot_name!r} from {self.source} ({self.location}): '
                 f'{joints} from root_link {chain.root_link!r} to tip_link '
                 f'{chain.tip_link!r}, urdf_gravity [{gravity}] m/s² in {chain.root_link!r}; '
                 f'the PRR parameters ({_prr_summary()}) are ignored']
        lines += [f'  {line}' for line in urdf.describe(chain.chain).splitlines()]
        if self.payload.mass:
            lines.append(f'  payload: {describe_payload(self.payload)}')
        if self.fixed_joints:
            lines.append(f'  fixed at 0: {", ".join(self.fixed_joints)}')
        if chain.dropped_links:
            lines.append(f'  links left out: {", ".join(chain.dropped_links)}')
        return '\n'.join(lines)


def _prr_summary() -> str:
    groups: dict[str, None] = {}
    for name in ROBOT_PARAMETERS:
        head, dot, _ = name.partition('.')
        groups[f'{head}.*' if dot else head] = None
    return ', '.join(groups)


def _preview(text: str) -> str:
    return repr(text if len(text) <= _PREVIEW else text[:_PREVIEW] + '...')


def _string(values: Mapping[str, Any], name: str) -> str:
    value = values.get(name, URDF_PARAMETERS[name])
    if not isinstance(value, str):
        raise ConfigError(f'{name} must be a string, got {value!r}')
    return value


def _fixed_joints(value: Any) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value] if value else []
    if (not isinstance(value, (list, tuple))
            or not all(isinstance(v, str) and v.strip() for v in value)):
        raise ConfigError(f'fixed_joints must be a list of joint names, got {value!r}')
    return tuple(value)


def _gravity(value: Any) -> list[float]:
    if (not isinstance(value, (list, tuple)) or len(value) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in value)):
        raise ConfigError(f'urdf_gravity must be 3 finite numbers (m/s², in the URDF root '
                          f'link frame), got {value!r}')
    return [float(v) for v in value]


def payload(values: Mapping[str, Any]) -> Link:
    """
    Return the payload of the ``payload.*`` parameters (defaults where absent), checked.

    Raises :class:`ConfigError` for a value that is not finite, a negative
    mass or an inertia that is not positive definite (all zeros, a point
    mass, is accepted).
    """
    mass = number('payload.mass', values.get('payload.mass', PAYLOAD_PARAMETERS['payload.mass']))
    if mass < 0.0:
        raise ConfigError(f'payload.mass must be >= 0 kg, got {mass!r}')
    com = numbers('payload.com', values.get('payload.com', PAYLOAD_PARAMETERS['payload.com']), 3)
    raw = values.get('payload.inertia', PAYLOAD_PARAMETERS['payload.inertia'])
    if isinstance(raw, (list, tuple)) and len(raw) == 6 and not numbers(
            'payload.inertia', raw, 6).any():
        inertia = np.zeros((3, 3))
    else:
        inertia = inertia_tensor('payload.inertia', raw)
    return Link(mass, com, inertia)


def describe_payload(load: Link) -> str:
    """Say what payload is attached ('none' for a massless one)."""
    if load.mass == 0.0:
        return 'none'
    com = ', '.join(f'{c:g}' for c in load.com)
    return f'{load.mass:g} kg at [{com}] m in the tip link frame'


def _check_names(values: Mapping[str, Any], ignored: Collection[str]) -> None:
    unknown = sorted(set(values) - set(ROBOT_PARAMETERS) - set(URDF_PARAMETERS)
                     - set(PAYLOAD_PARAMETERS) - set(ignored))
    if unknown:
        raise ConfigError(f'unknown parameter {unknown[0]!r} (URDF parameters: '
                          f'{", ".join(URDF_PARAMETERS)})')


def from_parameters(values: Mapping[str, Any], ignored: Collection[str] = ()) -> RobotSource:
    """
    Build the robot of a flat parameter mapping (dotted names, as the node has them).

    Missing URDF parameters take their defaults.  The names in ``ignored``
    (the caller's own settings, e.g. the node's) are accepted and left out.
    Raises :class:`model.ConfigError` naming the bad parameter; a URDF
    problem is reported as ``<robot_description or urdf_file>: <what
    urdf.py found>``.
    """
    sources = {name: _string(values, name) for name in SOURCES}
    given = {name: value for name, value in sources.items() if value.strip()}
    if len(given) == 2:
        raise ConfigError('robot_description and urdf_file are both set: give one of them '
                          '(the URDF text or its file)')
    root, tip = _string(values, 'root_link'), _string(values, 'tip_link')
    fixed = _fixed_joints(values.get('fixed_joints', URDF_PARAMETERS['fixed_joints']))
    gravity = _gravity(values.get('urdf_gravity', URDF_PARAMETERS['urdf_gravity']))
    load = payload(values)
    if not given:
        for name, value in (('root_link', root), ('tip_link', tip),
                            ('fixed_joints', list(fixed)), ('urdf_gravity', gravity)):
            if value != URDF_PARAMETERS[name]:
                raise ConfigError(f'{name} applies to URDF robots only (set robot_description '
                                  f'or urdf_file); the PRR takes its geometry and gravity '
                                  f'from its own parameters')
        return RobotSource(RobotModel(with_payload(chain_of(validate_parameters(
            values, ignored={*URDF_PARAMETERS, *PAYLOAD_PARAMETERS, *ignored})), load)),
            payload=load)
    _check_names(values, ignored)
    (source, value), = given.items()
    if source == 'robot_description':
        if not value.lstrip('\ufeff \t\r\n').startswith('<'):
            raise ConfigError(f'robot_description must be URDF XML text (a file path goes in '
                              f'urdf_file), got {_preview(value)}')
        location = f'URDF string, {len(value)} characters'
    else:
        if value.lstrip().startswith('<'):
            raise ConfigError(f'urdf_file must be a file path or package:// URI (URDF XML '
                              f'text goes in robot_description), got {_preview(value)}')
        try:
            resolved = resolve_path(value)
        except UrdfError as error:
            raise ConfigError(f'urdf_file: {error}') from None
        location = value if resolved == value else f'{value} = {resolved}'
    try:
        chain = _parsed(value if source == 'robot_description' else resolved,
                        root or None, tip or None, tuple(gravity), fixed)
    except ConfigError as error:
        raise ConfigError(f'{source}: {error}') from None
    chain = _with_friction(chain, values)
    model = RobotModel(with_payload(chain.chain, load), tip_link=chain.links[-1][0])
    return RobotSource(model, source, location, chain, fixed, load)


def _parsed(source: str, root: str | None, tip: str | None, gravity: tuple[float, ...],
            fixed: tuple[str, ...]) -> urdf.UrdfChain:
    """
    Return :func:`urdf.urdf_chain` of URDF text or a file, parsed once while it is unchanged.

    A runtime change of the payload or friction rebuilds the robot without
    parsing the URDF again; a file is parsed again when its size or time changes.
    """
    stamp = None
    if not source.lstrip('\ufeff \t\r\n').startswith('<'):
        try:
            status = os.stat(source)
            stamp = (status.st_size, status.st_mtime_ns)
        except OSError:
            stamp = None   # urdf_chain says what is wrong
    return _parse(source, stamp, root, tip, gravity, fixed)


@functools.lru_cache(maxsize=8)
def _parse(source: str, stamp: tuple | None, root: str | None, tip: str | None,
           gravity: tuple[float, ...], fixed: tuple[str, ...]) -> urdf.UrdfChain:
    return urdf.urdf_chain(source, root_link=root, tip_link=tip, gravity=gravity,
                           fixed_joints=fixed)


def _with_friction(chain: urdf.UrdfChain, values: Mapping[str, Any]) -> urdf.UrdfChain:
    """
    Override the URDF's ``<dynamics damping friction>`` with ``friction.viscous/coulomb``.

    Each of ``friction.viscous``, ``friction.coulomb`` and ``friction.offset``
    applies when given (one value per chain joint, e.g. from
    ``identify_friction --output``); the PRR's default (what the node
    declares when the parameter is not set) or ``[]`` leaves the URDF's values
    (no offset: URDF has none).
    """
    defaults = package_defaults()
    joints = list(chain.chain.joints)
    for kind, attribute in zip(FRICTION_KINDS, ('damping', 'friction', 'offset')):
        name = f'friction.{kind}'
        value = values.get(name)
        if value is None or (isinstance(value, (list, tuple))
                             and (not value or list(value) == list(defaults.get(name, [])))):
            continue
        given = friction_values(name, value, len(joints))
        joints = [dataclasses.replace(joint, **{attribute: float(v)})
                  for joint, v in zip(joints, given)]
    return dataclasses.replace(chain, chain=dataclasses.replace(chain.chain, joints=joints))


def resolve_path(path: str) -> str:
    """
    Return the file a ``package://PACKAGE/PATH`` or ``file://PATH`` URI names.

    ``package://`` resolves through the ament index (the package's share
    directory, as ROS tools do); this package's own files follow
    :func:`.files.package_file` (the source checkout's copy when run from one,
    else the installed copy).  Other paths are returned unchanged.  Raises
    :class:`UrdfError` for a package that cannot be found.
    """
    if path.startswith('file://'):
        return path[len('file://'):]
    if not path.startswith('package://'):
        return path
    package, _, relative = path[len('package://'):].partition('/')
    if not package or not relative:
        raise UrdfError(f'{path!r} is not a package URI of the form package://PACKAGE/PATH')
    if package == PACKAGE:
        try:
            return os.fspath(package_file(relative))
        except ConfigError as error:
            raise UrdfError(f'cannot resolve {path!r}: {error}') from None
    try:
        return os.path.join(share_directory(package), relative)
    except LookupError as error:
        reason = (f'package {package!r} not found' if 'not installed' not in str(error)
                  else error)
        raise UrdfError(f'cannot resolve {path!r}: {reason}') from None


def load_urdf(source: str | os.PathLike, root_link: str | None = None,
              tip_link: str | None = None, gravity=urdf.DEFAULT_GRAVITY,
              fixed_joints: Iterable[str] = ()) -> RobotModel:
    """
    Load a robot for inverse dynamics from a URDF string or file.

    ``source`` is URDF XML text (a string starting with ``<``, e.g. the
    ``robot_description`` parameter) or the path of a URDF file
    (``package://`` and ``file://`` URIs resolved by :func:`resolve_path`).
    ``root_link``/``tip_link`` choose the chain (default: the root of the
    tree, and the end of its only branch of moving joints); ``gravity`` is in
    the root link's frame (m/s²); ``fixed_joints`` names moving joints to lock
    at position 0.  Raises :class:`UrdfError` naming the element at fault.
    """
    if isinstance(source, (str, os.PathLike)) and not (
            isinstance(source, str) and source.lstrip('\ufeff \t\r\n').startswith('<')):
        path = os.fspath(source)
        if path.startswith(('package://', 'file://')):
            source = resolve_path(path)
    chain = urdf.urdf_chain(source, root_link, tip_link, gravity, fixed_joints)
    return RobotModel(chain.chain, tip_link=chain.links[-1][0])


def load_robot(config: str | os.PathLike | Mapping[str, Any] | None = None) -> RobotModel:
    """
    Load the robot of a params file, a parameter mapping, or the defaults.

    ``config`` is a path to a ROS 2 params file, a mapping of (nested or
    dotted) parameters, or ``None`` for the package's ``config/prr.yaml``.
    It is the PRR, or the URDF robot that ``robot_description`` or
    ``urdf_file`` names (:func:`from_parameters`).  The node's own settings
    (:mod:`.node`) are accepted and ignored, so a params file written for the
    node loads.  Raises :class:`ConfigError` for any invalid parameter.
    """
    if config is None:
        config = default_config_path()
    if isinstance(config, Mapping):
        parameters = flatten(config)
    else:
        parameters = read_parameters(config)
    return from_parameters(parameters, ignored=node_only_parameters()).model
