"""
The single-bag pipeline of ``process_bag``: read, estimate, compute, write, chunk by chunk.

:func:`process` reads a JointState topic of a bag (:mod:`..io.bags`),
estimates q̇ and q̈ over the header stamps (:mod:`..core.estimation.offline`,
over the whole recording, streamed in chunks, restarting after gaps),
computes τ and its terms for every sample, and writes the output bag (and
optionally CSV, Parquet and the measured-effort outputs).  The command line
(:mod:`.process_bag`) and the many-bags form (:mod:`.fleet`) both run it.
"""

from __future__ import annotations

import argparse
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Sequence

import numpy as np

from ..core.dynamics.kernels import Dynamics
from ..core.effort.collision import (COLLISION_DURATION, COLLISION_FILTER, COLLISION_HOLD,
                                     CollisionDetector, OFFLINE_COLLISION_DURATION)
from ..core.effort.external import (EFFORT_KINDS, EXTERNAL_METHODS, ExternalTorqueStream,
                                    OFFLINE_METHOD)
from ..core.effort.observer import OBSERVER_GAIN
from ..core.errors import ConfigError
from ..core.estimation.held import HeldSamples
from ..core.estimation.offline import ChunkedDerivatives
from ..core.estimation.settings import encoder_resolution, MAX_GAP, OFFLINE_METHODS, VELOCITY_NOISE
from ..core.model import RobotModel
from ..io.bags import BagError, DynamicsBagWriter, io_path, JointStateBag, JointStates
from ..io.sinks import SampleSink
from ..schema import Drop, JOINT_STATES_BAG, OUTPUT_NAMESPACE, published_terms

#: The program whose pipeline this is (the summary line names it).
PROG = 'process_bag'
#: Input messages read and processed per step; bounds memory whatever the bag.
CHUNK = 16384


class _CsvWriter:
    """One row per kept sample: time, q, q̇, q̈, then every term, per joint."""

    def __init__(self, stream: IO[str], joint_names: Sequence[str], terms: Sequence[str]):
        self.stream = stream
        self.terms = list(terms)
        columns = ['time'] + [f'{quantity}_{name}' for quantity in ('q', 'qd', 'qdd', *terms)
                              for name in joint_names]
        stream.write(','.join(columns) + '\n')
        self._format = ','.join(['%.12g'] * (len(joint_names) * (3 + len(terms))))

    def write(self, sec: np.ndarray, nanosec: np.ndarray, q: np.ndarray, qd: np.ndarray,
              qdd: np.ndarray, dynamics: Dynamics) -> None:
        values = np.hstack([q, qd, qdd, *(getattr(dynamics, t) for t in self.terms)])
        fmt = self._format
        self.stream.writelines(f'{s}.{ns:09d},{fmt % tuple(row)}\n' for s, ns, row
                               in zip(sec.tolist(), nanosec.tolist(), values.tolist()))


@dataclass
class Summary:
    """What a run did."""

    messages: int = 0
    samples: int = 0
    dropped: Counter = field(default_factory=Counter)
    estimated_velocity: int = 0
    fast_decoded: int = 0
    seconds: float = 0.0
    #: Which rosbags path read and wrote the bags (:func:`.bags.io_path`).
    io: str = ''
    #: Samples with efforts, whose external torque was written.
    external: int = 0
    #: Collisions flagged (rising edges of the collision flag), with collision thresholds.
    collisions: int | None = None
    #: How an incomplete recording was read (:meth:`.bags.Recovery.line`; '' if complete).
    recovered: str = ''

    def line(self, output: Path, storage: str) -> str:
        """Return the one-line summary printed at the end."""
        dropped = sum(self.dropped.values())
        reasons = ', '.join(f'{count} {reason}' for reason, count in self.dropped.most_common())
        rate = self.samples / self.seconds if self.seconds > 0 else 0.0
        text = (f'{PROG}: {self.samples} samples -> {output} ({storage}), {dropped} dropped'
                f'{f" ({reasons})" if reasons else ""}, {self.messages} messages in '
                f'{self.seconds:.2f} s ({rate:,.0f} samples/s)')
        if self.estimated_velocity:
            text += f'; velocities estimated from positions for {self.estimated_velocity}'
        if self.external:
            text += f'; external torque for {self.external}'
        if self.collisions is not None:
            text += f', {self.collisions} collisions flagged'
        return text + f'; bags: {self.io}'


