"""
The installed node with measured efforts, over real DDS: τ_ext, the collision flag, the wrench.

The input is the report trajectory with ``effort`` = the core's τ at the
exact state minus the joint torques Jᵀ·[F; 0] of a force F on the tip link
during a push; the node runs the ``direct`` method (its q̈ from exact
velocities is O(dt²)), so τ_ext must be Jᵀ·[F; 0].
"""

from __future__ import annotations

import re

from geometry_msgs.msg import WrenchStamped
from node_harness import Peer, Process, run, sample, stamp_ns
import numpy as np
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from prr_dynamics_ros import load_robot
from prr_dynamics_ros.core.dynamics.kinematics import wrench_torque

NAMES = ['joint1', 'joint2', 'joint3']
FORCE = np.array([0.0, 80.0, -60.0])   # N, in the tip link's frame


def _message(k: int, effort: bool, push: bool, model) -> JointState:
    stamp, q, qd, qdd = sample(k)
    message = JointState(name=NAMES, position=q.tolist(), velocity=qd.tolist())
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 10**9)
    message.header.frame_id = 'base'
    if effort:
        tau = model.inverse_dynamics(q, qd, qdd).torque
        if push:
            tau = tau - wrench_torque(model.chain, q, FORCE, np.zeros(3))
        message.effort = tau.tolist()
    return message


def test_external_torque_collision_and_wrench(colcon_install, context, processes, peers,
                                              tmp_path):
    model = load_robot()
    bag = tmp_path / 'recorded'
    node = Process(colcon_install, 'inverse_dynamics_node', [
        '--ros-args', '-r', '__node:=eff', '-r', 'joint_states:=/eff_in',
        '-p', 'external_method:=direct', '-p', 'collision_thresholds:=[10.0, 10.0, 10.0]',
        '-p', 'collision_duration:=0.008', '-p', 'collision_hold:=0.03',
        # exact input: finite differences are exact, so τ_ext is checked to 0.5 %
        '-p', 'estimator:=finite_difference', '-p', f'record_bag:={bag}'], tmp_path / 'node.log')
    processes.append(node)
    peer = Peer(context, '/eff_in', '/eff')
    peers.append(peer)
    got: dict[str, list] = {'external_torque': [], 'external_wrench': [], 'collision': []}
    qos = QoSProfile(depth=10000)
    subscriptions = [peer.node.create_subscription(kind, f'/eff/{name}', got[name].append, qos)
                     for name, kind in (('external_torque', JointState),
                                        ('external_wrench', WrenchStamped),
                                        ('collision', Bool))]
    peer.wait_connected()
    peer.spin_until(lambda: all(s.get_publisher_count() for s in subscriptions), 20,
                    'the effort publishers')
    k = peer.prime(NAMES, -50)      # without efforts; the estimators stay warm after it
    ks = list(range(k + 10, k + 810))
    pushed = set(ks[300:500])   # after the detector's settle time (0.2 s)
    messages = [_message(j, True, j in pushed, model) for j in ks]
    peer.send(messages, [stamp_ns(m) for m in messages])
    peer.spin_until(lambda: len(got['external_torque']) == len(got['external_wrench']) == 800
                    and len(got['collision']) >= 3,
                    20, 'external torque of every sample with efforts')
    stamps = [stamp_ns(m) for m in got['external_torque']]
    assert stamps == [stamp_ns(m) for m in messages]
    tau = np.array([m.effort for m in got['external_torque']])
    q = np.array([m.position for m in got['external_torque']])
    inside = np.array([j in pushed for j in ks])
    expected = np.where(inside[:, None], wrench_torque(model.chain, q, FORCE, np.zeros(3)), 0)
    scale = np.abs(model.inverse_dynamics(*(np.array([sample(j)[i] for j in ks])
                                            for i in (1, 2, 3))).torque).max()
    assert np.abs(tau - expected).max() <= 0.005 * scale
    assert list(got['external_torque'][0].name) == NAMES
    wrenches = got['external_wrench']
    assert {w.header.frame_id for w in wrenches} == {'link3'}
    assert [stamp_ns(w) for w in wrenches] == stamps
    w = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
                   m.wrench.torque.y, m.wrench.torque.z] for m in wrenches])
    # the PRR's 3 joints see the wrench through Jᵀ: the estimate explains τ_ext
    explained = np.einsum('kri,kr->ki', model.jacobian(q, frame='local'), w)
    assert np.abs(explained - tau).max() <= 0.01 * np.abs(expected).max()
    assert [m.data for m in got['collision']] == [False, True, False]
    before = len(got['external_torque'])
    plain = [_message(j, False, False, model) for j in range(ks[-1] + 1, ks[-1] + 51)]
    peer.send(plain, [stamp_ns(m) for m in plain])
    for _ in range(50):
        peer.executor.spin_once(timeout_sec=0.01)
    assert len(got['external_torque']) == before
    assert node.stop() == 0
    log = node.output()
    assert log.count('collision at') == 1 and 'Traceback' not in log
    assert log.count('collision cleared') == 1   # not at the first (false) flag
    # raised after 8 ms over a threshold (within 30 ms); cleared 30 ms after the low-passed
    # τ_ext (5 ms) has fallen under the thresholds after the push
    onset = re.search(r'collision at (.*) at stamp (\d+)\.(\d{9}) s', log)
    cleared = re.search(r'collision cleared at stamp (\d+)\.(\d{9}) s', log)
    start, end = sample(ks[300])[0], sample(ks[500])[0]
    delay = int(onset[2]) * 10**9 + int(onset[3]) - start
    assert 8_000_000 <= delay <= 30_000_000, delay
    assert 30_000_000 <= int(cleared[1]) * 10**9 + int(cleared[2]) - end <= 60_000_000
    assert 'joint2' in onset[1] or 'joint3' in onset[1], onset[1]
    with AnyReader([bag]) as reader:
        counts = {c.topic: sum(1 for _ in reader.messages(connections=[c]))
                  for c in reader.connections}
    assert counts['/eff/external_torque'] == counts['/eff/external_wrench'] == 800
    assert counts['/eff/collision'] == 3


