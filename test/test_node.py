"""
The live node and the trajectory publisher, as installed by ``colcon build``, over real DDS.

Each test starts the installed executable as a subprocess, talks to it with
rclpy from the test process, and compares what comes out with the core's
inverse dynamics at the analytic q, q̇, q̈ of the report trajectory.
"""

from __future__ import annotations

import math
import os
import re
import signal
from pathlib import Path

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from node_harness import (joint_state, Peer, reference_model, run, sample,
                          stamp_ns, start_node, T0_NS)
import numpy as np
import pytest
import rclpy
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
import yaml

from prr_dynamics_ros.core.model import RobotModel
from prr_dynamics_ros.core.estimation.offline import central_difference
from prr_dynamics_ros.ros import rclpy_adapter
from prr_dynamics_ros.core.robot.prr import report_trajectory

NAMES = ['joint1', 'joint2', 'joint3']
REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / 'config' / 'prr.yaml'


#: Environment of a node forced onto the public fallbacks of :mod:`rclpy_adapter`.
PUBLIC_RCLPY = {rclpy_adapter.FORCE_PUBLIC: 'public'}
#: A params file with sections for every node, some nodes, and one node name.
PARAMS_SECTIONS = {
    '/**': {'ros__parameters': {'wild': 1, 'empty_everywhere': []}},
    'adapter_probe': {'ros__parameters': {'mine': {'nested': 2.5}, 'strings': ['a', 'b']}},
    '/ns/renamed': {'ros__parameters': {'ns_renamed': True}},
    '/**/renamed': {'ros__parameters': {'any_renamed': 'x'}},
    '/ns/*': {'ros__parameters': {'ns_star': 4}},
    'other': {'ros__parameters': {'theirs': 3}},
}


#: Issue 10: with the Kalman filter (the default estimator) the published q̇ is the filtered
#: one and every q̇- or q̈-dependent output is within this fraction of its peak over the
#: trajectory (one period, 2π s) once the filter has run for KALMAN_SETTLE samples (0.3 s
#: at 1 kHz) on clean data.
KALMAN_BOUND = 0.03
KALMAN_SETTLE = 300


def trajectory_peak(model: RobotModel, term: str) -> np.ndarray:
    """Return the peak of ``term`` per joint over one period of the report trajectory."""
    samples = [sample(k) for k in range(0, 6284, 2)]
    exact = model.inverse_dynamics(*(np.array([s[i] for s in samples]) for i in (1, 2, 3)))
    return np.abs(getattr(exact, term)).max(axis=0)


def settled(first_k: int, ks) -> list[int]:
    """Return the samples of ``ks`` at least 0.3 s after the estimator started at ``first_k``."""
    return [k for k in ks if k >= first_k + KALMAN_SETTLE]


