"""
The node living with the robot, over real DDS against the installed executable.

Parameters changed at runtime while input flows (each output sample against
the core with the old or the new model, none mixing them), refused values,
``ros2 param describe``'s descriptions, /diagnostics and its levels,
feedforward of planned trajectories, and robot_description from its topic.
The gravity term and B(q) depend on q only, so they tell exactly which model
computed a sample.
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from node_harness import (joint_state, Peer, reference_model, report_states, sample, stamp_ns,
                          start_node)
import numpy as np
import pytest
from rcl_interfaces.srv import DescribeParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from prr_dynamics_ros.core.model import RobotModel
from prr_dynamics_ros.core.robot.prr import report_trajectory
from prr_dynamics_ros.core.dynamics.wrench import body_wrench, link_frames, wrench_effort
from prr_dynamics_ros.ros import description

NAMES = ['joint1', 'joint2', 'joint3']
REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / 'config' / 'prr.yaml'
PRR_URDF = REPO / 'urdf' / 'prr.urdf'


def set_atomically(peer: Peer, values: dict, node: str = '/inverse_dynamics'):
    request = SetParametersAtomically.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    return peer.call(SetParametersAtomically, f'{node}/set_parameters_atomically', request).result


def set_each(peer: Peer, values: dict, node: str = '/inverse_dynamics'):
    request = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    return peer.call(SetParameters, f'{node}/set_parameters', request).results


def which_model(peer: Peer, stamp: int, models: list[RobotModel], q) -> int:
    """Index of the model whose gravity term and B(q) this sample's outputs hold (-1: none)."""
    outputs = peer.outputs(stamp)
    gravity = np.array(outputs[f'{peer.topics[0].rsplit("/", 1)[0]}/gravity'].effort)
    mass = np.reshape(outputs[peer.topics[-1]].data, (3, 3))
    matches = []
    for i, model in enumerate(models):
        exact = model.inverse_dynamics(q, np.zeros(3), np.zeros(3))
        if (np.allclose(gravity, exact.gravity, rtol=0, atol=1e-9)
                and np.allclose(mass, exact.mass_matrix, rtol=0, atol=1e-9)):
            matches.append(i)
    return matches[0] if len(matches) == 1 else -1


def test_payload_and_gravity_changed_while_input_flows(colcon_install, context, processes,
                                                       peers, tmp_path):
    node = start_node(colcon_install, processes, tmp_path)
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    peer.wait_connected()
    k0 = peer.prime(NAMES, -50)
    new = {'payload.mass': 7.5, 'payload.com': [0.2, 0.05, 0.0],
           'payload.inertia': [0.05, 0.0, 0.0, 0.04, 0.0, 0.03], 'gravity': [0.0, -9.81, 0.0]}
    models = [reference_model(), reference_model(**new)]
    upcoming = itertools.count(k0)
    ks: list[int] = []
    base = len(peer.received[peer.torque_topic])

    def publish(count: int) -> None:
        more = list(itertools.islice(upcoming, count))
        for message in report_states(more, NAMES):
            peer.publisher.publish(message)
        ks.extend(more)

    def keep_flowing() -> None:   # until the change is answered, at most 200 samples waiting
        if len(ks) - (len(peer.received[peer.torque_topic]) - base) < 200:
            publish(20)
    publish(200)
    result = peer.call(SetParametersAtomically, '/inverse_dynamics/set_parameters_atomically',
                       SetParametersAtomically.Request(parameters=[
                           Parameter(k, value=v).to_parameter_msg() for k, v in new.items()]),
                       each=keep_flowing).result
    assert result.successful, result.reason
    publish(200)   # the change was applied before the answer: these are the new model's
    peer.wait_for_stamps([sample(k)[0] for k in ks])
    labels = [which_model(peer, sample(k)[0], models, sample(k)[1]) for k in ks]
    assert -1 not in labels, 'a sample matched neither model (or mixed them)'
    switch = labels.index(1)
    assert switch > 0 and labels[switch:] == [1] * (len(ks) - switch), labels
    # After the change: later samples are the new model, by the core's full check
    k1 = ks[-1] + 1
    later = list(range(k1, k1 + 100))
    peer.send_samples(later, NAMES)
    assert {which_model(peer, sample(k)[0], models, sample(k)[1]) for k in later} == {1}
    assert node.stop() == 0
    log = node.output()
    # One line per request, naming all four (a request repeated by Peer.call logs again)
    changes = [line for line in log.splitlines() if 'parameters changed at runtime' in line]
    assert changes and all(', '.join(new) in line for line in changes), log
    assert 'payload 7.5 kg' in log and 'Traceback' not in log


