"""
The one rosbag2 bag writer, of the node's recording and of ``process_bag``'s output.

Both write the same metadata: bag format version :data:`BAG_VERSION` (Jazzy's),
each topic's message definition and type hash from the rosbags Jazzy type
store (:data:`JAZZY_DEFINITIONS` holds those of the package's own types; so
``ros2 bag info/play`` and the mcap tools open the bag), CDR
serialisation, and offered QoS profiles on every topic (by default the
node's: reliable, volatile, keep last ``depth``).  Storage is mcap (the
Jazzy default) or sqlite3.  An existing path is never overwritten.

Messages go in already serialised: one at a time (:meth:`BagWriter.write_serialized`,
the node), or a block of samples at once (:meth:`BagWriter.write_rows`,
``process_bag``), which takes :mod:`.rosbags_fast` when asked for and
available, and rosbags' public per-message writes otherwise, with the same bytes.

A recording calls :meth:`BagWriter.flush` at an interval, so that a crash
loses only what came after the last one: ``metadata.yaml`` is written then
(renamed into place, so it is the old one or the new one) and, through
:mod:`.rosbags_fast`, the pending mcap chunk is written (sqlite3: committed).
"""

from __future__ import annotations

import functools
import os
import sqlite3
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml
from rosbags.interfaces import (Connection, Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from ..schema import OUTPUT_QOS_DEPTH

#: Storage plugins by their rosbag2 names.
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
#: rosbag2 bag format version of ROS 2 Jazzy.
BAG_VERSION = 9
#: What rosbags' writer raises when it cannot write: its own errors, the file system's
#: (ENOSPC, EIO, EFBIG, ...) and sqlite's ("database or disk is full").
_FAILURES = (WriterError, OSError, sqlite3.Error)
#: The storage file's suffix, as rosbags names it (``<bag>/<bag>.mcap``).
_SUFFIXES = {'mcap': '.mcap', 'sqlite3': '.db3'}
#: rosbag2's "infinite" duration in offered QoS profiles.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)
#: Stand-ins for the numbers of metadata.yaml in its text, replaced at each flush: 19 digits,
#: unlike any other number there (QoS durations have 9 or 10).
_PLACEHOLDER = 8_123_456_789_000_000_000
_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


class RecordingError(Exception):
    """The bag cannot be created or written; the message says which and why."""


_SEPARATOR = '=' * 80
#: The message definition and RIHS01 type hash that rosbags' Jazzy type store gives for
#: the types this package writes (test_bags.py compares them): the store's import, about
#: 60 ms, is then needed only for other types.
JAZZY_DEFINITIONS = {
    'sensor_msgs/msg/JointState': (
        'std_msgs/Header header\n'
        'string[] name\n'
        'float64[] position\n'
        'float64[] velocity\n'
        'float64[] effort\n'
        f'{_SEPARATOR}\n'
        'MSG: std_msgs/Header\n'
        'builtin_interfaces/Time stamp\n'
        'string frame_id\n'
        f'{_SEPARATOR}\n'
        'MSG: builtin_interfaces/Time\n'
        'int32 sec\n'
        'uint32 nanosec\n',
        'RIHS01_'
        'a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e'),
    'std_msgs/msg/Float64MultiArray': (
        'std_msgs/MultiArrayLayout layout\n'
        'float64[] data\n'
        f'{_SEPARATOR}\n'
        'MSG: std_msgs/MultiArrayLayout\n'
        'std_msgs/MultiArrayDimension[] dim\n'
        'uint32 data_offset\n'
        f'{_SEPARATOR}\n'
        'MSG: std_msgs/MultiArrayDimension\n'
        'string label\n'
        'uint32 size\n'
        'uint32 stride\n',
        'RIHS01_'
        '1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f'),
    'std_msgs/msg/Bool': (
        'bool data\n',
        'RIHS01_'
        'feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9'),
    'geometry_msgs/msg/WrenchStamped': (
        'std_msgs/Header header\n'
        'geometry_msgs/Wrench wrench\n'
        f'{_SEPARATOR}\n'
        'MSG: std_msgs/Header\n'
        'builtin_interfaces/Time stamp\n'
        'string frame_id\n'
        f'{_SEPARATOR}\n'
        'MSG: builtin_interfaces/Time\n'
        'int32 sec\n'
        'uint32 nanosec\n'
        f'{_SEPARATOR}\n'
        'MSG: geometry_msgs/Wrench\n'
        'geometry_msgs/Vector3 force\n'
        'geometry_msgs/Vector3 torque\n'
        f'{_SEPARATOR}\n'
        'MSG: geometry_msgs/Vector3\n'
        'float64 x\n'
        'float64 y\n'
        'float64 z\n',
        'RIHS01_'
        '8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77'),
}


@functools.cache
def jazzy_typestore() -> object:
    """Return the rosbags type store of ROS 2 Jazzy (message definitions of every topic), once."""
    return get_typestore(Stores.ROS2_JAZZY)


def message_definition(msgtype: str) -> tuple[str, str]:
    """Return the Jazzy message definition text and RIHS01 type hash of ``msgtype``."""
    known = JAZZY_DEFINITIONS.get(msgtype)
    return known if known is not None else _from_typestore(msgtype)


@functools.cache
def _from_typestore(msgtype: str) -> tuple[str, str]:
    store = jazzy_typestore()
    return store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype)