class _Pending:
    """Input messages read but not yet written (waiting for their neighbours)."""

    def __init__(self, dof: int) -> None:
        self.log_time = np.zeros(0, np.int64)
        self.copies: list[bytes] = []
        self.states = JointStates.empty(0, dof)

    def extend(self, log_time: np.ndarray, copies: list[bytes], states: JointStates) -> None:
        self.log_time = np.concatenate([self.log_time, log_time])
        self.copies.extend(copies)
        self.states = JointStates(*(np.concatenate([getattr(self.states, name),
                                                    getattr(states, name)])
                                    for name in JointStates.__dataclass_fields__))

    def take(self, count: int) -> tuple[np.ndarray, list[bytes], JointStates]:
        head = (self.log_time[:count], self.copies[:count],
                JointStates(*(getattr(self.states, name)[:count]
                              for name in JointStates.__dataclass_fields__)))
        self.log_time, self.copies = self.log_time[count:], self.copies[count:]
        self.states = JointStates(*(getattr(self.states, name)[count:]
                                    for name in JointStates.__dataclass_fields__))
        return head


def process(source: str | Path, output: str | Path, model: RobotModel, *,
            topic: str = JOINT_STATES_BAG, storage: str = 'mcap', csv: IO[str] | None = None,
            progress: Callable[[int], None] | None = None, chunk: int = CHUNK,
            namespace: str = OUTPUT_NAMESPACE, fast: bool | None = None,
            estimator: str = OFFLINE_METHODS[0], max_gap: float = MAX_GAP,
            position_resolution: float | Sequence[float] | None = None,
            velocity_noise: float | Sequence[float] = VELOCITY_NOISE,
            effort_kind: str = 'total', external_method: str = OFFLINE_METHOD,
            observer_gain: float = OBSERVER_GAIN,
            collision_thresholds: Sequence[float] | None = None,
            collision_filter: float = COLLISION_FILTER,
            collision_duration: float = OFFLINE_COLLISION_DURATION,
            collision_hold: float = COLLISION_HOLD,
            sinks: Sequence[SampleSink] = (),
            report: Callable[[str], None] | None = None) -> Summary:
    """
    Compute the dynamics of ``topic`` in bag ``source`` and write bag ``output``.

    Writes ``output`` in place (callers stage it), the outputs under
    ``namespace``; on any error the partial bag is left for the caller to
    remove.  ``csv`` receives one row per kept sample, and so does each of
    ``sinks`` (opened and closed by the caller); ``progress`` is called
    with the number of messages of each chunk; ``fast``: read and write
    through :mod:`..io.rosbags_fast` when available (``None``: when
    available; ``False``: rosbags' public API only).  ``estimator``,
    ``max_gap`` [s], ``position_resolution`` (rad or m, one or one per joint;
    ``None``: 17 bits per revolution, 1 µm) and ``velocity_noise`` (σ, rad/s or
    m/s) go to :class:`..core.estimation.ChunkedDerivatives` (a bad one raises
    ``ValueError``).  When the messages carry efforts (``effort_kind`` not
    ``ignore``), ``external_torque`` and ``external_wrench`` are written too,
    by ``external_method`` (:class:`~..core.effort.external.ExternalTorqueStream`),
    and with ``collision_thresholds`` (per joint, N or N·m; ``None``: off) the flag
    on every change, by the node's detector
    (:class:`~..core.effort.collision.CollisionDetector`, ``collision_filter``,
    ``collision_duration``, ``collision_hold`` [s]; a bad one raises
    ``ValueError``).
    A recording that was not closed is read up to its last complete
    record; ``report`` gets the line saying so (and :attr:`Summary.recovered`).
    Raises :class:`BagError` for a bad input or fewer than 3 usable samples.
    """
    began = time.perf_counter()
    summary = Summary()
    terms = published_terms(model)
    dof = model.dof
    derivatives = derivative_estimator(model, estimator, max_gap, position_resolution,
                                       velocity_noise)
    held = HeldSamples(derivatives.position_resolution, max_gap)
    with JointStateBag(source, topic, fast=fast, report=report) as bag:
        summary.recovered = bag.recovery.line() if bag.recovery is not None else ''
        stream = None if effort_kind == 'ignore' else ExternalTorqueStream(
            model, effort_kind, external_method, observer_gain)
        detector = CollisionDetector(collision_thresholds, dof, collision_filter,
                                     collision_duration, collision_hold, max_gap=max_gap) \
            if stream is not None and collision_thresholds else None
        if detector is not None:
            summary.collisions = 0
        decoder = bag.decoder(model.joint_names, effort=stream is not None)
        writer = DynamicsBagWriter(output, model.joint_names, terms, topic, bag.qos, storage,
                                   namespace=namespace, fast=fast)
        try:
            tables = [*sinks, *([_CsvWriter(csv, model.joint_names, terms)] if csv else [])]
            pending = _Pending(dof)
            last_stamp: int | None = None
            chunks = bag.chunks(chunk)
            while True:
                item = next(chunks, None)
                final = item is None
                if not final:
                    log_time, raws = item
                    states = decoder.decode(raws)
                    last_stamp = _drop_non_increasing(states, last_stamp)
                    _drop_held(states, held, stream is not None)
                    kept = states.status == Drop.OK
                    derivatives.push(states.stamp_ns[kept], states.position[kept],
                                     states.velocity[kept], states.has_velocity[kept])
                    pending.extend(log_time, bag.as_cdr(raws), states)
                    summary.messages += len(raws)
                    summary.estimated_velocity += int(np.count_nonzero(
                        ~states.has_velocity[kept]))
                    for code, count in zip(*np.unique(states.status[~kept],
                                                      return_counts=True)):
                        summary.dropped[Drop(code).reason] += int(count)
                elif summary.messages - sum(summary.dropped.values()) < 3:
                    raise BagError(_too_few(topic, source, summary, model.joint_names))
                q, qd, qdd = derivatives.pop(final)
                kept_rows = np.flatnonzero(pending.states.status == Drop.OK)
                cut = len(pending.copies) if final else (
                    kept_rows[len(q)] if len(q) < len(kept_rows) else len(pending.copies))
                log_time, copies, states = pending.take(cut)
                kept = states.status == Drop.OK
                dynamics = model.inverse_dynamics(q, qd, qdd)
                writer.write(log_time, copies, kept, states.sec[kept], states.nanosec[kept],
                             [decoder.frame_ids[f] for f in states.frame[kept]], q, qd,
                             {t: getattr(dynamics, t) for t in terms}, dynamics.mass_matrix)
                if stream is not None and len(q):
                    has, tau_ext, wrench = stream.push(states.stamp_ns[kept], q, qd, dynamics,
                                                       states.effort[kept])
                    writer.write_effort(log_time[kept][has], states.sec[kept][has],
                                        states.nanosec[kept][has],
                                        [decoder.frame_ids[f] for f in states.frame[kept][has]],
                                        q[has], qd[has], tau_ext, wrench, model.tip_link)
                    summary.external += len(tau_ext)
                    if detector is not None:
                        was = detector.colliding
                        stamps = states.stamp_ns[kept][has]
                        flags = detector.push(stamps, tau_ext, end_ns=stamps[-1] if final and
                                              len(stamps) else None)
                        writer.write_collision(log_time[kept][has], flags)
                        summary.collisions += int(np.count_nonzero(
                            np.diff(flags.astype(np.int8), prepend=np.int8(was)) > 0))
                if len(q):
                    for table in tables:
                        table.write(states.sec[kept], states.nanosec[kept], q, qd, qdd,
                                    dynamics)
                summary.samples += len(q)
                if progress is not None and not final:
                    progress(len(raws))
                if final:
                    break
            writer.close()
        except BaseException:
            writer.abort()
            raise
    summary.fast_decoded = decoder.fast
    summary.io = io_path(writer.fast, storage)
    summary.seconds = time.perf_counter() - began
    return summary


