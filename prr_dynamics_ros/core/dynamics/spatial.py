"""
3-vectors and 3×3 matrices as tuples of scalars, and a joint's geometry, for traced code.

The recursions of :mod:`.rnea`, :mod:`.composite`, :mod:`.regressor`,
:mod:`.coriolis` and :mod:`.kinematics` are written over these: on floats, numpy arrays or the
traced symbols of :mod:`..codegen.tracing` alike, so that one algorithm runs
directly and as generated code.  Zero and one constants fold away when traced.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..codegen import tracing
from ..codegen.tracing import Scalar
from ..robot.chain import Joint

Vec = tuple[Scalar, Scalar, Scalar]
Mat = tuple[Vec, Vec, Vec]

ZERO: Vec = (0.0, 0.0, 0.0)
IDENTITY: Mat = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def cross(a: Vec, b: Vec) -> Vec:
    """Return a × b."""
    return (a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0])


def plus(*vectors: Vec) -> Vec:
    """Return the sum of the vectors."""
    x, y, z = vectors[0]
    for v in vectors[1:]:
        x, y, z = x + v[0], y + v[1], z + v[2]
    return (x, y, z)


def scale(s: Scalar, v: Vec) -> Vec:
    """Return s·v."""
    return (s * v[0], s * v[1], s * v[2])


def dot(a: Vec, b: Vec) -> Scalar:
    """Return a·b."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def apply(m: Mat, v: Vec) -> Vec:
    """Return M·v."""
    return tuple(dot(row, v) for row in m)


def apply_t(m: Mat, v: Vec) -> Vec:
    """Return Mᵀ·v."""
    return tuple(m[0][j] * v[0] + m[1][j] * v[1] + m[2][j] * v[2] for j in range(3))


def constants(array: np.ndarray) -> tuple:
    """Return an array of numbers as nested tuples of floats (constants in traced code)."""
    return tuple(constants(row) for row in array) if array.ndim > 1 else tuple(map(float, array))


def rotation(joint: Joint, q: Scalar) -> Mat:
    """R_i^{i−1}(q): orientation of frame i in frame i−1."""
    fixed_r, tip_r = joint.origin.rotation, joint.tip.rotation
    if joint.type == 'prismatic':
        return constants(fixed_r @ tip_r)
    u = joint.axis
    skew = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    along = fixed_r @ np.outer(u, u) @ tip_r
    across = fixed_r @ (np.eye(3) - np.outer(u, u)) @ tip_r
    turn = fixed_r @ skew @ tip_r
    c, s = tracing.cos(q), tracing.sin(q)
    return tuple(tuple(float(along[i, j]) + c * float(across[i, j]) + s * float(turn[i, j])
                       for j in range(3)) for i in range(3))


def joint_geometry(joint: Joint, q: Scalar) -> tuple[Mat, Vec, Vec, Vec]:
    """
    R_i^{i−1}, the axis z, J→O_i and O_{i−1}→O_i of joint ``i``.

    The axis z and the vector from the joint point J to the origin O_i are
    in frame i; O_{i−1}→O_i is in frame i−1.
    """
    rot = rotation(joint, q)
    z = constants(joint.tip.rotation.T @ joint.axis)
    tip_offset = constants(joint.tip.rotation.T @ joint.tip.translation)
    origin = constants(joint.origin.translation)
    if joint.type == 'revolute':
        return rot, z, tip_offset, plus(origin, apply(rot, tip_offset))
    moved = plus(tip_offset, scale(q, z))
    return rot, z, plus(apply_t(rot, origin), moved), plus(origin, apply(rot, moved))


def body_inertial(parameters: Sequence[Scalar]) -> tuple[Scalar, Vec, Mat]:
    """
    Mass, first moment and inertia tensor of a body's 10 inertial parameters.

    ``parameters``: [m, m·cx, m·cy, m·cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz], the
    inertia about the frame origin (:mod:`..robot.inertial`).
    """
    m, hx, hy, hz, xx, xy, yy, xz, yz, zz = parameters
    return m, (hx, hy, hz), ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))


def rotate_inertia(rot: Mat, inertia: Mat) -> Mat:
    """R·I·Rᵀ for a symmetric I, computing the upper triangle only."""
    left = tuple(tuple(dot(rot[a], tuple(inertia[k][b] for k in range(3))) for b in range(3))
                 for a in range(3))
    upper = {(a, b): dot(left[a], rot[b]) for a in range(3) for b in range(a, 3)}
    return tuple(tuple(upper[min(a, b), max(a, b)] for b in range(3)) for a in range(3))


def shift_inertia(inertia: Mat, mass: Scalar, first: Vec, p: Vec) -> Mat:
    """
    Rotational inertia about O' of a body known about O, where p = O'→O.

    ``first`` is the first moment of mass about O (mass × O→COM); all in one frame.
    I_O' = I_O + m(|p|²·1 − p·pᵀ) + 2(p·h)·1 − (h·pᵀ + p·hᵀ).
    """
    diagonal = plus((mass * dot(p, p),) * 3, (2.0 * dot(p, first),) * 3)
    out = {}
    for a in range(3):
        for b in range(a, 3):
            term = inertia[a][b] - mass * p[a] * p[b] - (first[a] * p[b] + p[a] * first[b])
            out[a, b] = term + diagonal[a] if a == b else term
    return tuple(tuple(out[min(a, b), max(a, b)] for b in range(3)) for a in range(3))
