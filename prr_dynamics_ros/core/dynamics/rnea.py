"""
Recursive Newton-Euler inverse dynamics over scalars, linear in the inertial parameters.

The recursion is Siciliano's (*Robotics: Modelling, Planning and Control*,
section 7.5, equations (7.107)–(7.114)): a forward pass of the angular
velocity ω_i, angular acceleration ω̇_i and origin acceleration p̈_i of each
link, in the link's own frame, starting from p̈_0 = −g_0; then a backward pass
of the force f_i and moment μ_i exerted on link i by link i−1 at O_{i−1},
and τ_i, their projection on the joint axis z_{i−1}.  Each link's
Newton-Euler equations are written about its origin O_i with its mass m_i,
first moment h_i = m_i·r_{i,Ci} and inertia tensor I_i about O_i, the form in
which the dynamics are linear in the inertial parameters (Atkeson, An and
Hollerbach, IJRR 1986)::

    f_i = R f_{i+1} + m_i p̈_i + ω̇_i × h_i + ω_i × (ω_i × h_i)
    μ_i = R μ_{i+1} + I_i ω̇_i + ω_i × (I_i ω_i) + h_i × p̈_i + r_{i−1,i} × f_i

which is (7.112)–(7.113) with the centre-of-mass terms expanded.
:func:`newton_euler_links` puts each chain, whatever its ``origin · motion ·
tip`` joints (:mod:`..robot.chain`; URDF robots among them), and its
parameters π (:mod:`..robot.inertial`) into these terms, one small record per
link, so that :func:`rnea_recursion` reads like the equations.

The parameters, like q, q̇, q̈, may be traced symbols (:mod:`..codegen.tracing`):
the generated kernels take them as run-time inputs.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..codegen.tracing import Scalar
from ..robot.chain import SerialChain
from ..robot.inertial import chain_parameters
from .spatial import (apply, apply_t, body_inertial, constants, cross, dot, IDENTITY, Mat,
                      plus, rotation, scale, shift_inertia, Vec, ZERO)


class NewtonEulerLink(NamedTuple):
    """
    Link i as Siciliano's recursion reads it (section 7.5): vectors in frame i.

    Frame i has the axes of the chain's frame i and its origin O_i on the axis
    of joint i + 1, at the origin of that joint's frame (the chain's O_i for
    the last link), as Siciliano's frames do: O_{i−1} lies on the axis of
    joint i, and r_{i−1,i} is fixed in link i for a revolute joint.  The
    entries are constants or traced expressions of q_i and the parameters.
    """

    R: Mat           #: R_i^{i−1}(q_i), the orientation of frame i in frame i−1
    r: Vec           #: r_{i−1,i}^i, O_{i−1} → O_i (m); with d_i z for a prismatic joint
    z: Vec           #: R_i^{i−1 T} z_{i−1}, the unit axis of joint i
    prismatic: bool  #: joint i slides (else it turns)
    m: Scalar        #: m_i (kg)
    h: Vec           #: m_i·r_{i,Ci}, the first moment of mass about O_i (kg·m)
    I: Mat           #: I_i, the inertia tensor about O_i (kg·m²)


def _shift(chain: SerialChain, i: int) -> np.ndarray:
    """Chain frame i's origin → Siciliano's O_i, the next joint's origin, in frame i."""
    return chain.joints[i + 1].origin.translation if i + 1 < chain.dof else np.zeros(3)


def body_inertial_at(chain: SerialChain, i: int,
                     parameters: Sequence[Scalar]) -> tuple[Scalar, Vec, Mat]:
    """
    Link i's mass, first moment and inertia about Siciliano's O_i, of its 10 parameters.

    ``parameters`` are link i's π_i, in the chain's frame i (:mod:`..robot.inertial`).
    """
    m, h, inertia = body_inertial(parameters)
    away = constants(-_shift(chain, i))   # O_i → the chain's frame origin
    return m, plus(h, scale(m, away)), shift_inertia(inertia, m, h, away)


