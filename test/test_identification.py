"""
Friction identification on simulated UR5s whose joints have friction the controller ignores.

Two independent simulators: Pinocchio (:mod:`pinocchio_sim`, the per-sample
fit on exact samples) and MuJoCo (:mod:`mujoco_truth`, friction applied as a
known torque at every RK4 step; the windowed fit and ``identify_friction``
on a noisy stream, as the benchmark runs them, for 4 s; the installed node
with the params file it writes, over real DDS).
"""

from __future__ import annotations

from bag_tools import joint_state, serialize, write_bag
import mujoco_truth as truth
from node_harness import joint_state as node_joint_state, Peer, Process, T0_NS, TERMS
import numpy as np
from pinocchio_sim import DT, simulate
from prr_dynamics_ros.core.estimation.settings import encoder_resolution
from prr_dynamics_ros.core.estimation.offline import estimate_derivatives
from prr_dynamics_ros.core.identification.friction import fit_friction, fit_friction_windows
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.params.robot import load_urdf
from prr_dynamics_ros.tools import identify_friction
import pytest
from urdf_oracle import UR5

DAMPING = np.array([2.0, 3.0, 1.5, 0.4, 0.3, 0.2])    # N·m·s/rad
COULOMB = np.array([1.2, 2.5, 1.0, 0.5, 0.4, 0.3])    # N·m
HOME = np.array([0.0, -1.0, 1.5, -1.0, 1.2, 0.5])
UR5_JOINTS = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
              'wrist_2_joint', 'wrist_3_joint')


@pytest.fixture(scope='module')
def rubbing_ur5():
    return simulate(UR5, (0, 0, -9.81), 4.0, HOME, np.linspace(0.3, 0.5, 6),
                    np.linspace(0.4, 0.9, 6), damping=DAMPING, coulomb=COULOMB)


def _residual(run, noise: float = 0.0, offset: np.ndarray | float = 0.0):
    model = load_urdf(UR5, gravity=(0, 0, -9.81))
    qdd = np.diff(run.qd, axis=0) / DT     # the torque is held: the interval's acceleration
    rigid = model.inverse_dynamics(run.q[:-1], run.qd[:-1], qdd).torque
    measured = run.tau[:-1] * (1 + noise * np.random.default_rng(3).normal(size=rigid.shape))
    return run.qd[:-1], measured + offset - rigid


def test_recovers_viscous_and_coulomb_friction(rubbing_ur5):
    qd, residual = _residual(rubbing_ur5)
    fits = fit_friction(qd, residual)
    # the simulation's friction is exactly this model: only the samples at the
    # zero crossings of q̇ (within a 1 ms period) disagree with it
    np.testing.assert_allclose([f.viscous for f in fits], DAMPING, rtol=0.01)
    np.testing.assert_allclose([f.coulomb for f in fits], COULOMB, rtol=0.01)
    assert all(f.r_squared > 0.99 for f in fits)


def test_noisy_effort_within_the_target_and_the_reported_errors(rubbing_ur5):
    qd, residual = _residual(rubbing_ur5, noise=0.01, offset=np.linspace(-1, 1, 6))
    fits = fit_friction(qd, residual, offset=True)
    for fit, b, c, o in zip(fits, DAMPING, COULOMB, np.linspace(-1, 1, 6)):
        assert abs(fit.viscous - b) <= max(0.05 * b, 0.02, 4 * fit.viscous_error)
        assert abs(fit.coulomb - c) <= max(0.05 * c, 0.02, 4 * fit.coulomb_error)
        assert abs(fit.offset - o) <= max(0.02, 4 * fit.offset_error)
        assert 0 < fit.viscous_error < 0.05 * b


def test_bad_motion_is_refused():
    qd = np.tile(np.linspace(0.1, 1.0, 50)[:, None], (1, 2))
    with pytest.raises(ValueError, match='joint 1 moved in one direction only'):
        fit_friction(qd, qd, offset=True)
    with pytest.raises(ValueError, match='need more than 2'):
        fit_friction(np.zeros((50, 1)), np.zeros((50, 1)))
    with pytest.raises(ValueError, match=r'must both be \(N, n\)'):
        fit_friction(np.zeros((5, 2)), np.zeros((5, 3)))


def _within_target(got, want) -> bool:
    """Return whether ``got`` meets the target: within 5 % or 0.02, whichever is larger."""
    return bool(np.all(np.abs(np.asarray(got) - want) <= np.maximum(0.05 * want, 0.02)))


