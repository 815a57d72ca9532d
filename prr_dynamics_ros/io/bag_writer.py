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
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from rosbags.interfaces import (Connection, Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from ..schema import OUTPUT_QOS_DEPTH

#: Storage plugins by their rosbag2 names.
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
#: rosbag2 bag format version of ROS 2 Jazzy.
BAG_VERSION = 9
#: rosbag2's "infinite" duration in offered QoS profiles.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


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
        if fast is not False:   # imported (and probed) only when asked for
            from . import rosbags_fast
            if rosbags_fast.available(storage):
                kind = rosbags_fast.FastWriter
        #: Whether block writes take the fast path.
        self.fast = kind is not Writer
        try:
            self._writer: Writer | None = kind(self.path, version=BAG_VERSION,
                                               storage_plugin=STORAGES[storage])
            self._writer.open()
        except (WriterError, OSError) as error:
            raise RecordingError(f'cannot create bag {os.fspath(self.path)}: '
                                 f'{_describe(error)}') from None
        #: Messages written, by topic.
        self.counts: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, qos_depth: int = OUTPUT_QOS_DEPTH,
                  qos: Sequence[Qos] = ()) -> Connection:
        """
        Register ``topic`` of type ``msgtype`` (e.g. ``sensor_msgs/msg/JointState``).

        Its offered QoS profiles are ``qos`` if given (e.g. those of a
        recording the messages come from), else :func:`offered_qos` of
        ``qos_depth``.
        """
        writer = self._open()
        try:
            msgdef, rihs01 = message_definition(msgtype)
            connection = writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                offered_qos_profiles=list(qos) or [offered_qos(qos_depth)])
        except WriterError as error:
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
        except (WriterError, OSError) as error:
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
        except (WriterError, OSError) as error:
            raise RecordingError(f'cannot write bag {os.fspath(self.path)}: '
                                 f'{_describe(error)}') from None
        for connection in connections:
            self.counts[connection.topic] += len(times)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` (or :meth:`abort`) has run."""
        return self._writer is None

    def close(self) -> None:
        """Write the index and ``metadata.yaml``; idempotent."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()
            except (WriterError, OSError) as error:
                raise RecordingError(f'cannot write bag {os.fspath(self.path)}: '
                                     f'{_describe(error)}') from None

    def abort(self) -> None:
        """Stop writing without finishing the bag (the caller removes it)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.abort()
            except Exception:   # an abort after a failure must not mask that failure
                pass

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
