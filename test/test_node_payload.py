"""
``~/estimate_payload`` of the installed node over real DDS, fed with a MuJoCo arm and its payload.

MuJoCo simulates the UR5 with a 2 kg payload as a body of its own
(:mod:`mujoco_truth`), at 500 Hz, recorded with noisy sensors and 1 %
effort noise, and the test publishes it to the node (URDF UR5, no payload).
First it holds the arm still: the service refuses, naming what a static pose
does not determine, and leaves the parameters; then the motion: the service
sets ``payload.*`` (read back with ``get_parameters``: the targets, mass
within 3 %, centre of mass within 1 cm), and the next samples' gravity term
is the model's with that payload.  Without efforts (none in the messages,
or ``effort_kind: ignore``) it refuses and says so.
"""

from __future__ import annotations

import time

from node_harness import Peer, run, start_node, stamp_ns
import numpy as np
import mujoco_truth as truth
import pytest
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import parameter_value_to_python
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from prr_dynamics_ros.core.model import RobotModel
from prr_dynamics_ros.core.robot.chain import Link, with_payload
from prr_dynamics_ros.params.robot import payload
from urdf_oracle import UR5

LOAD = Link(2.0, [0.03, -0.02, 0.09], np.diag([0.006, 0.008, 0.004]))
RATE = 500.0
NAMES = ('payload.mass', 'payload.com', 'payload.inertia')


def _message(stamp: int, names, q, qd, effort=None) -> JointState:
    message = JointState(name=list(names), position=[float(x) for x in q],
                         velocity=[float(x) for x in qd])
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(int(stamp), 10**9)
    if effort is not None:
        message.effort = [float(x) for x in effort]
    return message


def estimate(peer: Peer, node: str, timeout: float = 180.0) -> Trigger.Response:
    """Call ~/estimate_payload; again while the node is still compiling its kernels."""
    deadline = time.monotonic() + timeout
    while True:
        response = peer.call(Trigger, f'{node}/estimate_payload', Trigger.Request(),
                             timeout=60.0)
        if 'being compiled' not in response.message or time.monotonic() > deadline:
            return response
        time.sleep(1.0)


def payload_parameters(peer: Peer, node: str) -> dict:
    response = peer.call(GetParameters, f'{node}/get_parameters',
                         GetParameters.Request(names=list(NAMES)), timeout=60.0)
    return {name: parameter_value_to_python(value)
            for name, value in zip(NAMES, response.values)}


def _prime(peer: Peer, messages: list[JointState]) -> int:
    """Publish ``messages`` one by one until the node's first output; return how many went."""
    for count, message in enumerate(messages, 1):
        peer.publisher.publish(message)
        peer.executor.spin_once(timeout_sec=0.02)
        if peer.stamps:
            return count
    raise AssertionError('no output from the node')


@pytest.fixture(scope='module')
def stream():
    """Return the messages of the UR5 with LOAD, still for 1 s then moving for 5 s, efforts too."""
    run = truth.simulate('ur5', 5.0, rate=RATE, substeps=16, continuous=True, payload=LOAD)
    sensors = truth.measure(run, 'noisy', seed=4)
    rng = np.random.default_rng(12)
    effort = run.torque[sensors.rows] * (1 + 0.01 * rng.standard_normal(sensors.q.shape))
    model = truth.package_model('ur5')
    loaded = RobotModel(with_payload(model.chain, LOAD), model.tip_link)
    q0 = run.q[0]
    still_tau = loaded.inverse_dynamics(q0, np.zeros(6), np.zeros(6)).torque
    period = int(1e9 / RATE)
    start = truth.T0_NS - int(1e9)      # 1 s still, then the motion
    still = [_message(start + k * period, run.joint_names, q0, np.zeros(6),
                      still_tau * (1 + 0.01 * rng.standard_normal(6)))
             for k in range(int(RATE))]
    moving = [_message(s, run.joint_names, a, b, e)
              for s, a, b, e in zip(sensors.stamp_ns, sensors.q, sensors.qd, effort)]
    return run.joint_names, still, moving


def test_the_service_sets_the_payload_of_a_moving_arm_and_refuses_a_still_one(
        stream, colcon_install, context, processes, peers, tmp_path):
    names, still, moving = stream
    start_node(colcon_install, processes, tmp_path, '-r', '__node:=loaded',
               '-r', 'joint_states:=/loaded_in', '-p', f'urdf_file:={UR5}',
               '-p', 'payload_window:=4.0')
    peer = Peer(context, '/loaded_in', '/loaded', terms=('torque', 'gravity'), matrices=())
    peers.append(peer)
    peer.wait_connected()
    nothing = estimate(peer, '/loaded')
    assert not nothing.success and 'no samples with efforts' in nothing.message
    sent = _prime(peer, still)
    peer.send(still[sent:], [stamp_ns(m) for m in still[sent:]])
    refused = estimate(peer, '/loaded')
    assert not refused.success, refused.message
    assert 'does not determine the centre of mass along' in refused.message
    assert payload_parameters(peer, '/loaded')['payload.mass'] == 0.0
    peer.send(moving, [stamp_ns(m) for m in moving])
    done = estimate(peer, '/loaded')
    assert done.success, done.message
    assert done.message.startswith('payload set: payload mass')
    values = payload_parameters(peer, '/loaded')
    assert values['payload.mass'] == pytest.approx(LOAD.mass, rel=0.03)      # the targets
    assert np.linalg.norm(np.subtract(values['payload.com'], LOAD.com)) < 0.01
    # the node now computes with that payload: the gravity term of the next samples
    after = [_message(stamp_ns(moving[-1]) + k * int(1e9 / RATE), names, moving[-1].position,
                      np.zeros(6), moving[-1].effort) for k in range(1, 21)]
    peer.send(after, [stamp_ns(m) for m in after])
    model = truth.package_model('ur5')
    fitted = RobotModel(with_payload(model.chain, payload(values)), model.tip_link)
    got = peer.outputs(stamp_ns(after[-1]))['/loaded/gravity']
    expected = fitted.inverse_dynamics(np.array(got.position), np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(got.effort, expected.gravity, rtol=0, atol=1e-9)


def test_the_service_refuses_without_efforts(colcon_install, context, processes, peers,
                                             tmp_path):
    start_node(colcon_install, processes, tmp_path, '-r', '__node:=ignoring',
               '-r', 'joint_states:=/ignoring_in', '-p', f'urdf_file:={UR5}',
               '-p', 'effort_kind:=ignore')
    peer = Peer(context, '/ignoring_in', '/ignoring', terms=('torque',), matrices=())
    peers.append(peer)
    peer.wait_connected()
    refused = estimate(peer, '/ignoring')
    assert not refused.success
    assert refused.message.startswith('efforts are ignored (effort_kind: ignore)')
    assert payload_parameters(peer, '/ignoring')['payload.mass'] == 0.0


def test_a_bad_payload_window_exits_2_naming_it(colcon_install):
    for value, reason in (('0.0', 'payload_window must be > 0'),
                          ('500.0', 'payload_window'), ('[1.0]', 'payload_window')):
        result = run(colcon_install, 'inverse_dynamics_node',
                     ['--ros-args', '-p', f'payload_window:={value}'])
        output = result.stdout + result.stderr
        assert result.returncode == 2, output
        assert 'invalid parameter: ' in output and reason in output
        assert 'Traceback' not in output