def check_outputs(peer: Peer, model: RobotModel, ks, terms=('torque', 'inertia',
                  'coriolis', 'gravity'), estimated_velocity: bool = False,
                  kalman_settled=None) -> None:
    """
    Every output at samples ``ks`` against the core's dynamics at the exact q, q̇, q̈.

    ``kalman_settled`` None: the node runs finite differences, q̇ exact (or
    to 1e-4 when estimated) and τ, the inertia term within 0.5 % of their
    peak over ``ks``.  Otherwise the node runs the Kalman filter: at the
    samples of ``kalman_settled`` q̇ is within 1e-3 and every term but gravity
    within :data:`KALMAN_BOUND` of its :func:`trajectory_peak`; elsewhere
    only finite.
    """
    n = model.dof
    samples = [sample(k) for k in ks]
    stamps = [s[0] for s in samples]
    q_exact, qd_exact, qdd_exact = (np.array([s[i] for s in samples]) for i in (1, 2, 3))
    exact = model.inverse_dynamics(q_exact, qd_exact, qdd_exact)
    peak = {term: np.abs(getattr(exact, term)).max(axis=0) for term in terms}
    if kalman_settled is not None:
        assert len(set(kalman_settled) & set(ks)) >= 100, 'too few settled samples to check'
        peak = {term: trajectory_peak(model, term) for term in terms}
    for row, stamp in enumerate(stamps):
        outputs = peer.outputs(stamp)
        for term in terms:
            message = outputs[f'{peer.topics[0].rsplit("/", 1)[0]}/{term}']
            assert stamp_ns(message) == stamp
            assert message.header.frame_id == 'base'
            assert list(message.name) == model.joint_names
            assert np.array_equal(message.position, q_exact[row])
            effort = np.array(message.effort)
            assert np.all(np.isfinite(effort)) and np.all(np.isfinite(message.velocity))
            expected = getattr(exact, term)[row]
            if term == 'gravity' or term == 'friction' and not peak[term].any():
                assert np.allclose(effort, expected, rtol=0, atol=1e-9), term
            elif kalman_settled is not None:
                if ks[row] in kalman_settled:
                    assert np.allclose(message.velocity, qd_exact[row], rtol=0, atol=1e-3)
                    assert np.all(np.abs(effort - expected)
                                  <= KALMAN_BOUND * peak[term] + 1e-12), term
            else:
                if estimated_velocity:
                    assert np.allclose(message.velocity, qd_exact[row], rtol=0, atol=1e-4)
                else:
                    assert np.array_equal(message.velocity, qd_exact[row])
                if term in ('torque', 'inertia') or estimated_velocity:
                    assert np.all(np.abs(effort - expected) <= 0.005 * peak[term] + 1e-12), \
                        term
                else:
                    assert np.allclose(effort, expected, rtol=0, atol=1e-9), term
        matrix = outputs[peer.topics[-1]]
        dims = matrix.layout.dim
        layout = [(d.label, d.size, d.stride) for d in dims]
        assert layout == [('rows', n, n * n), ('cols', n, n)]
        assert matrix.layout.data_offset == 0
        assert np.allclose(np.reshape(matrix.data, (n, n)), exact.mass_matrix[row],
                           rtol=0, atol=1e-9)


@pytest.mark.parametrize('estimator', ['default', 'finite_difference'])
def test_outputs_match_core_dynamics(colcon_install, context, processes, peers, tmp_path,
                                     estimator):
    chosen = ['-p', f'estimator:={estimator}'] if estimator != 'default' else []
    node = start_node(colcon_install, processes, tmp_path, *chosen)
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    peer.wait_connected()
    first_k = -50
    k0 = peer.prime(NAMES, first_k)
    ks = range(k0, first_k + 700)
    messages = [joint_state(sample(k)[0], NAMES, sample(k)[1], sample(k)[2]) for k in ks]
    peer.send(messages, [stamp_ns(m) for m in messages])
    check_outputs(peer, reference_model(), list(ks),
                  kalman_settled=settled(first_k, ks) if estimator == 'default' else None)
    assert not any('friction' in t for t in peer.topics)
    assert node.stop() == 0
    log = node.output()
    assert 'Traceback' not in log
    assert (f'(estimator {"kalman" if estimator == "default" else estimator}, compiled kernels)'
            in log)


def test_permuted_joints_params_file_and_overrides(colcon_install, context, processes, peers,
                                                   tmp_path):
    node = start_node(colcon_install, processes, tmp_path, '--params-file', str(CONFIG),
                      '-p', 'link2.mass:=40.0', '-p', 'friction.viscous:=[1.0, 2.0, 3.0]',
                      '-r', '__node:=permuted', '-r', 'joint_states:=/permuted_in')
    terms = ('torque', 'inertia', 'coriolis', 'gravity', 'friction')
    peer = Peer(context, '/permuted_in', '/permuted', terms)
    peers.append(peer)
    peer.wait_connected()
    names = ['extra', 'joint3', 'joint1', 'joint2']
    k0 = peer.prime(NAMES, -50)

    def message(k):
        stamp, q, qd, _ = sample(k)
        return joint_state(stamp, names, [math.nan, q[2], q[0], q[1]],
                           [math.inf, qd[2], qd[0], qd[1]])
    ks = list(range(k0, -50 + 450))
    peer.send([message(k) for k in ks], [sample(k)[0] for k in ks])
    model = reference_model(**{'link2.mass': 40.0, 'friction.viscous': [1.0, 2.0, 3.0]})
    check_outputs(peer, model, ks, terms, kalman_settled=settled(-50, ks))
    assert node.stop() == 0


