"""
The record framing of mcap files, enough to read one that was cut short.

A recorder killed by SIGKILL, or stopped by a full disk, leaves an mcap file
without its summary and footer, often with its last record cut short.
rosbags' reader needs the footer.  :func:`scan` walks the records from the
start (the MCAP specification's framing: opcode, uint64 length, body),
looks into each chunk (uncompressed, zstd or lz4; its CRC checked when it
has one) and stops at the first record that is not complete: the end of
the file, a torn record, bytes that are no record (a power cut can leave
zeros), or the data end record that starts a summary.  A chunk that is cut
short but uncompressed still gives the complete records at its start.

:meth:`Scan.path_view` is then a view of the file for rosbags: the complete
records (the torn chunk replaced by one of its complete records), then a
footer without a summary.  rosbags reads any path of its ``RPath``
protocol (``rosbags.interfaces.typing``), scans an mcap without a
summary, and so gives the recovered messages through its public
``AnyReader``.  The file itself is only read.
"""

from __future__ import annotations

import bisect
import io
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable

__all__ = ['MAGIC', 'RecoveredPath', 'Scan', 'scan']

#: The magic bytes at both ends of an mcap file.
MAGIC = b'\x89MCAP0\r\n'
_HEADER, _FOOTER, _CHANNEL, _MESSAGE, _CHUNK, _DATA_END = 0x01, 0x02, 0x04, 0x05, 0x06, 0x0F
#: Opcodes of the specification (0x80 and above are for users): anything else is no record.
_KNOWN = range(0x01, 0x11)
_RECORD = struct.Struct('<BQ')
_END = 'the end of the file'
_CHUNK_HEAD = struct.Struct('<QQQI')   # message start and end time, uncompressed size, crc
_MESSAGE_HEAD = struct.Struct('<HIQ')  # channel, sequence, log time


def _decompressor(compression: str) -> Callable[[bytes], bytes] | None:
    """Return the decompression of a chunk's ``compression``; ``None`` if it is unknown."""
    if compression == '':
        return bytes
    if compression == 'zstd':
        try:
            from compression import zstd   # Python 3.14
        except ImportError:
            from backports import zstd     # what rosbags uses before 3.14
        return zstd.decompress
    if compression == 'lz4':
        import lz4.frame
        return lz4.frame.decompress
    return None


