"""
The one place that uses rosbags' private API: block writes, flushes and chunk reads of bags.

rosbags' public API writes and reads one message per Python call (a few µs
each); ``process_bag`` writes six messages per sample.  This module reaches
into rosbags' storage classes (``rosbags.rosbag2.storage_mcap`` and
``storage_sqlite3``, ``rosbags.rosbag2.reader``) to write a block of samples
with one numpy copy (mcap message indexes built with numpy, sqlite3 with one
``executemany``) and to read an mcap topic chunk by chunk.  It also flushes
a recording (:meth:`FastWriter.flush`), which rosbags' public API cannot:
its mcap storage closes a chunk only past 1 MiB, its sqlite3 storage
commits only at close.  Nothing else in the package imports private
rosbags names.

The first call of :func:`available` (or :func:`status`) for a storage, mcap
or sqlite3, probes it, once per process: the names must be there and a tiny
round trip (two messages written to a bag of that storage in a private
temporary directory, removed after, read back with the public
``rosbags.highlevel.AnyReader`` and, for mcap, with the chunk reader) must
give the messages back.  Importing this module writes nothing.  If anything
fails, or ``PRR_DYNAMICS_FAST_BAGS=0`` is set, :func:`available` is false and
the callers use the public API; one INFO record of logger
``prr_dynamics_ros.io.rosbags_fast`` per storage says which path runs
(:func:`status`), at the probe.
"""

from __future__ import annotations

import logging
import os
import struct
import tempfile
import threading
from collections import defaultdict
from io import BytesIO
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
from rosbags.rosbag2 import ReaderError, StoragePlugin, Writer, WriterError

#: Environment variable that switches the fast path off (``0``).
SWITCH = 'PRR_DYNAMICS_FAST_BAGS'
#: Uncompressed size at which an mcap chunk is closed (as rosbags does).
MCAP_CHUNK_BYTES = 1 << 20
_RECORD = struct.Struct('<BQ').unpack_from
_MESSAGE = struct.Struct('<HIQ').unpack_from

