"""
Excitation trajectories: periodic joint motions that determine the base parameters well.

Each joint follows a finite Fourier series (Swevers, Ganseman, Bilgin Tükel,
De Schutter and Van Brussel, *Optimal robot excitation and identification*,
IEEE Trans. Robotics and Automation 13(5), 1997)::

    q_i(t) = q0_i + Σ_{l=1..L} a_il/(ω_f·l)·sin(ω_f·l·t) − b_il/(ω_f·l)·cos(ω_f·l·t)

periodic with the period T = 2π/ω_f, so that recordings of several periods
can be averaged.  Units: q in m or rad, a and b in m/s or rad/s, t in s.

* **At rest at the start.**  q(0) = ``start``, q̇(0) = 0 and q̈(0) = 0 are
  linear in the coefficients: Σ_l a_il = 0, Σ_l l·b_il = 0 and
  q0_i = start_i + Σ_l b_il/(ω_f·l).  They are enforced exactly, not by a
  penalty nor a polynomial correction: the optimiser moves coordinates of
  the null space of the first two (L − 1 per joint and kind, so L ≥ 2), and
  q0 follows from the third.  The trajectory stays a pure Fourier series:
  at rest at ``start`` at every period boundary, and as smooth across them.
* **Limits.**  Position (|q_i − m_i| ≤ r_i, m and r the middle and the half
  range of the limits), velocity (|q̇_i| ≤ v_i) and acceleration
  (|q̈_i| ≤ α_i) are each a bound on a trigonometric polynomial of degree L
  in ω_f·t.  Such a polynomial P takes, within π/L of the angle where
  ‖P‖ is reached, values of at least ‖P‖·cos(L·Δ) (van der Corput and
  Schaake's inequality), and one of M equispaced samples per period lies
  within π/M of it: so |P| ≤ cos(π·L/M)·bound at the samples gives
  |P| ≤ bound at every instant.  These are linear inequalities on the
  coordinates (M = :data:`GRID_PER_HARMONIC`·L), exact for all t, not only
  on a grid.  Self-collision and the torque limits are not checked.
* **Criterion.**  The condition number of W, the base regressor Y_b
  (:mod:`.base`; gravity included) and, with ``friction``, the viscous and
  Coulomb columns q̇_i and sign(q̇_i) of each joint, stacked over K samples of
  one period, each column divided by its RMS over random states uniform
  within the same bounds (:func:`reference_scale`).  The scaling makes the
  number independent of the units of the parameters (kg, kg·m, kg·m², N·s/m)
  and the same for every trajectory of the bounds, so that a column that a
  trajectory hardly excites stays small and counts.  Rows are not weighted
  (all joints' torques in N or N·m alike).  The friction columns are in by
  default because the identification fits friction with the inertial
  parameters: a trajectory whose q̇_i is nearly a combination of inertial
  columns would let the two trade off.  The offsets are not: a constant
  torque is exactly a gravity column of a prismatic joint along gravity.
* **Search.**  SLSQP (:func:`scipy.optimize.minimize`) on log cond(W) with
  the linear inequalities, its gradient by forward differences (one batch
  of the regressor), from several random starts; the best result is kept.
  Each start is a random multi-sine (:meth:`ExcitationProblem.random`):
  coordinates standard normal, scaled to reach the bounds.

The baseline that the tool prints is such a random multi-sine, drawn from
its own random stream, of the same bounds, period and harmonics.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize
from numpy.typing import ArrayLike

from .base import base_parameters, BaseParameters
from ..errors import ConfigError, ExcitationError

#: Default number of harmonics L (Swevers et al. use 5).
HARMONICS = 5
#: Constraint samples per period and harmonic (M = this·L): bounds tightened by cos(π/32).
GRID_PER_HARMONIC = 32
#: Criterion samples per period (K).
SAMPLES = 120
#: Random states of :func:`reference_scale`, and their seed.
REFERENCE_SAMPLES = 2000
REFERENCE_SEED = 1997
#: Default optimiser budget: random starts, SLSQP iterations per start, seconds in all.
STARTS = 4
ITERATIONS = 100
MAX_TIME = 120.0
#: Relative forward-difference step of the gradient.
STEP = 1e-6
#: A trajectory whose cond(W) is not below this leaves some base parameter undetermined.
MAX_CONDITION = 1e6


@dataclass(frozen=True, eq=False)
class Bounds:
    """
    Per-joint limits of an excitation trajectory, (n,) each, in joint units.

    ``lower`` < ``upper`` positions (m or rad), ``velocity`` > 0 (m/s or
    rad/s), ``acceleration`` > 0 (m/s² or rad/s²), all finite; ``names``
    say which joint a message is about.  Raises :class:`ConfigError`.
    """

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.names)
        object.__setattr__(self, 'names', tuple(self.names))
        for kind in ('lower', 'upper', 'velocity', 'acceleration'):
            values = np.array(getattr(self, kind), dtype=float)
            if values.shape != (n,):
                raise ConfigError(f'{kind} limits: expected {n} values, got shape '
                                  f'{values.shape}')
            values.setflags(write=False)
            object.__setattr__(self, kind, values)
        for i, name in enumerate(self.names):
            low, high = self.lower[i], self.upper[i]
            if not (math.isfinite(low) and math.isfinite(high)):
                raise ConfigError(f'joint {name!r} has no position limits')
            if not low < high:
                raise ConfigError(f'joint {name!r}: the position limits [{low:g}, {high:g}] '
                                  'leave no room to move')
            for kind in ('velocity', 'acceleration'):
                value = getattr(self, kind)[i]
                if not (math.isfinite(value) and value > 0):
                    raise ConfigError(f'joint {name!r}: the {kind} limit must be finite and '
                                      f'> 0, got {value:g}')

    @property
    def middle(self) -> np.ndarray:
        """Return the middle of the position limits (n,)."""
        return (self.lower + self.upper) / 2

    @property
    def half_range(self) -> np.ndarray:
        """Return half the range of the position limits (n,)."""
        return (self.upper - self.lower) / 2


@dataclass(frozen=True, eq=False)
class FourierTrajectory:
    """
    A finite Fourier series per joint (module docstring).

    ``frequency`` ω_f (rad/s); ``offset`` q0 (n,); ``a``, ``b`` (n, L), the
    coefficients of the velocity's cosines and sines (m/s or rad/s).
    """

    frequency: float
    offset: np.ndarray
    a: np.ndarray
    b: np.ndarray

    @property
    def period(self) -> float:
        """Return the period T = 2π/ω_f [s]."""
        return 2 * math.pi / self.frequency

    @property
    def harmonics(self) -> int:
        """Return the number of harmonics L."""
        return self.a.shape[1]

    @property
    def start(self) -> np.ndarray:
        """Return q(0) (n,), where the trajectory is at rest (when it keeps the constraints)."""
        return self.evaluate(np.zeros(1))[0][0]

    def evaluate(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return q, q̇, q̈ (N, n) at the times ``t`` (N,) [s], exact derivatives."""
        times = np.asarray(t, dtype=float).reshape(-1)
        order = np.arange(1, self.harmonics + 1)
        angle = self.frequency * np.outer(times, order)          # (N, L)
        sin, cos = np.sin(angle), np.cos(angle)
        scale = self.frequency * order
        q = self.offset + sin @ (self.a / scale).T - cos @ (self.b / scale).T
        qd = cos @ self.a.T + sin @ self.b.T
        qdd = -sin @ (self.a * scale).T + cos @ (self.b * scale).T
        return q, qd, qdd