@dataclass
class Scan:
    """
    What :func:`scan` found in an mcap file: its complete records, and where and why it stopped.

    ``end`` is the offset after the last complete record taken; ``reason``
    says why the scan stopped there (``None``: at the file's data end or
    footer, nothing lost); ``counts`` are the complete messages by topic,
    ``first_ns``/``last_ns`` their smallest and largest log time [ns].
    """

    path: Path
    size: int
    end: int = 0
    reason: str | None = None
    counts: dict[str, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None
    #: Whether the data section was ended (data end record or footer): the file was closed.
    closed: bool = False
    #: Messages taken from a chunk that is cut short (a part of its records).
    partial: int = 0
    #: The view's pieces: (offset, length) of the file, or bytes made up here.
    pieces: list[tuple[int, int] | bytes] = field(default_factory=list)
    channels: dict[int, str] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        """Complete messages found."""
        return sum(self.counts.values())

    def where(self) -> str:
        """Say where the scan stopped and why, e.g. ``up to byte 1,024 of 2,000, before ...``."""
        text = f'up to byte {self.end:,} of {self.size:,}'
        if self.reason == _END:
            return text + ', the end of the file'
        return text + (f', before {self.reason}' if self.reason else '')

    def path_view(self) -> RecoveredPath:
        """Return the view of the complete records, ended by a footer, for rosbags' reader."""
        footer = _RECORD.pack(_FOOTER, 20) + struct.pack('<QQI', 0, 0, 0) + MAGIC
        return RecoveredPath(self.path, [*self.pieces, footer])

    def take(self, tally: _Tally) -> None:
        """Add the channels and messages of records taken into the view."""
        self.channels.update(tally.channels)
        for channel, count in tally.counts.items():
            topic = self.channels.get(channel, f'channel {channel}')
            self.counts[topic] = self.counts.get(topic, 0) + count
        if tally.first_ns is not None:
            self.first_ns = tally.first_ns if self.first_ns is None else min(self.first_ns,
                                                                             tally.first_ns)
            self.last_ns = tally.last_ns if self.last_ns is None else max(self.last_ns,
                                                                          tally.last_ns)

    def add_piece(self, piece: tuple[int, int] | bytes) -> None:
        """Append a piece to the view (a range of the file right after the last one joins it)."""
        last = self.pieces[-1] if self.pieces else None
        if isinstance(piece, tuple) and isinstance(last, tuple) and sum(last) == piece[0]:
            self.pieces[-1] = (last[0], last[1] + piece[1])
        else:
            self.pieces.append(piece)


@dataclass
class _Tally:
    """Channels and messages of a run of records (by channel id), with message times [ns]."""

    channels: dict[int, str] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None

    def add(self, opcode: int, body: memoryview) -> None:
        """Count one complete record: a channel's topic, a message."""
        if opcode == _CHANNEL and len(body) >= 8:
            channel, _, size = struct.unpack_from('<HHI', body)
            self.channels[channel] = bytes(body[8:8 + size]).decode(errors='replace')
        elif opcode == _MESSAGE and len(body) >= _MESSAGE_HEAD.size:
            channel, _, log_time = _MESSAGE_HEAD.unpack_from(body)
            self.counts[channel] = self.counts.get(channel, 0) + 1
            self.first_ns = log_time if self.first_ns is None else min(self.first_ns, log_time)
            self.last_ns = log_time if self.last_ns is None else max(self.last_ns, log_time)


def _records(data: memoryview) -> tuple[int, str | None, _Tally]:
    """
    Walk the records of ``data`` (a chunk's) up to the first that is not complete.

    Return the bytes the complete ones fill, why the walk stopped (``None``:
    at the end of ``data``) and their tally.
    """
    pos, end, tally = 0, len(data), _Tally()
    while pos < end:
        if pos + 9 > end:
            return pos, 'a record cut short', tally
        opcode, length = _RECORD.unpack_from(data, pos)
        if opcode not in _KNOWN and opcode < 0x80:
            return pos, f'bytes that are no record (opcode {opcode:#04x})', tally
        if pos + 9 + length > end:
            return pos, 'a record cut short', tally
        tally.add(opcode, data[pos + 9:pos + 9 + length])
        pos += 9 + length
    return pos, None, tally


def _chunk_record(tally: _Tally, size: int) -> bytes:
    """Return a new uncompressed chunk record's bytes up to its ``size`` bytes of records."""
    head = _CHUNK_HEAD.pack(tally.first_ns or 0, tally.last_ns or 0, size, 0) \
        + struct.pack('<IQ', 0, size)
    return _RECORD.pack(_CHUNK, len(head) + size) + head


def _chunk(found: Scan, handle: BinaryIO, offset: int, length: int) -> bool:
    """
    Take the chunk record at ``offset`` into ``found``; return whether it was whole.

    A whole chunk whose records are all complete is taken as it is.  Of one
    cut short (uncompressed), or whose records end in a torn one, a new
    chunk of its complete records is taken, and the scan stops there.
    """
    found.end = offset
    available = min(length, found.size - offset - 9)
    handle.seek(offset + 9)
    body = memoryview(handle.read(available))
    head = _CHUNK_HEAD.size + 4
    if len(body) >= head:
        head += 8 + struct.unpack_from('<I', body, _CHUNK_HEAD.size)[0]
    if len(body) < head:
        found.reason = 'a chunk record cut short'
        return False
    _, _, raw_size, crc = _CHUNK_HEAD.unpack_from(body)
    compression = bytes(body[_CHUNK_HEAD.size + 4:head - 8]).decode(errors='replace')
    stored, = struct.unpack_from('<Q', body, head - 8)
    decompress = _decompressor(compression)
    if decompress is None:
        found.reason = f'a chunk compressed with {compression!r}, which is not supported'
        return False
    if available == length and head + stored <= len(body):
        try:
            data = decompress(bytes(body[head:head + stored]))
        except Exception as error:   # any codec's error: the chunk is damaged
            found.reason = f'a damaged chunk ({type(error).__name__}: {error})'
            return False
        if len(data) != raw_size or (crc and zlib.crc32(data) != crc):
            found.reason = 'a chunk whose records do not match its size or checksum'
            return False
        filled, reason, tally = _records(memoryview(data))
        if reason is None:
            found.take(tally)
            found.add_piece((offset, 9 + length))
            return True
        found.reason = f'{reason} inside a chunk'
        piece: tuple[int, int] | bytes = data[:filled] if compression else (
            offset + 9 + head, filled)
    elif compression:
        found.reason = 'a compressed chunk record cut short'
        return False
    else:
        found.reason = 'a chunk record cut short'
        filled, _, tally = _records(body[head:head + min(stored, raw_size)])
        piece = (offset + 9 + head, filled)
    found.end = offset + 9 + head + filled
    if filled:
        found.take(tally)
        found.partial = sum(tally.counts.values())
        found.add_piece(_chunk_record(tally, filled))
        found.add_piece(piece)
    return False


def scan(path: str | os.PathLike) -> Scan:
    """
    Walk the records of the mcap file ``path``; return its complete part (:class:`Scan`).

    Raises ``ValueError`` if the file does not start as an mcap file
    (magic and header record), ``OSError`` if it cannot be read.
    """
    path = Path(path)
    found = Scan(path, path.stat().st_size)
    with path.open('rb') as handle:
        head = handle.read(17)
        if head[:8] != MAGIC or len(head) < 17 or head[8] != _HEADER:
            raise ValueError(f'{path} is not an mcap file (no magic and header record)')
        pos = 17 + _RECORD.unpack_from(head, 8)[1]
        if pos > found.size:
            raise ValueError(f'{path} is cut short inside its header record')
        found.add_piece((0, pos))
        while True:
            handle.seek(pos)
            head = handle.read(9)
            if len(head) < 9:
                found.reason = 'a record cut short' if head else _END
                break
            opcode, length = _RECORD.unpack(head)
            if opcode in (_FOOTER, _DATA_END):
                found.closed = True
                break
            if opcode not in _KNOWN and opcode < 0x80:
                found.reason = f'bytes that are no record (opcode {opcode:#04x})'
                break
            if opcode == _CHUNK:
                if not _chunk(found, handle, pos, length):
                    return found
            elif pos + 9 + length > found.size:
                found.reason = 'a record cut short'
                break
            else:
                if opcode in (_CHANNEL, _MESSAGE):
                    tally = _Tally()
                    tally.add(opcode, memoryview(handle.read(length)))
                    found.take(tally)
                found.add_piece((pos, 9 + length))
            pos += 9 + length
        found.end = pos
    return found


class _View(io.RawIOBase):
    """A read-only file made of pieces: ranges of a real file and bytes."""

    def __init__(self, path: Path, pieces: list[tuple[int, int] | bytes]) -> None:
        super().__init__()
        self._file = path.open('rb')
        self._pieces = []
        start = 0
        for piece in pieces:
            length = len(piece) if isinstance(piece, bytes) else piece[1]
            self._pieces.append((start, length, piece))
            start += length
        self.size = start
        self._starts = [start for start, _, _ in self._pieces]
        self._pos = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self.size}[whence]
        self._pos = max(0, base + offset)
        return self._pos

    def readinto(self, buffer: Any) -> int:
        out = memoryview(buffer).cast('B')
        done = 0
        index = max(0, bisect.bisect_right(self._starts, self._pos) - 1)
        while done < len(out) and index < len(self._pieces) and self._pos < self.size:
            start, length, piece = self._pieces[index]
            skip = self._pos - start
            take = min(length - skip, len(out) - done)
            if isinstance(piece, bytes):
                out[done:done + take] = piece[skip:skip + take]
            else:
                self._file.seek(piece[0] + skip)
                if self._file.readinto(out[done:done + take]) != take:
                    raise OSError(f'{self._file.name} changed while it was read')
            done += take
            self._pos += take
            index += 1
        return done

    def close(self) -> None:
        if not self.closed:
            self._file.close()
        super().close()


