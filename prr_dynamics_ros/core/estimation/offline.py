"""
Derivative estimators for sampled joint signals (velocities, accelerations).

Exact finite differences, second order, O(dt²), on non-uniform sample times:

* :func:`central_difference` uses the whole recording (offline): three-point
  central differences inside, three-point one-sided ones at the ends.
* :class:`BackwardDifference` is causal (live): the three-point backward
  difference over the last three samples, optionally low-pass filtered.

On real encoder data these amplify the noise (q̈ is a second derivative of
quantised positions), so the offline default is a smoothing one:

* :class:`ChunkedDerivatives` streams a recording in chunks (bounded memory,
  the same result as one pass, :func:`estimate_derivatives` in one call) with
  a choice of method: ``local_polynomial`` (default; zero-phase local
  polynomial fits, Savitzky-Golay type, of positions and velocities together)
  or ``finite_difference`` (:func:`central_difference`, as ``process_bag``
  always did).  The recording is split at gaps longer than ``max_gap``, and
  each segment is estimated on its own.

doc/estimation.md describes the methods, their noise and lag, and the
accuracy measured against MuJoCo.  The live estimators are in
:mod:`.live`.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .settings import MAX_GAP, OFFLINE_METHODS, per_joint, REVOLUTE_RESOLUTION, VELOCITY_NOISE

#: Default half width of the local polynomial window [s] and its degree.
HALF_WINDOW = 0.08
DEGREE = 5


def central_difference(t: ArrayLike, x: ArrayLike) -> np.ndarray:
    """
    dx/dt at every sample of ``x`` (shape (N,) or (N, n)) over times ``t`` (N,).

    ``t`` must be strictly increasing with N ≥ 3.  Error O(dt²) everywhere.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.shape[:1] != t.shape:
        raise ValueError(f'x must have one row per time, got t {t.shape} and x {x.shape}')
    if t.size < 3:
        raise ValueError(f'need at least 3 samples to differentiate, got {t.size}')
    h = np.diff(t)
    if not np.all(h > 0):
        raise ValueError('sample times must be strictly increasing')
    shape = (-1,) + (1,) * (x.ndim - 1)
    h1, h2 = h[:-1].reshape(shape), h[1:].reshape(shape)
    out = np.empty_like(x)
    out[1:-1] = (-h2 / (h1 * (h1 + h2)) * x[:-2] + (h2 - h1) / (h1 * h2) * x[1:-1]
                 + h1 / (h2 * (h1 + h2)) * x[2:])
    a, b = h[0], h[1]
    out[0] = (-(2 * a + b) / (a * (a + b)) * x[0] + (a + b) / (a * b) * x[1]
              - a / (b * (a + b)) * x[2])
    a, b = h[-1], h[-2]
    out[-1] = ((2 * a + b) / (a * (a + b)) * x[-1] - (a + b) / (a * b) * x[-2]
               + a / (b * (a + b)) * x[-3])
    return out


