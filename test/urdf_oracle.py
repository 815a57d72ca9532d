"""
Pinocchio as the oracle for URDF robots, and URDF files for the tests.

Pinocchio (test-only) parses the URDF itself, with its own parser (urdfdom) and
its own algorithms (RNEA, CRBA), so it shares nothing with the package.
"""

from __future__ import annotations

import math
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

#: The URDFs of the PyPI package example-robot-data.
ROBOTS = (Path(sysconfig.get_paths()['purelib']) / 'cmeel.prefix' / 'share'
          / 'example-robot-data' / 'robots')
UR5 = ROBOTS / 'ur_description' / 'urdf' / 'ur5_robot.urdf'
PANDA = ROBOTS / 'panda_description' / 'urdf' / 'panda.urdf'
PANDA_FINGERS = ('panda_finger_joint1', 'panda_finger_joint2')


def pinocchio_model(urdf: str | Path, gravity, locked: tuple[str, ...] = ()):
    """Return Pinocchio's model of a URDF file or string, ``locked`` joints fixed at 0."""
    import pinocchio as pin

    text = Path(urdf).read_text() if isinstance(urdf, Path) else urdf
    model = pin.buildModelFromXML(text)
    if locked:
        model = pin.buildReducedModel(model, [model.getJointId(n) for n in locked],
                                      pin.neutral(model))
    model.gravity = pin.Motion(np.asarray(gravity, dtype=float), np.zeros(3))
    return model


def configuration(model, q: np.ndarray) -> np.ndarray:
    """Map joint angles (n,) to Pinocchio's q: (cos, sin) for continuous joints."""
    out = np.zeros(model.nq)
    for joint, angle in zip(list(model.joints)[1:], q):
        if joint.nq == 2:
            out[joint.idx_q:joint.idx_q + 2] = math.cos(angle), math.sin(angle)
        else:
            out[joint.idx_q] = angle
    return out


def pinocchio_terms(model, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray):
    """Return τ (without friction), B (symmetrised), C·q̇ and G for (N, n) states."""
    import pinocchio as pin

    data = model.createData()
    count, n = q.shape
    tau, cor, grav = (np.empty((count, n)) for _ in range(3))
    mass = np.empty((count, n, n))
    for k in range(count):
        qk = configuration(model, q[k])
        tau[k] = pin.rnea(model, data, qk, qd[k], qdd[k])
        upper = np.triu(pin.crba(model, data, qk))
        mass[k] = upper + np.triu(upper, 1).T
        grav[k] = pin.computeGeneralizedGravity(model, data, qk)
        cor[k] = pin.nonLinearEffects(model, data, qk, qd[k]) - grav[k]
    return tau, mass, cor, grav


def prune(urdf: Path, keep) -> str:
    """Return the URDF text with only the links in ``keep`` and the joints between them."""
    robot = ET.parse(urdf).getroot()
    for element in list(robot):
        if element.tag == 'link' and element.get('name') not in keep:
            robot.remove(element)
        elif element.tag == 'joint':
            ends = {element.find(end).get('link') for end in ('parent', 'child')}
            if not ends <= set(keep):
                robot.remove(element)
    return ET.tostring(robot, encoding='unicode')


def _inertial(rng, mass: float) -> str:
    principal = rng.uniform(0.05, 1.0, 3)
    a, b, c = np.sort(principal)
    if a + b <= c:  # keep it a physical rigid body (triangle inequality)
        principal = np.array([a, b, 0.9 * (a + b)])
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    tensor = rotation @ np.diag(principal) @ rotation.T
    entries = ' '.join(f'{key}="{float(tensor[i, j])!r}"' for key, (i, j) in (
        ('ixx', (0, 0)), ('ixy', (0, 1)), ('ixz', (0, 2)), ('iyy', (1, 1)), ('iyz', (1, 2)),
        ('izz', (2, 2))))
    xyz = ' '.join(f'{float(v)!r}' for v in rng.uniform(-0.3, 0.3, 3))
    rpy = ' '.join(f'{float(v)!r}' for v in rng.uniform(-math.pi, math.pi, 3))
    return (f'<inertial><origin xyz="{xyz}" rpy="{rpy}"/><mass value="{float(mass)!r}"/>'
            f'<inertia {entries}/></inertial>')


def _origin(rng) -> str:
    xyz = ' '.join(f'{float(v)!r}' for v in rng.uniform(-0.5, 0.5, 3))
    angles = rng.uniform(-math.pi, math.pi, 3)
    angles[rng.uniform(size=3) < 0.3] = math.pi / 2  # exercise exact quarter turns too
    return f'<origin xyz="{xyz}" rpy="{" ".join(f"{float(v)!r}" for v in angles)}"/>'


def random_urdf(seed: int, joints: int = 5) -> tuple[str, list[str]]:
    """
    Return a random serial URDF and its moving joints' names.

    It has every supported joint type, unnormalised axes, rotated inertial
    frames, fixed joints inside the chain (with masses) and fixed side branches
    (with masses, two levels deep), and a massless last link.
    """
    rng = np.random.default_rng(seed)
    parts = ['<robot name="random">', f'<link name="base">{_inertial(rng, 2.0)}</link>']
    names = []
    parent = 'base'
    kinds = ['revolute', 'prismatic', 'continuous']
    for i in range(joints):
        kind = kinds[i % 3] if i < 3 else str(rng.choice(kinds))
        link = f'link{i}'
        last = i == joints - 1
        inertial = '' if last else _inertial(rng, float(rng.uniform(0.5, 5.0)))
        parts.append(f'<link name="{link}">{inertial}</link>')
        axis = ' '.join(f'{float(v)!r}' for v in rng.normal(size=3) * 2.0)
        limit = ('<limit lower="-2" upper="2.5" effort="10" velocity="1"/>'
                 if kind != 'continuous' else '')
        parts.append(f'<joint name="j{i}" type="{kind}"><parent link="{parent}"/>'
                     f'<child link="{link}"/>{_origin(rng)}<axis xyz="{axis}"/>{limit}'
                     f'<dynamics damping="{float(rng.uniform(0, 1))!r}" '
                     f'friction="{float(rng.uniform(0, 1))!r}"/></joint>')
        names.append(f'j{i}')
        parent = link
        if not last and i % 2 == 0:  # a fixed link inside the chain, carrying mass
            mid = f'mid{i}'
            parts.append(f'<link name="{mid}">{_inertial(rng, 1.5)}</link>')
            parts.append(f'<joint name="fix{i}" type="fixed"><parent link="{link}"/>'
                         f'<child link="{mid}"/>{_origin(rng)}</joint>')
            parent = mid
        if not last and i % 2 == 1:  # a fixed side branch, two levels deep
            for level, (up, down) in enumerate(((link, f'side{i}'), (f'side{i}', f'tip{i}'))):
                parts.append(f'<link name="{down}">{_inertial(rng, 0.7 + level)}</link>')
                parts.append(f'<joint name="{down}_joint" type="fixed"><parent link="{up}"/>'
                             f'<child link="{down}"/>{_origin(rng)}</joint>')
    parts.append('</robot>')
    return '\n'.join(parts), names
