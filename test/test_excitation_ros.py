"""Excitation trajectories over DDS: trajectory_publisher plays a CSV, and --publish."""

from __future__ import annotations

import csv
import os
import re
import signal
import time

import numpy as np
from node_harness import Peer, Process, run, start_node, stamp_ns
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from bag_tools import REPO
from prr_dynamics_ros import load_urdf
from prr_dynamics_ros.core.identification.excitation import Bounds, ExcitationProblem
from prr_dynamics_ros.io.trajectory_csv import write_trajectory_csv
from prr_dynamics_ros.tools import excitation_trajectory
from prr_dynamics_ros.tools.cli import Staged

PRR_URDF = REPO / 'urdf' / 'prr.urdf'
NAMES = ['joint1', 'joint2', 'joint3']
START = [0.1, 0.3, -0.2]
#: The subscription of a joint_trajectory_controller's ~/joint_trajectory.
CONTROLLER_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)


def random_excitation(period: float):
    """Return a random multi-sine within the PRR URDF limits, at rest at START."""
    model = load_urdf(PRR_URDF, gravity=(-9.81, 0.0, 0.0))
    joints = model.chain.joints
    bounds = Bounds(tuple(NAMES), [j.lower for j in joints], [j.upper for j in joints],
                    [j.velocity for j in joints], [5.0] * 3)
    problem = ExcitationProblem(model, bounds, START, period)
    return problem.trajectory(problem.random(np.random.default_rng(4)))


