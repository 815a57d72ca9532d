"""
The PRR arm of the course report: its chain in Siciliano's frames, and its test trajectory.

Joint 1 is prismatic (d1, along z0), joints 2 and 3 revolute (θ2, θ3, about
parallel axes); frame i sits at the distal end of link i, as in the report
(doc/model.md).  The parameter names of the params file (``link2.mass``)
are read in :mod:`prr_dynamics_ros.params.prr`; here the chain is built
from plain numbers.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .chain import Joint, Link, SerialChain, Transform

#: The links of the PRR, base to tip (their names in the params file and in urdf/prr.urdf).
LINKS = ('link1', 'link2', 'link3')
#: Orientation of frame 1 in frame 0: the prismatic axis z0 is y1.
R_1_0 = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
#: Default amplitudes A1, A2, A3 (m, rad, rad) of the report's test trajectory.
AMPLITUDES = (1.0, 1.0, 1.0)


def prr_chain(joint_names: Sequence[str], lengths: Sequence[float],
              com_distances: Sequence[float], masses: Sequence[float],
              inertias: Sequence[np.ndarray], gravity: ArrayLike,
              viscous: Sequence[float], coulomb: Sequence[float],
              offset: Sequence[float] = (0.0, 0.0, 0.0)) -> SerialChain:
    """
    Build the PRR serial chain in Siciliano's frames.

    Per link (three values each): length a_i [m], distance lc_i of the centre
    of mass from the proximal joint [m], mass [kg], inertia tensor about the
    centre of mass in the link frame (3×3, kg·m²); ``gravity`` g_0 in frame 0
    [m/s²]; friction per joint: viscous [N·s/m or N·m·s/rad], Coulomb and
    offset [N or N·m].  ``lengths[0]`` (a1) does not enter the dynamics: link
    1 only translates.
    """
    joints = [Joint(
        name=joint_names[0], type='prismatic', axis=[0.0, 0.0, 1.0],
        tip=Transform(R_1_0, [0.0, 0.0, 0.0]),
        link=Link(masses[0], [0.0, -com_distances[0], 0.0], inertias[0]),
        damping=viscous[0], friction=coulomb[0], offset=offset[0])]
    for i in (1, 2):
        joints.append(Joint(
            name=joint_names[i], type='revolute', axis=[0.0, 0.0, 1.0],
            tip=Transform(np.eye(3), [lengths[i], 0.0, 0.0]),
            link=Link(masses[i], [com_distances[i] - lengths[i], 0.0, 0.0], inertias[i]),
            damping=viscous[i], friction=coulomb[i], offset=offset[i]))
    return SerialChain(joints, gravity)


def report_trajectory(t: ArrayLike, amplitudes: Sequence[float] = AMPLITUDES
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    q, q̇, q̈ of q1 = A1 sin t, q2 = A2 cos 2t, q3 = A3 sin 3t at times ``t`` [s].

    Returns three arrays of shape (3,) for a scalar ``t``, (N, 3) for N times,
    in joint order [d1 (m), θ2 (rad), θ3 (rad)] and their derivatives.
    """
    t = np.asarray(t, dtype=float)
    a1, a2, a3 = (float(a) for a in amplitudes)
    s1, c1 = np.sin(t), np.cos(t)
    s2, c2 = np.sin(2 * t), np.cos(2 * t)
    s3, c3 = np.sin(3 * t), np.cos(3 * t)
    q = np.stack([a1 * s1, a2 * c2, a3 * s3], axis=-1)
    qd = np.stack([a1 * c1, -2 * a2 * s2, 3 * a3 * c3], axis=-1)
    qdd = np.stack([-a1 * s1, -4 * a2 * c2, -9 * a3 * s3], axis=-1)
    return q, qd, qdd