class BackwardDifference:
    """
    Causal derivative of a vector signal: three-point backward difference.

    :meth:`update` takes each sample in time order and returns the derivative
    at that sample once three samples are in (``None`` before).  A gap longer
    than ``max_gap`` seconds restarts the estimator instead of differentiating
    across it.  ``cutoff`` (Hz, 0 = off) adds a first-order low-pass filter on
    the output.
    """

    def __init__(self, max_gap: float = math.inf, cutoff: float = 0.0) -> None:
        if not max_gap > 0:
            raise ValueError(f'max_gap must be > 0, got {max_gap!r}')
        if not (cutoff >= 0 and math.isfinite(cutoff)):
            raise ValueError(f'cutoff must be finite and >= 0, got {cutoff!r}')
        self.max_gap = max_gap
        self.time_constant = 1.0 / (2.0 * math.pi * cutoff) if cutoff > 0 else 0.0
        self.reset()

    def reset(self) -> None:
        """Forget every sample: the next derivative needs three new ones."""
        self._times: list[float] = []
        self._values: list[np.ndarray] = []
        self._filtered: np.ndarray | None = None

    def update(self, t: float, x: np.ndarray) -> np.ndarray | None:
        """
        Add sample ``x`` at time ``t`` [s]; return dx/dt at ``t`` or ``None``.

        Times must increase; a time that does not is a ``ValueError`` (the
        caller drops such samples before they get here).
        """
        if self._times and t <= self._times[-1]:
            raise ValueError(f'time {t!r} does not increase (last {self._times[-1]!r})')
        if self._times and t - self._times[-1] > self.max_gap:
            self.reset()
        self._times.append(t)
        self._values.append(np.asarray(x, dtype=float))
        if len(self._times) > 3:
            del self._times[0], self._values[0]
        if len(self._times) < 3:
            return None
        t2, t1, t0 = self._times
        x2, x1, x0 = self._values
        h1, h2 = t0 - t1, t1 - t2
        derivative = ((2 * h1 + h2) / (h1 * (h1 + h2)) * x0 - (h1 + h2) / (h1 * h2) * x1
                      + h1 / (h2 * (h1 + h2)) * x2)
        if self.time_constant > 0.0:
            if self._filtered is None:
                self._filtered = derivative
            else:
                alpha = h1 / (h1 + self.time_constant)
                self._filtered = self._filtered + alpha * (derivative - self._filtered)
            return self._filtered
        return derivative


# ----------------------------------------------------------------- offline, in chunks

def polynomial_kernels(offsets: Sequence[int], width: int, degree: int, ratio: float,
                       period: float) -> np.ndarray:
    """
    Weights of local polynomial derivative estimates on a uniform grid.

    A polynomial of ``degree`` is fitted, by weighted least squares, to
    ``width`` grid samples ``period`` s apart: to the positions, and with
    relative weight ``ratio`` = σ_q²/σ_v² [s²] to the velocities too (0 = not
    used).  The weights are tricube in the distance from the evaluation
    point, grid index ``offset`` in the window.  Returns shape
    (len(offsets), 2, 2, width): [offset, derivative (q̇, q̈), source (q, q̇),
    sample], so that q̇ = Σ w[.,0,0]·q + Σ w[.,0,1]·q̇_measured, and q̈ likewise.
    """
    offset = np.asarray(offsets, dtype=float)[:, None, None]  # every offset at once
    index = np.arange(width, dtype=float)[:, None]
    powers = np.arange(degree + 1)
    reach = np.maximum(offset, width - 1 - offset) + 1.0
    u = (index - offset) / reach  # (offsets, width, 1)
    weight = (1.0 - np.abs(u) ** 3) ** 3
    scale = reach * period  # seconds per unit of u
    # u ** powers, (offsets, width, degree + 1), as |u| ** powers with the sign of the odd
    # powers: pow() of a negative u takes a path 15x slower (60 ms for a window at 1 kHz)
    value = np.abs(u) ** powers
    value[..., 1::2] = np.copysign(value[..., 1::2], u)
    slope = np.zeros_like(value)
    slope[..., 1:] = powers[1:] * value[..., :-1]
    velocity_weight = ratio / scale ** 2
    normal = np.swapaxes(value * weight, 1, 2) @ value
    normal += velocity_weight * np.swapaxes(slope * weight, 1, 2) @ slope
    inverse = np.linalg.inv(normal)  # (offsets, degree + 1, degree + 1)
    out = np.empty((len(offset), 2, 2, width))
    for derivative, factor in ((1, 1.0 / scale), (2, 2.0 / scale ** 2)):
        row = inverse[:, derivative, :, None]
        out[:, derivative - 1, 0] = (factor * weight * (value @ row))[..., 0]
        out[:, derivative - 1, 1] = (factor * weight * velocity_weight * scale
                                     * (slope @ row))[..., 0]
    return out


