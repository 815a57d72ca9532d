"""
Test helpers: bags written message by message with rosbags, read back with rosbags.

These use only the rosbags serializer, reader and writer (never the fast
paths of :mod:`prr_dynamics_ros.io.bags`), so they are independent of the code
under test.
"""

from __future__ import annotations

import hashlib
import os
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from prr_dynamics_ros.core.robot.prr import report_trajectory

REPO = Path(__file__).resolve().parent.parent
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = 'sensor_msgs/msg/JointState'
JointState = TYPESTORE.types[JOINT_STATE]
Header = TYPESTORE.types['std_msgs/msg/Header']
Time = TYPESTORE.types['builtin_interfaces/msg/Time']
String = TYPESTORE.types['std_msgs/msg/String']
#: Epoch-like start of the stamps: float seconds would lose the µs (tests relative times).
T0_NS = 1_700_000_000_123_000_000
#: Model joint names and the permuted order the messages carry them in.
MODEL_NAMES = ['joint1', 'joint2', 'joint3']
ORDER = [2, 0, 1]


def joint_state(stamp_ns: int, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float] = (), effort: Sequence[float] = (),
                frame_id: str = '') -> Any:
    """Build a rosbags JointState message."""
    return JointState(header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                    frame_id=frame_id),
                      name=list(names), position=np.array(position, float),
                      velocity=np.array(velocity, float), effort=np.array(effort, float))


def serialize(message: Any, msgtype: str = JOINT_STATE) -> bytes:
    """Serialize with rosbags (CDR)."""
    return bytes(TYPESTORE.serialize_cdr(message, msgtype))


@dataclass
class Trajectory:
    """Samples of the report trajectory as recorded: stamps [ns] and exact q, q̇, q̈."""

    stamp_ns: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


def trajectory(seconds: float = 3.0, rate: float = 1000.0) -> Trajectory:
    """Return the report trajectory sampled at ``rate`` Hz for ``seconds``, stamps from T0_NS."""
    count = int(round(seconds * rate))
    offsets = np.arange(count) * int(round(1e9 / rate))
    q, qd, qdd = report_trajectory(offsets * 1e-9)
    return Trajectory(T0_NS + offsets, q, qd, qdd)


def trajectory_messages(samples: Trajectory, velocity: bool = True) -> list[tuple[int, bytes]]:
    """Return (log time, raw) of JointState messages, joints in the permuted ORDER."""
    names = [MODEL_NAMES[i] for i in ORDER]
    return [(int(stamp) + 50_000,
             serialize(joint_state(int(stamp), names, q[ORDER], qd[ORDER] if velocity else ())))
            for stamp, q, qd in zip(samples.stamp_ns, samples.q, samples.qd)]


def write_bag(path: Path, storage: str, topics: dict[str, tuple[str, list[tuple[int, bytes]]]]
              ) -> Path:
    """Write a rosbag2 bag: topic -> (msgtype, [(log time, raw)]), messages in time order."""
    with Writer(path, version=9, storage_plugin=StoragePlugin[storage.upper()]) as writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=TYPESTORE)
                       for topic, (msgtype, _) in topics.items()}
        merged = sorted((time, topic, raw) for topic, (_, messages) in topics.items()
                        for time, raw in messages)
        for time, topic, raw in merged:
            writer.write(connections[topic], time, raw)
    return path


def long_trajectory_bag(path: Path, seconds: float) -> Path:
    """
    Write an mcap bag of the report trajectory at 1 kHz, fast, for runs to interrupt.

    The messages are encoded in one block by the package's codec (checked
    against rosbags in test_bags.py): these bags give a run its length,
    their content is not what such tests check.
    """
    from prr_dynamics_ros.io import codecs

    samples = trajectory(seconds)
    layout = codecs.joint_state_layout('', MODEL_NAMES, 3, 3, 0)
    block = layout.encode(len(samples.q), {'header.stamp.sec': samples.stamp_ns // 10**9,
                                           'header.stamp.nanosec': samples.stamp_ns % 10**9,
                                           'position': samples.q, 'velocity': samples.qd})
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/joint_states', JOINT_STATE, typestore=TYPESTORE)
        for stamp, row in zip(samples.stamp_ns.tolist(), block):
            writer.write(connection, stamp, row.tobytes())
    return path


def read_bag(path: Path) -> dict[str, list[tuple[int, bytes, Any]]]:
    """Read every message with rosbags: topic -> [(log time, raw, deserialized)]."""
    topics: dict[str, list[tuple[int, bytes, Any]]] = {}
    with AnyReader([path]) as reader:
        for connection, time, raw in reader.messages():
            topics.setdefault(connection.topic, []).append(
                (time, bytes(raw), reader.deserialize(raw, connection.msgtype)))
    return topics


