"""
The robot's dynamics from its equations: consistent inertial parameters and friction.

:func:`fit_dynamics` takes the window equations of one or more recordings
(:mod:`.equations`) and the nominal robot, and returns every body's 10
inertial parameters and every joint's viscous, Coulomb and offset friction:

1. The base parameters of the structure (:mod:`.base`, numerically from the
   stacked regressor) make the unconstrained problem full-rank: its
   weighted least squares gives the residuals, from which the noise σ_j of
   each joint's equations is estimated (twice: first with each joint's
   equations scaled by its torque's RMS, then weighted by 1/σ_j), and the
   standard errors σ̂²(AᵀWA)⁻¹ of the base parameters and the friction.
2. With those weights, :func:`.consistent.consistent_fit` solves for the
   full π (every body physically consistent) and the friction (viscous and
   Coulomb ≥ 0, the offsets of either sign), with the prior toward the
   nominal bodies for what the equations leave open.

A base parameter counts as identified when its standard error is at most
:data:`IDENTIFIED` of its size (the larger of its identified and nominal
values, and a floor of 1 % of the largest nominal value of its kind: mass,
first moment or inertia); the others come mostly from the prior.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..robot.inertial import PER_BODY
from .base import base_parameters, BaseParameters
from .consistent import consistent_fit, PRIOR_WEIGHT
from .equations import Equations

#: A base parameter whose standard error is at most this fraction of its size is identified.
IDENTIFIED = 0.1
#: Equations needed per unknown of the base problem.
ROWS_PER_UNKNOWN = 3
#: Usable windows each joint needs.
MIN_WINDOWS = 10
#: The noise σ_j assumed is at least this fraction of the RMS of joint j's torque (exact
#: data would otherwise weigh the equations so far above the prior that no solver sees it).
NOISE_FLOOR = 1e-3


@dataclass(frozen=True)
class DynamicsFit:
    """
    The identified parameters and what the equations said about them.

    ``inertial`` π (10·n,) and ``friction`` (3·n,: viscous, Coulomb, offset),
    as :attr:`RobotModel.inertial_parameters` and ``friction_parameters``;
    ``noise`` σ_j (n,) of each joint's window equations [N, N·m] (from the
    consistent fit's residuals); ``base`` the base parameters, with
    ``base_values`` β of the identified π, ``base_nominal`` β of the
    nominal π, ``base_errors`` their standard errors (data alone, the
    unconstrained weighted least squares; ``inf`` for a combination the
    motion does not excite) and ``identified`` which are (module docstring);
    ``friction_errors`` (3·n,); ``condition`` the condition number of the
    weighted base regressor with unit-norm columns (friction columns
    included); ``rows`` (n,) the equations per joint; ``solver`` and
    ``status`` of the consistent fit.
    """

    inertial: np.ndarray
    friction: np.ndarray
    noise: np.ndarray
    base: BaseParameters
    base_values: np.ndarray
    base_nominal: np.ndarray
    base_errors: np.ndarray
    identified: np.ndarray
    friction_errors: np.ndarray
    condition: float
    rows: np.ndarray
    solver: str
    status: str


def _noise(residual: np.ndarray, joint: np.ndarray, n: int, unknowns: int,
           floor: np.ndarray) -> np.ndarray:
    """Return σ_j of each joint's rows, corrected for the unknowns fitted, at least ``floor``."""
    rows = len(residual)
    correction = rows / max(rows - unknowns, 1)
    sums = np.bincount(joint, residual ** 2, minlength=n)
    counts = np.bincount(joint, minlength=n)
    return np.maximum(np.sqrt(correction * sums / np.maximum(counts, 1)), floor)


