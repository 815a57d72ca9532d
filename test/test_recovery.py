"""
Recordings that were not closed: read up to their last complete record, and repaired.

The bags are complete rosbag2 bags written by rosbags, then damaged as a
killed recorder leaves them: metadata.yaml gone, the mcap file cut at every
kind of place (inside the header, a chunk, a message index, the summary),
zeros after it (a power cut).  What is read back is checked against rosbags'
reading of the complete file (the same messages, in order) and against an
independent count of the complete records in the damaged file
(:func:`bag_tools.complete_mcap_messages`).
"""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

from bag_tools import (complete_mcap_messages, JOINT_STATE, read_bag, REPO, run_tool, serialize,
                       String, trajectory, trajectory_messages, tree_hash, write_bag)
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from prr_dynamics_ros.io import bags, mcap_recovery

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STRING = 'std_msgs/msg/String'


def _topics(samples) -> dict:
    """Return a node-like recording: JointState at 1 kHz, a 5 kB String beside every 10th."""
    states = trajectory_messages(samples)
    notes = [(time + 1, serialize(String(data=f'note {k} ' + 'x' * 5000), STRING))
             for k, (time, _) in enumerate(states[::10])]
    return {'/joint_states': (JOINT_STATE, states), '/note': (STRING, notes)}


@pytest.fixture(scope='module')
def recording(tmp_path_factory) -> Path:
    """Write a complete mcap bag of 4 s (three chunks), messages at distinct log times."""
    return write_bag(tmp_path_factory.mktemp('recording') / 'rec', 'mcap',
                     _topics(trajectory(4.0)))


def _zstd_bag(path: Path, topics: dict) -> Path:
    """Write ``topics`` as rosbags does with storage (chunk) compression, zstd."""
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=TYPESTORE)
                       for topic, (msgtype, _) in topics.items()}
        for time, topic, raw in sorted((time, topic, raw) for topic, (_, messages)
                                       in topics.items() for time, raw in messages):
            writer.write(connections[topic], time, raw)
    return path


def _messages(path) -> list[tuple[str, int, bytes]]:
    """Every message (topic, log time, raw) as rosbags reads ``path``, in log-time order."""
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def _mcap(bag: Path) -> Path:
    (mcap,) = bag.glob('*.mcap')
    return mcap


def _record_offsets(data: bytes) -> list[int]:
    """Start of every top-level record of a complete mcap file (after the magic)."""
    offsets, pos = [], 8
    while pos < len(data) - 8:
        offsets.append(pos)
        pos += 9 + struct.unpack_from('<Q', data, pos + 1)[0]
    return offsets


def test_scan_of_complete_files_agrees_with_rosbags(recording, tmp_path):
    """Counts, times and every message of the view equal rosbags' reading of the file."""
    compressed = _zstd_bag(tmp_path / 'zstd', _topics(trajectory(1.5)))
    for bag in (recording, compressed):
        mcap = _mcap(bag)
        found = mcap_recovery.scan(mcap)
        expected = _messages(bag)
        with AnyReader([bag]) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
        assert found.closed and found.reason is None and found.counts == counts
        assert found.first_ns == min(t for _, t, _ in expected)
        assert found.last_ns == max(t for _, t, _ in expected)
        assert _messages(found.path_view()) == expected
    assert {topic: len(times) for topic, times in complete_mcap_messages(
        _mcap(recording)).items()} == mcap_recovery.scan(_mcap(recording)).counts