def offered_qos(depth: int) -> Qos:
    """Return the QoS the node offers on its topics: reliable, volatile, keep last ``depth``."""
    return Qos(history=QosHistory.KEEP_LAST, depth=depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.VOLATILE, deadline=_INFINITE, lifespan=_INFINITE,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=_INFINITE,
               avoid_ros_namespace_conventions=False)


def _qos(profile: Qos) -> dict[str, Any]:
    """Return an offered QoS profile as rosbag2 (bag version 9) writes it in metadata.yaml."""
    def duration(value: QosTime) -> dict[str, int]:
        return {'sec': value.sec, 'nsec': value.nsec}
    return {'history': profile.history.name.lower(), 'depth': profile.depth,
            'reliability': profile.reliability.name.lower(),
            'durability': profile.durability.name.lower(),
            'deadline': duration(profile.deadline), 'lifespan': duration(profile.lifespan),
            'liveliness': profile.liveliness.name.lower(),
            'liveliness_lease_duration': duration(profile.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': profile.avoid_ros_namespace_conventions}


def _numbers(writer: Writer) -> list[int]:
    """Return the duration and start [ns], the message count and each topic's, of ``writer``."""
    return [max(0, writer.max_timestamp - writer.min_timestamp), writer.min_timestamp,
            sum(writer.counts.values()), *(writer.counts[c.id] for c in writer.connections)]


def bag_metadata(writer: Writer, storage_file: str, numbers: Sequence[int] | None = None
                 ) -> dict[str, Any]:
    """
    Return the metadata.yaml content rosbags' ``writer`` will write at close, as it stands.

    Bag format version 9, one storage file ``storage_file`` (its name),
    from the writer's public attributes: its connections, their counts and
    the first and last log time [ns].  ``numbers`` replace those figures
    (in the order of :func:`_numbers`).
    """
    duration, start, count, *counts = _numbers(writer) if numbers is None else numbers
    return {'rosbag2_bagfile_information': {
        'version': writer.version,
        'storage_identifier': writer.storage_plugin.name.lower(),
        'relative_file_paths': [storage_file],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {
                'name': c.topic, 'type': c.msgtype,
                'serialization_format': c.ext.serialization_format,
                'offered_qos_profiles': [_qos(q) for q in c.ext.offered_qos_profiles],
                'type_description_hash': c.digest},
             'message_count': topic_count}
            for c, topic_count in zip(writer.connections, counts)],
        'compression_format': '', 'compression_mode': '',
        'files': [{'path': storage_file, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': None,
        'ros_distro': 'rosbags',
    }}


def _sync(path: Path) -> None:
    """Flush a file's or a directory's data from the OS to the disk (``fsync``)."""
    handle = os.open(path, os.O_RDONLY)
    try:
        os.fsync(handle)
    finally:
        os.close(handle)


def _describe(error: BaseException) -> str:
    text = str(error).strip()
    return f'{type(error).__name__}: {text}' if text else type(error).__name__


class BagWriter:
    """
    A rosbag2 bag being written: add topics, write serialised messages, close.

    ``path`` must not exist (it becomes the bag directory); ``storage`` is
    ``mcap`` or ``sqlite3``; ``fast``: use :mod:`.rosbags_fast` for block
    writes when it is available (``None`` or ``True``; ``False``: rosbags'
    public writer, as for message-by-message recording).  Use as a context manager or call
    :meth:`close`; either way the bag's index and ``metadata.yaml`` are
    written.  Every failure is a :class:`RecordingError`.
    """

    def __init__(self, path: str | os.PathLike, storage: str = 'mcap',
                 fast: bool | None = False) -> None:
        if storage not in STORAGES:
            raise RecordingError(f'storage must be one of {", ".join(STORAGES)}, '
                                 f'got {storage!r}')
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            raise RecordingError(f'{os.fspath(self.path)} exists already, not overwriting it')
        kind = Writer
        #: Which rosbags path writes, in words (and why not the fast one).
        self.io = 'public rosbags API'
        if fast is not False:   # imported (and probed) only when asked for
            from . import rosbags_fast
            self.io = rosbags_fast.status(storage)
            if rosbags_fast.available(storage):
                kind = rosbags_fast.FastWriter
        #: Whether block writes (and flushes) take the fast path.
        self.fast = kind is not Writer
        try:
            self._writer: Writer | None = kind(self.path, version=BAG_VERSION,
                                               storage_plugin=STORAGES[storage])
            self._writer.open()
        except _FAILURES as error:
            raise RecordingError(f'cannot create bag {os.fspath(self.path)}: '
                                 f'{_describe(error)}') from None
        #: Messages written, by topic.
        self.counts: dict[str, int] = {}
        self._storage_file = self.path.name + _SUFFIXES[storage]
        self._template: tuple[int, str] | None = None   # (topics, metadata.yaml text)
        self._syncer: ThreadPoolExecutor | None = None
        self._sync: Future | None = None

    def add_topic(self, topic: str, msgtype: str, qos_depth: int = OUTPUT_QOS_DEPTH,
                  qos: Sequence[Qos] | None = None, typestore: Any = None) -> Connection:
        """
        Register ``topic`` of type ``msgtype`` (e.g. ``sensor_msgs/msg/JointState``).

        Its offered QoS profiles are ``qos`` if given (e.g. those of a
        recording the messages come from, none if empty), else
        :func:`offered_qos` of ``qos_depth``.  Its message definition and
        type hash come from ``typestore`` (e.g. a bag reader's; default:
        Jazzy's, :func:`message_definition`).
        """
        writer = self._open()
        try:
            msgdef, rihs01 = (message_definition(msgtype) if typestore is None else
                              (typestore.generate_msgdef(msgtype, ros_version=2)[0],
                               typestore.hash_rihs01(msgtype)))
            connection = writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                offered_qos_profiles=[offered_qos(qos_depth)] if qos is None else list(qos))
        except _FAILURES as error:
            raise RecordingError(f'cannot add {topic} to bag {os.fspath(self.path)}: '
                                 f'{_describe(error)}') from None
        self.counts[topic] = 0
        return connection

    def _open(self) -> Writer:
        if self._writer is None:
            raise RecordingError(f'bag {os.fspath(self.path)} is closed')
        return self._writer

    def write_serialized(self, connection: Connection, data: bytes | memoryview,
                         timestamp_ns: int) -> None:
        """Store an already CDR-serialised message at ``timestamp_ns`` (log time)."""
        try:
            self._open().write(connection, timestamp_ns, data)
        except _FAILURES as error:
            raise RecordingError(f'cannot write bag {os.fspath(self.path)}: '
                                 f'{_describe(error)}') from None
        self.counts[connection.topic] += 1

    def write_rows(self, connections: Sequence[Connection], times: np.ndarray,
                   payloads: Sequence[np.ndarray]) -> None:
        """
        Write a block of samples: for each k, ``payloads[j][k]`` on ``connections[j]``.

        ``times`` (K,) are the log times [ns] in order; each payload is a
        (K, size) uint8 array of serialised messages.  The messages of sample
        k follow those of sample k - 1 in the bag, in ``connections`` order.
        """
        writer = self._open()
        try:
            if self.fast:
                writer.write_rows(connections, np.asarray(times, np.int64), payloads)
            else:
                for k, time in enumerate(np.asarray(times).tolist()):
                    for connection, payload in zip(connections, payloads):
                        writer.write(connection, time, payload[k].tobytes())
        except _FAILURES as error:
            raise RecordingError(f'cannot write bag {os.fspath(self.path)}: '
                                 f'{_describe(error)}') from None
        for connection in connections:
            self.counts[connection.topic] += len(times)

    @property
    def flushes(self) -> bool:
        """Whether :meth:`flush` writes the pending data (the fast path); else metadata only."""
        return self.fast

    def flush(self) -> Future | None:
        """
        Make what was written so far survive a crash; rewrite metadata.yaml, in the background.

        Through :mod:`.rosbags_fast` (:attr:`flushes`), the pending mcap
        chunk is closed and handed to the OS (sqlite3: committed); otherwise
        rosbags keeps it until it holds 1 MiB.  Then, in a thread of its own
        (so that the caller does not wait for the disk), ``metadata.yaml``
        gets the counts so far (written beside it and renamed over it: it is
        the old one or the new one), and the storage file and the directory
        are synced to the disk (``fsync``: a power cut keeps them too).
        Returns that work's future, or ``None`` when the previous one still
        runs (then this flush's metadata is left out).  A failure of that
        work is raised by the next call, or by :meth:`close`.
        """
        writer = self._open()
        self._raise_sync_error()
        try:
            if self.fast:
                writer.flush()
            text = self._metadata_text(writer)
        except Exception as error:   # OSError, WriterError, or rosbags' storage changed
            raise RecordingError(f'cannot write bag {os.fspath(self.path)}: '
                                 f'{_describe(error)}') from None
        if self._sync is not None and not self._sync.done():
            return None
        if self._syncer is None:
            self._syncer = ThreadPoolExecutor(1, thread_name_prefix='bag_sync')
        self._sync = self._syncer.submit(self._store, text)
        return self._sync

    def _raise_sync_error(self) -> None:
        """Raise the failure of the last background metadata write and sync, if it failed."""
        sync = self._sync
        if sync is not None and sync.done() and sync.exception() is not None:
            self._sync = None
            raise RecordingError(f'cannot write bag {os.fspath(self.path)}: '
                                 f'{_describe(sync.exception())}')

    def _metadata_text(self, writer: Writer) -> str:
        """Return metadata.yaml: rendered once per set of topics, its figures replaced later."""
        topics = len(writer.connections)
        if self._template is None or self._template[0] != topics:
            stand_ins = [_PLACEHOLDER + k for k in range(3 + topics)]
            self._template = topics, yaml.dump(
                bag_metadata(writer, self._storage_file, stand_ins), Dumper=_DUMPER,
                default_flow_style=False)
        text = self._template[1]
        for k, value in enumerate(_numbers(writer)):
            text = text.replace(str(_PLACEHOLDER + k), str(value))
        return text

    def _store(self, text: str) -> None:
        """
        Sync the storage file, then replace metadata.yaml by ``text`` and sync it.

        In this order, metadata.yaml never counts more than the disk holds.
        """
        _sync(self.path / self._storage_file)
        partial = self.path / '.metadata.yaml.partial'
        try:
            partial.write_text(text, encoding='utf-8')
            _sync(partial)
            os.replace(partial, self.path / 'metadata.yaml')
        finally:
            partial.unlink(missing_ok=True)
        _sync(self.path)   # the rename

    def _join_sync(self) -> BaseException | None:
        """Wait for the background work to end; return its failure (``None`` if none)."""
        syncer, self._syncer = self._syncer, None
        if syncer is None:
            return None
        syncer.shutdown(wait=True)
        sync, self._sync = self._sync, None
        return sync.exception() if sync is not None else None

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` (or :meth:`abort`) has run."""
        return self._writer is None

    def close(self) -> None:
        """Write the index and ``metadata.yaml``; idempotent."""
        writer, self._writer = self._writer, None
        if writer is not None:
            failed = self._join_sync()   # before rosbags' metadata.yaml, which is final
            try:
                writer.close()
            except _FAILURES as error:
                raise RecordingError(f'cannot write bag {os.fspath(self.path)}: '
                                     f'{_describe(error)}') from None
            if failed is not None:
                raise RecordingError(f'cannot write bag {os.fspath(self.path)}: '
                                     f'{_describe(failed)}')

    def abort(self) -> None:
        """Stop writing without finishing the bag (the caller removes it, or reads it so)."""
        writer, self._writer = self._writer, None
        self._join_sync()
        if writer is not None:
            try:
                writer.abort()
            except Exception:   # an abort after a failure must not mask that failure
                pass

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