def reference_scale(model: Any, base: BaseParameters, bounds: Bounds,
                    friction: bool = True) -> np.ndarray:
    """
    Return the RMS of each criterion column over random states within ``bounds``.

    :data:`REFERENCE_SAMPLES` states with q, q̇ and q̈ uniform within the
    position, velocity and acceleration bounds (seed
    :data:`REFERENCE_SEED`): the columns' scale that the criterion divides
    by, a property of the robot and the bounds only.
    """
    rng = np.random.default_rng(REFERENCE_SEED)
    size = (REFERENCE_SAMPLES, len(bounds.names))
    q = rng.uniform(bounds.lower, bounds.upper, size)
    qd = rng.uniform(-bounds.velocity, bounds.velocity, size)
    qdd = rng.uniform(-bounds.acceleration, bounds.acceleration, size)
    columns = _columns(model, base, q, qd, qdd, friction)
    scale = np.sqrt(np.mean(columns ** 2, axis=(0, 1)))
    return np.where(scale > 0, scale, 1.0)


def _columns(model: Any, base: BaseParameters, q: np.ndarray, qd: np.ndarray,
             qdd: np.ndarray, friction: bool) -> np.ndarray:
    """Return the criterion's columns (N, n, p): Y_b, and q̇_i, sign(q̇_i) with ``friction``."""
    y = base.columns(model.regressor(q, qd, qdd))
    if not friction:
        return y
    return np.concatenate([y, model.friction_regressor(qd)[..., :2 * model.dof]], axis=-1)


