"""The mass matrix B(q) and the gravity torques G(q) from composite rigid bodies."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..codegen.tracing import Scalar
from ..robot.chain import SerialChain
from .spatial import apply, apply_t, constants, cross, dot, joint_geometry, Mat, plus, scale, Vec


def _rotate_inertia(rot: Mat, inertia: Mat) -> Mat:
    """R·I·Rᵀ for a symmetric I, computing the upper triangle only."""
    left = tuple(tuple(dot(rot[a], tuple(inertia[k][b] for k in range(3))) for b in range(3))
                 for a in range(3))
    upper = {(a, b): dot(left[a], rot[b]) for a in range(3) for b in range(a, 3)}
    return tuple(tuple(upper[min(a, b), max(a, b)] for b in range(3)) for a in range(3))


def _shift_inertia(inertia: Mat, mass: Scalar, first: Vec, p: Vec) -> Mat:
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


def composite_dynamics(chain: SerialChain, q: Sequence[Scalar],
                       gravity: Vec) -> tuple[list[list[Scalar]], list[Scalar]]:
    """
    Mass matrix B(q) and gravity torques G(q) from composite bodies, over scalars.

    The composite rigid body algorithm: the composite body of link i (links
    i..n) is carried as mass, first moment and rotational inertia about O_i in
    frame i.  Column i of B is the wrench that accelerating joint i alone
    needs, carried down the chain as in the backward pass of
    :func:`rnea_recursion`; G_i is the joint's share of the weight of the
    composite body (``gravity`` g_0 in the base frame, m/s²).  Works on
    floats, arrays or traced symbols alike.
    """
    n = chain.dof
    geometry = [joint_geometry(joint, qi) for joint, qi in zip(chain.joints, q)]
    weight = [gravity]
    for rot, _, _, _ in geometry:
        weight.append(apply_t(rot, weight[-1]))
    bmat: list[list[Scalar]] = [[0.0] * n for _ in range(n)]
    grav: list[Scalar] = [0.0] * n
    mass: Scalar = 0.0
    first: Vec = (0.0, 0.0, 0.0)
    inertia: Mat = ((0.0,) * 3,) * 3
    for i in reversed(range(n)):
        link = chain.joints[i].link
        com = link.com
        own = link.inertia + link.mass * (float(com @ com) * np.eye(3) - np.outer(com, com))
        own_first = constants(link.mass * com)
        if i == n - 1:
            mass, first, inertia = link.mass, own_first, constants(own)
        else:
            rot, _, _, p = geometry[i + 1]
            moved = apply(rot, first)
            shifted = _shift_inertia(_rotate_inertia(rot, inertia), mass, moved, p)
            first = plus(own_first, moved, scale(mass, p))
            mass = mass + link.mass
            inertia = tuple(tuple(float(own[a, b]) + shifted[a][b] for b in range(3))
                            for a in range(3))
        _, z, offset, _ = geometry[i]
        g = weight[i + 1]
        if chain.joints[i].type == 'revolute':
            velocity = cross(z, offset)
            force = plus(scale(mass, velocity), cross(z, first))
            moment = plus(apply(inertia, z), cross(first, velocity))
            grav[i] = -dot(cross(plus(first, scale(mass, offset)), g), z)
        else:
            force, moment = scale(mass, z), cross(first, z)
            grav[i] = -(mass * dot(g, z))
        for j in range(i, -1, -1):
            _, zj, offset_j, _ = geometry[j]
            if j < i:
                rot, _, _, p = geometry[j + 1]
                force = apply(rot, force)
                moment = plus(apply(rot, moment), cross(p, force))
            if chain.joints[j].type == 'revolute':
                entry = dot(plus(moment, cross(offset_j, force)), zj)
            else:
                entry = dot(force, zj)
            bmat[j][i] = bmat[i][j] = entry
    return bmat, grav
