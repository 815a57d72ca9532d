"""
What the estimators share: their names, the sensor noise they assume, and their defaults.

The offline estimators are in :mod:`.offline`, the live ones in :mod:`.live`;
the node's settings (:mod:`prr_dynamics_ros.params.node`) name these
defaults without importing either.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

#: Offline methods of :class:`ChunkedDerivatives`; the first is the default.
OFFLINE_METHODS = ('local_polynomial', 'finite_difference')
#: Live estimators of :class:`prr_dynamics_ros.core.live.LivePipeline`; the first is the
#: recommended default.
LIVE_METHODS = ('kalman', 'finite_difference')
#: The recommended estimator (for the node's ``estimator`` parameter).
DEFAULT_ESTIMATOR = LIVE_METHODS[0]
#: Default spectral density of the Kalman model's white snap (d⁴q/dt⁴) [rad²/s⁷ or m²/s⁷].
SNAP_NOISE = 1e4
#: Default standard deviation of the header stamps about the true sample times [s].
STAMP_JITTER = 50e-6
#: Default encoder resolution of a revolute joint: 17 bits per revolution [rad].
REVOLUTE_RESOLUTION = 2.0 * math.pi / 2 ** 17
#: Default encoder resolution of a prismatic joint [m].
PRISMATIC_RESOLUTION = 1e-6
#: Default standard deviation of measured velocities [rad/s or m/s].
VELOCITY_NOISE = 0.01
#: Default gap [s] between stamps after which the estimators (and the observer) restart.
MAX_GAP = 0.5


def encoder_resolution(joint_types: Sequence[str]) -> list[float]:
    """Return the default position resolution per joint: ``revolute`` rad, ``prismatic`` m."""
    return [PRISMATIC_RESOLUTION if kind == 'prismatic' else REVOLUTE_RESOLUTION
            for kind in joint_types]


def per_joint(name: str, value: float | Sequence[float], dof: int) -> np.ndarray:
    """Return ``value`` (one number or one per joint) as ``dof`` positive finite floats."""
    array = np.broadcast_to(np.asarray(value, dtype=float), (dof,)) if np.ndim(value) == 0 \
        else np.asarray(value, dtype=float)
    if array.shape != (dof,) or not (np.all(np.isfinite(array)) and np.all(array > 0)):
        raise ValueError(f'{name} must be one positive number or {dof}, got {value!r}')
    return np.array(array)