@pytest.mark.parametrize('values, reason', [
    ({'payload.mass': math.nan}, 'payload.mass'),
    ({'payload.mass': -1.0}, 'payload.mass'),
    ({'payload.com': [0.0, math.inf, 0.0]}, 'payload.com[1] must be finite'),
    ({'payload.inertia': [1.0, 0.0, 0.0, -1.0, 0.0, 1.0]}, 'positive definite'),
    ({'link2.mass': 0.0}, 'link2.mass must be > 0'),
    ({'gravity': [0.0, 1.0]}, 'gravity must be a list of 3'),
    ({'input_qos_depth': 5}, 'read at start'),
    ({'friction.viscous': [1.0, 1.0, 1.0]}, 'friction output topic'),
    ({'payload.mass': 1.0, 'link3.inertia': [1.0, 0.0, 0.0, 1.0, 0.0, -1.0]},
     'link3.inertia must be positive definite'),
], ids=['nan-mass', 'negative-mass', 'inf-com', 'not-pd', 'zero-link-mass', 'short-gravity',
        'read-at-start', 'friction-topic', 'atomic-with-bad'])
def test_bad_changes_refused_and_model_untouched(colcon_install, context, processes, peers,
                                                 tmp_path, values, reason):
    node = start_node(colcon_install, processes, tmp_path)
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    peer.wait_connected()
    result = set_atomically(peer, values)
    assert not result.successful and reason in result.reason, result.reason
    k0 = peer.prime(NAMES, -50)
    ks = list(range(k0, k0 + 50))
    peer.send_samples(ks, NAMES)
    assert {which_model(peer, sample(k)[0], [reference_model()], sample(k)[1]) for k in ks} == {0}
    assert node.stop() == 0
    assert 'parameters changed' not in node.output()


def test_describe_explains_each_parameter(colcon_install, context, processes, peers, tmp_path):
    node = start_node(colcon_install, processes, tmp_path)
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    names = ['payload.mass', 'payload.com', 'link2.mass', 'max_gap', 'input_qos_depth',
             'gravity', 'robot_description_source', 'urdf_gravity']
    response = peer.call(DescribeParameters, '/inverse_dynamics/describe_parameters',
                         DescribeParameters.Request(names=names))
    described = {d.name: d for d in response.descriptors}
    assert all(described[name].description for name in names)
    assert all(described[name].dynamic_typing for name in names)
    assert '[kg]' in described['payload.mass'].description
    assert '[m/s²]' in described['gravity'].description
    (low,) = described['payload.mass'].floating_point_range
    assert low.from_value == 0.0 and math.isinf(low.to_value)
    (depth,) = described['input_qos_depth'].integer_range
    assert depth.from_value == 1
    assert 'read at start' in described['input_qos_depth'].additional_constraints
    # An untyped empty list from a params file still declares (dynamic typing kept)
    result = set_each(peer, {'payload.mass': 1.0, 'payload.com': [0.0, 0.0, 0.1]})
    assert all(r.successful for r in result), [r.reason for r in result]
    assert node.stop() == 0


def _statuses(peer: Peer, received: list, timeout: float = 10.0) -> dict:
    count = len(received)
    peer.spin_until(lambda: len(received) > count, timeout, 'a /diagnostics message')
    return {status.name: status for status in received[-1].status}


