"""
Payload identification: the window equations, the fit, ``identify_payload``, the ring of samples.

Oracles: the window integrals against a plain loop over the grid intervals
(B̄·Δq̇ + the trapezoid rule of the rest, from the model's B(q) and terms);
the fit against equations made from the package's regressor with a known π
(exact), and against the package's own torques of the robot with the payload
attached (``with_payload``: the parallel-axis merge, itself tested against
Pinocchio in test_payload.py); ``identify_payload`` against MuJoCo, which
simulates the arm with the payload as a body of its own (``mujoco_truth``),
recorded with noisy sensors as a bag.
"""

from __future__ import annotations

import numpy as np
import pytest

from bag_tools import joint_state, serialize, write_bag
import mujoco_truth as truth
from prr_dynamics_ros.core.errors import IdentificationError
from prr_dynamics_ros.core.identification.payload import (
    fit_payload, identify_payload, PayloadEquations, payload_equations)
from prr_dynamics_ros.core.identification.windows import split_windows, window_points
from prr_dynamics_ros.core.effort.external import ExternalTorqueStage
from prr_dynamics_ros.core.live import LivePipeline, LiveSample, RecentSamples
from prr_dynamics_ros.core.model import RobotModel
from prr_dynamics_ros.core.robot import inertial
from prr_dynamics_ros.core.robot.chain import Link, with_payload
from prr_dynamics_ros.params.robot import load_robot, load_urdf
from prr_dynamics_ros.tools import identify_payload as tool
from urdf_oracle import UR5

LOAD = Link(2.0, [0.02, -0.03, 0.08],
            np.array([[0.010, 0.001, 0.0], [0.001, 0.012, 0.0005], [0.0, 0.0005, 0.008]]))


@pytest.fixture(scope='module')
def ur5():
    return load_urdf(UR5)


def _loaded(model: RobotModel, load: Link) -> RobotModel:
    return RobotModel(with_payload(model.chain, load), model.tip_link)


def _motion(dof: int, seconds: float = 10.0, seed: int = 2, jitter: float = 0.0):
    count = int(seconds * 1000)
    t = np.arange(count) * 1e-3 + jitter * np.random.default_rng(seed).uniform(0, 1e-3, count)
    q, qd, qdd = truth.reference(t, dof, seed)
    return t, q, qd, qdd


def _grid_integrals(model, t, q, qd, window, step):
    """Return the oracle: per window Σ ½(B_a + B_b)(q̇_b − q̇_a) + ½(h_a + h_b)(t_b − t_a)."""
    d = model.inverse_dynamics(q, qd, np.zeros_like(q))
    h = d.coriolis + d.gravity
    sums = {}
    first = 0
    count = len(t)
    while first < count - 1:
        w = int(np.floor((t[first] - t[0]) / window))
        # the intervals of window w, then its grid points: the first sample of each step
        last = first
        while last + 1 < count - 1 and int(np.floor((t[last + 1] - t[0]) / window)) == w:
            last += 1
        origin = t[0] + w * window
        points = [k for k in range(first, last + 1)
                  if k == first or step <= 0 or np.floor((t[k] - origin) / step)
                  != np.floor((t[k - 1] - origin) / step)] + [last + 1]
        total = np.zeros(model.dof)
        for a, b in zip(points[:-1], points[1:]):
            total += (0.5 * (d.mass_matrix[a] + d.mass_matrix[b]) @ (qd[b] - qd[a])
                      + 0.5 * (h[a] + h[b]) * (t[b] - t[a]))
        sums[w] = total / (t[last + 1] - t[first])
        first = last + 1
    return sums


@pytest.mark.parametrize('step', [0.0, 0.005, 0.013])
def test_window_points_integrate_the_inertia_as_momentum_and_the_rest_by_trapezoids(ur5, step):
    t, q, qd, _ = _motion(6, seconds=0.7, jitter=0.4)
    windows = split_windows(t, 0.05)
    points = window_points(windows, t, qd, step)
    d = ur5.inverse_dynamics(q[points.sample], qd[points.sample], points.acceleration)
    means = points.means(windows, np.asarray(d.torque - d.friction))
    oracle = _grid_integrals(ur5, t, q, qd, 0.05, step)
    window_of = windows.index[windows.starts]
    assert sorted(oracle) == window_of.tolist()
    for row, w in enumerate(window_of):
        np.testing.assert_allclose(means[row], oracle[w], rtol=1e-10, atol=1e-10)
    if step > 0:   # a coarser grid: fewer points than samples
        assert len(points.sample) < 0.6 * len(t)


