"""
The node's recording (``record_bag``): its input and outputs in a bag that survives a crash.

Messages are written as they come (:class:`..io.bag_writer.BagWriter`).
``metadata.yaml`` is written at the start and, with what was written, made
to survive the process every :data:`FLUSH_PERIOD` (on the steady clock):
a SIGKILL, the OOM killer or a power cut loses at most that last stretch,
and the tools read the rest (``process_bag`` up to the last complete
record; ``repair_bag`` makes a proper bag of it).

The first failure to write (a full disk, an I/O error, a file size limit:
any :class:`..io.bag_writer.RecordingError`) stops the recording with one
ERROR line, and ``/diagnostics`` reports it (:meth:`Recording.status`); the
node goes on publishing, and what was written stays readable.
"""

from __future__ import annotations

import time
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ..io.bag_writer import BagWriter, RecordingError

#: How often the recording is made to survive a crash [s]: at most this much is lost.
FLUSH_PERIOD = 1.0


class Recording:
    """
    One node's bag, written message by message; stopped, not raised, by a write failure.

    ``path`` must not exist; ``storage`` is ``mcap`` or ``sqlite3``.  The
    constructor raises :class:`RecordingError` if the bag cannot be
    created (the node then refuses to start).  Add the topics known at the
    start with :meth:`add_topic`, then :meth:`start` writes the metadata and
    starts the flush timer.
    """

    def __init__(self, node: Node, path: str, storage: str) -> None:
        self.node = node
        self.bag: BagWriter | None = BagWriter(path, storage, fast=None)
        self.path = self.bag.path
        self.storage = storage
        #: Why the recording stopped (``None`` while it records).
        self.failure: str | None = None
        #: Messages written (up to a failure), and those the last flush made safe.
        self.messages = 0
        self.flushed = 0
        self._flushed_ns = 0
        self._timer: Any = None

    def add_topic(self, topic: str, msgtype: str, depth: int) -> Any:
        """
        Add a topic; return its connection (``None`` once the recording stopped).

        Before :meth:`start` a failure raises :class:`RecordingError`;
        after it, it stops the recording.
        """
        if self.bag is None:
            return None
        try:
            return self.bag.add_topic(topic, msgtype, depth)
        except RecordingError as error:
            if self._timer is None:
                raise
            self._stop(error)
            return None

    def start(self) -> None:
        """Write metadata.yaml now and flush every :data:`FLUSH_PERIOD` from now on."""
        if not self.bag.flushes:
            self.node.get_logger().warning(
                f'recording to {self.path} through the {self.bag.io}: rosbags\' storage '
                'cannot be flushed that way, a crash loses up to the last MiB written')
        self.bag.flush()   # raises RecordingError at the start: the node does not start
        self._flushed_ns = time.monotonic_ns()
        self.flushed = self.messages
        self._timer = self.node.create_timer(FLUSH_PERIOD, self.flush,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

    def write(self, connection: Any, data: bytes | memoryview, time_ns: int) -> None:
        """Write one serialised message at log time ``time_ns`` (nothing once stopped)."""
        bag = self.bag
        if bag is None or connection is None:
            return
        try:
            bag.write_serialized(connection, data, time_ns)
        except RecordingError as error:
            self._stop(error)
            return
        self.messages += 1

    def flush(self) -> None:
        """Make what was written survive a crash (the timer's callback)."""
        if self.bag is None:
            return
        try:
            self.bag.flush()
        except RecordingError as error:
            self._stop(error)
            return
        self._flushed_ns = time.monotonic_ns()
        self.flushed = self.messages

    def _stop(self, error: RecordingError) -> None:
        """Stop recording after a write failure: one ERROR line; what was written stays."""
        bag, self.bag = self.bag, None
        if self._timer is not None:
            self._timer.cancel()
        bag.abort()
        self.failure = str(error)
        self.node.get_logger().error(
            f'recording stopped: {error}; the node goes on without it. What was written '
            f'before stays in {self.path}, at least the {self.flushed} messages of the last '
            f'flush (process_bag reads it; repair_bag {self.path} OUTPUT makes a complete bag '
            'of it)')

    def close(self) -> str:
        """
        Finish the bag (index, summary, metadata.yaml); return what was recorded, in words.

        Raises :class:`RecordingError` if it cannot be finished (what was
        flushed stays readable); after a write failure it says so.
        """
        bag, self.bag = self.bag, None
        if self._timer is not None:
            self._timer.cancel()
        if bag is None:
            return (f'recording {self.path} stopped by a write failure ({self.failure}), '
                    f'at least {self.flushed} messages kept')
        try:
            bag.close()
        except RecordingError as error:
            self.failure = str(error)
            raise
        return f'closed bag {self.path}: {bag.counts}'

    def status(self) -> tuple[bool, str, dict[str, str]]:
        """Return (healthy, message, figures) for ``/diagnostics``."""
        values = {'Bag': str(self.path), 'Storage': self.storage,
                  'Messages written': str(self.messages),
                  'Messages flushed': str(self.flushed),
                  'Flush period (s)': f'{FLUSH_PERIOD:g}'}
        if self.failure is not None:
            return False, f'recording stopped: {self.failure}', values
        age = (time.monotonic_ns() - self._flushed_ns) * 1e-9
        values['Last flush (s ago)'] = f'{age:.1f}'
        return True, f'recording to {self.path}: {self.messages} messages', values
