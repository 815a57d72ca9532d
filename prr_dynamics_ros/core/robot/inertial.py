"""
Inertial parameters as a vector: the 10 numbers per body the dynamics are linear in.

For body i, in its own frame (the chain's frame i: the URDF child link's frame,
fixed children merged), the order is Pinocchio's
(``pinocchio.Inertia.toDynamicParameters``)::

    π_i = [m, m·cx, m·cy, m·cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]

with c the centre of mass and I the inertia tensor about the frame's origin,
I = I_C + m(|c|²·1 − c·cᵀ) (I_C about the centre of mass).  Units kg, kg·m,
kg·m².  A chain's vector π stacks the bodies base to tip (10·n values).

A π is physically consistent when it is the inertia of some distribution of
positive mass: m > 0 and the pseudo-inertia matrix
J = [[½ tr(I)·1 − I, m·c], [(m·c)ᵀ, m]] positive semidefinite (Wensing, Kim and
Slotine, RA-L 2018), which is the same as I_C positive semidefinite with its
principal moments obeying the triangle inequalities.  A massless body (all
ten zero) is consistent too.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError
from .chain import Link, SerialChain

#: Values per body, and their names in order.
PER_BODY = 10
NAMES = ('m', 'mcx', 'mcy', 'mcz', 'Ixx', 'Ixy', 'Iyy', 'Ixz', 'Iyz', 'Izz')
#: Relative tolerance of the consistency checks (to the body's largest inertia term).
TOLERANCE = 1e-9


def _skew_square(c: np.ndarray) -> np.ndarray:
    """Return |c|²·1 − c·cᵀ (the parallel-axis term per unit mass)."""
    return float(c @ c) * np.eye(3) - np.outer(c, c)


def link_parameters(link: Link) -> np.ndarray:
    """Return the 10 inertial parameters of a :class:`Link` (inertia about its frame origin)."""
    m, c = link.mass, link.com
    inertia = link.inertia + m * _skew_square(c)
    return np.array([m, *(m * c), inertia[0, 0], inertia[0, 1], inertia[1, 1], inertia[0, 2],
                     inertia[1, 2], inertia[2, 2]])


def inertia_about_origin(parameters: ArrayLike) -> np.ndarray:
    """Return the 3×3 inertia tensor about the frame origin of one body's 10 parameters."""
    _, _, _, _, xx, xy, yy, xz, yz, zz = np.asarray(parameters, dtype=float)
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def pseudo_inertia(parameters: ArrayLike) -> np.ndarray:
    """Return the 4×4 pseudo-inertia matrix J of one body's 10 parameters."""
    p = np.asarray(parameters, dtype=float)
    inertia = inertia_about_origin(p)
    j = np.empty((4, 4))
    j[:3, :3] = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    j[:3, 3] = j[3, :3] = p[1:4]
    j[3, 3] = p[0]
    return j


def inconsistency(parameters: ArrayLike) -> str | None:
    """
    Say why one body's 10 parameters are not physically consistent, or return ``None``.

    The reasons name what fails: the mass, or the pseudo-inertia's smallest
    eigenvalue (the inertia about the centre of mass, or the triangle inequality).
    """
    p = np.asarray(parameters, dtype=float)
    if p.shape != (PER_BODY,) or not np.all(np.isfinite(p)):
        return f'10 finite values expected, got {p.tolist()!r}'
    scale = max(float(np.abs(p[4:]).max()), 1e-300)
    if not p.any():
        return None
    if p[0] <= 0.0:
        return f'mass {p[0]:g} kg is not > 0'
    lowest = float(np.linalg.eigvalsh(pseudo_inertia(p)).min())
    if lowest < -TOLERANCE * scale:
        central = link_of(p, check=False).inertia
        moments = np.linalg.eigvalsh(central)
        if moments.min() < -TOLERANCE * scale:
            return (f'the inertia about the centre of mass is not positive semidefinite '
                    f'(principal moments {", ".join(f"{v:.4g}" for v in moments)} kg·m²)')
        return (f'the principal moments {", ".join(f"{v:.4g}" for v in moments)} kg·m² '
                f'about the centre of mass break the triangle inequality')
    return None


def link_of(parameters: ArrayLike, check: bool = True) -> Link:
    """
    Return the :class:`Link` of one body's 10 parameters (inertia about the centre of mass).

    With ``check``, raises :class:`ConfigError` when they are not physically
    consistent (:func:`inconsistency`).  A massless body gives a massless link.
    """
    p = np.asarray(parameters, dtype=float)
    if check:
        reason = inconsistency(p)
        if reason is not None:
            raise ConfigError(f'inertial parameters not physically consistent: {reason}')
    if p[0] == 0.0:
        return Link(0.0, np.zeros(3), np.zeros((3, 3)))
    com = p[1:4] / p[0]
    return Link(float(p[0]), com, inertia_about_origin(p) - p[0] * _skew_square(com))


def chain_parameters(chain: SerialChain) -> np.ndarray:
    """Return π of a chain: the 10 parameters of each body, base to tip (10·n values)."""
    return np.concatenate([link_parameters(joint.link) for joint in chain.joints])


def as_parameters(values: ArrayLike, dof: int) -> np.ndarray:
    """Check that ``values`` is a π of ``dof`` bodies: (10·dof,) finite floats; return a copy."""
    array = np.array(values, dtype=float)
    if array.shape != (PER_BODY * dof,):
        raise ConfigError(f'inertial parameters must have shape ({PER_BODY * dof},) '
                          f'(10 per joint, {dof} joints), got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ConfigError('inertial parameters must be finite')
    return array


def with_parameters(chain: SerialChain, parameters: ArrayLike) -> SerialChain:
    """
    Return ``chain`` with its bodies' inertials from π (``parameters``, 10·n values).

    Raises :class:`ConfigError` naming the first joint whose parameters are
    not physically consistent.
    """
    p = as_parameters(parameters, chain.dof).reshape(chain.dof, PER_BODY)
    joints = []
    for joint, body in zip(chain.joints, p):
        try:
            joints.append(replace(joint, link=link_of(body)))
        except ConfigError as error:
            raise ConfigError(f'joint {joint.name!r}: {error}') from None
    return replace(chain, joints=tuple(joints))


def body_names(joint_names: Sequence[str]) -> list[str]:
    """Return the name of every entry of π: ``<joint>.<parameter>`` (e.g. ``joint2.mcx``)."""
    return [f'{joint}.{name}' for joint in joint_names for name in NAMES]
