"""
A payload on the tip link from measured effort: its mass, centre of mass and inertia.

The rest of the model is fixed.  The payload's 10 inertial parameters π_p
(:mod:`..robot.inertial`: [m, m·cx, m·cy, m·cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]
in the tip link frame, the inertia about its origin) enter the joint torques
through the tip body's columns of the regressor, the last 10:

    τ_measured − τ_model = Y_tip(q, q̇, q̈)·(π_p − π_current) (+ noise, model errors)

with τ_model the model's rigid-body and friction torque with its current
payload π_current (none, or what a params file or the node has), so that the
fit gives the whole payload, replacing the current one.  The equation is
averaged over windows of ``window`` s (:mod:`.windows`: the inertia term as
B̄·Δq̇, no q̈), the model evaluated on a grid of ``step`` s within each
window and the measured effort and friction sample by sample.  Each joint's
rows are weighted by the inverse RMS of its residual (a first, unweighted
fit), and the standard errors come from the covariance σ̂²(AᵀA)⁻¹ of the
weighted windows (their residuals are close to independent, as the friction
fit's).

What a motion determines (:func:`fit_payload`): a static pose gives the mass
and m·c perpendicular to gravity only; poses of several orientations give
the whole centre of mass; the inertia needs angular accelerations and
velocities of the tip.  So the fit is, in order:

1. all 10 parameters, when the standard errors of the mass, the centre of
   mass and the inertia about it are within :data:`MASS_ERROR`,
   :data:`COM_ERROR` and :data:`INERTIA_ERROR`; the inertia about the
   centre of mass of a fit that is not physically consistent is replaced by
   the nearest consistent one (its principal moments moved; the mass and
   centre of mass, determined, kept);
2. when only the inertia is not determined, the mass and centre of mass of
   that fit with the inertia 0 (a point mass): fitting a point mass instead
   would take the torques of an inertia the motion excites a little into the
   mass and centre of mass (on the benchmark's 3 kg UR5 payload with the
   live q̇: −1.8 % and 3 mm, against −0.1 % and 0.1 mm);
3. else, when the 10-parameter fit does not determine the mass and centre
   of mass, those of a point mass (the inertia's columns left out: a slow
   motion), when their errors are within the limits;
4. else :class:`IdentificationError` naming what the motion did not
   determine (the mass, the centre of mass along which tip-frame axes).
   In cases 2 and 3 the result says that the inertia was not determined.

A mass within 3 standard errors of 0 is no payload (a massless result).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import IdentificationError
from ..robot import inertial
from ..robot.chain import Link
from .windows import split_windows, window_means, window_points

#: Window of the averaged equations [s] (as the friction fit's).
WINDOW = 0.05
#: Grid of the model's evaluations within a window [s] (0: every sample).
STEP = 0.005
#: Largest standard error of a determined mass, relative to the mass (and at least MASS_FLOOR).
MASS_ERROR = 0.01
#: [kg] a mass whose standard error is at most this is determined, however small it is.
MASS_FLOOR = 0.005
#: [m] largest standard error of a determined coordinate of the centre of mass.
COM_ERROR = 0.003
#: [kg·m²] largest standard error of a determined entry of the inertia about the centre of mass
#: (such an error costs under 0.01 N·m at 5 rad/s² of the tip).
INERTIA_ERROR = 1e-3
#: [kg·m²] smallest principal moment of a fitted inertia (the parameters need it > 0).
INERTIA_FLOOR = 1e-7
#: Singular values of the (column-scaled) fit below this fraction of the largest are zero
#: (the fit is made from the normal equations: their rounding is about 1e-8 of it).
RANK_TOLERANCE = 1e-6
#: Joints whose residual RMS is below this fraction of the largest get its weight.
WEIGHT_FLOOR = 1e-3
#: Fewest complete windows of a fit.
MIN_WINDOWS = 10
AXES = 'xyz'


@dataclass(frozen=True)
class PayloadEquations:
    """
    The window-averaged payload equations of a recording, per window and joint.

    ``regressor`` (W, n, 10): the mean of Y_tip over each complete window;
    ``target`` (W, n) [N or N·m]: the mean of τ_measured − τ_model +
    Y_tip·π_current, what the payload alone should give; ``samples``: the
    samples of those windows.
    """

    regressor: np.ndarray
    target: np.ndarray
    samples: int

    @property
    def windows(self) -> int:
        """Return the number of windows."""
        return len(self.target)


@dataclass(frozen=True)
class PayloadFit:
    """
    A payload fitted to measured effort, in the tip link frame.

    ``mass`` [kg], ``com`` (3,) [m], ``inertia`` (3, 3) [kg·m²] about the
    centre of mass (zeros for a point mass); ``parameters`` (10,) its π;
    ``mass_error``, ``com_error`` (3,), ``inertia_error`` (6, as
    :meth:`inertia_values`; NaN when not fitted): standard errors;
    ``fitted``: ``'full'`` (all 10), ``'point mass'`` (the inertia not
    determined by the motion: see ``note``) or ``'none'`` (no payload);
    ``note``: what was not determined, or that the fit was made consistent;
    ``rms`` (n,): RMS of the window residuals per joint [N or N·m];
    ``windows`` and ``samples`` used.
    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray
    parameters: np.ndarray
    mass_error: float
    com_error: np.ndarray
    inertia_error: np.ndarray
    fitted: str
    note: str
    rms: np.ndarray
    windows: int
    samples: int

    @property
    def link(self) -> Link:
        """Return the payload as a :class:`Link` (what ``with_payload`` takes)."""
        return Link(self.mass, self.com, self.inertia)

    def inertia_values(self) -> list[float]:
        """Return the inertia about the centre of mass as [ixx, ixy, ixz, iyy, iyz, izz]."""
        i = self.inertia
        return [float(i[0, 0]), float(i[0, 1]), float(i[0, 2]), float(i[1, 1]),
                float(i[1, 2]), float(i[2, 2])]

    def parameter_values(self, digits: int = 6) -> dict[str, Any]:
        """Return the node's ``payload.*`` parameters of this fit (rounded to ``digits``)."""
        return {'payload.mass': round(self.mass, digits),
                'payload.com': [round(float(c), digits) for c in self.com],
                'payload.inertia': [round(v, max(digits, 9)) for v in self.inertia_values()]}

    def describe(self) -> str:
        """Say what was fitted, with standard errors, in a few lines."""
        if self.fitted == 'none':
            return f'no payload: {self.note}'
        com = ', '.join(f'{c:.4f} ± {e:.2g}' for c, e in zip(self.com, self.com_error))
        lines = [f'payload mass {self.mass:.4g} ± {self.mass_error:.2g} kg, centre of mass '
                 f'[{com}] m in the tip link frame']
        if self.fitted == 'full':
            values = ', '.join(f'{v:.3g} ± {e:.2g}'
                               for v, e in zip(self.inertia_values(), self.inertia_error))
            lines.append(f'inertia about the centre of mass [ixx, ixy, ixz, iyy, iyz, izz] '
                         f'= [{values}] kg·m²')
        else:
            lines.append('inertia 0 (a point mass)')
        if self.note:
            lines.append(self.note)
        lines.append(f'{self.windows} windows of {self.samples} samples; residual RMS per joint '
                     f'[{", ".join(f"{r:.3g}" for r in self.rms)}]')
        return '\n'.join(lines)