def test_the_fit_recovers_pi_from_exact_equations(ur5):
    rng = np.random.default_rng(5)
    q, qd, qdd = (rng.uniform(-2, 2, (300, 6)) for _ in range(3))
    y = ur5.regressor(q, qd, qdd)[:, :, -10:]
    truth_pi = inertial.link_parameters(LOAD)
    fit = fit_payload(PayloadEquations(y, y @ truth_pi, 300))
    assert fit.fitted == 'full'
    np.testing.assert_allclose(fit.parameters, truth_pi, rtol=1e-9, atol=1e-11)
    assert fit.mass == pytest.approx(2.0, rel=1e-9)
    np.testing.assert_allclose(fit.com, LOAD.com, atol=1e-10)
    np.testing.assert_allclose(fit.inertia, LOAD.inertia, atol=1e-10)
    assert fit.parameter_values()['payload.inertia'] == pytest.approx(
        [0.010, 0.001, 0.0, 0.012, 0.0005, 0.008], abs=1e-9)


def test_an_inconsistent_least_squares_fit_becomes_the_nearest_consistent_payload(ur5):
    rng = np.random.default_rng(6)
    q, qd, qdd = (rng.uniform(-2, 2, (300, 6)) for _ in range(3))
    y = ur5.regressor(q, qd, qdd)[:, :, -10:]
    # inertia about the centre of mass with a negative moment: what noise can give
    bad = inertial.link_parameters(Link(2.0, LOAD.com, np.diag([0.01, 0.012, -0.002])))
    assert inertial.inconsistency(bad) is not None
    fit = fit_payload(PayloadEquations(y, y @ bad, 300))
    assert fit.fitted == 'full' and 'not physically consistent' in fit.note
    assert inertial.inconsistency(fit.parameters) is None
    assert np.linalg.eigvalsh(fit.inertia).min() > 0      # the parameters want it > 0
    assert fit.mass == pytest.approx(2.0, rel=0.01)
    np.testing.assert_allclose(fit.com, LOAD.com, atol=2e-3)


@pytest.mark.parametrize('current', [None, Link(0.7, [0.1, 0.0, -0.05], np.eye(3) * 0.002)])
def test_identify_payload_on_the_models_own_torques(ur5, current):
    t, q, qd, qdd = _motion(6)
    measured = _loaded(ur5, LOAD).inverse_dynamics(q, qd, qdd).torque
    model = ur5 if current is None else _loaded(ur5, current)   # the payload it has now
    fit = identify_payload(model, t, q, qd, measured, current)
    assert fit.fitted == 'full' and fit.windows == 200
    # the window integrals differ from the exact ones by the trapezoid rule only
    assert fit.mass == pytest.approx(2.0, rel=1e-4)
    np.testing.assert_allclose(fit.com, LOAD.com, atol=1e-5)
    np.testing.assert_allclose(fit.inertia, LOAD.inertia, atol=2e-5)


def test_a_slow_motion_gives_a_point_mass_and_says_the_inertia_is_not_determined(ur5):
    t = np.arange(10000) * 1e-3
    phase = np.random.default_rng(0).uniform(0, 6, 6)
    q = 0.3 + 0.8 * np.sin(0.3 * t[:, None] + phase)
    qd = 0.24 * np.cos(0.3 * t[:, None] + phase)
    qdd = -0.072 * np.sin(0.3 * t[:, None] + phase)
    noise = 0.05 * np.random.default_rng(1).standard_normal(q.shape)
    fit = identify_payload(ur5, t, q, qd, _loaded(ur5, LOAD).inverse_dynamics(
        q, qd, qdd).torque + noise)
    assert fit.fitted == 'point mass'
    assert 'does not determine the inertia' in fit.note
    assert not fit.inertia.any() and fit.parameter_values()['payload.inertia'] == [0.0] * 6
    assert fit.mass == pytest.approx(2.0, rel=0.01)
    np.testing.assert_allclose(fit.com, LOAD.com, atol=2e-3)


def test_inertia_columns_that_mimic_the_others_give_the_point_mass_fit():
    # columns 4-9 (the inertia) almost combinations of 0-3 (mass, first moment): the 10
    # parameters do not determine the mass, the 4 of a point mass do
    rng = np.random.default_rng(8)
    first = rng.standard_normal((400, 6, 4))
    y = np.concatenate([first, first @ rng.standard_normal((4, 6))
                        + 1e-6 * rng.standard_normal((400, 6, 6))], axis=2)
    point = Link(1.5, [0.05, -0.02, 0.1], np.zeros((3, 3)))
    target = y @ inertial.link_parameters(point) + 1e-3 * rng.standard_normal((400, 6))
    fit = fit_payload(PayloadEquations(y, target, 4000))
    assert fit.fitted == 'point mass' and 'a point mass, its mass and centre' in fit.note
    assert fit.mass == pytest.approx(1.5, rel=1e-3)
    np.testing.assert_allclose(fit.com, point.com, atol=1e-3)
    assert np.all(fit.com_error < 1e-3) and fit.mass_error < 1e-3


