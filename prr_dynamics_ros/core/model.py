"""
A robot ready for inverse dynamics: :class:`RobotModel`, its chain and its compiled kernels.

Built from a :class:`~.robot.chain.SerialChain` (the PRR of
:mod:`.robot.prr`, a URDF robot of :mod:`.robot.urdf`); the params files and
URDF files are read by :mod:`prr_dynamics_ros.params`
(:func:`prr_dynamics_ros.load_robot`, :func:`prr_dynamics_ros.load_urdf`).
"""

from __future__ import annotations

import numpy as np

from .dynamics.kernels import Dynamics, InverseDynamics
from .dynamics.kinematics import geometric_jacobian, joint_frames, tip_jacobian_kernel
from .robot.chain import SerialChain


class RobotModel:
    """A robot ready for inverse dynamics: its chain and the compiled RNEA."""

    def __init__(self, chain: SerialChain, tip_link: str | None = None) -> None:
        self.chain = chain
        self._dynamics = InverseDynamics(chain)
        self._tip_jacobian = None  # kinematics.tip_jacobian_kernel, traced at its first use
        #: Name of the last link (the frame of the tip wrench): the URDF's tip link,
        #: ``link<n>`` for the PRR (as in urdf/prr.urdf).
        self.tip_link = tip_link or f'link{chain.dof}'

    @property
    def joint_names(self) -> list[str]:
        """Joint names in the order of q, q̇, q̈ and every output."""
        return self.chain.joint_names

    @property
    def dof(self) -> int:
        """Return the number of joints."""
        return self.chain.dof

    def inverse_dynamics(self, q, qd, qdd, *, out=None) -> Dynamics:
        """
        τ = B(q)q̈ + C(q, q̇)q̇ + G(q) + friction, and each term (see :class:`Dynamics`).

        ``q``, ``qd``, ``qdd``: shape (n,) for one sample or (N, n) for a batch,
        in joint order (for the PRR [d1, θ2, θ3]: m, rad; m/s, rad/s; m/s², rad/s²).
        ``out``: a reused output buffer for batches (``InverseDynamics.__call__``).
        """
        return self._dynamics(q, qd, qdd, out=out)

    def dynamics_values(self, q, qd, qdd) -> list[float]:
        """Return one sample's τ, its terms and B(q) as one list (``InverseDynamics.values``)."""
        return self._dynamics.values(q, qd, qdd)

    def jacobian(self, q, frame: str = 'world', link: int | None = None,
                 point=(0.0, 0.0, 0.0)):
        """
        Geometric Jacobian (6, n) or (N, 6, n) of a point of link ``link`` (default the tip).

        ``q`` (n,) or (N, n); ``point`` [m] in the link's frame (default its
        origin).  Rows: linear [m/s] then angular velocity [rad/s] of the
        point per unit joint velocity, with axes of the base (``frame='world'``,
        Pinocchio's LOCAL_WORLD_ALIGNED) or of the link frame (``'local'``,
        Pinocchio's LOCAL).  :func:`.dynamics.kinematics.geometric_jacobian`.
        """
        if (frame == 'local' and link in (None, self.dof) and np.shape(q) == (self.dof,)
                and not np.any(point)):  # one sample at the tip: the traced kernel
            if self._tip_jacobian is None:
                self._tip_jacobian = tip_jacobian_kernel(self.chain)
            values = self._tip_jacobian(*np.asarray(q, dtype=float).tolist())
            return np.array(values).reshape(6, self.dof)
        jacobian = geometric_jacobian(self.chain, q, link, point)
        if frame == 'world':
            return jacobian
        if frame != 'local':
            raise ValueError(f"frame must be 'world' or 'local', got {frame!r}")
        rotation = joint_frames(self.chain, q)[0][:, self.dof if link is None else link]
        turn = np.swapaxes(rotation[0] if np.ndim(q) == 1 else rotation, -1, -2)
        return np.concatenate([turn @ jacobian[..., :3, :], turn @ jacobian[..., 3:, :]],
                              axis=-2)
