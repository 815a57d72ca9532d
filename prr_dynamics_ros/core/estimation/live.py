"""
The live estimators of q̇ and q̈: one sample at a time, on Python floats.

* :class:`FloatKalman` (recommended): a steady-state Kalman filter per joint
  with a constant-jerk model, on the measured positions and velocities
  (positions only when a sample has none), on the actual stamps.  It smooths
  encoder noise with a small lag (doc/estimation.md).
* :class:`FloatBackwardDifference`: the three-point backward difference over
  the stamps (O(dt²) on non-uniform times).

:class:`LowPass` filters either's q̈.  On 3-7 joints Python floats are
several times faster than numpy for one sample.
"""

from __future__ import annotations

import importlib
import math
from typing import Sequence

import numpy as np

from ..codegen import compiled
from .settings import STAMP_JITTER

#: A step between stamps longer than this many nominal periods re-seeds the Kalman state
#: (measured q, q̇; q̈ held; no jerk) instead of predicting over it: its steady-state gains
#: hold for steps near the period, and extrapolating the constant-jerk state over a hole
#: of lost messages (tens of ms, shorter than ``max_gap``) gave torques 10-1000 times the
#: peak, and the running period then left the gains wrong.
LONG_STEP = 10.0
#: Joint speed [rad/s or m/s] at which the stamp jitter is counted as position noise.
TYPICAL_SPEED = 1.0


class FloatBackwardDifference:
    """
    Causal derivative of a vector signal held in Python floats.

    The three-point backward difference over the last three samples, on
    integer nanosecond stamps, with an optional first-order low-pass filter
    (``cutoff`` in Hz, 0 = off).  :meth:`update` returns ``None`` until three
    samples are in.  Gaps are the caller's business (:meth:`reset`).
    """

    def __init__(self, cutoff: float = 0.0) -> None:
        if not (cutoff >= 0.0 and math.isfinite(cutoff)):
            raise ValueError(f'cutoff must be finite and >= 0, got {cutoff!r}')
        self.time_constant = 1.0 / (2.0 * math.pi * cutoff) if cutoff > 0.0 else 0.0
        self.reset()

    def reset(self) -> None:
        """Forget every sample: the next derivative needs three new ones."""
        self._t1 = self._t2 = 0
        self._x1: list[float] | None = None
        self._x2: list[float] | None = None
        self._filtered: list[float] | None = None

    def update(self, stamp_ns: int, x: list[float]) -> list[float] | None:
        """Add sample ``x`` at ``stamp_ns`` (increasing); return dx/dt [1/s] or ``None``."""
        x1, x2 = self._x1, self._x2
        t1, t2 = self._t1, self._t2
        self._x2, self._t2 = x1, t1
        self._x1, self._t1 = x, stamp_ns
        if x2 is None:
            return None
        h1 = (stamp_ns - t1) * 1e-9
        h2 = (t1 - t2) * 1e-9
        c0 = (2.0 * h1 + h2) / (h1 * (h1 + h2))
        c1 = (h1 + h2) / (h1 * h2)
        c2 = h1 / (h2 * (h1 + h2))
        derivative = [c0 * a - c1 * b + c2 * c for a, b, c in zip(x, x1, x2)]
        if self.time_constant > 0.0:
            filtered = self._filtered
            if filtered is not None:
                alpha = h1 / (h1 + self.time_constant)
                derivative = [f + alpha * (d - f) for f, d in zip(filtered, derivative)]
            self._filtered = derivative
        return derivative


