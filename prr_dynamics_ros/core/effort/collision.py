"""
The collision flag from τ_ext: filtered residual thresholds with persistence.

As in Haddadin, De Luca and Albu-Schäffer's collision survey (T-RO 2017):
τ_ext is low-passed per joint, the flag rises when a joint stays over its
threshold for a while and clears when every joint stays under for a while,
and it is armed only once the estimators have settled after a (re)start.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..estimation.settings import MAX_GAP
from .lag import first_order_lag

#: Collisions are not flagged for this long [s] after a (re)start, while the estimators
#: settle (live: the Kalman filter's first q̈ and the observer's start from zero take
#: ~50 ms; bench_effort measured false flags up to 0.16 s with 0.1 s).
COLLISION_SETTLE = 0.2
#: Collision detector defaults (:class:`CollisionDetector`, doc/effort.md): the
#: time constant [s] of the first-order low-pass on τ_ext before the thresholds, how long [s]
#: a joint must stay above its threshold to raise the flag, and how long [s] every joint
#: must stay at or below its threshold to clear it.  Chosen by ``make bench-effort``: no
#: false flag with thresholds at 3× the noise-only τ_ext RMS, detection 13-16 ms live.
COLLISION_FILTER = 0.005
COLLISION_DURATION = 0.010
COLLISION_HOLD = 0.050
#: The offline tools' persistence [s]: the zero-phase offline τ_ext (±80 ms local polynomial
#: q̈) has noise correlated over longer, and anticipates a push's step by up to ~40 ms, so a
#: longer persistence both avoids false flags and brings the onset back to the push's start.
OFFLINE_COLLISION_DURATION = 0.025


def collisions(tau_ext: ArrayLike, thresholds: ArrayLike) -> np.ndarray:
    """
    Per sample, whether any joint's |τ_ext| exceeds its threshold (0 = joint not watched).

    The bare per-sample test, without filtering or persistence: at a
    threshold of 3σ of Gaussian noise it fires on 0.27 % of the samples of
    each joint.  The node and the tools use :class:`CollisionDetector`.
    """
    tau = np.abs(np.asarray(tau_ext, dtype=float))
    thresholds = np.asarray(thresholds, dtype=float)
    watched = thresholds > 0
    return np.any((tau > thresholds) & watched, axis=-1)


def _seconds(name: str, value: Any) -> float:
    """Check a duration setting [s]: finite and >= 0 (ValueError)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and value >= 0):
        raise ValueError(f'{name} must be a finite number of seconds >= 0, got {value!r}')
    return float(value)


