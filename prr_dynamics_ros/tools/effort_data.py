"""
A recording's measured effort next to the model's torque: the input of the effort tools.

Reads a JointState topic through :mod:`..io.bags` (the checks and drop
reasons of ``process_bag``, effort included), estimates q̇ and q̈ with the
offline estimator (:func:`..core.estimation.estimate_derivatives`, zero-phase
local polynomial fits, split at gaps) and computes the model's dynamics at
every sample that carries efforts.  The whole recording is held in memory
(about 1 KB per sample for six joints).
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..core.estimation.settings import encoder_resolution
from ..core.estimation.offline import estimate_derivatives
from ..core.effort.external import EFFORT_KINDS, measured_total_torque
from ..core.model import RobotModel
from ..core.dynamics.kernels import Dynamics
from ..io.bags import BagError, JointStateBag
from ..schema import Drop, JOINT_STATES_BAG

#: Messages read per step.
CHUNK = 16384


def add_effort_bag_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the recording the effort tools read: BAG, ``--topic`` and ``--effort-kind``."""
    parser.add_argument('bag', metavar='BAG', type=Path, help='rosbag2 bag or ROS 1 .bag')
    parser.add_argument('--topic', default=JOINT_STATES_BAG,
                        help=f'JointState topic (default: {JOINT_STATES_BAG})')
    parser.add_argument('--effort-kind', choices=EFFORT_KINDS[:2], default='total',
                        help='what JointState.effort holds (default: total)')


@dataclass
class EffortData:
    """
    Samples with efforts: time [s from the first], q, q̇, q̈, the model's dynamics, τ_measured.

    ``measured`` is the total joint torque (gravity added back for
    ``gravity_compensated`` efforts), (N, n) in model order, N or N·m.
    ``dropped`` counts the dropped samples by reason; ``repeated`` the
    samples left out as repeats of the one before (``drop_repeated``).
    """

    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    dynamics: Dynamics
    measured: np.ndarray
    messages: int
    dropped: Counter
    repeated: int = 0


def load_effort(path: str | Path, topic: str, model: RobotModel, effort_kind: str = 'total',
                drop_repeated: bool = False, report: Callable[[str], None] | None = None
                ) -> EffortData:
    """
    Read ``topic`` of bag ``path`` and return its samples with efforts.

    With ``drop_repeated``, a sample whose positions and efforts all equal
    the sample's before (a driver that publishes its last values again, on
    a new stamp, when no new ones came: a held sample) is left out before
    q̇ and q̈ are estimated, as its stamp is not the time of its values.

    Raises :class:`BagError` for a bad bag or topic, and when fewer than 10
    usable samples carry efforts for every model joint.  ``report``
    receives the line about a recording that was not closed (read up to
    its last complete record).
    """
    stamps, positions, velocities, measured_flags, efforts = [], [], [], [], []
    dropped: Counter = Counter()
    messages = 0
    last = np.iinfo(np.int64).min
    with JointStateBag(path, topic, report=report) as bag:
        decoder = bag.decoder(model.joint_names, effort=True)
        for _, raws in bag.chunks(CHUNK):
            states = decoder.decode(raws)
            messages += len(raws)
            valid = np.flatnonzero(states.status == Drop.OK)
            stamp = states.stamp_ns[valid]
            running = np.maximum.accumulate(np.concatenate([[last], stamp]))
            states.status[valid[stamp <= running[:-1]]] = Drop.NON_INCREASING_STAMP
            last = int(running[-1])
            for code, count in zip(*np.unique(states.status[states.status != Drop.OK],
                                              return_counts=True)):
                dropped[Drop(code).reason] += int(count)
            keep = (states.status == Drop.OK) & np.isfinite(states.effort).all(axis=1)
            stamps.append(states.stamp_ns[keep])
            positions.append(states.position[keep])
            velocities.append(np.nan_to_num(states.velocity[keep]))
            measured_flags.append(states.has_velocity[keep])
            efforts.append(states.effort[keep])
    stamp_ns = np.concatenate(stamps) if stamps else np.zeros(0, np.int64)
    if len(stamp_ns) < 10:
        raise BagError(f'topic {topic!r} in bag {str(path)!r} has {len(stamp_ns)} usable samples '
                       f'with efforts for the joints {", ".join(model.joint_names)} of '
                       f'{messages} messages (need at least 10)'
                       + (f'; dropped: {dict(dropped)}' if dropped else ''))
    q = np.concatenate(positions)
    flags = np.concatenate(measured_flags)
    effort = np.concatenate(efforts)
    velocity = np.concatenate(velocities)
    repeated = 0
    if drop_repeated:
        fresh = np.ones(len(q), bool)
        fresh[1:] = np.any(q[1:] != q[:-1], axis=1) | np.any(effort[1:] != effort[:-1], axis=1)
        repeated = int(np.count_nonzero(~fresh))
        columns = (stamp_ns, q, flags, effort, velocity)
        stamp_ns, q, flags, effort, velocity = (x[fresh] for x in columns)
    resolution = encoder_resolution([joint.type for joint in model.chain.joints])
    qd, qdd = estimate_derivatives(stamp_ns, q, velocity, flags,
                                   position_resolution=resolution)
    dynamics = model.inverse_dynamics(q, qd, qdd)
    measured = measured_total_torque(effort, dynamics.gravity, effort_kind)
    return EffortData((stamp_ns - stamp_ns[0]) * 1e-9, q, qd, qdd, dynamics, measured,
                      messages, dropped, repeated)