def kalman_gain(period: float, position_noise: float, velocity_noise: float | None,
                snap_noise: float) -> list[list[float]]:
    """
    Steady-state Kalman gain of the constant-jerk model of one joint.

    State [q, q̇, q̈, q⃛], driven by white snap of spectral density
    ``snap_noise``, sampled every ``period`` s; measurements q (σ
    ``position_noise``) and, unless ``velocity_noise`` is ``None``, q̇ (σ
    ``velocity_noise``).  Returns the 4 rows of the gain (one column per
    measurement), from the discrete algebraic Riccati equation.
    """
    from scipy.linalg import solve_discrete_are

    h = period
    transition = np.array([[1.0, h, h * h / 2, h ** 3 / 6], [0.0, 1.0, h, h * h / 2],
                           [0.0, 0.0, 1.0, h], [0.0, 0.0, 0.0, 1.0]])
    order = np.arange(3, -1, -1)  # powers of h reaching each state from the snap
    total = order[:, None] + order[None, :] + 1
    process = snap_noise * h ** total / (total * np.array(
        [[math.factorial(a) * math.factorial(b) for b in order] for a in order]))
    measured = 1 if velocity_noise is None else 2
    observe = np.eye(4)[:measured]
    noise = np.diag([position_noise ** 2, (velocity_noise or 0.0) ** 2][:measured])
    prior = solve_discrete_are(transition.T, observe.T, process, noise)
    gain = prior @ observe.T @ np.linalg.inv(observe @ prior @ observe.T + noise)
    return gain.tolist()


