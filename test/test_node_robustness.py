"""
The installed node under a flood of input and with failing callbacks, over real DDS.

A flood (``flood.py``: one publisher in its own process, as fast as rclpy
publishes, one message in ten bad) must leave the node's memory bounded (the
default executor queues one event per message, without a bound, unless the
node keeps up), count what it could not take as ``overload`` (in its summary
and on ``/diagnostics`` while the flood lasts), publish no NaN and leave a
readable bag.  Failing callbacks are injected into the real node through a
``sitecustomize`` on its PYTHONPATH: the node logs them, counts the samples
as ``internal error`` and goes on.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from node_harness import joint_state, Peer, ros_env, sample, start_node, stamp_ns
import numpy as np
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader

FLOOD = Path(__file__).resolve().parent / 'flood.py'
NAMES = ['joint1', 'joint2', 'joint3']
SUMMARY = re.compile(r'(\d+) samples published, (\d+) warming up, dropped: (none|\{[^}]*\})')
#: Messages of the flood: at the 10-35 k/s one Python publisher reaches, 10-30 s.
FLOODED = 400_000
#: RSS growth [MiB] allowed after the first third of the flood.  Unbounded, the executor's
#: queue grows by about 35 bytes per message the node cannot take (10 MiB over the last two
#: thirds of a 600 000-message flood, measured); bounded, by well under 1 MiB.  The node
#: before the backlog fails the diagnostics check below in any case (no overload reason).
GROWTH = 8.0


def rss_mib(pid: int) -> float:
    """Return the resident set size of process ``pid`` [MiB]."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    raise AssertionError(f'no VmRSS for process {pid}')


def overload(status) -> int:
    """Return the overload drops a node's ``outputs`` status reports."""
    return int({kv.key: kv.value for kv in status.values}['Dropped: overload'])