def newton_euler_links(chain: SerialChain, q: Sequence[Scalar],
                       parameters: Sequence[Scalar] | None = None) -> list[NewtonEulerLink]:
    """
    Return the links of ``chain`` at ``q`` (m or rad) with inertial parameters π.

    ``parameters``: 10 per link in the chain's frame i (:mod:`..robot.inertial`;
    default the chain's own), moved here to Siciliano's O_i (:func:`body_inertial_at`).
    """
    if parameters is None:
        parameters = chain_parameters(chain).tolist()
    links = []
    for i, (joint, qi) in enumerate(zip(chain.joints, q)):
        z = joint.tip.rotation.T @ joint.axis
        r = constants(joint.tip.rotation.T @ joint.tip.translation + _shift(chain, i))
        if joint.type == 'prismatic':
            r = plus(scale(qi, constants(z)), r)
        m, h, inertia = body_inertial_at(chain, i, parameters[10 * i:10 * i + 10])
        links.append(NewtonEulerLink(
            R=rotation(joint, qi), r=r, z=constants(z), prismatic=joint.type == 'prismatic',
            m=m, h=h, I=inertia))
    return links


def forward_pass(links: Sequence[NewtonEulerLink], qd: Sequence[Scalar], qdd: Sequence[Scalar],
                 gravity: Vec) -> list[tuple[Vec, Vec, Vec]]:
    """
    ω_i, ω̇_i and p̈_i of each link, in its frame: Siciliano's (7.107)–(7.109).

    From ω_0 = ω̇_0 = 0 and p̈_0 = −g_0 (``gravity`` g_0 in the base frame, m/s²).
    """
    w, dw, ddp = ZERO, ZERO, tuple(-g for g in gravity)
    forward = []
    for link, dq, ddq in zip(links, qd, qdd):
        R, r, z = link.R, link.r, link.z
        w_prev = apply_t(R, w)  # ω_{i−1} in frame i
        if link.prismatic:
            w = w_prev                                                        # (7.107)
            dw = apply_t(R, dw)                                               # (7.108)
            ddp = plus(apply_t(R, ddp), scale(ddq, z), scale(2.0 * dq, cross(w, z)),
                       cross(dw, r), cross(w, cross(w, r)))                   # (7.109)
        else:
            w = plus(w_prev, scale(dq, z))                                    # (7.107)
            dw = plus(apply_t(R, dw), scale(ddq, z), scale(dq, cross(w_prev, z)))  # (7.108)
            ddp = plus(apply_t(R, ddp), cross(dw, r), cross(w, cross(w, r)))  # (7.109)
        forward.append((w, dw, ddp))
    return forward


def link_wrench(m: Scalar, h: Vec, inertia: Mat, w: Vec, dw: Vec, ddp: Vec) -> tuple[Vec, Vec]:
    """
    Return the force and the moment about O_i that move one link alone (7.112)–(7.113).

    m p̈ + ω̇ × h + ω × (ω × h), and I ω̇ + ω × (I ω) + h × p̈, for mass ``m``,
    first moment ``h`` and inertia ``inertia`` about O_i.
    """
    force = plus(scale(m, ddp), cross(dw, h), cross(w, cross(w, h)))
    moment = plus(apply(inertia, dw), cross(w, apply(inertia, w)), cross(h, ddp))
    return force, moment


def rnea_recursion(chain: SerialChain, q: Sequence[Scalar], qd: Sequence[Scalar],
                   qdd: Sequence[Scalar], gravity: Vec,
                   parameters: Sequence[Scalar] | None = None) -> list[Scalar]:
    """
    Joint forces/torques τ of one Newton-Euler pass over scalars.

    Siciliano's equations (7.107)–(7.110) forward and (7.112)–(7.114)
    backward, about O_i (module docstring), on :func:`newton_euler_links`; no
    motor rotors (7.111) and no friction (added by the kernels).  ``gravity``
    is g_0 in the base frame (m/s²), zeros to leave it out; ``parameters``
    π (10 per link; default the chain's own).  Works on floats, numpy arrays
    or traced symbols alike.
    """
    links = newton_euler_links(chain, q, parameters)
    forward = forward_pass(links, qd, qdd, gravity)
    # Backward, tip to base, from f_{n+1} = μ_{n+1} = 0.
    tau: list[Scalar] = [0.0] * len(links)
    f, mu, R_next = ZERO, ZERO, IDENTITY
    for i in reversed(range(len(links))):
        link = links[i]
        force, moment = link_wrench(link.m, link.h, link.I, *forward[i])
        f = plus(apply(R_next, f), force)                                     # (7.112)
        mu = plus(apply(R_next, mu), moment, cross(link.r, f))                # (7.113)
        tau[i] = dot(f if link.prismatic else mu, link.z)                     # (7.114)
        R_next = link.R
    return tau
