"""
Measured effort against simulations: τ_ext, collisions and the tip wrench, live and offline.

The truth is Pinocchio's forward dynamics of a UR5 under computed-torque
control (:mod:`pinocchio_sim`), pushed at its tip for 0.6 s with the
controller unaware of it; the package only sees a JointState stream with
the sensor noise of the real-data issue (17-bit positions, σ 0.01 rad/s
velocities) and motor torques with 1 % noise, as a robot reports them.
"""

from __future__ import annotations

import json
import math

from bag_tools import joint_state, read_bag, serialize, stamp_ns, write_bag
import numpy as np
from pinocchio_sim import simulate
from prr_dynamics_ros.core.live import LivePipeline, LiveSample
from prr_dynamics_ros.core.errors import ConfigError
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.core.estimation.offline import estimate_derivatives
from prr_dynamics_ros.core.effort.external import ExternalTorqueStage, ExternalTorqueStream
from prr_dynamics_ros.core.dynamics.kinematics import joint_frames
from prr_dynamics_ros.params.robot import load_urdf
from prr_dynamics_ros.schema import Drop
from prr_dynamics_ros.tools import compare_effort, identify_friction, process_bag
import pytest
from urdf_oracle import UR5
import yaml

PUSH = (0.7, 1.3)                       # s
FORCE = np.array([30.0, -20.0, 40.0])   # N, at the tip link origin, in the base frame
HOME = np.array([0.0, -1.0, 1.5, -1.0, 1.2, 0.5])
T0 = 1_700_000_000_000_000_000
RESOLUTION = 2 * math.pi / 2 ** 17
DAMPING = np.array([2.0, 3.0, 1.5, 0.4, 0.3, 0.2])    # N·m·s/rad
COULOMB = np.array([1.2, 2.5, 1.0, 0.5, 0.4, 0.3])    # N·m
#: Each joint's error is judged against its own peak |τ_ext|, at least this share of the
#: largest joint's: the push loads the wrist far less than the shoulder (wrist_1 about a
#: sixth), so a bound on the largest joint's scale would let a sign error there pass.
FLOOR = 0.05


def joint_scale(tau_ext: np.ndarray) -> np.ndarray:
    """Return each joint's scale for the error bounds: its peak |τ_ext|, with the floor."""
    peak = np.abs(tau_ext).max(axis=0)
    return np.maximum(peak, FLOOR * peak.max())


def _sensors(run, seed: int = 1):
    """Stamps [ns], quantised q, noisy q̇ and efforts with 1 % noise."""
    rng = np.random.default_rng(seed)
    q = np.round(run.q / RESOLUTION) * RESOLUTION
    qd = run.qd + 0.01 * rng.standard_normal(run.qd.shape)
    effort = run.tau * (1 + 0.01 * rng.standard_normal(run.tau.shape))
    return T0 + np.round(run.t * 1e9).astype(np.int64), q, qd, effort


@pytest.fixture(scope='module')
def model():
    return load_urdf(UR5, gravity=(0, 0, -9.81))


@pytest.fixture(scope='module')
def pushed():
    run = simulate(UR5, (0, 0, -9.81), 2.0, HOME, np.linspace(0.2, 0.4, 6),
                   np.linspace(0.3, 0.8, 6),
                   force=lambda t: FORCE if PUSH[0] <= t < PUSH[1] else None)
    return run, _sensors(run)


def _bag(path, model, stamps, q, qd, effort=None, bad=()):
    """Write the stream as /joint_states; ``bad``: (row, effort) replacing a row's effort."""
    replaced = dict(bad)
    messages = []
    for k, stamp in enumerate(stamps.tolist()):
        values = replaced.get(k, () if effort is None else effort[k])
        messages.append((stamp, serialize(joint_state(stamp, model.joint_names, q[k], qd[k],
                                                      values))))
    return write_bag(path, 'mcap', {'/joint_states': ('sensor_msgs/msg/JointState', messages)})