def test_cut_short_mcap_read_up_to_its_last_complete_record(recording, tmp_path):
    """Cut at and around every record boundary and inside records: the complete prefix."""
    data = _mcap(recording).read_bytes()
    full = _messages(recording)
    offsets = _record_offsets(data)
    cuts = sorted({max(9, min(len(data) - 1, offset + delta)) for offset in offsets
                   for delta in (-1, 0, 1, 40, 5000)})
    assert len(offsets) > 20 and data[offsets[1]] == 0x06   # chunks, indexes, summary
    data_end = next(o for o in offsets if data[o] == 0x0F)
    cut_file = tmp_path / 'cut.mcap'
    partial = 0
    for cut in cuts:
        cut_file.write_bytes(data[:cut])
        if cut < offsets[1]:   # inside the header record: not an mcap file yet
            with pytest.raises(ValueError, match='mcap'):
                mcap_recovery.scan(cut_file)
            continue
        found = mcap_recovery.scan(cut_file)
        complete = complete_mcap_messages(cut_file)
        assert found.counts == {t: len(v) for t, v in complete.items() if v}, cut
        assert found.end <= cut and found.closed == (cut >= data_end + 9)
        assert (found.reason is None) == found.closed, cut
        got = _messages(found.path_view()) if found.messages else []
        for topic in ('/joint_states', '/note'):
            mine = [m for m in got if m[0] == topic]
            assert mine == [m for m in full if m[0] == topic][:len(mine)], cut
            assert len(mine) == len(complete.get(topic, ())), cut
        partial += found.partial
    assert partial > 0   # some cuts fell inside a chunk, whose complete records were read


def test_zeros_after_the_records_and_a_bad_checksum(recording, tmp_path):
    """A power cut leaves zeros; a chunk's CRC that does not match: both stop the scan."""
    data = _mcap(recording).read_bytes()
    offsets = _record_offsets(data)
    data_end = next(o for o in offsets if data[o] == 0x0F)
    zeros = tmp_path / 'zeros.mcap'
    zeros.write_bytes(data[:data_end] + bytes(8192))
    found = mcap_recovery.scan(zeros)
    assert found.reason == 'bytes that are no record (opcode 0x00)' and found.end == data_end
    assert _messages(found.path_view()) == _messages(recording)
    second = [o for o in offsets if data[o] == 0x06][1]
    damaged = bytearray(data[:data_end])
    damaged[second + 9 + 24:second + 9 + 28] = struct.pack('<I', 12345)   # a wrong CRC
    bad_crc = tmp_path / 'crc.mcap'
    bad_crc.write_bytes(bytes(damaged))
    found = mcap_recovery.scan(bad_crc)
    assert found.end == second and 'checksum' in found.reason
    first = _messages(found.path_view())
    assert len(first) == found.messages and first == _messages(recording)[:len(first)]
    bad_crc.write_bytes(data[:second])   # the first chunk alone: the same messages
    assert mcap_recovery.scan(bad_crc).counts == found.counts


def test_compressed_chunk_cut_short(tmp_path):
    """A zstd chunk cut short cannot be read in part: the chunks before it are."""
    bag = _zstd_bag(tmp_path / 'zstd', _topics(trajectory(3.0)))
    data = _mcap(bag).read_bytes()
    chunks = [o for o in _record_offsets(data) if data[o] == 0x06]
    assert len(chunks) >= 2
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:chunks[1] + 100])
    found = mcap_recovery.scan(cut)
    assert found.end == chunks[1] and found.reason == 'a compressed chunk record cut short'
    first = _messages(found.path_view())
    assert first and first == _messages(bag)[:len(first)]


def _broken(recording: Path, tmp_path: Path, keep: float) -> Path:
    """Copy the recording without metadata.yaml, its mcap cut to ``keep`` of its size."""
    bag = tmp_path / 'broken'
    shutil.copytree(recording, bag)
    (bag / 'metadata.yaml').unlink()
    mcap = _mcap(bag)
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * keep)])
    return bag