def condition_number(matrix: np.ndarray) -> float:
    """Return the 2-norm condition number of a stacked (rows, p) matrix (inf if singular)."""
    singular = np.linalg.svd(matrix, compute_uv=False)
    return float(singular[0] / singular[-1]) if singular[-1] > 0 else math.inf


class ExcitationProblem:
    """
    The optimisation of a :class:`FourierTrajectory` for one robot, bounds and period.

    ``model`` a RobotModel; ``start`` (n,) the rest configuration, inside the
    position bounds; ``period`` T [s] > 0; ``harmonics`` L ≥ 2; ``friction``:
    the criterion includes the viscous and Coulomb columns.  The optimiser's
    variables ``x`` are the null-space coordinates of the rest constraints
    (joint-major, for each joint the L − 1 of a then the L − 1 of b).
    Raises :class:`ConfigError` for bad arguments.
    """

    def __init__(self, model: Any, bounds: Bounds, start: ArrayLike, period: float,
                 harmonics: int = HARMONICS, friction: bool = True,
                 samples: int = SAMPLES) -> None:
        n = model.dof
        if len(bounds.names) != n:
            raise ConfigError(f'bounds for {len(bounds.names)} joints, the robot has {n}')
        if not (math.isfinite(period) and period > 0):
            raise ConfigError(f'the period must be > 0 s, got {period:g}')
        if isinstance(harmonics, bool) or not isinstance(harmonics, int) or harmonics < 2:
            raise ConfigError(f'the number of harmonics must be an integer >= 2, got '
                              f'{harmonics!r}')
        self.model = model
        self.bounds = bounds
        self.friction = friction
        self.harmonics = harmonics
        self.frequency = 2 * math.pi / period
        self.tightening = math.cos(math.pi / GRID_PER_HARMONIC)
        self.start = self._checked_start(start)
        self.base = base_parameters(model)
        self.scale = reference_scale(model, self.base, bounds, friction)
        order = np.arange(1, harmonics + 1)
        # null spaces of Σ a_l = 0 and Σ l·b_l = 0 (orthonormal bases, L × (L − 1))
        self._null_a = scipy.linalg.null_space(np.ones((1, harmonics)))
        self._null_b = scipy.linalg.null_space(order[None, :].astype(float))
        self.per_joint = 2 * (harmonics - 1)
        grid = np.arange(GRID_PER_HARMONIC * harmonics) * (period
                                                           / (GRID_PER_HARMONIC * harmonics))
        self._grid_basis = self._basis(grid)
        self._sample_basis = self._basis((np.arange(samples) + 0.5) * (period / samples))
        self.inequalities = self._inequalities()

    @property
    def variables(self) -> int:
        """Return the number of optimisation variables, n·2(L − 1)."""
        return self.model.dof * self.per_joint

    def _checked_start(self, start: ArrayLike) -> np.ndarray:
        bounds = self.bounds
        values = np.array(start, dtype=float)
        if values.shape != (len(bounds.names),) or not np.all(np.isfinite(values)):
            raise ConfigError(f'the start configuration must be {len(bounds.names)} finite '
                              f'values, got {np.shape(start)}')
        room = self.tightening * bounds.half_range
        for i, name in enumerate(bounds.names):
            if abs(values[i] - bounds.middle[i]) >= room[i]:
                raise ConfigError(
                    f'joint {name!r}: the start {values[i]:g} is not inside the position '
                    f'limits [{bounds.lower[i]:g}, {bounds.upper[i]:g}] (by at least '
                    f'{bounds.half_range[i] - room[i]:.3g})')
        return values

    def _basis(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (P, V, A) (N, 2(L − 1)): q − start, q̇, q̈ of one joint per coordinate."""
        order = np.arange(1, self.harmonics + 1)
        scale = self.frequency * order
        angle = self.frequency * np.outer(times, order)
        sin, cos = np.sin(angle), np.cos(angle)
        # q − start = Σ a_l/(ωl) sin + b_l/(ωl)(1 − cos); q̇ = Σ a_l cos + b_l sin
        position = np.hstack([(sin / scale) @ self._null_a, ((1 - cos) / scale) @ self._null_b])
        velocity = np.hstack([cos @ self._null_a, sin @ self._null_b])
        acceleration = np.hstack([(-sin * scale) @ self._null_a, (cos * scale) @ self._null_b])
        return position, velocity, acceleration

    def _inequalities(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (G, h): G·x ≤ h holds exactly when every limit holds at every instant."""
        n, k = self.model.dof, self.per_joint
        position, velocity, acceleration = self._grid_basis
        bounds, c = self.bounds, self.tightening
        blocks, limits = [], []
        for i in range(n):
            centre = self.start[i] - bounds.middle[i]
            room = c * bounds.half_range[i]
            rows = np.vstack([position, -position, velocity, -velocity,
                              acceleration, -acceleration])
            block = np.zeros((rows.shape[0], n * k))
            block[:, i * k:(i + 1) * k] = rows
            blocks.append(block)
            m = len(position)
            limits.append(np.concatenate([
                np.full(m, room - centre), np.full(m, room + centre),
                np.full(2 * m, c * bounds.velocity[i]),
                np.full(2 * m, c * bounds.acceleration[i])]))
        return np.vstack(blocks), np.concatenate(limits)

    def trajectory(self, x: ArrayLike) -> FourierTrajectory:
        """Return the :class:`FourierTrajectory` of coordinates ``x``."""
        values = np.asarray(x, dtype=float).reshape(self.model.dof, self.per_joint)
        half = self.harmonics - 1
        a = values[:, :half] @ self._null_a.T
        b = values[:, half:] @ self._null_b.T
        order = np.arange(1, self.harmonics + 1)
        offset = self.start + (b / (self.frequency * order)).sum(axis=1)
        return FourierTrajectory(self.frequency, offset, a, b)

    def feasible(self, x: ArrayLike) -> bool:
        """Whether coordinates ``x`` keep every limit at every instant."""
        g, h = self.inequalities
        return bool(np.all(g @ np.asarray(x, dtype=float) <= h))

    def largest_scale(self, x: ArrayLike) -> float:
        """
        Return about the largest s with s·x feasible (the motion about the start scaled by s).

        1e-9 below it, so that rounding leaves s·x feasible.
        """
        g, h = self.inequalities
        reach = g @ np.asarray(x, dtype=float)
        positive = reach > 0
        if not positive.any():
            return math.inf
        return float(np.min(h[positive] / reach[positive])) * (1 - 1e-9)

    def random(self, rng: np.random.Generator) -> np.ndarray:
        """Return a random multi-sine: standard normal coordinates scaled to reach the bounds."""
        x = rng.standard_normal(self.variables)
        return x * self.largest_scale(x)

    def matrix(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Return the criterion's scaled matrix W (N·n, p) of the states (N, n) each."""
        columns = _columns(self.model, self.base, q, qd, qdd, self.friction) / self.scale
        return columns.reshape(-1, columns.shape[-1])

    def condition(self, trajectory: FourierTrajectory, samples: int | None = None) -> float:
        """
        Return cond(W) of ``trajectory`` over one period.

        At the criterion's K samples, or at ``samples`` equispaced instants
        (e.g. one period at the CSV's rate).
        """
        if samples is None:
            period = 2 * math.pi / self.frequency
            times = (np.arange(len(self._sample_basis[0])) + 0.5) * (
                period / len(self._sample_basis[0]))
        else:
            times = np.arange(samples) * (trajectory.period / samples)
        return condition_number(self.matrix(*trajectory.evaluate(times)))

    def _states(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return q, q̇, q̈ (len(xs)·K, n) at the criterion samples of each coordinate row."""
        n, k = self.model.dof, self.per_joint
        position, velocity, acceleration = self._sample_basis
        coordinates = xs.reshape(len(xs), n, k)
        q = self.start + np.einsum('sk,mnk->msn', position, coordinates)
        qd = np.einsum('sk,mnk->msn', velocity, coordinates)
        qdd = np.einsum('sk,mnk->msn', acceleration, coordinates)
        return q.reshape(-1, n), qd.reshape(-1, n), qdd.reshape(-1, n)

    def log_condition(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """
        Return log cond(W) at the criterion samples for coordinates ``x``, and its gradient.

        cond(W)² is the ratio of the extreme eigenvalues λ of WᵀW, and to
        first order ∂(½·log λ)/∂x_j = (W·u)ᵀ(∂W/∂x_j·u)/λ, u the unit
        eigenvector of λ; ∂W/∂x_j by forward differences of the regressor,
        all of them in one batch.  A singular W gives a large finite value.
        """
        n = self.model.dof
        steps = STEP * np.maximum(1.0, np.abs(x))
        q, qd, qdd = self._states(np.vstack([x, x + np.diag(steps)]))
        y = self.model.regressor(q, qd, qdd)                       # (m·K, n, 10n)
        samples = len(self._sample_basis[0])
        w = self.matrix(q[:samples], qd[:samples], qdd[:samples])
        eigenvalues, vectors = np.linalg.eigh(w.T @ w)
        largest = eigenvalues[-1]
        smallest = max(eigenvalues[0], largest * 1e-32)
        extreme = vectors[:, [-1, 0]] / self.scale[:, None]         # (p, 2), unscaled columns
        rank = self.base.rank
        full = np.zeros((y.shape[-1], 2))
        full[self.base.independent] = extreme[:rank]
        reach = (y.reshape(-1, y.shape[-1]) @ full).reshape(*y.shape[:2], 2)   # W·u
        if self.friction:  # sign(q̇) is locally constant: that of the unperturbed samples
            sign = np.tile(np.sign(qd[:samples]), (len(x) + 1, 1))
            reach += (qd[..., None] * extreme[rank:rank + n]
                      + sign[..., None] * extreme[rank + n:])
        reach = reach.reshape(len(x) + 1, -1, 2)
        change = (reach[1:] - reach[0]) / steps[:, None, None]
        gradient = (np.einsum('mrk,rk->mk', change, reach[0])
                    / np.array([largest, smallest])) @ np.array([1.0, -1.0])
        return 0.5 * float(np.log(largest) - np.log(smallest)), gradient


@dataclass(frozen=True, eq=False)
class Excitation:
    """
    An optimised trajectory beside a random multi-sine of the same bounds.

    ``condition`` and ``baseline_condition`` are cond(W) at the criterion's
    samples; ``starts`` the random starts completed (of ``starts_planned``);
    ``out_of_time`` whether ``max_time`` ended the search; ``per_start`` the
    least cond(W) of each start run.
    """

    trajectory: FourierTrajectory
    condition: float
    baseline: FourierTrajectory
    baseline_condition: float
    starts: int
    starts_planned: int
    out_of_time: bool
    per_start: list[float] = field(default_factory=list)


class _OutOfTime(Exception):
    """The time budget ran out during an evaluation."""


class _Objective:
    """log cond(W) and its gradient, cached per point; the best feasible point is kept."""

    def __init__(self, problem: ExcitationProblem, deadline: float) -> None:
        self.problem = problem
        self.deadline = deadline
        self.best_x: np.ndarray | None = None
        self.best_value = math.inf
        self._cache: tuple[bytes, float, np.ndarray] | None = None

    def _evaluate(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        key = x.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        if self.best_x is not None and time.monotonic() > self.deadline:
            raise _OutOfTime()  # after the start: every start has a point
        value, gradient = self.problem.log_condition(x)
        if value < self.best_value and self.problem.feasible(x):
            self.best_value, self.best_x = value, x.copy()
        self._cache = (key, value, gradient)
        return value, gradient

    def value(self, x: np.ndarray) -> float:
        return self._evaluate(x)[0]

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self._evaluate(x)[1]


def optimise(problem: ExcitationProblem, seed: int = 0, starts: int = STARTS,
             iterations: int = ITERATIONS, max_time: float = MAX_TIME) -> Excitation:
    """
    Search the trajectory of least cond(W) within the bounds (module docstring).

    ``starts`` random starts of at most ``iterations`` SLSQP iterations each,
    within ``max_time`` seconds in all (the start in progress then ends at
    its best feasible point so far, at worst its random start).  With the
    same ``seed`` and budget the result is the same unless ``max_time`` cut
    the search.  Raises
    :class:`ExcitationError` if no trajectory excites every base parameter.
    """
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise ConfigError(f'starts must be an integer >= 1, got {starts!r}')
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ConfigError(f'iterations must be an integer >= 1, got {iterations!r}')
    if not max_time > 0:
        raise ConfigError(f'the time budget must be > 0 s, got {max_time:g}')
    deadline = time.monotonic() + max_time
    baseline = problem.random(np.random.default_rng([seed, 0]))
    g, h = problem.inequalities
    constraints = [{'type': 'ineq', 'fun': lambda x: h - g @ x, 'jac': lambda x: -g}]
    best_x, best_value = None, math.inf
    per_start: list[float] = []
    done, out_of_time = 0, False
    for k in range(starts):
        if k and time.monotonic() > deadline:
            out_of_time = True
            break
        objective = _Objective(problem, deadline)
        x0 = problem.random(np.random.default_rng([seed, k + 1]))
        try:
            objective.value(x0)
            result = scipy.optimize.minimize(
                objective.value, x0, jac=objective.gradient, method='SLSQP',
                constraints=constraints, options={'maxiter': iterations, 'ftol': 1e-7})
            end = result.x * min(1.0, problem.largest_scale(result.x))
            objective.value(end)
        except _OutOfTime:
            out_of_time = True
        if objective.best_x is not None and objective.best_value < best_value:
            best_x, best_value = objective.best_x, objective.best_value
        per_start.append(float(np.exp(objective.best_value)))
        if out_of_time:
            break
        done += 1
    trajectory = None if best_x is None else problem.trajectory(best_x)
    condition = math.inf if trajectory is None else problem.condition(trajectory)
    if trajectory is None or not condition < MAX_CONDITION:
        raise ExcitationError('no trajectory within the bounds excites every base parameter '
                              f'(condition number {condition:.3g}): widen the limits or '
                              'lengthen the period')
    baseline_trajectory = problem.trajectory(baseline)
    return Excitation(trajectory, condition, baseline_trajectory,
                      problem.condition(baseline_trajectory), done, starts, out_of_time,
                      per_start)


def check_samples(bounds: Bounds, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                  tolerance: float = 1e-9) -> list[str]:
    """Return what exceeds ``bounds`` in sampled states (N, n) each: a line per joint and kind."""
    problems = []
    for i, name in enumerate(bounds.names):
        if q[:, i].min() < bounds.lower[i] - tolerance or \
                q[:, i].max() > bounds.upper[i] + tolerance:
            problems.append(f'{name}: position outside [{bounds.lower[i]:g}, '
                            f'{bounds.upper[i]:g}]')
        for kind, values in (('velocity', qd), ('acceleration', qdd)):
            if np.abs(values[:, i]).max() > getattr(bounds, kind)[i] + tolerance:
                problems.append(f'{name}: {kind} above {getattr(bounds, kind)[i]:g}')
    return problems