def derivative_estimator(model: RobotModel, estimator: str = OFFLINE_METHODS[0],
                         max_gap: float = MAX_GAP,
                         position_resolution: float | Sequence[float] | None = None,
                         velocity_noise: float | Sequence[float] = VELOCITY_NOISE
                         ) -> ChunkedDerivatives:
    """Return the q̇, q̈ estimator :func:`process` runs with these options (its docstring)."""
    if position_resolution is None:
        position_resolution = encoder_resolution([joint.type for joint in model.chain.joints])
    return ChunkedDerivatives(model.dof, method=estimator, max_gap=max_gap,
                              position_resolution=position_resolution,
                              velocity_noise=velocity_noise)


def _drop_non_increasing(states: JointStates, last: int | None) -> int | None:
    """Mark samples whose stamp does not exceed every earlier kept one; return the new last."""
    valid = np.flatnonzero(states.status == Drop.OK)
    if not valid.size:
        return last
    stamps = states.stamp_ns[valid]
    start = np.iinfo(np.int64).min if last is None else last
    running = np.maximum.accumulate(np.concatenate([[start], stamps]))
    states.status[valid[stamps <= running[:-1]]] = Drop.NON_INCREASING_STAMP
    return int(running[-1])


def _drop_held(states: JointStates, held: HeldSamples, efforts: bool) -> None:
    """Mark the held samples among the kept ones (:mod:`..core.estimation.held`)."""
    kept = np.flatnonzero(states.status == Drop.OK)
    marks = held.mark(states.stamp_ns[kept], states.position[kept], states.velocity[kept],
                      states.has_velocity[kept], states.effort[kept] if efforts else None)
    states.status[kept[marks]] = Drop.HELD


