"""
The traced kernels compiled to machine code with numba, cached on disk per robot.

:mod:`.tracing` records the dynamics of one robot as straight-line scalar
code.  Here that code becomes a Python module of numba functions: one
sample (three vectors in, or one of the three concatenated; one output vector
out) and a batch (blocks of samples in SIMD lanes, in threads over chunks of
them, no temporaries per operation).  The module is written to the cache directory
under a name that hashes its content, the compiler's and numpy's versions and
this generator's code, and imported from there, so that numba's own on-disk
cache (``cache=True``, which needs a file) holds the machine code: the first
process that meets a robot compiles it (seconds), later ones load it.

numba is optional at run time: without it (or with ``PRR_DYNAMICS_COMPILE=0``)
:func:`compile_kernels` returns ``None`` and the pure-Python/numpy kernels of
:mod:`.tracing` run instead, with one INFO line in the log.  Nothing here is
imported or compiled when the package is imported.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np

from . import tracing
from .tracing import Scalar, Sym, Trace

#: Environment variable: ``0`` forces the pure-Python/numpy kernels.
COMPILE_ENV = 'PRR_DYNAMICS_COMPILE'
#: Environment variable: the directory of the compiled-kernel cache.
CACHE_ENV = 'PRR_DYNAMICS_CACHE_DIR'
#: Fixed modification time of the generated modules: numba's cache checks the
#: source file's time and size, and two processes writing the same module at
#: once must leave the same stamp.
_MTIME = 946_684_800.0

_LOG = logging.getLogger(__name__)
_fallback_reported = False


class CompiledKernels(NamedTuple):
    """
    The compiled kernels of one robot.

    ``single(q, qd, qdd)``: three vectors (n float64 each, C order); returns
    the outputs in trace order (a new float64 array).  ``flat(x)``: the same
    of q, q̇, q̈ concatenated (3n).
    ``batch(q, qd, qdd, out)``: q, q̇, q̈ (N, n) and ``out`` (N, outputs), all
    float64, C order and writable; writes sample k's outputs to ``out[k]``,
    without the GIL (callers run chunks in threads).  It compiles (or loads
    from the cache) at its first call, so that a process of single samples
    does not pay for it.
    """

    single: Callable
    flat: Callable
    batch: Callable
    path: Path        #: the generated module in the cache directory
    compiled: bool    #: this process compiled ``single`` (else it came from the cache)
    seconds: float    #: time spent importing the module (compiling or loading ``single``)


def cache_directory() -> Path:
    """Return the kernel cache: ``$PRR_DYNAMICS_CACHE_DIR``, else the user cache directory."""
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override)
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'prr_dynamics_ros'


def compile_kernels(trace: Trace, arguments: Sequence[Sym], outputs: Sequence[Scalar],
                    *, required: bool = False) -> CompiledKernels | None:
    """
    Compile (or load from the cache) the kernels of ``outputs`` of ``arguments``.

    ``arguments`` are q, q̇, q̈ in that order (3n symbols).  Returns ``None``
    when numba is not installed or ``PRR_DYNAMICS_COMPILE=0`` (the fallback,
    logged once per process at INFO).  ``required`` ignores the variable and
    raises ``RuntimeError`` when numba is missing.  A failed compilation is logged as a warning
    and falls back likewise.
    """
    if not required and os.environ.get(COMPILE_ENV, '1').strip() == '0':
        return _fallback(f'{COMPILE_ENV}=0', required)
    try:
        import numba
    except ImportError:
        return _fallback('numba is not installed (pip install numba)', required)
    source = module_source(tracing.live_lines(trace, outputs), arguments, outputs)
    key = _cache_key(source, numba.__version__)
    try:
        path = _write_module(cache_directory(), f'kernels_{key}', source)
        start = time.perf_counter()
        module = _import(path, f'_prr_dynamics_kernels_{key}')
        seconds = time.perf_counter() - start
    except Exception as error:  # noqa: BLE001 - any compiler failure leaves the fallback
        if required:
            raise
        _LOG.warning('compiling the dynamics kernels failed (%s); using the numpy kernels',
                     error)
        return None
    compiled = bool(sum(module.single.stats.cache_misses.values()))
    if compiled:
        _LOG.info('dynamics kernels compiled in %.1f s, cached in %s', seconds, path.parent)
    return CompiledKernels(module.single, module.flat, module.batch, path, compiled,
                           seconds)


#: The live Kalman filter's step over all joints (:class:`.live.FloatKalman`), the
#: same operations in the same order as its Python loop, so the same results to the bit.
KALMAN = '''"""The live Kalman step, generated by prr_dynamics_ros.core.compiled."""
import numpy as np
from numba import njit


@njit('float64[::1](float64[:, ::1], float64[:, ::1], float64[::1], float64, boolean)',
      cache=True, nogil=True)
def step(state, gains, z, h, measured):
    n = state.shape[0]
    out = np.empty(2 * n)
    h2 = 0.5 * h * h
    h3 = h * h2 / 3.0
    for i in range(n):
        k = gains[i]
        p = state[i, 0] + (h * state[i, 1] + h2 * state[i, 2] + h3 * state[i, 3])
        v = state[i, 1] + (h * state[i, 2] + h2 * state[i, 3])
        a = state[i, 2] + h * state[i, 3]
        j = state[i, 3]
        e = z[i] - p
        if measured:
            f = z[n + i] - v
            v += k[2] * e + k[3] * f
            a += k[4] * e + k[5] * f
            state[i, 0] = p + k[0] * e + k[1] * f
            state[i, 3] = j + k[6] * e + k[7] * f
        else:
            v += k[2] * e
            a += k[4] * e
            state[i, 0] = p + k[0] * e
            state[i, 3] = j + k[6] * e
        state[i, 1] = v
        state[i, 2] = a
        out[i] = v
        out[n + i] = a
    return out
'''


def kalman_step() -> Callable | None:
    """
    Return the compiled Kalman step (:data:`KALMAN`), or ``None`` for the Python loop.

    ``step(state, gains, z, h, measured)``: ``state`` (n, 4) [q, q̇, q̈, q⃛]
    per joint, updated in place; ``gains`` (n, 8), the rows of
    :class:`.live.FloatKalman`'s gains; ``z`` the measured q, then q̇ when
    ``measured``; ``h`` the step [s].  Returns q̇ then q̈ (2n).  ``None``
    when the dynamics kernels would not be compiled either (numba missing,
    ``PRR_DYNAMICS_COMPILE=0``) or the compilation failed.
    """
    if os.environ.get(COMPILE_ENV, '1').strip() == '0':
        return None
    try:
        import numba
    except ImportError:
        return None
    key = _cache_key(KALMAN, numba.__version__)
    try:
        path = _write_module(cache_directory(), f'kalman_{key}', KALMAN)
        return _import(path, f'_prr_dynamics_kalman_{key}').step
    except Exception as error:  # noqa: BLE001 - any compiler failure leaves the Python loop
        _LOG.warning('compiling the Kalman step failed (%s); using the Python loop', error)
        return None


def _fallback(reason: str, required: bool) -> None:
    global _fallback_reported
    if required:
        raise RuntimeError(f'compiled dynamics kernels unavailable: {reason}')
    if not _fallback_reported:
        _LOG.info('dynamics kernels: pure Python/numpy, not compiled (%s)', reason)
        _fallback_reported = True


#: Samples per block of the batch kernel: the block's inputs and outputs, one row
#: per value, stay in the level-1 cache, and the loop over the block's samples
#: runs in SIMD lanes (make bench-urdf: 32 beat 16, 64 and 128 for the Panda).
BLOCK = 32
#: Largest |q| [rad] whose sine and cosine the kernels compute with their own
#: reduction (:data:`SINCOS`); beyond it (and for NaN) libm's.  The reduction
#: subtracts n·π/2 in three parts, exact while n < 2²⁰.
SINCOS_LIMIT = 524288.0

#: Sine and cosine together, branch-free, so that a loop over samples of them
#: runs in SIMD lanes (libm's calls do not, and cost about 25 ns a pair here
#: against 4 ns): x − n·π/2 in three parts, n = round(2x/π), and the minimax
#: polynomials of fdlibm's ``__kernel_sin``/``__kernel_cos`` on [−π/4, π/4],
#: with the reduction's tail.  Within 1 ulp of glibc's sin and cos (measured
#: over 2·10⁶ arguments up to 10⁶ rad in magnitude); no fast-math: every
#: operation is rounded as written, in SIMD lanes or not.
SINCOS = '''
@njit(inline='always')
def sincos(x):
    n = (x * 6.36619772367581382433e-01 + 6755399441055744.0) - 6755399441055744.0
    r = x - n * 1.57079632673412561417e+00
    w = n * 6.07710050630396597660e-11
    y = r - w
    w = n * 2.02226624879595063154e-21 - ((r - y) - w)
    r = y
    y = r - w
    tail = (r - y) - w
    z = y * y
    v = z * y
    p = 8.33333333332248946124e-03 + z * (-1.98412698298579493134e-04 + z * (
        2.75573137070700676789e-06 + z * (-2.50507602534068634195e-08
                                          + z * 1.58969099521155010221e-10)))
    s = y - ((z * (0.5 * tail - v * p) - tail) - v * -1.66666666666666324348e-01)
    p = z * (4.16666666666666019037e-02 + z * (-1.38888888888741095749e-03 + z * (
        2.48015872894767294178e-05 + z * (-2.75573143513906633035e-07 + z * (
            2.08757232129817482790e-09 + z * -1.13596475577881948265e-11)))))
    h = 0.5 * z
    w = 1.0 - h
    c = w + (((1.0 - w) - h) + (z * p - y * tail))
    quadrant = int(n) & 3
    sine = c if quadrant & 1 else s
    cosine = s if quadrant & 1 else c
    if quadrant & 2:
        sine = -sine
    if (quadrant + 1) & 2:
        cosine = -cosine
    return sine, cosine


@njit(inline='always')
def sign(x):
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else x


@njit(inline='always')
def trig(x):
    if abs(x) <= LIMIT:
        return sincos(x)
    return sin(x), cos(x)
'''


def module_source(kept: Sequence[tuple[str, str, tuple]], arguments: Sequence[Sym],
                  outputs: Sequence[Scalar]) -> str:
    """
    Return the text of the module of the numba kernels of one robot.

    ``core(x, out)`` computes one sample (``x``: q, q̇, q̈); ``block`` the
    :data:`BLOCK` samples of a block, one row per value (``x[i·BLOCK + k]``),
    so that its loop over samples runs in SIMD lanes, plus a last row: the sum
    of the |q| whose sines it took, the samples to redo with ``core`` where
    that exceeds :data:`SINCOS_LIMIT`; ``batch`` copies blocks of samples in
    and out of it.  Both give the same results to the bit.
    """
    n, width, size = len(arguments) // 3, len(outputs), BLOCK
    angles = sorted({tracing.operand(args[0]) for _, op, args in kept if op in ('sin', 'cos')})

    def body(indent: str, load: Callable[[int], str], trig: str, store: Callable[[int], str]):
        lines = [f'{indent}{a.name} = {load(i)}' for i, a in enumerate(arguments)]
        lines += [f'{indent}sin_{a}, cos_{a} = {trig}({a})' for a in angles]
        for name, op, args in kept:
            if op in ('sin', 'cos'):
                lines.append(f'{indent}{name} = {op}_{tracing.operand(args[0])}')
            else:
                lines += tracing.straight_line([(name, op, args)], indent)
        return lines + [f'{indent}{store(i)} = {tracing.operand(o)}'
                        for i, o in enumerate(outputs)]

    def moved(indent: str, target: str, source: str) -> list[str]:
        """Copy sample ``start + k``'s q, q̇, q̈ from ``source`` to ``target``."""
        places = [dict(i=i, j=i + j * n, a=a) for j, a in enumerate(('q', 'qd', 'qdd'))
                  for i in range(n)]
        return [f'{indent}{target.format(**p)} = {source.format(**p)}' for p in places]

    lines = ['"""Dynamics kernels of one robot, generated by prr_dynamics_ros.core.compiled."""',
             'from math import cos, sin',
             'import numpy as np',
             'from numba import njit',
             '',
             f'LIMIT = {SINCOS_LIMIT!r}',
             SINCOS,
             '',
             "@njit('void(float64[::1], float64[::1], float64[::1], float64[::1])',"
             ' cache=True, nogil=True)',
             'def core(q, qd, qdd, out):',
             *body('    ', lambda i: f'{("q", "qd", "qdd")[i // n]}[{i % n}]', 'trig',
                   lambda i: f'out[{i}]'),
             '',
             '',
             "@njit('float64[::1](float64[::1], float64[::1], float64[::1])', cache=True,"
             ' nogil=True)',
             'def single(q, qd, qdd):',
             f'    out = np.empty({width})',
             '    core(q, qd, qdd, out)',
             '    return out',
             '',
             '',
             "@njit('float64[::1](float64[::1])', cache=True, nogil=True)",
             'def flat(x):',
             f'    out = np.empty({width})',
             f'    core(x[:{n}], x[{n}:{2 * n}], x[{2 * n}:], out)',
             '    return out',
             '',
             '',
             '# Compiled (or loaded from the cache) with batch, at its first call: a',
             '# process that only runs single samples (the node) does not pay for it.',
             '@njit(cache=True, nogil=True)',
             'def block(x, out):',
             f'    for k in range({size}):',
             *body('        ', lambda i: f'x[{i * size} + k]', 'sincos',
                   lambda i: f'out[{i * size} + k]'),
             f'        out[{width * size} + k] = '
             + (' + '.join(f'abs({a})' for a in angles) or '0.0'),
             '',
             '',
             '@njit(cache=True, nogil=True)',
             'def batch(q, qd, qdd, out):',
             f'    x = np.zeros({3 * n * size})',
             f'    rows = np.empty({(width + 1) * size})',
             '    count = q.shape[0]',
             f'    for start in range(0, count, {size}):',
             f'        m = min({size}, count - start)',
             '        for k in range(m):',
             *moved('            ', f'x[{{j}} * {size} + k]', '{a}[start + k, {i}]'),
             '        block(x, rows)',
             '        for k in range(m):',
             f'            for i in range({width}):',
             f'                out[start + k, i] = rows[i * {size} + k]',
             f'            if not rows[{width * size} + k] <= LIMIT:',
             '                core(q[start + k], qd[start + k], qdd[start + k], out[start + k])',
             '']
    return '\n'.join(lines)


def _cache_key(source: str, numba_version: str) -> str:
    """Hash the module, the compiler, numpy, Python and this generator's own code."""
    digest = hashlib.sha256(source.encode())
    for part in (numba_version, np.__version__, sys.version, platform.machine()):
        digest.update(part.encode())
    for module in (__file__, tracing.__file__):
        digest.update(Path(module).read_bytes())
    return digest.hexdigest()[:24]


def _write_module(directory: Path, name: str, source: str) -> Path:
    """Write ``name.py`` once, atomically (temporary file, then ``os.replace``)."""
    path = directory / f'{name}.py'
    if path.is_file() and path.read_text() == source:
        return path
    directory.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=directory, prefix=f'.{name}.', suffix='.tmp')
    try:
        with os.fdopen(handle, 'w') as stream:
            stream.write(source)
        os.utime(temporary, (_MTIME, _MTIME))
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise
    return path


def _import(path: Path, name: str):
    """Import the module at ``path`` (numba compiles or loads its kernels here)."""
    module = sys.modules.get(name)
    if module is not None:
        return module
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # numba's cache finds the kernels' module by name
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module