def test_bad_inputs_dropped_counted_and_node_recovers(colcon_install, context, processes,
                                                      peers, tmp_path):
    # finite differences: exact outputs right after each restart (the Kalman filter's are
    # checked after it settles, test_outputs_match_core_dynamics)
    node = start_node(colcon_install, processes, tmp_path, '-p', 'warn_throttle_period:=0.0',
                      '-p', 'max_gap:=0.05', '-p', 'estimator:=finite_difference',
                      '-r', '__node:=bad', '-r', 'joint_states:=/bad_in')
    peer = Peer(context, '/bad_in', '/bad')
    peers.append(peer)
    peer.wait_connected()
    k = peer.prime(NAMES, -50)
    messages, good = [], []

    def valid(count=3):
        nonlocal k
        for _ in range(count):
            stamp, q, qd, _ = sample(k)
            messages.append(joint_state(stamp, NAMES, q, qd))
            good.append(k)
            k += 1

    def bad(make):
        nonlocal k
        stamp, q, qd, _ = sample(k)
        messages.append(make(stamp, q, qd))
        k += 1

    valid()
    bad(lambda s, q, qd: joint_state(s, ['joint1', 'joint3'], q[[0, 2]], qd[[0, 2]]))
    valid()
    bad(lambda s, q, qd: joint_state(s, NAMES, q[:2], qd))
    bad(lambda s, q, qd: joint_state(s, NAMES, q, qd[:2]))
    valid()
    bad(lambda s, q, qd: joint_state(s, NAMES, [q[0], math.nan, q[2]], qd))
    bad(lambda s, q, qd: joint_state(s, NAMES, q, [qd[0], qd[1], -math.inf]))
    valid()
    last = sample(k - 1)[0]
    messages.append(joint_state(last, NAMES, [5.0, 5.0, 5.0], [5.0, 5.0, 5.0]))
    messages.append(joint_state(last - 3 * 10**6, NAMES, [5.0, 5.0, 5.0], [5.0, 5.0, 5.0]))
    valid()
    bad(lambda s, q, qd: joint_state(s, ['joint1', 'joint1', 'joint3'], q, qd))
    valid()
    k += 100  # a gap of 0.1 s > max_gap: the estimator restarts, two samples warm it up
    gap = k
    valid(5)
    expected = [sample(j)[0] for j in good if not gap <= j < gap + 2]
    peer.send(messages, expected)
    assert peer.stamps.issuperset(expected)
    assert not peer.stamps.intersection({sample(j)[0] for j in (gap, gap + 1)})
    assert len(peer.received[peer.torque_topic]) == len(peer.stamps)
    check_outputs(peer, reference_model(), [j for j in good if not gap <= j < gap + 2])
    for got in peer.received.values():
        for message in got:
            values = message.data if hasattr(message, 'data') else message.effort
            assert np.all(np.isfinite(values))
    assert node.stop() == 0
    log = node.output()
    for reason in ('missing joint', 'mismatched array lengths', 'NaN or inf value',
                   'stamp does not increase', 'duplicate joint name', 'estimators restarted'):
        assert reason in log, reason
    assert 'Traceback' not in log


@pytest.mark.parametrize('estimator', ['default', 'finite_difference'])
def test_velocities_estimated_from_positions(colcon_install, context, processes, peers,
                                             tmp_path, estimator):
    chosen = ['-p', f'estimator:={estimator}'] if estimator != 'default' else []
    node = start_node(colcon_install, processes, tmp_path, '-r', '__node:=estimated',
                      '-r', 'joint_states:=/estimated_in', *chosen)
    peer = Peer(context, '/estimated_in', '/estimated')
    peers.append(peer)
    peer.wait_connected()
    k0 = peer.prime(NAMES, -50, velocities=False)
    ks = list(range(k0, -50 + (450 if estimator == 'default' else 250)))
    first = k0 + 1000  # after a 1 s gap the first 4 samples only warm the estimators up
    later = list(range(first, first + 10))
    messages = [joint_state(sample(k)[0], NAMES, sample(k)[1]) for k in ks + later]
    peer.send(messages, [sample(k)[0] for k in ks + later[4:]])
    assert not peer.stamps.intersection(sample(k)[0] for k in later[:4])
    check_outputs(peer, reference_model(), ks + later[4:], estimated_velocity=True,
                  kalman_settled=settled(-50, ks) if estimator == 'default' else None)
    assert node.stop() == 0