def _too_few(topic: str, source: str | Path, summary: Summary, joint_names: Sequence[str]
             ) -> str:
    reasons = ', '.join(f'{n} {r}' for r, n in summary.dropped.most_common())
    usable = summary.messages - sum(summary.dropped.values())
    text = (f'topic {topic!r} in bag {str(source)!r} has {usable} usable JointState samples '
            f'of {summary.messages} messages (need at least 3)'
            + (f'; dropped: {reasons}' if reasons else ''))
    if summary.dropped[Drop.MISSING_JOINT.reason]:
        text += f' (the model\'s joints: {", ".join(joint_names)})'
    return text


# -------------------------------------------------------------------------- CLI

def add_processing_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of how samples are processed (estimator, effort), shared by the fleet."""
    parser.add_argument('--estimator', choices=OFFLINE_METHODS, default=OFFLINE_METHODS[0],
                        help='q̇, q̈ estimator: local_polynomial (zero-phase fits of q and q̇ '
                             'over ±80 ms, smooths encoder noise) or finite_difference '
                             '(central differences) (default: %(default)s; '
                             'doc/estimation.md)')
    parser.add_argument('--max-gap', type=float, default=MAX_GAP, metavar='S',
                        help='a gap of more than S seconds between stamps restarts the '
                             'estimation (default: %(default)g, as the node)')
    parser.add_argument('--position-resolution', type=float, nargs='+', metavar='R',
                        help='local_polynomial: encoder resolution, one or one per joint '
                             '(rad or m; default: 17 bits per revolution, 1 um prismatic)')
    parser.add_argument('--velocity-noise', type=float, nargs='+', metavar='SIGMA',
                        default=[VELOCITY_NOISE],
                        help='local_polynomial: standard deviation of the measured '
                             'velocities, one or one per joint (rad/s or m/s; default: '
                             '%(default)s)')
    effort = parser.add_argument_group('measured effort (doc/effort.md)')
    effort.add_argument('--effort-kind', choices=EFFORT_KINDS, default='total',
                        help='what JointState.effort holds (default: total)')
    effort.add_argument('--external-method', choices=EXTERNAL_METHODS, default=OFFLINE_METHOD,
                        help=f'estimator of the external torque (default: {OFFLINE_METHOD})')
    effort.add_argument('--observer-gain', type=float, default=OBSERVER_GAIN, metavar='K',
                        help=f'momentum observer gain, 1/s (default: {OBSERVER_GAIN:g})')
    add_collision_arguments(effort)


def add_collision_arguments(parser: Any) -> None:
    """Add the collision detector's options (a parser or group), shared by the effort tools."""
    parser.add_argument('--collision-thresholds', type=float, nargs='+', metavar='TH',
                        help='|τ_ext| per joint (N·m or N; 0: joint not watched) above which '
                             'a collision is flagged, as the node\'s collision_thresholds '
                             '(process_bag: writes NS/collision, std_msgs/Bool, on every '
                             'change)')
    parser.add_argument('--collision-filter', type=float, default=COLLISION_FILTER,
                        metavar='S', help='time constant of the low-pass on τ_ext before the '
                                          'thresholds, s (0: off; default: %(default)g)')
    parser.add_argument('--collision-duration', type=float,
                        default=OFFLINE_COLLISION_DURATION, metavar='S',
                        help='a joint above its threshold this long raises the flag, s '
                             f'(default: %(default)g; the node\'s: {COLLISION_DURATION:g}, '
                             'doc/effort.md)')
    parser.add_argument('--collision-hold', type=float, default=COLLISION_HOLD, metavar='S',
                        help='every joint below its threshold this long clears it, s '
                             '(default: %(default)g)')


