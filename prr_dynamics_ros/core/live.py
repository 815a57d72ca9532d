"""
The live node's per-sample pipeline, free of ROS: check, estimate, compute.

One joint-state sample (stamp, joint names, positions, velocities) goes in;
out comes either the inverse dynamics at that sample or the reason the sample
was not used.  The checks and the estimators work on Python floats: on 3-7
joints that is several times faster than numpy, and the node handles one
sample per message.

Velocities and accelerations come from a causal estimator, chosen by name
(:data:`LIVE_METHODS`):

* ``kalman`` (recommended, :class:`~.estimation.live.FloatKalman`): a steady-state Kalman filter
  per joint with a constant-jerk model, on the measured positions and
  velocities (positions only when a sample has none), on the actual stamps.
  It smooths encoder noise with a small lag (doc/estimation.md).
* ``finite_difference``: the three-point backward difference of the
  velocities over the stamps (O(dt²) on non-uniform times); when a sample
  carries no velocities they are estimated from the positions the same way.

Either can be low-pass filtered (``acceleration_cutoff``).  The first samples
of a run, before an estimate exists, give no output: 2 with measured
velocities, 4 with estimated ones.

:class:`RecentSamples` keeps the last seconds of samples with their efforts
(the node's ``~/estimate_payload`` fits them).
"""

from __future__ import annotations

import math
import struct
from typing import Sequence

import numpy as np

from .dynamics.wrench import wrench_effort
from .effort.external import ExternalTorqueStage
from .estimation.held import HELD_COUNTS, HELD_LIMIT
from .estimation.live import FloatBackwardDifference, FloatKalman, LowPass
from .estimation.settings import (encoder_resolution, LIVE_METHODS, per_joint, SNAP_NOISE,
                                  STAMP_JITTER, VELOCITY_NOISE)
from .model import RobotModel
from ..schema import Drop, DROP_REASONS, TERM_NAMES


class LiveSample:
    """
    Inverse dynamics at one input sample, in model joint order.

    ``q``, ``qd``, ``qdd``: the positions, the velocities used (measured or
    estimated) and the estimated accelerations; ``terms``: ``torque``,
    ``inertia``, ``coriolis``, ``gravity``, ``friction`` (N or N·m each);
    ``mass_matrix``: B(q) row-major, n·n values.  All lists of floats.
    ``external``: τ_ext (n floats) when the pipeline has an external-torque
    stage and the sample carried efforts, else ``None``.  ``wrench_torque``:
    −Jᵀw of the known wrench the sample was given (already in ``torque``), or
    ``None``; ``effort``: the sample's efforts as it carried them (n floats,
    model order) when the pipeline has an external-torque stage, else ``None``.
    """

    __slots__ = ('q', 'qd', 'qdd', 'terms', 'mass_matrix', 'external', 'wrench_torque',
                 'effort')

    def __init__(self, q: list[float], qd: list[float], qdd: list[float],
                 terms: dict[str, list[float]], mass_matrix: list[float],
                 external: list[float] | None = None,
                 wrench_torque: list[float] | None = None,
                 effort: list[float] | None = None) -> None:
        self.q, self.qd, self.qdd = q, qd, qdd
        self.terms = terms
        self.mass_matrix = mass_matrix
        self.external = external
        self.wrench_torque = wrench_torque
        self.effort = effort