try:
    from rosbags.rosbag2.reader import DirectoryReader
    from rosbags.rosbag2.storage_mcap import (
        decompress, McapReader, McapWriter, PendingChunk, read_exact, write_record,
        write_string, write_uint64)
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

    class _McapStorage(McapWriter):
        """rosbags' mcap storage plus block writes, their message indexes kept in numpy."""

        def __init__(self, path: Path, compression: Any) -> None:
            super().__init__(path, compression)
            self._index: dict[int, list[np.ndarray]] = defaultdict(list)

        def write_rows(self, ids: Sequence[int], times: np.ndarray,
                       payloads: Sequence[np.ndarray]) -> None:
            """Write, for each sample k, payloads[j][k] on channel ids[j] at times[k]."""
            count = len(times)
            stamps = np.asarray(times, '<u8').view(np.uint8).reshape(count, 8)
            width = sum(31 + p.shape[1] for p in payloads)
            rows = np.empty((count, width), np.uint8)
            starts, column = [], 0
            for channel, payload in zip(ids, payloads):
                starts.append(column)
                rows[:, column:column + 15] = np.frombuffer(struct.pack(
                    '<BQHI', 0x05, 22 + payload.shape[1], channel, 0), np.uint8)
                rows[:, column + 15:column + 23] = rows[:, column + 23:column + 31] = stamps
                rows[:, column + 31:column + 31 + payload.shape[1]] = payload
                column += 31 + payload.shape[1]
            begin = 0
            while begin < count:
                bio = self.chunk.bio
                end = min(count, begin + max(1, (MCAP_CHUNK_BYTES - bio.tell()) // width))
                offsets = bio.tell() + width * np.arange(end - begin, dtype=np.int64)
                bio.write(rows[begin:end])
                low, high = int(times[begin:end].min()), int(times[begin:end].max())
                for channel, start in zip(ids, starts):
                    self._index[channel].append(np.stack([times[begin:end], offsets + start], 1))
                    self.channel_stats[channel] += end - begin
                self.message_start_time = min(low, self.message_start_time)
                self.message_end_time = max(high, self.message_end_time)
                self.chunk.message_start_time = min(low, self.chunk.message_start_time)
                self.chunk.message_end_time = max(high, self.chunk.message_end_time)
                begin = end
                if bio.tell() >= MCAP_CHUNK_BYTES:
                    self.close_chunk()

        def flush(self) -> None:
            """Close the pending chunk if it holds messages; hand the file's buffer to the OS."""
            if self.chunk.msgs or self._index:
                self.close_chunk()
            self.bio.flush()

        def close_chunk(self) -> None:
            """Close the chunk: its record, message indexes (rosbags' and ours), index entry."""
            data = self.chunk.bio.getvalue()
            compressed = self.compressor(data)
            rec = BytesIO()
            rec.write(struct.pack('<QQQI', self.chunk.message_start_time,
                                  self.chunk.message_end_time, len(data), 0))
            write_string(rec, self.compression)
            write_uint64(rec, len(compressed))
            rec.write(compressed)
            chunk_start = self.bio.tell()
            write_record(self.bio, 0x06, rec)
            chunk_end = self.bio.tell()
            offsets = []
            for channel in sorted(set(self._index) | set(self.chunk.msgs)):
                parts = [*self._index.get(channel, ()),
                         np.array(self.chunk.msgs.get(channel, []), np.int64).reshape(-1, 2)]
                entries = np.concatenate(parts).astype('<u8')
                entries = entries[np.lexsort((entries[:, 1], entries[:, 0]))]   # by log time
                offsets.append((channel, self.bio.tell()))
                rec = BytesIO()
                rec.write(struct.pack('<HI', channel, entries.nbytes) + entries.tobytes())
                write_record(self.bio, 0x07, rec)
            rec = BytesIO()
            rec.write(struct.pack('<QQQQI', self.chunk.message_start_time,
                                  self.chunk.message_end_time, chunk_start,
                                  chunk_end - chunk_start, len(offsets) * 10))
            for channel, offset in offsets:
                rec.write(struct.pack('<HQ', channel, offset))
            write_uint64(rec, self.bio.tell() - chunk_end)
            write_string(rec, self.compression)
            rec.write(struct.pack('<QQ', len(compressed), len(data)))
            self.chunks.append(rec)
            self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
            self._index = defaultdict(list)

    class _Sqlite3Storage(Sqlite3Writer):
        """rosbags' sqlite3 storage plus block writes (one executemany per block) and flushes."""

        def __init__(self, path: Path, compression: Any) -> None:
            super().__init__(path, compression)
            self._wal = False

        def flush(self) -> None:
            """
            Commit what is written, in WAL mode, copied into the .db3 (a checkpoint).

            In WAL mode an open transaction never touches the .db3 file, so a
            reader of it alone (rosbags opens it immutable) sees the last
            commit after a crash of the process.  sqlite does not sync to the
            disk itself (``synchronous=OFF``, as rosbag2's default): the
            caller syncs the .db3 after the checkpoint, in the background.
            """
            self.conn.commit()
            if not self._wal:
                self.conn.execute('PRAGMA journal_mode=WAL')
                self.conn.execute('PRAGMA synchronous=OFF')
                self._wal = True
            self.conn.execute('PRAGMA wal_checkpoint(PASSIVE)')

        def close(self, version: int, metadata: str) -> None:
            """Close as rosbags does, back in the rollback journal mode (no -wal file left)."""
            if self._wal:
                self.conn.commit()
                self.conn.execute('PRAGMA journal_mode=DELETE')
            super().close(version, metadata)

        def write_rows(self, ids: Sequence[int], times: np.ndarray,
                       payloads: Sequence[np.ndarray]) -> None:
            """Write, for each sample k, payloads[j][k] on topic ids[j] at times[k]."""
            self.cursor.executemany(
                'INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)',
                ((channel, time, payload[k].tobytes()) for k, time in enumerate(times.tolist())
                 for channel, payload in zip(ids, payloads)))

    class FastWriter(Writer):
        """rosbags' rosbag2 writer with :meth:`write_rows` (block writes) and :meth:`flush`."""

        STORAGE_PLUGINS = {StoragePlugin.SQLITE3: _Sqlite3Storage,
                           StoragePlugin.MCAP: _McapStorage}

        def write_rows(self, connections: Sequence[Any], times: np.ndarray,
                       payloads: Sequence[np.ndarray]) -> None:
            """Write payloads[j][k] (uint8 rows) on connections[j] at times[k] [ns], k in order."""
            if self.storage is None:
                raise WriterError('Bag was not opened.')
            if not len(times):
                return
            self.storage.write_rows([c.id for c in connections], times, payloads)
            for connection in connections:
                self.counts[connection.id] += len(times)
            self.min_timestamp = min(self.min_timestamp, int(times.min()))
            self.max_timestamp = max(self.max_timestamp, int(times.max()))

        def flush(self) -> None:
            """Hand what is written to the OS: mcap, the pending chunk; sqlite3, committed."""
            if self.storage is None:
                raise WriterError('Bag was not opened.')
            self.storage.flush()
except (ImportError, AttributeError, TypeError) as error:   # rosbags' internals changed
    _MISSING: Exception | None = error
else:
    _MISSING = None


def _mcap_chunk(storage: Any, chunk: Any, ids: set[int]) -> tuple[np.ndarray, list[bytes]]:
    """Return (log times, raw messages) of channels ``ids`` in one chunk, in log order."""
    bio = storage.bio
    bio.seek(chunk.chunk_start_offset + 9 + 24)
    crc = int.from_bytes(read_exact(bio, 4), 'little')
    bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    data = decompress(read_exact(bio, chunk.compressed_size), chunk.compression,
                      chunk.uncompressed_size, crc)
    times, raws, pos, end = [], [], 0, len(data)
    while pos + 9 <= end:
        opcode, length = _RECORD(data, pos)
        if opcode == 0x05:
            if length < 22 or pos + 9 + length > end:
                raise ReaderError(f'Invalid message record length {length}.')
            channel, _, time = _MESSAGE(data, pos + 9)
            if channel in ids:
                times.append(time)
                raws.append(data[pos + 31:pos + 9 + length])
        pos += 9 + length
    if pos != end:
        raise ReaderError('Chunk records exceed the chunk.')
    stamps = np.array(times, np.int64)
    if np.any(stamps[1:] < stamps[:-1]):
        order = np.argsort(stamps, kind='stable')
        stamps, raws = stamps[order], [raws[i] for i in order]
    return stamps, raws


def mcap_chunks(reader: Any, topic: str) -> Iterator[tuple[np.ndarray, list[bytes]]] | None:
    """
    Return an iterator over (log times [ns], raw messages) of ``topic``, chunk by chunk.

    ``reader`` is an open ``rosbags.highlevel.AnyReader`` of one rosbag2 bag.
    ``None`` when the bag is not plain indexed mcap whose chunks holding the
    topic follow one another in time (then read it with the public reader).
    """
    if not reader.is2 or len(reader.readers) != 1:
        return None
    storage = getattr(reader.readers[0], 'storage', None)
    storages = [storage] if isinstance(storage, McapReader) else []
    if (isinstance(storage, DirectoryReader) and storage.metadata.compression_mode != 'message'
            and storage.storages and all(isinstance(s, McapReader) for s in storage.storages)):
        storages = list(storage.storages)
    plan = []
    for storage in storages:
        ids = {c.id for c in storage.connections if c.topic == topic}
        chunks = sorted((c for c in storage.chunks if any(c.channel_count.get(i) for i in ids)),
                        key=lambda c: (c.message_start_time, c.chunk_start_offset))
        expected = sum(c.msgcount for c in storage.connections if c.id in ids)
        if (sum(c.channel_count.get(i, 0) for c in chunks for i in ids) != expected
                or any(a.message_end_time > b.message_start_time
                       for a, b in zip(chunks, chunks[1:]))):
            return None
        plan += [(storage, chunk, ids) for chunk in chunks]
    if not storages:
        return None
    return (_mcap_chunk(*step) for step in plan)


#: The storages the fast path has, by their rosbag2 names.
PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


def _probe(storage: str) -> None:
    """
    Write two messages with :class:`FastWriter` into a ``storage`` bag; raise unless read back.

    Read with the public ``AnyReader`` and, for mcap, with :func:`mcap_chunks`
    too, in a private temporary directory removed after (also on an error or
    a stop signal's KeyboardInterrupt).
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    sent = np.array([[1, 2, 3, 4, 5, 6, 7, 8], [8, 7, 6, 5, 4, 3, 2, 1]], np.uint8)
    times = np.array([10, 20], np.int64)
    expected = [(10, sent[0].tobytes()), (20, sent[1].tobytes())]
    with tempfile.TemporaryDirectory(prefix='prr_dynamics_probe.') as tmp:
        path = Path(tmp) / storage
        writer = FastWriter(path, version=9, storage_plugin=PLUGINS[storage])
        writer.open()
        connection = writer.add_connection('/probe', 'builtin_interfaces/msg/Time',
                                           typestore=get_typestore(Stores.EMPTY))
        writer.write_rows([connection], times, [sent])
        writer.close()
        with AnyReader([path]) as reader:
            got = [(t, bytes(raw)) for _, t, raw in reader.messages()]
            if got != expected:
                raise ValueError(f'{storage}: read back {got}, wrote {expected}')
            if storage == 'mcap':
                chunks = list(mcap_chunks(reader, '/probe') or [])
                read = [(t, bytes(r)) for s, rs in chunks for t, r in zip(s.tolist(), rs)]
                if read != expected:
                    raise ValueError(f'mcap chunk reader gave {chunks}')


def _decide(storage: str) -> tuple[bool, str]:
    if os.environ.get(SWITCH, '1') == '0':
        return False, f'public rosbags API ({SWITCH}=0)'
    if _MISSING is not None:
        return False, f'public rosbags API (private names missing: {_MISSING})'
    try:
        _probe(storage)
    except Exception as error:   # any failure of the private API means: do not use it
        return False, f'public rosbags API (probe failed: {type(error).__name__}: {error})'
    return True, 'fast rosbags storage path'


_decisions: dict[str, tuple[bool, str]] = {}
_deciding = threading.Lock()


def _decided(storage: str) -> tuple[bool, str]:
    """Return (available, status) for ``storage``, probing it at its first call."""
    if storage not in PLUGINS:
        raise ValueError(f'storage must be one of {", ".join(PLUGINS)}, got {storage!r}')
    with _deciding:
        if storage not in _decisions:
            _decisions[storage] = _decide(storage)
            logging.getLogger(__name__).info('%s bag reading and writing: %s', storage,
                                             _decisions[storage][1])
        return _decisions[storage]


def available(storage: str = 'mcap') -> bool:
    """Return whether the fast path may be used for ``storage`` bags (the first call probes)."""
    return _decided(storage)[0]


def status(storage: str = 'mcap') -> str:
    """Return the path that runs for ``storage`` bags, in words (the first call probes)."""
    return _decided(storage)[1]