def collision_options(args: argparse.Namespace, dof: int) -> dict:
    """Return the :func:`process` keywords of the collision options; ConfigError if bad."""
    options = {'collision_thresholds': args.collision_thresholds,
               'collision_filter': args.collision_filter,
               'collision_duration': args.collision_duration,
               'collision_hold': args.collision_hold}
    try:
        CollisionDetector(options['collision_thresholds'] or (), dof, args.collision_filter,
                          args.collision_duration, args.collision_hold)
    except ValueError as error:
        raise ConfigError(str(error).replace('collision_', '--collision-')) from None
    return options


def processing_options(args: argparse.Namespace, dof: int) -> dict:
    """Return the keywords of :func:`process` those options give; ConfigError for a bad one."""
    if not args.max_gap > 0:
        raise ConfigError(f'--max-gap must be > 0 s, got {args.max_gap:g}')
    options = {'estimator': args.estimator, 'max_gap': args.max_gap,
               'position_resolution': args.position_resolution,
               'velocity_noise': args.velocity_noise, 'effort_kind': args.effort_kind,
               'external_method': args.external_method, 'observer_gain': args.observer_gain,
               **collision_options(args, dof)}
    for name in ('position_resolution', 'velocity_noise'):
        values = options[name]
        if values is not None:
            if len(values) not in (1, dof) or not all(0 < v < math.inf for v in values):
                raise ConfigError(f'--{name.replace("_", "-")} must be one positive number '
                                  f'or {dof}, got {" ".join(map(str, values))}')
            options[name] = values[0] if len(values) == 1 else values
    return options
