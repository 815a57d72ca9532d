"""Command-line parts shared by the offline tools: which robot, how errors and signals end."""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from ..core.errors import ConfigError
from ..core.model import RobotModel
from ..core.robot.chain import with_payload
from ..core.robot.urdf import DEFAULT_GRAVITY
from ..params.files import default_config_path, read_parameters
from ..params.robot import load_robot, load_urdf, payload as checked_payload, PAYLOAD_PARAMETERS


def add_robot_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--config`` (the PRR) or ``--urdf`` (any serial robot) and the URDF options."""
    group = parser.add_argument_group('robot (default: the PRR of the installed config/prr.yaml)')
    source = group.add_mutually_exclusive_group()
    source.add_argument('--config', type=Path, metavar='FILE',
                        help='params file, the same as the node takes (the PRR, or a URDF '
                             'robot when it sets robot_description or urdf_file)')
    source.add_argument('--urdf', metavar='FILE',
                        help='any serial robot from a URDF file or package:// URI '
                             '(replaces the PRR)')
    group.add_argument('--root-link', metavar='LINK', help='URDF chain start (default: root)')
    group.add_argument('--tip-link', metavar='LINK',
                       help='URDF chain end (default: the end of the only moving branch)')
    group.add_argument('--fixed-joints', nargs='+', default=[], metavar='JOINT',
                       help='URDF joints to lock at 0 (e.g. gripper fingers)')
    group.add_argument('--gravity', type=float, nargs=3, metavar=('GX', 'GY', 'GZ'),
                       help='gravity in the URDF root frame, m/s² (default: 0 0 -9.81)')
    load = parser.add_argument_group(
        'payload on the tip link (added to its inertia; replaces the payload.* of --config)')
    load.add_argument('--payload-mass', type=float, metavar='KG', help='payload mass, kg')
    load.add_argument('--payload-com', type=float, nargs=3, metavar=('X', 'Y', 'Z'),
                      help='payload centre of mass in the tip link frame, m (default: 0 0 0)')
    load.add_argument('--payload-inertia', type=float, nargs=6,
                      metavar=('IXX', 'IXY', 'IXZ', 'IYY', 'IYZ', 'IZZ'),
                      help='payload inertia about its centre of mass, kg·m² (default: 0)')


def _payload_options(args: argparse.Namespace) -> dict[str, object]:
    """Return the ``payload.*`` parameters the options give (none when no option is given)."""
    given = {'payload.mass': getattr(args, 'payload_mass', None),
             'payload.com': getattr(args, 'payload_com', None),
             'payload.inertia': getattr(args, 'payload_inertia', None)}
    if all(value is None for value in given.values()):
        return {}
    return {name: PAYLOAD_PARAMETERS[name] if value is None else value
            for name, value in given.items()}


def robot_from_arguments(args: argparse.Namespace) -> RobotModel:
    """Build the robot the options of :func:`add_robot_arguments` name; ConfigError if bad."""
    urdf_only = {'--root-link': args.root_link, '--tip-link': args.tip_link,
                 '--fixed-joints': args.fixed_joints, '--gravity': args.gravity}
    if args.urdf is None:
        given = [name for name, value in urdf_only.items() if value]
        if given:
            raise ConfigError(f'{given[0]} applies to --urdf robots only (the PRR takes its '
                              'gravity and geometry from --config)')
        payload = _payload_options(args)
        if not payload:
            return load_robot(args.config)
        parameters = read_parameters(args.config or default_config_path())
        return load_robot({**parameters, **payload})
    robot = load_urdf(args.urdf, root_link=args.root_link, tip_link=args.tip_link,
                      gravity=DEFAULT_GRAVITY if args.gravity is None else args.gravity,
                      fixed_joints=args.fixed_joints)
    load = checked_payload(_payload_options(args))
    return robot if load.mass == 0.0 else RobotModel(with_payload(robot.chain, load))


def warner(prog: str) -> Callable[[str], None]:
    """Return the function that prints ``<prog>: warning: <text>`` on stderr (a recovered bag)."""
    def warn(text: str) -> None:
        print(f'{prog}: warning: {text}', file=sys.stderr)
    return warn


def check_output_directory(option: str, path: Path | None, error: type[Exception]) -> None:
    """Raise ``error`` if ``path`` (the file of ``option``) is given in a missing directory."""
    if path is not None and not path.parent.is_dir():
        raise error(f'{option} {str(path)!r}: directory {str(path.parent)!r} does not exist')


def report_error(prog: str, error: Exception) -> int:
    """
    Print ``error`` as the tool's one error line; return its exit code.

    2 for a bad configuration (:class:`ConfigError`), 1 for anything else
    (a bad or unreadable bag, a file that cannot be written).
    """
    if isinstance(error, OSError) and error.strerror:
        text = error.strerror + (f': {error.filename}' if error.filename else '')
    else:
        text = str(error)
    print(f'{prog}: error: {text}', file=sys.stderr)
    return 2 if isinstance(error, ConfigError) else 1


#: The signals that stop a tool.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def signals_held() -> Iterator[None]:
    """
    Hold SIGINT and SIGTERM back until the block is done; then the first that came is handled.

    In the main thread the handlers are replaced by one that records the
    signal, which is raised again after the block (blocking the signal in
    this thread alone would not do: the kernel hands it to another thread,
    and Python runs its handler in the main thread anyway).  In another
    thread (no handlers there) the signals are blocked in that thread.
    """
    if threading.current_thread() is not threading.main_thread():
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        return
    came: list[int] = []
    previous = {signum: signal.signal(signum, lambda signum, frame: came.append(signum))
                for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if came:
            signal.raise_signal(came[0])


class Staged:
    """
    Files and directories written under temporary names, renamed into place at the end.

    A tool writes each output to the path :meth:`file` or :meth:`directory`
    returns, calls :meth:`commit` once all are complete and :meth:`discard`
    in a ``finally``: after an error or a signal nothing is left, not even a
    half-written file, and what was there before stays.  A signal during
    :meth:`commit` waits until it is done (:attr:`committed`: all outputs are
    in place), then stops the tool as before.
    """

    def __init__(self) -> None:
        self._items: list[tuple[Path, Path]] = []
        self._cleanup: list[Path] = []
        #: Whether :meth:`commit` has put every output in place.
        self.committed = False

    def directory(self, target: Path) -> Path:
        """Return a path to write ``target`` to: inside a fresh directory beside it."""
        holder = Path(tempfile.mkdtemp(prefix=f'.{target.name}.', suffix='.partial',
                                       dir=target.parent))
        self._cleanup.append(holder)
        staged = holder / target.name
        self._items.append((staged, target))
        return staged

    def file(self, target: Path) -> Path:
        """Return a temporary file path beside ``target`` (same suffix)."""
        handle, name = tempfile.mkstemp(prefix=f'.{target.stem}.',
                                        suffix=f'.partial{target.suffix}', dir=target.parent)
        os.close(handle)
        staged = Path(name)
        mask = os.umask(0)
        os.umask(mask)
        staged.chmod(0o666 & ~mask)
        self._cleanup.append(staged)
        self._items.append((staged, target))
        return staged

    def commit(self) -> None:
        """
        Move every staged item to its target, replacing what is there.

        SIGINT and SIGTERM are held back meanwhile (:func:`signals_held`):
        between moving an old output aside and the new one into place, a
        stop would leave neither (the old one is in a directory that
        :meth:`discard` removes).
        """
        with signals_held():
            for staged, target in self._items:
                if target.exists() or target.is_symlink():
                    trash = Path(tempfile.mkdtemp(prefix=f'.{target.name}.', suffix='.old',
                                                  dir=target.parent))
                    self._cleanup.append(trash)
                    os.replace(target, trash / target.name)
                os.replace(staged, target)
            self.committed = True

    def outcome(self, nothing: str = 'nothing written') -> str:
        """Say what a stop left, for :func:`report_stop`: ``nothing``, or the outputs."""
        return 'the outputs were complete and are written' if self.committed else nothing

    def discard(self) -> None:
        """Remove every temporary path left (all of them after a failure)."""
        for path in reversed(self._cleanup):
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            elif path.exists():
                path.unlink()


class Interrupted(KeyboardInterrupt):
    """SIGINT during a tool's work (:func:`stop_signals`)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as an interrupt so that temporary files are removed."""


