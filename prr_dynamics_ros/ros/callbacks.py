"""
The node's callbacks: kept alive through unexpected exceptions, and a bounded input backlog.

**Unexpected exceptions.**  An exception that leaves a callback ends
rclpy's ``spin_once`` and, with the EventsExecutor, also the rest of the
event it was handling: the messages of that event that were not taken yet
stay in the subscription's history until later arrivals take them, late.
So no exception may leave the node's callbacks, except the errors that make
the node useless (:data:`FATAL`): :func:`guarded` wraps a callback so that
any other exception is logged (throttled: the first of each type and place,
then one per throttle period, with its type, message and where it was
raised) and the node goes on.  The per-sample path counts the sample as
dropped (``internal error``) instead (:class:`Backlog`'s ``process``).

**Overload.**  The EventsExecutor queues one event per arriving message, in
memory and without a bound, and takes the message when its event comes up:
when messages arrive faster than the node processes them, its queue (and the
process's memory) grows for as long as that lasts, and every other callback
(the diagnostics, parameter changes) waits behind it.  With such an
executor, a message that comes while the node is behind (within
:data:`BEHIND` of the end of the previous one, or while others wait) only
goes into a :class:`Backlog` of at most ``capacity`` messages (the node's
``input_qos_depth``; when it is full the oldest waiting message is dropped,
counted as ``overload``), and the messages are processed by executor tasks
of at most :data:`BATCH` messages each.  Each task is queued behind the
events that arrived while the previous one ran, and those events cost only
an append each: the executor's queue holds at most the events of one task's
duration, whatever the input rate the executor can take in, and the node
spends its time on the newest messages.  A message that finds the node idle
is processed at once, in its callback, as before.  A wait-set executor
(SingleThreadedExecutor) takes a message only when it runs its callback
(what waits is bounded by the subscription's history, keep last
``input_qos_depth``): there messages are processed in their callback, at
once.
"""

from __future__ import annotations

import collections
import functools
import time
import traceback
from typing import Any, Callable

#: Errors that stop the node: no memory left.  A bag that can no longer be written stops
#: the recording, not the node (:mod:`.recording`).
FATAL: tuple[type[BaseException], ...] = (MemoryError,)
#: Messages processed per executor task while a backlog waits.
BATCH = 16
#: A message that comes sooner than this after the node finished the previous one [ns] was
#: queued by the executor while the node worked: the node is behind.  Idle between messages
#: at up to a few kHz, it is not.
BEHIND = 100_000


def where(error: BaseException) -> tuple[str, str, int]:
    """Return ``error``'s type name, and the file and line that raised it (a throttling key)."""
    frames = traceback.extract_tb(error.__traceback__)
    if not frames:
        return type(error).__name__, '', 0
    return type(error).__name__, frames[-1].filename, frames[-1].lineno or 0


def describe(error: BaseException) -> str:
    """Describe ``error`` in one line: its type, its message, and where it was raised."""
    name, filename, line = where(error)
    return f'{name}: {error}' + (f' (at {filename}:{line})' if filename else '')


def guarded(callback: Callable[..., Any], name: str,
            report: Callable[[object, str], None]) -> Callable[..., Any]:
    """
    Return ``callback`` that logs an unexpected exception instead of raising it.

    :data:`FATAL` errors are raised.  ``report(key, text)`` logs ``text``
    throttled by ``key``; ``name`` says which callback it was.
    """
    @functools.wraps(callback)
    def run(*args: Any) -> Any:
        try:
            return callback(*args)
        except FATAL:
            raise
        except Exception as error:
            report(('callback', name, *where(error)),
                   f'unexpected {describe(error)} in the {name} callback; the node goes on')
            return None
    return run


class Backlog:
    """
    The joint_states messages waiting for the pipeline: at most ``capacity``, the oldest dropped.

    ``process(data)`` handles one raw message.  Until :meth:`defer_to` is
    called, :meth:`push` processes at once; after, when the node is idle
    (nothing waits, and the previous message was done :data:`BEHIND` ago).
    The messages dropped because the backlog was full are counted in
    :attr:`overflowed` (:meth:`take_overflowed` hands the count over): behind,
    :meth:`push` costs an append, a comparison and an increment.
    """

    def __init__(self, process: Callable[[bytes], None], capacity: int) -> None:
        self._process = process
        self.capacity = capacity
        self._waiting: collections.deque[bytes] = collections.deque(maxlen=capacity)
        self._schedule: Callable[[Callable[[], None]], Any] | None = None
        self._scheduled = False
        self._idle_since = 0   # monotonic ns when the last message was done
        #: Messages dropped because the backlog was full, not yet handed over.
        self.overflowed = 0

    def defer_to(self, schedule: Callable[[Callable[[], None]], Any]) -> None:
        """From now on, process in tasks that ``schedule(task)`` queues (executor.create_task)."""
        self._schedule = schedule

    def __len__(self) -> int:
        """Return the number of messages waiting."""
        return len(self._waiting)

    def push(self, data: bytes) -> None:
        """Take one arriving message (the subscription's callback)."""
        if self._schedule is None:
            self._process(data)
            return
        if not self._scheduled:
            if time.monotonic_ns() - self._idle_since >= BEHIND:   # idle: at once
                self._process(data)
                self._idle_since = time.monotonic_ns()
                return
            self._scheduled = True
            self._schedule(self._drain)
        waiting = self._waiting
        if len(waiting) == self.capacity:
            self.overflowed += 1    # the append drops the oldest
        waiting.append(data)

    def _drain(self) -> None:
        """Process up to :data:`BATCH` waiting messages; queue another task if more wait."""
        waiting, process = self._waiting, self._process
        try:
            for _ in range(min(BATCH, len(waiting))):
                process(waiting.popleft())
        finally:
            if waiting:
                self._schedule(self._drain)
            else:
                self._scheduled = False
                self._idle_since = time.monotonic_ns()

    def take_overflowed(self) -> int:
        """Return the messages dropped since the last call."""
        count, self.overflowed = self.overflowed, 0
        return count

    def clear(self) -> int:
        """Forget the waiting messages (at shutdown); return how many there were."""
        count = len(self._waiting)
        self._waiting.clear()
        return count