def test_diagnostics_levels_and_content(colcon_install, context, processes, peers, tmp_path):
    node = start_node(colcon_install, processes, tmp_path, '-p', 'payload.mass:=2.0')
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    received: list[DiagnosticArray] = []
    peer.node.create_subscription(DiagnosticArray, '/diagnostics', received.append,
                                  QoSProfile(depth=10))
    peer.wait_connected()
    statuses = _statuses(peer, received)
    assert set(statuses) == {'inverse_dynamics: joint_states input', 'inverse_dynamics: outputs',
                             'inverse_dynamics: model'}
    waiting = statuses['inverse_dynamics: joint_states input']
    assert waiting.level in (DiagnosticStatus.WARN, DiagnosticStatus.ERROR)
    assert 'no message on /joint_states' in waiting.message
    model = {v.key: v.value for v in statuses['inverse_dynamics: model'].values}
    assert model['Payload'].startswith('2 kg') and model['Source'] == 'the PRR parameters'
    assert model['Joints'] == 'joint1, joint2, joint3' and 'Estimator' in model
    # Input flowing (with one bad sample): OK input, a WARN naming the drop
    k = peer.prime(NAMES, -50)
    bad = joint_state(sample(k)[0], NAMES[:2], sample(k)[1][:2], sample(k)[2][:2])
    peer.publisher.publish(bad)
    count = len(received)
    deadline = time.monotonic() + 20.0
    while len(received) < count + 2:  # a full window with input flowing
        assert time.monotonic() < deadline, 'no /diagnostics while input flows'
        k += 1
        peer.publisher.publish(joint_state(sample(k)[0], NAMES, sample(k)[1], sample(k)[2]))
        peer.executor.spin_once(timeout_sec=0.002)
    statuses = {status.name: status for status in received[-1].status}
    inputs = statuses['inverse_dynamics: joint_states input']
    values = {v.key: v.value for v in inputs.values}
    assert inputs.level == DiagnosticStatus.OK, inputs.message
    assert float(values['Actual frequency (Hz)']) > 0 and int(values['Events in window']) > 0
    outputs = {v.key: v.value for v in statuses['inverse_dynamics: outputs'].values}
    assert outputs['Dropped: missing joint'] == '1'
    assert float(outputs['Processing time p99 (ms)']) >= float(
        outputs['Processing time p50 (ms)']) > 0
    # The input stops: WARN once stale (0.5 s), ERROR after 5 s
    levels = []
    deadline = time.monotonic() + 8.0
    while time.monotonic() < deadline and DiagnosticStatus.ERROR not in levels:
        status = _statuses(peer, received)['inverse_dynamics: joint_states input']
        levels.append(status.level)
        if status.level != DiagnosticStatus.OK:
            assert 'stale' in status.message
    assert DiagnosticStatus.WARN in levels and levels[-1] == DiagnosticStatus.ERROR, levels
    assert node.stop() == 0


def _trajectory(times, names=NAMES, velocities=True, accelerations=True) -> JointTrajectory:
    message = JointTrajectory(joint_names=list(names))
    message.header.frame_id = 'plan'
    q, qd, qdd = report_trajectory(np.asarray(times))
    for t, qk, qdk, qddk in zip(times, q, qd, qdd):
        point = JointTrajectoryPoint(positions=qk.tolist())
        if velocities:
            point.velocities = qdk.tolist()
        if accelerations:
            point.accelerations = qddk.tolist()
        point.time_from_start.sec, nanosec = divmod(round(t * 1e9), 10**9)
        point.time_from_start.nanosec = nanosec
        message.points.append(point)
    return message


