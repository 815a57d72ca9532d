"""Shared test set-up: ROS networking kept on loopback, a colcon-built install."""

from __future__ import annotations

import fnmatch
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

# Every ROS process these tests start keeps DDS discovery on loopback, and each
# test run talks on its own domain so that parallel runs do not hear each other.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
os.environ.setdefault('MPLBACKEND', 'Agg')

# A shell without job control starts background commands with SIGINT ignored, and
# children inherit that: the tests that interrupt a child would see it run on. They
# need what a terminal gives, so this process takes Python's default handler back (its
# children then start with the default action).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

REPO = Path(__file__).resolve().parent.parent
PACKAGE = 'prr_dynamics_ros'


@dataclass(frozen=True)
class ColconInstall:
    """A workspace built by ``colcon build`` and the environment of its setup.bash."""

    workspace: Path
    prefix: Path
    env: dict[str, str]

    @property
    def lib(self) -> Path:
        """``<prefix>/lib/<package>``, where ``ros2 run`` looks for executables."""
        return self.prefix / 'lib' / PACKAGE

    def executable(self, name: str) -> Path:
        """Path of an installed executable."""
        return self.lib / name


def source_files(root: Path, use_git: bool = True) -> list[str]:
    """
    Return the source files below ``root``, relative (``/``-separated) and sorted.

    In a git checkout, git's list: the tracked files and the untracked ones
    it does not ignore.  Elsewhere (a release tarball, a copied tree, or no
    git), every file but ``.git`` and what the top-level ``.gitignore`` names
    (its lines are names or globs, of directories when they end with ``/``).
    """
    if use_git and (root / '.git').exists():
        try:
            listed = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard', '-z'],
                                    cwd=root, check=True, capture_output=True).stdout
        except (OSError, subprocess.CalledProcessError):
            pass
        else:
            return sorted(name for name in listed.decode().split('\0')
                          if name and (root / name).is_file())
    ignore = root / '.gitignore'
    patterns = [line.strip() for line in (ignore.read_text().splitlines()
                                          if ignore.is_file() else ())
                if line.strip() and not line.startswith('#')]

    def ignored(name: str, directory: bool) -> bool:
        return any(fnmatch.fnmatch(name, pattern.rstrip('/')) for pattern in patterns
                   if directory or not pattern.endswith('/'))

    names = []
    for directory, subdirectories, files in os.walk(root):
        subdirectories[:] = [d for d in subdirectories if d != '.git' and not ignored(d, True)]
        names += [(Path(directory) / name).relative_to(root).as_posix() for name in files
                  if not ignored(name, False)]
    return sorted(names)


def _copy_sources(destination: Path) -> None:
    """Copy the repository's source files (:func:`source_files`)."""
    for name in source_files(REPO):
        target = destination / name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes((REPO / name).read_bytes())


#: The path variables a sourced workspace sets, cleared of other installs of the package.
_PATH_VARIABLES = ('AMENT_PREFIX_PATH', 'PYTHONPATH', 'PATH', 'CMAKE_PREFIX_PATH',
                   'LD_LIBRARY_PATH')


def _without_other_installs(env: dict[str, str], prefix: Path) -> dict[str, str]:
    """
    Return ``env`` without the other installs of the package than ``prefix``.

    Run by ``colcon test`` in a sourced workspace, the temporary workspace's
    setup.bash chains that workspace, which holds the package too (its own
    prefix, colcon's isolated layout): the ament index and Python would find
    that copy wherever the built one lacks a file, so the tests would not be
    about the build they made.
    """
    marker = Path('share', 'ament_index', 'resource_index', 'packages', PACKAGE)
    others = [Path(entry) for entry in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
              if entry and Path(entry) != prefix and Path(entry).name == PACKAGE
              and (Path(entry) / marker).exists()]
    if not others:
        return env

    def kept(entry: str) -> bool:
        path = Path(entry)
        return not any(path == other or other in path.parents for other in others)

    cleared = dict(env)
    for name in _PATH_VARIABLES:
        if name in cleared:
            cleared[name] = os.pathsep.join(filter(kept, cleared[name].split(os.pathsep)))
    return cleared


@pytest.fixture(scope='session')
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> ColconInstall:
    """Build the package with a real ``colcon build`` in a temporary workspace."""
    workspace = tmp_path_factory.mktemp('ws')
    _copy_sources(workspace / 'src' / PACKAGE)
    colcon = Path(sys.executable).with_name('colcon')
    env = {k: v for k, v in os.environ.items() if k not in ('PYTHONPATH', 'AMENT_PREFIX_PATH')}
    result = subprocess.run([str(colcon), 'build'], cwd=workspace, env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    sourced = subprocess.run(['bash', '-c', 'source install/setup.bash && env -0'],
                             cwd=workspace, env=env, check=True, capture_output=True)
    lines = sourced.stdout.decode().split('\0')
    setup_env = dict(line.split('=', 1) for line in lines if '=' in line)
    prefix = workspace / 'install' / PACKAGE
    return ColconInstall(workspace, prefix, _without_other_installs(setup_env, prefix))


@pytest.fixture(scope='module')
def context():
    """Give the test process its own rclpy Context, for tests that talk over DDS."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def processes():
    """Collect the processes a test starts; kill any still running at the end."""
    started: list = []
    yield started
    for process in started:
        process.kill()


@pytest.fixture
def peers():
    """Collect the rclpy test peers a test makes; destroy them at the end."""
    made: list = []
    yield made
    for peer in made:
        peer.destroy()


@pytest.fixture(scope='session', autouse=True)
def kernel_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """
    One compiled-kernel cache per test run, for this process and every one it starts.

    The suite runs the default configuration, compiled kernels (where a C
    compiler is installed), each robot structure compiled once per run into
    this cache; the modules that build many random structures run the numpy
    kernels (:func:`numpy_kernels`), and ``test_compiled.py`` and
    ``test_regressor.py`` run both paths against the same oracles.  Set
    before any process is started.
    """
    cache = tmp_path_factory.mktemp('kernel_cache')
    os.environ['PRR_DYNAMICS_CACHE_DIR'] = str(cache)
    return cache


@pytest.fixture
def numpy_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    """Run a test on the numpy kernels (``PRR_DYNAMICS_COMPILE=0``)."""
    monkeypatch.setenv('PRR_DYNAMICS_COMPILE', '0')


@pytest.fixture(autouse=True)
def signal_handling_restored():
    """
    Fail a test that leaves this process's SIGINT/SIGTERM handling changed, and restore it.

    Children inherit ignored signals and the blocked mask: a SIGINT left ignored
    here makes every later test that interrupts a child see it run to the end.
    """
    signals = (signal.SIGINT, signal.SIGTERM)
    handlers = {sig: signal.getsignal(sig) for sig in signals}
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    yield
    changed = [f'{sig.name}: {handlers[sig]} -> {signal.getsignal(sig)}' for sig in signals
               if signal.getsignal(sig) is not handlers[sig]]
    now_blocked = signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    if now_blocked != blocked:
        changed.append(f'blocked signals: {sorted(blocked)} -> {sorted(now_blocked)}')
    for sig, handler in handlers.items():
        signal.signal(sig, handler)
    assert not changed, f'the test left the signal handling changed: {changed}'
