"""
Window-averaged equations of motion: the inertia term from B(q) and the change of q̇, no q̈.

Over a sample interval ∫B(q)q̈ dt ≈ B̄·Δq̇ (B̄ the mean of both ends), and
the other terms need only q and q̇, so that the equations of motion averaged
over a window need no estimated q̈: a smoothed q̈ is biased wherever the true
one has steps (Coulomb friction at every velocity reversal) or content above
the smoother's band (:mod:`.friction`).  Both identifications fit such
windows:

* :func:`split_windows`: consecutive windows of ``window`` s over the sample
  intervals, and which of them are complete (the friction fit's and the
  payload fit's rule);
* :func:`window_points`: where to evaluate a model that is linear in q̈
  (the regressor, the inverse dynamics) so that a weighted sum of its values
  is the window's integral, B̄·Δq̇ + the trapezoid rule of the rest, on a
  grid of ``step`` s within each window: with the weight ``c`` and the
  acceleration ``u`` of each point, Σ c·f(q, q̇, u) over a window is
  Σ ½(f(q_a, q̇_a, 0) + f(q_b, q̇_b, 0))·Δt + ½(B(q_a) + B(q_b))·Δq̇ over its
  grid intervals [a, b], for any f(q, q̇, q̈) = B(q)q̈ + h(q, q̇).  A coarser
  grid than the samples costs the model fewer evaluations (the model's terms
  are smooth; the trapezoid rule's error over 5 ms steps of 2 Hz motion is
  3·10⁻⁴ of the term); what is not smooth (sign(q̇) of Coulomb friction, the
  measured effort) is integrated sample by sample (:func:`window_means`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

#: A window is complete when its intervals cover at least this fraction of it.
COVERAGE = 0.9


@dataclass(frozen=True)
class Windows:
    """
    Consecutive windows over the sample intervals of a recording.

    ``index`` (N − 1,): the window of each interval (of the samples k and
    k + 1; the window its start falls in); ``starts`` (W,): the first
    interval of each window that holds one; ``duration`` (W,) [s]: the sum
    of their intervals; ``complete`` (W,): whether the window is at least
    :data:`COVERAGE` covered and holds no interval longer than ``window``
    (a gap); ``window`` [s] their length.
    """

    index: np.ndarray
    starts: np.ndarray
    duration: np.ndarray
    complete: np.ndarray
    window: float

    @property
    def count(self) -> int:
        """Return the number of windows that hold an interval."""
        return len(self.starts)

    def sums(self, values: np.ndarray) -> np.ndarray:
        """Return the sum (W, ...) over each window of per-interval ``values`` (N − 1, ...)."""
        return np.add.reduceat(values, self.starts, axis=0)


def split_windows(time: ArrayLike, window: float) -> Windows:
    """
    Split the intervals of ``time`` (N,) [s], increasing, into windows of ``window`` s.

    The windows start at the first sample.  Raises ValueError for
    ``window`` ≤ 0 or fewer than 2 samples.
    """
    t = np.asarray(time, dtype=float)
    if not window > 0:
        raise ValueError(f'window must be > 0, got {window:g}')
    if t.ndim != 1 or len(t) < 2:
        raise ValueError(f'need at least 2 samples, got {t.shape}')
    dt = np.diff(t)
    index = np.floor((t[:-1] - t[0]) / window).astype(np.int64)
    starts = np.flatnonzero(np.diff(index, prepend=-1))
    duration = np.add.reduceat(dt, starts)
    gap = np.add.reduceat((dt > window).astype(float), starts) > 0
    return Windows(index, starts, duration, (duration >= COVERAGE * window) & ~gap,
                   float(window))


def window_means(windows: Windows, time: ArrayLike, values: ArrayLike) -> np.ndarray:
    """
    Return the mean (W, ...) over each window of ``values`` (N, ...), by the trapezoid rule.

    Sample by sample: for what is not smooth (sign(q̇), a measured effort).
    """
    t = np.asarray(time, dtype=float)
    x = np.asarray(values, dtype=float)
    dt = np.diff(t).reshape((-1,) + (1,) * (x.ndim - 1))
    return windows.sums(0.5 * (x[1:] + x[:-1]) * dt) / windows.duration.reshape(
        (-1,) + (1,) * (x.ndim - 1))


@dataclass(frozen=True)
class WindowPoints:
    """
    Where to evaluate a model linear in q̈ for the window integrals (:func:`window_points`).

    ``sample`` (P,): the sample of each point; ``window`` (P,): its window
    (an index of :attr:`Windows.starts`); ``weight`` (P,) [s]; ``acceleration``
    (P, n): the u to evaluate it with.  A sample on the border of two windows
    is a point of each.
    """

    sample: np.ndarray
    window: np.ndarray
    weight: np.ndarray
    acceleration: np.ndarray

    def means(self, windows: Windows, values: np.ndarray) -> np.ndarray:
        """
        Return Σ weight·values / duration per window (W, ...), of one value (P, ...) per point.

        ``values`` of the model at (q[sample], q̇[sample], acceleration): the
        window's mean of B(q)q̈ + h(q, q̇).  Windows without points get 0.
        """
        weighted = values * self.weight.reshape((-1,) + (1,) * (values.ndim - 1))
        sums = np.zeros((windows.count,) + values.shape[1:])
        heads = np.flatnonzero(np.diff(self.window, prepend=-1))   # the points are in order
        if len(heads):
            sums[self.window[heads]] = np.add.reduceat(weighted, heads, axis=0)
        return sums / windows.duration.reshape((-1,) + (1,) * (values.ndim - 1))


def window_points(windows: Windows, time: ArrayLike, qd: ArrayLike, step: float = 0.0,
                  only: ArrayLike | None = None) -> WindowPoints:
    """
    Return the points and weights of each window's integral on a grid of ``step`` s.

    ``time`` (N,) [s] and ``qd`` (N, n) the samples ``windows`` was split
    from (:func:`split_windows`); ``step`` ≤ 0 takes every sample, else the
    first sample of each ``step`` s within a window (and the window's last
    sample).  Over a grid interval [a, b] the acceleration is
    u = (q̇_b − q̇_a)/(t_b − t_a) at both ends, each weighted ½(t_b − t_a);
    inside a window the two halves at a grid point are merged into one point.
    ``only`` (W,) bool: the windows to give points for (default: all).
    """
    t = np.asarray(time, dtype=float)
    qd = np.asarray(qd, dtype=float)
    index = windows.index
    count = len(t)
    if step > 0:   # the cell of each interval's start within its window
        cell = np.floor((t[:-1] - t[0] - index * windows.window) / step).astype(np.int64)
    else:
        cell = np.arange(count - 1)
    new = np.ones(count - 1, dtype=bool)
    new[1:] = (index[1:] != index[:-1]) | (cell[1:] != cell[:-1])
    first = np.flatnonzero(new)                       # the first interval of each grid interval
    last = np.append(first[1:], count - 1)            # the sample that ends it
    slot = np.searchsorted(windows.starts, first, side='right') - 1  # its window's position
    if only is not None:
        keep = np.asarray(only, dtype=bool)[slot]
        first, last, slot = first[keep], last[keep], slot[keep]
    span = t[last] - t[first]
    change = qd[last] - qd[first]
    # each grid interval gives its two ends; a sample shared by two intervals of one window
    # becomes one point
    sample = np.column_stack([first, last]).ravel()
    window = np.repeat(slot, 2)
    half = np.repeat(0.5 * span, 2)
    impulse = np.repeat(0.5 * change, 2, axis=0)
    fresh = np.ones(len(sample), dtype=bool)
    fresh[1:] = (sample[1:] != sample[:-1]) | (window[1:] != window[:-1])
    heads = np.flatnonzero(fresh)
    weight = np.add.reduceat(half, heads) if len(heads) else half
    acceleration = (np.add.reduceat(impulse, heads, axis=0) / weight[:, None] if len(heads)
                    else impulse)
    return WindowPoints(sample[heads], window[heads], weight, acceleration)