def test_open_reader_says_what_it_recovered(recording, tmp_path):
    bag = _broken(recording, tmp_path, 0.6)
    reader, recovery = bags.open_reader(bag)
    try:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    finally:
        reader.close()
    assert recovery is not None and recovery.messages == len(got) > 0
    assert got == _messages(recording)[:len(got)]
    line = recovery.line()
    assert line.startswith(f'recovered {len(got)} messages of the incomplete bag ')
    assert 'no metadata.yaml' in line and 'rec.mcap has no summary or footer' in line
    assert f'up to byte {recovery_end(bag):,} of ' in line and 'before a chunk record' in line
    assert f'{got[-1][1] // 10**9}.{got[-1][1] % 10**9:09d} s' in line
    # metadata.yaml kept (the node writes it early): only the mcap lacks its summary
    (bag / 'metadata.yaml').write_bytes((recording / 'metadata.yaml').read_bytes())
    reader, recovery = bags.open_reader(bag)
    reader.close()
    assert recovery.lacks == ('rec.mcap has no summary or footer',)
    assert recovery.messages == len(got)
    # a complete mcap file without metadata.yaml, and a sqlite3 bag without it
    whole = _broken(recording, tmp_path / 'whole', 1.0)
    reader, recovery = bags.open_reader(whole)
    reader.close()
    assert recovery.messages == len(_messages(recording)) and 'complete' in recovery.line()
    sqlite = write_bag(tmp_path / 'sq', 'sqlite3', _topics(trajectory(0.3)))
    (sqlite / 'metadata.yaml').unlink()
    reader, recovery = bags.open_reader(sqlite)
    reader.close()
    assert recovery.messages == 330 and 'last commit' in recovery.line()
    # a bag complete as it is: nothing recovered
    reader, recovery = bags.open_reader(recording)
    reader.close()
    assert recovery is None


def recovery_end(bag: Path) -> int:
    """Where the scan of the bag's mcap stops."""
    return mcap_recovery.scan(_mcap(bag)).end


def test_open_reader_refuses_what_is_no_recording(recording, tmp_path):
    two = _broken(recording, tmp_path, 0.5)
    shutil.copy(_mcap(two), two / 'other.mcap')
    with pytest.raises(bags.BagError, match='2 storage files'):
        bags.open_reader(two)
    header = _broken(recording, tmp_path / 'h', 1.0)
    _mcap(header).write_bytes(_mcap(recording).read_bytes()[:20])
    with pytest.raises(bags.BagError, match='cannot read bag .*header'):
        bags.open_reader(header)
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(bags.BagError, match='cannot read bag'):
        bags.open_reader(empty)


