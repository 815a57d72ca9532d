"""
The installed node on URDF robots (robot_description, urdf_file), over real DDS.

The node runs as the executable ``colcon build`` installed; the test
publishes JointStates with rclpy and compares the outputs with the package's
URDF model and with Pinocchio (its own URDF parser and algorithms) at the
published q.
"""

from __future__ import annotations

import functools
import textwrap
import time

from node_harness import joint_state, Peer, Process, run, sample, stamp_ns, start_node, T0_NS
import numpy as np
import pytest

from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.core.model import RobotModel
from prr_dynamics_ros.params.robot import load_urdf
from urdf_oracle import pinocchio_model, pinocchio_terms, UR5

DT_NS = 1_000_000


def start(colcon_install, processes, tmp_path, *ros_args: str) -> Process:
    # Finite differences, for q̇ exact and τ at 0.5 % from the first samples: these tests
    # are about the robot source; test_node checks the default estimator's accuracy.
    return start_node(colcon_install, processes, tmp_path, '-p', 'estimator:=finite_difference',
                      *ros_args)


def share(colcon_install) -> str:
    return str(colcon_install.prefix / 'share' / 'prr_dynamics_ros')


def smooth_state(k: int, n: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Stamp [ns] and exact q, q̇, q̈ at sample ``k`` (1 kHz) of a smooth n-joint motion."""
    t = k * DT_NS * 1e-9
    rate = 1.0 + np.arange(n)
    phase = np.arange(n, dtype=float)
    return (T0_NS + k * DT_NS, 0.6 * np.sin(rate * t + phase),
            0.6 * rate * np.cos(rate * t + phase), -0.6 * rate**2 * np.sin(rate * t + phase))


def exchange(peer: Peer, state, names, order, first_k: int, count: int) -> list[int]:
    """
    Prime the node, then publish ``count`` samples; return the k whose outputs arrived.

    ``state(k)`` gives (stamp, q, q̇, q̈) in model order; the messages carry
    the joints in ``order`` (indices into ``names``).
    """
    def message(k):
        stamp, q, qd, _ = state(k)
        return joint_state(stamp, [names[i] for i in order], q[order], qd[order])

    k = first_k
    deadline = time.monotonic() + 20.0
    while not peer.stamps:  # DDS may drop the first samples right after discovery
        assert time.monotonic() < deadline, 'no output from the node'
        peer.publisher.publish(message(k))
        k += 1
        peer.executor.spin_once(timeout_sec=0.02)
    ks = list(range(k, k + count))
    peer.send([message(j) for j in ks], [state(j)[0] for j in ks])
    return ks


def check(peer: Peer, model: RobotModel, state, ks, pinocchio=None) -> None:
    """Names, q, G and B at 1e-9 (and τ, inertia term at 0.5 %) against ``model``."""
    n = model.dof
    states = [state(k) for k in ks]
    q, qd, qdd = (np.array([s[i] for s in states]) for i in (1, 2, 3))
    exact = model.inverse_dynamics(q, qd, qdd)
    namespace = peer.torque_topic.rsplit('/', 1)[0]
    got = {term: [] for term in ('torque', 'inertia', 'gravity')}
    matrices = []
    for row, (stamp, *_) in enumerate(states):
        outputs = peer.outputs(stamp)
        for term in got:
            message = outputs[f'{namespace}/{term}']
            assert list(message.name) == model.joint_names
            assert np.array_equal(message.position, q[row])
            assert np.array_equal(message.velocity, qd[row])
            got[term].append(message.effort)
        matrix = outputs[f'{namespace}/mass_matrix']
        layout = [(d.label, d.size, d.stride) for d in matrix.layout.dim]
        assert layout == [('rows', n, n * n), ('cols', n, n)]
        assert matrix.layout.data_offset == 0 and len(matrix.data) == n * n
        matrices.append(np.reshape(matrix.data, (n, n)))
    np.testing.assert_allclose(got['gravity'], exact.gravity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(matrices, exact.mass_matrix, rtol=0, atol=1e-9)
    for term in ('torque', 'inertia'):  # q̈ estimated by the node: O(dt²)
        expected = getattr(exact, term)
        assert np.all(np.abs(np.array(got[term]) - expected)
                      <= 0.005 * np.abs(expected).max(axis=0) + 1e-12), term
    if pinocchio is not None:
        _, mass, _, gravity = pinocchio_terms(pinocchio, q, qd, qdd)
        np.testing.assert_allclose(got['gravity'], gravity, rtol=0, atol=1e-8)
        np.testing.assert_allclose(matrices, mass, rtol=0, atol=1e-8)


@pytest.mark.parametrize('fixed', [(), ('wrist_2_joint', 'wrist_3_joint')])
def test_ur5_from_robot_description(colcon_install, context, processes, peers, tmp_path,
                                    fixed):
    # A long XML string is impractical on the command line: a params file holds it,
    # as a YAML block scalar (what launch files generate from xacro).
    params = tmp_path / 'ur5.yaml'
    params.write_text('/**:\n  ros__parameters:\n    robot_description: |\n'
                      + textwrap.indent(UR5.read_text(), ' ' * 6, lambda line: True))
    extra = ['-p', f'fixed_joints:=[{", ".join(fixed)}]'] if fixed else []
    node = start(colcon_install, processes, tmp_path, '--params-file', str(params), *extra,
                 '-r', '__node:=ur5', '-r', 'joint_states:=/ur5_in')
    model = load_urdf(UR5, fixed_joints=fixed)
    assert model.dof == 6 - len(fixed)
    peer = Peer(context, '/ur5_in', '/ur5')
    peers.append(peer)
    peer.wait_connected()
    state = functools.partial(smooth_state, n=model.dof)
    order = list(range(model.dof))[::-1]
    ks = exchange(peer, state, model.joint_names, order, -100, 100)
    check(peer, model, state, ks, pinocchio_model(UR5, [0.0, 0.0, -9.81], fixed))
    assert node.stop() == 0
    log = node.output()
    assert "robot 'ur5' from robot_description" in log
    assert 'the PRR parameters' in log and 'are ignored' in log
    for name in model.joint_names:
        assert f'{name}: revolute, axis' in log, name
    assert (f'fixed at 0: {", ".join(fixed)}' in log) == bool(fixed)
    assert 'Traceback' not in log and 'FATAL' not in log


def test_prr_urdf_params_file_equals_builtin_prr(colcon_install, context, processes, peers,
                                                 tmp_path):
    params = f'{share(colcon_install)}/config/prr_urdf.yaml'
    node = start(colcon_install, processes, tmp_path, '--params-file', params,
                 '-r', 'joint_states:=/prr_urdf_in')
    peer = Peer(context, '/prr_urdf_in', '/inverse_dynamics')
    peers.append(peer)
    peer.wait_connected()
    names = ['joint1', 'joint2', 'joint3']
    ks = exchange(peer, sample, names, [2, 0, 1], -100, 150)
    check(peer, load_robot(), sample, ks)
    assert node.stop() == 0
    log = node.output()
    assert (f'from urdf_file (package://prr_dynamics_ros/urdf/prr.urdf = '
            f'{share(colcon_install)}/urdf/prr.urdf)') in log
    assert 'urdf_gravity [-9.81 0 0]' in log and 'Traceback' not in log
    assert stamp_ns(peer.received['/inverse_dynamics/torque'][-1]) == sample(ks[-1])[0]


BAD = [
    pytest.param(['-p', 'robot_description:=<robot name="bad"><link name="a"></robot>'],
                 ['robot_description', 'not well-formed XML', 'mismatched tag'],
                 id='malformed-xml'),
    pytest.param(['-p', 'urdf_file:={tmp}/missing.urdf'],
                 ['urdf_file', 'missing.urdf', 'No such file'], id='missing-file'),
    pytest.param(['--params-file', '{share}/config/prr_urdf.yaml', '-p', 'tip_link:=nowhere'],
                 ['urdf_file', "tip_link 'nowhere' is not a link of the URDF"],
                 id='unknown-tip-link'),
    pytest.param(['-p', 'urdf_file:={share}/urdf/prr.urdf', '-p', 'robot_description:=<robot/>'],
                 ['robot_description and urdf_file are both set'], id='both-sources'),
    pytest.param(['-p', 'urdf_file:=package://no_such_package/robot.urdf'],
                 ['urdf_file', "package 'no_such_package' not found"], id='unknown-package'),
    pytest.param(['--params-file', '{share}/config/prr_urdf.yaml',
                  '-p', 'fixed_joints:=[joint3, nope]'],
                 ['fixed_joints', "'nope'"], id='unknown-fixed-joint'),
    pytest.param(['--params-file', '{share}/config/prr_urdf.yaml',
                  '-p', 'urdf_gravity:=[0.0, 1.0]'],
                 ['urdf_gravity', '3 finite numbers'], id='bad-gravity'),
    pytest.param(['-p', 'robot_description:=prr.urdf'],
                 ['robot_description must be URDF XML text'], id='description-not-xml'),
    pytest.param(['-p', 'tip_link:=tool'], ['tip_link applies to URDF robots only'],
                 id='urdf-option-on-prr'),
    pytest.param(['-p', 'gravity:=[]'], ['gravity must be a list of 3 numbers, got []'],
                 id='untyped-empty-list'),
]


@pytest.mark.parametrize('arguments, expected', BAD)
def test_bad_urdf_parameters_exit_at_start(colcon_install, tmp_path, arguments, expected):
    arguments = [a.format(tmp=tmp_path, share=share(colcon_install)) for a in arguments]
    result = run(colcon_install, 'inverse_dynamics_node', ['--ros-args', *arguments])
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    fatal = [line for line in output.splitlines() if 'FATAL' in line]
    assert len(fatal) == 1, output
    for text in expected:
        assert text in fatal[0], (text, fatal[0])
    assert 'Traceback' not in output
