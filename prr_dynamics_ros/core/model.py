"""
A robot ready for dynamics: :class:`RobotModel`, its chain, its parameters and its kernels.

Built from a :class:`~.robot.chain.SerialChain` (the PRR of
:mod:`.robot.prr`, a URDF robot of :mod:`.robot.urdf`); the params files and
URDF files are read by :mod:`prr_dynamics_ros.params`
(:func:`prr_dynamics_ros.load_robot`, :func:`prr_dynamics_ros.load_urdf`).

The chain's structure (joint types, axes, fixed transforms) selects the
kernels, traced and compiled once per structure
(:mod:`.dynamics.kernels`); the parameters (the inertial parameters π,
gravity, friction) are their run-time inputs.  A model with other
parameters (:meth:`RobotModel.with_parameters`, a payload) shares the
kernels: nothing is traced or compiled for it.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .dynamics.kernels import (Dynamics, Evaluation, InverseDynamics, StructureKernels,
                               structure_kernels)
from .dynamics.kinematics import geometric_jacobian, joint_frames
from .dynamics.regressor import friction_regressor
from .errors import ConfigError
from .robot import inertial
from .robot.chain import SerialChain


class RobotModel:
    """
    A robot for inverse dynamics: its chain, its parameters and the kernels of its structure.

    ``compiled``: ``None`` (default) runs compiled kernels when a C compiler
    is installed, ``True`` requires them, ``False`` runs numpy kernels.  The
    kernels are loaded (or compiled) when first used, so that making a model
    is cheap (:func:`.dynamics.kernels.kernels_ready` says whether its first
    use would compile).
    """

    def __init__(self, chain: SerialChain, tip_link: str | None = None,
                 compiled: bool | None = None) -> None:
        self.chain = chain
        self._compiled = compiled
        self._inverse_dynamics: InverseDynamics | None = None
        self._evaluations: dict[str, Evaluation] = {}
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

    @property
    def _dynamics(self) -> InverseDynamics:
        """Return the ``dynamics`` kernel with this robot's parameters, made at first use."""
        dynamics = self._inverse_dynamics
        if dynamics is None:
            dynamics = self._inverse_dynamics = InverseDynamics(self.chain, self._compiled)
        return dynamics

    @property
    def compiled(self) -> bool:
        """Whether the kernels run as machine code (else as Python/numpy)."""
        return self._dynamics.compiled

    def load_kernels(self) -> bool:
        """Load (or compile) the dynamics kernels now; return :attr:`compiled`."""
        return self._dynamics.compiled

    @property
    def kernels(self) -> StructureKernels:
        """Return the kernels of this robot's structure (shared by all its models)."""
        return structure_kernels(self.chain, self._compiled)

    @property
    def inertial_parameters(self) -> np.ndarray:
        """
        π (10·n,): per joint, the 10 inertial parameters of the body it moves.

        In that body's frame (the URDF child link frame, fixed children and a
        payload merged), Pinocchio's order ``[m, m·cx, m·cy, m·cz, Ixx, Ixy,
        Iyy, Ixz, Iyz, Izz]`` with the inertia about the frame origin
        (``pinocchio.Inertia.toDynamicParameters``); kg, kg·m, kg·m².
        """
        return inertial.chain_parameters(self.chain)

    @property
    def friction_parameters(self) -> np.ndarray:
        """
        Return the friction coefficients (3·n,): all viscous, all Coulomb, all offsets.

        friction_i = viscous_i·q̇_i + Coulomb_i·sign(q̇_i) + offset_i (N·s/m or
        N·m·s/rad; N or N·m), the columns of :meth:`friction_regressor`.
        """
        joints = self.chain.joints
        return np.array([*(j.damping for j in joints), *(j.friction for j in joints),
                         *(j.offset for j in joints)])

    @property
    def gravity(self) -> np.ndarray:
        """Gravity g_0 in the base frame (3,), m/s²."""
        return np.array(self.chain.gravity)

    def with_parameters(self, inertial_parameters: ArrayLike | None = None,
                        friction: ArrayLike | None = None,
                        gravity: ArrayLike | None = None) -> 'RobotModel':
        """
        Return this robot with other parameters; the same kernels (nothing compiled).

        ``inertial_parameters``: π (10·n, as :attr:`inertial_parameters`),
        physically consistent (:mod:`.robot.inertial`); ``friction`` (3·n, as
        :attr:`friction_parameters`: viscous and Coulomb ≥ 0, offsets of
        either sign); ``gravity`` (3,) m/s².  ``None`` keeps a value.
        Raises :class:`ConfigError` naming what is wrong.
        """
        chain = self.chain
        if inertial_parameters is not None:
            chain = inertial.with_parameters(chain, inertial_parameters)
        if friction is not None:
            values = np.array(friction, dtype=float)
            n = self.dof
            if values.shape != (3 * n,) or not np.all(np.isfinite(values)):
                raise ConfigError(f'friction must be {3 * n} finite values (viscous, Coulomb, '
                                  f'offset per joint), got shape {values.shape}')
            if np.any(values[:2 * n] < 0):
                raise ConfigError(f'viscous and Coulomb friction must be >= 0, got '
                                  f'{values[:2 * n].tolist()}')
            chain = replace(chain, joints=tuple(
                replace(joint, damping=float(values[i]), friction=float(values[n + i]),
                        offset=float(values[2 * n + i]))
                for i, joint in enumerate(chain.joints)))
        if gravity is not None:
            vector = np.array(gravity, dtype=float)
            if vector.shape != (3,) or not np.all(np.isfinite(vector)):
                raise ConfigError(f'gravity must be 3 finite values (m/s²), got {gravity!r}')
            chain = replace(chain, gravity=vector)
        return RobotModel(chain, self.tip_link, self._compiled)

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
        dynamics = self._inverse_dynamics
        if dynamics is None:
            dynamics = self._dynamics
        return dynamics.values(q, qd, qdd)

    def _evaluation(self, name: str) -> Evaluation:
        found = self._evaluations.get(name)
        if found is None:
            parameters = {'regressor': self.chain.gravity,
                          'coriolis': self.inertial_parameters,
                          'tip_jacobian': ()}[name]
            found = Evaluation(self.kernels.kernel(name), parameters)
            self._evaluations[name] = found
        return found

    def _motion(self, name: str, *arrays: ArrayLike) -> tuple[list[np.ndarray], bool]:
        """Check (n,) or (N, n) inputs of equal shapes; return them as (N, n) and if one sample."""
        values = [np.asarray(a, dtype=float) for a in arrays]
        n = self.dof
        shape = values[0].shape
        if (any(v.shape != shape for v in values) or len(shape) not in (1, 2)
                or shape[-1] != n):
            raise ValueError(f'{name}: the inputs must all have shape ({n},) or (N, {n}); got '
                             f'{", ".join(str(v.shape) for v in values)}')
        return [v.reshape(-1, n) for v in values], len(shape) == 1

    def regressor(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> np.ndarray:
        """
        Y(q, q̇, q̈): (n, 10·n) or (N, n, 10·n) with τ − friction = Y·π.

        π as :attr:`inertial_parameters`; gravity included (Pinocchio's
        ``computeJointTorqueRegressor``).  Inputs as :meth:`inverse_dynamics`.
        """
        inputs, single = self._motion('regressor', q, qd, qdd)
        n = self.dof
        values = self._evaluation('regressor').batch(inputs)
        y = np.ascontiguousarray(values).reshape(-1, n, inertial.PER_BODY * n)
        return y[0] if single else y

    def friction_regressor(self, qd: ArrayLike) -> np.ndarray:
        """Y_f: (n, 3n) or (N, n, 3n) with friction = Y_f·:attr:`friction_parameters`."""
        (qd,), single = self._motion('friction_regressor', qd)
        y = friction_regressor(qd)
        return y[0] if single else y

    def coriolis_matrix(self, q: ArrayLike, qd: ArrayLike) -> np.ndarray:
        """
        C(q, q̇): (n, n) or (N, n, n), of the Christoffel symbols.

        C·q̇ is the Coriolis and centrifugal term and Ḃ − 2C is skew-symmetric
        (Pinocchio's ``computeCoriolisMatrix``); N·s/m or N·m·s/rad.
        """
        inputs, single = self._motion('coriolis_matrix', q, qd)
        n = self.dof
        c = np.ascontiguousarray(self._evaluation('coriolis').batch(inputs)).reshape(-1, n, n)
        return c[0] if single else c

    def coriolis_values(self, q: Sequence[float], qd: Sequence[float]) -> list[float]:
        """Return one sample's C(q, q̇) row-major as floats (n·n; :meth:`coriolis_matrix`)."""
        return self._evaluation('coriolis').values([*q, *qd])

    def tip_jacobian_values(self, q: Sequence[float]) -> list[float]:
        """Return one sample's tip Jacobian in the tip link's frame, row-major floats (6·n)."""
        return self._evaluation('tip_jacobian').values(q)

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
        if frame == 'local' and link in (None, self.dof) and not np.any(point):
            (q,), single = self._motion('jacobian', q)   # at the tip: the traced kernel
            if single:
                return np.array(self.tip_jacobian_values(q[0].tolist())).reshape(6, self.dof)
            values = self._evaluation('tip_jacobian').batch([q])
            return np.ascontiguousarray(values).reshape(-1, 6, self.dof)
        jacobian = geometric_jacobian(self.chain, q, link, point)
        if frame == 'world':
            return jacobian
        if frame != 'local':
            raise ValueError(f"frame must be 'world' or 'local', got {frame!r}")
        rotation = joint_frames(self.chain, q)[0][:, self.dof if link is None else link]
        turn = np.swapaxes(rotation[0] if np.ndim(q) == 1 else rotation, -1, -2)
        return np.concatenate([turn @ jacobian[..., :3, :], turn @ jacobian[..., 3:, :]],
                              axis=-2)
