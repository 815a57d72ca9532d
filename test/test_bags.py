"""The codecs and bag I/O of prr_dynamics_ros.io against rosbags and rclpy, message by message."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

from bag_tools import (check_mcap_indexes, joint_state, JOINT_STATE, read_bag, serialize,
                       String, TYPESTORE, write_bag)
import numpy as np
from prr_dynamics_ros.io import bags, codecs, rosbags_fast
from prr_dynamics_ros.schema import Drop
import pytest
from rosbags.rosbag2 import Reader

NAMES = ['joint1', 'joint2', 'joint3']


def _mixed_messages() -> list[bytes]:
    """Return messages of many layouts: the fast path, other layouts, and drops."""
    rng = np.random.default_rng(7)
    raws = []
    for k in range(40):   # the common layout: permuted names, q and q̇
        q, qd = rng.normal(size=(2, 3))
        raws.append(serialize(joint_state(10**9 + k, ['joint3', 'joint1', 'joint2'], q, qd)))
    raws += [
        serialize(joint_state(5, NAMES, [1, 2, 3], [4, 5, 6], frame_id='base_link')),
        serialize(joint_state(6, ['extra', 'joint2', 'joint1', 'joint3'], [9, 2, 1, 3])),
        serialize(joint_state(7, NAMES, [1, 2, 3], effort=[7, 8, 9])),
        serialize(joint_state(8, ['joint1', 'joint2'], [1, 2], [3, 4])),            # missing
        serialize(joint_state(9, NAMES, [1, 2], [3, 4, 5])),                        # lengths
        serialize(joint_state(10, NAMES, [1, 2, 3], [3, 4])),                       # lengths
        serialize(joint_state(11, NAMES, [1, math.nan, 3], [1, 2, 3])),             # NaN
        serialize(joint_state(12, NAMES, [1, 2, 3], [1, math.inf, 3])),             # inf
        serialize(joint_state(13, ['joint3', 'joint1', 'joint2', 'x'], [3, 1, 2, math.nan])),
        b'\x00\x01\x00\x00\x01\x02',                                                 # garbage
        serialize(joint_state(14, ['joint1', 'joint2', 'joint1', 'joint3'], [1, 2, 9, 3])),
    ]
    for k in range(5):   # the common layout again, after the others
        raws.append(serialize(joint_state(2 * 10**9 + k, ['joint3', 'joint1', 'joint2'],
                                          [k, k, k], [k, k, k])))
    return raws


def _fields(states: bags.JointStates, frame_ids: list[str]) -> dict:
    return {'sec': states.sec, 'nanosec': states.nanosec, 'status': states.status,
            'position': states.position, 'velocity': states.velocity, 'effort': states.effort,
            'has_velocity': states.has_velocity,
            'frame': [frame_ids[f] if s != Drop.UNDECODABLE else None
                      for f, s in zip(states.frame, states.status)]}


def _rosbags_reference(raws: list[bytes]) -> dict:
    """Decode each message with the rosbags deserializer and apply the drop rules by hand."""
    count, nan = len(raws), np.full(3, np.nan)
    out = {'sec': np.zeros(count, np.int64), 'nanosec': np.zeros(count, np.int64),
           'status': np.full(count, Drop.UNDECODABLE, np.int8),
           'position': np.full((count, 3), np.nan), 'velocity': np.full((count, 3), np.nan),
           'effort': np.full((count, 3), np.nan), 'has_velocity': np.zeros(count, bool),
           'frame': [None] * count}
    for k, raw in enumerate(raws):
        try:
            message = TYPESTORE.deserialize_cdr(raw, JOINT_STATE)
        except Exception:   # whatever rosbags raises for bytes that are no JointState
            continue
        out['sec'][k], out['nanosec'][k] = message.header.stamp.sec, message.header.stamp.nanosec
        out['frame'][k] = message.header.frame_id
        names = list(message.name)
        if len(set(names)) != len(names):
            out['status'][k] = Drop.DUPLICATE_JOINT
            continue
        if any(name not in names for name in NAMES):
            out['status'][k] = Drop.MISSING_JOINT
            continue
        index = [names.index(name) for name in NAMES]
        if len(message.effort) == len(names):
            out['effort'][k] = message.effort[index]
        if len(message.position) != len(names) or len(message.velocity) not in (0, len(names)):
            out['status'][k] = Drop.MISMATCHED_LENGTHS
            continue
        out['position'][k] = message.position[index]
        has_velocity = len(message.velocity) > 0
        out['velocity'][k] = message.velocity[index] if has_velocity else nan
        out['has_velocity'][k] = has_velocity
        finite = np.isfinite(out['position'][k]).all() and (
            not has_velocity or np.isfinite(out['velocity'][k]).all())
        out['status'][k] = Drop.OK if finite else Drop.NOT_FINITE
    return out


@pytest.mark.parametrize('layouts', [bags.JointStateDecoder.MAX_LAYOUTS, 0])
def test_decoder_equals_rosbags_deserializer(layouts):
    """In blocks (and one by one, with no block layouts), as rosbags decodes each message."""
    raws = _mixed_messages()
    decoder = bags.JointStateDecoder(NAMES, TYPESTORE)
    decoder.MAX_LAYOUTS = layouts
    got = decoder.decode(raws)
    if layouts:
        assert decoder.fast >= 45 and decoder.fallback >= 1   # both paths were taken
    else:
        assert decoder.fast == 0 and decoder.fallback == len(raws)
    got_fields, expected = _fields(got, decoder.frame_ids), _rosbags_reference(raws)
    for name, value in expected.items():
        np.testing.assert_array_equal(got_fields[name], value, err_msg=name)


def test_decoder_values_and_drop_reasons():
    raws = _mixed_messages()
    states = bags.JointStateDecoder(NAMES, TYPESTORE).decode(raws)
    rosbags_messages = [TYPESTORE.deserialize_cdr(raw, JOINT_STATE) for raw in raws[:40]]
    for k, message in enumerate(rosbags_messages):   # message order joint3, joint1, joint2
        np.testing.assert_array_equal(states.position[k], message.position[[1, 2, 0]])
        np.testing.assert_array_equal(states.velocity[k], message.velocity[[1, 2, 0]])
        assert (states.sec[k], states.nanosec[k]) == (1, k)
    assert list(states.status[40:51]) == [
        Drop.OK, Drop.OK, Drop.OK, Drop.MISSING_JOINT, Drop.MISMATCHED_LENGTHS,
        Drop.MISMATCHED_LENGTHS, Drop.NOT_FINITE, Drop.NOT_FINITE, Drop.OK, Drop.UNDECODABLE,
        Drop.DUPLICATE_JOINT]
    np.testing.assert_array_equal(states.position[41], [1, 2, 3])   # extra joint ignored
    assert not states.has_velocity[41] and np.isnan(states.velocity[41]).all()
    np.testing.assert_array_equal(states.effort[42], [7, 8, 9])
    assert np.array_equal(states.position[-1], [4, 4, 4]) and states.status[-1] == Drop.OK


def test_decoder_reads_rclpy_serialized_messages():
    """Decode messages from rclpy: padding bytes uninitialised, trailing bytes added."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    raws, messages = [], []
    for k in range(6):
        message = JointState()
        message.header.stamp.sec, message.header.stamp.nanosec = 100 + k, 7 * k
        message.header.frame_id = 'x' * (k % 3)
        message.name = ['joint2', 'joint3', 'joint1', 'other'][:3 + k % 2]
        message.position = [0.1 * k, 0.2, 0.3, 0.4][:3 + k % 2]
        message.velocity = [1.0, 2.0, float(k), 4.0][:3 + k % 2] if k % 3 else []
        message.effort = [5.0, 6.0, 7.0, 8.0][:3 + k % 2]
        raws.append(serialize_message(message))
        messages.append(deserialize_message(raws[-1], JointState))
    decoder = bags.JointStateDecoder(NAMES, TYPESTORE)
    states = decoder.decode(raws)
    assert decoder.fallback == 0
    assert list(states.status) == [Drop.OK] * 6
    for k, message in enumerate(messages):
        order = [list(message.name).index(n) for n in NAMES]
        np.testing.assert_array_equal(states.position[k], np.array(message.position)[order])
        np.testing.assert_array_equal(states.effort[k], np.array(message.effort)[order])
        if message.velocity.tolist():
            np.testing.assert_array_equal(states.velocity[k], np.array(message.velocity)[order])
        assert states.has_velocity[k] == bool(len(message.velocity))
        assert decoder.frame_ids[states.frame[k]] == message.header.frame_id
        assert (states.sec[k], states.nanosec[k]) == (100 + k, 7 * k)