@functools.lru_cache(maxsize=64)
def _window_kernels(width: int, degree: int, ratio: float, period: float) -> np.ndarray:
    """
    Return :func:`polynomial_kernels` at every offset of the window, read-only.

    Cached for the process: a bag after the first (same rate and noise)
    computes none.
    """
    kernels = polynomial_kernels(range(width), width, degree, ratio, period)
    kernels.flags.writeable = False
    return kernels


def fft_size(count: int) -> int:
    """Return the smallest 2^a·3^b·5^c ≥ ``count``: lengths numpy's FFT transforms fastest."""
    best = 1 << max(0, count - 1).bit_length()
    five = 1
    while five < best:
        three = five
        while three < best:
            size = three
            while size < count:
                size *= 2
            best = min(best, size)
            three *= 3
        five *= 5
    return best


def _lagrange4(nodes: np.ndarray, points: np.ndarray, first: np.ndarray) -> np.ndarray:
    """Weights (len(points), 4) of cubic interpolation through nodes[first .. first+3]."""
    x = nodes[first[:, None] + np.arange(4)]
    d = points[:, None] - x
    weights = np.ones_like(d)
    for k in range(4):
        for m in range(4):
            if m != k:
                weights[:, k] *= d[:, m] / (x[:, k] - x[:, m])
    return weights


def _interpolate(nodes: np.ndarray, values: list[np.ndarray], points: np.ndarray,
                 first: np.ndarray) -> list[np.ndarray]:
    """Cubic interpolation of each of ``values`` (rows at ``nodes``) at ``points``."""
    weights = _lagrange4(nodes, points, first)
    out = []
    for array in values:
        result = weights[:, :1] * array[first]
        for k in range(1, 4):
            result += weights[:, k:k + 1] * array[first + k]
        out.append(result)
    return out


class _Segment:
    """Samples of one segment (no gap, one kind of velocity) not yet all returned."""

    def __init__(self, stamp_ns: int, measured: bool, dof: int) -> None:
        self.t0 = stamp_ns  # first stamp of the segment
        self.measured = measured
        self.stamp = np.zeros(0, np.int64)
        self.q = np.zeros((0, dof))
        self.qd = np.zeros((0, dof))
        self.flags = np.zeros(0, bool)
        self.offset = 0  # segment index of row 0
        self.done = 0  # rows returned
        self.period = 0.0  # grid period [s], once decided
        self.closed = False

    def extend(self, stamp: np.ndarray, q: np.ndarray, qd: np.ndarray, flags: np.ndarray):
        self.stamp = np.concatenate([self.stamp, stamp])
        self.q = np.concatenate([self.q, q])
        self.qd = np.concatenate([self.qd, qd])
        self.flags = np.concatenate([self.flags, flags])

    def trim(self, row: int) -> None:
        """Forget rows before ``row`` (all returned)."""
        self.stamp, self.q, self.qd = self.stamp[row:], self.q[row:], self.qd[row:]
        self.flags = self.flags[row:]
        self.offset += row
        self.done -= row


