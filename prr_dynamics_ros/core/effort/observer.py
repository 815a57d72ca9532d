"""
The generalized-momentum observer of De Luca and Mattone (ICRA 2005), batch and live.

With p = B(q)q̇ and ṗ = τ_measured + τ_ext + Cᵀ(q, q̇)q̇ − G(q) − friction, its
residual r(t) = K_O [p(t) − p(0) − ∫₀ᵗ (τ_measured + Cᵀq̇ − G − friction + r) ds]
follows τ_ext through a first-order lag of time constant 1/K_O, without q̈
(:mod:`.external` states the conventions and the discretisation).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .lag import BLOCK_TIME_CONSTANTS

#: Default observer gain K_O [1/s]: a 10 ms time constant.
OBSERVER_GAIN = 100.0


def momentum_observer(t: ArrayLike, mass_matrix: ArrayLike, qd: ArrayLike,
                      tau_measured: ArrayLike, coriolis: ArrayLike, gravity: ArrayLike,
                      friction: ArrayLike, gain: float = OBSERVER_GAIN,
                      initial: ArrayLike | None = None) -> np.ndarray:
    """
    τ_ext by the momentum observer over one stretch of samples (no gaps), vectorised.

    ``t`` (N,) strictly increasing [s]; ``mass_matrix`` (N, n, n); ``qd``,
    ``tau_measured`` (total joint torque), ``coriolis`` (C·q̇), ``gravity``
    and ``friction`` (N, n).  Returns r (N, n): ``initial`` (n,) at the first
    sample (default zero), so that a stream continues across chunks when
    each chunk starts with the previous one's last sample and its r.

    Over an interval, Δp − ΔB·q̄̇ = B̄·Δq̇ (bars: means of both ends), so the
    observer's drive is g_k = B̄ Δq̇/dt + mean(C q̇ + G + friction − τ_measured):
    the direct residual of the interval, which the recursion then low-passes.
    """
    t = np.asarray(t, dtype=float)
    mass = np.asarray(mass_matrix, dtype=float)
    qd = np.asarray(qd, dtype=float)
    count = len(t)
    residual = (np.asarray(coriolis, dtype=float) + np.asarray(gravity, dtype=float)
                + np.asarray(friction, dtype=float) - np.asarray(tau_measured, dtype=float))
    e = np.zeros_like(qd)
    if initial is not None and count:
        e[0] = np.asarray(initial, dtype=float) / gain
    if count < 2:
        return gain * e
    dt = np.diff(t)
    g = (np.einsum('kij,kj->ki', 0.5 * (mass[1:] + mass[:-1]), np.diff(qd, axis=0))
         / dt[:, None] + 0.5 * (residual[1:] + residual[:-1]))
    decay = np.exp(-gain * dt)
    drive = ((1.0 - decay) / gain)[:, None] * g
    # e_k = Σ_j exp(−K (t_k − t_j)) drive_j, in blocks short enough for exp(K Δt) to stay finite
    elapsed = np.concatenate([[0.0], np.cumsum(dt)])
    start, carried = 1, e[0]
    while start < count:
        stop = int(np.searchsorted(elapsed, elapsed[start - 1] + BLOCK_TIME_CONSTANTS / gain,
                                   side='right'))
        stop = min(count, max(stop, start + 1))
        grow = np.exp(gain * (elapsed[start:stop] - elapsed[start - 1]))[:, None]
        e[start:stop] = (carried + np.cumsum(grow * drive[start - 1:stop - 1], axis=0)) / grow
        carried = e[stop - 1]
        start = stop
    return gain * e


class MomentumObserver:
    """
    The momentum observer, one sample at a time (the live node's form).

    Python floats throughout; the same recursion as :func:`momentum_observer`.
    :meth:`update` returns τ_ext, zero at the first sample after a
    :meth:`reset`.
    """

    def __init__(self, dof: int, gain: float = OBSERVER_GAIN) -> None:
        if not (gain > 0.0 and math.isfinite(gain)):
            raise ValueError(f'observer gain must be finite and > 0, got {gain!r}')
        self.dof = dof
        self.gain = gain
        self.reset()

    def reset(self) -> None:
        """Forget the history: the residual restarts from zero."""
        self._t: float | None = None
        self._mass: Sequence[float] = ()
        self._qd: Sequence[float] = ()
        self._residual: list[float] = []
        self._e = [0.0] * self.dof

    def update(self, t: float, mass_matrix: Sequence[float], qd: Sequence[float],
               tau_measured: Sequence[float], coriolis: Sequence[float],
               gravity: Sequence[float], friction: Sequence[float]) -> list[float]:
        """
        Add one sample; return τ_ext (n floats, N or N·m).

        ``t`` [s], increasing; ``mass_matrix`` n·n floats row-major; the
        others n floats in joint order, ``tau_measured`` the total torque.
        """
        n = self.dof
        residual = [c + g + f - m
                    for c, g, f, m in zip(coriolis, gravity, friction, tau_measured)]
        if self._t is not None:
            dt = t - self._t
            step = [a - b for a, b in zip(qd, self._qd)]
            old = self._mass
            decay = math.exp(-self.gain * dt)
            scale = (1.0 - decay) / self.gain
            e = self._e
            for i in range(n):
                row = i * n
                inertial = sum(0.5 * (mass_matrix[row + j] + old[row + j]) * step[j]
                               for j in range(n))
                drive = inertial / dt + 0.5 * (residual[i] + self._residual[i])
                e[i] = decay * e[i] + scale * drive
        self._t, self._mass, self._qd, self._residual = t, mass_matrix, qd, residual
        return [self.gain * e for e in self._e]