@pytest.mark.parametrize('dof', [1, 3, 7])
def test_encoders_equal_rosbags_and_rclpy(dof):
    """Block encodes and per-message packs of the layouts, byte for byte."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    rng = np.random.default_rng(dof)
    names = [f'j{i}' for i in range(dof)]
    count = 4
    sec, nanosec = 1_700_000_000 + np.arange(count), 999_999_990 + np.arange(count)
    q, qd, effort = rng.normal(size=(3, count, dof))
    matrices = rng.normal(size=(count, dof, dof))
    array_type = 'std_msgs/msg/Float64MultiArray'
    Array = TYPESTORE.types[array_type]
    Layout = TYPESTORE.types['std_msgs/msg/MultiArrayLayout']
    Dimension = TYPESTORE.types['std_msgs/msg/MultiArrayDimension']
    for frame_id in ('', 'base', 'frame_of_seven'):
        layout = codecs.joint_state_layout(frame_id, names, dof, dof, dof)
        states = layout.encode(count, {'header.stamp.sec': sec, 'header.stamp.nanosec': nanosec,
                                       'position': q, 'velocity': qd, 'effort': effort})
        for k in range(count):
            expected = joint_state(int(sec[k]) * 10**9 + int(nanosec[k]), names, q[k], qd[k],
                                   effort[k], frame_id)
            assert states[k].tobytes() == serialize(expected)
            assert layout.packer().pack(int(sec[k]), int(nanosec[k]), q[k].tolist(),
                                        qd[k].tolist(), effort[k].tolist()) == serialize(expected)
            message = deserialize_message(states[k].tobytes(), JointState)
            assert list(message.name) == names and message.header.frame_id == frame_id
            np.testing.assert_array_equal(message.effort, effort[k])
    layout = codecs.matrix_layout(dof, ('rows', 'cols'))
    encoded = layout.encode(count, {'data': matrices.reshape(count, dof * dof)})
    for k in range(count):
        expected = Array(layout=Layout(dim=[Dimension(label='rows', size=dof, stride=dof * dof),
                                            Dimension(label='cols', size=dof, stride=dof)],
                                       data_offset=0), data=matrices[k].ravel())
        assert encoded[k].tobytes() == serialize(expected, array_type)
        assert codecs.parse(codecs.FLOAT64_MULTI_ARRAY, serialize(expected, array_type)
                            ).fixed == layout.fixed
        message = deserialize_message(encoded[k].tobytes(), Float64MultiArray)
        np.testing.assert_array_equal(np.reshape(message.data, (dof, dof)), matrices[k])


def test_layouts_parse_both_byte_orders_as_rosbags_serializes():
    """A parsed layout reads back every field rosbags wrote, little- and big-endian."""
    rng = np.random.default_rng(5)
    for names, velocity, effort, frame_id in ((['a', 'bb', 'ccc'], 3, 0, 'base'),
                                              ([], 0, 2, ''), (['joint1'], 0, 1, 'xyz')):
        message = joint_state(-3 * 10**9 + 7, names, rng.normal(size=len(names)),
                              rng.normal(size=velocity), rng.normal(size=effort), frame_id)
        for little in (True, False):
            raw = bytes(TYPESTORE.serialize_cdr(message, JOINT_STATE, little_endian=little))
            layout = codecs.parse(codecs.JOINT_STATE, raw)
            assert (layout.size, layout.little) == (len(raw), little)
            assert layout.fixed['name'] == tuple(names)
            assert layout.fixed['header.frame_id'] == frame_id
            view = layout.view(np.frombuffer(raw * 2, np.uint8).reshape(2, -1).copy())
            assert view['header.stamp.sec'].tolist() == [message.header.stamp.sec] * 2
            for field in ('position', 'velocity', 'effort'):
                np.testing.assert_array_equal(view[field][1], getattr(message, field))
            values = layout.match(raw)
            assert values[layout.item('header.stamp.nanosec')] == 7
            assert list(values[layout.item('position')]) == list(message.position)


def _joint_messages(count, start=0, step=1000):
    return [(start + k * step, serialize(joint_state(start + k * step, NAMES, [k, 0, 0])))
            for k in range(count)]


@pytest.mark.parametrize('fast', [True, False])
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_reader_chunks_equal_rosbags(tmp_path, storage, fast):
    """Another topic interleaved; fast mcap uses the chunk reader, the others rosbags'."""
    other = [(500 + k * 1000, serialize(String(data='x' * k), 'std_msgs/msg/String'))
             for k in range(3000)]
    path = write_bag(tmp_path / 'bag', storage, {
        '/joint_states': (JOINT_STATE, _joint_messages(3000)),
        '/other': ('std_msgs/msg/String', other)})
    with bags.JointStateBag(path, '/joint_states', fast=fast) as bag:
        chunks = list(bag.chunks(700))
        assert bag.fast_read == (storage == 'mcap' and fast)
        assert bag.message_count == 3000
    times = np.concatenate([t for t, _ in chunks])
    raws = [raw for _, chunk in chunks for raw in chunk]
    expected = read_bag(path)['/joint_states']
    assert times.tolist() == [t for t, _, _ in expected]
    assert raws == [raw for _, raw, _ in expected]