def payload_equations(model: Any, time: ArrayLike, q: ArrayLike, qd: ArrayLike,
                      measured: ArrayLike, current: Link | None = None,
                      window: float = WINDOW, step: float = STEP) -> PayloadEquations:
    """
    Return the window-averaged payload equations of a recording.

    ``model``: the robot (a RobotModel) with its current payload ``current``
    (a :class:`Link` in the tip link frame; ``None``: none); ``time`` (N,)
    [s], increasing; ``q``, ``qd`` (N, n) positions and velocities
    (estimated or measured); ``measured`` (N, n) the measured total joint
    torque [N or N·m].  Complete windows only (:func:`.windows.split_windows`).
    Raises :class:`IdentificationError` for bad shapes or values, or fewer
    than :data:`MIN_WINDOWS` complete windows.
    """
    t = np.asarray(time, dtype=float)
    q, qd, tau = (np.asarray(a, dtype=float) for a in (q, qd, measured))
    n = model.dof
    if t.ndim != 1 or any(a.shape != (len(t), n) for a in (q, qd, tau)):
        raise IdentificationError(
            f'need time (N,) and q, qd, effort (N, {n}); got {t.shape}, {q.shape}, '
            f'{qd.shape}, {tau.shape}')
    if not all(np.all(np.isfinite(a)) for a in (t, q, qd, tau)):
        raise IdentificationError('the samples must be finite')
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        raise IdentificationError('the sample times must increase')
    if len(t) < 2:
        raise IdentificationError(f'{len(t)} samples with efforts: too few to fit a payload')
    try:
        windows = split_windows(t, window)
    except ValueError as error:
        raise IdentificationError(str(error)) from None
    complete = windows.complete
    if complete.sum() < MIN_WINDOWS:
        raise IdentificationError(
            f'{int(complete.sum())} complete windows of {window:g} s (need {MIN_WINDOWS}): '
            f'record longer, without gaps')
    points = window_points(windows, t, qd, step, only=complete)
    friction = model.friction_parameters
    friction = (friction[:n] * qd + friction[n:2 * n] * np.sign(qd) + friction[2 * n:])
    measured_mean = window_means(windows, t, tau - friction)[complete]
    s = points.sample
    dynamics = model.inverse_dynamics(q[s], qd[s], points.acceleration)
    rigid = points.means(windows, np.asarray(dynamics.torque - dynamics.friction))[complete]
    tip = model.regressor(q[s], qd[s], points.acceleration)[:, :, -inertial.PER_BODY:]
    regressor = points.means(windows, tip)[complete]
    present = np.zeros(inertial.PER_BODY) if current is None else inertial.link_parameters(
        current)
    target = measured_mean - rigid + np.einsum('wjk,k->wj', regressor, present)
    counts = np.diff(np.append(windows.starts, len(t) - 1))
    return PayloadEquations(regressor, target, int(counts[complete].sum()))