def _live(model, stamps, q, qd, effort, method, thresholds=()):
    stage = ExternalTorqueStage(model, 'total', method, thresholds=thresholds)
    pipeline = LivePipeline(model, estimator='kalman', external=stage)
    tau = np.full(q.shape, np.nan)
    flags = np.zeros(len(q), bool)
    for k in range(len(q)):
        result = pipeline.process(int(stamps[k]), model.joint_names, q[k].tolist(),
                                  qd[k].tolist(), effort[k].tolist())
        if result.__class__ is LiveSample:
            tau[k] = result.external
            flags[k] = stage.colliding
    return tau, flags, pipeline


@pytest.mark.parametrize('method', ['direct', 'observer'])
def test_live_external_torque_and_collision(model, pushed, method):
    run, (stamps, q, qd, effort) = pushed
    peak = np.abs(run.tau_ext).max()
    tau, _, pipeline = _live(model, stamps, q, qd, effort, method)
    ok = np.isfinite(tau).all(axis=1)
    assert ok.sum() >= len(q) - 4 and not any(pipeline.dropped.values())
    error = np.sqrt(np.mean((tau[ok] - run.tau_ext[ok]) ** 2, axis=0))
    scale = joint_scale(run.tau_ext)
    assert np.all(error <= 0.2 * scale), error / scale
    if method == 'direct':
        return   # its causal q̈ lags the arm's recovery after the push: see bench_effort
    # watched: the joints the push loads; 5× the RMS before the push (bench_effort's rule,
    # 3× a separate noise-only run's RMS on every joint: test_effort_collision.py)
    quiet = (run.t > 0.1) & (run.t < PUSH[0])
    thresholds = 5 * np.sqrt(np.mean(tau[quiet] ** 2, axis=0))
    thresholds[np.abs(run.tau_ext).max(axis=0) < 0.1 * peak] = 0.0
    _, flags, _ = _live(model, stamps, q, qd, effort, method, thresholds.tolist())
    assert not flags[run.t < PUSH[0]].any()
    first = run.t[np.flatnonzero(flags)[0]]
    assert PUSH[0] <= first <= PUSH[0] + 0.03, first
    assert flags[(run.t > PUSH[0] + 0.03) & (run.t < PUSH[1])].mean() > 0.95


def test_live_bad_efforts_dropped_and_counted(model, pushed):
    _, (stamps, q, qd, effort) = pushed
    names = model.joint_names
    pipeline = LivePipeline(model, external=ExternalTorqueStage(model))
    rows = [pipeline.process(int(stamps[k]), names, q[k].tolist(), qd[k].tolist(),
                             effort[k].tolist()) for k in range(10)]
    assert all(r.__class__ is LiveSample and r.external is not None for r in rows[2:])
    short = pipeline.process(int(stamps[10]), names, q[10].tolist(), qd[10].tolist(),
                             effort[10][:5].tolist())
    nan = pipeline.process(int(stamps[11]), names, q[11].tolist(), qd[11].tolist(),
                           [math.nan, *effort[11][1:]])
    assert (short, nan) == (Drop.MISMATCHED_LENGTHS, Drop.NOT_FINITE)
    assert pipeline.dropped[Drop.MISMATCHED_LENGTHS] == pipeline.dropped[Drop.NOT_FINITE] == 1
    none = pipeline.process(int(stamps[12]), names, q[12].tolist(), qd[12].tolist(), [])
    assert none.__class__ is LiveSample and none.external is None
    assert sum(pipeline.dropped.values()) == 2
    ignoring = LivePipeline(model)   # effort_kind ignore: no stage, efforts not read
    for k in range(5):
        result = ignoring.process(int(stamps[k]), names, q[k].tolist(), qd[k].tolist(),
                                  [math.nan] * (k % 3))
    assert result.__class__ is LiveSample and result.external is None
    assert not any(ignoring.dropped.values())