def test_reader_falls_back_on_overlapping_mcap_chunks(tmp_path):
    """Messages written out of time order, so that mcap chunks overlap in time."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    path = tmp_path / 'bag'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/joint_states', JOINT_STATE, typestore=TYPESTORE)
        for time, raw in _joint_messages(20000, 0, 10) + _joint_messages(20000, 5, 10):
            writer.write(connection, time, raw)
    with bags.JointStateBag(path, '/joint_states') as bag:
        times = np.concatenate([t for t, _ in bag.chunks(5000)])
        assert not bag.fast_read
    assert times.tolist() == sorted(times.tolist()) and len(times) == 40000


def test_the_written_definitions_are_those_of_rosbags_jazzy_store():
    """bag_writer's table of its types' definitions and hashes, against rosbags' Jazzy store."""
    from prr_dynamics_ros.io.bag_writer import JAZZY_DEFINITIONS, message_definition
    from prr_dynamics_ros.schema import effort_types, EFFORT_OUTPUTS, output_types
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    written = {msgtype for _, msgtype in [*output_types(['torque']),
                                          *effort_types([out.name for out in EFFORT_OUTPUTS])]}
    assert written <= set(JAZZY_DEFINITIONS)
    for msgtype in [*JAZZY_DEFINITIONS, 'std_msgs/msg/String']:
        assert message_definition(msgtype) == (store.generate_msgdef(msgtype, ros_version=2)[0],
                                               store.hash_rihs01(msgtype)), msgtype