class LivePipeline:
    """
    Turn a stream of joint-state samples into inverse dynamics, sample by sample.

    Samples with a missing joint, mismatched array lengths, NaN/inf values or
    a stamp that does not increase are dropped and counted in :attr:`dropped`
    by reason.  A gap longer than ``max_gap`` seconds, or a switch between
    samples with and without velocities, restarts the estimators
    (:attr:`restarts`); samples that only warm them up are counted in
    :attr:`warming`.

    ``estimator``: one of :data:`LIVE_METHODS`.  The recommended one is
    ``kalman`` (:data:`DEFAULT_ESTIMATOR`, the node's default, which it
    passes); the argument's default stays ``finite_difference``, for callers
    that relied on it.  Options of ``kalman``:
    ``position_resolution`` (rad or m, one or one per joint; default 17 bits
    per revolution for revolute joints, 1 µm for prismatic ones),
    ``velocity_noise`` (σ, rad/s or m/s; 0.01), ``stamp_jitter`` (σ, s;
    :data:`STAMP_JITTER`) and ``snap_noise`` (:data:`SNAP_NOISE`);
    ``finite_difference`` takes none.
    ``acceleration_cutoff`` (Hz, 0 = off) low-pass filters q̈ of either.
    ``external``: the external-torque stage (τ_ext from the measured effort,
    :class:`~.external.ExternalTorqueStage`), or ``None`` to ignore effort.
    With a stage, effort arrays of the wrong length and NaN/inf efforts drop
    the sample too; a sample without efforts is used, with no τ_ext (and the
    observer restarts).

    Held samples (values a driver sent again on a new stamp) are dropped
    (``held sample``), by the rule of :mod:`.estimation.held`.
    """

    def __init__(self, model: RobotModel, max_gap: float = 0.5,
                 acceleration_cutoff: float = 0.0, estimator: str = 'finite_difference',
                 external: ExternalTorqueStage | None = None,
                 **options: float | Sequence[float]) -> None:
        if not (max_gap > 0.0):
            raise ValueError(f'max_gap must be > 0, got {max_gap!r}')
        if estimator not in LIVE_METHODS:
            raise ValueError(f'estimator must be one of {", ".join(LIVE_METHODS)}, '
                             f'got {estimator!r}')
        self.model = model
        self.joint_names = list(model.joint_names)
        self.max_gap_ns = max_gap * 1e9
        self.estimator = estimator
        self.external = external
        self._kalman: FloatKalman | None = None
        self._low_pass: LowPass | None = None
        resolution = options.get('position_resolution', encoder_resolution(
            [joint.type for joint in model.chain.joints]))
        self._resolution = per_joint('position_resolution', resolution, model.dof).tolist()
        self._threshold = [HELD_COUNTS * r for r in self._resolution]
        if estimator == 'kalman':
            known = {'position_resolution', 'velocity_noise', 'snap_noise', 'stamp_jitter'}
            if set(options) - known:
                raise ValueError(f'unknown kalman options: {sorted(set(options) - known)}; '
                                 f'known: {sorted(known)}')
            dof = model.dof
            self._kalman = FloatKalman(
                self._resolution,
                per_joint('velocity_noise', options.get('velocity_noise', VELOCITY_NOISE),
                          dof).tolist(),
                per_joint('snap_noise', options.get('snap_noise', SNAP_NOISE), dof).tolist(),
                float(options.get('stamp_jitter', STAMP_JITTER)))
            FloatBackwardDifference(acceleration_cutoff)  # validates the cutoff
            if acceleration_cutoff > 0.0:
                self._low_pass = LowPass(acceleration_cutoff)
        elif options:
            raise ValueError(f'finite_difference takes no options, got {sorted(options)}')
        self._velocity = FloatBackwardDifference()
        self._acceleration = FloatBackwardDifference(acceleration_cutoff)
        self._measured: bool | None = None
        self._last_stamp: int | None = None
        self._last: tuple[list[float], list[float] | None, list[float] | None] | None = None
        self._previous = 0             # the stamp of the message before [ns]
        self._rate: list[float] = []   # |Δq|/Δt of the step into the last used sample [1/ns]
        self._run = 0                  # repeated samples in a row
        self._moving = False           # whether this run of repeated samples is held
        self._names: list[str] | None = None
        self._index: list[int] = []
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.restarts = 0
        self.warming = 0
        self.processed = 0

    def _match(self, names: Sequence[str]) -> Drop | None:
        """Cache the input index of each model joint; return a drop reason or ``None``."""
        if names == self._names:
            return None
        position = {}
        for i, name in enumerate(names):
            if name in position:
                return Drop.DUPLICATE_JOINT
            position[name] = i
        try:
            index = [position[name] for name in self.joint_names]
        except KeyError:
            return Drop.MISSING_JOINT
        self._names, self._index = list(names), index
        return None

    def missing_joints(self, names: Sequence[str]) -> list[str]:
        """Model joints absent from ``names`` (for messages)."""
        return [name for name in self.joint_names if name not in names]

    def _drop(self, reason: Drop) -> Drop:
        self.dropped[reason] += 1
        return reason

    def restart(self) -> None:
        """Forget the estimators' history (the stamp order is kept)."""
        self._velocity.reset()
        self._acceleration.reset()
        if self._kalman is not None:
            self._kalman.reset()
        if self._low_pass is not None:
            self._low_pass.reset()
        if self.external is not None:
            self.external.reset()

    def _repeats(self, q: list[float], qd: list[float] | None,
                 effort: list[float] | None, step_ns: int) -> bool:
        """Tell whether the sample is a held one (:mod:`.estimation.held`), counting the run."""
        if self._last != (q, qd, effort):
            self._run = 0
            return False
        if self._run == 0:   # the run's first repeated sample decides whether it is held
            self._moving = any(rate * step_ns >= threshold
                               for rate, threshold in zip(self._rate, self._threshold))
        self._run += 1
        if self._run > HELD_LIMIT or not self._moving or step_ns > self.max_gap_ns:
            self._moving = False   # used: the rest of the run is not held either
            return False
        return True

    def process(self, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float], effort: Sequence[float] = (),
                wrench: tuple[int, Sequence[float], Sequence[float]] | None = None
                ) -> LiveSample | Drop | None:
        """
        Take one sample; return its :class:`LiveSample`, a drop reason, or ``None``.

        ``stamp_ns``: the sample time [ns]; ``names``, ``position``,
        ``velocity``: as in sensor_msgs/JointState, in any joint order
        (``velocity`` may be empty), and ``effort`` (may be empty; read
        only with an external-torque stage).  ``wrench``: a known wrench on
        the robot, (body, force [N], moment [N·m]) at the body's frame origin
        in its frame (:func:`~.dynamics.wrench.body_wrench`): its joint effort
        −Jᵀw is part of τ (``torque``, :attr:`LiveSample.wrench_torque`) before
        τ_ext is computed, so that τ_ext is what the environment applies
        beyond it.  ``None`` means the estimators are still warming up.  The
        inputs are not modified.
        """
        count = len(names)
        external = self.external
        efforts = external is not None and len(effort)
        if (len(position) != count or (len(velocity) and len(velocity) != count)
                or (efforts and len(effort) != count)):
            return self._drop(Drop.MISMATCHED_LENGTHS)
        reason = self._match(names)
        if reason is not None:
            return self._drop(reason)
        index = self._index
        q = [position[i] for i in index]
        measured = bool(len(velocity))
        qd = [velocity[i] for i in index] if measured else None
        isfinite = math.isfinite
        tau_measured = [effort[i] for i in index] if efforts else None
        if not (all(map(isfinite, q)) and (qd is None or all(map(isfinite, qd)))
                and (tau_measured is None or all(map(isfinite, tau_measured)))):
            return self._drop(Drop.NOT_FINITE)
        last = self._last_stamp
        if last is not None:
            if stamp_ns <= last:
                return self._drop(Drop.NON_INCREASING_STAMP)
            if self._repeats(q, qd, tau_measured, stamp_ns - last):
                self._previous = stamp_ns
                return self._drop(Drop.HELD)
            if stamp_ns - last > self.max_gap_ns or measured != self._measured:
                self.restarts += 1
                self.restart()
        if self._last is not None:
            step = stamp_ns - self._previous
            self._rate = [abs(a - b) / step for a, b in zip(q, self._last[0])]
        self._previous = stamp_ns
        self._last_stamp = stamp_ns
        self._measured = measured
        self._last = (q, qd, tau_measured)
        if self._kalman is not None:
            estimate = self._kalman.update(stamp_ns, q, qd)
            if estimate is None:
                self.warming += 1
                return None
            qd, qdd = estimate
            if self._low_pass is not None:
                qdd = self._low_pass.update(stamp_ns, qdd)
            if not (all(map(isfinite, qd)) and all(map(isfinite, qdd))):
                self.restart()  # a state that is not finite never recovers
                return self._drop(Drop.NOT_FINITE_RESULT)
        else:
            if qd is None:
                qd = self._velocity.update(stamp_ns, q)
                if qd is None:
                    self.warming += 1
                    return None
            qdd = self._acceleration.update(stamp_ns, qd)
            if qdd is None:
                self.warming += 1
                return None
        # τ and its terms, n floats each in TERM_NAMES order, then B row-major.
        model = self.model  # may be replaced between samples (the node's runtime changes)
        values = model.dynamics_values(q, qd, qdd)
        n = model.dof
        mass = values[len(TERM_NAMES) * n:]
        if not isfinite(sum(values)) or not all(map(isfinite, qdd)):
            if self._kalman is not None:
                self.restart()  # the sample that gave it is in the filter's state
            return self._drop(Drop.NOT_FINITE_RESULT)
        self.processed += 1
        terms = {name: values[i * n:(i + 1) * n] for i, name in enumerate(TERM_NAMES)}
        known = None
        if wrench is not None:
            known = wrench_effort(model.chain, q, *wrench).tolist()
            terms['torque'] = [t + e for t, e in zip(terms['torque'], known)]
        tau_ext = None
        if tau_measured is not None:
            tau_ext = external.update(stamp_ns, q, qd, terms, mass, tau_measured, known)
        elif external is not None:
            external.reset()
        return LiveSample(q, qd, qdd, terms, mass, tau_ext, known, tau_measured)