def tree_hash(path: Path) -> str:
    """Hash of every file (names and bytes) under ``path`` (or of the file itself)."""
    digest = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob('*') if p.is_file())
    for file in files:
        digest.update(str(file.relative_to(path.parent)).encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()


def run_tool(module: str, *args: str | os.PathLike, executable: Path | None = None,
             env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m prr_dynamics_ros.tools.<module>`` (or an installed executable)."""
    command = [str(executable)] if executable else [sys.executable, '-m',
                                                    f'prr_dynamics_ros.tools.{module}']
    if env is None:
        env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND='Agg')
    return subprocess.run([*command, *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=120)


def run_on_terminal(*args: str | os.PathLike) -> bytes:
    """
    Run ``python -m prr_dynamics_ros.tools.process_bag`` on a pseudo-terminal; return its output.

    The terminal (100 columns) is the child's stdout and stderr, as in a
    shell; the child must exit 0.
    """
    import fcntl
    import pty
    import termios
    env = dict(os.environ, PYTHONPATH=str(REPO))
    pid, fd = pty.fork()
    if pid == 0:   # the child: exec at once
        os.execve(sys.executable, [sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag',
                                   *map(str, args)], env)
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack('HHHH', 24, 100, 0, 0))
    output = b''
    while True:
        try:
            chunk = os.read(fd, 65536)
        except OSError:   # EIO once the child has exited
            break
        if not chunk:
            break
        output += chunk
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 0, output
    return output


def stamp_ns(message: Any) -> int:
    """Header stamp of a deserialized message in ns."""
    return message.header.stamp.sec * 10**9 + message.header.stamp.nanosec


def check_mcap_indexes(path: Path) -> int:
    """
    Check an mcap file's chunk and message indexes against its records; return messages.

    Every message index entry must point at a message record of its channel
    and log time, and every message record must be indexed once (readers
    such as ros2 bag seek through these indexes; rosbags scans chunks).
    """
    data = path.read_bytes()
    assert data[:8] == data[-8:] == b'\x89MCAP0\r\n'
    summary_start = struct.unpack_from('<Q', data, len(data) - 28)[0]   # in the footer
    pos, chunks = summary_start, []
    while data[pos] != 0x02:
        opcode, length = struct.unpack_from('<BQ', data, pos)
        if opcode == 0x08:
            start, end, offset, size = struct.unpack_from('<QQQQ', data, pos + 9)
            chunks.append((start, end, offset, size))
        pos += 9 + length
    assert chunks
    total = 0
    for start, end, offset, size in chunks:
        assert data[offset] == 0x06
        body = offset + 9
        _, _, raw_size, _ = struct.unpack_from('<QQQI', data, body)
        assert struct.unpack_from('<I', data, body + 28)[0] == 0   # no compression
        records = body + 32 + 8
        messages = {}
        cursor = records
        while cursor < records + raw_size:
            opcode, length = struct.unpack_from('<BQ', data, cursor)
            if opcode == 0x05:
                channel, _, log_time = struct.unpack_from('<HIQ', data, cursor + 9)
                assert start <= log_time <= end
                messages[cursor - records] = (channel, log_time)
            cursor += 9 + length
        assert cursor == records + raw_size
        indexed = {}
        cursor = offset + 9 + struct.unpack_from('<Q', data, offset + 1)[0]
        while data[cursor] == 0x07:
            length = struct.unpack_from('<Q', data, cursor + 1)[0]
            channel, entries = struct.unpack_from('<HI', data, cursor + 9)
            for k in range(entries // 16):
                log_time, where = struct.unpack_from('<QQ', data, cursor + 15 + 16 * k)
                assert where not in indexed
                indexed[where] = (channel, log_time)
            cursor += 9 + length
        assert indexed == messages
        total += len(messages)
    return total


def complete_mcap_messages(path: Path) -> dict[str, list[int]]:
    """
    Log times of the complete message records of an mcap file, by topic, in file order.

    What a stream read of the bytes finds, whether the file was closed or
    cut short: message records at the top level and in uncompressed chunks,
    also the complete ones at the start of a chunk that is cut short.  Stops
    at the data end record (the summary follows it).  Written from the mcap
    specification, independent of the package's reader.
    """
    data = path.read_bytes()
    assert data[:8] == b'\x89MCAP0\r\n'
    topics: dict[int, str] = {}
    found: list[tuple[int, int]] = []

    def walk(pos: int, end: int) -> bool:
        while pos + 9 <= end:
            opcode, length = struct.unpack_from('<BQ', data, pos)
            body, stop = pos + 9, pos + 9 + length
            if opcode == 0x06 and body + 40 <= end:   # a chunk: its records, as far as present
                raw_size, = struct.unpack_from('<Q', data, body + 16)
                assert struct.unpack_from('<I', data, body + 28)[0] == 0   # no compression
                records = body + 40
                walk(records, min(records + raw_size, end))
            elif stop > end or opcode == 0x0F:
                return False
            elif opcode == 0x04:
                channel, _, size = struct.unpack_from('<HHI', data, body)
                topics[channel] = data[body + 8:body + 8 + size].decode()
            elif opcode == 0x05:
                channel, _, log_time = struct.unpack_from('<HIQ', data, body)
                found.append((channel, log_time))
            pos = stop
        return True

    walk(8, len(data))
    by_topic: dict[str, list[int]] = {}
    for channel, log_time in found:
        by_topic.setdefault(topics[channel], []).append(log_time)
    return by_topic
