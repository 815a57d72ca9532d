"""
Test helpers for the live node: start installed executables, talk to them with real rclpy.

Nothing here is mocked: the node runs as its own process (the executable
installed by ``colcon build``), DDS runs on loopback, and the test process
publishes and subscribes with rclpy in its own context.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import rclpy
from rclpy.client import Client
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from prr_dynamics_ros.core.model import RobotModel
from prr_dynamics_ros.params.files import read_parameters
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.core.robot.prr import report_trajectory

#: Stamp of trajectory time 0 [ns]: epoch-like, so float seconds would lose precision.
T0_NS = 1_700_000_000_000_000_000
#: 1 kHz samples.
DT_NS = 1_000_000
#: Seconds before :func:`call` sends an unanswered service request again.
RESEND = 3.0
TERMS = ('torque', 'inertia', 'coriolis', 'gravity')
#: The reference robot's parameters in the source tree.
CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'prr.yaml'


def ros_env(colcon_install: Any) -> dict[str, str]:
    """Environment of the sourced workspace plus the ROS networking variables of this run."""
    env = dict(colcon_install.env)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    return env


class Process:
    """An installed executable running in the background, its output in a log file."""

    def __init__(self, colcon_install: Any, name: str, args: Sequence[str], log: Path,
                 group: bool = False, env: dict[str, str] | None = None) -> None:
        """
        Start ``name`` (an installed executable, or a program's absolute path) with ``args``.

        With ``group`` it leads a process group of its own, so that
        :meth:`signal_group` reaches it as a terminal's Ctrl-C does; ``env``
        adds to the environment.
        """
        self.log_path = log
        self.group = group
        self._log = open(log, 'w', encoding='utf-8')
        self.popen = subprocess.Popen([str(colcon_install.executable(name)), *args],
                                      env={**ros_env(colcon_install), **(env or {})},
                                      stdout=self._log, stderr=subprocess.STDOUT,
                                      start_new_session=group)

    def output(self) -> str:
        """Everything the process printed so far."""
        return self.log_path.read_text(encoding='utf-8')

    def stop(self, sig: int = signal.SIGINT, timeout: float = 60.0) -> int:
        """Send ``sig`` and wait for the exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            return self.popen.wait(timeout=timeout)
        finally:
            self._log.close()

    def signal_group(self, sig: int = signal.SIGINT) -> None:
        """Send ``sig`` to the process group (as Ctrl-C in a terminal); needs ``group``."""
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:  # the group is gone: it has exited already
            pass

    def wait(self, timeout: float = 60.0) -> int:
        """Wait for the exit code."""
        try:
            return self.popen.wait(timeout=timeout)
        finally:
            self._log.close()

    def kill(self) -> None:
        """Kill the process if it still runs (test clean-up)."""
        if self.popen.poll() is None:
            if self.group:  # its children too (ros2 launch)
                os.killpg(self.popen.pid, signal.SIGKILL)
            else:
                self.popen.kill()
            self.popen.wait()
        self._log.close()


def start_node(colcon_install: Any, processes: list, log_dir: Path, *ros_args: str,
               name: str = 'inverse_dynamics_node', env: dict | None = None) -> 'Process':
    """Start the installed ``name`` with ``--ros-args *ros_args``; appended to ``processes``."""
    process = Process(colcon_install, name, ['--ros-args', *ros_args],
                      log_dir / f'{name}_{len(processes)}.log', env=env)
    processes.append(process)
    return process


def reference_model(**overrides: Any) -> RobotModel:
    """Load the reference PRR of ``config/prr.yaml`` with ``overrides`` (name: value)."""
    parameters = read_parameters(CONFIG)
    parameters.update(overrides)
    return load_robot(parameters)


def run(colcon_install: Any, name: str, args: Sequence[str], timeout: float = 30.0,
        env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run an installed executable to completion (``env`` adds to the environment)."""
    return subprocess.run([str(colcon_install.executable(name)), *args],
                          env={**ros_env(colcon_install), **(env or {})}, capture_output=True,
                          text=True, timeout=timeout)


def sample(k: int, amplitudes: Sequence[float] = (1.0, 1.0, 1.0)
           ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Stamp [ns] and exact q, q̇, q̈ of the report trajectory at sample ``k`` (1 kHz)."""
    q, qd, qdd = report_trajectory(k * DT_NS * 1e-9, amplitudes)
    return T0_NS + k * DT_NS, q, qd, qdd


def joint_state(stamp_ns: int, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float] = (), frame_id: str = 'base') -> JointState:
    """Build an rclpy JointState."""
    message = JointState(name=list(names), position=[float(x) for x in position],
                         velocity=[float(x) for x in velocity])
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    message.header.frame_id = frame_id
    return message


def report_states(ks: Sequence[int], names: Sequence[str]) -> list[JointState]:
    """Return the report trajectory's JointStates (stamp, q, q̇) at samples ``ks``."""
    return [joint_state(sample(k)[0], names, sample(k)[1], sample(k)[2]) for k in ks]


def stamp_ns(message: Any) -> int:
    """Header stamp of a message [ns]."""
    return message.header.stamp.sec * 10**9 + message.header.stamp.nanosec


def call(client: Client, executor: Executor, request: Any, timeout: float = 20.0,
         each: Callable[[], None] = lambda: None) -> Any:
    """
    Send ``request`` from ``client`` once its service is ready; return the response.

    ``each()`` runs between spins of ``executor`` (to keep input flowing during
    the call). A request not answered within ``RESEND`` s is sent again: Fast DDS
    drops a response when the node's response writer has not yet matched the
    client's response reader (the service discovery race of ros2/ros2#1253),
    which a loaded machine shows right after the node starts. The node's
    services are idempotent, so a repeated request changes nothing.
    """
    deadline = time.monotonic() + timeout
    name = client.service_name
    while not client.service_is_ready():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for service {name}')
        executor.spin_once(timeout_sec=0.01)
    futures = []
    while not any(future.done() for future in futures):
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for the answer of {name}'
                                 f' ({len(futures)} requests sent)')
        futures.append(client.call_async(request))
        resend = min(time.monotonic() + RESEND, deadline)
        while not any(future.done() for future in futures) and time.monotonic() < resend:
            each()
            executor.spin_once(timeout_sec=0.01)
    return next(future for future in futures if future.done()).result()