def test_gravity_compensated_effort_gives_the_same_external_torque(model, pushed):
    _, (stamps, q, qd, effort) = pushed
    names, rows = model.joint_names, range(20)
    total, compensated = (LivePipeline(model, external=ExternalTorqueStage(
        model, kind, 'direct')) for kind in ('total', 'gravity_compensated'))
    for k in rows:
        a = total.process(int(stamps[k]), names, q[k].tolist(), qd[k].tolist(),
                          effort[k].tolist())
        gravity = model.inverse_dynamics(q[k], qd[k], np.zeros(6)).gravity
        b = compensated.process(int(stamps[k]), names, q[k].tolist(), qd[k].tolist(),
                                (effort[k] - gravity).tolist())
        if a is not None:
            np.testing.assert_allclose(a.external, b.external, atol=1e-9)


def _outputs(path):
    topics = read_bag(path)
    return topics, {name: topics.get(f'/inverse_dynamics/{name}', [])
                    for name in ('torque', 'external_torque', 'external_wrench')}


def _check_offline(run, model, q, tau, wrench_local):
    scale = joint_scale(run.tau_ext)
    error = np.sqrt(np.mean((tau - run.tau_ext) ** 2, axis=0))
    assert np.all(error <= 0.1 * scale), error / scale
    force = np.einsum('kij,kj->ki', joint_frames(model.chain, q)[0][:, -1], wrench_local[:, :3])
    during = (run.t > PUSH[0] + 0.05) & (run.t < PUSH[1] - 0.05)
    miss = np.linalg.norm(force[during] - FORCE, axis=1) / np.linalg.norm(FORCE)
    assert np.mean(miss) <= 0.1 and np.percentile(miss, 95) <= 0.2, miss


@pytest.mark.parametrize('method', ['direct', 'observer'])
def test_offline_external_torque_and_wrench_from_noisy_stream(model, pushed, method):
    """The offline path: smoothing estimator, model, ExternalTorqueStream in two chunks."""
    run, (stamps, q, qd, effort) = pushed
    qd_used, qdd = estimate_derivatives(stamps, q, qd)
    stream = ExternalTorqueStream(model, 'total', method)
    parts = [stream.push(stamps[rows], q[rows], qd_used[rows],
                         model.inverse_dynamics(q[rows], qd_used[rows], qdd[rows]),
                         effort[rows]) for rows in (slice(0, 1234), slice(1234, None))]
    assert all(part[0].all() for part in parts)
    _check_offline(run, model, q, np.concatenate([p[1] for p in parts]),
                   np.concatenate([p[2] for p in parts]))


def test_process_bag_external_torque_and_wrench(model, pushed, tmp_path):
    """process_bag's topics; exact velocities (its q̈ estimator is another issue's)."""
    run, (stamps, q, _, effort) = pushed
    source = _bag(tmp_path / 'in', model, stamps, q, run.qd, effort)
    for method in ('direct', 'observer'):
        output = tmp_path / method
        assert process_bag.main([str(source), str(output), '--urdf', str(UR5), '--quiet',
                                 '--external-method', method]) == 0
        _, out = _outputs(output)
        assert len(out['external_torque']) == len(out['external_wrench']) == len(stamps)
        messages = [m for _, _, m in out['external_torque']]
        assert [stamp_ns(m) for m in messages] == stamps.tolist()
        assert list(messages[0].name) == model.joint_names
        wrenches = [m for _, _, m in out['external_wrench']]
        assert {m.header.frame_id for m in wrenches} == {'wrist_3_link'}
        assert [stamp_ns(m) for m in wrenches] == stamps.tolist()
        local = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z,
                           m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]
                          for m in wrenches])
        _check_offline(run, model, q, np.array([m.effort for m in messages]), local)


