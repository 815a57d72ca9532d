"""
Description of a serial kinematic chain: joints, links and fixed transforms.

This is the structure every robot is loaded into (the PRR of the report from
its parameters, URDF robots by the URDF loader).  Conventions:

* Frame ``i`` is attached to link ``i``; frame 0 is the fixed base.
* Joint ``i`` moves link ``i`` relative to link ``i - 1``.  Its pose is
  ``T_{i-1,i}(q_i) = origin_i · motion(axis_i, q_i) · tip_i``: ``origin`` is
  the fixed transform from frame ``i - 1`` to the joint frame (URDF's
  ``<origin>``), ``motion`` rotates about or slides along the unit ``axis``
  (in the joint frame) by ``q_i``, and ``tip`` is the fixed transform from the
  moved joint frame to frame ``i`` (identity for URDF; Siciliano's frames at
  the distal end of each link use it).
* A link's centre of mass and inertia tensor (about the centre of mass) are
  expressed in the link's own frame.  Units are SI: m, kg, kg·m², rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal, Protocol, Sequence

import numpy as np

JointType = Literal['revolute', 'prismatic']


@dataclass(frozen=True)
class Transform:
    """Rigid transform: ``rotation`` (3×3) and ``translation`` (3,) in metres."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, 'rotation', _readonly(self.rotation, (3, 3)))
        object.__setattr__(self, 'translation', _readonly(self.translation, (3,)))

    def __matmul__(self, other: 'Transform') -> 'Transform':
        """Compose: ``(self @ other)`` maps ``other``'s frame into ``self``'s parent."""
        return Transform(self.rotation @ other.rotation,
                         self.rotation @ other.translation + self.translation)


@dataclass(frozen=True)
class Link:
    """Inertial properties of a link, in the link's own frame."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, 'mass', float(self.mass))
        object.__setattr__(self, 'com', _readonly(self.com, (3,)))
        object.__setattr__(self, 'inertia', _readonly(self.inertia, (3, 3)))


@dataclass(frozen=True)
class Joint:
    """
    A one-degree-of-freedom joint and the link it moves.

    ``damping`` is the viscous friction coefficient (N·s/m or N·m·s/rad) and
    ``friction`` the Coulomb friction force or torque (N or N·m), as in URDF's
    ``<dynamics>``; ``offset`` a constant force or torque (N or N·m) added to
    the friction term (a torque sensor's or a motor's offset, which URDF does
    not have); the friction term is damping·q̇ + friction·sign(q̇) + offset.
    ``lower`` and ``upper`` are the position limits (m or rad) and ``velocity``
    the speed limit (m/s or rad/s), reported and not enforced.
    """

    name: str
    type: JointType
    axis: np.ndarray
    link: Link
    origin: Transform = field(default_factory=Transform)
    tip: Transform = field(default_factory=Transform)
    damping: float = 0.0
    friction: float = 0.0
    offset: float = 0.0
    lower: float = -np.inf
    upper: float = np.inf
    velocity: float = np.inf

    def __post_init__(self) -> None:
        if self.type not in ('revolute', 'prismatic'):
            raise ValueError(f'joint {self.name!r}: unsupported type {self.type!r}')
        axis = np.asarray(self.axis, dtype=float)
        norm = float(np.linalg.norm(axis)) if axis.shape == (3,) else 0.0
        if not np.isfinite(norm) or norm == 0.0:
            raise ValueError(f'joint {self.name!r}: axis must be a non-zero 3-vector')
        object.__setattr__(self, 'axis', _readonly(axis / norm, (3,)))


@dataclass(frozen=True)
class SerialChain:
    """A fixed-base serial chain with gravity given in the base frame (m/s²)."""

    joints: tuple[Joint, ...]
    gravity: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, 'joints', tuple(self.joints))
        object.__setattr__(self, 'gravity', _readonly(self.gravity, (3,)))

    @property
    def dof(self) -> int:
        """Return the number of joints."""
        return len(self.joints)

    @property
    def joint_names(self) -> list[str]:
        """Joint names in chain order."""
        return [joint.name for joint in self.joints]


class Inertial(Protocol):
    """Anything with a mass [kg], a centre of mass [m] and an inertia about it [kg·m²]."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray


def combine_inertials(parts: Sequence[tuple[Inertial, Transform]]) -> Link:
    """
    Merge rigidly attached inertials into one :class:`Link`, in the body frame.

    Each part is an inertial in its own frame (centre of mass [m], inertia
    about it [kg·m²]) and the pose of that frame in the body frame.  The
    inertias are rotated into the body frame and moved to the common centre
    of mass with the parallel-axis theorem.  Massless parts add nothing.
    """
    masses = np.array([part.mass for part, _ in parts], dtype=float)
    total = float(masses.sum())
    if total == 0.0:
        return Link(0.0, np.zeros(3), np.zeros((3, 3)))
    coms = [pose.rotation @ part.com + pose.translation for part, pose in parts]
    com = sum(m * c for m, c in zip(masses, coms)) / total
    inertia = np.zeros((3, 3))
    for (part, pose), mass, part_com in zip(parts, masses, coms):
        if mass == 0.0:
            continue
        d = part_com - com
        inertia += (pose.rotation @ part.inertia @ pose.rotation.T
                    + mass * (float(d @ d) * np.eye(3) - np.outer(d, d)))
    return Link(total, com, inertia)


def with_payload(chain: SerialChain, payload: Link) -> SerialChain:
    """
    Return ``chain`` with ``payload`` rigidly attached to its tip link.

    ``payload`` is given in the tip link's frame (mass [kg], centre of mass
    [m], inertia about that centre [kg·m²]).  It is added to the link's own
    inertial (:func:`combine_inertials`), never replacing it; a massless
    payload returns ``chain`` itself.
    """
    if payload.mass == 0.0:
        return chain
    tip = chain.joints[-1]
    link = combine_inertials([(tip.link, Transform()), (payload, Transform())])
    return replace(chain, joints=(*chain.joints[:-1], replace(tip, link=link)))


def _readonly(value: object, shape: tuple[int, ...]) -> np.ndarray:
    array = np.array(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f'expected shape {shape}, got {array.shape}')
    array.setflags(write=False)
    return array
