"""
Physically consistent least squares: inertial parameters that some body could have.

:func:`consistent_fit` solves, for x = [π (10 per body), then any other
linear parameters (friction)],

    minimise  Σ_r (w_r·(a_r·x − b_r))² + γ·Σ_i d(J_i(π_i), J_i⁰)
    subject to  J_i(π_i) ⪰ ε_i·1 (every body),  x_k ≥ 0 (k in ``nonnegative``)

J_i the 4×4 pseudo-inertia of body i (:func:`..robot.inertial.pseudo_inertia`):
J ≻ 0 is a positive mass whose inertia about its centre of mass is positive
definite with the triangle inequalities (Wensing, Kim and Slotine, RA-L 2018).
d is the log-determinant (Bregman) divergence of the pseudo-inertias,
d(J, J⁰) = −log det(J⁰⁻¹J) + tr(J⁰⁻¹J) − 4 (Lee, Wensing and Park, *Geometric
robot dynamic identification*, T-RO 2020): the prior, which pulls what the
equations cannot determine (the parameters outside the base parameters, and
the base parameters the motion does not excite) toward the nominal bodies
J⁰ and is blind to units and to the size of a body.  With the equations
weighted to unit noise, γ reads as a prior standard deviation of about
1/√γ relative to the nominal body in each direction it has; the equations
then overrule it wherever they determine the parameters better than that.

The problem is convex (a semidefinite programme with exponential cones);
cvxpy (imported when first used: it takes most of a second) hands it to
Clarabel, or to SCS when Clarabel fails.  The equations enter only through
the triangular factor of their QR decomposition (P×P for P unknowns), so
the cost does not grow with the recording.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..robot.inertial import inconsistency, PER_BODY, pseudo_inertia

#: Default weight γ of the prior.
PRIOR_WEIGHT = 1.0
#: The smallest eigenvalue each J_i may have, relative to the largest of its nominal J⁰.
MARGIN = 1e-6
#: The nominal J⁰'s eigenvalues are raised to at least this fraction of its largest (a
#: nominal body on the boundary, e.g. a point mass, or a URDF inertia that breaks the
#: triangle inequality, still gives a prior).
PRIOR_FLOOR = 1e-4
#: Mass [kg] of the prior of a massless nominal body: a 5 cm sphere of it at the frame origin.
MASSLESS_PRIOR = 1e-3
SOLVERS = ('CLARABEL', 'SCS')
#: The 4×4 pseudo-inertia of each unit parameter: J(π) = Σ_k π_k·E_k.
_BASIS = np.array([pseudo_inertia(np.eye(PER_BODY)[k]) for k in range(PER_BODY)])


@dataclass(frozen=True)
class ConsistentSolution:
    """
    The solution x of :func:`consistent_fit`, its fit and the solver's word.

    ``residual`` (M,) the unweighted a·x − b; ``solver`` the solver that
    solved it and ``status`` its status (``optimal`` or ``optimal_inaccurate``).
    """

    parameters: np.ndarray
    residual: np.ndarray
    solver: str
    status: str


def prior_pseudo_inertia(parameters: ArrayLike) -> np.ndarray:
    """
    Return the nominal pseudo-inertia J⁰ of one body's 10 parameters, made positive definite.

    Its eigenvalues below :data:`PRIOR_FLOOR` of the largest are raised to
    that; a massless body becomes :data:`MASSLESS_PRIOR` kg spread over a
    5 cm sphere.
    """
    p = np.asarray(parameters, dtype=float)
    if not p[0] > 0:
        radius = 0.05
        second = MASSLESS_PRIOR * radius ** 2 / 5.0     # ∫x² dm of a solid sphere
        return np.diag([second, second, second, MASSLESS_PRIOR])
    values, vectors = np.linalg.eigh(pseudo_inertia(p))
    values = np.maximum(values, PRIOR_FLOOR * values.max())
    return (vectors * values) @ vectors.T


def _body_scale(prior: np.ndarray) -> np.ndarray:
    """Return the size of each of a body's 10 parameters: m, m·ℓ, m·ℓ² of its prior J⁰."""
    mass = prior[3, 3]
    length = np.sqrt(np.trace(prior[:3, :3]) / mass)
    return mass * length ** np.array([0, 1, 1, 1, 2, 2, 2, 2, 2, 2])


def _pseudo_inertia_expression(x, body: int):
    """Return J (4×4 cvxpy expression) of body ``body``'s parameters in ``x``."""
    import cvxpy as cp

    terms = x[PER_BODY * body:PER_BODY * (body + 1)]
    matrix = sum(terms[k] * _BASIS[k] for k in range(PER_BODY))
    return cp.Constant(0.5) * (matrix + matrix.T)


