"""
JointState streams in and out of bags, fast for the common message layout.

Reading goes through ``rosbags`` (rosbag2 mcap and sqlite3, ROS 1 ``.bag``);
indexed mcap files are read chunk by chunk through :mod:`.rosbags_fast` when
it is available.  :class:`JointStateDecoder` decodes every message that
shares one CDR layout (same frame_id, joint names and array lengths: the
usual case) at once with numpy, from the layouts of :mod:`.codecs`, and the
others one by one with the same codecs (ROS 1 messages with rosbags).

Writing (:class:`DynamicsBagWriter`) produces a rosbag2 bag through the one
:class:`~.bag_writer.BagWriter`, holding the input topic's messages
unchanged plus the output topics of the live node (under
``/inverse_dynamics`` by default), each at its input's log time.  The output
messages are encoded in blocks from the :mod:`.codecs` layouts.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
import tempfile
from contextlib import closing
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.serde import SerdeError

from . import codecs, mcap_recovery, rosbags_fast
from .bag_writer import BagWriter, jazzy_typestore, message_definition, RecordingError, STORAGES
from ..schema import (COLLISION, Drop, effort_types, INPUT_QOS_DEPTH, JOINT_STATE_TYPE,
                      MASS_MATRIX_DIMS, OFFLINE_EFFORT_OUTPUTS, OUTPUT_NAMESPACE,
                      OUTPUT_QOS_DEPTH, output_topic, output_types)

__all__ = ['BagError', 'DynamicsBagWriter', 'JointStateBag', 'JointStateDecoder', 'JointStates',
           'Recovery', 'STORAGES', 'check_topic', 'io_path', 'open_reader', 'prepare_writing',
           'read_chunks']

_NS = 1_000_000_000


class BagError(Exception):
    """A bag cannot be read or written; the message says which and why."""


def io_path(fast: bool, storage: str = 'mcap') -> str:
    """Say in words which rosbags path a run with ``fast`` block I/O to ``storage`` takes."""
    if fast or not rosbags_fast.available(storage):
        return rosbags_fast.status(storage)
    return 'public rosbags API'


def prepare_writing(terms: Sequence[str], storage: str = 'mcap') -> None:
    """
    Load what writing the outputs of ``terms`` to ``storage`` needs, once per process.

    The probes of the fast path (mcap for reading, ``storage`` for writing)
    and the message definitions of the input and output topics: a process
    that forks workers does it first, and they inherit it.
    """
    rosbags_fast.available('mcap')
    rosbags_fast.available(storage)
    for _, msgtype in [*output_types(terms), *effort_types(OFFLINE_EFFORT_OUTPUTS)]:
        message_definition(msgtype)
    message_definition(JOINT_STATE_TYPE)


# --------------------------------------------------------------------- decoding

@dataclass
class JointStates:
    """
    Decoded JointState messages, joints in the decoder's order.

    ``sec``/``nanosec`` are the header stamp as recorded; ``frame`` indexes
    :attr:`JointStateDecoder.frame_ids`; arrays absent from a message (or
    messages that are dropped) hold NaN; ``status`` is ``Drop.OK`` or a key of
    :class:`~prr_dynamics_ros.schema.Drop`.
    """

    sec: np.ndarray
    nanosec: np.ndarray
    frame: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    has_velocity: np.ndarray
    status: np.ndarray

    @classmethod
    def empty(cls, count: int, dof: int) -> JointStates:
        """Return ``count`` samples, all undecodable until filled in."""
        nan = np.full((count, dof), np.nan)
        return cls(sec=np.zeros(count, np.int64), nanosec=np.zeros(count, np.int64),
                   frame=np.zeros(count, np.int32), position=nan, velocity=nan.copy(),
                   effort=nan.copy(), has_velocity=np.zeros(count, bool),
                   status=np.full(count, Drop.UNDECODABLE, np.int8))

    @property
    def stamp_ns(self) -> np.ndarray:
        """Header stamps in integer nanoseconds."""
        return self.sec * _NS + self.nanosec

    def __len__(self) -> int:
        return len(self.status)


class JointStateDecoder:
    """
    Decode raw JointState messages into arrays in a fixed joint order.

    Joints are matched by name in any order; extra joints are ignored.  A
    message lacking one of ``joint_names``, with position/velocity lengths
    that do not match its names, or with NaN/inf in the used position or
    velocity is marked dropped (see :class:`~prr_dynamics_ros.schema.Drop`).
    Effort is decoded when it holds every name; with ``effort`` (effort is
    used: ``effort_kind`` is not ``ignore``) an effort array of another
    non-zero length is a mismatched length and a NaN/inf effort a NaN value,
    as in the node; an empty one is fine (NaN rows in
    :attr:`JointStates.effort`).  ``typestore``
    (rosbags) deserialises ROS 1 messages (``ros1``) and :meth:`deserialize`.
    """

    #: Byte layouts decoded as blocks per batch before the rest goes one by one.
    MAX_LAYOUTS = 8

    def __init__(self, joint_names: Sequence[str], typestore: Any, ros1: bool = False,
                 effort: bool = False) -> None:
        self.joint_names = list(joint_names)
        self.effort = effort
        self.typestore = typestore
        self.ros1 = ros1
        self.frame_ids: list[str] = []
        self._frames: dict[str, int] = {}
        #: Messages decoded as blocks and one by one.
        self.fast = 0
        self.fallback = 0

    def frame_index(self, frame_id: str) -> int:
        """Index of ``frame_id`` in :attr:`frame_ids` (added if new)."""
        index = self._frames.get(frame_id)
        if index is None:
            index = self._frames[frame_id] = len(self.frame_ids)
            self.frame_ids.append(frame_id)
        return index

    def _columns(self, names: Sequence[str]) -> np.ndarray | Drop:
        """
        Column of each of :attr:`joint_names` in a message's names.

        A name given twice, or a joint the message lacks, is the drop
        reason instead (checked in this order, as the live node does).
        """
        where = {name: i for i, name in enumerate(names)}
        if len(where) != len(names):
            return Drop.DUPLICATE_JOINT
        try:
            return np.array([where[name] for name in self.joint_names], np.intp)
        except KeyError:
            return Drop.MISSING_JOINT

    def decode(self, raws: Sequence[bytes]) -> JointStates:
        """Decode a batch of raw messages (bytes-like, in stream order)."""
        out = JointStates.empty(len(raws), len(self.joint_names))
        remaining = np.arange(len(raws))
        lengths = np.fromiter(map(len, raws), np.int64, len(raws))
        layouts = 0
        while remaining.size and not self.ros1 and layouts < self.MAX_LAYOUTS:
            first = remaining[0]
            try:
                layout = codecs.parse(codecs.JOINT_STATE, raws[first])
            except ValueError:
                self._decode_one(raws[first], out, first)
                remaining = remaining[1:]
                continue
            layouts += 1
            same = remaining[lengths[remaining] == lengths[first]]
            block = np.frombuffer(b''.join([raws[i] for i in same]), np.uint8)
            block = block.reshape(len(same), lengths[first])
            index, values = layout.fixed_bytes
            match = (block[:, index] == values).all(axis=1)
            match[0] = True
            self._decode_block(layout, block[match], same[match], out)
            remaining = remaining[~np.isin(remaining, same[match])]
        for i in remaining:
            self._decode_one(raws[i], out, i)
        return out

    def _decode_block(self, layout: codecs.Layout, block: np.ndarray, rows: np.ndarray,
                      out: JointStates) -> None:
        """Decode the messages of one layout (one per row of ``block``) into ``out[rows]``."""
        self.fast += len(rows)
        view = layout.view(block)
        self._fill(out, rows, view['header.stamp.sec'], view['header.stamp.nanosec'],
                   layout.fixed['header.frame_id'], layout.fixed['name'], view['position'],
                   view['velocity'], view['effort'])

    def _fill(self, out: JointStates, rows: np.ndarray | int, sec: Any, nanosec: Any,
              frame_id: str, names: Sequence[str], position: np.ndarray, velocity: np.ndarray,
              effort: np.ndarray) -> None:
        """Check and store messages of one shape; arrays are (K, len) for the K ``rows``."""
        out.sec[rows], out.nanosec[rows] = sec, nanosec
        out.frame[rows] = self.frame_index(frame_id)
        columns = self._columns(names)
        if isinstance(columns, Drop):
            out.status[rows] = columns
            return
        count = len(names)
        if effort.shape[-1] == count:
            out.effort[rows] = effort[..., columns]
        if (position.shape[-1] != count or velocity.shape[-1] not in (0, count)
                or (self.effort and effort.shape[-1] not in (0, count))):
            out.status[rows] = Drop.MISMATCHED_LENGTHS
            return
        q = position[..., columns]
        finite = np.isfinite(q).all(axis=-1)
        if self.effort and effort.shape[-1]:
            finite &= np.isfinite(effort[..., columns]).all(axis=-1)
        out.position[rows] = q
        if velocity.shape[-1]:
            qd = velocity[..., columns]
            finite &= np.isfinite(qd).all(axis=-1)
            out.velocity[rows] = qd
            out.has_velocity[rows] = True
        out.status[rows] = np.where(finite, Drop.OK, Drop.NOT_FINITE)

    def deserialize(self, raw: bytes) -> Any:
        """Deserialize one message with rosbags (trailing bytes past the CDR data ignored)."""
        if self.ros1:
            return self.typestore.deserialize_ros1(raw, JOINT_STATE_TYPE)
        size = codecs.parse(codecs.JOINT_STATE, raw).size
        return self.typestore.deserialize_cdr(bytes(raw[:size]), JOINT_STATE_TYPE)

    def _decode_one(self, raw: bytes, out: JointStates, row: int) -> None:
        """Decode one message into ``out[row]`` (undecodable: left marked so)."""
        self.fallback += 1
        try:
            if self.ros1:
                message = self.typestore.deserialize_ros1(raw, JOINT_STATE_TYPE)
                stamp = message.header.stamp
                fields = (stamp.sec, stamp.nanosec, message.header.frame_id,
                          list(message.name), *(np.asarray(a, float) for a in (
                              message.position, message.velocity, message.effort)))
            else:
                layout = codecs.parse(codecs.JOINT_STATE, raw)
                view = layout.view(np.frombuffer(raw, np.uint8)[None, :].copy())[0]
                arrays = (view[name].astype(float) for name in ('position', 'velocity', 'effort'))
                fields = (view['header.stamp.sec'], view['header.stamp.nanosec'],
                          layout.fixed['header.frame_id'], layout.fixed['name'], *arrays)
        except (SerdeError, ValueError, IndexError, AttributeError, UnicodeDecodeError,
                struct.error):
            return
        self._fill(out, row, *fields)


# ---------------------------------------------------------------------- reading

def _describe(error: BaseException) -> str:
    text = str(error).strip()
    return f'{type(error).__name__}: {text}' if text else type(error).__name__


@dataclass(frozen=True)
class Recovery:
    """
    How a recording that was not closed was read: what it lacks, what was read, where it stopped.

    ``lacks`` names what is missing (``metadata.yaml``, the mcap summary);
    ``messages`` were read from ``storage`` up to ``stopped`` (in words);
    ``last_ns`` is the latest log time among them [ns].
    """

    path: Path
    storage: Path
    lacks: tuple[str, ...]
    messages: int
    stopped: str
    last_ns: int | None

    def line(self) -> str:
        """One line: the bag was incomplete, how many messages were recovered, where it stopped."""
        last = '' if self.last_ns is None else \
            f'; the last at log time {self.last_ns // _NS}.{self.last_ns % _NS:09d} s'
        return (f'recovered {self.messages} messages of the incomplete bag {str(self.path)!r} '
                f'({", ".join(self.lacks)}): read {self.storage.name} {self.stopped}{last}')


def _any_reader(path: Any) -> AnyReader:
    """
    Open a path (a bag, a storage file, or a recovered view) with rosbags' AnyReader.

    Its message types come from the bag's own definitions; a bag without them
    (an older rosbag2 format) is opened again with Jazzy's type store, whose
    import costs about 60 ms, so only then.
    """
    try:
        reader = AnyReader([path])   # the types of the bag's own message definitions
        reader.open()
    except Exception:   # noqa: BLE001 - e.g. no definitions in it: once more, with Jazzy's
        reader = AnyReader([path], default_typestore=jazzy_typestore())
        reader.open()
    return reader


def _storage_files(path: Path) -> list[Path]:
    """Return the storage files of bag directory ``path``: its metadata's, else .mcap, .db3."""
    try:
        info = yaml.safe_load((path / 'metadata.yaml').read_text(encoding='utf-8'))
        files = [path / Path(name).name
                 for name in info['rosbag2_bagfile_information']['relative_file_paths']]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        files = sorted(path.glob('*.mcap')) + sorted(path.glob('*.db3'))
    return [file for file in files if file.is_file()]