def raise_stop(signum: int, frame: Any) -> None:
    """Raise :class:`Terminated` for SIGTERM, else :class:`Interrupted`."""
    raise Terminated() if signum == signal.SIGTERM else Interrupted()


@contextmanager
def stop_signals(handler: Callable[[int, Any], None] = raise_stop) -> Iterator[None]:
    """
    Within the block, SIGINT and SIGTERM go to ``handler``, which raises a KeyboardInterrupt.

    Not Python's own SIGINT handler: it raises KeyboardInterrupt itself, and
    CPython marks that exact type as unhandled when it leaves an ``exec`` of
    a string (scipy's array_api_compat runs one while it is imported), after
    which ``python -m`` ends the process by SIGINT at exit, although the tool
    handled the interrupt, printed its line and cleaned up.  The subclasses
    :class:`Interrupted` and :class:`Terminated` are not marked.  A signal
    that is ignored (``nohup``) stays ignored; the handlers before are
    restored after the block.
    """
    previous = {signum: signal.signal(signum, handler) for signum in STOP_SIGNALS
                if signal.getsignal(signum) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for signum, before in previous.items():
            if before is not None:
                signal.signal(signum, before)


def report_stop(prog: str, interrupt: KeyboardInterrupt, outcome: str = '') -> int:
    """Print the tool's one line for a stop signal (and ``outcome``); return 143 or 130."""
    terminated = isinstance(interrupt, Terminated)
    print(f'{prog}: {"terminated" if terminated else "interrupted"}'
          + (f'; {outcome}' if outcome else ''), file=sys.stderr)
    return 143 if terminated else 130


class _Deferrable:
    """A stop handler that raises once (:func:`raise_stop`), and only records once ``deferred``."""

    def __init__(self) -> None:
        self.deferred = False
        self.raised = False
        self.received: list[int] = []

    def handle(self, signum: int, frame: Any) -> None:
        if self.deferred or self.raised:
            self.received.append(signum)
            return
        self.raised = True
        raise_stop(signum, frame)


def write_outputs(prog: str, work: Callable[[Staged], None],
                  errors: tuple[type[Exception], ...], undone: str = '') -> int:
    """
    Run a tool's ``work`` with its files staged; return the tool's exit code.

    ``work(staged)`` writes each file to a path from ``staged``
    (:meth:`Staged.file`); they are renamed into place when it returns (0).
    One of ``errors`` ends as the tool's error line (:func:`report_error`, 1
    or 2), a stop signal as its stop line (:func:`report_stop`, 130 or 143);
    then nothing is written.  Once ``work`` is over, a stop signal no longer
    interrupts: the files are renamed into place and the temporary ones
    removed (a signal during the clean-up would otherwise leave them and a
    traceback), and then the stop line says what :meth:`Staged.outcome` does,
    and ``undone``: what the tool would have done after writing (e.g. ``not
    published``).
    """
    staged = Staged()
    stops = _Deferrable()

    def left() -> str:
        return '; '.join(filter(None, (staged.outcome(), undone)))
    with stop_signals(stops.handle):
        try:
            try:
                work(staged)
            finally:
                stops.deferred = True
            staged.commit()
        except errors as error:
            return report_error(prog, error)
        except KeyboardInterrupt as interrupt:
            return report_stop(prog, interrupt, left())
        finally:
            staged.discard()
    if stops.received:
        stop = Terminated() if stops.received[0] == signal.SIGTERM else Interrupted()
        return report_stop(prog, stop, left())
    return 0
