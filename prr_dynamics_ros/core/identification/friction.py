"""
Identification of joint friction from measured effort, by linear least squares.

Per joint, the part of the measured torque that the rigid-body model does
not explain is fitted with the friction model of :mod:`.chain`:

    τ_measured − τ_rigid-body = b·q̇ + c·sign(q̇) (+ o)

b the viscous coefficient (N·s/m or N·m·s/rad), c the Coulomb friction
(N or N·m) and o an optional constant offset (a torque sensor's bias).  Two
forms of the same fit, both ordinary least squares
(:func:`numpy.linalg.lstsq`) with standard errors σ̂²(AᵀA)⁻¹, σ̂² the
residual variance:

* :func:`fit_friction_windows` (what ``identify_friction`` uses) needs no q̈.
  It averages the equation over consecutive windows of ``window`` s: over a
  sample interval ∫B(q)q̈ dt = B̄·Δq̇ (B̄ the mean of both ends, as in the
  momentum observer of :mod:`.external`), and C(q, q̇)q̇ and G(q) need only
  q and q̇.  A smoothed q̈ cannot follow the steps that Coulomb friction puts
  into the true q̈ at every velocity reversal (of the joint and, through
  B(q), of the others), and the samples within the smoother's window of a
  reversal bias a per-sample fit: by up to 3 % on the viscous coefficients
  of the benchmark's UR5, and by up to 11 of its standard errors.  The
  windows remove that bias, and their residuals are close to independent, so
  the standard errors hold (benchmarks/bench_effort.py, doc/effort.md).
* :func:`fit_friction` fits sample by sample, given the residual; with
  residuals correlated over time (as filtered estimates are), its standard
  errors are a lower bound.

Samples slower than ``min_speed`` (and the windows holding one) are left
out, where sign(q̇) is ill-defined and stiction rules.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .windows import split_windows

#: Samples with |q̇| below this are not fitted [rad/s or m/s].
MIN_SPEED = 0.01
#: Default window of :func:`fit_friction_windows` [s].
WINDOW = 0.05


@dataclass(frozen=True)
class FrictionFit:
    """
    The friction of one joint and the quality of its fit.

    ``viscous``, ``coulomb``, ``offset`` and their standard errors
    ``*_error``; ``rms`` of the residual after the fit; ``r_squared`` of the
    fit to τ_measured − τ_rigid-body (per window for the windowed fit);
    ``samples`` used; ``windows`` used (0 for the per-sample fit).
    ``offset`` is 0 (error 0) when it was not fitted.
    """

    viscous: float
    coulomb: float
    offset: float
    viscous_error: float
    coulomb_error: float
    offset_error: float
    rms: float
    r_squared: float
    samples: int
    windows: int = 0


def _least_squares(joint: int, v: np.ndarray, s: np.ndarray, y: np.ndarray, offset: bool,
                   samples: int, windows: int | None) -> FrictionFit:
    """Fit y = b·v + c·s (+ o) for one joint; v, s: the q̇, sign(q̇) columns (or their means)."""
    columns = [v, s] + ([np.ones_like(v)] if offset else [])
    a = np.column_stack(columns)
    unknowns = a.shape[1]
    if len(y) <= unknowns:
        what = 'samples' if windows is None else 'windows'
        raise ValueError(f'joint {joint + 1}: {len(y)} usable {what}, need more than '
                         f'{unknowns}')
    if offset and (np.all(v > 0) or np.all(v < 0)):
        raise ValueError(f'joint {joint + 1} moved in one direction only: Coulomb friction '
                         'and an offset cannot be told apart')
    solution, _, rank, _ = np.linalg.lstsq(a, y, rcond=None)
    if rank < unknowns:
        raise ValueError(f'joint {joint + 1}: the motion does not separate viscous and '
                         'Coulomb friction (rank-deficient fit)')
    left = y - a @ solution
    variance = float(left @ left) / (len(y) - unknowns)
    errors = np.sqrt(np.diag(variance * np.linalg.inv(a.T @ a)))
    spread = float(np.sum((y - y.mean()) ** 2))
    return FrictionFit(
        viscous=float(solution[0]), coulomb=float(solution[1]),
        offset=float(solution[2]) if offset else 0.0,
        viscous_error=float(errors[0]), coulomb_error=float(errors[1]),
        offset_error=float(errors[2]) if offset else 0.0,
        rms=float(np.sqrt(np.mean(left ** 2))),
        r_squared=1.0 - float(left @ left) / spread if spread > 0 else 1.0,
        samples=int(samples), windows=int(windows or 0))


def fit_friction(qd: ArrayLike, residual: ArrayLike, offset: bool = False,
                 min_speed: float = MIN_SPEED) -> list[FrictionFit]:
    """
    Fit b, c (and o) per joint to ``residual`` = τ_measured − τ_rigid-body, sample by sample.

    ``qd`` and ``residual`` are (N, n) in joint order.  Raises ValueError
    when a joint has fewer usable samples than unknowns, or moved only one
    way (then viscous and Coulomb friction cannot be told apart from an
    offset).
    """
    qd = np.asarray(qd, dtype=float)
    residual = np.asarray(residual, dtype=float)
    if qd.shape != residual.shape or qd.ndim != 2:
        raise ValueError(f'qd and residual must both be (N, n), got {qd.shape} and '
                         f'{residual.shape}')
    fits = []
    for j in range(qd.shape[1]):
        moving = np.abs(qd[:, j]) >= min_speed
        v, y = qd[moving, j], residual[moving, j]
        fits.append(_least_squares(j, v, np.sign(v), y, offset, len(y), None))
    return fits


def fit_friction_windows(time: ArrayLike, qd: ArrayLike, mass_matrix: ArrayLike,
                         known: ArrayLike, offset: bool = False, min_speed: float = MIN_SPEED,
                         window: float = WINDOW, held: ArrayLike | None = None
                         ) -> list[FrictionFit]:
    """
    Fit b, c (and o) per joint to window means of τ_measured − τ_rigid-body, without q̈.

    ``time`` (N,) increasing [s]; ``qd`` (N, n) joint velocities (estimated
    or measured); ``mass_matrix`` (N, n, n) B(q); ``known`` (N, n) =
    τ_measured − C(q, q̇)q̇ − G(q), the torque that friction and inertia
    share.  Each window of ``window`` s (from the first sample) gives one
    equation per joint: the mean over its sample intervals of ``known`` (the
    trapezoid rule) minus Σ B̄·Δq̇ / (its duration) = b·mean(q̇) +
    c·mean(sign q̇) (+ o).  A window is left out for a joint when a sample in
    it is slower than ``min_speed``; a window is left out when it is less
    than 90 % covered or holds an interval longer than ``window`` (a gap).
    ``held`` (N, n), when given, is a further torque held from each sample
    to the next (a controller's torque command reported at its rate: on
    average it acts half a period after its stamp), integrated as such and
    added to ``known``.  Raises ValueError as :func:`fit_friction`, and for
    bad shapes or ``window`` ≤ 0.
    """
    t = np.asarray(time, dtype=float)
    qd = np.asarray(qd, dtype=float)
    mass = np.asarray(mass_matrix, dtype=float)
    known = np.asarray(known, dtype=float)
    if (qd.ndim != 2 or known.shape != qd.shape or t.shape != qd.shape[:1]
            or mass.shape != qd.shape + qd.shape[1:]):
        raise ValueError(f'need time (N,), qd and known (N, n), mass_matrix (N, n, n); got '
                         f'{t.shape}, {qd.shape}, {known.shape}, {mass.shape}')
    if held is not None and np.shape(held) != qd.shape:
        raise ValueError(f'held must be (N, n) as qd {qd.shape}, got {np.shape(held)}')
    if not window > 0:
        raise ValueError(f'window must be > 0, got {window:g}')
    count, n = qd.shape
    if count < 2:
        raise ValueError(f'need at least 2 samples, got {count}')
    dt = np.diff(t)
    # per interval: ∫known dt − ∫B q̈ dt, ∫q̇ dt, ∫sign(q̇) dt, and whether a sample is slow
    impulse = (0.5 * (known[1:] + known[:-1]) * dt[:, None]
               - np.einsum('kij,kj->ki', 0.5 * (mass[1:] + mass[:-1]), np.diff(qd, axis=0)))
    if held is not None:
        impulse += np.asarray(held, dtype=float)[:-1] * dt[:, None]
    travel = 0.5 * (qd[1:] + qd[:-1]) * dt[:, None]
    sign = np.sign(qd)
    dwell = 0.5 * (sign[1:] + sign[:-1]) * dt[:, None]
    slow = np.abs(qd) < min_speed
    slow = (slow[1:] | slow[:-1]).astype(float)
    windows = split_windows(t, window)
    starts, whole = windows.starts, windows.complete
    y, v, s = (windows.sums(x) / windows.duration[:, None] for x in (impulse, travel, dwell))
    lazy = windows.sums(slow) > 0
    counts = np.diff(np.append(starts, count - 1))
    fits = []
    for j in range(n):
        keep = whole & ~lazy[:, j]
        fits.append(_least_squares(j, v[keep, j], s[keep, j], y[keep, j], offset,
                                   int(counts[keep].sum()), int(keep.sum())))
    return fits