def test_trajectory_feedforward(colcon_install, context, processes, peers, tmp_path):
    node = start_node(colcon_install, processes, tmp_path)
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    got: list[JointTrajectory] = []
    publisher = peer.node.create_publisher(JointTrajectory, '/inverse_dynamics/trajectory',
                                           QoSProfile(depth=10))
    peer.node.create_subscription(JointTrajectory, '/inverse_dynamics/trajectory_torque',
                                  got.append, QoSProfile(depth=10))
    peer.spin_until(lambda: publisher.get_subscription_count() >= 1, 20, 'the node')
    model = reference_model()
    times = np.linspace(0.0, 2.0, 201)
    q, qd, qdd = report_trajectory(times)
    exact = model.inverse_dynamics(q, qd, qdd).torque
    bad = [
        _trajectory(times, names=NAMES[:2]),                        # missing joint
        _trajectory([0.0, 0.2, 0.1]),                               # non-increasing times
    ]
    short = _trajectory(times[:3])
    short.points[1].velocities = [0.0]                              # mismatched lengths
    bad.append(short)
    nan = _trajectory(times[:3])
    nan.points[2].accelerations = [math.nan, 0.0, 0.0]
    bad.append(nan)
    for message in bad:
        publisher.publish(message)
    # permuted joints, exact accelerations
    permuted = _trajectory(times)
    order = [2, 0, 1]
    permuted.joint_names = [NAMES[i] for i in order]
    for point in permuted.points:
        for name in ('positions', 'velocities', 'accelerations'):
            setattr(point, name, [list(getattr(point, name))[i] for i in order])
    publisher.publish(permuted)
    publisher.publish(_trajectory(times, accelerations=False))
    peer.spin_until(lambda: len(got) >= 2, 20, 'two feedforward trajectories')
    peer.executor.spin_once(timeout_sec=0.5)
    assert len(got) == 2, 'a bad trajectory was published'
    first, second = got
    assert first.header.frame_id == 'plan' and list(first.joint_names) == permuted.joint_names
    effort = np.array([p.effort for p in first.points])
    np.testing.assert_allclose(effort, exact[:, order], rtol=0, atol=1e-9)
    np.testing.assert_array_equal([p.positions for p in first.points],
                                  [p.positions for p in permuted.points])
    differentiated = np.array([p.effort for p in second.points])
    # second-order differences of the exact velocities at 10 ms (ends one-sided)
    assert np.abs(differentiated - exact).max() <= 0.01 * np.abs(exact).max()
    assert node.stop() == 0
    log = node.output()
    assert 'refused a trajectory' in log and 'missing joints' in log
    assert 'differentiated over time_from_start' in log and 'Traceback' not in log


def _description(**masses: float) -> str:
    text = PRR_URDF.read_text()
    for link, mass in masses.items():
        start_at = text.index(f'<link name="{link}">')
        at = text.index('<mass value="50.0"/>', start_at)
        text = text[:at] + f'<mass value="{mass}"/>' + text[at + len('<mass value="50.0"/>'):]
    return text


@pytest.mark.parametrize('before', [True, False], ids=['latched-before', 'after-start'])
def test_robot_description_from_topic(colcon_install, context, processes, peers, tmp_path,
                                      before):
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    publisher = peer.node.create_publisher(String, '/robot_description', description.QOS)
    if before:
        publisher.publish(String(data=_description()))
    node = start_node(colcon_install, processes, tmp_path, '-p', 'robot_description_source:=topic',
                      '-p', 'urdf_gravity:=[-9.81, 0.0, 0.0]')
    if not before:
        peer.spin_until(lambda: 'waiting for the robot description' in node.output()
                        and publisher.get_subscription_count() >= 1, 20, 'the node to wait')
        time.sleep(0.5)
        assert 'inverse dynamics of' not in node.output()
        publisher.publish(String(data=_description()))
    peer.wait_connected()
    models = [reference_model(), reference_model(**{'link3.mass': 20.0})]
    k0 = peer.prime(NAMES, -50)
    ks = list(range(k0, k0 + 50))
    peer.send_samples(ks, NAMES)
    assert {which_model(peer, sample(k)[0], models, sample(k)[1]) for k in ks} == {0}
    # a new description reloads the model; bad ones are ignored
    publisher.publish(String(data=_description(link3=20.0)))
    peer.spin_until(lambda: 'robot_description (topic)' in node.output(), 20, 'the reload')
    for count, text in enumerate(('not xml', '<robot name="x"><link name="a"/></robot>',
                                  _description().replace('"joint3"', '"other"')), start=1):
        publisher.publish(String(data=text))  # depth 1: one at a time
        peer.spin_until(lambda: node.output().count('ignored a robot_description') == count,
                        20, f'refusal {count}')
    k1 = ks[-1] + 1
    later = list(range(k1, k1 + 50))
    peer.send_samples(later, NAMES)
    assert {which_model(peer, sample(k)[0], models, sample(k)[1]) for k in later} == {1}
    assert node.stop() == 0
    log = node.output()
    assert log.count('waiting for the robot description') == 1 and 'Traceback' not in log