def test_process_bag_collision_topic(model, pushed, tmp_path, capsys):
    """NS/collision: std_msgs/Bool on every change, read back with rosbags, as the node's."""
    run, (stamps, q, _, effort) = pushed
    source = _bag(tmp_path / 'in', model, stamps, q, run.qd, effort)
    assert process_bag.main([str(source), str(tmp_path / 'plain'), '--urdf', str(UR5),
                             '--quiet']) == 0
    tau = np.array([m.effort for _, _, m in _outputs(tmp_path / 'plain')[1]['external_torque']])
    quiet = (run.t > 0.2) & (run.t < PUSH[0])
    thresholds = 3 * np.sqrt(np.mean(tau[quiet] ** 2, axis=0))
    output = tmp_path / 'flagged'
    assert process_bag.main([str(source), str(output), '--urdf', str(UR5), '--quiet',
                             '--collision-thresholds', *map(str, thresholds)]) == 0
    topics = read_bag(output)
    flags = topics['/inverse_dynamics/collision']
    assert [m.data for _, _, m in flags] == [False, True, False]
    # log times: the input messages' (the samples' stamps here)
    first, rise, fall = (t for t, _, _ in flags)
    assert first == stamps[0]
    assert 0 <= (rise - stamps[0]) * 1e-9 - PUSH[0] <= 0.03
    assert 0 < (fall - stamps[0]) * 1e-9 - PUSH[1] <= 0.3
    assert process_bag.main([str(source), str(tmp_path / 'bad'), '--urdf', str(UR5),
                             '--collision-thresholds', '1', '2']) == 2
    assert '--collision-thresholds must be [] (off) or 6' in capsys.readouterr().err
    assert process_bag.main([str(source), str(tmp_path / 'bad'), '--urdf', str(UR5),
                             '--collision-thresholds', *map(str, thresholds),
                             '--collision-hold', '-1']) == 2
    assert '--collision-hold must be' in capsys.readouterr().err
    assert not (tmp_path / 'bad').exists()


def test_process_bag_without_or_with_bad_efforts(model, pushed, tmp_path, capsys):
    _, (stamps, q, qd, effort) = pushed
    stamps, q, qd, effort = stamps[:300], q[:300], qd[:300], effort[:300]
    plain = _bag(tmp_path / 'plain', model, stamps, q, qd)
    assert process_bag.main([str(plain), str(tmp_path / 'plain_out'), '--urdf', str(UR5)]) == 0
    topics, out = _outputs(tmp_path / 'plain_out')
    assert len(out['torque']) == 300 and not out['external_torque']
    assert not any('external' in topic for topic in topics)
    assert '0 dropped' in capsys.readouterr().out
    bad = _bag(tmp_path / 'bad', model, stamps, q, qd, effort,
               bad=[(50, effort[50][:4]), (60, [math.nan] * 6), (70, [])])
    assert process_bag.main([str(bad), str(tmp_path / 'bad_out'), '--urdf', str(UR5)]) == 0
    line = capsys.readouterr().out
    assert '2 dropped (1 mismatched array lengths, 1 NaN or inf value)' in line
    _, out = _outputs(tmp_path / 'bad_out')
    assert len(out['torque']) == 298 and len(out['external_torque']) == 297
    assert process_bag.main([str(bad), str(tmp_path / 'ignored'), '--urdf', str(UR5),
                             '--effort-kind', 'ignore']) == 0
    assert '0 dropped' in capsys.readouterr().out
    _, out = _outputs(tmp_path / 'ignored')
    assert len(out['torque']) == 300 and not out['external_torque']


def test_compare_effort_report(model, pushed, tmp_path, capsys):
    run, (stamps, q, qd, effort) = pushed
    bag = _bag(tmp_path / 'in', model, stamps, q, qd, effort)
    report, figure = tmp_path / 'report.json', tmp_path / 'effort.png'
    assert compare_effort.main([str(bag), '--urdf', str(UR5), '--json', str(report),
                                '--plot', str(figure)]) == 0
    printed = capsys.readouterr().out
    figures = json.loads(report.read_text())
    assert [j['joint'] for j in figures['joints']] == model.joint_names
    assert all(name in printed for name in model.joint_names)
    # model − measured is τ_ext (+ the effort noise): its RMS is the truth's
    truth = np.sqrt(np.mean(run.tau_ext ** 2, axis=0))
    noise = np.sqrt(np.mean((0.01 * run.tau) ** 2, axis=0))
    rmse = np.array([j['rmse'] for j in figures['joints']])
    np.testing.assert_allclose(rmse, np.hypot(truth, noise), atol=0.03 * truth.max())
    for j in figures['joints']:
        assert j['mae'] <= j['rmse'] and abs(sum(j['share'].values()) - 1) < 1e-9
    assert figure.stat().st_size > 10_000