def test_a_static_pose_is_refused_naming_what_it_does_not_determine(ur5):
    t = np.arange(5000) * 1e-3
    q = np.tile([0.1, -1.0, 1.5, -1.0, 1.2, 0.5], (len(t), 1))
    still = np.zeros_like(q)
    measured = (_loaded(ur5, LOAD).inverse_dynamics(q, still, still).torque
                + 0.02 * np.random.default_rng(2).standard_normal(q.shape))
    with pytest.raises(IdentificationError, match=r'does not determine the centre of mass '
                                                  r'along .* \(tip link frame\)'):
        identify_payload(ur5, t, q, still, measured)


def test_no_payload_and_a_negative_mass(ur5):
    t, q, qd, qdd = _motion(6, seconds=4.0)
    noise = 0.05 * np.random.default_rng(3).standard_normal(q.shape)
    bare = ur5.inverse_dynamics(q, qd, qdd).torque
    fit = identify_payload(ur5, t, q, qd, bare + noise)
    assert fit.fitted == 'none' and fit.mass == 0.0 and 'within 3 standard errors' in fit.note
    assert fit.parameter_values() == {'payload.mass': 0.0, 'payload.com': [0.0] * 3,
                                      'payload.inertia': [0.0] * 6}
    heavier = _loaded(ur5, LOAD)      # the model has 2 kg more than the robot
    with pytest.raises(IdentificationError, match='mass is negative'):
        identify_payload(heavier, t, q, qd, bare + noise)


def test_bad_input_to_the_equations(ur5):
    t, q, qd, qdd = _motion(6, seconds=1.0)
    tau = ur5.inverse_dynamics(q, qd, qdd).torque
    with pytest.raises(IdentificationError, match='need time'):
        payload_equations(ur5, t, q[:, :3], qd, tau)
    with pytest.raises(IdentificationError, match='complete windows'):
        payload_equations(ur5, t[:300], q[:300], qd[:300], tau[:300])
    with pytest.raises(IdentificationError, match='must increase'):
        payload_equations(ur5, t[::-1], q, qd, tau)
    nan = tau.copy()
    nan[5, 2] = np.nan
    with pytest.raises(IdentificationError, match='finite'):
        payload_equations(ur5, t, q, qd, nan)


def test_recent_samples_keep_the_last_window_in_time_order():
    ring = RecentSamples(2, 1.0)
    for k in range(3000):       # 3 s at 1 kHz
        ring.append(10**18 + k * 1_000_000, [k, -k], [0.5 * k, 0.0], [1.0, 2.0])
    t, q, qd, effort = ring.latest()
    assert len(t) == 1001 and q[0, 0] == 1999 and q[-1, 0] == 2999     # the last second
    assert np.all(np.diff(t) > 0) and t[-1] == pytest.approx(2.999)
    np.testing.assert_array_equal(qd[:, 0], 0.5 * q[:, 0])
    assert effort.shape == (1001, 2)
    assert ring.count <= 2048           # grew by doubling to what a second holds, no more
    ring.resize(0.1)
    t, q, _, _ = ring.latest()
    assert len(t) == 101 and q[-1, 0] == 2999
    fast = RecentSamples(1, 0.5)        # 0.5 s at 10 kHz: bounded at 0.5 s × 2 kHz rows
    for k in range(20000):
        fast.append(k * 100_000, [k], [0.0], [0.0])
    assert fast.count == fast.limit == 1024
    assert fast.latest()[1][-1, 0] == 19999
    fast.clear()
    assert fast.count == 0 and len(fast.latest()[0]) == 0


PAYLOADS = {'ur5 1 kg': ('ur5', Link(1.0, [0.0, 0.05, 0.04], np.diag([0.002, 0.002, 0.001]))),
            'panda 2 kg': ('panda', Link(2.0, [0.03, -0.02, 0.09],
                                         np.diag([0.006, 0.008, 0.004]))),
            'ur5 3 kg': ('ur5', Link(3.0, [-0.04, 0.02, 0.12], np.diag([0.01, 0.012, 0.006])))}


@pytest.fixture(scope='module', params=sorted(PAYLOADS))
def recorded(request, tmp_path_factory):
    """Simulate a MuJoCo arm with a payload for 6 s; a bag of noisy sensors, 1 % effort noise."""
    robot, load = PAYLOADS[request.param]
    run = truth.simulate(robot, 6.0, continuous=True, payload=load)
    sensors = truth.measure(run, 'noisy', seed=3)
    effort = run.torque[sensors.rows] * (
        1 + 0.01 * np.random.default_rng(11).standard_normal(sensors.q.shape))
    messages = [(int(s), serialize(joint_state(int(s), run.joint_names, a, b, e)))
                for s, a, b, e in zip(sensors.stamp_ns, sensors.q, sensors.qd, effort)]
    directory = tmp_path_factory.mktemp('payload')
    bag = write_bag(directory / 'loaded', 'mcap', {
        '/joint_states': ('sensor_msgs/msg/JointState', messages)})
    return robot, load, bag, directory


