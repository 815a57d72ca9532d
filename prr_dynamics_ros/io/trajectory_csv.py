"""
Joint trajectories as CSV: ``excitation_trajectory`` writes them, ``trajectory_publisher`` plays.

One header line, then one row per sample::

    time,q.<joint>...,qd.<joint>...,qdd.<joint>...

``time`` in s (strictly increasing), then the positions (m or rad), the
velocities (m/s or rad/s) and the accelerations (m/s² or rad/s²) of every
joint, each group in the same joint order; the ``qdd`` group may be left
out by other writers.  Numbers are written with 12 significant digits.
Between rows, :meth:`TrajectoryTable.sample` interpolates q with the cubic
Hermite polynomial of q and q̇ at both rows (and q̇ with that of q̇ and q̈),
which for smooth motions sampled at 1 kHz is exact to the rounding of
the file.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..core.errors import ConfigError

#: The column groups, in order; ``qdd`` may be absent.
QUANTITIES = ('q', 'qd', 'qdd')
FORMAT = '%.12g'


def header(names: Sequence[str], accelerations: bool = True) -> list[str]:
    """Return the column names for joints ``names``."""
    quantities = QUANTITIES if accelerations else QUANTITIES[:2]
    return ['time'] + [f'{quantity}.{name}' for quantity in quantities for name in names]


def write_trajectory_csv(path: str | os.PathLike, names: Sequence[str], time: np.ndarray,
                         q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
    """Write the samples ``time`` (N,) [s] and ``q``, ``qd``, ``qdd`` (N, n) to ``path``."""
    table = np.column_stack([time, q, qd, qdd])
    np.savetxt(path, table, fmt=FORMAT, delimiter=',', header=','.join(header(names)),
               comments='')


@dataclass(frozen=True, eq=False)
class TrajectoryTable:
    """
    A trajectory read from CSV: ``time`` (N,) [s], ``q``, ``qd`` (N, n), ``qdd`` (N, n) or None.

    ``names`` are the joints in column order; ``source`` says where it came from.
    """

    names: tuple[str, ...]
    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray | None
    source: str = ''

    @property
    def duration(self) -> float:
        """Return the time from the first row to the last [s]."""
        return float(self.time[-1] - self.time[0])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """
        Return q and q̇ (n,) at ``t`` s after the first row, clamped to the table's span.

        Cubic Hermite interpolation between the two rows around ``t``: of q
        with q̇, and of q̇ with q̈ (linear in q̇ without a ``qdd`` group).
        """
        times = self.time
        at = min(max(times[0] + t, times[0]), times[-1])
        k = int(np.clip(np.searchsorted(times, at, side='right') - 1, 0, len(times) - 2))
        h = times[k + 1] - times[k]
        s = (at - times[k]) / h
        position = _hermite(s, h, self.q[k], self.q[k + 1], self.qd[k], self.qd[k + 1])
        if self.qdd is None:
            velocity = (1 - s) * self.qd[k] + s * self.qd[k + 1]
        else:
            velocity = _hermite(s, h, self.qd[k], self.qd[k + 1], self.qdd[k], self.qdd[k + 1])
        return position, velocity


def _hermite(s: float, h: float, y0: np.ndarray, y1: np.ndarray, d0: np.ndarray,
             d1: np.ndarray) -> np.ndarray:
    """Evaluate at s·h the cubic with values y0, y1 and slopes d0, d1 at the ends of [0, h]."""
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * d0
            + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * d1)


def read_trajectory_csv(path: str | os.PathLike) -> TrajectoryTable:
    """
    Read a trajectory CSV (module docstring); :class:`ConfigError` saying what is wrong.

    The file must have at least two rows, finite numbers only, strictly
    increasing times, and the columns of :func:`header` for distinct,
    non-empty joint names.
    """
    where = f'trajectory CSV {os.fspath(path)!r}'
    try:
        with open(path, encoding='utf-8') as stream:
            first = stream.readline()
            rows = [line for line in stream if line.strip()]
    except OSError as error:
        raise ConfigError(f'cannot read {where}: {error.strerror}') from None
    except UnicodeDecodeError as error:
        raise ConfigError(f'{where} is not UTF-8 text: {error.reason}') from None
    columns = [c.strip() for c in first.strip().split(',')]
    names = [c[len('q.'):] for c in columns[1:] if c.startswith('q.')]
    accelerations = len(columns) == 1 + 3 * len(names)
    if (not names or columns != header(names, accelerations) or len(set(names)) != len(names)
            or not all(names)):
        raise ConfigError(f'{where}: the header must be time, q.<joint>..., qd.<joint>... '
                          f'(and qdd.<joint>...) for the same distinct joints, got '
                          f'{first.strip()[:200]!r}')
    values = np.empty((len(rows), len(columns)))
    for k, line in enumerate(rows):
        fields = line.split(',')
        try:
            if len(fields) != len(columns):
                raise ValueError()
            values[k] = [float(field) for field in fields]
        except ValueError:
            raise ConfigError(f'{where} line {k + 2}: expected {len(columns)} numbers, got '
                              f'{line.strip()[:200]!r}') from None
    if len(values) < 2:
        raise ConfigError(f'{where}: needs at least 2 rows, got {len(values)}')
    if not np.all(np.isfinite(values)):
        row = int(np.nonzero(~np.all(np.isfinite(values), axis=1))[0][0])
        raise ConfigError(f'{where} line {row + 2}: not a finite number')
    time = values[:, 0]
    steps = np.diff(time)
    if not np.all(steps > 0):
        row = int(np.nonzero(steps <= 0)[0][0]) + 1
        raise ConfigError(f'{where} line {row + 2}: time {time[row]:.12g} s does not come '
                          f'after {time[row - 1]:.12g} s')
    n = len(names)
    q, qd = values[:, 1:1 + n], values[:, 1 + n:1 + 2 * n]
    qdd = values[:, 1 + 2 * n:] if accelerations else None
    return TrajectoryTable(tuple(names), time, q, qd, qdd, str(Path(path)))


def rows_for(duration: float, rate: float) -> int:
    """
    Return the sample intervals of ``duration`` s at ``rate`` Hz; ConfigError if not whole.

    The CSV ends exactly at ``duration``: duration·rate must be a whole number
    (to 1e-9).
    """
    count = duration * rate
    whole = round(count)
    if whole < 1 or not math.isclose(count, whole, rel_tol=0, abs_tol=1e-9 * max(1, whole)):
        raise ConfigError(f'the duration {duration:g} s is not a whole number of samples at '
                          f'{rate:g} Hz')
    return whole
