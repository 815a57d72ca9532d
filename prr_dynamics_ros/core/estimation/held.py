"""
Held samples: values a driver sent again on a new stamp, when no new ones came.

Taken as measurements, such a sample is a stop of every joint and a restart
of the motion: the estimated q̈ (and the torques, τ_ext and the collision
flags) around it are off by several times their peak.  The rule, the same
live (:class:`~..live.LivePipeline`, one sample at a time) and offline
(:class:`HeldSamples`, vectorised over chunks): a sample is held when its
positions, velocities (or their absence) and efforts all equal the message's
before, within :data:`HELD_LIMIT` of the run's first such sample, while the
joints moved, at the rate of the step into the sample the run repeats, by
at least :data:`HELD_COUNTS` encoder counts over the step to the run's first
sample; a step longer than ``max_gap`` is a restart, not a held sample.
Slower joints than that read equal values because of the quantisation, and
those samples are used.  The measured positions decide, not the
estimators, whose errors would otherwise feed on what they drop.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

#: Encoder counts a joint must move (at the last step's rate, over the step to the first
#: repeated sample) for a repetition to be a held sample.
HELD_COUNTS = 2.0
#: Held samples in a row at most: a longer run of equal values is a stop.
HELD_LIMIT = 3


def _equal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise equality, NaN equal to NaN (an effort array absent from both messages)."""
    equal = (a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == 'f' else a == b
    return equal.all(axis=1) if equal.ndim == 2 else equal


class HeldSamples:
    """
    Find the held samples of a stream given in chunks (the module docstring's rule).

    ``resolution``: the encoder count per joint (rad or m); ``max_gap``: the
    longest step [s] that is not a restart.
    """

    def __init__(self, resolution: Sequence[float], max_gap: float) -> None:
        self.threshold = HELD_COUNTS * np.asarray(resolution, dtype=float)
        self.max_gap_ns = max_gap * 1e9
        self._tail: tuple[np.ndarray, ...] | None = None
        self._run = 0   # the run position of the tail's first row

    def mark(self, stamp_ns: np.ndarray, q: np.ndarray, qd: np.ndarray,
             has_velocity: np.ndarray, effort: np.ndarray | None = None) -> np.ndarray:
        """
        Return which of these samples (the next of the stream) are held, as a bool (N,).

        ``stamp_ns`` (N,) increasing [ns], ``q``, ``qd`` (N, n) (``qd`` read
        where ``has_velocity``), ``effort`` (N, n) or ``None`` when the stream
        carries none.  The arrays are not modified.
        """
        count = len(stamp_ns)
        columns = [np.asarray(stamp_ns, np.int64), np.asarray(q, float),
                   np.where(np.asarray(has_velocity)[:, None], qd, 0.0),
                   np.asarray(has_velocity, bool)]
        if effort is not None:
            columns.append(np.asarray(effort, float))
        tail = self._tail
        offset = 0 if tail is None else len(tail[0])
        if tail is not None:
            columns = [np.concatenate([old, new]) for old, new in zip(tail, columns)]
        stamps, positions = columns[0], columns[1]
        same = np.zeros(len(stamps), bool)
        if len(stamps) > 1:
            same[1:] = np.all([_equal(c[1:], c[:-1]) for c in columns[1:]], axis=0)
        same[:1] = self._run > 0
        index = np.arange(len(stamps))
        last = np.maximum.accumulate(np.where(same, -1, index))
        run = np.where(last >= 0, index - last, self._run + index)
        reference = index - run
        held = np.zeros(len(stamps), bool)
        candidate = np.flatnonzero(same & (run <= HELD_LIMIT) & (index >= offset)
                                   & (reference >= 1))
        if candidate.size:
            r = reference[candidate]
            first = stamps[r + 1] - stamps[r]
            rate = np.abs(positions[r] - positions[r - 1]) / (stamps[r] - stamps[r - 1])[:, None]
            moving = np.any(rate * first[:, None] >= self.threshold, axis=1)
            held[candidate] = moving & (stamps[candidate] - stamps[r] <= self.max_gap_ns)
        keep = min(len(stamps), HELD_LIMIT + 2)
        self._tail = tuple(c[len(stamps) - keep:] for c in columns)
        self._run = int(run[len(stamps) - keep]) if keep else 0
        return held[offset:offset + count]