def _wrench(frame: str, force, moment) -> WrenchStamped:
    message = WrenchStamped()
    message.header.frame_id = frame
    message.wrench.force.x, message.wrench.force.y, message.wrench.force.z = force
    message.wrench.torque.x, message.wrench.torque.y, message.wrench.torque.z = moment
    return message


def test_tool_wrench_applied_refused_and_expired(colcon_install, context, processes, peers,
                                                 tmp_path):
    # the 100 samples below must be processed within the timeout of the wrench's arrival:
    # at load 10-12 on 2 cores, 0.4 s was not always enough
    node = start_node(colcon_install, processes, tmp_path, '-p', 'tool_wrench_timeout:=3.0')
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    terms: dict[int, JointState] = {}
    peer.node.create_subscription(JointState, '/inverse_dynamics/wrench_torque',
                                  lambda m: terms.setdefault(stamp_ns(m), m),
                                  QoSProfile(depth=1000))
    wrenches = peer.node.create_publisher(WrenchStamped, '/inverse_dynamics/tool_wrench',
                                          QoSProfile(depth=10))
    peer.wait_connected()
    peer.spin_until(lambda: wrenches.get_subscription_count() >= 1, 20, 'the wrench input')
    for bad in (_wrench('', (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0)),
                _wrench('nowhere', (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))):
        wrenches.publish(bad)
    peer.spin_until(lambda: 'unknown frame' in node.output(), 20, 'the refusals')
    k0 = peer.prime(NAMES, -50)
    model = reference_model()
    force, moment = (30.0, -20.0, 10.0), (1.0, 2.0, -3.0)
    wrenches.publish(_wrench('link2', force, moment))
    peer.spin_until(lambda: 'applying the wrench' in node.output(), 20, 'the wrench applied')
    ks = list(range(k0, k0 + 100))
    peer.send_samples(ks, NAMES)
    peer.spin_until(lambda: all(sample(k)[0] in terms for k in ks), 20, 'wrench terms')
    body, f, mu = body_wrench(link_frames(None, model.chain)['link2'], force, moment)
    for k in ks:
        stamp, q, qd, qdd = sample(k)
        expected = wrench_effort(model.chain, q, body, f, mu)
        assert np.any(expected != 0)
        np.testing.assert_allclose(terms[stamp].effort, expected, rtol=0, atol=1e-9)
        torque = np.array(peer.outputs(stamp)['/inverse_dynamics/torque'].effort)
        inertia = np.array(peer.outputs(stamp)['/inverse_dynamics/inertia'].effort)
        rest = sum(np.array(peer.outputs(stamp)[f'/inverse_dynamics/{t}'].effort)
                   for t in ('coriolis', 'gravity'))
        np.testing.assert_allclose(torque, inertia + rest + expected, rtol=0, atol=1e-9)
    time.sleep(3.2)  # the wrench expires (by arrival time)
    k1 = ks[-1] + 1
    later = list(range(k1, k1 + 50))
    peer.send_samples(later, NAMES)
    assert not any(sample(k)[0] in terms for k in later)
    assert node.stop() == 0
    log = node.output()
    assert 'NaN or inf' in log and 'no longer applied' in log and 'Traceback' not in log


def _libraries(cache: Path) -> set[str]:
    return {path.name for path in cache.glob('kernels_*.so')}