class RecentSamples:
    """
    The samples of the last ``duration`` s: stamp, q, q̇ and effort, in a ring of numpy rows.

    One row per :meth:`append` (n joints: 1 + 3·n floats), overwriting the
    oldest once the ring holds ``duration`` s; the ring grows (doubling)
    while it holds less, up to ``duration`` × :data:`MAX_RATE` rows, so a
    faster stream keeps its last ``capacity`` rows only.  Times are seconds
    from the first stamp appended.  Not thread-safe: append and read from
    one thread (the node's executor).
    """

    #: Samples per second the ring is sized for at most [Hz].
    MAX_RATE = 2000.0
    #: Rows of a new ring.
    INITIAL = 1024

    def __init__(self, dof: int, duration: float) -> None:
        if not duration > 0:
            raise ValueError(f'duration must be > 0, got {duration!r}')
        self.dof = dof
        self.duration = float(duration)
        # one row packed per sample into the bytes under the array (half a numpy row assignment)
        self._row = struct.Struct(f'{1 + 3 * dof}d')
        self._allocate(self.INITIAL)
        self._start = 0      # the oldest row
        self._count = 0
        self._origin: int | None = None

    def _allocate(self, size: int) -> None:
        self._bytes = bytearray(size * self._row.size)
        self._rows = np.frombuffer(self._bytes, dtype=np.float64).reshape(size, -1)

    @property
    def count(self) -> int:
        """Return the number of samples held."""
        return self._count

    @property
    def limit(self) -> int:
        """Return the most rows the ring grows to: ``duration`` × :data:`MAX_RATE`."""
        return max(self.INITIAL, int(math.ceil(self.duration * self.MAX_RATE)))

    def resize(self, duration: float) -> None:
        """Hold ``duration`` s from now on; a shorter one keeps the newest samples."""
        if not duration > 0:
            raise ValueError(f'duration must be > 0, got {duration!r}')
        self.duration = float(duration)
        if len(self._rows) > self.limit:
            self._regrow(self.limit)

    def append(self, stamp_ns: int, q: Sequence[float], qd: Sequence[float],
               effort: Sequence[float]) -> None:
        """Add one sample (stamp [ns], increasing; n floats each, model order)."""
        if self._origin is None:
            self._origin = stamp_ns
        t = (stamp_ns - self._origin) * 1e-9
        rows = self._rows
        size = len(rows)
        if self._count == size:
            if t - rows[self._start, 0] < self.duration and size < self.limit:
                self._regrow(min(2 * size, self.limit))
                rows, size = self._rows, len(self._rows)
            else:
                self._start = (self._start + 1) % size
                self._count -= 1
        self._row.pack_into(self._bytes, ((self._start + self._count) % size) * self._row.size,
                            t, *q, *qd, *effort)
        self._count += 1

    def _ordered(self) -> np.ndarray:
        """Return the rows held, oldest first (a copy)."""
        end = self._start + self._count
        rows = self._rows
        if end <= len(rows):
            return rows[self._start:end].copy()
        return np.concatenate([rows[self._start:], rows[:end - len(rows)]])

    def _regrow(self, size: int) -> None:
        ordered = self._ordered()[-size:]
        self._allocate(size)
        self._rows[:len(ordered)] = ordered
        self._start, self._count = 0, len(ordered)

    def latest(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Return the samples of the last ``duration`` s, oldest first: t [s], q, q̇, effort.

        Copies: (N,), (N, n), (N, n), (N, n).
        """
        rows = self._ordered()
        if len(rows):
            rows = rows[rows[:, 0] >= rows[-1, 0] - self.duration]
        n = self.dof
        return rows[:, 0], rows[:, 1:1 + n], rows[:, 1 + n:1 + 2 * n], rows[:, 1 + 2 * n:]

    def clear(self) -> None:
        """Forget every sample."""
        self._start = self._count = 0
