"""Feedforward of planned trajectories (Python API): exact τ, differentiation, refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from oracles import lagrange_prr
from prr_dynamics_ros.core.feedforward import feedforward
from prr_dynamics_ros.core.errors import TrajectoryError
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.core.robot.prr import report_trajectory

NAMES = ['joint1', 'joint2', 'joint3']


def test_exact_points_against_the_lagrangian_in_any_joint_order():
    times = np.linspace(0.0, 3.0, 50)
    q, qd, qdd = report_trajectory(times)
    order = [1, 2, 0]
    result = feedforward(load_robot(), [NAMES[i] for i in order], times, q[:, order],
                         qd[:, order], qdd[:, order])
    expected = lagrange_prr(q, qd, qdd)[0]
    np.testing.assert_allclose(result.effort, expected[:, order], rtol=0, atol=1e-8)
    assert result.differentiated == ()


def test_missing_accelerations_are_differentiated():
    times = np.linspace(0.0, 1.0, 1001)
    q, qd, qdd = report_trajectory(times)
    model = load_robot()
    result = feedforward(model, NAMES, times, q, qd)
    exact = model.inverse_dynamics(q, qd, qdd).torque
    assert result.differentiated == ('accelerations',)
    assert np.abs(result.effort - exact).max() < 1e-3 * np.abs(exact).max()
    both = feedforward(model, NAMES, times, q)
    assert both.differentiated == ('velocities', 'accelerations')
    assert np.abs(both.effort - exact).max() < 1e-2 * np.abs(exact).max()


@pytest.mark.parametrize('change, message', [
    (lambda a: {**a, 'joint_names': NAMES[:2], 'positions': a['positions'][:, :2]},
     'missing joints'),
    (lambda a: {**a, 'joint_names': [*NAMES, 'x']}, 'not in the model'),
    (lambda a: {**a, 'velocities': a['velocities'][:, :2]}, 'mismatched lengths'),
    (lambda a: {**a, 'times': a['times'][::-1]}, 'does not increase'),
    (lambda a: {**a, 'times': np.zeros(len(a['times']))}, 'does not increase'),
    (lambda a: {**a, 'accelerations': np.full_like(a['positions'], math.nan)}, 'NaN'),
    (lambda a: {**a, 'times': a['times'][:1], 'positions': a['positions'][:1],
                'velocities': None, 'accelerations': None}, 'one point'),
], ids=['missing', 'unknown', 'lengths', 'decreasing', 'equal', 'nan', 'one-point'])
def test_bad_trajectories_refused(change, message):
    times = np.linspace(0.0, 1.0, 5)
    q, qd, qdd = report_trajectory(times)
    arrays = {'joint_names': NAMES, 'times': times, 'positions': q, 'velocities': qd,
              'accelerations': qdd}
    with pytest.raises(TrajectoryError, match=message):
        feedforward(load_robot(), **change(arrays))