def _journals(db3: Path) -> list[Path]:
    """Return the sqlite journal files beside ``db3`` (-wal, -journal): it was not closed."""
    return [db3.with_name(db3.name + suffix) for suffix in ('-wal', '-journal')
            if db3.with_name(db3.name + suffix).is_file()]


def _storage_file(path: Path, failure: str) -> Path | None:
    """Return the one storage file of bag ``path`` (itself if a file); ``None`` if none."""
    if not path.is_dir():
        return path
    files = _storage_files(path)
    if len(files) > 1:
        raise BagError(f'cannot read bag {str(path)!r}: {failure}; it holds '
                       f'{len(files)} storage files, which cannot be recovered as one '
                       f'(give one of them: {", ".join(f.name for f in files)})')
    return files[0] if files else None


def _recover_sqlite(path: Path, db3: Path, lacks: list[str]) -> tuple[AnyReader, Recovery]:
    """
    Read a .db3 that was not closed as sqlite itself recovers it, from a copy.

    rosbags opens a .db3 alone (immutable), which ignores its write-ahead
    log or rollback journal; a copy of the files in a temporary directory
    is opened by sqlite, which replays the log (rolls the journal back)
    there, so the input is left as it is.  The copy goes with the reader.
    """
    journals = _journals(db3)
    lacks.append(f'{db3.name} not closed ({", ".join(j.name for j in journals)} beside it)')
    holder = Path(tempfile.mkdtemp(prefix='prr_dynamics_recovery.'))
    try:
        copy = holder / db3.name
        for source in (db3, *journals):
            shutil.copyfile(source, holder / source.name)
        with closing(sqlite3.connect(copy)) as connection:
            connection.execute('PRAGMA journal_mode=DELETE')   # the log, checkpointed
        reader = _any_reader(copy)
    except Exception as error:   # sqlite's or rosbags' error on a damaged file
        shutil.rmtree(holder, ignore_errors=True)
        raise BagError(f'cannot read bag {str(path)!r}: {db3.name} is not closed and sqlite '
                       f'cannot recover it: {_describe(error)}') from None
    reader.stack.callback(shutil.rmtree, holder, True)
    return reader, Recovery(path, db3, tuple(lacks), reader.message_count,
                            f'as sqlite recovers its last commit from {journals[0].name}',
                            reader.end_time - 1 if reader.message_count else None)