def test_compare_effort_collisions(model, pushed, tmp_path, capsys):
    """The same detector as process_bag's, on τ_model − τ_measured: one event, the push."""
    run, (stamps, q, qd, effort) = pushed
    bag = _bag(tmp_path / 'in', model, stamps, q, qd, effort)
    # above the effort noise (1 % of the motor torque) and the q̈ error of the smoothed stream
    quiet = (run.t > 0.2) & (run.t < PUSH[0])
    thresholds = 4 * np.sqrt(np.mean((0.01 * run.tau[quiet]) ** 2, axis=0)) + 0.5
    report = tmp_path / 'report.json'
    assert compare_effort.main([str(bag), '--urdf', str(UR5), '--json', str(report),
                                '--collision-thresholds', *map(str, thresholds)]) == 0
    assert 'collisions flagged: 1' in capsys.readouterr().out
    events = json.loads(report.read_text())['collisions']
    assert len(events) == 1
    assert abs(events[0]['start_s'] - PUSH[0]) <= 0.03
    assert 0 < events[0]['end_s'] - PUSH[1] <= 0.3
    loaded = np.abs(run.tau_ext).max(axis=0) > thresholds
    assert set(events[0]['joints']) <= {n for n, x in zip(model.joint_names, loaded) if x}
    peak = np.abs(run.tau_ext).max(axis=0)
    got = np.array([events[0]['peak'][name] for name in model.joint_names])
    assert np.all(got >= 0.8 * peak), (got, peak)
    assert compare_effort.main([str(bag), '--urdf', str(UR5), '--collision-duration',
                                'nan', '--collision-thresholds', *map(str, thresholds)]) == 2


def test_compare_effort_lag(model, rubbing, tmp_path):
    stamps, q, qd, effort = rubbing     # no push: the torque follows the motion
    late = _bag(tmp_path / 'late', model, stamps[20:], q[20:], qd[20:], effort[:-20])
    report, config = tmp_path / 'report.json', tmp_path / 'rubbing.yaml'
    config.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'urdf_file': str(UR5), 'friction': {'viscous': DAMPING.tolist(),
                                            'coulomb': COULOMB.tolist()}}}}))
    assert compare_effort.main([str(late), '--config', str(config), '--json',
                                str(report)]) == 0
    figures = json.loads(report.read_text())['joints']
    # 20 ms late; slow motions (0.4-0.9 Hz) give a broad correlation peak
    np.testing.assert_allclose([j['lag_s'] for j in figures], 0.02, atol=0.006)
    assert all(j['r_squared'] > 0.9 for j in figures)


@pytest.fixture(scope='module')
def rubbing(model):
    run = simulate(UR5, (0, 0, -9.81), 3.0, HOME, np.linspace(0.3, 0.5, 6),
                   np.linspace(0.4, 0.9, 6), damping=DAMPING, coulomb=COULOMB)
    return _sensors(run, seed=4)


def test_identify_friction_recovers_the_simulated_friction(model, rubbing, tmp_path, capsys):
    bag = _bag(tmp_path / 'in', model, *rubbing)
    output = tmp_path / 'friction.yaml'
    assert identify_friction.main([str(bag), '--urdf', str(UR5), '--output',
                                   str(output)]) == 0
    printed = capsys.readouterr().out
    assert all(name in printed for name in model.joint_names)
    fitted = load_robot(output)     # the params file --config and the node accept
    viscous = np.array([joint.damping for joint in fitted.chain.joints])
    coulomb = np.array([joint.friction for joint in fitted.chain.joints])
    assert np.all(np.abs(viscous - DAMPING) <= np.maximum(0.05 * DAMPING, 0.02)), viscous
    assert np.all(np.abs(coulomb - COULOMB) <= np.maximum(0.05 * COULOMB, 0.02)), coulomb
    # --offset: the fitted offsets go into the params file (friction.offset) too
    with_offset = tmp_path / 'offset.yaml'
    assert identify_friction.main([str(bag), '--urdf', str(UR5), '--offset', '--output',
                                   str(with_offset)]) == 0
    assert 'offset' in capsys.readouterr().out
    fits = identify_friction.identify(bag, '/joint_states', model, offset=True)
    offsets = np.array([joint.offset for joint in load_robot(with_offset).chain.joints])
    np.testing.assert_allclose(offsets, [f.offset for f in fits], rtol=0, atol=1e-6)
    assert np.abs(offsets).max() > 0