def _weighted_least_squares(a: np.ndarray, b: np.ndarray, weights: np.ndarray):
    """
    Return x, the unweighted residual, x's standard errors and the condition number.

    The standard errors are those of σ̂²(AᵀWA)⁺ (``inf`` along directions the
    rows do not determine); the condition number is of the weighted rows with
    unit-norm columns.
    """
    weighted = a * weights[:, None]
    scale = np.linalg.norm(weighted, axis=0)
    scale[scale == 0] = 1.0
    orthogonal, triangle = np.linalg.qr(weighted / scale)
    u, s, vt = np.linalg.svd(triangle)
    u = orthogonal @ u
    keep = s > 1e-10 * s[0]
    x = (vt[keep].T @ ((u[:, keep].T @ (b * weights)) / s[keep])) / scale
    residual = a @ x - b
    rows, unknowns = a.shape
    variance = float(np.sum((residual * weights) ** 2)) / max(rows - unknowns, 1)
    inverse = (vt[keep].T / s[keep] ** 2) @ vt[keep]
    covariance = variance * inverse / np.outer(scale, scale)
    errors = np.sqrt(np.diag(covariance))
    errors[np.abs(vt[~keep]).max(axis=0, initial=0.0) > 1e-6] = np.inf
    return x, residual, errors, float(s[0] / s[keep][-1]) if keep.all() else np.inf


def _sizes(base: BaseParameters, values: np.ndarray, nominal_beta: np.ndarray,
           nominal: np.ndarray) -> np.ndarray:
    """Return the size of each base parameter (module docstring)."""
    kind = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2, 2])
    per_body = np.abs(nominal.reshape(-1, PER_BODY))
    largest = [per_body[:, kind == k].max() for k in range(3)]
    floor = np.array([0.01 * largest[kind[i % PER_BODY]] for i in base.independent])
    return np.maximum.reduce([np.abs(values), np.abs(nominal_beta), floor])


def fit_dynamics(model: Any, equations: Equations, prior_weight: float = PRIOR_WEIGHT,
                 names: Sequence[str] | None = None) -> DynamicsFit:
    """
    Identify ``model``'s (a RobotModel's) inertial parameters and friction from ``equations``.

    The nominal π is ``model``'s own.  Raises ValueError naming the joint
    that never moves (fewer than :data:`MIN_WINDOWS` usable windows; the
    joint names ``names``, default the model's), or saying that there are
    too few equations for the unknowns (too little motion), or that the
    consistent fit was not solved.
    """
    n = model.dof
    names = list(names or model.joint_names)
    a, b, joint = equations.rows(joints=True)
    counts = np.bincount(joint, minlength=n)
    still = [names[j] for j in range(n) if counts[j] < MIN_WINDOWS]
    if still:
        raise ValueError(f'joint{"s" if len(still) > 1 else ""} {", ".join(still)} never '
                         f'move{"" if len(still) > 1 else "s"} enough: fewer than '
                         f'{MIN_WINDOWS} usable windows (windows with every sample faster '
                         f'than the minimum speed; {", ".join(map(str, counts))} per joint)')
    base = base_parameters(model)
    columns = np.concatenate([base.independent, PER_BODY * n + np.arange(3 * n)])
    unknowns = len(columns)
    if len(b) < ROWS_PER_UNKNOWN * unknowns:
        raise ValueError(f'too little motion: {len(b)} usable window equations for '
                         f'{unknowns} unknowns (base parameters and friction), need at least '
                         f'{ROWS_PER_UNKNOWN * unknowns}; record longer or faster')
    reduced = a[:, columns]
    spread = np.sqrt(np.bincount(joint, b ** 2, minlength=n) / counts)
    floor = NOISE_FLOOR * np.maximum(spread, 1e-6 * spread.max())
    weights = 1.0 / (floor / NOISE_FLOOR)[joint]
    for _ in range(2):
        _, residual, errors, condition = _weighted_least_squares(reduced, b, weights)
        weights = 1.0 / _noise(residual, joint, n, unknowns, floor)[joint]
    nominal = model.inertial_parameters
    viscous_coulomb = PER_BODY * n + np.arange(2 * n)
    solution = consistent_fit(a, b, weights, nominal, prior_weight, viscous_coulomb)
    inertial = solution.parameters[:PER_BODY * n]
    values, nominal_beta = base.values(inertial), base.values(nominal)
    base_errors = errors[:base.rank]
    identified = base_errors <= IDENTIFIED * _sizes(base, values, nominal_beta, nominal)
    return DynamicsFit(
        inertial=inertial, friction=solution.parameters[PER_BODY * n:],
        noise=_noise(solution.residual, joint, n, unknowns, 0.0), base=base,
        base_values=values, base_nominal=nominal_beta, base_errors=base_errors,
        identified=identified, friction_errors=errors[base.rank:], condition=condition,
        rows=counts, solver=solution.solver, status=solution.status)
