"""
Recursive Newton-Euler inverse dynamics and the B/C/G breakdown, over batches.

The recursion is Siciliano's (*Robotics: Modelling, Planning and Control*,
section 7.5, equations (7.107)–(7.114)): a forward pass of the angular
velocity ω_i, angular acceleration ω̇_i, origin acceleration p̈_i and
centre-of-mass acceleration p̈_Ci of each link, in the link's own frame,
starting from p̈_0 = −g_0; then a backward pass of the force f_i and moment
μ_i exerted on link i by link i−1 at O_{i−1}, and τ_i, their projection on
the joint axis z_{i−1}.  :func:`newton_euler_links` puts each chain, whatever
its ``origin · motion · tip`` joints (:mod:`.chain`; URDF robots among them),
into Siciliano's terms, one small record per link, so that
:func:`rnea_recursion` is his equations line by line.

The breakdown τ = B(q)·q̈ + C(q, q̇)·q̇ + G(q) (+ friction): C·q̇ = RNEA(q, q̇,
0) without gravity; B(q) by the composite rigid body algorithm and G(q) from
the same composite bodies (:func:`composite_dynamics`), and τ is the sum of
the terms.  Each term has its own oracle in the tests (a Lagrangian model,
Pinocchio), and :func:`rnea_recursion` run directly gives τ in one pass.

The algorithms are written once over scalars and traced (:mod:`.tracing`)
into straight-line code per robot, compiled to machine code when a C compiler
is installed (:mod:`.compiled`: one sample, and a batch loop in threads over
chunks), and else run on floats for one sample and on numpy arrays, chunk by
chunk, for a batch.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..codegen.tracing import Scalar
from ..robot.chain import SerialChain
from .spatial import (apply, apply_t, constants, cross, dot, IDENTITY, Mat, plus, rotation,
                      scale, Vec, ZERO)


class NewtonEulerLink(NamedTuple):
    """
    Link i as Siciliano's recursion reads it (section 7.5): vectors in frame i.

    Frame i has the axes of the chain's frame i and its origin O_i on the axis
    of joint i + 1, at the origin of that joint's frame (the chain's O_i for
    the last link), as Siciliano's frames do: O_{i−1} lies on the axis of
    joint i, and r_{i−1,i} is fixed in link i for a revolute joint.  The
    entries are constants or traced expressions of q_i.
    """

    R: Mat           #: R_i^{i−1}(q_i), the orientation of frame i in frame i−1
    r: Vec           #: r_{i−1,i}^i, O_{i−1} → O_i (m); with d_i z for a prismatic joint
    r_c: Vec         #: r_{i,Ci}^i, O_i → C_i, the centre of mass (m)
    m: float         #: m_i (kg)
    I: Mat           #: Ī_i^i, the inertia tensor about C_i (kg·m²)
    z: Vec           #: R_i^{i−1 T} z_{i−1}, the unit axis of joint i
    prismatic: bool  #: joint i slides (else it turns)


def newton_euler_links(chain: SerialChain, q: Sequence[Scalar]) -> list[NewtonEulerLink]:
    """Return the links of ``chain`` at joint positions ``q`` (m or rad) in Siciliano's terms."""
    links = []
    for i, (joint, qi) in enumerate(zip(chain.joints, q)):
        # O_i moves from the chain's frame origin to the next joint's origin.
        shift = chain.joints[i + 1].origin.translation if i + 1 < chain.dof else np.zeros(3)
        z = joint.tip.rotation.T @ joint.axis
        r = constants(joint.tip.rotation.T @ joint.tip.translation + shift)
        if joint.type == 'prismatic':
            r = plus(scale(qi, constants(z)), r)
        links.append(NewtonEulerLink(
            R=rotation(joint, qi), r=r, r_c=constants(joint.link.com - shift), m=joint.link.mass,
            I=constants(joint.link.inertia), z=constants(z), prismatic=joint.type == 'prismatic'))
    return links


def rnea_recursion(chain: SerialChain, q: Sequence[Scalar], qd: Sequence[Scalar],
                   qdd: Sequence[Scalar], gravity: Vec) -> list[Scalar]:
    """
    Joint forces/torques τ of one Newton-Euler pass over scalars.

    Siciliano's equations (7.107)–(7.110) forward and (7.112)–(7.114)
    backward, on :func:`newton_euler_links`; no motor rotors (7.111) and no
    friction (added by :class:`InverseDynamics`).  ``gravity`` is g_0 in the
    base frame (m/s²); pass zeros to leave it out.  Works on floats, numpy
    arrays or traced symbols alike.
    """
    links = newton_euler_links(chain, q)
    # Forward, base to tip, from ω_0 = ω̇_0 = 0 and p̈_0 = −g_0.
    w, dw, ddp = ZERO, ZERO, tuple(-g for g in gravity)
    forward = []
    for link, dq, ddq in zip(links, qd, qdd):
        R, r, z = link.R, link.r, link.z
        w_prev = apply_t(R, w)  # ω_{i−1} in frame i
        if link.prismatic:
            w = w_prev                                                           # (7.107)
            dw = apply_t(R, dw)                                                 # (7.108)
            ddp = plus(apply_t(R, ddp), scale(ddq, z), scale(2.0 * dq, cross(w, z)),
                       cross(dw, r), cross(w, cross(w, r)))                  # (7.109)
        else:
            w = plus(w_prev, scale(dq, z))                                     # (7.107)
            dw = plus(apply_t(R, dw), scale(ddq, z),
                      scale(dq, cross(w_prev, z)))                            # (7.108)
            ddp = plus(apply_t(R, ddp), cross(dw, r), cross(w, cross(w, r)))  # (7.109)
        ddp_c = plus(ddp, cross(dw, link.r_c), cross(w, cross(w, link.r_c)))  # (7.110)
        forward.append((w, dw, ddp_c))

    # Backward, tip to base, from f_{n+1} = μ_{n+1} = 0.
    tau: list[Scalar] = [0.0] * len(links)
    f, mu, R_next = ZERO, ZERO, IDENTITY
    for i in reversed(range(len(links))):
        link, (w, dw, ddp_c) = links[i], forward[i]
        f_next, mu_next = apply(R_next, f), apply(R_next, mu)  # f_{i+1}, μ_{i+1} in frame i
        f = plus(f_next, scale(link.m, ddp_c))                                 # (7.112)
        # −f_i × (r_{i−1,i} + r_{i,Ci}), written (r_{i−1,i} + r_{i,Ci}) × f_i:
        mu = plus(cross(plus(link.r, link.r_c), f), mu_next, cross(f_next, link.r_c),
                  apply(link.I, dw), cross(w, apply(link.I, w)))             # (7.113)
        tau[i] = dot(f if link.prismatic else mu, link.z)                       # (7.114)
        R_next = link.R
    return tau