def test_payload_changes_compile_nothing(colcon_install, context, processes, peers, tmp_path):
    # The default configuration (compiled kernels): the library of the PRR's structure
    # is built at the start, and three payload values later the cache holds no other;
    # every sample matches the model of its time.
    cache = tmp_path / 'cache'
    node = start_node(colcon_install, processes, tmp_path,
                      env={'PRR_DYNAMICS_COMPILE': '1', 'PRR_DYNAMICS_CACHE_DIR': str(cache)})
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    peer.wait_connected()
    k = peer.prime(NAMES, -50)
    after_start = _libraries(cache)
    assert len(after_start) == 1, after_start
    masses = (2.0, 0.0, 3.5)
    for mass in masses:
        results = set_each(peer, {'payload.mass': mass, 'payload.com': [0.1, 0.0, 0.0]})
        assert all(r.successful for r in results), [r.reason for r in results]
        ks = list(range(k, k + 30))
        peer.send_samples(ks, NAMES)
        model = reference_model(**{'payload.mass': mass, 'payload.com': [0.1, 0.0, 0.0]})
        assert {which_model(peer, sample(j)[0], [model], sample(j)[1]) for j in ks} == {0}
        k = ks[-1] + 1
    assert _libraries(cache) == after_start
    assert node.stop() == 0
    assert '(estimator kalman, compiled kernels)' in node.output()


def test_a_new_structure_runs_numpy_kernels_until_compiled(colcon_install, context, processes,
                                                           peers, tmp_path):
    # A link length is part of the structure: its change compiles a new library, off the
    # executor thread; the node answers at once and computes the new model with the numpy
    # kernels meanwhile, then with the compiled ones.
    cache = tmp_path / 'cache'
    node = start_node(colcon_install, processes, tmp_path,
                      env={'PRR_DYNAMICS_COMPILE': '1', 'PRR_DYNAMICS_CACHE_DIR': str(cache)})
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    peer.wait_connected()
    k = peer.prime(NAMES, -50)
    [result] = set_each(peer, {'link2.length': 1.3})
    assert result.successful, result.reason
    models = [reference_model(), reference_model(**{'link2.length': 1.3})]
    deadline = time.monotonic() + 120
    while 'compiled kernels of the new robot installed' not in node.output():
        assert time.monotonic() < deadline, node.output()
        ks = list(range(k, k + 20))
        peer.send_samples(ks, NAMES)
        assert {which_model(peer, sample(j)[0], models, sample(j)[1]) for j in ks} == {1}
        k = ks[-1] + 1
    ks = list(range(k, k + 50))
    peer.send_samples(ks, NAMES)
    assert {which_model(peer, sample(j)[0], models, sample(j)[1]) for j in ks} == {1}
    assert len(_libraries(cache)) == 2
    assert node.stop() == 0
    assert 'numpy kernels until the new structure is compiled' in node.output()


def test_coriolis_matrix_output(colcon_install, context, processes, peers, tmp_path):
    # Off by default; with publish_coriolis_matrix, C(q, q̇) at the velocities the node
    # used (the outputs' velocity field), row-major like the mass matrix.
    node = start_node(colcon_install, processes, tmp_path, '-p', 'publish_coriolis_matrix:=true')
    peer = Peer(context, 'joint_states', '/inverse_dynamics',
                matrices=('mass_matrix', 'coriolis_matrix'))
    peers.append(peer)
    peer.wait_connected()
    k = peer.prime(NAMES, -50)
    ks = list(range(k, k + 40))
    peer.send_samples(ks, NAMES)
    model = reference_model()
    for j in ks:
        outputs = peer.outputs(sample(j)[0])
        torque = outputs['/inverse_dynamics/torque']
        c = np.reshape(outputs['/inverse_dynamics/coriolis_matrix'].data, (3, 3))
        expected = model.coriolis_matrix(torque.position, torque.velocity)
        np.testing.assert_allclose(c, expected, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(c @ np.array(torque.velocity),
                                   outputs['/inverse_dynamics/coriolis'].effort,
                                   rtol=1e-9, atol=1e-9)
    assert node.stop() == 0
    plain = start_node(colcon_install, processes, tmp_path)
    other = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(other)
    other.wait_connected()
    other.spin_until(lambda: other.node.count_publishers('/inverse_dynamics/coriolis_matrix') == 0,
                     30, 'no publisher of ~/coriolis_matrix by default')
    assert plain.stop() == 0