def _recover(path: Path, failure: str) -> tuple[AnyReader, Recovery] | None:
    """
    Open a bag that rosbags cannot open as it is, from its storage file; ``None`` if none.

    A directory without (usable) ``metadata.yaml`` is read from its one
    storage file; a .db3 that was not closed as sqlite recovers it
    (:func:`_recover_sqlite`); an mcap file without summary or footer up
    to its last complete record (:mod:`.mcap_recovery`).  Raises
    :class:`BagError` when the storage file cannot be read either, or there
    are several.
    """
    storage = _storage_file(path, failure)
    if storage is None or storage.suffix not in ('.mcap', '.db3'):
        return None
    metadata = path.is_dir() and (path / 'metadata.yaml').is_file()
    lacks = [] if metadata or not path.is_dir() else ['no metadata.yaml']
    if storage.suffix == '.db3' and _journals(storage):
        return _recover_sqlite(path, storage, lacks)
    if storage is not path:
        try:
            reader = _any_reader(storage)
        except Exception as error:   # rosbags raises many kinds for a bad file
            if storage.suffix != '.mcap':
                raise BagError(f'cannot read bag {str(path)!r}: {_describe(error)}') from None
        else:
            if metadata:
                lacks.append(f'metadata.yaml unusable: {failure}')
            stopped = ('as its last commit left it' if storage.suffix == '.db3'
                       else 'whole (it is complete)')
            return reader, Recovery(path, storage, tuple(lacks), reader.message_count,
                                    stopped, reader.end_time - 1 if reader.message_count
                                    else None)
    if storage.suffix != '.mcap':
        return None
    try:
        found = mcap_recovery.scan(storage)
    except (OSError, ValueError) as error:
        raise BagError(f'cannot read bag {str(path)!r}: {failure}; '
                       f'{_describe(error)}') from None
    lacks.append(f'{storage.name} has no summary or footer' if not found.closed
                 else f'{storage.name} has an unreadable summary')
    where = found.where()
    try:
        reader = _any_reader(found.path_view())
    except Exception as error:   # the complete records are not a readable bag either
        raise BagError(f'cannot read bag {str(path)!r}: {failure}; its complete records '
                       f'{where}: {_describe(error)}') from None
    return reader, Recovery(path, storage, tuple(lacks), found.messages, where, found.last_ns)