@pytest.mark.parametrize('storage, stop_signal', [('mcap', signal.SIGINT),
                                                  ('sqlite3', signal.SIGTERM)])
def test_recording_with_sim_time(colcon_install, context, processes, peers, tmp_path,
                                 storage, stop_signal):
    bag = tmp_path / 'recorded'
    node = start_node(colcon_install, processes, tmp_path, '-p', f'record_bag:={bag}',
                      '-p', f'record_storage:={storage}', '-p', 'use_sim_time:=true',
                      '-r', '__node:=rec', '-r', 'joint_states:=/rec_in')
    peer = Peer(context, '/rec_in', '/rec')
    peers.append(peer)
    clock = peer.node.create_publisher(Clock, '/clock', QoSProfile(depth=10))
    peer.spin_until(lambda: clock.get_subscription_count() >= 1, 20, 'the node on /clock')
    sim_ns = 1234 * 10**9 + 500
    tick = Clock()
    tick.clock.sec, tick.clock.nanosec = divmod(sim_ns, 10**9)
    peer.wait_connected()
    k0 = peer.prime(NAMES, 0, each=lambda: clock.publish(tick))  # /clock is best effort
    clock.publish(tick)
    ks = list(range(k0, k0 + 60))
    peer.send_samples(ks, NAMES)
    assert node.stop(stop_signal) == 0
    inputs = k0 + len(ks)  # every input the test published, the priming ones included
    typestore = get_typestore(Stores.ROS2_JAZZY)
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['storage_identifier'] == storage and metadata['version'] == 9
    assert [p.suffix for p in bag.iterdir() if p.name != 'metadata.yaml'] == \
        [{'mcap': '.mcap', 'sqlite3': '.db3'}[storage]]
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {'/rec_in': inputs, **{t: inputs - 2 for t in peer.topics}}
        for connection in reader.connections:
            assert connection.msgdef.data and connection.digest.startswith('RIHS01_')
        decoded: dict[str, list] = {}
        times = []
        for connection, timestamp, data in reader.messages():
            decoded.setdefault(connection.topic, []).append(
                typestore.deserialize_cdr(data, connection.msgtype))
            times.append(timestamp)
    assert [stamp_ns(m) for m in decoded['/rec_in']] == [sample(k)[0] for k in range(inputs)]
    live = {stamp_ns(m): np.array(m.effort) for m in peer.received['/rec/torque']}
    recorded = {stamp_ns(m): m.effort for m in decoded['/rec/torque']}
    assert set(live) <= set(recorded)
    assert all(np.array_equal(recorded[s], live[s]) for s in live)
    assert all(m.layout.dim[0].label == 'rows' for m in decoded['/rec/mass_matrix'])
    assert set(times) <= {0, sim_ns} and times[-1] == sim_ns
    assert 'closed bag' in node.output()


def test_existing_bag_path_refused(colcon_install, tmp_path):
    bag = tmp_path / 'exists'
    bag.mkdir()
    (bag / 'keep.txt').write_text('data')
    result = run(colcon_install, 'inverse_dynamics_node',
                 ['--ros-args', '-p', f'record_bag:={bag}'])
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    assert 'record_bag' in output and 'exists' in output
    assert (bag / 'keep.txt').read_text() == 'data' and len(list(bag.iterdir())) == 1
    assert 'Traceback' not in output


@pytest.mark.parametrize('argument, name', [
    ('link2.mass:=-1.0', 'link2.mass'),
    ('gravity:=[0.0, 1.0]', 'gravity'),
    ('max_gap:=0.0', 'max_gap'),
    ('record_storage:=zip', 'record_storage'),
    ('input_qos_depth:=0', 'input_qos_depth'),
    ('link2.mas:=1.0', 'link2.mas'),
    ('estimator:=savitzky', 'estimator'),
    ('velocity_noise:=0.0', 'velocity_noise'),
    ('snap_noise:=[1e4, -1.0, 1e4]', 'snap_noise[1]'),
    ('position_resolution:=[1e-5, 1e-5]', 'position_resolution'),
    ('stamp_jitter:=-1e-6', 'stamp_jitter'),
])
def test_invalid_parameter_exits_with_its_name(colcon_install, argument, name):
    result = run(colcon_install, 'inverse_dynamics_node', ['--ros-args', '-p', argument])
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    fatal = [line for line in output.splitlines() if 'FATAL' in line]
    assert len(fatal) == 1 and name in fatal[0], output
    assert 'Traceback' not in output


