"""
Independent models of the PRR arm for the tests, sharing no code with the package.

``lagrange_prr`` derives B, C·q̇ and G from the kinetic and potential energy
with sympy, from the forward kinematics written out by hand in frame 0.
``pinocchio_prr`` builds the same robot joint by joint in Pinocchio.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import numpy as np
import sympy as sp

#: Orientation of frame 1 in frame 0 (MODEL.md): x1 = -x0, y1 = z0, z1 = y0.
R10 = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

DEFAULTS = {'a2': 1.0, 'a3': 1.0, 'lc1': 0.5, 'lc2': 0.5, 'lc3': 0.5,
            'm1': 50.0, 'm2': 50.0, 'm3': 50.0, 'I1': 10.0, 'I2': 10.0, 'I3': 10.0,
            'g': 9.81}


def config_of(p: dict) -> dict:
    """Return package parameters (nested, as in config/prr.yaml) for oracle values ``p``."""
    def link(i, length):
        iso = p[f'I{i}']
        return {'length': length, 'com_distance': p[f'lc{i}'], 'mass': p[f'm{i}'],
                'inertia': [iso, 0.0, 0.0, iso, 0.0, iso]}
    return {'joint_names': ['joint1', 'joint2', 'joint3'], 'gravity': [-p['g'], 0.0, 0.0],
            'link1': link(1, 1.0), 'link2': link(2, p['a2']), 'link3': link(3, p['a3']),
            'friction': {kind: list(p.get(kind, [0.0] * 3))
                         for kind in ('viscous', 'coulomb', 'offset')}}


@lru_cache(maxsize=None)
def _lagrange():
    q = sp.symbols('q1:4')
    qd = sp.symbols('qd1:4')
    a2, a3, lc2, lc3, m1, m2, m3, i2, i3, g = sp.symbols('a2 a3 lc2 lc3 m1 m2 m3 I2 I3 g')
    d1, t2, t3 = q
    # Frame 0 axes of frame 1: the arm moves in the plane of x1 = -x0 and y1 = z0,
    # rotating about z1 = y0; joint 1 slides along z0.
    x1 = sp.Matrix([-1, 0, 0])
    y1 = sp.Matrix([0, 0, 1])
    o1 = d1 * sp.Matrix([0, 0, 1])
    c2 = o1 + lc2 * (sp.cos(t2) * x1 + sp.sin(t2) * y1)
    c3 = (o1 + a2 * (sp.cos(t2) * x1 + sp.sin(t2) * y1)
          + lc3 * (sp.cos(t2 + t3) * x1 + sp.sin(t2 + t3) * y1))
    c1 = o1  # link 1 only translates: where its COM sits changes no torque
    qdv = sp.Matrix(qd)

    def velocity(p):
        return p.jacobian(sp.Matrix(q)) * qdv

    kinetic = (m1 * velocity(c1).dot(velocity(c1)) + m2 * velocity(c2).dot(velocity(c2))
               + m3 * velocity(c3).dot(velocity(c3))) / 2
    kinetic += i2 * qd[1] ** 2 / 2 + i3 * (qd[1] + qd[2]) ** 2 / 2
    gravity0 = sp.Matrix([-g, 0, 0])
    potential = -(m1 * gravity0.dot(c1) + m2 * gravity0.dot(c2) + m3 * gravity0.dot(c3))
    mass = sp.hessian(kinetic, qd)
    coriolis = sp.zeros(3, 3)
    for k in range(3):
        for j in range(3):
            coriolis[k, j] = sum(
                (sp.diff(mass[k, j], q[i]) + sp.diff(mass[k, i], q[j])
                 - sp.diff(mass[i, j], q[k])) * qd[i] / 2 for i in range(3))
    grav = sp.Matrix([sp.diff(potential, qi) for qi in q])
    params = (a2, a3, lc2, lc3, m1, m2, m3, i2, i3, g)
    args = (*q, *qd, *params)
    entries = [*mass, *(coriolis * qdv), *grav]  # lists, not arrays: entries may be constant
    return sp.lambdify(args, entries, 'numpy')


def lagrange_prr(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, p: dict = DEFAULTS):
    """Return (tau, B q̈, C q̇, G, B) for (N, 3) states from the Lagrangian."""
    n = q.shape[0]
    args = (*q.T, *qd.T, p['a2'], p['a3'], p['lc2'], p['lc3'], p['m1'], p['m2'], p['m3'],
            p['I2'], p['I3'], p['g'])
    out = np.stack([np.broadcast_to(np.asarray(v, dtype=float), (n,))
                    for v in _lagrange()(*args)], axis=-1)
    mass = out[:, :9].reshape(n, 3, 3)
    cor = out[:, 9:12]
    grav = out[:, 12:]
    inertia = np.einsum('nij,nj->ni', mass, qdd)
    return inertia + cor + grav, inertia, cor, grav, mass


def pinocchio_prr(p: dict = DEFAULTS):
    """Build the PRR in Pinocchio, joint by joint, with its joints at the joint axes."""
    import pinocchio as pin

    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelPZ(), pin.SE3.Identity(), 'joint1')
    # Link 1 only translates; its COM lc1 behind frame 1 along the prismatic axis.
    model.appendBodyToJoint(j1, pin.Inertia(p['m1'], np.array([0.0, 0.0, -p['lc1']]),
                                            p['I1'] * np.eye(3)), pin.SE3.Identity())
    j2 = model.addJoint(j1, pin.JointModelRZ(), pin.SE3(R10, np.zeros(3)), 'joint2')
    model.appendBodyToJoint(j2, pin.Inertia(p['m2'], np.array([p['lc2'], 0.0, 0.0]),
                                            p['I2'] * np.eye(3)), pin.SE3.Identity())
    j3 = model.addJoint(j2, pin.JointModelRZ(),
                        pin.SE3(np.eye(3), np.array([p['a2'], 0.0, 0.0])), 'joint3')
    model.appendBodyToJoint(j3, pin.Inertia(p['m3'], np.array([p['lc3'], 0.0, 0.0]),
                                            p['I3'] * np.eye(3)), pin.SE3.Identity())
    model.gravity = pin.Motion(np.array([-p['g'], 0.0, 0.0]), np.zeros(3))
    return model


def random_states(count: int, seed: int, scale: float = 3.0):
    """Return (q, qd, qdd), each (count, 3), uniform in [-scale, scale]."""
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-scale, scale, (count, 3)) for _ in range(3))


def full_range_states(revolute: Sequence[bool], count: int, seed: int):
    """
    Return (q, qd, qdd), each (count, n), with angles over the whole range.

    Revolute joints (where ``revolute`` is true) get exact multiples of π/2 up
    to ±40 000 quarter turns, their float neighbours on either side, angles
    uniform in ±7 and in ±10^4 rad, and angles of magnitude 10^4 to 10^12 rad
    of either sign, mixed sample by sample.  Prismatic displacements, the
    velocities and accelerations are uniform in ±3.
    """
    rng = np.random.default_rng(seed)
    n = len(revolute)
    q = rng.uniform(-3.0, 3.0, (count, n))
    quarter = rng.integers(-40_000, 40_000, (count, n)) * (np.pi / 2)
    large = rng.choice([-1.0, 1.0], (count, n)) * 10.0 ** rng.uniform(4.0, 12.0, (count, n))
    kind = rng.integers(0, 6, (count, n))
    angles = np.select([kind == 0, kind == 1, kind == 2, kind == 3, kind == 4],
                       [quarter, np.nextafter(quarter, np.inf), np.nextafter(quarter, -np.inf),
                        rng.uniform(-1e4, 1e4, (count, n)), large],
                       rng.uniform(-7.0, 7.0, (count, n)))
    q[:, list(revolute)] = angles[:, list(revolute)]
    return q, rng.uniform(-3.0, 3.0, (count, n)), rng.uniform(-3.0, 3.0, (count, n))


def random_parameters(seed: int) -> dict:
    """Return non-default physical parameters (so no default value can hide a mistake)."""
    rng = np.random.default_rng(seed)
    p = {k: float(rng.uniform(0.3, 2.0)) for k in ('a2', 'a3')}
    p.update({f'lc{i}': float(rng.uniform(0.1, 1.5)) for i in (1, 2, 3)})
    p.update({f'm{i}': float(rng.uniform(1.0, 80.0)) for i in (1, 2, 3)})
    p.update({f'I{i}': float(rng.uniform(0.5, 20.0)) for i in (1, 2, 3)})
    p['g'] = float(rng.uniform(1.0, 20.0))
    return p