def test_trajectory_publisher_plays_a_csv(colcon_install, context, processes, peers, tmp_path):
    trajectory = random_excitation(period=0.5)
    path = tmp_path / 'excitation.csv'
    times = np.arange(501) / 1000
    write_trajectory_csv(path, NAMES, times, *trajectory.evaluate(times))
    peer = Peer(context, '/unused_in', '/unused')
    peers.append(peer)
    got = []
    peer.node.create_subscription(JointState, '/played', got.append, QoSProfile(depth=10000))
    publisher = start_node(colcon_install, processes, tmp_path, '-p', f'csv_file:={path}',
                           '-p', 'wait_for_subscribers:=1', '-r', 'joint_states:=/played',
                           name='trajectory_publisher')
    peer.spin_until(lambda: publisher.popen.poll() is not None, 60, 'the publisher to exit')
    output = publisher.output()
    assert publisher.popen.returncode == 0, output
    assert f'publishing {path} (3 joints, 0.5 s) on /played at 1000 Hz' in output
    published = int(re.search(r'published (\d+) messages', output).group(1))
    peer.spin_until(lambda: len(got) >= published, 10, f'{published} messages')
    assert len(got) == published >= 20
    assert all(list(m.name) == NAMES for m in got)
    stamps = np.array([stamp_ns(m) for m in got])
    t = (stamps - stamps[0]) * 1e-9
    assert np.all(np.diff(stamps) > 0) and t[-2] < 0.5 <= t[-1]
    position = np.array([m.position for m in got])
    velocity = np.array([m.velocity for m in got])
    # the trajectory at the time of each stamp (the oracle: the Fourier series itself) ...
    q, qd, _ = trajectory.evaluate(t[:-1])
    np.testing.assert_allclose(position[:-1], q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(velocity[:-1], qd, rtol=0, atol=1e-8)
    np.testing.assert_allclose(position[0], START, rtol=0, atol=1e-12)
    # ... and its last row, at rest at the start, once its time is reached
    np.testing.assert_allclose(position[-1], START, rtol=0, atol=1e-11)
    np.testing.assert_allclose(velocity[-1], 0.0, rtol=0, atol=1e-11)


def test_trajectory_publisher_refuses_a_bad_csv(colcon_install, tmp_path):
    bad = tmp_path / 'bad.csv'
    bad.write_text('time,q.a,qd.b\n0,1,2\n0.1,1,2\n')
    cases = [(['-p', f'csv_file:={tmp_path / "missing.csv"}'],
              f"cannot read trajectory CSV '{tmp_path / 'missing.csv'}': No such file"),
             (['-p', f'csv_file:={bad}'], 'the header must be time, q.<joint>..., qd.<joint>'),
             (['-p', f'csv_file:={bad}', '-p', 'joint_names:=[a, b, c]'],
              "joint_names is the report trajectory's: the CSV of csv_file names its joints")]
    for args, message in cases:
        result = run(colcon_install, 'trajectory_publisher', ['--ros-args', *args])
        output = result.stdout + result.stderr
        assert result.returncode == 2, output
        assert 'invalid parameter: ' in output and message in output, output
        assert 'Traceback' not in output


def test_excitation_trajectory_publishes_one_joint_trajectory(colcon_install, context, peers,
                                                              tmp_path):
    peer = Peer(context, '/unused_in', '/unused')
    peers.append(peer)
    got = []
    topic = '/arm_controller/joint_trajectory'
    peer.node.create_subscription(JointTrajectory, topic, got.append, CONTROLLER_QOS)
    output = tmp_path / 'excitation.csv'
    tool = Process(colcon_install, 'excitation_trajectory',
                   ['--urdf', str(PRR_URDF), '--gravity', '-9.81', '0', '0', '--duration', '1',
                    '--starts', '1', '--iterations', '5', '--start', *map(str, START),
                    '--output', str(output), '--publish', topic, '--wait', '60'],
                   tmp_path / 'tool.log')
    peer.spin_until(lambda: got and tool.popen.poll() is not None, 120, 'the trajectory')
    assert tool.wait() == 0, tool.output()
    assert f'published 100 points on {topic} to 1 subscriber(s)\n' in tool.output()
    assert len(got) == 1
    message = got[0]
    assert list(message.joint_names) == NAMES
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == (0, 0)
    times = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in message.points]
    np.testing.assert_allclose(times, np.arange(1, 101) / 100, rtol=0, atol=1e-9)
    # the points are the CSV's rows at their times (the CSV at 1 kHz: every tenth row)
    with open(output, newline='') as stream:
        rows = np.array(list(csv.reader(stream))[1:], dtype=float)[10::10]
    for field, columns in (('positions', slice(1, 4)), ('velocities', slice(4, 7)),
                           ('accelerations', slice(7, 10))):
        values = np.array([getattr(p, field) for p in message.points])
        np.testing.assert_allclose(values, rows[:, columns], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(message.points[-1].positions, START, rtol=0, atol=1e-11)
    np.testing.assert_allclose(message.points[-1].velocities, 0.0, rtol=0, atol=1e-11)


def test_excitation_trajectory_says_when_nobody_listens(colcon_install, tmp_path):
    output = tmp_path / 'excitation.csv'
    result = run(colcon_install, 'excitation_trajectory',
                 ['--urdf', str(PRR_URDF), '--gravity', '-9.81', '0', '0', '--duration', '1',
                  '--starts', '1', '--iterations', '3', '--output', str(output),
                  '--publish', '/nobody/joint_trajectory', '--wait', '0.5'], timeout=120)
    assert result.returncode == 1, result.stderr
    assert result.stderr == ('excitation_trajectory: error: no subscriber on '
                             '/nobody/joint_trajectory within 0.5 s; not published\n')
    assert output.is_file()  # the CSV is complete before publishing
    assert f'wrote {output}' in result.stdout


def test_a_stop_signal_while_waiting_for_a_subscriber(colcon_install, tmp_path):
    output = tmp_path / 'excitation.csv'
    for sig, code, word in ((signal.SIGINT, 130, 'interrupted'),
                            (signal.SIGTERM, 143, 'terminated')):
        output.unlink(missing_ok=True)
        tool = Process(colcon_install, 'excitation_trajectory',
                       ['--urdf', str(PRR_URDF), '--duration', '1', '--starts', '1',
                        '--iterations', '3', '--output', str(output), '--publish',
                        '/nobody/joint_trajectory', '--wait', '60'], tmp_path / f'{word}.log')
        try:
            deadline = time.monotonic() + 120
            while not output.exists():  # then it imports rclpy and waits
                assert tool.popen.poll() is None and time.monotonic() < deadline, tool.output()
                time.sleep(0.01)
            assert tool.stop(sig) == code, tool.output()
        finally:
            tool.kill()
        # The signal lands while waiting, or as the CSV is renamed into place (then the tool
        # also says it is complete): either way the last line says it was not published.
        last = tool.output().splitlines()[-1]
        assert last.startswith(f'excitation_trajectory: {word};') \
            and last.endswith('; not published'), tool.output()
        assert 'Traceback' not in tool.output()
        assert len(output.read_text().splitlines()) == 1002  # complete


@pytest.mark.parametrize('sig, code, word', [(signal.SIGINT, 130, 'interrupted'),
                                             (signal.SIGTERM, 143, 'terminated')])
def test_a_stop_signal_as_the_csv_is_written_says_not_published(tmp_path, monkeypatch, capsys,
                                                                sig, code, word):
    # The stop comes as the CSV is renamed into place, before publishing starts: the CSV is
    # complete, and the stop line says so and that nothing was published.
    output = tmp_path / 'excitation.csv'
    commit = Staged.commit

    def then_signal(self):
        commit(self)
        os.kill(os.getpid(), sig)

    monkeypatch.setattr(Staged, 'commit', then_signal)
    assert excitation_trajectory.main(
        ['--urdf', str(PRR_URDF), '--duration', '1', '--starts', '1', '--iterations', '3',
         '--output', str(output), '--publish', '/nobody/joint_trajectory', '--wait', '60']) == code
    assert capsys.readouterr().err == (f'excitation_trajectory: {word}; the outputs were complete '
                                       'and are written; not published\n')
    assert len(output.read_text().splitlines()) == 1002
