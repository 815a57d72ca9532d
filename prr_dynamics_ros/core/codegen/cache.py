"""
The on-disk cache of compiled libraries: where, whose, how big, and how they are built.

A library is machine code that the package loads into its process, so the
cache trusts only what the current user owns:

* the directory (``$PRR_DYNAMICS_CACHE_DIR``, else ``$XDG_CACHE_HOME`` or
  ``~/.cache``, then ``prr_dynamics_ros``) is created with mode 0700, and an
  existing one must be a directory owned by the current user and not
  writable by group or others;
* a library is loaded only if it is a regular file (not a symbolic link)
  owned by the current user and not writable by group or others.

Anything else raises :class:`~..errors.UntrustedCacheError`, and the caller
runs the numpy kernels instead.  Each build compiles into a temporary file
and renames it into place, so two processes building at once both end with
a complete library; the compiler gets :data:`TIMEOUT_ENV` seconds.  A build
also sweeps the temporary files of builds that were killed, and keeps the
cache under :data:`SIZE_ENV` MiB by removing the least recently used
libraries (loading a library marks it used).
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Sequence

from ..errors import CompileError, UntrustedCacheError

#: Environment variable: the directory of the compiled-kernel cache.
CACHE_ENV = 'PRR_DYNAMICS_CACHE_DIR'
#: Environment variable: the cache's size limit [MiB] (default :data:`DEFAULT_SIZE`).
SIZE_ENV = 'PRR_DYNAMICS_CACHE_SIZE'
#: Environment variable: how long the compiler may run [s] (default :data:`DEFAULT_TIMEOUT`).
TIMEOUT_ENV = 'PRR_DYNAMICS_COMPILE_TIMEOUT'
#: Default size limit [MiB]: a 7-joint arm's library is about 1 MiB.
DEFAULT_SIZE = 256.0
#: Default compiler time limit [s]: a 7-joint arm compiles in a few seconds here.
DEFAULT_TIMEOUT = 300.0
#: Temporary files of a build older than this [s] (and twice the timeout) are left
#: by a killed build, and swept.
STALE_AFTER = 600.0
SUFFIX = '.so'


def cache_directory() -> Path:
    """Return the kernel cache: ``$PRR_DYNAMICS_CACHE_DIR``, else the user cache directory."""
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override)
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'prr_dynamics_ros'


def _setting(name: str, default: float) -> float:
    """Return the positive number of environment variable ``name``, or ``default``."""
    text = os.environ.get(name, '').strip()
    try:
        value = float(text) if text else default
    except ValueError:
        value = default
    return value if value > 0 else default


def _untrusted(path: Path, status: os.stat_result, kind: str) -> str | None:
    """Say why ``path`` must not be trusted, or ``None``."""
    if status.st_uid != os.getuid():
        return f'{kind} {path} is owned by user {status.st_uid}, not by this user ({os.getuid()})'
    if status.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        mode = stat.filemode(status.st_mode)
        return f'{kind} {path} is writable by group or others (mode {mode})'
    return None


def trusted_directory() -> Path:
    """
    Return the cache directory, created (mode 0700) if missing, checked if it exists.

    Raises :class:`UntrustedCacheError` when it is not a directory of the
    current user closed to group and others, ``OSError`` when it cannot be made.
    """
    directory = cache_directory()
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    status = os.stat(directory)
    if not stat.S_ISDIR(status.st_mode):
        raise UntrustedCacheError(f'kernel cache {directory} is not a directory')
    reason = _untrusted(directory, status, 'kernel cache')
    if reason is not None:
        raise UntrustedCacheError(reason)
    return directory


def _trusted_library(path: Path) -> bool:
    """Whether ``path`` is a library to load; raise :class:`UntrustedCacheError` if unsafe."""
    try:
        status = os.lstat(path)
    except FileNotFoundError:
        return False
    if not stat.S_ISREG(status.st_mode):
        raise UntrustedCacheError(f'library {path} is not a regular file')
    reason = _untrusted(path, status, 'library')
    if reason is not None:
        raise UntrustedCacheError(reason)
    return True


def library(prefix: str, key: str, source: str | None, compiler: Sequence[str],
            flags: Sequence[str]) -> tuple[Path, bool]:
    """
    Return the library ``prefix_<key>.so`` of the cache, and whether it was built now.

    ``source`` (C text, or ``None`` to only look) is compiled with
    ``compiler`` and ``flags`` when the library is missing.  Raises
    :class:`UntrustedCacheError` for a directory or file not to be trusted,
    :class:`CompileError` when the compiler fails or runs out of time, and
    ``FileNotFoundError`` when ``source`` is ``None`` and there is no library.
    """
    directory = trusted_directory()
    path = directory / f'{prefix}_{key}{SUFFIX}'
    if _trusted_library(path):
        _mark_used(path)
        return path, False
    if source is None:
        raise FileNotFoundError(path)
    _sweep(directory)
    _compile(source, path, compiler, flags)
    _limit_size(directory, keep=path)
    return path, True


def _mark_used(path: Path) -> None:
    """Mark a library as just used (its modification time), for the size limit."""
    try:
        os.utime(path)
    except OSError:
        pass


def _compile(source: str, path: Path, compiler: Sequence[str], flags: Sequence[str]) -> None:
    """Compile ``source`` into a temporary file of the cache, then rename it to ``path``."""
    timeout = _setting(TIMEOUT_ENV, DEFAULT_TIMEOUT)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.stem}.', suffix='.tmp')
    os.close(handle)
    try:
        with tempfile.TemporaryDirectory(dir=path.parent, prefix='.build.') as scratch:
            c_file = Path(scratch) / f'{path.stem}.c'
            c_file.write_text(source)
            try:
                result = subprocess.run([*compiler, *flags, '-o', temporary, str(c_file), '-lm'],
                                        capture_output=True, text=True, timeout=timeout)
            except subprocess.TimeoutExpired:
                raise CompileError(f'{compiler[0]} did not finish within {timeout:g} s '
                                   f'(${TIMEOUT_ENV})') from None
        if result.returncode != 0:
            message = (result.stderr.strip().splitlines() or ['no message'])[-1]
            raise CompileError(f'{compiler[0]} exited with {result.returncode}: {message}')
        os.chmod(temporary, 0o700)
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


def _sweep(directory: Path) -> None:
    """Remove the temporary files and directories of builds killed long enough ago."""
    limit = time.time() - max(STALE_AFTER, 2.0 * _setting(TIMEOUT_ENV, DEFAULT_TIMEOUT))
    for entry in directory.iterdir():
        if not (entry.name.startswith('.') and (entry.name.endswith('.tmp')
                                                or entry.name.startswith('.build.'))):
            continue
        try:
            if entry.lstat().st_mtime >= limit:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink()
        except OSError:
            pass


def _limit_size(directory: Path, keep: Path) -> None:
    """Remove the least recently used libraries until the cache is within its limit."""
    limit = _setting(SIZE_ENV, DEFAULT_SIZE) * 2 ** 20
    libraries = []
    for entry in directory.glob(f'*{SUFFIX}'):
        try:
            status = entry.lstat()
        except OSError:
            continue
        libraries.append((status.st_mtime, status.st_size, entry))
    total = sum(size for _, size, _ in libraries)
    for _, size, entry in sorted(libraries, key=lambda item: item[0]):
        if total <= limit:
            break
        if entry == keep:
            continue
        try:
            entry.unlink()  # a process that has it loaded keeps its mapping
            total -= size
        except OSError:
            pass
