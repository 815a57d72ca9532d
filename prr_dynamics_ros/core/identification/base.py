"""
Base parameters: the combinations of the inertial parameters that the torques determine.

Of the 10 inertial parameters per link (:mod:`..robot.inertial`), some never
change a joint torque (the inertia of a link about an axis it never turns
about), and some change it only together (a link's mass with the next
link's first moment).  The base parameters β are a largest set of
independent combinations: τ = Y(q, q̇, q̈)·π = Y_b(q, q̇, q̈)·β, with Y_b
the independent columns of Y and β = π_b + K·π_d.  They follow
numerically, for any serial robot, from the regressor stacked over random
states: the QR decomposition with column pivoting of that matrix ranks its
columns, the first ``rank`` are independent (π_b), and the others (π_d) are
their combinations with coefficients K (Gautier, *Numerical calculation of
the base inertial parameters of robots*, J. Robotic Systems 1991).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import scipy.linalg

#: Random states stacked to find the base parameters, and their seed.
SAMPLES = 200
SEED = 20260
#: A column whose pivoted R diagonal is below this fraction of the first is dependent.
RANK_TOLERANCE = 1e-8


@dataclass(frozen=True)
class BaseParameters:
    """
    The base parameters of a structure: which columns of Y are independent, and how.

    ``independent`` and ``dependent`` index π (10·n) in pivot order;
    ``combination`` K (rank × dependent) gives β = π[independent] + K·π[dependent];
    ``condition`` is the condition number of the stacked base regressor that
    found them (random states: a property of the structure, not of a recording).
    """

    independent: np.ndarray
    dependent: np.ndarray
    combination: np.ndarray
    condition: float

    @property
    def rank(self) -> int:
        """Return the number of base parameters."""
        return len(self.independent)

    def values(self, parameters: Sequence[float]) -> np.ndarray:
        """Return β (rank,) of inertial parameters π (10·n,)."""
        p = np.asarray(parameters, dtype=float)
        return p[self.independent] + self.combination @ p[self.dependent]

    def columns(self, regressor: np.ndarray) -> np.ndarray:
        """Return the base regressor Y_b: the independent columns of ``regressor`` (..., 10·n)."""
        return regressor[..., self.independent]

    def describe(self, names: Sequence[str], digits: int = 3) -> list[str]:
        """Say what each base parameter is, in the names of π: ``m2 + 0.5·mcx3``."""
        lines = []
        for row, index in enumerate(self.independent):
            terms = [names[index]]
            for weight, other in zip(self.combination[row], self.dependent):
                if abs(weight) > 1e-9:
                    sign = '−' if weight < 0 else '+'
                    terms.append(f'{sign} {abs(weight):.{digits}g}·{names[other]}')
            lines.append(' '.join(terms))
        return lines


def base_parameters(model: Any, samples: int = SAMPLES, seed: int = SEED) -> BaseParameters:
    """
    Find the base parameters of ``model``'s structure (a RobotModel) numerically.

    The regressor of ``samples`` random states (q uniform over ±π, or the
    joint limits where they are finite; q̇ and q̈ standard normal) is stacked
    and decomposed (module docstring).  The result depends on the structure
    and gravity only, never on the inertial parameters.
    """
    rng = np.random.default_rng(seed)
    n = model.dof
    low = np.array([max(j.lower, -np.pi) for j in model.chain.joints])
    high = np.array([min(j.upper, np.pi) for j in model.chain.joints])
    q = rng.uniform(low, high, (samples, n))
    qd, qdd = rng.standard_normal((samples, n)), rng.standard_normal((samples, n))
    stacked = model.regressor(q, qd, qdd).reshape(samples * n, -1)
    _, r, order = scipy.linalg.qr(stacked, mode='economic', pivoting=True)
    diagonal = np.abs(np.diag(r))
    rank = int(np.sum(diagonal > RANK_TOLERANCE * diagonal[0])) if diagonal.size else 0
    combination = scipy.linalg.solve_triangular(r[:rank, :rank], r[:rank, rank:])
    combination[np.abs(combination) < 1e-12] = 0.0
    independent, dependent = order[:rank], order[rank:]
    singular = np.linalg.svd(stacked[:, independent], compute_uv=False)
    return BaseParameters(independent, dependent, combination,
                          float(singular[0] / singular[-1]) if rank else np.inf)
