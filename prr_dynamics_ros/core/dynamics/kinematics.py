"""
Forward kinematics and the geometric Jacobian of a serial chain, over batches.

Frames follow :mod:`.chain`: frame 0 is the base, frame ``i`` is attached to
link ``i``, and joint ``i`` moves about (or along) its unit axis given in the
joint frame ``T_{0,i-1} · origin_i``.  Everything is in the base frame, in
m and rad, vectorised over samples (a Python loop over the joints only).

The geometric Jacobian is Siciliano's (*Robotics: Modelling, Planning and
Control*, §3.1.3, eq. (3.30)): for the point p (the origin of link ``k``'s
frame, or a point fixed in it),

* revolute joint i ≤ k: J_Pi = z_{i−1} × (p − p_{i−1}),  J_Oi = z_{i−1};
* prismatic joint i ≤ k: J_Pi = z_{i−1},  J_Oi = 0;
* joints beyond link k: zero columns,

with z_{i−1} the joint axis and p_{i−1} a point on it, in the base frame.
Rows are [linear velocity; angular velocity] of the point: the convention of
Pinocchio's ``LOCAL_WORLD_ALIGNED`` frame Jacobian.  A wrench (force f at p,
moment μ) applied by the environment to the link then costs the joints
τ = Jᵀ [f; μ] (Siciliano eq. (3.111)).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..codegen.tracing import Scalar
from ..robot.chain import SerialChain
from .spatial import apply, apply_t, cross, dot, IDENTITY, joint_geometry, plus, ZERO


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) about the unit ``axis`` by ``angle`` (N,) [rad] (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _as_batch(chain: SerialChain, q: ArrayLike) -> tuple[np.ndarray, bool]:
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    batch = q[None, :] if single else q
    if batch.ndim != 2 or batch.shape[1] != chain.dof:
        raise ValueError(f'q must have shape ({chain.dof},) or (N, {chain.dof}), got {q.shape}')
    return batch, single


def joint_frames(chain: SerialChain, q: ArrayLike
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Poses along the chain at configurations ``q`` ((n,) or (N, n)).

    Returns ``(rotation, position, axis, axis_point)``: the rotation (N, n+1, 3, 3)
    and origin (N, n+1, 3) of frames 0..n in the base frame, and per joint the
    unit axis z (N, n, 3) and a point on it (N, n, 3), in the base frame.
    """
    batch, _ = _as_batch(chain, q)
    count, n = batch.shape
    rotation = np.empty((count, n + 1, 3, 3))
    position = np.empty((count, n + 1, 3))
    axis = np.empty((count, n, 3))
    point = np.empty((count, n, 3))
    rotation[:, 0], position[:, 0] = np.eye(3), 0.0
    for i, joint in enumerate(chain.joints):
        r_joint = rotation[:, i] @ joint.origin.rotation
        p_joint = position[:, i] + rotation[:, i] @ joint.origin.translation
        axis[:, i] = r_joint @ joint.axis
        point[:, i] = p_joint
        if joint.type == 'revolute':
            r_moved = r_joint @ _axis_angle(joint.axis, batch[:, i])
            p_moved = p_joint
        else:
            r_moved = r_joint
            p_moved = p_joint + batch[:, i, None] * axis[:, i]
        rotation[:, i + 1] = r_moved @ joint.tip.rotation
        position[:, i + 1] = p_moved + r_moved @ joint.tip.translation
    return rotation, position, axis, point


def geometric_jacobian(chain: SerialChain, q: ArrayLike, link: int | None = None,
                       point: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """
    Geometric Jacobian (6, n) or (N, 6, n) of a point fixed in link ``link``.

    ``link`` is 1..n (default n, the tip link); ``point`` is given in that
    link's frame [m] (default its origin).  Rows: linear velocity [m/s] then
    angular velocity [rad/s] of the point, in the base frame, per unit joint
    velocity.
    """
    batch, single = _as_batch(chain, q)
    n = chain.dof
    link = n if link is None else link
    if not 1 <= link <= n:
        raise ValueError(f'link must be 1..{n}, got {link}')
    rotation, position, axis, on_axis = joint_frames(chain, batch)
    p = position[:, link] + rotation[:, link] @ np.asarray(point, dtype=float)
    jacobian = np.zeros((len(batch), 6, n))
    for i, joint in enumerate(chain.joints[:link]):
        z = axis[:, i]
        if joint.type == 'revolute':
            jacobian[:, :3, i] = np.cross(z, p - on_axis[:, i])
            jacobian[:, 3:, i] = z
        else:
            jacobian[:, :3, i] = z
    return jacobian[0] if single else jacobian


def wrench_torque(chain: SerialChain, q: ArrayLike, force: ArrayLike, moment: ArrayLike,
                  link: int | None = None) -> np.ndarray:
    """
    Joint torques τ = Jᵀ [f; μ] balancing a wrench on link ``link`` (default the tip).

    ``force`` [N] and ``moment`` [N·m] (each (3,) or (N, 3)) act at the
    origin of the link's frame and are given in that frame, as a
    geometry_msgs/WrenchStamped with that ``frame_id``.  The result ((n,) or
    (N, n), N or N·m) is the joint effort that the wrench produces: a
    wrench the environment applies to the robot adds −τ to what the motors
    must deliver.
    """
    batch, single = _as_batch(chain, q)
    link = chain.dof if link is None else link
    rotation = joint_frames(chain, batch)[0][:, link]
    f = np.broadcast_to(np.asarray(force, dtype=float), (len(batch), 3))
    mu = np.broadcast_to(np.asarray(moment, dtype=float), (len(batch), 3))
    wrench = np.concatenate([np.einsum('kij,kj->ki', rotation, f),
                             np.einsum('kij,kj->ki', rotation, mu)], axis=1)
    tau = np.einsum('kri,kr->ki', geometric_jacobian(chain, batch, link), wrench)
    return tau[0] if single else tau


def tip_jacobian(chain: SerialChain, q: Sequence[Scalar]) -> list[Scalar]:
    """
    Return the tip's geometric Jacobian (origin of link n, in its frame), over scalars.

    As :func:`geometric_jacobian` rotated into that frame (Pinocchio's LOCAL),
    written over scalars so that it is traced into a kernel (one sample, the
    live contact wrench, costs µs instead of the batch code's hundreds).
    Returns the 6n entries row-major (rows [linear; angular], m/s and rad/s
    per unit joint velocity).  Recursion from the tip to the base in the
    frames of :func:`.spatial.joint_geometry`: r_{i−1} = p_i + R_i r_i,
    O_i → O_n, and R_n^{i−1} = R_i R_n^i.
    """
    n = chain.dof
    columns = [None] * n
    r, to_tip = ZERO, IDENTITY  # O_i → O_n in frame i; R_n^i
    for i in reversed(range(n)):
        rot, z, offset, p = joint_geometry(chain.joints[i], q[i])
        if chain.joints[i].type == 'revolute':
            linear, angular = cross(z, plus(offset, r)), z
        else:
            linear, angular = z, ZERO
        columns[i] = (*apply_t(to_tip, linear), *apply_t(to_tip, angular))
        r, to_tip = plus(p, apply(rot, r)), tuple(
            tuple(dot(rot[a], tuple(to_tip[k][b] for k in range(3))) for b in range(3))
            for a in range(3))
    return [columns[i][row] for row in range(6) for i in range(n)]