def test_friction_parameters_override_the_urdf_dynamics():
    text = UR5.read_text().replace('<dynamics damping="0.0" friction="0.0"/>',
                                   '<dynamics damping="5.0" friction="7.0"/>')
    plain = load_robot({'robot_description': text})
    assert {(joint.damping, joint.friction) for joint in plain.chain.joints} == {(5.0, 7.0)}
    given = load_robot({'robot_description': text, 'friction': {
        'viscous': DAMPING.tolist(), 'coulomb': COULOMB.tolist()}})
    assert [joint.damping for joint in given.chain.joints] == DAMPING.tolist()
    assert [joint.friction for joint in given.chain.joints] == COULOMB.tolist()
    only = load_robot({'robot_description': text, 'friction.viscous': DAMPING.tolist()})
    assert [(joint.damping, joint.friction) for joint in only.chain.joints] == [
        (b, 7.0) for b in DAMPING]
    assert (only.inverse_dynamics(np.zeros(6), np.ones(6), np.zeros(6)).friction
            == pytest.approx(DAMPING + 7.0))
    with pytest.raises(ConfigError, match='friction.viscous must be a list of 6'):
        load_robot({'urdf_file': str(UR5), 'friction.viscous': [1.0, 2.0]})
    with pytest.raises(ConfigError, match=r'friction.coulomb\[0\] must be >= 0, got -1.0'):
        load_robot({'urdf_file': str(UR5), 'friction.coulomb': [-1.0] * 6})


def test_effort_tools_bad_input(model, pushed, tmp_path, capsys):
    _, (stamps, q, qd, _) = pushed
    plain = _bag(tmp_path / 'plain', model, stamps[:50], q[:50], qd[:50])
    for tool in (compare_effort, identify_friction):
        assert tool.main([str(tmp_path / 'missing'), '--urdf', str(UR5)]) == 1
        assert 'does not exist' in capsys.readouterr().err
        assert tool.main([str(plain), '--urdf', str(UR5)]) == 1
        assert 'usable samples with efforts' in capsys.readouterr().err
        assert tool.main([str(plain), '--topic', '/nope', '--urdf', str(UR5)]) == 1
        assert "topic '/nope' is not in bag" in capsys.readouterr().err
        assert tool.main([str(plain), '--config', str(tmp_path / 'none.yaml')]) == 2
        assert 'cannot read config' in capsys.readouterr().err
    assert compare_effort.main([str(plain), '--plot', str(tmp_path / 'x.gif')]) == 2
    still = _bag(tmp_path / 'still', model, stamps[:50], np.tile(q[0], (50, 1)),
                 np.zeros((50, 6)), np.ones((50, 6)))
    assert identify_friction.main([str(still), '--urdf', str(UR5)]) == 1
    assert 'cannot identify friction' in capsys.readouterr().err


def _cut(bag, keep: float = 0.8):
    """Leave ``bag`` as a killed recorder does: no metadata.yaml, its mcap cut short."""
    (bag / 'metadata.yaml').unlink()
    (mcap,) = bag.glob('*.mcap')
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * keep)])
    return bag


def test_effort_tools_read_a_recording_that_was_cut_short(model, pushed, rubbing, tmp_path,
                                                          capsys):
    """compare_effort and identify_friction read up to the last complete record, saying so."""
    _, (stamps, q, qd, effort) = pushed
    bag = _cut(_bag(tmp_path / 'pushed', model, stamps, q, qd, effort))
    assert compare_effort.main([str(bag), '--urdf', str(UR5)]) == 0
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith('compare_effort: warning: recovered ') and 'no metadata' in line
    bag = _cut(_bag(tmp_path / 'rubbing', model, *rubbing), 0.9)
    assert identify_friction.main([str(bag), '--urdf', str(UR5)]) == 0
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith('identify_friction: warning: recovered ')
