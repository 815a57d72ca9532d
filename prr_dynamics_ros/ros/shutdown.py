"""
SIGINT and SIGTERM as a stop request that the nodes see between two callbacks.

rclpy's own signal handlers shut the context down from the signal while a
callback may still be publishing (``Failed to publish: publisher's context is
invalid``), and raise KeyboardInterrupt wherever the main thread is: inside a
callback, or inside ``destroy_node`` on a second Ctrl-C (``ros2 launch``
forwards SIGINT to the node that the terminal already sent it).  The nodes
therefore call ``rclpy.init`` with ``SignalHandlerOptions.NO`` and install
:class:`StopRequest`, whose handlers only record the request: the callback in
progress completes, :func:`spin` returns, and the node closes its bag,
destroys itself and shuts rclpy down in that order; further SIGINT/SIGTERM
meanwhile are recorded and change nothing, and ignored from the end of the
``with`` block on (Python's exit would otherwise restore their default
action, killing the process with -2 while it finalises).
"""

from __future__ import annotations

import signal
import sys
import time
from typing import Any, Callable, Sequence, TypeVar

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from . import callbacks

#: The signals that stop a node.
SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Longest wait [s] for work before the loop looks at the stop request again: Python runs
#: signal handlers only between bytecodes of the main thread, not while an executor waits.
POLL_PERIOD = 0.1
#: s between two log lines of the same unexpected exception out of the executor.
THROTTLE_PERIOD = 5.0

NodeType = TypeVar('NodeType', bound=Node)


class StopRequest:
    """
    Record the first of :data:`SIGNALS` (process-wide handlers) while in the ``with`` block.

    For a process's main function: on leaving the block the signals are
    ignored until the process exits.
    """

    def __init__(self) -> None:
        self.signal: int | None = None

    def __enter__(self) -> StopRequest:
        for sig in SIGNALS:
            signal.signal(sig, self._request)
        return self

    def __exit__(self, *exc_info: object) -> None:
        for sig in SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    def _request(self, signum: int, frame: Any) -> None:
        if self.signal is None:
            self.signal = signum

    @property
    def requested(self) -> bool:
        """Whether a stop signal came."""
        return self.signal is not None


def start_node(program: str, node_name: str, args: Sequence[str] | None,
               make_node: Callable[[], NodeType],
               invalid: tuple[type[Exception], ...]) -> NodeType | None:
    """
    Initialise rclpy without its signal handlers and build a node; None on invalid input.

    A bad ``--ros-args`` (rclpy's RCLError) is one ``program: error:`` line
    on stderr; an ``invalid`` exception from ``make_node`` (a bad parameter)
    is one FATAL line of ``node_name``'s logger, after which rclpy is shut
    down.  Call it inside the
    :class:`StopRequest` block, whose handlers then serve the node.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # rclpy reports bad --ros-args as RCLError
        print(f'{program}: error: {error}', file=sys.stderr)
        return None
    try:
        return make_node()
    except invalid as error:
        rclpy.logging.get_logger(node_name).fatal(f'invalid parameter: {error}')
        rclpy.try_shutdown()
        return None


def spin(node: Node, executor: Executor, stop: StopRequest,
         until: Callable[[], bool] = lambda: False) -> None:
    """
    Run ``node``'s callbacks on ``executor`` (holding ``node``) until ``stop`` or ``until()``.

    Also returns when the context is shut down from elsewhere, then also if
    a callback failed because of that (publishing on the invalid context).
    The errors that make a node useless (:data:`.callbacks.FATAL`) propagate;
    any other exception out of a callback is logged (its type, message and
    place; the same one at most every :data:`THROTTLE_PERIOD` s) and the
    node goes on.
    """
    logged: dict[tuple[str, str, int], float] = {}
    while not stop.requested and not until() and node.context.ok():
        try:
            executor.spin_once(timeout_sec=POLL_PERIOD)
        except ExternalShutdownException:
            return
        except callbacks.FATAL:
            raise
        except Exception as error:
            if not node.context.ok():
                return
            key, now = callbacks.where(error), time.monotonic()
            if now - logged.get(key, -THROTTLE_PERIOD) >= THROTTLE_PERIOD:
                logged[key] = now
                node.get_logger().error(f'unexpected {callbacks.describe(error)} in a '
                                        f'callback; the node goes on')
