"""
The node's recording when the node dies or the disk fills: what stays readable, and the node.

The installed node records while the installed ``trajectory_publisher`` (or
the test) publishes; it is then killed with SIGKILL, as the OOM killer does,
or its bag hits a file size limit (``RLIMIT_FSIZE``: the kernel refuses the
write with EFBIG, as a full disk does with ENOSPC).  The bags are read with
the installed ``process_bag`` and counted against an independent scan of the
file's bytes (:func:`bag_tools.complete_mcap_messages`).
"""

from __future__ import annotations

import shutil
import signal
import sqlite3
import sys
import tempfile
import time
from contextlib import closing
from pathlib import Path

from bag_tools import complete_mcap_messages, read_bag
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from node_harness import Peer, Process, run, start_node
import pytest
from rclpy.qos import QoSProfile
import yaml

NAMES = ['joint1', 'joint2', 'joint3']
#: The node's name and input here, so that no other node or test run on the machine's
#: DDS domain adds messages to the counts.
NODE = 'recording_test'
INPUT = f'/{NODE}/joint_states'
REMAP = ('-r', f'__node:={NODE}', '-r', f'joint_states:={INPUT}')
#: Runs a program with a file size limit (bytes, argv[1]) and SIGXFSZ ignored, so that a
#: write past the limit fails with EFBIG instead of killing the process.
FILE_SIZE_LIMIT = '''
import os, resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
os.execv(sys.argv[2], sys.argv[2:])
'''


def _wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(0.05)


def _mcap(bag: Path) -> Path:
    (mcap,) = bag.glob('*.mcap')
    return mcap


def _complete_states(bag: Path, topic: str = INPUT) -> int:
    """
    Count the JointState records that are complete in the bag's file, independently.

    mcap: a scan of the bytes; sqlite3: the rows sqlite itself reads in a
    copy of the .db3 and its journal (its last commit).
    """
    for mcap in bag.glob('*.mcap'):
        return len(complete_mcap_messages(mcap).get(topic, ()))
    (db3,) = bag.glob('*.db3')
    with tempfile.TemporaryDirectory() as holder:
        for source in bag.glob(db3.name + '*'):
            shutil.copyfile(source, Path(holder) / source.name)
        with closing(sqlite3.connect(Path(holder) / db3.name)) as connection:
            (count,), = connection.execute(
                'SELECT COUNT(*) FROM messages JOIN topics ON messages.topic_id = topics.id '
                'WHERE topics.name = ?', (topic,))
    return count


def _metadata_count(bag: Path, topic: str) -> int:
    """Return the count of ``topic`` in the bag's metadata.yaml (0 while it is absent)."""
    try:
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())
    except (OSError, yaml.YAMLError):
        return 0
    return next((t['message_count'] for t in info['rosbag2_bagfile_information'][
        'topics_with_message_count'] if t['topic_metadata']['name'] == topic), 0)


