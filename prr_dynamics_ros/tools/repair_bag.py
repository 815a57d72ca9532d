"""
``repair_bag``: a proper rosbag2 bag from a recording that was not closed.

A recorder killed (SIGKILL, the OOM killer, a power cut) or stopped by a
full disk leaves a bag without ``metadata.yaml``, an mcap file without its
summary (often with a torn last record), or a .db3 beside its sqlite
journal.  ``repair_bag INPUT OUTPUT`` reads INPUT up to its last complete
record (:func:`..io.bags.open_reader`: the line it prints says how many
messages and where it stopped) and writes OUTPUT, a new bag of every topic
with the same messages, log times, types and offered QoS, indexed and with
its metadata, as ``ros2 bag reindex`` and ``mcap recover`` do.  A complete
INPUT is copied the same way.  OUTPUT is built beside its path and renamed
into place when complete; INPUT is only read.

Exit codes: 0 done, 1 unreadable input or cannot write, 2 bad usage, 130
interrupted (SIGINT), 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from rosbags.interfaces import ConnectionExtRosbag2

from ..io.bag_writer import BagWriter, RecordingError
from ..io.bags import BagError, open_reader, STORAGES
from .cli import check_output_directory, Staged, warner, write_outputs

PROG = 'repair_bag'


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Write a complete rosbag2 bag (indexed, with metadata.yaml) from a '
                    'recording that was not closed: no metadata.yaml, an mcap file without '
                    'summary or cut short, a .db3 beside its sqlite journal.  INPUT is read '
                    'up to its last complete record; it is left as it is.')
    parser.add_argument('input', metavar='INPUT', type=Path,
                        help='the recording: a rosbag2 bag directory, or its .mcap or .db3')
    parser.add_argument('output', metavar='OUTPUT', type=Path, help='new rosbag2 bag')
    parser.add_argument('--storage', choices=sorted(STORAGES),
                        help="storage of OUTPUT (default: INPUT's)")
    parser.add_argument('--overwrite', action='store_true', help='replace OUTPUT if it exists')
    parser.add_argument('--quiet', action='store_true', help='no summary line')
    return parser


def _check_paths(source: Path, output: Path, overwrite: bool) -> None:
    """Refuse an OUTPUT that exists, lies in INPUT (or INPUT in it) or has no directory."""
    if not source.exists():
        raise BagError(f'input bag {str(source)!r} does not exist')
    if source.suffix == '.bag':
        raise BagError(f'INPUT {str(source)!r} is a ROS 1 bag; {PROG} repairs rosbag2 '
                       'recordings')
    resolved, where = source.resolve(), output.resolve()
    if where == resolved or resolved in where.parents or where in resolved.parents:
        raise BagError(f'OUTPUT {str(output)!r} would overwrite the input bag')
    if (output.exists() or output.is_symlink()) and not overwrite:
        raise BagError(f'OUTPUT {str(output)!r} exists (use --overwrite to replace it)')
    check_output_directory('OUTPUT', output, BagError)


@dataclass
class Repaired:
    """What :func:`repair` wrote: messages, topics, the storage, and whether INPUT was whole."""

    messages: int
    topics: int
    storage: str
    complete: bool

    def line(self, source: Path, output: Path, seconds: float) -> str:
        """Return the summary line."""
        state = 'was complete already: copied' if self.complete else 'repaired'
        return (f'{PROG}: {self.messages} messages on {self.topics} topics -> {output} '
                f'({self.storage}); {str(source)!r} {state} in {seconds:.2f} s')


def _storage_of(source: Path, stored: Path | None) -> str:
    """Return the storage of bag ``source`` (its storage file ``stored``, if known)."""
    files = [stored] if stored is not None else [source] if source.is_file() else sorted(
        source.glob('*.db3'))
    return 'sqlite3' if any(f.suffix == '.db3' for f in files) else 'mcap'


def repair(source: Path, output: Path, storage: str | None = None,
           report: Callable[[str], None] | None = None) -> Repaired:
    """
    Copy every message of bag ``source`` (recovered if need be) into a new bag ``output``.

    ``storage``: ``mcap`` or ``sqlite3`` (``None``: the input's); ``report``
    gets the line about the recovery.  Raises :class:`BagError` for an
    unreadable input or an output that cannot be written (then ``output``
    is left for the caller to remove).
    """
    reader, recovery = open_reader(source)
    try:
        if recovery is not None and report is not None:
            report(recovery.line())
        if not reader.is2:
            raise BagError(f'INPUT {str(source)!r} is a ROS 1 bag; {PROG} repairs rosbag2 '
                           'recordings')
        storage = storage or _storage_of(source, recovery.storage if recovery else None)
        count = 0
        try:
            bag = BagWriter(output, storage)
            try:
                targets = {c.id: bag.add_topic(
                    c.topic, c.msgtype, typestore=reader.typestore,
                    qos=c.ext.offered_qos_profiles if isinstance(c.ext, ConnectionExtRosbag2)
                    else ()) for c in reader.connections}
                messages = reader.messages()
                while True:
                    try:
                        item = next(messages, None)
                    except Exception as error:   # rosbags' error on a record it cannot read
                        raise BagError(f'cannot read bag {str(source)!r} after {count} '
                                       f'messages: {type(error).__name__}: {error}') from None
                    if item is None:
                        break
                    connection, log_time, raw = item
                    bag.write_serialized(targets[connection.id], raw, log_time)
                    count += 1
                bag.close()
            except BaseException:
                bag.abort()
                raise
        except RecordingError as error:
            raise BagError(str(error)) from None
    finally:
        reader.close()
    return Repaired(count, len(targets), storage, recovery is None)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool; return the exit code."""
    args = _parser().parse_args(argv)
    began = time.perf_counter()
    done: list[Repaired] = []

    def work(staged: Staged) -> None:
        _check_paths(args.input, args.output, args.overwrite)
        done.append(repair(args.input, staged.directory(args.output), args.storage,
                           warner(PROG)))

    code = write_outputs(PROG, work, (BagError, OSError))
    if code == 0 and not args.quiet:
        print(done[0].line(args.input, args.output, time.perf_counter() - began))
    return code


if __name__ == '__main__':
    sys.exit(main())