def open_reader(path: Path) -> tuple[AnyReader, Recovery | None]:
    """
    Open a bag with rosbags; return the opened reader, and how it was recovered (or ``None``).

    A recording that was not closed (no ``metadata.yaml``, an mcap file
    without summary or cut short, a .db3 beside its sqlite journal) is
    read up to its last complete record (:func:`_recover`).  Anything else
    unreadable raises :class:`BagError` saying why.
    """
    if not path.exists():
        raise BagError(f'input bag {str(path)!r} does not exist')
    try:
        storage = _storage_file(path, '')
    except BagError:   # several storage files: rosbags reads them with metadata.yaml
        storage = None
    if storage is not None and storage.suffix == '.db3' and _journals(storage):
        recovered = _recover(path, 'not closed')
    else:
        try:
            return _any_reader(path), None
        except Exception as error:   # rosbags raises many kinds for a bad bag
            failure = _describe(error)
        recovered = _recover(path, failure)
        if recovered is None:
            raise BagError(f'cannot read bag {str(path)!r}: {failure}')
    return recovered


def check_topic(reader: AnyReader, path: Path, topic: str, msgtype: str = JOINT_STATE_TYPE
                ) -> Any:
    """Return the TopicInfo of ``topic``; :class:`BagError` if absent (listing) or mistyped."""
    topics = reader.topics
    if topic not in topics:
        present = ', '.join(f'{name} ({info.msgtype})'
                            for name, info in sorted(topics.items())) or 'none'
        raise BagError(f'topic {topic!r} is not in bag {str(path)!r}; topics there: {present}')
    info = topics[topic]
    if info.msgtype != msgtype:
        raise BagError(f'topic {topic!r} in bag {str(path)!r} has type {info.msgtype}, '
                       f'expected {msgtype}')
    return info


