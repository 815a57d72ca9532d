"""
The Coriolis matrix C(q, q̇) of the Christoffel symbols, column by column from a bilinear RNEA.

With q̈ = 0 and no gravity the Newton-Euler recursion gives C(q, q̇)·q̇, a
quadratic form in q̇; every quadratic term in it is a product of two factors
each linear in q̇ (the ω_i and the q̇_i).  Replacing each such product x·y
by ½(x_u·y_v + x_v·y_u) gives the symmetric bilinear form c(q; u, v) with
c(q; q̇, q̇) = C(q, q̇)·q̇.  A quadratic form has only one symmetric
bilinear form, and the Christoffel symbols of the first kind,
Γ_ijk = ½(∂B_ij/∂q_k + ∂B_ik/∂q_j − ∂B_jk/∂q_i), are its coefficients: so
column k of the Christoffel-consistent C (Siciliano, eq. (7.45)) is
c(q; q̇, e_k).  That C makes Ḃ − 2C skew-symmetric (Siciliano §7.3.1),
and Pinocchio's ``computeCoriolisMatrix`` is the same matrix.  With e_k
as constants the traced passes fold to the few terms joint k moves.
"""

from __future__ import annotations

from typing import Sequence

from ..codegen.tracing import Scalar
from ..robot.chain import SerialChain
from .rnea import newton_euler_links
from .spatial import apply, apply_t, cross, dot, IDENTITY, plus, scale, Vec, ZERO


def _symmetric(a: Vec, b: Vec, r: Vec) -> Vec:
    """½(a × (b × r) + b × (a × r)): ω × (ω × r) with its two ω taken as a and b."""
    return scale(0.5, plus(cross(a, cross(b, r)), cross(b, cross(a, r))))


def coriolis_bilinear(chain: SerialChain, q: Sequence[Scalar], u: Sequence[Scalar],
                      v: Sequence[Scalar], parameters: Sequence[Scalar]) -> list[Scalar]:
    """
    c(q; u, v), the symmetric bilinear form of the Coriolis and centrifugal torques.

    ``u`` and ``v`` are joint velocities (m/s or rad/s); c(q; q̇, q̇) =
    C(q, q̇)·q̇ (N or N·m).  ``parameters``: π (10 per link).  The RNEA of
    :mod:`.rnea` with q̈ = 0 and no gravity, each product of two velocity
    terms symmetrised (module docstring).
    """
    links = newton_euler_links(chain, q, parameters)
    wu, wv, dw, ddp = ZERO, ZERO, ZERO, ZERO
    forward = []
    for link, ui, vi in zip(links, u, v):
        R, r, z = link.R, link.r, link.z
        wu_prev, wv_prev = apply_t(R, wu), apply_t(R, wv)
        if link.prismatic:
            wu, wv = wu_prev, wv_prev
            dw = apply_t(R, dw)
            ddp = plus(apply_t(R, ddp), scale(ui, cross(wv, z)), scale(vi, cross(wu, z)),
                       cross(dw, r), _symmetric(wu, wv, r))
        else:
            wu, wv = plus(wu_prev, scale(ui, z)), plus(wv_prev, scale(vi, z))
            dw = plus(apply_t(R, dw), scale(0.5, plus(scale(ui, cross(wv_prev, z)),
                                                      scale(vi, cross(wu_prev, z)))))
            ddp = plus(apply_t(R, ddp), cross(dw, r), _symmetric(wu, wv, r))
        forward.append((wu, wv, dw, ddp))

    c: list[Scalar] = [0.0] * len(links)
    f, mu, R_next = ZERO, ZERO, IDENTITY
    for i in reversed(range(len(links))):
        link, (wu, wv, dw, ddp) = links[i], forward[i]
        force = plus(scale(link.m, ddp), cross(dw, link.h), _symmetric(wu, wv, link.h))
        moment = plus(apply(link.I, dw),
                      scale(0.5, plus(cross(wu, apply(link.I, wv)), cross(wv, apply(link.I, wu)))),
                      cross(link.h, ddp))
        f = plus(apply(R_next, f), force)
        mu = plus(apply(R_next, mu), moment, cross(link.r, f))
        c[i] = dot(f if link.prismatic else mu, link.z)
        R_next = link.R
    return c


def coriolis_matrix(chain: SerialChain, q: Sequence[Scalar], qd: Sequence[Scalar],
                    parameters: Sequence[Scalar]) -> list[list[Scalar]]:
    """
    C(q, q̇), n × n, with C·q̇ the Coriolis and centrifugal torques and Ḃ − 2C skew.

    Column k is c(q; q̇, e_k) (:func:`coriolis_bilinear`); units N·s or N·m·s
    (per m/s or rad/s).
    """
    n = chain.dof
    columns = [coriolis_bilinear(chain, q, qd, [1.0 if j == k else 0.0 for j in range(n)],
                                 parameters) for k in range(n)]
    return [[columns[k][i] for k in range(n)] for i in range(n)]