@pytest.fixture(scope='module')
def mujoco_stream():
    """Simulate MuJoCo's UR5 with known friction for 4 s; noisy sensors, 1 % effort noise."""
    run = truth.simulate('ur5', 4.0, continuous=True, damping=DAMPING, coulomb=COULOMB)
    sensors = truth.measure(run, 'noisy', seed=3)
    rng = np.random.default_rng(11)
    effort = run.torque[sensors.rows] * (1 + 0.01 * rng.standard_normal(sensors.q.shape))
    return run, sensors, effort


def test_mujoco_truth_is_the_friction_model(mujoco_stream):
    run, _, _ = mujoco_stream
    np.testing.assert_allclose(run.friction, DAMPING * run.qd + COULOMB * np.sign(run.qd))
    model = truth.package_model('ur5')
    rigid = model.inverse_dynamics(run.q, run.qd, run.qdd)
    # the motor torque = the rigid body's + the friction, at every sample
    np.testing.assert_allclose(run.torque, rigid.torque + run.friction, atol=1e-6)


def test_windowed_fit_on_mujoco_within_the_target_and_its_errors(mujoco_stream):
    _, sensors, effort = mujoco_stream
    model = truth.package_model('ur5')
    qd, qdd = estimate_derivatives(sensors.stamp_ns, sensors.q, sensors.qd,
                                   position_resolution=encoder_resolution(['revolute'] * 6))
    dynamics = model.inverse_dynamics(sensors.q, qd, qdd)
    time = (sensors.stamp_ns - sensors.stamp_ns[0]) * 1e-9
    bias = np.linspace(-1.0, 1.0, 6)
    for offset in (False, True):
        known = effort + (bias if offset else 0.0) - dynamics.coriolis - dynamics.gravity
        fits = fit_friction_windows(time, qd, dynamics.mass_matrix, known, offset=offset,
                                    min_speed=0.1)
        viscous = np.array([f.viscous for f in fits])
        coulomb = np.array([f.coulomb for f in fits])
        assert _within_target(viscous, DAMPING), viscous
        assert _within_target(coulomb, COULOMB), coulomb
        # the reported standard errors hold: every error within 3.5 of them
        assert np.all(np.abs(viscous - DAMPING) <= 3.5 * np.array([f.viscous_error for f in fits]))
        assert np.all(np.abs(coulomb - COULOMB) <= 3.5 * np.array([f.coulomb_error for f in fits]))
        if offset:
            offsets = np.array([f.offset for f in fits])
            assert np.all(np.abs(offsets - bias)
                          <= np.maximum(0.02, 3.5 * np.array([f.offset_error for f in fits])))
        assert all(f.windows > 40 and f.r_squared > 0.99 for f in fits)


def test_windowed_fit_of_held_torques_on_mujoco():
    # the torque held over each 1 ms period (a controller's command, reported at its
    # stamp): taken as instantaneous it acts 0.5 ms late (viscous -6 % on shoulder_pan)
    run = truth.simulate('ur5', 4.0, damping=DAMPING, coulomb=COULOMB)
    sensors = truth.measure(run, 'noisy', seed=5)
    model = truth.package_model('ur5')
    qd, qdd = estimate_derivatives(sensors.stamp_ns, sensors.q, sensors.qd,
                                   position_resolution=encoder_resolution(['revolute'] * 6))
    dynamics = model.inverse_dynamics(sensors.q, qd, qdd)
    time = (sensors.stamp_ns - sensors.stamp_ns[0]) * 1e-9
    fits = fit_friction_windows(time, qd, dynamics.mass_matrix,
                                -dynamics.coriolis - dynamics.gravity, min_speed=0.1,
                                held=run.torque[sensors.rows])
    assert _within_target([f.viscous for f in fits], DAMPING)
    assert _within_target([f.coulomb for f in fits], COULOMB)


@pytest.fixture(scope='module')
def identified(mujoco_stream, tmp_path_factory):
    """Write the MuJoCo stream as a bag; return it and identify_friction's params file."""
    _, sensors, effort = mujoco_stream
    names = truth.package_model('ur5').joint_names
    messages = [(int(s), serialize(joint_state(int(s), names, a, b, e)))
                for s, a, b, e in zip(sensors.stamp_ns, sensors.q, sensors.qd, effort)]
    directory = tmp_path_factory.mktemp('identified')
    bag = write_bag(directory / 'rubbing', 'mcap', {
        '/joint_states': ('sensor_msgs/msg/JointState', messages)})
    output = directory / 'friction.yaml'
    assert identify_friction.main([str(bag), '--urdf', str(UR5), '--output', str(output)]) == 0
    return bag, output