def test_identify_payload_on_mujoco_within_the_targets(recorded, capsys):
    robot, load, bag, directory = recorded
    urdf, gravity, fixed = truth.ROBOTS[robot]
    output = directory / 'payload.yaml'
    args = [str(bag), '--urdf', str(urdf), '--gravity', *map(str, gravity), '--output',
            str(output)] + (['--fixed-joints', *fixed] if fixed else [])
    # a wrong payload to start from changes nothing: the fit replaces it
    assert tool.main(args + ['--payload-mass', '5', '--payload-com', '0', '0', '0.3']) == 0
    printed = capsys.readouterr().out
    assert 'payload mass' in printed and f'wrote {output}' in printed
    fitted = load_robot(output)          # what --config and --params-file read
    bare = truth.package_model(robot)
    tip = np.subtract(fitted.inertial_parameters, bare.inertial_parameters)[-10:]
    mass, com = tip[0], tip[1:4] / tip[0]
    assert mass == pytest.approx(load.mass, rel=0.03)           # the targets
    assert np.linalg.norm(com - load.com) < 0.01
    assert np.allclose(fitted.inertial_parameters[:-10], bare.inertial_parameters[:-10])


def test_the_live_pipelines_samples_give_the_payload_of_a_partly_excited_inertia():
    # The node's ring: q, the Kalman filter's q̇ (noisier than the offline estimator's) and
    # the efforts. Its inertia errors are above the limit, and a point mass fitted instead
    # of the 10 parameters took what the inertia does into the mass: -1.8 %, 3 mm.
    load = Link(3.0, [-0.04, 0.02, 0.12], np.diag([0.01, 0.012, 0.006]))
    run = truth.simulate('ur5', 6.0, continuous=True, payload=load)
    sensors = truth.measure(run, 'noisy', seed=3)
    effort = run.torque[sensors.rows] * (
        1 + 0.01 * np.random.default_rng(11).standard_normal(sensors.q.shape))
    model = truth.package_model('ur5')
    pipeline = LivePipeline(model, estimator='kalman',
                            external=ExternalTorqueStage(model, 'total'))
    ring = RecentSamples(6, 5.0)
    for k, stamp in enumerate(sensors.stamp_ns):
        result = pipeline.process(int(stamp), run.joint_names, sensors.q[k].tolist(),
                                  sensors.qd[k].tolist(), effort[k].tolist())
        if result.__class__ is LiveSample:
            ring.append(int(stamp), result.q, result.qd, result.effort)
    fit = identify_payload(model, *ring.latest())
    assert fit.mass == pytest.approx(load.mass, rel=0.005), fit.describe()
    assert np.linalg.norm(fit.com - load.com) < 1e-3, fit.describe()


def test_identify_payload_refuses_a_bag_without_efforts_or_motion(tmp_path, capsys):
    names = truth.package_model('ur5').joint_names
    still = [0.1, -1.0, 1.5, -1.0, 1.2, 0.5]
    stamps = [truth.T0_NS + k * 1_000_000 for k in range(2000)]
    model = _loaded(truth.package_model('ur5'), LOAD)     # 2 kg held still
    tau = model.inverse_dynamics(np.array(still), np.zeros(6), np.zeros(6)).torque
    cases = {
        'no efforts': ([(s, serialize(joint_state(s, names, still, [0.0] * 6))) for s in stamps],
                       'usable samples with efforts'),
        'no motion': ([(s, serialize(joint_state(s, names, still, [0.0] * 6, tau)))
                       for s in stamps], 'the motion does not determine'),
    }
    for name, (messages, reason) in cases.items():
        bag = write_bag(tmp_path / name.replace(' ', '_'), 'mcap',
                        {'/joint_states': ('sensor_msgs/msg/JointState', messages)})
        output = tmp_path / f'{name}.yaml'
        assert tool.main([str(bag), '--urdf', str(UR5), '--output', str(output)]) == 1
        err = capsys.readouterr().err
        assert err.startswith('identify_payload: error: ') and reason in err
        assert err.count('\n') == 1 and 'Traceback' not in err
        assert not output.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['no_efforts', 'no_motion']
    assert tool.main([str(bag), '--urdf', str(UR5), '--window', '0']) == 2
    assert '--window must be > 0' in capsys.readouterr().err