def test_a_bag_without_message_definitions_is_read_with_jazzy_types(tmp_path):
    """A sqlite3 bag without its message_definitions rows (as Humble's): Jazzy's types."""
    import sqlite3
    from rosbags.highlevel import AnyReader, AnyReaderError
    path = write_bag(tmp_path / 'bag', 'sqlite3',
                     {'/joint_states': (JOINT_STATE, _joint_messages(50))})
    with sqlite3.connect(path / 'bag.db3') as database:
        database.execute('DELETE FROM message_definitions')
    with pytest.raises(AnyReaderError, match='no type definitions'):
        AnyReader([path]).open()   # so the bag takes open_reader's second attempt
    with bags.JointStateBag(path, '/joint_states') as bag:
        assert bag.message_count == 50
        raws = [raw for _, chunk in bag.chunks(20) for raw in chunk]
        decoder = bag.decoder(NAMES)
        states = decoder.decode(raws)
        message = decoder.deserialize(raws[7])   # rosbags, with the types Jazzy's store gave
    assert (states.status == Drop.OK).all()
    np.testing.assert_array_equal(states.position[:, 0], np.arange(50))
    assert list(message.name) == NAMES and message.position[0] == 7


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_writer_output_reads_back_with_rosbags(tmp_path, storage):
    """Uniform blocks and message-by-message writes, fast and public paths, same bags."""
    names = ['a', 'b']
    count = 500
    log_time = 10**9 + np.arange(count) * 10**6
    copies = [serialize(joint_state(int(t), names, [k, -k])) for k, t in enumerate(log_time)]
    kept = np.ones(count, bool)
    kept[[150, 400]] = False
    frames = ['' if k < 250 else 'f' for k in range(kept.sum())]
    rng = np.random.default_rng(3)
    q, qd, torque = rng.normal(size=(3, kept.sum(), 2))
    mass = rng.normal(size=(kept.sum(), 2, 2))
    sec, nanosec = log_time[kept] // 10**9, log_time[kept] % 10**9
    written = {}
    for fast in (True, False):
        path = tmp_path / f'{storage}_{fast}'
        writer = bags.DynamicsBagWriter(path, names, ['torque'], '/in', storage=storage,
                                        fast=fast)
        assert writer.fast == fast
        writer.write(log_time[:100], copies[:100], np.ones(100, bool), sec[:100],
                     nanosec[:100], frames[:100], q[:100], qd[:100],
                     {'torque': torque[:100]}, mass[:100])   # uniform block
        rest = slice(100, None)
        writer.write(log_time[rest], copies[rest], kept[rest], sec[rest], nanosec[rest],
                     frames[rest], q[rest], qd[rest], {'torque': torque[rest]}, mass[rest])
        writer.close()
        topics = read_bag(path)
        assert [raw for _, raw, _ in topics['/in']] == copies
        out = topics['/inverse_dynamics/torque']
        assert [t for t, _, _ in out] == log_time[kept].tolist()
        np.testing.assert_array_equal([m.effort for _, _, m in out], torque)
        assert [m.header.frame_id for _, _, m in out] == frames
        np.testing.assert_array_equal(
            [m.data.reshape(2, 2) for _, _, m in topics['/inverse_dynamics/mass_matrix']], mass)
        if storage == 'mcap':
            assert check_mcap_indexes(path / f'{path.name}.mcap') == count + 2 * kept.sum()
        with Reader(path) as reader:
            written[fast] = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert written[True] == written[False]