def consistent_fit(a: ArrayLike, b: ArrayLike, weights: ArrayLike, nominal: ArrayLike,
                   prior_weight: float = PRIOR_WEIGHT, nonnegative: Sequence[int] = (),
                   ) -> ConsistentSolution:
    """
    Solve the consistent least squares of the module docstring.

    ``a`` (M, P) the equations' rows, the first 10·B columns those of B
    bodies' π, the others further parameters (e.g. friction); ``b`` (M,) the
    measured torques; ``weights`` (M,) w_r (1/σ of each row's noise);
    ``nominal`` (10·B,) the prior bodies π⁰; ``prior_weight`` γ ≥ 0;
    ``nonnegative`` indices of x held ≥ 0 (viscous and Coulomb friction).
    Returns x with every body physically consistent
    (:func:`..robot.inertial.inconsistency` is ``None`` for each).  Raises
    ValueError for bad shapes or weights, and when no solver solves the problem.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    w = np.asarray(weights, dtype=float)
    nominal = np.asarray(nominal, dtype=float)
    if a.ndim != 2 or b.shape != a.shape[:1] or w.shape != b.shape:
        raise ValueError(f'need a (M, P), b and weights (M,); got {a.shape}, {b.shape}, '
                         f'{w.shape}')
    bodies, extra = divmod(len(nominal), PER_BODY)
    if extra or len(nominal) > a.shape[1]:
        raise ValueError(f'nominal must hold 10 values per body, at most {a.shape[1]}; got '
                         f'{len(nominal)}')
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(w))
            and np.all(w > 0)):
        raise ValueError('the equations must be finite and the weights > 0')
    if not prior_weight >= 0:
        raise ValueError(f'prior_weight must be >= 0, got {prior_weight!r}')
    import cvxpy as cp

    unknowns = a.shape[1]
    weighted, target = a * w[:, None], b * w
    _, r = np.linalg.qr(np.column_stack([weighted, target]), mode='reduced')
    priors = [prior_pseudo_inertia(nominal[PER_BODY * i:PER_BODY * (i + 1)])
              for i in range(bodies)]
    # x = scale·y with y of order 1: the bodies' parameters scaled by their prior's size,
    # the others by the size of their columns (a unit noise in the weighted equations)
    norms = np.linalg.norm(weighted[:, PER_BODY * bodies:], axis=0)
    scale = np.concatenate([*(_body_scale(prior) for prior in priors),
                            1.0 / np.where(norms > 0, norms, 1.0)])
    y = cp.Variable(unknowns)
    x = cp.multiply(scale, y)
    objective = cp.sum_squares((r[:unknowns, :unknowns] * scale) @ y - r[:unknowns, unknowns])
    constraints = []
    for i, prior in enumerate(priors):
        j = _pseudo_inertia_expression(x, i)
        margin = MARGIN * float(np.linalg.eigvalsh(prior).max())
        constraints.append(j >> margin * np.eye(4))
        if prior_weight > 0:
            inverse = np.linalg.inv(prior)
            objective += prior_weight * (cp.trace(inverse @ j) - cp.log_det(j))
    if len(nonnegative):
        constraints.append(y[list(nonnegative)] >= 0)
    problem = cp.Problem(cp.Minimize(objective), constraints)
    failures = []
    for solver in SOLVERS:
        try:
            problem.solve(solver=solver)
        except cp.error.SolverError as error:
            failures.append(f'{solver}: {error}')
            continue
        if problem.status in ('optimal', 'optimal_inaccurate') and y.value is not None:
            solution = _consistent(np.asarray(y.value) * scale, bodies, priors)
            if solution is not None:
                return ConsistentSolution(solution, a @ solution - b, solver, problem.status)
        failures.append(f'{solver}: {problem.status}')
    raise ValueError(f'the consistent least squares was not solved ({"; ".join(failures)})')


def _consistent(x: np.ndarray, bodies: int, priors: Sequence[np.ndarray]) -> np.ndarray | None:
    """
    Return ``x`` with each body's J moved inside the cone by at most the solver's tolerance.

    A solver's solution may lie a tolerance outside J ⪰ εI; the eigenvalues
    of such a J are raised to ε/2.  ``None`` if a body is further out (not solved).
    """
    x = x.copy()
    for i in range(bodies):
        body = slice(PER_BODY * i, PER_BODY * (i + 1))
        j = pseudo_inertia(x[body])
        largest = float(np.linalg.eigvalsh(priors[i]).max())
        values, vectors = np.linalg.eigh(j)
        if values.min() < 0.5 * MARGIN * largest:
            if values.min() < -1e-3 * largest:
                return None
            values = np.maximum(values, 0.5 * MARGIN * largest)
            x[body] = _parameters_of(vectors @ np.diag(values) @ vectors.T)
        if inconsistency(x[body]) is not None:
            return None
    return x


def _parameters_of(j: np.ndarray) -> np.ndarray:
    """Return the 10 parameters of a pseudo-inertia J (the inverse of ``pseudo_inertia``)."""
    sigma = j[:3, :3]
    inertia = np.trace(sigma) * np.eye(3) - sigma
    return np.array([j[3, 3], *j[:3, 3], inertia[0, 0], inertia[0, 1], inertia[1, 1],
                     inertia[0, 2], inertia[1, 2], inertia[2, 2]])