@dataclass(frozen=True)
class _Stat:
    st_size: int


class RecoveredPath:
    """
    A path, for rosbags' readers, whose file is the complete part of a cut-short mcap file.

    Implements rosbags' reader path protocol (``RPath``): it names a
    ``.mcap`` file that exists and opens as the view of :meth:`Scan.path_view`.
    """

    def __init__(self, path: Path, pieces: list[tuple[int, int] | bytes]) -> None:
        self.source = path
        self._pieces = pieces
        self.name, self.stem, self.suffix = path.name, path.stem, '.mcap'

    def exists(self) -> bool:
        """Whether the file is there (it is: it has been scanned)."""
        return True

    def is_dir(self) -> bool:
        """Say it is no directory: a file."""
        return False

    def open(self, mode: str = 'rb', *args: Any, **kwargs: Any) -> BinaryIO:
        """Open the view for reading (binary only)."""
        if mode != 'rb':
            raise ValueError(f'{self.source}: the recovered view opens as rb only, not {mode}')
        return io.BufferedReader(_View(self.source, self._pieces), 1 << 16)

    def stat(self, *, follow_symlinks: bool = True) -> _Stat:
        """Return the view's size."""
        return _Stat(sum(len(p) if isinstance(p, bytes) else p[1] for p in self._pieces))

    def read_text(self, encoding: str | None = None) -> str:
        """Not a text file."""
        raise OSError(f'{self.source}: a recovered mcap view is not text')

    def __truediv__(self, key: Any) -> Path:
        return self.source / key

    def __fspath__(self) -> str:
        return os.fspath(self.source)

    def __str__(self) -> str:
        return str(self.source)
