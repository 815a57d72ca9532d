"""
Ctrl-C and SIGTERM of the installed node and trajectory publisher, at any moment, under load.

Each node runs in a process group of its own and gets the signal the way a
terminal's Ctrl-C delivers it (to the whole group), while JointState flows in
at 1 kHz (the installed ``trajectory_publisher``) or as fast as a publisher
in another process can send.  Every run must exit 0 without a traceback and
leave a complete bag: it opens with rosbags, its metadata counts are the
messages in it, and every input the node handled has all its outputs in it.
"""

from __future__ import annotations

import ast
import os
import random
import re
import shutil
import signal
import sys
import time
from collections import Counter
from pathlib import Path

from node_harness import Process
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import JointState

#: Topics of the two feeders.
RATE_1KHZ, RATE_MAX = '/shutdown_1khz', '/shutdown_max'
#: A publisher in its own process sending valid JointState as fast as it can, 1 ms apart in
#: stamps, while anyone subscribes (idle otherwise, not to load the machine), until killed.
MAX_RATE_FEEDER = '''
import sys
import time
import rclpy
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node('max_rate_feeder')
publisher = node.create_publisher(JointState, sys.argv[1], QoSProfile(depth=1000))
message = JointState(name=['joint1', 'joint2', 'joint3'], position=[0.1, 0.2, 0.3],
                     velocity=[0.0, 0.1, 0.2])
k = 0
while True:
    if not publisher.get_subscription_count():
        time.sleep(0.01)
        continue
    k += 1
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(
        1_700_000_000 * 10**9 + k * 10**6, 10**9)
    publisher.publish(message)
'''
#: Words that must not appear in the output of a clean stop.
UNCLEAN = ('Traceback', 'FATAL', 'Exception', 'ERROR', 'has died')


@pytest.fixture(scope='module')
def feeders(colcon_install, tmp_path_factory):
    """Start the 1 kHz and the maximum-rate publishers for the whole module."""
    logs = tmp_path_factory.mktemp('feeders')
    started = [
        Process(colcon_install, 'trajectory_publisher',
                ['--ros-args', '-r', f'joint_states:={RATE_1KHZ}', '-r', '__node:=feed_1khz'],
                logs / '1khz.log', group=True),
        Process(colcon_install, sys.executable, ['-c', MAX_RATE_FEEDER, RATE_MAX],
                logs / 'max.log', group=True)]
    yield {'1khz': RATE_1KHZ, 'max': RATE_MAX}
    for process in started:
        process.kill()


class Run:
    """A recording node ``name`` on ``topic`` (recording to ``bag``), run by ``process``."""

    def __init__(self, name: str, topic: str, bag: Path, process: Process) -> None:
        self.name, self.topic, self.bag, self.process = name, topic, bag, process

    @classmethod
    def start(cls, colcon_install, tmp_path: Path, name: str, topic: str,
              processes: list) -> Run:
        """Start the installed node in a process group of its own."""
        bag = tmp_path / f'{name}_bag'
        process = Process(
            colcon_install, 'inverse_dynamics_node',
            ['--ros-args', '-r', f'__node:={name}', '-r', f'joint_states:={topic}',
             '-p', f'record_bag:={bag}'],
            tmp_path / f'{name}.log', group=True)
        processes.append(process)
        return cls(name, topic, bag, process)

    def check(self) -> str:
        """Assert a clean exit (code 0, no traceback) and a complete bag; return the output."""
        code = self.process.wait(timeout=30)
        output = self.process.output()
        assert code == 0, f'{self.name} exited {code}:\n{output}'
        for word in UNCLEAN:
            assert word not in output, f'{word!r} in the output of {self.name}:\n{output}'
        check_bag(self.bag, self.topic, output)
        return output