def read_chunks(reader: AnyReader, path: Path, connections: Sequence[Any], size: int
                ) -> Iterator[list[tuple[Any, int, bytes]]]:
    """Yield the messages (connection, log time [ns], raw) of ``connections``, in log order."""
    messages = reader.messages(connections=connections)
    while True:
        try:
            batch = list(islice(messages, size))
        except Exception as error:   # a truncated or corrupt bag fails inside rosbags
            raise BagError(f'cannot read bag {str(path)!r}: {_describe(error)}') from None
        if not batch:
            return
        yield batch


class JointStateBag:
    """
    A bag opened for reading one JointState topic.

    Raises :class:`BagError` (missing, unreadable, topic absent, wrong type)
    with a message naming the bag, and, for an absent topic, listing the
    topics it holds.  A recording that was not closed is read up to its
    last complete record (:func:`open_reader`); ``report`` then receives
    the line saying so (:meth:`Recovery.line`).  ``fast``: read indexed
    mcap files through :mod:`.rosbags_fast` when it is available (``None``
    or ``True``).  Use as a context manager.
    """

    def __init__(self, path: str | Path, topic: str, fast: bool | None = None,
                 report: Callable[[str], None] | None = None) -> None:
        self.path = Path(path)
        self.topic = topic
        self.fast = fast is not False and rosbags_fast.available('mcap')   # mcap chunks
        #: How an incomplete recording was read (``None``: it was complete).
        self.recovery: Recovery | None
        self._reader, self.recovery = open_reader(self.path)
        if self.recovery is not None and report is not None:
            report(self.recovery.line())
        try:
            info = check_topic(self._reader, self.path, topic)
        except BaseException:
            self.close()
            raise
        self.connections = list(info.connections)
        #: Messages on the topic (from the bag's index or metadata).
        self.message_count = int(info.msgcount)
        self.ros1 = not self._reader.is2
        self.typestore = self._reader.typestore
        #: Whether :meth:`chunks` took the fast mcap path.
        self.fast_read = False
        self._jazzy: Any = None
        #: QoS profiles the recording's publishers offered (rosbag2 only).
        self.qos = [profile for c in self.connections if isinstance(c.ext, ConnectionExtRosbag2)
                    for profile in c.ext.offered_qos_profiles]

    def decoder(self, joint_names: Sequence[str], effort: bool = False) -> JointStateDecoder:
        """Return a decoder of this bag's messages into ``joint_names`` order (effort: used)."""
        return JointStateDecoder(joint_names, self.typestore, ros1=self.ros1, effort=effort)

    def chunks(self, size: int) -> Iterator[tuple[np.ndarray, list[bytes]]]:
        """
        Yield (log times [ns], raw messages) of the topic, ``size`` at a time, in log order.

        Indexed mcap files whose chunks do not overlap in time are read
        chunk by chunk (:func:`.rosbags_fast.mcap_chunks`) when :attr:`fast`;
        everything else goes through the rosbags reader.
        """
        steps = rosbags_fast.mcap_chunks(self._reader, self.topic) if self.fast else None
        if steps is None:
            for batch in read_chunks(self._reader, self.path, self.connections, size):
                yield (np.fromiter((t for _, t, _ in batch), np.int64, len(batch)),
                       [raw for _, _, raw in batch])
            return
        self.fast_read = True
        times: list[np.ndarray] = []
        raws: list[bytes] = []
        while True:
            try:
                step = next(steps, None)
            except Exception as error:   # corrupt or truncated chunk
                raise BagError(f'cannot read bag {str(self.path)!r}: {_describe(error)}'
                               ) from None
            if step is None:
                break
            times.append(step[0])
            raws += step[1]
            if len(raws) >= size:
                stamps = np.concatenate(times)
                for begin in range(0, len(raws) - size + 1, size):
                    yield stamps[begin:begin + size], raws[begin:begin + size]
                rest = len(raws) - len(raws) % size
                times, raws = [stamps[rest:]], raws[rest:]
        if raws:
            yield np.concatenate(times), raws

    def as_cdr(self, raws: Sequence[bytes]) -> list[bytes | None]:
        """
        Return the messages in ROS 2 CDR: unchanged for rosbag2, converted for ROS 1.

        A ROS 1 message is deserialised and serialised again as the Jazzy
        JointState (its header loses ``seq``); one that cannot be read gives
        ``None`` (no copy).
        """
        if not self.ros1:
            return list(raws)
        if self._jazzy is None:
            self._jazzy = jazzy_typestore()
        types = self._jazzy.types
        copies: list[bytes | None] = []
        for raw in raws:
            try:
                message = self.typestore.deserialize_ros1(raw, JOINT_STATE_TYPE)
                stamp = message.header.stamp
                header = types['std_msgs/msg/Header'](
                    stamp=types['builtin_interfaces/msg/Time'](sec=stamp.sec,
                                                               nanosec=stamp.nanosec),
                    frame_id=message.header.frame_id)
                copy = types[JOINT_STATE_TYPE](header=header, name=list(message.name),
                                               position=message.position,
                                               velocity=message.velocity, effort=message.effort)
                copies.append(bytes(self._jazzy.serialize_cdr(copy, JOINT_STATE_TYPE)))
            except (SerdeError, ValueError, IndexError, AttributeError, struct.error):
                copies.append(None)
        return copies

    def close(self) -> None:
        """Close the bag."""
        if self._reader.stack:
            self._reader.close()

    def __enter__(self) -> JointStateBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------- writing