def test_identify_friction_on_mujoco_writes_a_loadable_params_file(identified, capsys):
    bag, output = identified
    fitted = load_robot(output).chain.joints    # what --config and --params-file read
    assert _within_target([j.damping for j in fitted], DAMPING)
    assert _within_target([j.friction for j in fitted], COULOMB)
    assert identify_friction.main([str(bag), '--urdf', str(UR5), '--held-effort']) == 0
    printed = capsys.readouterr().out
    assert 'windows' in printed and all(name in printed for name in UR5_JOINTS)
    assert identify_friction.main([str(bag), '--urdf', str(UR5), '--window', '0']) == 2
    assert '--window must be > 0' in capsys.readouterr().err


def test_windowed_fit_leaves_out_gaps_and_slow_windows():
    t = np.arange(2000) * 1e-3
    qd = np.column_stack([np.sin(2 * np.pi * t), np.full_like(t, 0.05)])
    qdd = np.column_stack([2 * np.pi * np.cos(2 * np.pi * t), np.zeros_like(t)])
    mass = np.tile(np.diag([3.0, 1.0]), (len(t), 1, 1))
    known = 3.0 * qdd + 2.0 * qd + 0.5 * np.sign(qd)    # B q̈ + friction
    plain = fit_friction_windows(t, qd[:, :1], mass[:, :1, :1], known[:, :1], window=0.05)
    # exact but for the trapezoid rule over 1 ms intervals
    assert plain[0].viscous == pytest.approx(2.0, abs=1e-3)
    assert plain[0].coulomb == pytest.approx(0.5, abs=1e-3)
    gapped = np.concatenate([t[:1240], t[1240:] + 1.0])    # a 1 s gap at full speed
    fits = fit_friction_windows(gapped, qd[:, :1], mass[:, :1, :1], known[:, :1], window=0.05)
    assert fits[0].windows < plain[0].windows     # the gap's window is left out, not fitted
    assert fits[0].viscous == pytest.approx(2.0, abs=1e-3)
    with pytest.raises(ValueError, match='joint 2: 0 usable windows, need more than 2'):
        fit_friction_windows(t, qd, mass, known, min_speed=0.1)
    with pytest.raises(ValueError, match='window must be > 0'):
        fit_friction_windows(t, qd, mass, known, window=0.0)
    with pytest.raises(ValueError, match='need time'):
        fit_friction_windows(t, qd, mass[:, :1], known)
    with pytest.raises(ValueError, match='held must be'):
        fit_friction_windows(t, qd, mass, known, held=known[:, :1])


def test_the_installed_node_runs_with_the_identified_params_file(
        identified, colcon_install, context, processes, peers, tmp_path):
    _, output = identified
    fitted = load_robot(output)
    viscous = np.array([j.damping for j in fitted.chain.joints])
    coulomb = np.array([j.friction for j in fitted.chain.joints])
    node = Process(colcon_install, 'inverse_dynamics_node',
                   ['--ros-args', '--params-file', str(output), '-r',
                    'joint_states:=/identified_in'], tmp_path / 'node.log')
    processes.append(node)
    peer = Peer(context, '/identified_in', '/inverse_dynamics', TERMS + ('friction',))
    peers.append(peer)
    peer.wait_connected()

    def message(k: int):
        t = k * 1e-3
        phase = np.arange(6.0)
        return node_joint_state(T0_NS + k * 1_000_000, fitted.joint_names,
                                0.5 * np.sin(t + phase), 0.5 * np.cos(2 * t + phase))
    k = 0
    while not peer.stamps:      # DDS may drop the first samples right after discovery
        peer.publisher.publish(message(k))
        k += 1
        peer.executor.spin_once(timeout_sec=0.02)
        assert k < 2000, 'no output from the node'
    ks = range(k, k + 50)
    peer.send([message(j) for j in ks], [T0_NS + j * 1_000_000 for j in ks])
    for got in peer.received['/inverse_dynamics/friction'][-50:]:
        v = np.array(got.velocity)
        np.testing.assert_allclose(got.effort, viscous * v + coulomb * np.sign(v), atol=1e-9)
    assert node.stop() == 0
    assert 'Traceback' not in node.output()
