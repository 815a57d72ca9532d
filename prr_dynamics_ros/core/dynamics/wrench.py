"""
Known wrenches on the robot: link names to chain bodies, and their joint effort.

A wrench (force f [N], moment μ [N·m]) that the environment applies to the
robot at the origin of a link's frame, given in that frame (as a
geometry_msgs/WrenchStamped with that ``frame_id``), costs the motors
−Jᵀ·w: τ = τ_rnea − Jᵀ·w, as Pinocchio's ``rnea(model, data, q, v, a, fext)``
and KDL's ``f_ext`` count it (:func:`kinematics.wrench_torque` gives Jᵀ·w).
Links merged into a chain body through fixed joints (URDF) are moved to the
body frame first.  No ROS imports here.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
from numpy.typing import ArrayLike

from ..robot.chain import SerialChain, Transform
from ..robot.prr import LINKS
from ..robot.urdf import UrdfChain
from .kinematics import wrench_torque

#: A link frame: (body index 0..n, 0 = the fixed base; pose of the link frame in the body).
Frame = tuple[int, Transform]


def link_frames(urdf_chain: UrdfChain | None, chain: SerialChain) -> Mapping[str, Frame]:
    """
    Every link name a wrench may name, with its body and pose.

    URDF robots: every kept URDF link.  The PRR: ``link0`` (the base) and
    ``link1``..``link3`` (Siciliano's frames, at the distal end of each link).
    The tip link is also named by ``''``.
    """
    if urdf_chain is not None:
        frames = dict(urdf_chain.frames)
        frames[''] = (chain.dof, Transform())
        return frames
    frames = {'link0': (0, Transform()), '': (chain.dof, Transform())}
    frames.update({name: (i, Transform()) for i, name in enumerate(LINKS, start=1)})
    return frames


def body_wrench(frame: Frame, force: ArrayLike, moment: ArrayLike
                ) -> tuple[int, np.ndarray, np.ndarray]:
    """Move the wrench to its body's frame origin: (body, force [N], moment [N·m])."""
    body, pose = frame
    f = pose.rotation @ np.asarray(force, dtype=float)
    mu = pose.rotation @ np.asarray(moment, dtype=float) + np.cross(pose.translation, f)
    return body, f, mu


def wrench_effort(chain: SerialChain, q: ArrayLike, body: int, force: ArrayLike,
                  moment: ArrayLike) -> np.ndarray:
    """
    −Jᵀ·w [N or N·m] at ``q`` ((n,) or (N, n)): the motors' share of a wrench on the robot.

    ``force``, ``moment`` act on body ``body`` (1..n) at its frame origin, in
    its frame (:func:`body_wrench`); a wrench on the base (0) costs nothing.
    """
    q = np.asarray(q, dtype=float)
    if body == 0:
        return np.zeros(q.shape)
    return -wrench_torque(chain, q, force, moment, body)