@pytest.mark.parametrize('args', [
    ['--ros-args', '-p', 'link2.mas:=1.0', '-p', 'a.b:=[1.0, 2.0]', '-p', 'empty:=[]',
     '-p', 'flag:=true', '-p', 's:=hello', '-p', 'url:=http://host:80'],
    ['--ros-args', '--params-file', '{params}', '-p', 'adapter_probe:only_me:=1',
     '-p', 'other:not_me:=2'],
    ['--ros-args', '-r', '__node:=renamed', '-r', '__ns:=/ns', '--params-file', '{params}'],
    ['prog', '--ros-args', '-p', 'x:=1', '--', '-p', 'y:=2', '--ros-args', '--log-level',
     'warn', '-p', 'z:=[1, 2]'],
], ids=['command_line', 'params_file', 'renamed_in_namespace', 'sections'])
def test_rclpy_adapter_fallback_reads_the_overrides_rcl_parsed(tmp_path, args):
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(PARAMS_SECTIONS))
    args = [str(params) if a == '{params}' else a for a in args]
    context = rclpy.Context()
    rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('adapter_probe', context=context)
        node.declare_parameter('wild', 0)
        fast, fast_path = rclpy_adapter.undeclared_overrides(node, args)
        public, public_path = rclpy_adapter.undeclared_overrides(node, args, public=True)
        node.destroy_node()
    finally:
        context.try_shutdown()
    assert 'Node._parameter_overrides' in fast_path and 'public fallback' in public_path
    assert fast and 'wild' not in fast
    assert public == fast


@pytest.mark.parametrize('arguments, name', [
    (['-p', 'link2.mas:=1.0'], 'link2.mas'),
    (['--params-file', '{params}'], 'empty_everywhere'),
    (['-r', '__node:=renamed', '-r', '__ns:=/ns', '--params-file', '{params}'], 'any_renamed'),
])
def test_unknown_parameter_refused_alike_on_both_rclpy_paths(colcon_install, tmp_path,
                                                             arguments, name):
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(PARAMS_SECTIONS))
    arguments = [str(params) if a == '{params}' else a for a in arguments]
    messages = []
    for public in (False, True):
        result = run(colcon_install, 'inverse_dynamics_node', ['--ros-args', *arguments],
                     env=PUBLIC_RCLPY if public else None)
        output = result.stdout + result.stderr
        fatal = [line for line in output.splitlines() if 'FATAL' in line]
        assert result.returncode == 2 and len(fatal) == 1 and 'Traceback' not in output, output
        messages.append(fatal[0].split(']: ', 1)[1])
    assert messages[0] == messages[1] and f'unknown parameter {name!r}' in messages[0]


def test_both_rclpy_paths_publish_the_same(colcon_install, context, processes, peers, tmp_path):
    # two publishers (the peers) prime the shared input: the nodes may get their messages
    # in other orders, which only the finite differences' short memory forgets at once
    nodes = {path: start_node(colcon_install, processes, tmp_path, '-r', f'__node:={path}',
                              '-r', 'joint_states:=/paths_in',
                              '-p', 'estimator:=finite_difference', env=env)
             for path, env in (('fast', None), ('public', PUBLIC_RCLPY))}
    fast, public = (Peer(context, '/paths_in', f'/{path}') for path in nodes)
    peers.extend([fast, public])
    fast.wait_connected()
    public.wait_connected()
    k0 = public.prime(NAMES, fast.prime(NAMES, -50))
    ks = range(k0, k0 + 200)
    fast.send_samples(ks, NAMES)
    for peer in (fast, public):
        peer.wait_for_stamps([sample(k)[0] for k in ks])
    for k in ks:
        got = [peer.outputs(sample(k)[0]) for peer in (fast, public)]
        for (_, a), (_, b) in zip(*(sorted(g.items()) for g in got)):
            values = (a.data, b.data) if hasattr(a, 'data') else (a.effort, b.effort)
            assert np.array_equal(*values)
    for path, node in nodes.items():
        assert node.stop() == 0
    logs = {path: node.output() for path, node in nodes.items()}
    assert 'rclpy: parameter overrides from rclpy Node._parameter_overrides; executor ' \
        'rclpy.experimental.EventsExecutor' in logs['fast']
    assert 'rclpy: parameter overrides parsed from --ros-args (public fallback); executor ' \
        'SingleThreadedExecutor (public fallback for events)' in logs['public']