def test_process_bag_computes_every_complete_sample_of_a_cut_bag(recording, tmp_path):
    """The outputs equal those of the bag of exactly the complete messages, plus one line."""
    bag = _broken(recording, tmp_path, 0.7)
    complete = complete_mcap_messages(_mcap(bag))['/joint_states']
    result = run_tool('process_bag', bag, tmp_path / 'out')
    assert result.returncode == 0, result.stderr
    warnings = result.stderr.splitlines()
    assert len(warnings) == 1 and warnings[0].startswith(
        "process_bag: warning: recovered "), result.stderr
    assert 'Traceback' not in result.stderr
    prefix = _messages(recording)[:len(complete) * 11 // 10 + 1]
    states = [(t, raw) for topic, t, raw in prefix if topic == '/joint_states']
    assert [t for t, _ in states[:len(complete)]] == complete
    reference = write_bag(tmp_path / 'reference', 'mcap',
                          {'/joint_states': (JOINT_STATE, states[:len(complete)])})
    assert run_tool('process_bag', reference, tmp_path / 'ref_out').returncode == 0
    out, ref = read_bag(tmp_path / 'out'), read_bag(tmp_path / 'ref_out')
    assert len(out['/inverse_dynamics/torque']) == len(complete)
    for topic in ref:
        assert [raw for _, raw, _ in out[topic]] == [raw for _, raw, _ in ref[topic]], topic
    # plot_dynamics reads a process_bag output that was cut short, saying so once
    cut_out = _broken(tmp_path / 'out', tmp_path / 'cut_out', 0.8)
    result = run_tool('plot_dynamics', cut_out, '-o', tmp_path / 'plot.png')
    assert result.returncode == 0, result.stderr
    assert [line.split(':')[1] for line in result.stderr.splitlines()] == [' warning']
    assert (tmp_path / 'plot.png').stat().st_size > 10_000


def test_many_bags_one_of_them_cut(recording, tmp_path):
    """
    process_bag --output-dir: the cut bag is done too, with one warning line naming it.

    Without metadata.yaml its directory is no bag directory: the search finds its mcap file
    (named by its stem).
    """
    inputs = tmp_path / 'inputs'
    inputs.mkdir()
    shutil.copytree(recording, inputs / 'whole')
    shutil.move(_broken(recording, tmp_path, 0.5), inputs / 'cut')
    result = run_tool('process_bag', inputs, '--output-dir', tmp_path / 'out', '--quiet')
    assert result.returncode == 0, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith("process_bag: warning: rec: recovered ")
    assert 'rec.mcap has no summary or footer' in line
    complete = complete_mcap_messages(_mcap(inputs / 'cut'))['/joint_states']
    assert len(read_bag(tmp_path / 'out' / 'rec')['/inverse_dynamics/torque']) == len(complete)


#: Writes a sqlite3 bag with the package's writer, flushes 300 messages (committed into the
#: .db3), commits 200 more into the write-ahead log only, writes 100 uncommitted, and dies
#: without closing, as a killed recorder does.
KILLED_SQLITE = '''
import os, sys
from prr_dynamics_ros.io.bag_writer import BagWriter
writer = BagWriter(sys.argv[1], 'sqlite3', fast=None)
topic = writer.add_topic('/note', 'std_msgs/msg/String')
raw = bytes.fromhex('0001000006000000') + b'hello' + bytes(3)
for k in range(600):
    writer.write_serialized(topic, raw, 1000 + k)
    if k == 299:
        writer.flush().result()
    if k == 499:
        writer._writer.storage.conn.commit()   # in the log, not yet in the .db3
os._exit(0)
'''


def test_sqlite3_bag_not_closed_read_as_sqlite_recovers_it(tmp_path):
    bag = tmp_path / 'killed'
    subprocess.run([sys.executable, '-c', KILLED_SQLITE, str(bag)], check=True,
                   env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert sorted(p.name for p in bag.iterdir()) == [
        'killed.db3', 'killed.db3-shm', 'killed.db3-wal', 'metadata.yaml']
    before = tree_hash(bag)
    with AnyReader([bag / 'killed.db3']) as reader:   # the .db3 alone: the flushed part
        assert reader.message_count == 300
    reader, recovery = bags.open_reader(bag)
    try:
        times = [t for _, t, _ in reader.messages()]
    finally:
        reader.close()
    assert times == list(range(1000, 1500))   # the last commit, from the log
    assert recovery.messages == 500 and 'killed.db3 not closed' in recovery.line()
    assert 'killed.db3-wal' in recovery.line()
    assert tree_hash(bag) == before   # the input as it was; the copy is gone
    assert not list(Path(tempfile.gettempdir()).glob('prr_dynamics_recovery.*'))


# ------------------------------------------------------------------ the writer's side

@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_flush_keeps_everything_written_and_metadata_current(tmp_path, storage):
    """After a flush, the files as a kill leaves them hold every message; metadata is rosbags'."""
    import yaml
    from prr_dynamics_ros.io.bag_writer import BagWriter, offered_qos
    from rosbags.interfaces import QosDurability
    bag = tmp_path / 'rec'
    writer = BagWriter(bag, storage, fast=None)
    assert writer.flushes
    latched = offered_qos(1)._replace(durability=QosDurability.TRANSIENT_LOCAL)
    topics = [writer.add_topic('/states', JOINT_STATE, 100),
              writer.add_topic('/note', STRING, qos=[latched])]
    writer.flush().result()   # metadata early: the topics, no message yet
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert [t['message_count'] for t in info['topics_with_message_count']] == [0, 0]
    messages = _topics(trajectory(0.5))
    merged = sorted((t, k, raw) for k, (_, items) in enumerate(messages.values())
                    for t, raw in items)
    for time, k, raw in merged:
        writer.write_serialized(topics[k], raw, time)
    writer.flush().result()
    killed = tmp_path / 'killed'
    shutil.copytree(bag, killed)   # what a SIGKILL now leaves
    interim = yaml.safe_load((bag / 'metadata.yaml').read_text())
    writer.close()
    assert yaml.safe_load((bag / 'metadata.yaml').read_text()) == interim
    reader, recovery = bags.open_reader(killed)
    try:
        got = [(t, bytes(raw)) for _, t, raw in reader.messages()]
    finally:
        reader.close()
    assert recovery is not None and got == [(t, raw) for t, _, raw in merged]


# ------------------------------------------------------------------------- repair_bag

def _qos_by_topic(bag: Path) -> dict[str, list]:
    with AnyReader([bag]) as reader:
        return {c.topic: (c.msgtype, c.ext.offered_qos_profiles) for c in reader.connections}


def test_repair_bag_writes_a_complete_bag_of_the_recovered_messages(recording, tmp_path):
    from bag_tools import check_mcap_indexes
    bag = _broken(recording, tmp_path, 0.6)
    before = tree_hash(bag)
    reader, recovery = bags.open_reader(bag)
    try:
        recovered = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    finally:
        reader.close()
    output = tmp_path / 'repaired'
    result = run_tool('repair_bag', bag, output)
    assert result.returncode == 0, result.stderr
    assert result.stderr == f'repair_bag: warning: {recovery.line()}\n'
    assert result.stdout.startswith(f'repair_bag: {len(recovered)} messages on 2 topics -> '
                                    f'{output} (mcap); ')
    assert tree_hash(bag) == before
    assert sorted(p.name for p in output.iterdir()) == ['metadata.yaml', 'repaired.mcap']
    assert _messages(output) == recovered   # rosbags opens it as it is: metadata, summary
    assert check_mcap_indexes(output / 'repaired.mcap') == len(recovered)
    assert _qos_by_topic(output) == _qos_by_topic(recording)
    # a sqlite3 copy, and back: the same messages
    assert run_tool('repair_bag', output, tmp_path / 'sq', '--storage', 'sqlite3').returncode == 0
    assert _messages(tmp_path / 'sq') == recovered
    assert sorted(p.name for p in (tmp_path / 'sq').iterdir()) == ['metadata.yaml', 'sq.db3']
    result = run_tool('repair_bag', tmp_path / 'sq', tmp_path / 'again')
    assert result.returncode == 0 and result.stderr == ''
    assert 'was complete already: copied' in result.stdout
    assert _messages(tmp_path / 'again') == recovered
    assert (tmp_path / 'again' / 'again.db3').exists()


def test_repair_bag_of_a_killed_sqlite3_recording(tmp_path):
    bag = tmp_path / 'killed'
    subprocess.run([sys.executable, '-c', KILLED_SQLITE, str(bag)], check=True,
                   env=dict(os.environ, PYTHONPATH=str(REPO)))
    result = run_tool('repair_bag', bag, tmp_path / 'fixed')
    assert result.returncode == 0, result.stderr
    assert 'killed.db3 not closed' in result.stderr
    assert [t for _, t, _ in _messages(tmp_path / 'fixed')] == list(range(1000, 1500))


@pytest.mark.parametrize('case, code, text', [
    ('missing', 1, 'does not exist'),
    ('exists', 1, 'exists (use --overwrite to replace it)'),
    ('inside', 1, 'would overwrite the input bag'),
    ('no directory', 1, 'does not exist'),
    ('garbage', 1, 'cannot read bag'),
    ('usage', 2, 'usage: repair_bag'),
])
def test_repair_bag_refuses_bad_input(recording, tmp_path, case, code, text):
    source, output, extra = recording, tmp_path / 'out', []
    if case == 'missing':
        source = tmp_path / 'nowhere'
    elif case == 'exists':
        output.mkdir()
        (output / 'keep.txt').write_text('keep')
    elif case == 'inside':
        source = _broken(recording, tmp_path, 0.5)
        output = source / 'out'
    elif case == 'no directory':
        output = tmp_path / 'no' / 'out'
    elif case == 'garbage':
        source = tmp_path / 'garbage.mcap'
        source.write_bytes(b'not an mcap file at all')
    elif case == 'usage':
        extra = ['--storage', 'zip']
    result = run_tool('repair_bag', source, output, *extra)
    assert result.returncode == code and text in result.stderr, result.stderr
    assert 'Traceback' not in result.stderr
    if case == 'exists':
        assert [p.name for p in output.iterdir()] == ['keep.txt']
        assert run_tool('repair_bag', source, output, '--overwrite').returncode == 0
        assert _messages(output) == _messages(recording)
    else:
        assert not output.exists()
    assert not list(tmp_path.glob('.out.*'))   # no temporary left
