"""
The first-order lag y' = (x − y)/T over irregular samples, vectorised, in one place.

The momentum observer (:mod:`.observer`) and the collision detector's
low-pass (:mod:`.collision`) both discretise it exactly for an input held
over each interval: y_k = a_k y_{k−1} + (1 − a_k) x_k, a_k = exp(−dt_k/T).
"""

from __future__ import annotations

import numpy as np

#: A block of the batch observer spans at most this many time constants (exp stays finite).
BLOCK_TIME_CONSTANTS = 30.0


def first_order_lag(dt: np.ndarray, x: np.ndarray, initial: np.ndarray,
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
        stop = int(np.searchsorted(elapsed, origin + BLOCK_TIME_CONSTANTS * time_constant,
                                   side='right'))
        stop = min(len(x), max(stop, start + 1))
        grow = np.exp((elapsed[start:stop] - origin) / time_constant)[:, None]
        y[start:stop] = (carried + np.cumsum(grow * drive[start:stop], axis=0)) / grow
        carried, origin = y[stop - 1], elapsed[stop - 1]
        start = stop
    return y