def test_sigkilled_recording_is_read_by_process_bag(colcon_install, processes, tmp_path):
    """The issue's case: the node killed after about 4 s; process_bag computes ≥ 90 %."""
    bag = tmp_path / 'killed'
    node = start_node(colcon_install, processes, tmp_path, '-p', f'record_bag:={bag}', *REMAP)
    publisher = Process(colcon_install, 'trajectory_publisher',
                        ['--ros-args', '-p', 'wait_for_subscribers:=1', '-r',
                         f'joint_states:={INPUT}'], tmp_path / 'pub.log')
    processes.append(publisher)
    _wait_for(lambda: 'publishing' in publisher.output(), 60, 'the publisher to start')
    time.sleep(4.0)
    node.popen.send_signal(signal.SIGKILL)
    assert node.wait() == -signal.SIGKILL
    assert publisher.stop() == 0
    # a loaded machine records fewer than 4000: the node keeps what it could handle
    complete = complete_mcap_messages(_mcap(bag)).get(INPUT, [])
    assert len(complete) > 200, (len(complete), node.output())
    output = tmp_path / 'offline'
    result = run(colcon_install, 'process_bag', [str(bag), str(output), '--topic', INPUT],
                 timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Traceback' not in result.stderr
    computed = len(read_bag(output)['/inverse_dynamics/torque'])
    assert computed >= 0.9 * len(complete), (computed, len(complete), result.stderr)


def _limited_node(colcon_install, processes: list, log_dir: Path, limit: int, *ros_args: str
                  ) -> Process:
    """Start the installed node with files limited to ``limit`` bytes (SIGXFSZ ignored)."""
    node = Process(colcon_install, sys.executable,
                   ['-c', FILE_SIZE_LIMIT, str(limit),
                    str(colcon_install.executable('inverse_dynamics_node')), '--ros-args',
                    *ros_args], log_dir / 'node.log')
    processes.append(node)
    return node


def _statuses(peer: Peer, received: list, timeout: float = 10.0) -> dict:
    count = len(received)
    peer.spin_until(lambda: len(received) > count, timeout, 'a /diagnostics message')
    return {status.name: status for status in received[-1].status}


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_write_failure_stops_the_recording_not_the_node(colcon_install, context, processes,
                                                        peers, tmp_path, storage):
    """The bag hits the file size limit: one ERROR, /diagnostics ERROR, outputs go on; exit 1."""
    bag = tmp_path / 'full'
    node = _limited_node(colcon_install, processes, tmp_path, 2_000_000,
                         '-p', f'record_bag:={bag}', '-p', f'record_storage:={storage}', *REMAP)
    peer = Peer(context, INPUT, f'/{NODE}')
    peers.append(peer)
    received: list[DiagnosticArray] = []
    peer.node.create_subscription(DiagnosticArray, '/diagnostics', received.append,
                                  QoSProfile(depth=10))
    peer.wait_connected()
    k0 = peer.prime(NAMES, 0)
    ks = list(range(k0, k0 + 4000))   # about 4 MB recorded: the limit is hit on the way
    # a flush of the first 300 before the limit, however fast the node records (sqlite3
    # commits each second: a limit hit within the first transaction would leave nothing)
    peer.send_samples(ks[:300], NAMES)

    def flushed() -> int:
        statuses = {s.name: s for s in received[-1].status} if received else {}
        status = statuses.get(f'{NODE}: recording')
        values = {v.key: v.value for v in status.values} if status else {}
        return int(values.get('Messages flushed', 0))

    # each sample is its input and five outputs at least
    peer.spin_until(lambda: flushed() >= 5 * 300, 30.0, 'a flush of the first 300 samples')
    peer.send_samples(ks[300:], NAMES)
    # sqlite3 writes at its next commit (each second): the failure may come after the samples
    _wait_for(lambda: '[ERROR]' in node.output(), 30, 'the recording to fail')
    errors = [line for line in node.output().splitlines() if '[ERROR]' in line]
    assert len(errors) == 1, node.output()
    failure = 'File too large' if storage == 'mcap' else 'disk I/O error'   # sqlite's EFBIG
    assert str(bag) in errors[0] and failure in errors[0], errors[0]
    status = _statuses(peer, received)[f'{NODE}: recording']
    assert status.level == DiagnosticStatus.ERROR and failure in status.message
    # still publishing after the failure: a sample sent now comes out
    later = ks[-1] + 1
    peer.send_samples([later], NAMES)
    assert node.stop() == 1   # its bag is not complete
    output = node.output()
    assert 'Traceback' not in output and 'FATAL' not in output, output
    assert len([line for line in output.splitlines() if '[ERROR]' in line]) == 1, output
    complete = _complete_states(bag)
    # sqlite3 keeps its last commit: the limit hits its -wal inside a second's transaction
    assert complete > (1000 if storage == 'mcap' else 100)
    offline = tmp_path / 'offline'
    result = run(colcon_install, 'process_bag', [str(bag), str(offline), '--topic', INPUT],
                 timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    computed = len(read_bag(offline)['/inverse_dynamics/torque'])
    assert computed >= 0.9 * complete, (computed, complete)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_sigkill_loses_nothing_that_was_flushed(colcon_install, context, processes, peers,
                                                tmp_path, storage):
    """
    Every sample processed before the last flush survives SIGKILL, and process_bag reads it.

    The test waits until metadata.yaml (rewritten at every flush, after
    the data) counts every sample sent, then kills the node: no wall-clock
    bound, only that a flush comes.
    """
    bag = tmp_path / 'killed'
    node = start_node(colcon_install, processes, tmp_path, '-p', f'record_bag:={bag}',
                      '-p', f'record_storage:={storage}', *REMAP)
    peer = Peer(context, INPUT, f'/{NODE}')
    peers.append(peer)
    peer.wait_connected()
    k0 = peer.prime(NAMES, 0)
    ks = list(range(k0, k0 + 1500))
    peer.send_samples(ks, NAMES)
    sent = ks[-1] + 1   # every input, the priming ones included
    _wait_for(lambda: _metadata_count(bag, INPUT) >= sent, 30,
              f'metadata.yaml to count the {sent} inputs (it counts '
              f'{_metadata_count(bag, INPUT)})')
    assert _metadata_count(bag, INPUT) == sent
    node.popen.send_signal(signal.SIGKILL)
    assert node.wait() == -signal.SIGKILL
    assert _complete_states(bag) == sent
    assert _complete_states(bag, f'/{NODE}/torque') == len(peer.stamps)
    offline = tmp_path / 'offline'
    result = run(colcon_install, 'process_bag', [str(bag), str(offline), '--topic', INPUT],
                 timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Traceback' not in result.stderr
    assert len(read_bag(offline)['/inverse_dynamics/torque']) == sent
    if storage == 'mcap':   # rosbags alone cannot open it; one line says what was read
        (line,) = [line for line in result.stderr.splitlines() if 'warning' in line]
        assert line.startswith('process_bag: warning: recovered ')
        assert 'killed.mcap has no summary or footer' in line


def test_without_rosbags_private_api_the_node_warns_and_records(colcon_install, context,
                                                                processes, peers, tmp_path):
    """PRR_DYNAMICS_FAST_BAGS=0: one WARN that a crash loses up to a MiB; the bag is whole."""
    bag = tmp_path / 'public'
    node = start_node(colcon_install, processes, tmp_path, '-p', f'record_bag:={bag}', *REMAP,
                      env={'PRR_DYNAMICS_FAST_BAGS': '0'})
    peer = Peer(context, INPUT, f'/{NODE}')
    peers.append(peer)
    peer.wait_connected()
    k0 = peer.prime(NAMES, 0)
    ks = list(range(k0, k0 + 200))
    peer.send_samples(ks, NAMES)
    assert (bag / 'metadata.yaml').is_file()   # kept current; the data waits for 1 MiB
    assert node.stop() == 0
    warnings = [line for line in node.output().splitlines() if '[WARN]' in line]
    assert len(warnings) == 1 and 'public rosbags API (PRR_DYNAMICS_FAST_BAGS=0)' in warnings[0]
    assert 'a crash loses up to the last MiB' in warnings[0]
    assert len(read_bag(bag)[INPUT]) == ks[-1] + 1 == _metadata_count(bag, INPUT)
