"""
Feedforward torques of a planned trajectory: τ at each point, exact, in one batch.

A trajectory is given as trajectory_msgs/JointTrajectory holds it: joint
names, and per point the time from start [s], positions, and optionally
velocities and accelerations (all points have them or none does).  No
estimation: the given q, q̇, q̈ go into the dynamics as they are.  Points
without accelerations (or velocities) are differentiated over the times
(second-order finite differences, one-sided at the ends, ``np.gradient``);
:attr:`Feedforward.differentiated` says which were.  No ROS imports here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .errors import ConfigError, TrajectoryError
from .model import RobotModel


@dataclass(frozen=True)
class Feedforward:
    """
    The torques of a trajectory.

    ``effort`` (N, n) in the trajectory's joint order [N or N·m], τ with
    every term (friction included); ``differentiated`` lists what was
    computed from the times (``'velocities'``, ``'accelerations'``).
    """

    effort: np.ndarray
    differentiated: tuple[str, ...]


def _array(name: str, values: ArrayLike, shape: tuple[int, int]) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise TrajectoryError(f'{name}: not numbers or mismatched lengths') from None
    if array.shape != shape:
        raise TrajectoryError(f'{name}: shape {array.shape}, expected {shape} '
                              f'(points × joints): mismatched lengths')
    if not np.isfinite(array).all():
        raise TrajectoryError(f'{name}: NaN or inf')
    return array


def _derivative(values: np.ndarray, times: np.ndarray) -> np.ndarray:
    return np.gradient(values, times, axis=0, edge_order=2 if len(times) > 2 else 1)


def feedforward(model: RobotModel, joint_names: Sequence[str], times: ArrayLike,
                positions: ArrayLike, velocities: ArrayLike | None = None,
                accelerations: ArrayLike | None = None) -> Feedforward:
    """
    τ at every point of a trajectory, computed as one batch.

    ``joint_names`` (n,) may be in any order and must hold every joint of
    ``model`` and no other; ``times`` (N,) strictly increasing [s];
    ``positions``, ``velocities``, ``accelerations`` (N, n) in the order of
    ``joint_names`` (m or rad and their derivatives).  ``None`` (or empty)
    velocities or accelerations are differentiated over ``times``.  Raises
    :class:`TrajectoryError` with the reason.
    """
    names = list(joint_names)
    if len(set(names)) != len(names):
        raise TrajectoryError(f'duplicate joint names {names}')
    missing = [name for name in model.joint_names if name not in names]
    if missing:
        raise TrajectoryError(f'missing joints {missing} (the model has {model.joint_names})')
    unknown = [name for name in names if name not in model.joint_names]
    if unknown:
        raise TrajectoryError(f'joints {unknown} are not in the model {model.joint_names}')
    t = np.asarray(times, dtype=float).reshape(-1)
    count, n = len(t), len(names)
    if count == 0:
        raise TrajectoryError('no points')
    if not np.isfinite(t).all():
        raise TrajectoryError('time_from_start: NaN or inf')
    q = _array('positions', positions, (count, n))
    derived = []
    given = {}
    for name, values in (('velocities', velocities), ('accelerations', accelerations)):
        if values is None or np.size(values) == 0:
            given[name] = None
        else:
            given[name] = _array(name, values, (count, n))
    if count > 1 and not (np.diff(t) > 0).all():
        raise TrajectoryError('time_from_start does not increase strictly')
    if given['velocities'] is None or given['accelerations'] is None:
        if count < 2:
            raise TrajectoryError('one point without velocities or accelerations: nothing to '
                                  'differentiate over')
    qd = given['velocities']
    if qd is None:
        qd, derived = _derivative(q, t), ['velocities']
    qdd = given['accelerations']
    if qdd is None:
        qdd = _derivative(qd, t)
        derived.append('accelerations')
    order = [names.index(name) for name in model.joint_names]
    back = np.argsort(order)
    try:
        torque = model.inverse_dynamics(q[:, order], qd[:, order], qdd[:, order]).torque
    except ConfigError as error:
        raise TrajectoryError(str(error)) from None
    effort = np.ascontiguousarray(torque[:, back])
    if not np.isfinite(effort).all():
        raise TrajectoryError('non-finite torque')
    return Feedforward(effort, tuple(derived))