def _com_and_inertia(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the centre of mass and the inertia about it of π (mass > 0)."""
    com = p[1:4] / p[0]
    origin = inertial.inertia_about_origin(p)
    return com, origin - p[0] * (float(com @ com) * np.eye(3) - np.outer(com, com))


def _central_gradients(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the gradients (3, 10) of the centre of mass and (6, 10) of I_C by π."""
    m, h = p[0], p[1:4]
    com = np.zeros((3, 10))
    com[:, 0] = -h / m ** 2
    com[:, 1:4] = np.eye(3) / m
    # I_C = I_O − (|h|² 1 − h hᵀ)/m, entries in the order of inertia_values
    entries = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    origin_column = {(0, 0): 4, (0, 1): 5, (1, 1): 6, (0, 2): 7, (1, 2): 8, (2, 2): 9}
    shift = float(h @ h) * np.eye(3) - np.outer(h, h)
    inertia = np.zeros((6, 10))
    for row, (a, b) in enumerate(entries):
        inertia[row, origin_column[(a, b)]] = 1.0
        inertia[row, 0] = shift[a, b] / m ** 2
        for k in range(3):
            d = ((2 * h[k] if a == b else 0.0) - (h[b] if a == k else 0.0)
                 - (h[a] if b == k else 0.0))
            inertia[row, 1 + k] = -d / m
    return com, inertia


@dataclass(frozen=True)
class _Normal:
    """
    A least-squares problem |A·x − y|² in normal form: G = AᵀA, b = Aᵀy, yᵀy and rows.

    Made with :func:`numpy.einsum` (plain loops): a threaded BLAS takes tens
    of ms on these tall, thin matrices when the machine is busy, a few tenths
    of a ms here.
    """

    gram: np.ndarray
    b: np.ndarray
    yy: float
    rows: int

    @classmethod
    def of(cls, a: np.ndarray, y: np.ndarray) -> '_Normal':
        """Return the normal form of rows ``a`` (M, P) and ``y`` (M,)."""
        return cls(np.einsum('ij,ik->jk', a, a), np.einsum('ij,i->j', a, y),
                   float(np.einsum('i,i->', y, y)), len(y))

    def squares(self, x: np.ndarray) -> float:
        """Return |A·x − y|²."""
        return max(float(x @ self.gram @ x - 2 * self.b @ x + self.yy), 0.0)

    def columns(self, keep: slice) -> '_Normal':
        """Return the problem in the unknowns ``keep`` only (the others held at 0)."""
        return _Normal(self.gram[keep, keep], self.b[keep], self.yy, self.rows)


def _solve(normal: _Normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Solve a least-squares problem, column-scaled; return x, its covariance basis, its null space.

    The covariance of x is σ̂²·``basis``·basisᵀ on the determined
    directions; ``null`` (P, k) spans the undetermined ones (singular values
    below :data:`RANK_TOLERANCE` of the largest).
    """
    scale = np.sqrt(np.diag(normal.gram)).copy()
    scale[scale == 0] = 1.0
    values, vectors = np.linalg.eigh(normal.gram / np.outer(scale, scale))
    top = max(float(values.max()), 0.0) if values.size else 0.0
    kept = values > (RANK_TOLERANCE ** 2) * top if top > 0 else np.zeros(len(values), bool)
    v, value = vectors[:, kept], values[kept]
    solution = v @ ((v.T @ (normal.b / scale)) / value) / scale
    basis = (v / np.sqrt(value)) / scale[:, None]
    null = vectors[:, ~kept] / scale[:, None]
    return solution, basis, null


def _errors(gradients: np.ndarray, basis: np.ndarray, null: np.ndarray,
            variance: float) -> np.ndarray:
    """Return the standard errors of linear functionals (rows of ``gradients``) of π."""
    errors = np.sqrt(variance * np.sum((gradients @ basis) ** 2, axis=1))
    if null.shape[1]:
        unit = null / np.linalg.norm(null, axis=0)
        reach = np.linalg.norm(gradients @ unit, axis=1)
        size = np.linalg.norm(gradients, axis=1)
        errors[reach > 1e-6 * np.maximum(size, 1e-300)] = np.inf
    return errors


def _consistent_inertia(central: np.ndarray) -> np.ndarray:
    """
    Return the consistent inertia about the centre of mass nearest ``central`` (3, 3).

    Its principal axes kept, its principal moments moved (the nearest point,
    by alternating projections) to at least :data:`INERTIA_FLOOR` and to the
    triangle inequalities: the inertia of some body, with the positive
    definite tensor the parameters need.
    """
    moments, axes = np.linalg.eigh(0.5 * (central + central.T))    # ascending
    for _ in range(20):
        moments = np.maximum(moments, INERTIA_FLOOR)
        excess = moments[2] - moments[0] - moments[1]
        if excess <= 1e-12 * moments[2]:
            break
        moments = moments + excess / 3 * np.array([1.0, 1.0, -1.0])   # the order is kept
    return (axes * moments) @ axes.T


def _definite(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the centre of mass, the consistent inertia about it and their π."""
    com, central = _com_and_inertia(p)
    central = _consistent_inertia(central)
    return com, central, inertial.link_parameters(Link(p[0], com, central))


def _point_mass(p: np.ndarray) -> np.ndarray:
    """Return π (10,) of a point mass from [m, cx, cy, cz]."""
    return inertial.link_parameters(Link(p[0], p[1:4], np.zeros((3, 3))))


def _residuals(equations: PayloadEquations, p: np.ndarray) -> np.ndarray:
    """Return target − regressor·π (W, n) of π ``p``."""
    return equations.target - np.einsum('wjk,k->wj', equations.regressor, p)


def _weighted(equations: PayloadEquations) -> _Normal:
    """Weight each joint's rows by the inverse RMS of its residual after an unweighted fit."""
    windows, n, _ = equations.regressor.shape
    a = equations.regressor.reshape(windows * n, -1)
    y = equations.target.reshape(-1)
    solution, _, _ = _solve(_Normal.of(a, y))
    rms = np.sqrt(np.mean(_residuals(equations, solution) ** 2, axis=0))
    rms = np.maximum(rms, WEIGHT_FLOOR * max(float(rms.max()), 1e-300))
    weights = np.tile(1.0 / rms, windows)
    return _Normal.of(a * weights[:, None], y * weights)


def _undetermined(mass_ok: bool, com_ok: np.ndarray) -> str:
    """Name what a fit did not determine: the mass, the centre of mass along some axes."""
    parts = [] if mass_ok else ['the mass']
    if not com_ok.all():
        axes = ', '.join(AXES[k] for k in np.flatnonzero(~com_ok))
        parts.append(f'the centre of mass along {axes} (tip link frame)')
    return ' and '.join(parts)


def _mass_verdict(mass: float, error: float) -> str:
    """
    Say what a fitted mass is: ``undetermined``, ``none`` (0) or ``positive``.

    Raises :class:`IdentificationError` for a negative mass.
    """
    if not error <= max(MASS_ERROR * abs(mass), MASS_FLOOR):
        return 'undetermined'
    if abs(mass) <= 3 * error:
        return 'none'
    if mass < 0:
        raise IdentificationError(
            f'the fitted payload mass is negative ({mass:.3g} ± {error:.2g} kg): the model '
            f'(the tip link, friction, effort_kind) does not match the robot')
    return 'positive'


def _no_payload(equations: PayloadEquations, mass: float, error: float) -> PayloadFit:
    """Return the fit of no payload: the fitted ``mass`` is within 3 standard errors of 0."""
    return _fit(equations, np.zeros(inertial.PER_BODY), error, np.full(3, np.nan),
                np.full(6, np.nan), 'none', f'the fitted mass {mass:.3g} ± {error:.2g} kg is '
                f'within 3 standard errors of 0')


def fit_payload(equations: PayloadEquations) -> PayloadFit:
    """
    Fit the payload to its window equations (module docstring: full, point mass, or refused).

    Raises :class:`IdentificationError` naming what the motion does not
    determine, or for a mass that is negative beyond its errors (a model
    that does not match the robot).
    """
    if equations.windows < MIN_WINDOWS:
        raise IdentificationError(f'{equations.windows} windows (need {MIN_WINDOWS})')
    w = _weighted(equations)
    solution, basis, null = _solve(w)
    variance = w.squares(solution) / max(w.rows - inertial.PER_BODY, 1)
    mass = float(solution[0])
    mass_error = float(_errors(np.eye(inertial.PER_BODY)[:1], basis, null, variance)[0])
    verdict = _mass_verdict(mass, mass_error)
    if verdict == 'none':
        return _no_payload(equations, mass, mass_error)
    if verdict == 'positive':
        com_gradient, inertia_gradient = _central_gradients(solution)
        com_error = _errors(com_gradient, basis, null, variance)
        inertia_error = _errors(inertia_gradient, basis, null, variance)
        if np.all(com_error <= COM_ERROR):
            if np.all(inertia_error <= INERTIA_ERROR):
                note = ''
                if inertial.inconsistency(solution) is not None:
                    note = ('the least-squares fit was not physically consistent: its inertia '
                            'about the centre of mass is the nearest consistent one')
                return _fit(equations, solution, mass_error, com_error, inertia_error, 'full',
                            note)
            # the mass and centre of mass of the 10-parameter fit: a point-mass fit would
            # take what the inertia does to the torques, partly excited, into them
            return _fit(equations, _point_mass(np.array([mass, *(solution[1:4] / mass)])),
                        mass_error, com_error, np.full(6, np.nan), 'point mass',
                        f'the motion does not determine the inertia (standard errors up to '
                        f'{np.max(inertia_error):.2g} kg·m², limit {INERTIA_ERROR:g}): the mass '
                        f'and centre of mass of the fit of all 10 parameters, the inertia 0 '
                        f'(a point mass)')
    return _point_mass_fit(equations, w, solution)


def _point_mass_fit(equations: PayloadEquations, w: _Normal, linear: np.ndarray
                    ) -> PayloadFit:
    """
    Fit [m, c] of a point mass, the 10-parameter fit not determining them; else refuse.

    For motions that barely excite the inertia (slow ones): its columns
    dropped, the mass and centre of mass may be determined.  The point mass's
    own inertia about the tip frame origin, m(|c|²·1 − c·cᵀ), is held from
    one linear fit of [m, m·c] to the next until they agree (a fixed point,
    quick where the inertia's columns are barely excited).
    """
    columns = slice(0, 4)
    four = w.columns(columns)
    coupling = w.gram[columns, 4:]
    x = np.array([float(linear[0]), 0.0, 0.0, 0.0])
    basis = null = np.zeros((4, 0))
    for _ in range(50):
        held = _point_mass(np.array([x[0], *(x[1:4] / x[0])]))[4:] if x[0] > 0 else np.zeros(6)
        previous = x
        x, basis, null = _solve(_Normal(four.gram, four.b - coupling @ held, w.yy, w.rows))
        if not x[0] > 0 or np.allclose(x, previous, rtol=1e-10, atol=1e-12):
            break
    mass = float(x[0])
    p = _point_mass(np.array([mass, *(x[1:4] / mass)])) if mass > 0 else np.zeros(10)
    variance = w.squares(p) / max(w.rows - 4, 1)
    mass_error = float(_errors(np.eye(4)[:1], basis, null, variance)[0])
    verdict = _mass_verdict(mass, mass_error)
    if verdict == 'none':
        return _no_payload(equations, mass, mass_error)
    com_error = (_errors(_central_gradients(p)[0][:, columns], basis, null, variance)
                 if mass > 0 else np.full(3, np.inf))
    mass_ok, com_ok = verdict == 'positive', com_error <= COM_ERROR
    if not (mass_ok and com_ok.all()):
        limits = (f'standard errors: mass {mass_error:.2g} kg (limit '
                  f'{max(MASS_ERROR * abs(mass), MASS_FLOOR):.2g}), centre of mass '
                  f'[{", ".join(f"{e:.2g}" for e in com_error)}] m (limit {COM_ERROR:g})')
        raise IdentificationError(
            f'the motion does not determine {_undetermined(mass_ok, com_ok)} of the payload, '
            f'nor its inertia ({limits}): move the tip through several orientations, with '
            f'accelerations')
    return _fit(equations, p, mass_error, com_error, np.full(6, np.nan), 'point mass',
                'the motion does not determine the inertia: a point mass, its mass and centre '
                'of mass fitted')


def _fit(equations: PayloadEquations, p: np.ndarray, mass_error: float,
         com_error: np.ndarray, inertia_error: np.ndarray, fitted: str, note: str
         ) -> PayloadFit:
    """Return the :class:`PayloadFit` of π ``p`` with its errors and residuals."""
    rms = np.sqrt(np.mean(_residuals(equations, p) ** 2, axis=0))
    if fitted == 'none':
        com, central, p = np.zeros(3), np.zeros((3, 3)), np.zeros(inertial.PER_BODY)
    elif fitted == 'point mass':
        com, central = p[1:4] / p[0], np.zeros((3, 3))
    else:
        com, central, p = _definite(p)
    return PayloadFit(float(p[0]), com, central, p, float(mass_error), np.asarray(com_error),
                      np.asarray(inertia_error), fitted, note, rms, equations.windows,
                      equations.samples)


def identify_payload(model: Any, time: ArrayLike, q: ArrayLike, qd: ArrayLike,
                     measured: ArrayLike, current: Link | None = None,
                     window: float = WINDOW, step: float = STEP) -> PayloadFit:
    """Fit the payload of a recording: :func:`payload_equations`, then :func:`fit_payload`."""
    return fit_payload(payload_equations(model, time, q, qd, measured, current, window, step))
