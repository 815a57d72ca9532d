"""
The mass matrix B(q) and the gravity torques G(q) from composite rigid bodies, over scalars.

Linear in the inertial parameters π (10 per link, :mod:`..robot.inertial`),
which, like q, may be traced symbols: the generated kernels take them as
run-time inputs.
"""

from __future__ import annotations

from typing import Sequence

from ..codegen.tracing import Scalar
from ..robot.chain import SerialChain
from ..robot.inertial import chain_parameters
from .spatial import (apply, apply_t, body_inertial, cross, dot, joint_geometry, Mat, plus,
                      rotate_inertia, scale, shift_inertia, Vec)


def composite_dynamics(chain: SerialChain, q: Sequence[Scalar], gravity: Vec,
                       parameters: Sequence[Scalar] | None = None
                       ) -> tuple[list[list[Scalar]], list[Scalar]]:
    """
    Mass matrix B(q) and gravity torques G(q) from composite bodies, over scalars.

    The composite rigid body algorithm (Featherstone, *Rigid Body Dynamics
    Algorithms*, §6.2): the composite body of link i (links i..n) is carried
    as mass, first moment and rotational inertia about the origin of the
    chain's frame i, in frame i.  Column i of B is the wrench that
    accelerating joint i alone needs, carried down the chain as in the
    backward pass of :func:`.rnea.rnea_recursion`; G_i is the joint's share of
    the weight of the composite body (``gravity`` g_0 in the base frame,
    m/s²).  ``parameters``: π (10 per link; default the chain's own).  Works
    on floats, arrays or traced symbols alike.
    """
    if parameters is None:
        parameters = chain_parameters(chain).tolist()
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
        own_mass, own_first, own = body_inertial(parameters[10 * i:10 * i + 10])
        if i == n - 1:
            mass, first, inertia = own_mass, own_first, own
        else:
            rot, _, _, p = geometry[i + 1]
            moved = apply(rot, first)
            shifted = shift_inertia(rotate_inertia(rot, inertia), mass, moved, p)
            first = plus(own_first, moved, scale(mass, p))
            mass = mass + own_mass
            inertia = tuple(tuple(own[a][b] + shifted[a][b] for b in range(3)) for a in range(3))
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
