"""
The joint torque regressor Y(q, q̇, q̈): τ_rigid = Y·π, column by column over scalars.

τ of the Newton-Euler recursion (:mod:`.rnea`) is linear in the inertial
parameters π (10 per link, :mod:`..robot.inertial`): column 10·j + k of Y is
τ with link j's parameter k set to 1 and every other parameter to 0.  Only
link j then moves the joints: its own wrench (:func:`.rnea.link_wrench`,
with the unit parameter moved to O_j) is carried down the chain by the
backward pass, and joints beyond j get nothing.  The forward pass is shared
by all columns, and with the unit parameters as constants the traced code
folds to the few terms each column has.  Gravity is part of Y, as in
Pinocchio's ``computeJointTorqueRegressor``; friction is not (it has its own
regressor, :func:`friction_regressor`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..codegen.tracing import Scalar
from ..robot.chain import SerialChain
from ..robot.inertial import PER_BODY
from .rnea import body_inertial_at, forward_pass, link_wrench, newton_euler_links
from .spatial import apply, cross, dot, plus, Vec


def regressor_recursion(chain: SerialChain, q: Sequence[Scalar], qd: Sequence[Scalar],
                        qdd: Sequence[Scalar], gravity: Vec) -> list[list[Scalar]]:
    """
    Y (n rows of 10·n) with τ = Y·π for the rigid bodies (no friction).

    ``gravity``: g_0 in the base frame (m/s²).  Works on floats, numpy arrays
    or traced symbols alike.
    """
    n = chain.dof
    columns = PER_BODY * n
    links = newton_euler_links(chain, q, [0.0] * columns)   # the geometry
    forward = forward_pass(links, qd, qdd, gravity)
    y: list[list[Scalar]] = [[0.0] * columns for _ in range(n)]
    for j in range(n):
        for k in range(PER_BODY):
            unit = [1.0 if index == k else 0.0 for index in range(PER_BODY)]
            f, mu = link_wrench(*body_inertial_at(chain, j, unit), *forward[j])
            mu = plus(mu, cross(links[j].r, f))
            for i in range(j, -1, -1):
                if i < j:
                    f = apply(links[i + 1].R, f)
                    mu = plus(apply(links[i + 1].R, mu), cross(links[i].r, f))
                y[i][PER_BODY * j + k] = dot(f if links[i].prismatic else mu, links[i].z)
    return y


def friction_regressor(qd: ArrayLike) -> np.ndarray:
    """
    Y_f (n, 3n) or (N, n, 3n) with friction = Y_f·[viscous, Coulomb, offset].

    Columns: the n viscous coefficients, the n Coulomb ones, the n offsets
    (the order of ``friction.viscous``, ``friction.coulomb`` and
    ``friction.offset``): friction_i = viscous_i·q̇_i + Coulomb_i·sign(q̇_i) + offset_i.
    """
    qd = np.asarray(qd, dtype=float)
    n = qd.shape[-1]
    y = np.zeros((*qd.shape[:-1], n, 3 * n))
    index = np.arange(n)
    y[..., index, index] = qd
    y[..., index, n + index] = np.sign(qd)
    y[..., index, 2 * n + index] = 1.0
    return y