class ChunkedDerivatives:
    """
    q̇ and q̈ of a sample stream over the whole recording, chunk by chunk.

    :meth:`push` adds samples (strictly increasing stamps) and :meth:`pop`
    returns those that can be finalised, with the same result as one pass
    over the whole stream (:func:`estimate_derivatives`); memory stays
    bounded by the chunk size plus a window.  The stream is split into
    segments at gaps longer than ``max_gap`` seconds, and each segment is
    estimated on its own.

    ``method``:

    * ``local_polynomial`` (default): zero-phase smoothing.  Each segment is
      interpolated (cubic, on its header stamps) onto a uniform grid at its
      median sample period, a polynomial of ``degree`` is fitted around each
      grid point over ±``half_window`` s (tricube weights; the window is
      shifted inside at the ends of a segment), and its q̇, q̈ are
      interpolated back to the stamps.  Measured velocities are fitted
      together with the positions, each weighted by its noise: position
      quantisation ``position_resolution``/√12 per joint (rad or m; default
      17 bits per revolution, 1 µm) and ``velocity_noise`` (σ, rad/s or m/s).
      The returned q̇ is the fitted one.  A switch between samples with and
      without velocities also starts a segment.  Segments shorter than the
      window get one polynomial over the whole segment (degree at most
      (samples − 1)/2).
    * ``finite_difference``: :func:`central_difference` of q̇ (q̇ from q
      where not measured); with ``max_gap=math.inf`` this is exactly the
      estimator ``process_bag`` has always used.  The returned q̇ is the
      measured one where there is one.

    A segment of fewer than 3 samples has q̈ = 0 and q̇ measured, or from a
    two-point difference (0 for a single sample); they are counted in
    :attr:`isolated`.
    """

    def __init__(self, dof: int, method: str = OFFLINE_METHODS[0], max_gap: float = MAX_GAP,
                 position_resolution: float | Sequence[float] = REVOLUTE_RESOLUTION,
                 velocity_noise: float | Sequence[float] = VELOCITY_NOISE,
                 half_window: float = HALF_WINDOW, degree: int = DEGREE) -> None:
        if method not in OFFLINE_METHODS:
            raise ValueError(f'method must be one of {", ".join(OFFLINE_METHODS)}, '
                             f'got {method!r}')
        if not max_gap > 0:
            raise ValueError(f'max_gap must be > 0, got {max_gap!r}')
        if not (half_window > 0 and math.isfinite(half_window)):
            raise ValueError(f'half_window must be > 0 s, got {half_window!r}')
        if not (isinstance(degree, int) and 2 <= degree <= 9):
            raise ValueError(f'degree must be an integer from 2 to 9, got {degree!r}')
        self.dof, self.method = dof, method
        self.max_gap_ns = max_gap * 1e9
        resolution = per_joint('position_resolution', position_resolution, dof)
        #: The encoder count per joint (rad or m).
        self.position_resolution = resolution
        noise = per_joint('velocity_noise', velocity_noise, dof)
        self.ratio = resolution ** 2 / 12.0 / noise ** 2  # σ_q² / σ_v² [s²]
        self.half_window, self.degree = half_window, degree
        self.isolated = 0
        self._t0: int | None = None
        self._segment: _Segment | None = None
        self._last: int | None = None
        self._out: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._pending = self._count = 0

    @property
    def pending(self) -> int:
        """Return the number of samples pushed and not yet returned."""
        return self._pending

    def push(self, stamp_ns: np.ndarray, q: np.ndarray, qd: np.ndarray,
             measured: np.ndarray) -> None:
        """Add samples: stamps [ns], q (N, n), q̇ (N, n; used where ``measured``)."""
        stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        measured = np.asarray(measured, dtype=bool)
        if not len(stamp_ns):
            return
        if self._t0 is None:
            self._t0 = int(stamp_ns[0])
        steps = np.diff(np.concatenate([[stamp_ns[0] if self._last is None else self._last],
                                        stamp_ns]))
        if np.any(steps[1:] <= 0) or (self._last is not None and steps[0] <= 0):
            raise ValueError('sample stamps must be strictly increasing')
        cut = steps > self.max_gap_ns
        if self.method == 'local_polynomial':
            before = np.concatenate([[measured[0] if self._segment is None
                                      else self._segment.measured], measured[:-1]])
            cut |= measured != before
        if self._segment is None:
            cut[0] = True
        self._last = int(stamp_ns[-1])
        self._pending += len(stamp_ns)
        self._count += len(stamp_ns)
        edges = np.concatenate([np.flatnonzero(cut), [len(stamp_ns)]])
        if edges[0] != 0:
            edges = np.concatenate([[0], edges])
        for begin, end in zip(edges[:-1], edges[1:]):
            if cut[begin]:
                if self._segment is not None:
                    self._segment.closed = True
                    self._drain(self._segment)
                self._segment = _Segment(int(stamp_ns[begin]), bool(measured[begin]),
                                         self.dof)
            self._segment.extend(stamp_ns[begin:end], q[begin:end], qd[begin:end],
                                 measured[begin:end])

    def pop(self, final: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return q, q̇, q̈ (each (F, n)) of the next F samples that can be finalised."""
        segment = self._segment
        if final and self._pending and self._count < 3:
            raise ValueError(f'need at least 3 samples to differentiate, got {self._count}')
        if segment is not None:
            if final:
                segment.closed = True
            self._drain(segment)
            if final:
                self._segment = None
        out, self._out = self._out, []
        if not out:
            empty = np.zeros((0, self.dof))
            return empty, empty.copy(), empty.copy()
        result = tuple(np.concatenate([part[k] for part in out]) for k in range(3))
        self._pending -= len(result[0])
        return result

    # -- one segment

    def _drain(self, segment: _Segment) -> None:
        """Queue the rows of ``segment`` that can be finalised, and trim it."""
        count = segment.offset + len(segment.stamp)
        if segment.closed and count < 3:
            self._queue(segment, *self._isolated(segment))
            return
        if self.method == 'finite_difference':
            rows = len(segment.stamp)
            hi = rows if segment.closed else max(segment.done, rows - 3)
            if hi > segment.done:
                t = (segment.stamp - self._t0) * 1e-9
                qd = segment.qd
                if not segment.flags.all():
                    qd = np.where(segment.flags[:, None], qd, central_difference(t, segment.q))
                qdd = central_difference(t, qd)
                rows = slice(segment.done, hi)
                self._queue(segment, qd[rows], qdd[rows], hi)
            segment.trim(max(0, segment.done - 3))
            return
        self._smooth(segment)

    def _queue(self, segment: _Segment, qd: np.ndarray, qdd: np.ndarray, hi: int) -> None:
        """Queue rows ``done .. hi`` of ``segment`` with these q̇, q̈."""
        self._out.append((segment.q[segment.done:hi], qd, qdd))
        segment.done = hi

    def _isolated(self, segment: _Segment) -> tuple[np.ndarray, np.ndarray, int]:
        """q̇, q̈ of a closed segment of 1 or 2 samples (all rows in the buffer)."""
        rows = len(segment.stamp)
        self.isolated += rows - segment.done
        slope = ((segment.q[1] - segment.q[0]) / ((segment.stamp[1] - segment.stamp[0]) * 1e-9)
                 if rows == 2 else np.zeros(self.dof))
        qd = np.where(segment.flags[:, None], segment.qd, slope)
        done = slice(segment.done, rows)
        return qd[done], np.zeros((rows - segment.done, self.dof)), rows

    def _kernel(self, width: int, period: float, ratio: float) -> np.ndarray:
        """Return the kernels of :func:`polynomial_kernels` for all offsets (cached)."""
        return _window_kernels(width, self.degree, ratio, period)

    def _smooth(self, segment: _Segment) -> None:
        """Local polynomial: queue the rows whose estimate is final."""
        rows = len(segment.stamp)
        if not segment.period:
            if rows < 65 and not segment.closed:
                return
            steps = np.sort(np.diff(segment.stamp[:65]) * 1e-9)
            # the median, as np.median gives it (which imports numpy.ma, 15 ms, to check)
            middle = len(steps) // 2
            segment.period = float(steps[middle] if len(steps) % 2 else
                                   (steps[middle - 1] + steps[middle]) / 2)
        period = segment.period
        half = max(self.degree + 1, round(self.half_window / period))
        width = 2 * half + 1
        t = (segment.stamp - segment.t0) * 1e-9
        last_grid = math.ceil(t[-1] / period - 1e-9)
        if segment.closed and segment.offset == 0 and (rows < 4 or last_grid + 1 < width):
            self._queue(segment, *self._short_fit(segment, t), rows)
            return
        if segment.closed:
            final_grid = last_grid
            hi = rows
        else:
            if rows < 2:
                return
            final_grid = math.floor(t[-2] / period)  # two samples at or after it
            if final_grid < 2 * half:
                return
            # a stamp is final when its four grid neighbours' fits are
            hi = int(np.searchsorted(np.floor(t / period) + 2 + half, final_grid, 'right'))
        lo = segment.done
        if hi <= lo:
            return
        top = last_grid if segment.closed else None
        # each stamp is interpolated from the fits at 4 grid points: first .. first + 3
        first = np.maximum(np.floor(t[lo:hi] / period).astype(np.int64) - 1, 0)
        if top is not None:
            first = np.minimum(first, top - 3)
        k_lo, k_hi = int(first[0]), int(first[-1]) + 3
        # and each fit needs the grid values of its window
        if k_lo < half:
            g_lo, g_hi = 0, max(k_hi + half, width - 1)
        else:
            g_lo, g_hi = k_lo - half, k_hi + half
        if top is not None and g_hi >= top:
            g_lo, g_hi = min(g_lo, top - width + 1), top
        grid = np.arange(g_lo, g_hi + 1) * period
        nodes = np.searchsorted(t, grid) - 2
        nodes = np.clip(nodes, 0, rows - 4)
        sources = [segment.q] + ([segment.qd] if segment.measured else [])
        on_grid = _interpolate(t, sources, grid, nodes)
        ratios = self.ratio if segment.measured else np.zeros(self.dof)
        qd_grid, qdd_grid = self._fits(width, period, ratios, on_grid, g_lo, k_lo, k_hi, top)
        cells = np.arange(k_lo, k_hi + 1) * period
        back = first - k_lo
        qd, qdd = _interpolate(cells, [qd_grid, qdd_grid], t[lo:hi], back)
        self._queue(segment, qd, qdd, hi)
        if not segment.closed:
            cell = math.floor(t[segment.done] / period) if segment.done < rows else last_grid
            grid_from = max(0, cell - 1 - half)
            keep = int(np.searchsorted(t, grid_from * period)) - 2
            segment.trim(max(0, min(keep, segment.done)))

    def _fits(self, width: int, period: float, ratios: np.ndarray, on_grid: list[np.ndarray],
              g_lo: int, k_lo: int, k_hi: int, top: int | None) -> np.ndarray:
        """
        Return q̇ and q̈ of the fits at grid points k_lo .. k_hi: shape (2, K, n).

        ``on_grid``: q (and the measured q̇) on the grid from point ``g_lo``;
        ``ratios``: σ_q²/σ_v² per joint.  Inside, every fit has the same
        centred kernel: one correlation per source, by FFT (numpy's), over
        every joint at once; near the ends of a closed segment each fit has
        the kernel of its own offset in the window.
        """
        half = width // 2
        groups = [(self._kernel(width, period, float(ratio)), np.flatnonzero(ratios == ratio))
                  for ratio in np.unique(ratios)]
        out = np.empty((2, k_hi - k_lo + 1, self.dof))
        inner_lo = max(k_lo, half)
        inner_hi = k_hi if top is None else min(k_hi, top - half)
        if inner_hi >= inner_lo:
            lo, hi = inner_lo - half - g_lo, inner_hi + half + 1 - g_lo
            size = fft_size(hi - lo)
            # the kernels ignore constants: positions less their first value keep the FFT exact
            spectra = [np.fft.rfft(values[lo:hi] - values[lo] if source == 0 else values[lo:hi],
                                   size, axis=0) for source, values in enumerate(on_grid)]
            taps = np.empty((2, len(on_grid), width, self.dof))  # [derivative, source, tap, joint]
            for kernel, joints in groups:
                taps[..., joints] = kernel[half, :, :len(on_grid), ::-1, None]
            taps = np.fft.rfft(taps, size, axis=2)
            for derivative in range(2):
                total = sum(spectrum * taps[derivative, source]
                            for source, spectrum in enumerate(spectra))
                out[derivative, inner_lo - k_lo:inner_hi + 1 - k_lo] = np.fft.irfft(
                    total, size, axis=0)[width - 1:hi - lo]
        ks = np.arange(k_lo, k_hi + 1)
        ks = ks[(ks < half) | (ks > (top - half if top is not None else k_hi))]
        if len(ks):
            start = np.where(ks < half, 0, (top if top is not None else 0) - width + 1)
            offset = ks - start
            rows = start[:, None] + np.arange(width) - g_lo
            windows = [values[rows] for values in on_grid]  # (len(ks), width, n)
            for kernel, joints in groups:
                for derivative in range(2):
                    out[derivative, ks[:, None] - k_lo, joints] = sum(
                        np.einsum('kw,kwj->kj', kernel[offset, derivative, source],
                                  window[:, :, joints])
                        for source, window in enumerate(windows))
        return out

    def _short_fit(self, segment: _Segment, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One weighted polynomial over a whole short segment: q̇, q̈ at its stamps."""
        rows = len(t)
        degree = min(self.degree, max(2, (rows - 1) // 2))
        span = max(t[-1], 1e-9)
        u = 2.0 * t / span - 1.0
        powers = np.arange(degree + 1)
        value = u[:, None] ** powers
        slope = np.zeros_like(value)
        slope[:, 1:] = powers[1:] * value[:, :-1]
        curve = np.zeros_like(value)
        curve[:, 2:] = powers[2:] * (powers[2:] - 1) * value[:, :-2]
        scale = span / 2.0
        qd = np.empty((rows, self.dof))
        qdd = np.empty_like(qd)
        ratios = self.ratio if segment.measured else np.zeros(self.dof)
        for ratio in np.unique(ratios):
            joints = np.flatnonzero(ratios == ratio)
            weight = ratio / scale ** 2
            normal = value.T @ value + weight * slope.T @ slope
            rhs = value.T @ segment.q[:, joints]
            if weight:
                rhs = rhs + weight * scale * slope.T @ segment.qd[:, joints]
            coefficients = np.linalg.lstsq(normal, rhs, rcond=None)[0]
            qd[:, joints] = slope @ coefficients / scale
            qdd[:, joints] = curve @ coefficients / scale ** 2
        done = slice(segment.done, rows)
        return qd[done], qdd[done]


def estimate_derivatives(stamp_ns: ArrayLike, q: ArrayLike, qd: ArrayLike | None = None,
                         measured: ArrayLike | None = None, **options
                         ) -> tuple[np.ndarray, np.ndarray]:
    """
    q̇ and q̈ (each (N, n)) of a whole recording in one pass.

    ``stamp_ns``: (N,) strictly increasing stamps [ns]; ``q``: (N, n);
    ``qd``: (N, n) measured velocities or ``None``; ``measured``: (N,) which
    rows of ``qd`` to use (default: all when ``qd`` is given).  ``options``
    as :class:`ChunkedDerivatives` (``method``, ``max_gap``, ...).
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2:
        raise ValueError(f'q must have shape (N, n), got {q.shape}')
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    if stamps.shape != q.shape[:1]:
        raise ValueError(f'need one stamp per row, got {stamps.shape} and q {q.shape}')
    if measured is None:
        measured = np.full(len(q), qd is not None)
    qd = np.zeros_like(q) if qd is None else np.asarray(qd, dtype=float)
    estimator = ChunkedDerivatives(q.shape[1], **options)
    estimator.push(stamps, q, qd, measured)
    _, velocity, acceleration = estimator.pop(final=True)
    return velocity, acceleration
