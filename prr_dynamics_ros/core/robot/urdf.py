"""
Serial chains from URDF: the robot of a ``robot_description`` or a ``.urdf`` file.

:func:`urdf_chain` reads a URDF (an XML string or a file path), takes the chain
of moving joints between ``root_link`` and ``tip_link`` and returns the
:class:`~.chain.SerialChain` whose joints are the URDF's moving joints, in
order from the root (:func:`prr_dynamics_ros.load_urdf` makes a
:class:`~prr_dynamics_ros.core.model.RobotModel` of it).  Conventions:

* Joint types ``revolute``, ``continuous`` and ``prismatic`` are chain
  joints; ``fixed`` joints are merged away.  A joint's ``<origin>`` (xyz, and
  rpy as fixed-axis roll-pitch-yaw, R = Rz(y)·Ry(p)·Rx(r)) becomes the chain
  joint's ``origin``, composed with the fixed joints between it and the
  previous moving joint; its ``<axis>`` (default 1 0 0) is normalised.
* Every link rigidly attached to a chain link (through fixed joints only) is
  merged into it: masses add, centres of mass average, inertia tensors are
  rotated into the chain link's frame and shifted (parallel-axis theorem).
  Links beyond ``tip_link``, links behind a moving joint that is not on the
  chain (the Panda's fingers when the tip is its hand), and links above
  ``root_link`` are left out and listed in :attr:`UrdfChain.dropped_links`.
  ``fixed_joints`` turns named moving joints into fixed ones at position 0
  (e.g. to keep a gripper's mass on the arm).
* Rotations: an rpy angle within 1e-9 rad of a multiple of π/2 is taken as
  exact (:func:`rpy_matrix`).
* A link without ``<inertial>``, or with mass 0 and a zero inertia tensor
  (the dummy frames of many URDFs), is massless.  Otherwise the mass must be
  > 0 and the inertia tensor positive definite.
* ``mimic`` joints are chain joints like any other (their τ is what holds
  them to their mimicked joint), and a revolute or prismatic joint without
  ``<limit>`` has no limits.
* URDF has no gravity: it is an argument, in the root link's frame (m/s²),
  by default [0, 0, −9.81].  The PRR of ``urdf/prr.urdf`` needs
  [−9.81, 0, 0] (see ``config/prr.yaml``).
* ``<limit lower upper velocity>`` and ``<dynamics damping friction>`` become
  the chain joint's limits (reported, not enforced; a continuous joint has
  a velocity limit only, and a joint without ``velocity`` none) and its
  friction coefficients.

Every problem raises :class:`~prr_dynamics_ros.core.errors.UrdfError` (a ConfigError)
with a message naming the element at fault.  The XML is parsed with
:mod:`xml.etree.ElementTree`; documents with a DOCTYPE or entity declarations
are refused, so entity expansion cannot be abused.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .chain import combine_inertials, Joint, SerialChain, Transform
from ..errors import UrdfError

#: Gravity used when none is given: −9.81 m/s² along the root frame's z axis.
DEFAULT_GRAVITY = (0.0, 0.0, -9.81)
MOVING_TYPES = ('revolute', 'continuous', 'prismatic')
UNSUPPORTED_TYPES = ('floating', 'planar')
XACRO_NAMESPACE = 'http://www.ros.org/wiki/xacro'
#: Angles this close to a multiple of π/2 (rad) are rounded to it in rpy.
SNAP = 1e-9


@dataclass(frozen=True)
class UrdfChain:
    """
    The chain taken from a URDF, and what was merged into it or left out.

    ``links[i]`` lists the URDF links merged into body ``i`` (0 is the fixed
    base, ``i`` the body moved by ``chain.joints[i - 1]``), the chain link first.
    """

    chain: SerialChain
    robot_name: str
    root_link: str
    tip_link: str
    links: tuple[tuple[str, ...], ...]
    dropped_links: tuple[str, ...]
    #: Every kept URDF link: (body index, pose of the link frame in the body frame).
    frames: Mapping[str, tuple[int, Transform]] = field(default_factory=dict)


@dataclass(frozen=True)
class _UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    origin: Transform
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float
    damping: float
    friction: float


@dataclass(frozen=True)
class _Inertial:
    """Mass, COM and inertia about the COM, in the frame of the link owning it."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """
    Return the rotation of URDF's fixed-axis roll-pitch-yaw (rad): Rz(y)·Ry(p)·Rx(r).

    An angle within :data:`SNAP` rad of a multiple of π/2 (URDFs write π/2 as
    1.5707963267948966 or 1.57079632679) is taken as exact, so that the zeros
    of the matrix are exact and the compiled dynamics skips them.
    """
    (cr, sr), (cp, sp), (cy, sy) = (_cos_sin(angle) for angle in (roll, pitch, yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _cos_sin(angle: float) -> tuple[float, float]:
    quarter = round(angle / (math.pi / 2))
    if abs(angle - quarter * math.pi / 2) < SNAP:
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[quarter % 4]
    return math.cos(angle), math.sin(angle)


def urdf_chain(source: str | os.PathLike, root_link: str | None = None,
               tip_link: str | None = None, gravity: ArrayLike = DEFAULT_GRAVITY,
               fixed_joints: Iterable[str] = ()) -> UrdfChain:
    """
    Parse a URDF into a :class:`UrdfChain`.

    ``source`` is URDF XML text (a string starting with ``<``, e.g. the
    ``robot_description`` parameter) or the path of a URDF file (``file://``
    URIs too; ``package://`` URIs are resolved through the ament index by
    :func:`prr_dynamics_ros.load_urdf`).  ``root_link``/``tip_link`` choose the
    chain (default: the root of the tree, and the end of its only branch of
    moving joints); ``gravity`` is in the root link's frame (m/s²);
    ``fixed_joints`` names moving joints to lock at position 0.  Raises
    :class:`UrdfError` naming the element at fault.
    """
    document, origin = _read(source)
    gravity_vector = _gravity(gravity)
    robot = _parse_xml(document, origin)
    fixed = {fixed_joints} if isinstance(fixed_joints, str) else set(fixed_joints)
    links, joints = _elements(robot, fixed)
    return _build(robot.get('name', ''), links, joints, root_link, tip_link, gravity_vector)


def describe(chain: SerialChain) -> str:
    """One line per joint: name, type, axis and limits, for logs and tools."""
    lines = []
    for joint in chain.joints:
        unit = 'm' if joint.type == 'prismatic' else 'rad'
        axis = ' '.join(f'{a:g}' for a in joint.axis)
        lines.append(f'{joint.name}: {joint.type}, axis [{axis}], mass {joint.link.mass:g} kg, '
                     f'limits [{joint.lower:g}, {joint.upper:g}] {unit}, velocity '
                     f'{joint.velocity:g} {unit}/s')
    return '\n'.join(lines)


# --- reading -----------------------------------------------------------------------------


def _read(source: str | os.PathLike) -> tuple[str, str]:
    """Return the XML text and a description of where it came from."""
    if isinstance(source, str):
        text = source.lstrip('\ufeff \t\r\n')
        if text.startswith('<') or '\n' in text or len(text) > 4096:
            return text, 'URDF string'
    if not isinstance(source, (str, os.PathLike)):
        raise UrdfError(f'URDF source must be XML text or a file path, '
                        f'got {type(source).__name__}')
    path = os.fspath(source)
    if not path.strip():
        raise UrdfError('URDF source is empty (give XML text or a file path)')
    if path.startswith('file://'):
        path = path[len('file://'):]
    elif path.startswith('package://'):
        raise UrdfError(f'{path!r}: package:// URIs are resolved through the ament index, '
                        f'by prr_dynamics_ros.load_urdf or the urdf_file parameter')
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise UrdfError(f'cannot read URDF file {path!r}: {error.strerror}') from None
    try:
        return data.decode('utf-8-sig'), f'URDF file {path!r}'
    except UnicodeDecodeError as error:
        raise UrdfError(f'URDF file {path!r} is not UTF-8 text: {error.reason} at byte '
                        f'{error.start}') from None


def _parse_xml(text: str, origin: str) -> ET.Element:
    for declaration in ('<!DOCTYPE', '<!ENTITY'):
        if declaration in text:
            raise UrdfError(f'{origin}: {declaration[1:]} declarations are not accepted in URDF')
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as error:
        line, column = error.position
        reason = str(error).split(':')[0]
        raise UrdfError(f'{origin} is not well-formed XML: {reason} at line {line}, '
                        f'column {column + 1}') from None
    if any(element.tag.startswith('{' + XACRO_NAMESPACE) for element in robot.iter()):
        raise UrdfError(f'{origin} holds xacro macros: expand it with xacro first')
    if robot.tag != 'robot':
        raise UrdfError(f'{origin}: the root element must be <robot>, got <{robot.tag}>')
    return robot


def _numbers(text: str | None, count: int, where: str, default: Sequence[float]) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise UrdfError(f'{where}: expected {count} finite numbers, got {text!r}')
    return np.array(values)


def _number(element: ET.Element, key: str, where: str, default: float | None) -> float:
    text = element.get(key)
    if text is None:
        if default is None:
            raise UrdfError(f'{where}: missing attribute {key!r}')
        return default
    return float(_numbers(text, 1, f'{where} {key}', ())[0])


def _origin(element: ET.Element | None, where: str) -> Transform:
    if element is None:
        return Transform()
    xyz = _numbers(element.get('xyz'), 3, f'{where} <origin xyz>', (0.0, 0.0, 0.0))
    rpy = _numbers(element.get('rpy'), 3, f'{where} <origin rpy>', (0.0, 0.0, 0.0))
    return Transform(rpy_matrix(*rpy), xyz)


def _name(element: ET.Element, kind: str) -> str:
    name = element.get('name')
    if not name:
        raise UrdfError(f'a <{kind}> has no name attribute')
    return name


def _inertial(link: ET.Element, name: str) -> _Inertial:
    element = link.find('inertial')
    if element is None:
        return _Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    where = f'link {name!r} <inertial>'
    frame = _origin(element.find('origin'), where)
    mass_element = element.find('mass')
    mass = 0.0
    if mass_element is not None:
        mass = _number(mass_element, 'value', f'{where} <mass>', None)
    tensor_element = element.find('inertia')
    if tensor_element is None:
        tensor = np.zeros((3, 3))
    else:
        xx, xy, xz, yy, yz, zz = (
            _number(tensor_element, key, f'{where} <inertia>', 0.0)
            for key in ('ixx', 'ixy', 'ixz', 'iyy', 'iyz', 'izz'))
        tensor = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    if mass == 0.0 and not tensor.any():
        return _Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    if mass <= 0.0:
        raise UrdfError(f'{where}: mass must be > 0 (or 0 with a zero inertia tensor for a '
                        f'massless link), got {mass:g}')
    if np.linalg.eigvalsh(tensor).min() <= 0.0:
        raise UrdfError(f'{where}: the inertia tensor must be positive definite, got '
                        f'eigenvalues {", ".join(f"{e:g}" for e in np.linalg.eigvalsh(tensor))}')
    rotation = frame.rotation
    return _Inertial(mass, frame.translation, rotation @ tensor @ rotation.T)


def _joint(element: ET.Element, name: str, links: dict, fixed: set[str]) -> _UrdfJoint:
    where = f'joint {name!r}'
    kind = element.get('type')
    if kind in UNSUPPORTED_TYPES:
        raise UrdfError(f'{where}: unsupported joint type {kind!r} (supported: revolute, '
                        f'continuous, prismatic, fixed)')
    if kind not in (*MOVING_TYPES, 'fixed'):
        raise UrdfError(f'{where}: unknown joint type {kind!r}')
    ends = {}
    for end in ('parent', 'child'):
        tag = element.find(end)
        link = None if tag is None else tag.get('link')
        if not link:
            raise UrdfError(f'{where}: missing <{end} link="...">')
        if link not in links:
            raise UrdfError(f'{where}: {end} link {link!r} is not a <link> of the robot')
        ends[end] = link
    if ends['parent'] == ends['child']:
        raise UrdfError(f'{where}: parent and child are the same link {ends["parent"]!r}')
    axis_element = element.find('axis')
    axis = _numbers(None if axis_element is None else axis_element.get('xyz'), 3,
                    f'{where} <axis xyz>', (1.0, 0.0, 0.0))
    if kind in MOVING_TYPES and not np.any(axis):
        raise UrdfError(f'{where}: <axis xyz> must be a non-zero vector')
    lower, upper, velocity = -math.inf, math.inf, math.inf
    limit = element.find('limit')
    if limit is not None and kind in ('revolute', 'prismatic'):
        lower = _number(limit, 'lower', f'{where} <limit>', 0.0)
        upper = _number(limit, 'upper', f'{where} <limit>', 0.0)
        if lower > upper:
            raise UrdfError(f'{where} <limit>: lower {lower:g} is above upper {upper:g}')
    if limit is not None and kind in MOVING_TYPES:
        velocity = _number(limit, 'velocity', f'{where} <limit>', math.inf)
        if velocity < 0.0:
            raise UrdfError(f'{where} <limit>: velocity must be >= 0, got {velocity:g}')
    dynamics = element.find('dynamics')
    damping = friction = 0.0
    if dynamics is not None:
        damping = _number(dynamics, 'damping', f'{where} <dynamics>', 0.0)
        friction = _number(dynamics, 'friction', f'{where} <dynamics>', 0.0)
        if damping < 0.0 or friction < 0.0:
            raise UrdfError(f'{where} <dynamics>: damping and friction must be >= 0, got '
                            f'{damping:g} and {friction:g}')
    if name in fixed:
        kind = 'fixed'
    origin = _origin(element.find('origin'), where)
    return _UrdfJoint(name, kind, ends['parent'], ends['child'], origin, axis, lower, upper,
                      velocity, damping, friction)


def _elements(robot: ET.Element, fixed: set[str]) -> tuple[dict, dict]:
    """Read the robot's links (name -> inertial) and joints (child link -> joint)."""
    links: dict[str, _Inertial] = {}
    for element in robot.findall('link'):
        name = _name(element, 'link')
        if name in links:
            raise UrdfError(f'link {name!r} is defined twice')
        links[name] = _inertial(element, name)
    if not links:
        raise UrdfError('the URDF has no <link>')
    by_child: dict[str, _UrdfJoint] = {}
    names: set[str] = set()
    for element in robot.findall('joint'):
        name = _name(element, 'joint')
        if name in names:
            raise UrdfError(f'joint {name!r} is defined twice')
        names.add(name)
        joint = _joint(element, name, links, fixed)
        if joint.child in by_child:
            raise UrdfError(f'link {joint.child!r} has two parents: joints '
                            f'{by_child[joint.child].name!r} and {name!r}')
        by_child[joint.child] = joint
    unknown = sorted(fixed - names)
    if unknown:
        raise UrdfError(f'fixed_joints: no joint named {unknown[0]!r} in the URDF')
    return links, by_child