class FloatKalman:
    """
    Causal q̇, q̈ of all joints: one steady-state Kalman filter per joint.

    The model is constant jerk (state q, q̇, q̈, q⃛; white snap of density
    ``snap_noise`` per joint), predicted over the actual stamp steps and
    corrected with the measured q and q̇ (σ = ``velocity_noise``), or q
    alone.  The position noise is the quantisation, ``position_resolution``
    /√12 per joint, plus what a stamp error of σ ``stamp_jitter`` s makes of
    a joint moving at :data:`TYPICAL_SPEED`: without that term a fine
    encoder (1 µm) would be trusted far beyond what its stamps allow.  The gains are the
    steady-state ones for the nominal period, taken from the first steps and
    derived again when the mean period drifts by more than 25 %; a step of
    more than :data:`LONG_STEP` periods (lost messages) re-seeds the state
    from that sample instead (no warm-up, no output lost).  It starts
    from the finite-difference estimate (:class:`FloatBackwardDifference`),
    so the warm-up is that of ``finite_difference``.  Python floats, one
    sample at a time; the step over all joints runs compiled
    (:func:`.compiled.kalman_step`, the same results to the bit) where the
    dynamics kernels are.
    """

    DRIFT = 0.25

    def __init__(self, position_resolution: Sequence[float], velocity_noise: Sequence[float],
                 snap_noise: Sequence[float], stamp_jitter: float = STAMP_JITTER) -> None:
        if not (stamp_jitter >= 0.0 and math.isfinite(stamp_jitter)):
            raise ValueError(f'stamp_jitter must be finite and >= 0 s, got {stamp_jitter!r}')
        self.position_noise = [math.hypot(r / math.sqrt(12.0), stamp_jitter * TYPICAL_SPEED)
                               for r in position_resolution]
        self.velocity_noise = list(velocity_noise)
        self.snap_noise = list(snap_noise)
        self._velocity = FloatBackwardDifference()
        self._acceleration = FloatBackwardDifference()
        self._gains: dict[bool, list[tuple[float, ...]]] = {}
        self._step = compiled.kalman_step(len(self.position_noise))
        # The gains are solved with scipy (kalman_gain) at the first samples: imported here,
        # at the node's start, its 0.16 s stays out of the first message's callback.
        importlib.import_module('scipy.linalg')
        self.period = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next estimate needs a new warm-up."""
        self._velocity.reset()
        self._acceleration.reset()
        self._state: list[list[float]] | None = None
        self._steps: list[int] = []
        self._mean = 0.0
        self._last = 0

    def _gain(self, measured: bool) -> list[tuple[float, ...]]:
        if measured not in self._gains:
            gains = []
            for i, position in enumerate(self.position_noise):
                k = kalman_gain(self.period, position,
                                self.velocity_noise[i] if measured else None,
                                self.snap_noise[i])
                gains.append(tuple(v for row in k for v in (row + [0.0])[:2]))
            self._gains[measured] = gains
            if self._step is not None:
                self._step.gains[measured][...] = gains
        return self._gains[measured]

    def update(self, stamp_ns: int, q: list[float], qd: list[float] | None
               ) -> tuple[list[float], list[float]] | None:
        """Add a sample (stamps increasing); return (q̇, q̈) at ``stamp_ns`` or ``None``."""
        state = self._state
        if state is None:
            if self._last:
                self._steps.append(stamp_ns - self._last)
            self._last = stamp_ns
            velocity = qd if qd is not None else self._velocity.update(stamp_ns, q)
            if velocity is None:
                return None
            acceleration = self._acceleration.update(stamp_ns, velocity)
            if acceleration is None:
                return None
            period = sum(self._steps) / len(self._steps) * 1e-9
            if not (self.period and abs(period / self.period - 1.0) <= self.DRIFT):
                self.period, self._gains = period, {}
            self._mean = period
            self._state = [[a, b, c, 0.0] for a, b, c in zip(q, velocity, acceleration)]
            if self._step is not None:  # the compiled step's state: rows of its array
                self._step.state[...] = self._state
                self._state = self._step.state
            return list(velocity), list(acceleration)
        h = (stamp_ns - self._last) * 1e-9
        self._last = stamp_ns
        if h > LONG_STEP * self.period:
            # re-seed at this sample: q (and q̇) as measured, q̈ held, no jerk; no warm-up
            for i, x in enumerate(state):
                x[0], x[1], x[3] = q[i], qd[i] if qd is not None else x[1] + h * x[2], 0.0
            return [float(x[1]) for x in state], [float(x[2]) for x in state]
        self._mean += 0.01 * (h - self._mean)
        if abs(self._mean / self.period - 1.0) > self.DRIFT:
            self.period, self._gains = self._mean, {}
        gains = self._gain(qd is not None)
        if self._step is not None:
            n = len(q)
            out = self._step([*q, *qd] if qd is not None else q, h, qd is not None)
            return out[:n], out[n:]
        h2 = 0.5 * h * h
        h3 = h * h2 / 3.0
        velocity, acceleration = [], []
        if qd is None:
            for x, k, z in zip(state, gains, q):
                p, v, a, j = x
                p += h * v + h2 * a + h3 * j
                v += h * a + h2 * j
                a += h * j
                e = z - p
                x[0], x[1], x[2], x[3] = p + k[0] * e, v + k[2] * e, a + k[4] * e, j + k[6] * e
                velocity.append(x[1])
                acceleration.append(x[2])
        else:
            for x, k, z, w in zip(state, gains, q, qd):
                p, v, a, j = x
                p += h * v + h2 * a + h3 * j
                v += h * a + h2 * j
                a += h * j
                e = z - p
                f = w - v
                v += k[2] * e + k[3] * f
                a += k[4] * e + k[5] * f
                x[0], x[1], x[2], x[3] = p + k[0] * e + k[1] * f, v, a, j + k[6] * e + k[7] * f
                velocity.append(v)
                acceleration.append(a)
        return velocity, acceleration


class LowPass:
    """First-order low-pass filter (``cutoff`` Hz) of a vector signal on ns stamps."""

    def __init__(self, cutoff: float) -> None:
        self.time_constant = 1.0 / (2.0 * math.pi * cutoff)
        self.reset()

    def reset(self) -> None:
        """Forget the filtered value."""
        self._value: list[float] | None = None
        self._last = 0

    def update(self, stamp_ns: int, x: list[float]) -> list[float]:
        """Return the filtered value at ``stamp_ns`` after sample ``x``."""
        value = self._value
        if value is not None:
            h = (stamp_ns - self._last) * 1e-9
            alpha = h / (h + self.time_constant)
            x = [f + alpha * (d - f) for f, d in zip(value, x)]
        self._value, self._last = x, stamp_ns
        return x