class Peer:
    """
    The test's side of the node: a publisher on its input, subscribers on every output.

    ``received[topic]`` lists the messages received on each output, in order;
    every input makes the node publish on all outputs in turn, so the mass
    matrices (which carry no header) line up with the JointState outputs.
    """

    def __init__(self, context: rclpy.Context, input_topic: str, namespace: str,
                 terms: Sequence[str] = TERMS,
                 matrices: Sequence[str] = ('mass_matrix',)) -> None:
        self.node = rclpy.create_node(f'test_peer_{os.getpid()}_{id(self)}', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=10000)
        self.publisher = self.node.create_publisher(JointState, input_topic, qos)
        self.topics = ([f'{namespace}/{term}' for term in terms]
                       + [f'{namespace}/{matrix}' for matrix in matrices])
        self.torque_topic = self.topics[0]
        self.received: dict[str, list[Any]] = {topic: [] for topic in self.topics}
        self.stamps: set[int] = set()
        self.subscriptions = [
            self.node.create_subscription(
                Float64MultiArray if topic.rsplit('/', 1)[1] in matrices else JointState, topic,
                self._receiver(topic), qos)
            for topic in self.topics]

    def _receiver(self, topic: str) -> Callable[[Any], None]:
        got = self.received[topic]
        if topic != self.torque_topic:
            return got.append

        def receive(message: Any) -> None:
            got.append(message)
            self.stamps.add(stamp_ns(message))
        return receive

    def spin_until(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        """Process callbacks until ``condition()``; fail after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f'timed out after {timeout} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, service_type, name: str, request, timeout: float = 20.0,
             each: Callable[[], None] = lambda: None):
        """Call service ``name`` of the node from this peer (:func:`call`); return the response."""
        client = self.node.create_client(service_type, name)
        try:
            return call(client, self.executor, request, timeout, each)
        finally:
            self.node.destroy_client(client)

    def wait_connected(self, timeout: float = 60.0) -> None:
        """Wait until the node has subscribed to the input and published every output."""
        self.spin_until(lambda: self.publisher.get_subscription_count() >= 1
                        and all(s.get_publisher_count() >= 1 for s in self.subscriptions),
                        timeout, 'the node to match the test topics')

    def _complete(self, stamps: Sequence[int]) -> bool:
        counts = {len(got) for got in self.received.values()}
        return len(counts) == 1 and self.stamps.issuperset(stamps)

    def wait_for_stamps(self, stamps: Sequence[int], timeout: float = 60.0) -> None:
        """Wait until outputs for all ``stamps`` arrived on every output topic."""
        self.spin_until(lambda: self._complete(stamps), timeout,
                        f'outputs for {len(stamps)} stamps on every output topic')

    def send(self, messages: Sequence[JointState], expected: Sequence[int],
             chunk: int = 50, timeout: float = 60.0) -> None:
        """
        Publish ``messages`` in chunks and wait for the outputs at the ``expected`` stamps.

        Waiting after each chunk keeps the node's input queue from overflowing
        whatever the machine's load: the stamps, not the wall clock, set the
        sample times.
        """
        expected = set(expected)
        for start in range(0, len(messages), chunk):
            block = messages[start:start + chunk]
            for message in block:
                self.publisher.publish(message)
            self.wait_for_stamps([stamp_ns(m) for m in block if stamp_ns(m) in expected],
                                 timeout)
        self.wait_for_stamps(sorted(expected), timeout)

    def send_samples(self, ks: Sequence[int], names: Sequence[str]) -> None:
        """:meth:`send` the report trajectory's samples ``ks`` and wait for all their outputs."""
        self.send(report_states(ks, names), [sample(k)[0] for k in ks])

    def outputs(self, stamp: int) -> dict[str, Any]:
        """Return the message on each output topic for input ``stamp`` (must be unique)."""
        torque = [i for i, m in enumerate(self.received[self.torque_topic])
                  if stamp_ns(m) == stamp]
        assert len(torque) == 1, f'{len(torque)} torque messages for stamp {stamp}'
        return {topic: got[torque[0]] for topic, got in self.received.items()}

    def prime(self, names: Sequence[str], first_k: int, velocities: bool = True,
              timeout: float = 60.0, each: Callable[[], None] = lambda: None) -> int:
        """
        Publish valid samples from ``first_k`` until outputs arrive; return the next k.

        Absorbs the moment right after discovery when DDS may not deliver yet;
        ``each`` runs before each sample.
        """
        k = first_k
        deadline = time.monotonic() + timeout
        while not self.stamps:
            if time.monotonic() > deadline:
                raise AssertionError('no output from the node')
            stamp, q, qd, _ = sample(k)
            each()
            self.publisher.publish(joint_state(stamp, names, q, qd if velocities else ()))
            k += 1
            self.executor.spin_once(timeout_sec=0.02)
        return k

    def destroy(self) -> None:
        """Destroy the test node."""
        self.executor.shutdown()
        self.node.destroy_node()