def test_flood_keeps_memory_bounded_and_counts_the_overload(colcon_install, context, processes,
                                                            peers, tmp_path):
    bag = tmp_path / 'flooded'
    node = start_node(colcon_install, processes, tmp_path, '-r', '__node:=flooded',
                      '-r', 'joint_states:=/flooded_in', '-p', f'record_bag:={bag}')
    peer = Peer(context, '/flooded_in', '/flooded')
    peers.append(peer)
    reports: list = []
    peer.node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: reports.extend(s for s in m.status if s.name == 'flooded: outputs'),
        QoSProfile(depth=100))
    peer.wait_connected()
    peer.prime(NAMES, 0)
    flood = subprocess.Popen([sys.executable, str(FLOOD), '--topic', '/flooded_in',
                              '--count', str(FLOODED)], env=ros_env(colcon_install),
                             stdout=subprocess.PIPE, text=True)
    processes.append(flood)
    assert flood.stdout.readline().strip() == 'ready'
    # RSS by messages sent would need the flood's count; by time it is sampled densely, and
    # judged by the share of the flood (its third) that had passed, not by seconds
    samples = []
    while flood.poll() is None:
        samples.append(rss_mib(node.popen.pid))
        peer.executor.spin_once(timeout_sec=0.25)
    sent = json.loads(flood.stdout.read().splitlines()[-1])
    assert sent['sent'] == FLOODED
    during = list(reports)   # the diagnostics that arrived while the flood lasted
    assert node.popen.poll() is None, node.output()
    third = samples[len(samples) // 3]
    assert max(samples[len(samples) // 3:]) - third <= GROWTH, samples
    # the overload is reported while it happens, not after the backlog has drained
    assert during and max(overload(s) for s in during) > 0, [overload(s) for s in during]
    # the node still answers: samples after the flood (and a restart) get their outputs
    peer.stamps.clear()
    peer.prime(NAMES, 10**6)
    assert node.stop() == 0
    output = node.output()
    assert 'Traceback' not in output
    summary = SUMMARY.search(output)
    reasons = ast.literal_eval(summary.group(3))
    assert reasons['overload'] > 0
    assert reasons['NaN or inf value'] > 0 and reasons['mismatched array lengths'] > 0
    with AnyReader([bag]) as reader:
        torque = [c for c in reader.connections if c.topic == '/flooded/torque']
        assert torque[0].msgcount == int(summary.group(1))
        for connection, _, data in reader.messages(connections=torque):
            effort = reader.deserialize(data, connection.msgtype).effort
            assert np.all(np.isfinite(effort))


FAULTS = '''
"""Faults injected into the node under test: a failing pipeline sample, a failing callback."""
from prr_dynamics_ros.core import live
from prr_dynamics_ros.ros import wrench_input

_process = live.LivePipeline.process


def process(self, stamp_ns, *args, **kwargs):
    if stamp_ns // 1_000_000 % 10 == 7:
        raise ZeroDivisionError('injected into every tenth sample')
    return _process(self, stamp_ns, *args, **kwargs)


def on_wrench(self, message):
    raise KeyError('injected into the wrench callback')


live.LivePipeline.process = process
wrench_input.WrenchInput._on_wrench = on_wrench
'''


def test_unexpected_exceptions_are_logged_counted_and_the_node_goes_on(
        colcon_install, context, processes, peers, tmp_path):
    faults = tmp_path / 'faults'
    faults.mkdir()
    (faults / 'sitecustomize.py').write_text(FAULTS)
    env = {'PYTHONPATH': os.pathsep.join([str(faults), ros_env(colcon_install)['PYTHONPATH']])}
    node = start_node(colcon_install, processes, tmp_path, '-r', '__node:=faulty',
                      '-r', 'joint_states:=/faulty_in', '-p', 'warn_throttle_period:=600.0',
                      '-p', 'estimator:=finite_difference', env=env)
    peer = Peer(context, '/faulty_in', '/faulty')
    peers.append(peer)
    wrenches = peer.node.create_publisher(WrenchStamped, '/faulty/tool_wrench',
                                          QoSProfile(depth=10))
    peer.wait_connected()
    peer.spin_until(lambda: wrenches.get_subscription_count() >= 1, 20, 'the wrench input')
    k = peer.prime(NAMES, 1)
    for _ in range(3):
        wrenches.publish(WrenchStamped())

    def message(j: int):
        return joint_state(sample(j)[0], NAMES, *sample(j)[1:3])

    # four samples that do not fail leave the estimators warm, whatever prime's last ones did
    settle = k + 18 - k % 10
    peer.send([message(j) for j in range(settle, settle + 4)], [sample(settle + 3)[0]])
    messages = [message(j) for j in range(settle + 4, settle + 504)]
    failing = {stamp_ns(m) for m in messages if stamp_ns(m) // 1_000_000 % 10 == 7}
    assert len(failing) == 50
    kept = [stamp_ns(m) for m in messages if stamp_ns(m) not in failing]
    # after each failure the estimators restart: 2 samples warm them up again
    published = [s for s in kept if s - 10**6 not in failing and s - 2 * 10**6 not in failing]
    peer.send(messages, published)
    peer.spin_until(lambda: 'injected into the wrench callback' in node.output(), 20,
                    'the wrench callback failure logged')
    assert not peer.stamps & failing
    assert node.stop() == 0
    output = node.output()
    assert 'Traceback' not in output, output
    lines = [line for line in output.splitlines() if 'injected' in line]
    # once each (throttled): the sample with its type, message and place, the callback too
    assert len(lines) == 2, lines
    assert re.search(r'internal error: unexpected ZeroDivisionError: injected into every '
                     r'tenth sample \(at .*sitecustomize\.py:\d+\)', output), lines
    assert re.search(r'unexpected KeyError: .injected into the wrench callback. \(at '
                     r'.*sitecustomize\.py:\d+\) in the .*tool_wrench callback', output), lines
    reasons = ast.literal_eval(SUMMARY.search(output).group(3))
    assert reasons['internal error'] >= 50 and set(reasons) == {'internal error'}
