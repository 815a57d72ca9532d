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

from ..codegen import compiled
from ..estimation.settings import MAX_GAP
from .collision import collision_thresholds, CollisionDetector
from .observer import momentum_observer, MomentumObserver, OBSERVER_GAIN

#: What JointState.effort holds: the total joint torque; the torque without G(q)
#: (gravity compensated by the robot's controller); or nothing to use.
EFFORT_KINDS = ('total', 'gravity_compensated', 'ignore')
#: Estimators of τ_ext.
EXTERNAL_METHODS = ('direct', 'observer')
#: The default estimators, chosen by ``benchmarks/bench_effort.py`` (doc/effort.md): live,
#: the observer (the causal q̈ is noisy); offline, direct (the smoothed q̈ is good, and the
#: observer's lag costs more than its noise saves).
DEFAULT_METHOD = 'observer'
OFFLINE_METHOD = 'direct'
#: Default damping λ of the wrench's least squares [N, N·m of residual per unit wrench].
WRENCH_DAMPING = 1e-3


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
    setting.  The observer's update, the wrench and the collision detector's
    update run in one compiled call where a C compiler is installed
    (:func:`..codegen.compiled.effort_step`: the observer's results and the
    flags to the bit), else as Python floats and numpy.
    """

    def __init__(self, model: Any, kind: str = 'total', method: str = DEFAULT_METHOD,
                 gain: float = OBSERVER_GAIN, thresholds: Sequence[float] = (),
                 damping: float = WRENCH_DAMPING, **collision: float) -> None:
        _checked(model, kind, method, gain, damping)
        self.model = model
        self.kind = kind
        self.method = method
        self.gain = gain
        self.damping = damping
        self.thresholds = collision_thresholds(thresholds, model.dof)
        self._observer = MomentumObserver(model.dof, gain) if method == 'observer' else None
        self._step = compiled.effort_step(model.dof)
        #: The collision detector (``None``: no thresholds).
        #: (The live pipeline resets the stage at its gaps: no gap check of its own.)
        self.detector = (CollisionDetector(self.thresholds, model.dof,
                                           **{'max_gap': math.inf, **collision})
                         if self.thresholds else None)
        if self.detector is not None and self._step is not None:
            self._step.watch(*self.detector.settings_ns())   # the step runs the detector
        #: The collision flag at the last sample, and the joints over their threshold there.
        self.colliding = False
        self.over: list[int] = []
        #: The tip wrench [f; μ] (N, N·m, in the tip link frame) of the last sample's τ_ext.
        self.wrench: list[float] = []
        self._t0: int | None = None
        self._t: float | None = None

    @property
    def compiled(self) -> bool:
        """Tell whether the observer, the wrench and the collision detector run compiled."""
        return self._step is not None

    @property
    def filtered(self) -> list[float]:
        """Return the detector's filtered τ_ext at the last sample ([]: none, or no detector)."""
        if self.detector is None:
            return []
        return self._step.filtered if self._step is not None else self.detector.filtered

    def reset(self) -> None:
        """Forget the observer's history (after a gap, or a sample without effort)."""
        if self._observer is not None:
            self._observer.reset()
        self._t = None
        if self.detector is not None:
            self.detector.reset()
            if self._step is not None:
                self._step.restart_collision()
            self.colliding, self.over = False, []

    def update(self, stamp_ns: int, q: Sequence[float], qd: Sequence[float],
               terms: dict[str, Sequence[float]], mass_matrix: Sequence[float],
               effort: Sequence[float], known: Sequence[float] | None = None) -> list[float]:
        """
        Return τ_ext (n floats) at one sample; update :attr:`wrench` and :attr:`colliding`.

        ``stamp_ns`` [ns], increasing; ``q``, ``qd`` the positions and the q̇
        used; ``terms`` the sample's dynamics by term name; ``mass_matrix``
        B(q) row-major; ``effort`` the measured effort, all in model joint
        order.  ``known``: the joint effort −Jᵀw of a known wrench w on the
        robot, already in ``terms['torque']`` (τ_model = τ_rnea − Jᵀw), or
        ``None``: τ_ext is then what the environment applies beyond w.
        """
        gravity = terms['gravity']
        measured = (effort if self.kind == 'total'
                    else [e + g for e, g in zip(effort, gravity)])
        if known is not None and self._observer is not None:
            # the observer's model has no τ term: the wrench's Jᵀw joins the measured input
            measured = [m - k for m, k in zip(measured, known)]
        if self._t0 is None:
            self._t0 = stamp_ns
        t = (stamp_ns - self._t0) * 1e-9
        step = self._step
        if step is not None:
            step.inputs[:] = [*mass_matrix, *qd, *measured, *terms['coriolis'], *gravity,
                              *terms['friction'], *terms['torque'],
                              *self.model.tip_jacobian_values(q)]
            first = self._t is None
            out = step(0.0 if first else t - self._t, first, self._observer is not None,
                       self.gain, self.damping, stamp_ns)
            n = self.model.dof
            tau, self.wrench = out[:n], out[n:n + 6]
            if self.detector is not None:
                over = out[n + 7:]
                self.colliding = out[n + 6] == 1.0
                self.over = [i for i, value in enumerate(over) if value] if any(over) else []
        else:
            if self._observer is None:
                tau = [a - m for a, m in zip(terms['torque'], measured)]
            else:
                tau = self._observer.update(t, mass_matrix, qd, measured, terms['coriolis'],
                                            gravity, terms['friction'])
            self.wrench = contact_wrench(self.model.jacobian(q, frame='local'), tau,
                                         self.damping).tolist()
            detector = self.detector
            if detector is not None:
                self.colliding = detector.update(stamp_ns, tau)
                self.over = detector.over
        self._t = t
        return tau


class ExternalTorqueStream:
    """
    τ_ext and the tip wrench over a recording, chunk by chunk (``process_bag``'s).

    Settings as :class:`ExternalTorqueStage`.  ``direct`` uses the offline
    estimator's q̈ (through the dynamics given); ``observer`` runs
    :func:`momentum_observer` over each gap-free stretch of samples with
    effort, carried across chunks: it restarts (r = 0 at the first sample,
    as the live stage after its reset) after a gap of more than ``max_gap``
    s or a sample without effort, inside a chunk or between two.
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
        for stretch, (begin, end) in enumerate(zip(edges[:-1], edges[1:])):
            if stretch:
                last = None   # after a gap or samples without effort: it restarts from zero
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