class CollisionDetector:
    """
    The collision flag from τ_ext: low-pass, per-joint thresholds, persistence both ways.

    Residual-based detection as surveyed by Haddadin, De Luca and Albu-Schäffer
    ("Robot collisions", IEEE T-RO 2017): a collision is declared when a
    residual leaves its band [−threshold, threshold], the residual filtered
    and the decision debounced against isolated noise peaks.  Here, per
    joint i and sample k (stamps t_k):

    * y_k = a_k y_{k−1} + (1 − a_k) τ_ext,k with a_k = exp(−(t_k − t_{k−1})/T_f)
      (``filter`` = T_f [s]; 0: y = τ_ext), starting at y = τ_ext;
    * joint i is *over* when |y_i| > threshold_i (0: not watched);
    * the flag rises at the first sample where a joint has been over at every
      sample since at least ``duration`` s, and clears at the first sample
      where no joint has been over for at least ``hold`` s (persistence in
      both directions, so a noise peak cannot raise it and the estimators'
      transient after a push ends cannot make it chatter).

    The detector is armed ``settle`` s after each (re)start: before, no
    joint counts as over.  A gap between stamps of more than ``max_gap`` s
    restarts it (as the estimators), and so does :meth:`reset`.  The flag
    rises at least ``duration`` s after the residual crosses the threshold:
    for a step of size S ≫ threshold, after about
    ``duration`` + T_f · threshold/S.

    :meth:`update` takes one sample (the live node's form, Python floats),
    :meth:`push` a chunk of samples (``process_bag``'s, vectorised); both
    carry the state over and give the same flags.  Thresholds in N for a
    prismatic joint, N·m for a revolute one.  Raises ValueError for a bad
    setting.
    """

    def __init__(self, thresholds: Sequence[float], dof: int,
                 filter: float = COLLISION_FILTER, duration: float = COLLISION_DURATION,
                 hold: float = COLLISION_HOLD, settle: float = COLLISION_SETTLE,
                 max_gap: float = MAX_GAP) -> None:
        self.thresholds = collision_thresholds(thresholds, dof)
        self.dof = dof
        self.filter = _seconds('collision_filter', filter)
        self.duration = _seconds('collision_duration', duration)
        self.hold = _seconds('collision_hold', hold)
        self._duration_ns = round(self.duration * 1e9)
        self._hold_ns = round(self.hold * 1e9)
        self._settle_ns = round(_seconds('collision settle', settle) * 1e9)
        self._max_gap_ns = max_gap * 1e9
        self._limits = [v if v > 0.0 else math.inf for v in self.thresholds]
        self._until = np.iinfo(np.int64).max   # armed up to this stamp [ns] (push's end_ns)
        self.reset()

    def settings_ns(self) -> tuple[list[float], float, int, int, int, float]:
        """
        Return the settings as :meth:`update` uses them, for a compiled form of it.

        (limits per joint [N or N·m; ``inf``: not watched], ``filter`` [s],
        ``settle``, ``duration``, ``hold`` [ns], ``max_gap`` [ns]):
        :meth:`..codegen.compiled.EffortStep.watch`'s arguments.
        """
        return (list(self._limits), self.filter, self._settle_ns, self._duration_ns,
                self._hold_ns, self._max_gap_ns)

    def reset(self) -> None:
        """Restart: the filter from the next τ_ext, the flag cleared, armed after ``settle``."""
        self._last: int | None = None       # stamp [ns] of the previous sample
        self._armed = 0                     # stamp [ns] from which joints count as over
        self._y = [0.0] * self.dof
        self._since = [-1] * self.dof       # per joint: stamp from which it is over (-1: not)
        self._quiet = -1                    # stamp from which no joint is over (-1: one is)
        #: The flag at the last sample, and the joints over their threshold there (indices).
        self.colliding = False
        self.over: list[int] = []
        #: The filtered τ_ext at the last sample (n floats), what the thresholds are tested on.
        self.filtered: list[float] = []

    def update(self, stamp_ns: int, tau_ext: Sequence[float]) -> bool:
        """Add one sample (stamp [ns], τ_ext n floats); return the flag after it."""
        last = self._last
        if last is not None and stamp_ns - last > self._max_gap_ns:
            self.reset()
            last = None
        y = self._y
        if last is None:
            self._armed = stamp_ns + self._settle_ns
            y[:] = tau_ext
        elif self.filter > 0.0:
            a = math.exp((last - stamp_ns) * 1e-9 / self.filter)
            for i, value in enumerate(tau_ext):
                y[i] = a * y[i] + (1.0 - a) * value
        else:
            y[:] = tau_ext
        self._last = stamp_ns
        armed = stamp_ns >= self._armed
        self.over = [i for i, (v, limit) in enumerate(zip(y, self._limits))
                     if armed and abs(v) > limit]
        since = self._since
        rise = False
        for i in range(self.dof):
            if i in self.over:
                if since[i] < 0:
                    since[i] = stamp_ns
                rise = rise or stamp_ns - since[i] >= self._duration_ns
            else:
                since[i] = -1
        if self.over:
            self._quiet = -1
        elif self._quiet < 0:
            self._quiet = stamp_ns
        if rise:
            self.colliding = True
        elif self.colliding and not self.over and stamp_ns - self._quiet >= self._hold_ns:
            self.colliding = False
        self.filtered = list(y)
        return self.colliding

    def push(self, stamp_ns: ArrayLike, tau_ext: ArrayLike,
             end_ns: int | None = None) -> np.ndarray:
        """
        Add M samples (stamps (M,) [ns], increasing; τ_ext (M, n)); return the flags (M,) bool.

        Vectorised over the samples; afterwards the state (and :attr:`colliding`,
        :attr:`over`, :attr:`filtered`) is that after the last sample, as if each
        had gone through :meth:`update`.  ``end_ns``: the stamp of the recording's
        last sample, given with the chunk that holds it (offline): the last
        ``settle`` s are not armed either, since the zero-phase offline estimates
        fit one-sided there, as at the start.
        """
        return self.push_detailed(stamp_ns, tau_ext, end_ns)[0]

    def push_detailed(self, stamp_ns: ArrayLike, tau_ext: ArrayLike,
                      end_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`push`; return the flags (M,) and which joints are over (M, n) bool."""
        self._until = (np.iinfo(np.int64).max if end_ns is None
                       else int(end_ns) - self._settle_ns)
        stamps = np.asarray(stamp_ns, dtype=np.int64)
        tau = np.asarray(tau_ext, dtype=float).reshape(len(stamps), self.dof)
        flags = np.zeros(len(stamps), bool)
        over = np.zeros(tau.shape, bool)
        if not len(stamps):
            return flags, over
        previous = np.concatenate([[stamps[0] if self._last is None else self._last],
                                   stamps[:-1]])
        starts = np.flatnonzero(stamps - previous > self._max_gap_ns).tolist()
        edges = [0, *[s for s in starts if s > 0], len(stamps)]
        if starts and starts[0] == 0:
            self.reset()
        for begin, end in zip(edges[:-1], edges[1:]):
            if begin > 0:
                self.reset()
            flags[begin:end], over[begin:end] = self._stretch(stamps[begin:end],
                                                              tau[begin:end])
        return flags, over

    def _stretch(self, stamps: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return flags and joints over of samples without a restart (vectorised); update state."""
        count = len(stamps)
        fresh = self._last is None
        if fresh:
            self._armed = int(stamps[0]) + self._settle_ns
        if self.filter <= 0.0:
            y = tau.copy()
        elif fresh:
            y = np.empty_like(tau)
            y[0] = tau[0]
            y[1:] = first_order_lag(np.diff(stamps) * 1e-9, tau[1:], tau[0], self.filter)
        else:
            y = first_order_lag(np.diff(stamps, prepend=self._last) * 1e-9, tau,
                                np.array(self._y), self.filter)
        limits = np.array(self._limits)
        over = (np.abs(y) > limits) & ((stamps >= self._armed)
                                       & (stamps <= self._until))[:, None]
        index = np.arange(count)
        # per joint: the stamp from which it has been over (carried from before the chunk)
        last_not = np.maximum.accumulate(np.where(over, -1, index[:, None]), axis=0)
        carried = np.array(self._since, dtype=np.int64)
        start = np.where(last_not >= 0, stamps[np.minimum(last_not + 1, count - 1)],
                         np.where(carried >= 0, carried, stamps[0])[None, :])
        rise = (over & (stamps[:, None] - start >= self._duration_ns)).any(axis=1)
        quiet = ~over.any(axis=1)
        last_loud = np.maximum.accumulate(np.where(quiet, -1, index))
        quiet_from = np.where(last_loud >= 0, stamps[np.minimum(last_loud + 1, count - 1)],
                              self._quiet if self._quiet >= 0 else stamps[0])
        clear = quiet & (stamps - quiet_from >= self._hold_ns)
        last_rise = np.maximum.accumulate(np.where(rise, index, -1))
        last_clear = np.maximum.accumulate(np.where(clear, index, -1))
        flags = np.where((last_rise < 0) & (last_clear < 0), self.colliding,
                         last_rise > last_clear)
        # the state after the last sample
        self._last = int(stamps[-1])
        self._y = y[-1].tolist()
        self._since = [int(start[-1, i]) if over[-1, i] else -1 for i in range(self.dof)]
        self._quiet = int(quiet_from[-1]) if quiet[-1] else -1
        self.colliding = bool(flags[-1])
        self.over = np.flatnonzero(over[-1]).tolist()
        self.filtered = self._y[:]
        return flags, over


def collision_thresholds(values: Sequence[float], dof: int) -> list[float]:
    """
    Check per-joint collision thresholds: [] (off) or ``dof`` values ≥ 0 (0: joint not watched).

    N for a prismatic joint, N·m for a revolute one.  Raises ValueError.
    """
    values = list(values)
    if values and (len(values) != dof or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            and v >= 0 for v in values)):
        raise ValueError(f'collision_thresholds must be [] (off) or {dof} finite values >= 0, '
                         f'got {values!r}')
    return [float(v) for v in values]
