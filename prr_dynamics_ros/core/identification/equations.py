"""
The equations of a recording, linear in the robot's parameters, averaged over windows.

τ_measured = Y(q, q̇, q̈)·π + Y_f(q̇)·φ per sample (:meth:`RobotModel.regressor`,
π the 10 inertial parameters per body, φ the friction: viscous, Coulomb
and offset per joint).  A smoothed q̈ cannot follow the steps that Coulomb
friction puts into the true q̈ at every reversal, and the samples near one
would bias a per-sample fit (:mod:`.friction`).  So, as
:func:`.friction.fit_friction_windows` does for the friction alone, each
equation is the mean over a window of ``window`` s, integrated over its
sample intervals with the trapezoid rule and no q̈:

    ∫ Y(q, q̇, q̈) dt over [t_k, t_k+1] ≈ ½·dt·(Y(q_k, q̇_k, a_k) + Y(q_k+1, q̇_k+1, a_k))

a_k = (q̇_k+1 − q̇_k)/dt the interval's mean acceleration: the inertia part
of Y is linear in q̈, so this is ½(B(q_k) + B(q_k+1))·Δq̇ (the momentum
change) plus the trapezoid rule of the Coriolis and gravity parts; only q
and q̇ (from the offline estimator) enter.  Irregular stamps are
integrated as they come; a window less than 90 % covered, or holding an
interval longer than itself (a gap), is left out (:func:`.windows.split_windows`),
and so is a joint's equation in a window where one of its samples is slower than
``min_speed`` (near a reversal sign(q̇) is uncertain and stiction rules).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .windows import split_windows

#: Default window of the equations [s].
WINDOW = 0.05
#: A joint's equation is left out of a window holding a sample slower than this [rad/s, m/s].
MIN_SPEED = 0.1
#: Intervals evaluated at once (bounds the memory of the regressor: ~16 MB for 7 joints).
CHUNK = 4096


@dataclass(frozen=True)
class Equations:
    """
    Window means of a recording: ``inertial``·π + ``friction``·φ = ``measured``.

    ``inertial`` (W, n, 10·n) the window means of Y; ``friction`` (W, n, 3·n)
    those of Y_f (columns: n viscous, n Coulomb, n offsets); ``measured``
    (W, n) those of τ_measured [N, N·m]; ``usable`` (W, n) which equations
    count; ``start`` (W,) each window's start [s from the recording's first
    sample] and ``duration`` (W,) its covered time [s]; ``samples`` the
    samples read.
    """

    inertial: np.ndarray
    friction: np.ndarray
    measured: np.ndarray
    usable: np.ndarray
    start: np.ndarray
    duration: np.ndarray
    samples: int

    @property
    def dof(self) -> int:
        """Return the number of joints."""
        return self.measured.shape[1]

    def rows(self, joints: bool = False) -> tuple[np.ndarray, ...]:
        """
        Return the usable equations stacked: A (M, 13·n) = [Y, Y_f] rows and b (M,).

        With ``joints``, also the joint (M,) of each row.
        """
        n = self.dof
        a = np.concatenate([self.inertial, self.friction], axis=2)[self.usable]
        b = self.measured[self.usable]
        if joints:
            return a, b, np.broadcast_to(np.arange(n), self.usable.shape)[self.usable]
        return a, b

    def select(self, keep: ArrayLike) -> 'Equations':
        """Return the windows ``keep`` (a boolean mask or indices over W) only."""
        keep = np.asarray(keep)
        return Equations(self.inertial[keep], self.friction[keep], self.measured[keep],
                         self.usable[keep], self.start[keep], self.duration[keep],
                         self.samples)


def stack(parts: Sequence[Equations]) -> Equations:
    """Return the equations of several recordings as one set (windows concatenated)."""
    if not parts:
        raise ValueError('no equations to stack')
    return Equations(*(np.concatenate([getattr(p, name) for p in parts])
                       for name in ('inertial', 'friction', 'measured', 'usable', 'start',
                                    'duration')),
                     sum(p.samples for p in parts))


def window_equations(model: Any, time: ArrayLike, q: ArrayLike, qd: ArrayLike,
                     measured: ArrayLike, window: float = WINDOW,
                     min_speed: float = MIN_SPEED) -> Equations:
    """
    Build the window equations of one recording of ``model`` (a RobotModel).

    ``time`` (N,) increasing [s]; ``q``, ``qd`` (N, n) positions and
    velocities (estimated or measured); ``measured`` (N, n) the total joint
    torques [N, N·m].  Windows of ``window`` s from the first sample (module
    docstring).  Raises ValueError for bad shapes, ``window`` ≤ 0 or fewer
    than 2 samples.
    """
    t = np.asarray(time, dtype=float)
    q, qd, tau = (np.asarray(x, dtype=float) for x in (q, qd, measured))
    n = model.dof
    if (q.ndim != 2 or q.shape[1] != n or qd.shape != q.shape or tau.shape != q.shape
            or t.shape != q.shape[:1]):
        raise ValueError(f'need time (N,) and q, qd, measured (N, {n}); got {t.shape}, '
                         f'{q.shape}, {qd.shape}, {tau.shape}')
    if not window > 0:
        raise ValueError(f'window must be > 0, got {window:g}')
    count = len(t)
    if count < 2:
        raise ValueError(f'need at least 2 samples, got {count}')
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ValueError('time must increase')
    windows = split_windows(t, window)
    starts = windows.starts      # first interval of each window
    ends = np.append(starts[1:], count - 1)
    accel = np.diff(qd, axis=0) / dt[:, None]
    inertial = np.empty((len(starts), n, 10 * n))
    group = max(1, CHUNK // max(1, int(np.median(ends - starts))))
    for first in range(0, len(starts), group):
        last = min(first + group, len(starts))
        lo, hi = starts[first], ends[last - 1]
        y = model.regressor(q[lo:hi], qd[lo:hi], accel[lo:hi])
        y += model.regressor(q[lo + 1:hi + 1], qd[lo + 1:hi + 1], accel[lo:hi])
        y *= 0.5 * dt[lo:hi, None, None]
        inertial[first:last] = np.add.reduceat(y, starts[first:last] - lo, axis=0)
    sign = np.sign(qd)
    half = 0.5 * dt[:, None]
    per_interval = [half * (qd[1:] + qd[:-1]), half * (sign[1:] + sign[:-1]),
                    np.broadcast_to(dt[:, None], (count - 1, n)),
                    half * (tau[1:] + tau[:-1])]
    viscous, coulomb, constant, torque = (np.add.reduceat(x, starts, axis=0)
                                          for x in per_interval)
    duration = windows.duration
    friction = np.zeros((len(starts), n, 3 * n))
    joint = np.arange(n)
    for column, values in enumerate((viscous, coulomb, constant)):
        friction[:, joint, column * n + joint] = values
    slow = np.abs(qd) < min_speed
    slow = (slow[1:] | slow[:-1]).astype(np.int64)
    lazy = np.add.reduceat(slow, starts, axis=0) > 0
    whole = windows.complete
    scale = 1.0 / duration
    return Equations(inertial * scale[:, None, None], friction * scale[:, None, None],
                     torque * scale[:, None], whole[:, None] & ~lazy, t[starts] - t[0],
                     duration, count)