def test_without_efforts_nothing_on_the_effort_topics(colcon_install, context, processes,
                                                      peers, tmp_path):
    node = Process(colcon_install, 'inverse_dynamics_node', [
        '--ros-args', '-r', '__node:=noeff', '-r', 'joint_states:=/noeff_in'],
        tmp_path / 'node.log')
    processes.append(node)
    peer = Peer(context, '/noeff_in', '/noeff')
    peers.append(peer)
    got: list = []
    peer.node.create_subscription(JointState, '/noeff/external_torque', got.append,
                                  QoSProfile(depth=1000))
    peer.wait_connected()
    k = peer.prime(NAMES, -50)
    model = load_robot()
    messages = [_message(j, False, False, model) for j in range(k + 10, k + 210)]
    peer.send(messages, [stamp_ns(m) for m in messages[2:]])
    for _ in range(50):
        peer.executor.spin_once(timeout_sec=0.01)
    assert not got
    assert node.stop() == 0
    assert 'dropped: none' in node.output()


def test_invalid_effort_parameters_exit_2_naming_them(colcon_install):
    for argument, name in (('effort_kind:=raw', 'effort_kind'),
                           ('external_method:=magic', 'external_method'),
                           ('observer_gain:=0.0', 'observer_gain'),
                           ('collision_thresholds:=[1.0, 2.0]', 'collision_thresholds'),
                           ('collision_hold:=-1.0', 'collision_hold'),
                           ('collision_filter:=nan', 'collision_filter')):
        result = run(colcon_install, 'inverse_dynamics_node', ['--ros-args', '-p', argument])
        assert result.returncode == 2, result.stderr
        assert f'invalid parameter: {name}' in result.stdout + result.stderr
        assert 'Traceback' not in result.stdout + result.stderr


def test_known_tool_wrench_is_not_external_torque(colcon_install, context, processes, peers,
                                                  tmp_path):
    """
    A known wrench on ``~/tool_wrench`` and efforts that include it: τ_ext ≈ 0, no collision.

    The efforts are the core's τ at the exact state minus Jᵀ·[F; 0] (the motors
    hold the tool's force F on the tip link); ``~/torque`` includes −Jᵀw, so
    it equals the measured effort, and the effort stage compares the same.
    Both estimators: ``direct`` (exact with exact input) and ``observer``.
    """
    model = load_robot()
    for method in ('direct', 'observer'):
        name = f'kw_{method}'
        node = Process(colcon_install, 'inverse_dynamics_node', [
            '--ros-args', '-r', f'__node:={name}', '-r', f'joint_states:=/{name}_in',
            '-p', f'external_method:={method}', '-p', 'estimator:=finite_difference',
            '-p', 'collision_thresholds:=[5.0, 5.0, 5.0]', '-p', 'tool_wrench_timeout:=600.0'],
            tmp_path / f'{name}.log')
        processes.append(node)
        peer = Peer(context, f'/{name}_in', f'/{name}')
        peers.append(peer)
        got: dict[str, list] = {'external_torque': [], 'collision': []}
        qos = QoSProfile(depth=10000)
        subscriptions = [
            peer.node.create_subscription(kind, f'/{name}/{topic}', got[topic].append, qos)
            for topic, kind in (('external_torque', JointState), ('collision', Bool))]
        tool = peer.node.create_publisher(WrenchStamped, f'/{name}/tool_wrench',
                                          QoSProfile(depth=10))
        peer.wait_connected()
        peer.spin_until(lambda: all(s.get_publisher_count() for s in subscriptions)
                        and tool.get_subscription_count() >= 1, 20, 'the effort topics')
        known = WrenchStamped()
        known.header.frame_id = 'link3'
        known.wrench.force.x, known.wrench.force.y, known.wrench.force.z = FORCE
        tool.publish(known)
        peer.spin_until(lambda: 'applying the wrench' in node.output(), 20, 'the wrench')
        k = peer.prime(NAMES, -50)
        ks = list(range(k + 10, k + 410))
        messages = [_message(j, True, True, model) for j in ks]
        peer.send(messages, [stamp_ns(m) for m in messages])
        peer.spin_until(lambda: len(got['external_torque']) == 400, 20, 'τ_ext of every sample')
        tau = np.array([m.effort for m in got['external_torque']])
        load = np.abs(np.array([m.effort for m in messages]) - np.array(
            [model.inverse_dynamics(*sample(j)[1:]).torque for j in ks])).max()
        assert load > 20.0   # the tool's force is a large part of the efforts
        assert np.abs(tau).max() <= 0.01 * load, (method, np.abs(tau).max(axis=0))
        for message in messages[::50]:
            torque = peer.outputs(stamp_ns(message))[f'/{name}/torque'].effort
            np.testing.assert_allclose(torque, message.effort, rtol=0, atol=0.01 * load)
        assert not any(m.data for m in got['collision'])
        assert node.stop() == 0
        assert 'collision at' not in node.output()