class DynamicsBagWriter:
    """
    Write the output bag: the input topic unchanged, plus the dynamics topics.

    Per-joint terms go to ``<namespace>/<term>`` as JointState (header of the
    input message, names and q, q̇ in model order, the term in ``effort``)
    and B(q) to ``<namespace>/mass_matrix``, each at the log time of its
    input message.  The input topic keeps the recording's offered QoS
    (``input_qos``; the node's when there is none), the outputs get the
    node's.  ``fast``: block writes through :mod:`.rosbags_fast` when
    available.  Nothing is final until :meth:`close`.
    """

    def __init__(self, path: str | Path, joint_names: Sequence[str], terms: Sequence[str],
                 input_topic: str, input_qos: Sequence[Any] = (), storage: str = 'mcap',
                 namespace: str = OUTPUT_NAMESPACE, fast: bool | None = None) -> None:
        self.joint_names = list(joint_names)
        self.terms = list(terms)
        self.dof = len(joint_names)
        self._matrix = codecs.matrix_layout(self.dof, MASS_MATRIX_DIMS)
        self._states: dict[str, codecs.Layout] = {}
        self._namespace = namespace
        self._effort: list[Any] = []
        self._collision: Any = None
        self._flag: bool | None = None   # the collision flag last written
        try:
            self._bag = BagWriter(path, storage, fast=fast is not False)
            self._input = self._bag.add_topic(input_topic, JOINT_STATE_TYPE, INPUT_QOS_DEPTH,
                                              qos=list(input_qos) or None)
            self._outputs = [self._bag.add_topic(output_topic(name, namespace), msgtype,
                                                 OUTPUT_QOS_DEPTH)
                             for name, msgtype in output_types(terms)]
        except RecordingError as error:
            raise BagError(f'cannot write bag {str(path)!r}: {error}') from None

    @property
    def fast(self) -> bool:
        """Whether block writes take the fast path."""
        return self._bag.fast

    def _state_layout(self, frame_id: str) -> codecs.Layout:
        layout = self._states.get(frame_id)
        if layout is None:
            n = self.dof
            layout = codecs.joint_state_layout(frame_id, self.joint_names, n, n, n)
            if len(self._states) < 64:
                self._states[frame_id] = layout
        return layout

    def write(self, log_time: np.ndarray, copies: Sequence[bytes | None], kept: np.ndarray,
              sec: np.ndarray, nanosec: np.ndarray, frame_ids: Sequence[str],
              position: np.ndarray, velocity: np.ndarray, terms: Mapping[str, np.ndarray],
              mass_matrix: np.ndarray) -> None:
        """
        Write M input messages and the outputs of the K ≤ M of them that are kept.

        ``log_time`` (M,) [ns], ``copies`` (M raw CDR messages, ``None`` = none) and ``kept``
        (M,) bool are per input message; ``sec``, ``nanosec``, ``frame_ids``
        (K,), ``position``, ``velocity``, each of ``terms`` (K, n) and
        ``mass_matrix`` (K, n, n) are per kept sample, in model joint order.
        """
        count = len(sec)
        if count == 0 and not len(copies):
            return
        try:
            if (len(set(frame_ids)) <= 1 and None not in copies
                    and len(set(map(len, copies))) == 1):
                self._write_blocks(log_time, copies, kept, sec, nanosec,
                                   frame_ids[0] if count else '', position, velocity, terms,
                                   mass_matrix)
            else:
                self._write_each(log_time, copies, kept, sec, nanosec, frame_ids, position,
                                 velocity, terms, mass_matrix)
        except RecordingError as error:
            raise BagError(str(error)) from None

    def _payloads(self, sec: np.ndarray, nanosec: np.ndarray, frame_id: str,
                  position: np.ndarray, velocity: np.ndarray, terms: Mapping[str, np.ndarray],
                  mass_matrix: np.ndarray) -> list[np.ndarray]:
        """Encode K samples of one frame_id: a (K, size) uint8 block per output topic."""
        count = len(sec)
        layout = self._state_layout(frame_id)
        common = {'header.stamp.sec': sec, 'header.stamp.nanosec': nanosec,
                  'position': position, 'velocity': velocity}
        payloads = [layout.encode(count, {**common, 'effort': terms[term]})
                    for term in self.terms]
        payloads.append(self._matrix.encode(count, {'data': np.reshape(
            mass_matrix, (count, self.dof * self.dof))}))
        return payloads

    def _write_blocks(self, log_time: np.ndarray, copies: Sequence[bytes], kept: np.ndarray,
                      sec: np.ndarray, nanosec: np.ndarray, frame_id: str, position: np.ndarray,
                      velocity: np.ndarray, terms: Mapping[str, np.ndarray],
                      mass_matrix: np.ndarray) -> None:
        """Write runs of kept samples as blocks, dropped messages (copy only) one by one."""
        block = np.frombuffer(b''.join(copies), np.uint8).reshape(len(copies), -1)
        payloads = self._payloads(sec, nanosec, frame_id, position, velocity, terms,
                                  mass_matrix)
        change = np.flatnonzero(np.diff(kept.astype(np.int8))) + 1
        edges = [0, *change.tolist(), len(kept)]
        sample = 0
        for begin, end in zip(edges[:-1], edges[1:]):
            if kept[begin]:
                rows = slice(sample, sample + end - begin)
                self._bag.write_rows([self._input, *self._outputs], log_time[begin:end],
                                     [block[begin:end], *(p[rows] for p in payloads)])
                sample += end - begin
            else:
                for time, copy in zip(log_time[begin:end].tolist(), copies[begin:end]):
                    self._bag.write_serialized(self._input, copy, time)

    def _write_each(self, log_time: np.ndarray, copies: Sequence[bytes | None], kept: np.ndarray,
                    sec: np.ndarray, nanosec: np.ndarray, frame_ids: Sequence[str],
                    position: np.ndarray, velocity: np.ndarray, terms: Mapping[str, np.ndarray],
                    mass_matrix: np.ndarray) -> None:
        """Write message by message (mixed sizes, frame_ids or missing copies)."""
        encoded: list[list[np.ndarray]] = [[] for _ in frame_ids]
        frames = np.array(frame_ids, dtype=object)
        for frame_id in set(frame_ids):   # encoded in blocks, one per frame_id
            rows = np.flatnonzero(frames == frame_id)
            payloads = self._payloads(sec[rows], nanosec[rows], frame_id, position[rows],
                                      velocity[rows], {t: terms[t][rows] for t in self.terms},
                                      mass_matrix[rows])
            for j, row in enumerate(rows.tolist()):
                encoded[row] = [payload[j] for payload in payloads]
        sample = 0
        for i, (time, copy) in enumerate(zip(log_time.tolist(), copies)):
            if copy is not None:
                self._bag.write_serialized(self._input, copy, time)
            if kept[i]:
                for connection, payload in zip(self._outputs, encoded[sample]):
                    self._bag.write_serialized(connection, payload.tobytes(), time)
                sample += 1

    def write_effort(self, log_time: np.ndarray, sec: np.ndarray, nanosec: np.ndarray,
                     frame_ids: Sequence[str], position: np.ndarray, velocity: np.ndarray,
                     tau_ext: np.ndarray, wrench: np.ndarray, tip_link: str) -> None:
        """
        Write ``external_torque`` and ``external_wrench`` of M samples with efforts.

        Per sample: ``log_time`` [ns] of its input, its header, q, q̇ and τ_ext
        (M, n) in model order, the wrench (M, 6) [f; μ] in ``tip_link``'s
        frame.  The topics are added at the first call.
        """
        if not len(sec):
            return
        try:
            if not self._effort:
                self._effort = [self._bag.add_topic(output_topic(name, self._namespace),
                                                    msgtype, OUTPUT_QOS_DEPTH)
                                for name, msgtype in effort_types(OFFLINE_EFFORT_OUTPUTS)
                                if name != COLLISION]
            wrenches = codecs.wrench_layout(tip_link)
            frames = np.array(frame_ids, dtype=object)
            for frame_id in dict.fromkeys(frame_ids):
                rows = np.flatnonzero(frames == frame_id)
                header = {'header.stamp.sec': sec[rows], 'header.stamp.nanosec': nanosec[rows]}
                torque = self._state_layout(frame_id).encode(len(rows), {
                    **header, 'position': position[rows], 'velocity': velocity[rows],
                    'effort': tau_ext[rows]})
                forces = wrenches.encode(len(rows), {**header, **{
                    slot: wrench[rows, k] for k, slot in enumerate(codecs.WRENCH_SLOTS)}})
                self._bag.write_rows(self._effort, log_time[rows], [torque, forces])
        except RecordingError as error:
            raise BagError(str(error)) from None

    def write_collision(self, log_time: np.ndarray, flags: np.ndarray) -> None:
        """
        Write the collision flag (std_msgs/Bool) where it changes, from M samples' flags.

        ``log_time`` [ns] of each sample's input, ``flags`` (M,) bool; the
        first sample ever written is a change.  The topic is added then.
        """
        if not len(flags):
            return
        flags = np.asarray(flags, bool)
        before = np.concatenate([[not flags[0] if self._flag is None else self._flag],
                                 flags[:-1]])
        rows = np.flatnonzero(flags != before)
        self._flag = bool(flags[-1])
        if not len(rows):
            return
        try:
            if self._collision is None:
                (name, msgtype), = effort_types([COLLISION])
                self._collision = self._bag.add_topic(output_topic(name, self._namespace),
                                                      msgtype, OUTPUT_QOS_DEPTH)
            payload = codecs.bool_layout().encode(len(rows), {'data': flags[rows]})
            self._bag.write_rows([self._collision], log_time[rows], [payload])
        except RecordingError as error:
            raise BagError(str(error)) from None

    def close(self) -> None:
        """Finish the bag: indexes, summary and metadata.yaml."""
        try:
            self._bag.close()
        except RecordingError as error:
            raise BagError(str(error)) from None

    def abort(self) -> None:
        """Stop writing without finishing the bag (the caller removes it)."""
        self._bag.abort()