# --- building the chain ------------------------------------------------------------------


def _gravity(gravity: ArrayLike) -> np.ndarray:
    try:
        vector = np.array(gravity, dtype=float)
    except (TypeError, ValueError):
        vector = np.zeros(0)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise UrdfError(f'gravity must be 3 finite numbers (m/s², root frame), got {gravity!r}')
    return vector


def _path_to_root(link: str, by_child: dict[str, _UrdfJoint]) -> list[_UrdfJoint]:
    """Joints from the tree's root down to ``link``; raises on a loop."""
    path, seen = [], {link}
    while link in by_child:
        joint = by_child[link]
        path.append(joint)
        link = joint.parent
        if link in seen:
            raise UrdfError(f'the joints form a loop through link {link!r} (joint '
                            f'{joint.name!r}): URDF must be a tree')
        seen.add(link)
    path.reverse()
    return path


def _build(robot_name: str, links: dict[str, _Inertial], by_child: dict[str, _UrdfJoint],
           root_link: str | None, tip_link: str | None, gravity: np.ndarray) -> UrdfChain:
    for link in links:
        _path_to_root(link, by_child)
    children: dict[str, list[_UrdfJoint]] = {name: [] for name in links}
    for joint in by_child.values():
        children[joint.parent].append(joint)
    for argument, link in (('root_link', root_link), ('tip_link', tip_link)):
        if link is not None and link not in links:
            raise UrdfError(f'{argument} {link!r} is not a link of the URDF')
    if root_link is None:
        roots = [name for name in links if name not in by_child]
        if len(roots) != 1:
            raise UrdfError(f'the URDF has {len(roots)} root links ({", ".join(roots)}): '
                            f'give root_link')
        root_link = roots[0]
    explicit_tip = tip_link is not None
    if tip_link is None:
        path = _default_path(root_link, children)
        tip_link = path[-1].child if path else root_link
    else:
        path = _path_to_root(tip_link, by_child)
        start = next((k for k, joint in enumerate(path) if joint.parent == root_link), None)
        if start is None and tip_link != root_link:
            raise UrdfError(f'tip_link {tip_link!r} is not reachable from root_link '
                            f'{root_link!r}')
        path = path[start:] if start is not None else []
    moving = [joint for joint in path if joint.type in MOVING_TYPES]
    if not moving:
        raise UrdfError(f'no revolute, continuous or prismatic joint between root_link '
                        f'{root_link!r} and tip_link {tip_link!r}')

    # Give every link rigidly attached to a chain link (the root is body 0) to that body.
    cut = tip_link if explicit_tip else None
    chain_index = {joint.name: k for k, joint in enumerate(moving, start=1)}
    body_of: dict[str, int] = {root_link: 0}
    pose: dict[str, Transform] = {root_link: Transform()}
    body_links: list[list[str]] = [[root_link]] + [[joint.child] for joint in moving]
    stack = [root_link]
    while stack:
        link = stack.pop()
        if link == cut:
            continue
        for joint in children[link]:
            if joint.name in chain_index:
                body_of[joint.child] = chain_index[joint.name]
                pose[joint.child] = Transform()
            elif joint.type == 'fixed':
                body_of[joint.child] = body_of[link]
                pose[joint.child] = pose[link] @ joint.origin
                body_links[body_of[link]].append(joint.child)
            else:
                continue
            stack.append(joint.child)
    dropped = sorted(set(links) - set(body_of))
    joints = []
    for k, joint in enumerate(moving, start=1):
        members = body_links[k]
        joints.append(Joint(
            name=joint.name, type='revolute' if joint.type == 'continuous' else joint.type,
            axis=joint.axis, link=combine_inertials([(links[m], pose[m]) for m in members]),
            origin=pose[joint.parent] @ joint.origin, lower=joint.lower, upper=joint.upper,
            velocity=joint.velocity, damping=joint.damping, friction=joint.friction))
    return UrdfChain(SerialChain(joints, gravity), robot_name, root_link, tip_link,
                     tuple(tuple(members) for members in body_links), tuple(dropped),
                     {name: (body_of[name], pose[name]) for name in body_of})


def _default_path(root: str, children: dict[str, list[_UrdfJoint]]) -> list[_UrdfJoint]:
    """Follow the only branch holding moving joints from ``root``; raise where it forks."""
    memo: dict[str, bool] = {}

    def moves(link: str) -> bool:
        if link not in memo:
            memo[link] = any(j.type in MOVING_TYPES or moves(j.child) for j in children[link])
        return memo[link]

    path, link = [], root
    while True:
        branches = [j for j in children[link] if j.type in MOVING_TYPES or moves(j.child)]
        if not branches:
            return path
        if len(branches) > 1:
            names = ', '.join(repr(j.name) for j in branches)
            raise UrdfError(f'the chain branches at link {link!r} (joints {names}): give '
                            f'tip_link (and root_link) to choose a serial chain')
        path.append(branches[0])
        link = branches[0].child