def test_fast_path_probe_passes_with_the_pinned_rosbags():
    """The private API this package uses is there and round-trips (else it runs slowly)."""
    assert rosbags_fast.available(), rosbags_fast.status()
    assert rosbags_fast.status() == 'fast rosbags storage path'


#: A child that records, with an audit hook, every file and directory it creates or opens
#: for writing (outside __pycache__), while it runs CODE; prints them as JSON lines.
_WRITES = """
import json, os, sys
made = []
WRITE = os.O_WRONLY | os.O_RDWR | os.O_CREAT
def hook(event, args):
    if event in ('os.mkdir', 'tempfile.mkdtemp', 'tempfile.mkstemp'):
        made.append([event, os.fspath(args[0])])
    elif event == 'open' and isinstance(args[0], (str, bytes, os.PathLike)):
        mode, flags = args[1], args[2]
        writes = any(c in mode for c in 'wax+') if mode else bool(flags & WRITE)
        if writes and '__pycache__' not in os.fsdecode(args[0]):
            made.append([event, os.fsdecode(args[0])])
sys.addaudithook(hook)
{code}
print(json.dumps(made))
"""


def _writes(code: str, tmp: Path) -> list[list[str]]:
    """Run ``code`` in a fresh interpreter, temporary files under ``tmp``; return its writes."""
    env = dict(os.environ, TMPDIR=str(tmp))
    result = subprocess.run([sys.executable, '-c', _WRITES.format(code=code)], env=env,
                            capture_output=True, text=True, timeout=120, check=True)
    return json.loads(result.stdout.splitlines()[-1])


def test_importing_the_io_layer_writes_nothing(tmp_path):
    """The probe of the fast path is not run at import: no temporary bag, no file at all."""
    written = _writes('import prr_dynamics_ros.io.bags, prr_dynamics_ros.io.rosbags_fast',
                      tmp_path)
    assert written == []
    assert list(tmp_path.iterdir()) == []


def test_the_probe_runs_once_in_a_private_directory_it_removes(tmp_path):
    """The first available() probes in a temporary directory, removed after; then reused."""
    written = _writes('from prr_dynamics_ros.io import rosbags_fast\n'
                      'assert rosbags_fast.available() and rosbags_fast.available()\n'
                      'assert rosbags_fast.status() == "fast rosbags storage path"', tmp_path)
    made = [path for event, path in written if event == 'tempfile.mkdtemp']
    assert len(made) == 1 and Path(made[0]).parent == tmp_path
    assert all(Path(path).is_relative_to(tmp_path) for _, path in written), written
    assert list(tmp_path.iterdir()) == []


def test_no_private_rosbags_names_outside_the_adapter():
    """Only io/rosbags_fast.py imports rosbags' storage modules, reader module or type store."""
    private = re.compile(r'rosbags\.rosbag2\.(storage_|reader|writer|metadata)|typesys\.store'
                         r'|get_msgdef|deserialize_cdr_le|getsize_cdr')
    package = Path(bags.__file__).resolve().parents[1]
    found = [f'{path.relative_to(package)}:{number}'
             for path in sorted(package.rglob('*.py')) if path.name != 'rosbags_fast.py'
             for number, line in enumerate(path.read_text().splitlines(), 1)
             if private.search(line)]
    assert found == []