class Watcher:
    """
    The test process's node that waits for each run's first output.

    One node for the module, never destroyed while the runs' outputs flow:
    destroying a node that had subscribed to a flooded node's outputs once
    hung the test process inside rclpy's ``Node.destroy_node`` (CI, 16 min).
    Each subscription lives while it waits.
    """

    def __init__(self, context: rclpy.Context) -> None:
        self.node = rclpy.create_node(f'shutdown_watcher_{os.getpid()}', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def wait_flowing(self, run: Run, timeout: float = 30.0) -> None:
        """Return once ``run``'s node published an output (the input is flowing through it)."""
        got = []
        subscription = self.node.create_subscription(
            JointState, f'/{run.name}/torque', got.append, QoSProfile(depth=1))
        deadline = time.monotonic() + timeout
        try:
            while not got:
                assert run.process.popen.poll() is None, run.process.output()
                assert time.monotonic() < deadline, f'no output from {run.name}'
                self.executor.spin_once(timeout_sec=0.05)
        finally:
            self.node.destroy_subscription(subscription)


@pytest.fixture(scope='module')
def watcher(context: rclpy.Context) -> Watcher:
    """Return the module's :class:`Watcher` (its node goes with the module's context)."""
    return Watcher(context)


def check_bag(bag: Path, topic: str, output: str) -> None:
    """Check the bag against its own metadata and against the node's closing summary."""
    closed = re.search(r'closed bag [^;]*?: (\{[^}]*\})', output)
    summary = re.search(r'(\d+) samples published, (\d+) warming up, dropped: (none|\{[^}]*\})',
                        output)
    assert closed and summary, output
    logged = ast.literal_eval(closed.group(1))
    published, warming = int(summary.group(1)), int(summary.group(2))
    reasons = {} if summary.group(3) == 'none' else ast.literal_eval(summary.group(3))
    # what waited in the node's backlog and was dropped (overload) was never taken nor recorded
    dropped = sum(count for reason, count in reasons.items() if reason != 'overload')
    with Reader(bag) as reader:
        metadata = {c.topic: c.msgcount for c in reader.connections}
        stored = Counter(c.topic for c, _, _ in reader.messages())
    assert dict(stored) == metadata == logged
    assert published > 0
    assert metadata.pop(topic) == published + warming + dropped
    assert set(metadata.values()) == {published}, metadata


def batches(colcon_install, tmp_path, processes, watcher, label: str, topics: list[str],
            signals: list[list[int]], delays: list[float], seed: int, parallel: int = 5
            ) -> None:
    """
    Run one node per entry of ``topics`` (``parallel`` at a time) and stop each mid-stream.

    Once the outputs of a batch flow, its nodes get, one after the other and
    a random 0.05-0.5 s apart, the signals ``signals[i]`` on their process
    group, the later ones ``delays[i]`` s after the first (during shutdown).
    Running them side by side overlaps the seconds DDS discovery can take.
    """
    chooser = random.Random(seed)
    failures = []
    for start in range(0, len(topics), parallel):
        runs = [Run.start(colcon_install, tmp_path, f'{label}_{i}', topics[i], processes)
                for i in range(start, min(start + parallel, len(topics)))]
        for run in runs:
            watcher.wait_flowing(run)
        for run in runs:
            i = int(run.name.rsplit('_', 1)[1])
            time.sleep(chooser.uniform(0.05, 0.5))
            for n, sig in enumerate(signals[i]):
                if n:
                    time.sleep(delays[i])
                run.process.signal_group(sig)
        for run in runs:
            try:
                run.check()
            except AssertionError as error:
                failures.append(f'{run.name}: {str(error)[:3000]}')
    assert not failures, f'{len(failures)} of {len(topics)} runs unclean:\n' + '\n'.join(failures)


@pytest.mark.parametrize('rate', ['1khz', 'max'])
def test_sigint_mid_stream_exits_cleanly_with_complete_bag(
        colcon_install, watcher, feeders, processes, tmp_path, rate):
    runs = 10
    batches(colcon_install, tmp_path, processes, watcher, f'int_{rate}', [feeders[rate]] * runs,
            [[signal.SIGINT]] * runs, [0.0] * runs, seed=runs)


def test_second_sigint_during_shutdown_ignored(colcon_install, watcher, feeders, processes,
                                               tmp_path):
    delays = [0.0005, 0.002, 0.005, 0.02, 0.05]
    batches(colcon_install, tmp_path, processes, watcher, 'double',
            [feeders['max'], feeders['1khz']] * 2 + [feeders['max']], [[signal.SIGINT] * 2] * 5,
            delays, seed=2)


def test_sigterm_exits_cleanly_with_complete_bag(colcon_install, watcher, feeders, processes,
                                                 tmp_path):
    batches(colcon_install, tmp_path, processes, watcher, 'term',
            [feeders['max'], feeders['1khz']] * 2 + [feeders['max']],
            [[signal.SIGTERM], [signal.SIGTERM], [signal.SIGINT, signal.SIGTERM],
             [signal.SIGTERM, signal.SIGINT], [signal.SIGTERM, signal.SIGTERM]],
            [0.0, 0.0, 0.005, 0.005, 0.02], seed=3)


def test_trajectory_publisher_stops_cleanly_at_any_rate(colcon_install, processes, tmp_path):
    chooser = random.Random(1)
    variants = [(rate, signals) for signals in ([signal.SIGINT], [signal.SIGINT] * 2,
                                                [signal.SIGTERM])
                for rate in ('1000.0', '100000.0')]
    publishers = [
        Process(colcon_install, 'trajectory_publisher',
                ['--ros-args', '-p', f'rate:={rate}', '-r', f'__node:=tp_{i}',
                 '-r', f'joint_states:=/tp_{i}'], tmp_path / f'tp_{i}.log', group=True)
        for i, (rate, _) in enumerate(variants)]
    processes.extend(publishers)
    deadline = time.monotonic() + 30
    for publisher in publishers:
        while 'publishing q1' not in publisher.output():
            assert publisher.popen.poll() is None and time.monotonic() < deadline, \
                publisher.output()
            time.sleep(0.02)
    for i, (publisher, (_, signals)) in enumerate(zip(publishers, variants)):
        time.sleep(chooser.uniform(0.05, 0.3))
        for n, sig in enumerate(signals):
            if n:
                time.sleep(0.002 * i)
            publisher.signal_group(sig)
    for publisher in publishers:
        code = publisher.wait(timeout=30)
        output = publisher.output()
        assert code == 0, output
        assert not any(word in output for word in UNCLEAN), output
        assert int(re.search(r'published (\d+) messages', output).group(1)) > 0, output


def test_ros2_launch_ctrl_c(colcon_install, watcher, feeders, processes, tmp_path):
    """Ctrl-C of ``ros2 launch``: the node gets SIGINT from the terminal and from launch."""
    ros2 = Path(sys.executable).with_name('ros2')
    if not ros2.exists() and shutil.which('ros2') is None:
        pytest.skip('ros2 launch is not installed')
    pytest.importorskip('launch_ros')
    ros2 = ros2 if ros2.exists() else Path(shutil.which('ros2'))
    bag = tmp_path / 'launched_bag'
    launch_file = tmp_path / 'shutdown.launch.py'
    launch_file.write_text(f'''
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description():
    return LaunchDescription([Node(
        package='prr_dynamics_ros', executable='inverse_dynamics_node', name='launched',
        remappings=[('joint_states', {RATE_MAX!r})],
        parameters=[{{'record_bag': {str(bag)!r}}}], output='screen')])
''')
    run = Run('launched', RATE_MAX, bag,
              Process(colcon_install, str(ros2), ['launch', str(launch_file)],
                      tmp_path / 'launch.log', group=True))
    processes.append(run.process)
    watcher.wait_flowing(run)
    time.sleep(0.3)
    run.process.signal_group(signal.SIGINT)
    output = run.check()
    assert 'process has finished cleanly' in output, output


def test_a_bag_that_cannot_be_written_ends_the_node_with_one_line_and_exit_1(
        colcon_install, watcher, feeders, processes, tmp_path):
    """
    The recording's directory removed while the node runs: its bag cannot be written.

    The recording's next flush (every second) or, if SIGINT comes first,
    closing the bag finds it: one ERROR line (the recording stops, the node
    goes on) or one FATAL line at the close.  Either way the node still
    shuts its executor, itself and rclpy down, without a traceback, and
    exits 1: its bag is not complete.
    """
    run = Run.start(colcon_install, tmp_path, 'unclosable', feeders['1khz'], processes)
    watcher.wait_flowing(run)
    shutil.rmtree(run.bag)
    run.process.signal_group(signal.SIGINT)
    code = run.process.wait(timeout=30)
    output = run.process.output()
    assert code == 1, output
    assert 'Traceback' not in output, output
    said = [line for line in output.splitlines() if 'FATAL' in line or '[ERROR]' in line]
    assert len(said) == 1 and f'cannot write bag {run.bag}' in said[0], output
