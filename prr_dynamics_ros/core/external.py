"""
External joint torques from measured effort: direct residual, momentum observer, contact wrench.

Conventions.  The model gives the joint torque the motion needs,
τ_model = B(q)q̈ + C(q, q̇)q̇ + G(q) + friction.  When the environment
pushes on the robot it supplies part of it, so the motors deliver
τ_measured = τ_model − τ_ext, and

    τ_ext = τ_model − τ_measured

is the joint torque the environment applies (N for a prismatic joint, N·m
for a revolute one).  What a robot reports as effort differs
(:data:`EFFORT_KINDS`): the total joint torque, or the torque with gravity
already compensated (the controller adds G(q) itself), or nothing usable.

Two estimators of τ_ext:

* ``direct``: τ_model with the estimated q̈, minus τ_measured, sample by sample.
* ``observer``: the generalized-momentum observer of De Luca and Mattone
  (ICRA 2005), which needs no q̈.  With p = B(q)q̇ and
  ṗ = τ_measured + τ_ext + Cᵀ(q, q̇)q̇ − G(q) − friction, its residual

      r(t) = K_O [p(t) − p(0) − ∫₀ᵗ (τ_measured + Cᵀq̇ − G − friction + r) ds]

  follows τ_ext through a first-order lag of time constant 1/K_O.  Cᵀq̇ comes
  from the breakdown through Ḃ = C + Cᵀ: Cᵀq̇ = Ḃq̇ − Cq̇, with Ḃ differenced
  along the stream.  Writing r = K_O·e, over one sample interval dt_k with
  g_k = Δp_k/dt_k − ū_k (ū: the integrand's known part, Ḃ = ΔB/dt_k and the
  rest the mean of both ends) held constant, e obeys ė = g − K_O e exactly:
  e_k = a_k e_{k−1} + (1 − a_k) g_k / K_O, a_k = exp(−K_O dt_k).  The batch
  and the live forms below compute this same recursion.

The contact wrench at a link follows from τ_ext = Jᵀ w by damped least
squares (:func:`contact_wrench`).  :class:`ExternalTorqueStage` runs all of
it sample by sample for the live node, :class:`ExternalTorqueStream` chunk
by chunk for ``process_bag``.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

#: What JointState.effort holds: the total joint torque; the torque without G(q)
#: (gravity compensated by the robot's controller); or nothing to use.
EFFORT_KINDS = ('total', 'gravity_compensated', 'ignore')
#: Estimators of τ_ext.
EXTERNAL_METHODS = ('direct', 'observer')
#: The default estimators, chosen by ``benchmarks/bench_effort.py`` (README "Measured
#: effort"): live, the observer (the causal q̈ is noisy); offline, direct (the smoothed q̈ is
#: good, and the observer's lag costs more than its noise saves).
DEFAULT_METHOD = 'observer'
OFFLINE_METHOD = 'direct'
#: A gap between stamps longer than this [s] restarts the observer offline (as live: max_gap).
MAX_GAP = 0.5
#: Collisions are not flagged for this long [s] after a (re)start, while the estimators
#: settle (live: the Kalman filter's first q̈ and the observer's start from zero take
#: ~50 ms; bench_effort measured false flags up to 0.16 s with 0.1 s).
COLLISION_SETTLE = 0.2
#: Collision detector defaults (:class:`CollisionDetector`, README "Measured effort"): the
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
#: Default observer gain K_O [1/s]: a 10 ms time constant.
OBSERVER_GAIN = 100.0
#: Default damping λ of the wrench's least squares [N, N·m of residual per unit wrench].
WRENCH_DAMPING = 1e-3
#: A block of the batch observer spans at most this many time constants (exp stays finite).
_BLOCK_TIME_CONSTANTS = 30.0


def measured_total_torque(effort: ArrayLike, gravity: ArrayLike, kind: str) -> np.ndarray:
    """
    Return the measured joint torque comparable with τ_model, from JointState.effort.

    ``effort`` and ``gravity`` (G(q) of the model) are (n,) or (N, n), N or
    N·m; ``kind`` is one of :data:`EFFORT_KINDS` except ``ignore``.
    """
    effort = np.asarray(effort, dtype=float)
    if kind == 'total':
        return effort
    if kind == 'gravity_compensated':
        return effort + np.asarray(gravity, dtype=float)
    raise ValueError(f'effort kind must be total or gravity_compensated, got {kind!r}')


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
        stop = int(np.searchsorted(elapsed, elapsed[start - 1] + _BLOCK_TIME_CONSTANTS / gain,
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


def contact_wrench(jacobian: ArrayLike, tau_ext: ArrayLike,
                   damping: float = WRENCH_DAMPING) -> np.ndarray:
    """
    Return the wrench w = [f; μ] (6,) or (N, 6) that best explains τ_ext = Jᵀ w.

    Damped least squares: w minimises |Jᵀw − τ_ext|² + λ²|w|², that is
    w = (J Jᵀ + λ² I)⁻¹ J τ_ext.  ``jacobian`` (6, n) or (N, 6, n) is the
    geometric Jacobian of the contact point (:mod:`.kinematics`), rows
    [linear; angular] in the frame the wrench is wanted in; ``tau_ext`` (n,)
    or (N, n).  f in N, μ in N·m.
    """
    jacobian = np.asarray(jacobian, dtype=float)
    tau = np.asarray(tau_ext, dtype=float)
    normal = jacobian @ np.swapaxes(jacobian, -1, -2) + damping ** 2 * np.eye(6)
    return np.linalg.solve(normal, (jacobian @ tau[..., None]))[..., 0]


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
            y[1:] = _first_order_lag(np.diff(stamps) * 1e-9, tau[1:], tau[0], self.filter)
        else:
            y = _first_order_lag(np.diff(stamps, prepend=self._last) * 1e-9, tau,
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


def _first_order_lag(dt: np.ndarray, x: np.ndarray, initial: np.ndarray,
                     time_constant: float) -> np.ndarray:
    """
    y_k = a_k y_{k−1} + (1 − a_k) x_k, a_k = exp(−dt_k/T), from y_{−1} = ``initial``.

    ``dt`` (M,) [s], ``x`` (M, n); vectorised (in blocks short enough for
    exp(t/T) to stay finite).  Returns y (M, n).
    """
    a = np.exp(-dt / time_constant)
    drive = (1.0 - a)[:, None] * x
    elapsed = np.cumsum(dt)
    y = np.empty_like(x)
    start, carried, origin = 0, np.asarray(initial, dtype=float), 0.0
    while start < len(x):
        stop = int(np.searchsorted(elapsed, origin + _BLOCK_TIME_CONSTANTS * time_constant,
                                   side='right'))
        stop = min(len(x), max(stop, start + 1))
        grow = np.exp((elapsed[start:stop] - origin) / time_constant)[:, None]
        y[start:stop] = (carried + np.cumsum(grow * drive[start:stop], axis=0)) / grow
        carried, origin = y[stop - 1], elapsed[stop - 1]
        start = stop
    return y


def _checked(model: Any, kind: str, method: str, gain: float, damping: float) -> None:
    if kind not in EFFORT_KINDS[:2]:
        raise ValueError(f'effort_kind must be total or gravity_compensated here, got {kind!r}')
    if method not in EXTERNAL_METHODS:
        raise ValueError(f'external_method must be one of {", ".join(EXTERNAL_METHODS)}, '
                         f'got {method!r}')
    if not (gain > 0.0 and math.isfinite(gain)):
        raise ValueError(f'observer_gain must be finite and > 0, got {gain!r}')
    if not (damping >= 0.0 and math.isfinite(damping)):
        raise ValueError(f'wrench_damping must be finite and >= 0, got {damping!r}')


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


class ExternalTorqueStage:
    """
    τ_ext, the collision flag and the tip wrench, one sample at a time (the live node's).

    ``model``: a RobotModel; ``kind``: what JointState.effort holds (``total``
    or ``gravity_compensated``); ``method``: ``direct`` (τ_model with the
    estimated q̈, minus τ_measured) or ``observer`` (:class:`MomentumObserver`
    of gain ``gain`` [1/s]); ``thresholds``: per joint (N or N·m; [] = no
    collision detection), with ``collision`` the other keywords of
    :class:`CollisionDetector` (``filter``, ``duration``, ``hold`` [s]);
    ``damping``: λ of :func:`contact_wrench`.  Raises ValueError for a bad
    setting.  Python floats, except the wrench (numpy).
    """

    def __init__(self, model: Any, kind: str = 'total', method: str = DEFAULT_METHOD,
                 gain: float = OBSERVER_GAIN, thresholds: Sequence[float] = (),
                 damping: float = WRENCH_DAMPING, **collision: float) -> None:
        _checked(model, kind, method, gain, damping)
        self.model = model
        self.kind = kind
        self.method = method
        self.damping = damping
        self.thresholds = collision_thresholds(thresholds, model.dof)
        self._observer = MomentumObserver(model.dof, gain) if method == 'observer' else None
        #: The collision detector (``None``: no thresholds).
        #: (The live pipeline resets the stage at its gaps: no gap check of its own.)
        self.detector = (CollisionDetector(self.thresholds, model.dof,
                                           **{'max_gap': math.inf, **collision})
                         if self.thresholds else None)
        #: The collision flag at the last sample, and the joints over their threshold there.
        self.colliding = False
        self.over: list[int] = []
        self._t0: int | None = None

    def reset(self) -> None:
        """Forget the observer's history (after a gap, or a sample without effort)."""
        if self._observer is not None:
            self._observer.reset()
        if self.detector is not None:
            self.detector.reset()
            self.colliding, self.over = False, []

    def update(self, stamp_ns: int, qd: Sequence[float], terms: dict[str, Sequence[float]],
               mass_matrix: Sequence[float], effort: Sequence[float]) -> list[float]:
        """
        Return τ_ext (n floats) at one sample and update :attr:`colliding`.

        ``stamp_ns`` [ns], increasing; ``qd`` the q̇ used; ``terms`` the
        sample's dynamics by term name; ``mass_matrix`` B(q) row-major;
        ``effort`` the measured effort, all in model joint order.
        """
        gravity = terms['gravity']
        measured = (effort if self.kind == 'total'
                    else [e + g for e, g in zip(effort, gravity)])
        if self._observer is None:
            tau = [t - m for t, m in zip(terms['torque'], measured)]
        else:
            if self._t0 is None:
                self._t0 = stamp_ns
            tau = self._observer.update((stamp_ns - self._t0) * 1e-9, mass_matrix, qd,
                                        measured, terms['coriolis'], gravity, terms['friction'])
        detector = self.detector
        if detector is not None:
            self.colliding = detector.update(stamp_ns, tau)
            self.over = detector.over
        return tau

    def wrench(self, q: Sequence[float], tau_ext: Sequence[float]) -> list[float]:
        """Return [f; μ] (N, N·m) at the tip link origin, in the tip link frame."""
        return contact_wrench(self.model.jacobian(q, frame='local'), tau_ext,
                              self.damping).tolist()


class ExternalTorqueStream:
    """
    τ_ext and the tip wrench over a recording, chunk by chunk (``process_bag``'s).

    Settings as :class:`ExternalTorqueStage`.  ``direct`` uses the offline
    estimator's q̈ (through the dynamics given); ``observer`` runs
    :func:`momentum_observer` over each gap-free stretch of samples with
    effort, carried across chunks: it restarts after a gap of more than
    ``max_gap`` s or a sample without effort.
    """

    def __init__(self, model: Any, kind: str = 'total', method: str = DEFAULT_METHOD,
                 gain: float = OBSERVER_GAIN, damping: float = WRENCH_DAMPING,
                 max_gap: float = MAX_GAP) -> None:
        _checked(model, kind, method, gain, damping)
        self.model = model
        self.kind = kind
        self.method = method
        self.gain = gain
        self.damping = damping
        self.max_gap_ns = max_gap * 1e9
        self._last: tuple | None = None   # the previous chunk's last sample, if it had effort

    def push(self, stamp_ns: np.ndarray, q: np.ndarray, qd: np.ndarray, dynamics: Any,
             effort: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Take the next K samples of the stream (every kept sample, in order).

        ``stamp_ns`` (K,) [ns]; ``q``, ``qd``, ``effort`` (K, n) (NaN rows:
        no effort); ``dynamics`` the :class:`~.rnea.Dynamics` of the K
        samples.  Returns (rows with effort (K,) bool, τ_ext (M, n), wrench
        (M, 6) in the tip link frame) for the M rows with effort.
        """
        has = np.isfinite(effort).all(axis=1) if len(effort) else np.zeros(0, bool)
        rows = np.flatnonzero(has)
        measured = np.asarray(effort, dtype=float)[rows]
        if self.kind == 'gravity_compensated':
            measured = measured + dynamics.gravity[rows]
        if self.method == 'direct':
            tau = dynamics.torque[rows] - measured
        else:
            tau = self._observe(stamp_ns, has, rows, qd, dynamics, measured)
        wrench = contact_wrench(self.model.jacobian(q[rows], frame='local'), tau,
                                self.damping) if len(rows) else np.zeros((0, 6))
        return has, tau, wrench

    def _observe(self, stamp_ns: np.ndarray, has: np.ndarray, rows: np.ndarray,
                 qd: np.ndarray, dynamics: Any, measured: np.ndarray) -> np.ndarray:
        """Observer over the rows with effort, split at gaps and at samples without effort."""
        n = self.model.dof
        columns = (stamp_ns[rows].astype(np.int64), dynamics.mass_matrix[rows], qd[rows],
                   measured, dynamics.coriolis[rows], dynamics.gravity[rows],
                   dynamics.friction[rows])
        tau = np.zeros((len(rows), n))
        if not len(rows):
            self._last = None
            return tau
        stamps = columns[0]
        breaks = np.flatnonzero((np.diff(rows) > 1) | (np.diff(stamps) > self.max_gap_ns)) + 1
        edges = [0, *breaks.tolist(), len(rows)]
        last = self._last if rows[0] == 0 else None
        if last is not None and stamps[0] - last[0][0] > self.max_gap_ns:
            last = None
        for begin, end in zip(edges[:-1], edges[1:]):
            part = [c[begin:end] for c in columns]
            initial = None
            if last is not None:
                part = [np.concatenate([a, b]) for a, b in zip(last[0], part)]
                initial = last[1]
            t = (part[0] - part[0][0]) * 1e-9
            r = momentum_observer(t, *part[1:], gain=self.gain, initial=initial)
            tau[begin:end] = r[1:] if last is not None else r
            last = ([c[end - 1:end] for c in columns], tau[end - 1])
        self._last = last if has[-1] else None
        return tau