def test_ros2_run_finds_package_and_executables(colcon_install, monkeypatch):
    monkeypatch.setenv('AMENT_PREFIX_PATH', colcon_install.env['AMENT_PREFIX_PATH'])
    prefix = Path(get_package_prefix('prr_dynamics_ros'))
    assert prefix == colcon_install.prefix
    share = Path(get_package_share_directory('prr_dynamics_ros'))
    assert (share / 'config' / 'prr.yaml').is_file()
    for name in ('inverse_dynamics_node', 'trajectory_publisher'):
        executable = prefix / 'lib' / 'prr_dynamics_ros' / name
        assert executable.is_file() and os.access(executable, os.X_OK), executable
        interpreter = executable.read_text().splitlines()[0].removeprefix('#!').split()[0]
        assert os.access(interpreter, os.X_OK), interpreter


def test_trajectory_publisher_exact_velocities_and_duration(
        colcon_install, context, processes, peers, tmp_path):
    peer = Peer(context, '/unused_in', '/unused')
    peers.append(peer)
    got = []
    peer.node.create_subscription(JointState, '/trajectory_out', got.append,
                                  QoSProfile(depth=10000))
    amplitudes = [0.5, 1.5, 2.0]
    publisher = start_node(colcon_install, processes, tmp_path, '-p', 'duration:=0.5',
                           '-p', 'wait_for_subscribers:=1', '-p', 'amplitudes:=[0.5, 1.5, 2.0]',
                           '-r', 'joint_states:=/trajectory_out', name='trajectory_publisher')
    peer.spin_until(lambda: publisher.popen.poll() is not None, 30, 'the publisher to exit')
    assert publisher.popen.returncode == 0, publisher.output()
    published = int(re.search(r'published (\d+) messages', publisher.output()).group(1))
    peer.spin_until(lambda: len(got) >= published, 10, f'{published} messages')
    assert len(got) == published
    stamps = np.array([stamp_ns(m) for m in got])
    t = (stamps - stamps[0]) * 1e-9
    assert len(got) >= 50 and np.all(np.diff(stamps) > 0) and t[-1] <= 0.5
    assert stamps[0] > T0_NS // 2  # stamped from the node clock (system time)
    q, qd, _ = report_trajectory(t, amplitudes)
    position = np.array([m.position for m in got])
    velocity = np.array([m.velocity for m in got])
    assert all(list(m.name) == NAMES for m in got)
    assert np.allclose(position, q, rtol=0, atol=1e-12)
    assert np.allclose(velocity, qd, rtol=0, atol=1e-12)
    assert np.allclose(velocity, central_difference(t, position), rtol=0, atol=2e-3)


def test_trajectory_publisher_invalid_parameter(colcon_install):
    result = run(colcon_install, 'trajectory_publisher', ['--ros-args', '-p', 'rate:=0.0'])
    output = result.stdout + result.stderr
    assert result.returncode == 2 and 'rate' in output and 'Traceback' not in output, output


@pytest.mark.parametrize('executable', ['inverse_dynamics_node', 'trajectory_publisher'])
def test_malformed_ros_args_one_error_line(colcon_install, executable):
    result = run(colcon_install, executable, ['--ros-args', '-p', 'no_assignment'])
    assert result.returncode == 2, result.stdout + result.stderr
    ours = [line for line in result.stderr.splitlines() if line.startswith(f'{executable}: ')]
    assert len(ours) == 1 and ours[0].startswith(f'{executable}: error: '), result.stderr
    assert 'no_assignment' in ours[0] and 'Traceback' not in result.stdout + result.stderr
