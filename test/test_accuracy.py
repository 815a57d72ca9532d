"""Estimators against MuJoCo: the package's model agrees with it, and q̈ estimates meet targets."""

from __future__ import annotations

import numpy as np
import pytest

import mujoco_truth as truth
from prr_dynamics_ros.core.estimation.settings import encoder_resolution
from prr_dynamics_ros.core.estimation.offline import estimate_derivatives
from prr_dynamics_ros.core.estimation.settings import DEFAULT_ESTIMATOR
from prr_dynamics_ros.core.live import LivePipeline


@pytest.fixture(scope='module')
def prr_run():
    return truth.simulate('prr', duration=5.0)


@pytest.mark.parametrize('robot, bound', [('prr', 1e-9), ('ur5', 1e-9), ('panda', 2e-3)])
def test_model_agrees_with_mujoco_on_exact_motion(robot, bound):
    # Exact q, q̇, q̈ of the simulation: RNEA must give back the applied torque.  The PRR and
    # the UR5 agree to rounding.  On the Panda MuJoCo's velocity terms differ from the
    # package's (and Pinocchio's, which test_urdf matches to 1e-8) by up to 0.17 % of a
    # joint's peak torque (0.07 % RMS); its gravity and mass matrix agree to rounding.
    run = truth.simulate(robot, duration=1.0)
    ours = truth.package_model(robot).inverse_dynamics(run.q, run.qd, run.qdd).torque
    error = np.abs(ours - run.torque).max(0) / truth.scale(run.torque)
    assert error.max() <= bound, error


def _offline(model, stream, run):
    qd, qdd = estimate_derivatives(stream.stamp_ns, stream.q, stream.qd,
                                   position_resolution=encoder_resolution(run.joint_types))
    return model.inverse_dynamics(stream.q, qd, qdd).torque


def _live(model, stream):
    pipeline = LivePipeline(model, estimator=DEFAULT_ESTIMATOR)
    velocities = stream.qd.tolist() if stream.qd is not None else [()] * len(stream.q)
    rows, torque = [], []
    for k, (stamp, q, qd) in enumerate(zip(stream.stamp_ns.tolist(), stream.q.tolist(),
                                           velocities)):
        result = pipeline.process(stamp, model.joint_names, q, qd)
        if result is not None and stamp - stream.stamp_ns[0] >= 0.3e9:
            rows.append(k)
            torque.append(result.terms['torque'])
    return np.array(rows), np.array(torque)


@pytest.mark.parametrize('case', truth.CASES)
def test_default_estimators_meet_the_targets_on_the_prr(prr_run, case):
    # Targets of the defaults, untuned: offline ≤ 1 % of each joint's peak torque (0.5 % on
    # clean data), live ≤ 5 % with a lag ≤ 20 ms.
    run = prr_run
    model = truth.package_model('prr')
    stream = truth.measure(run, case)
    tau = run.torque[stream.rows]
    offline = truth.rms_error(_offline(model, stream, run), tau)
    assert offline.max() <= (0.005 if case == 'clean' else 0.01), offline
    rows, estimate = _live(model, stream)
    live = truth.rms_error(estimate, tau[rows])
    assert live.max() <= 0.05, live
    assert abs(truth.lag(estimate, tau[rows], 1e-3)) <= 0.020
    if case == 'noisy':  # and today's finite differences are far off: the case is hard
        qd, qdd = estimate_derivatives(stream.stamp_ns, stream.q, stream.qd,
                                       method='finite_difference')
        old = truth.rms_error(model.inverse_dynamics(stream.q, qd, qdd).torque, tau)
        assert old.min() > 0.2
