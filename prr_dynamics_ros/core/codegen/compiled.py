"""
The traced kernels compiled to machine code by the C compiler, cached on disk per robot.

:mod:`.tracing` records the dynamics of one robot as straight-line scalar
code.  Here that code becomes one C file: one sample (q, q̇, q̈ in; the
outputs out) and a batch (blocks of samples in SIMD lanes, no temporaries per
operation; callers run chunks of it in threads, without the GIL).  The
system's C compiler (``$CC``, else ``cc``: the compiler every ROS workspace
builds with) turns it into a shared library in the cache directory, under a
name that hashes the source, the compiler, the CPU and this generator's code;
:mod:`ctypes` loads it.  The first process that meets a robot compiles it
(1–1.5 s for a 7-joint arm, here); later ones load the library in well under
a millisecond, and need nothing but the standard library to do so.

The compiler is optional at run time: without one (or with
``PRR_DYNAMICS_COMPILE=0``) :func:`compile_kernels` returns ``None`` and the
pure-Python/numpy kernels of :mod:`.tracing` run instead, with one INFO line
in the log.  Nothing here is compiled when the package is imported.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from . import tracing
from .tracing import Scalar, Sym, Trace

#: Environment variable: ``0`` forces the pure-Python/numpy kernels.
COMPILE_ENV = 'PRR_DYNAMICS_COMPILE'
#: Environment variable: the directory of the compiled-kernel cache.
CACHE_ENV = 'PRR_DYNAMICS_CACHE_DIR'
#: Environment variable: the C compiler (a command line; default ``cc``).
CC_ENV = 'CC'
#: The compiler's options: optimised for this CPU (the cache key holds the CPU's
#: features), and no contraction of a multiply and an add into one FMA, so
#: that every operation is rounded as written: the same results in SIMD lanes
#: or not, and as the numpy kernels' operations.
FLAGS = ('-O3', '-ffp-contract=off', '-fno-math-errno', '-fPIC', '-shared')
NATIVE = ('-march=native',) if platform.machine().lower() in ('x86_64', 'amd64') else ()

_LOG = logging.getLogger(__name__)
_fallback_reported = False


class CompiledKernels:
    """
    The compiled kernels of one robot (:func:`compile_kernels`).

    ``single(q, qd, qdd)``: three vectors of n values (any float array-likes);
    returns the outputs in trace order (a new float64 array).
    ``values(x)``: the same for q, q̇, q̈ concatenated (3n floats), as floats.
    ``batch(q, qd, qdd, out)``: q, q̇, q̈ (N, n) and ``out`` (N, outputs), all
    C-ordered float64; writes sample k's outputs to ``out[k]``, without the
    GIL (callers run chunks in threads).  Safe to call from several threads.
    """

    def __init__(self, library: ctypes.CDLL, n: int, width: int, path: Path, compiled: bool,
                 seconds: float) -> None:
        self.path = path          #: the shared library in the cache directory
        self.compiled = compiled  #: this process compiled it (else it came from the cache)
        self.seconds = seconds    #: time spent compiling and loading it
        self._n, self._width = n, width
        self._single = library.kernel_single
        self._single.argtypes, self._single.restype = (ctypes.c_void_p, ctypes.c_void_p), None
        self._batch = library.kernel_batch
        self._batch.argtypes = (ctypes.c_int64,) + (ctypes.c_void_p,) * 4
        self._batch.restype = None
        # One sample goes through two buffers of this object, under a lock: its
        # inputs a ctypes array (filled from a list fastest) seen as numpy too.
        self._x = (ctypes.c_double * (3 * n))()
        self._x_array, self._y = np.frombuffer(self._x), np.zeros(width)
        self._addresses = (ctypes.addressof(self._x), self._y.ctypes.data)
        self._lock = threading.Lock()

    def single(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> np.ndarray:
        """Return one sample's outputs (a new array) of three vectors of n values."""
        n, x = self._n, self._x_array
        with self._lock:
            x[:n], x[n:2 * n], x[2 * n:] = q, qd, qdd
            self._single(*self._addresses)
            return self._y.copy()

    def values(self, x: Sequence[float]) -> list[float]:
        """Return one sample's outputs as floats, of q, q̇, q̈ concatenated (3n floats)."""
        with self._lock:
            self._x[:] = x
            self._single(*self._addresses)
            return self._y.tolist()

    def batch(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, out: np.ndarray) -> None:
        """Write the outputs of the samples of C-ordered float64 q, q̇, q̈ (N, n) to ``out``."""
        for array in (q, qd, qdd, out):
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                raise TypeError('batch takes C-ordered float64 arrays')
        if not (q.shape == qd.shape == qdd.shape == (out.shape[0], self._n)
                and out.shape[1:] == (self._width,)):
            raise ValueError(f'batch takes q, qd, qdd of shape (N, {self._n}) and out of '
                             f'shape (N, {self._width})')
        self._batch(q.shape[0], q.ctypes.data, qd.ctypes.data, qdd.ctypes.data, out.ctypes.data)


class KalmanStep:
    """
    The live Kalman filter's step over n joints, compiled (:func:`kalman_step`).

    The same operations in the same order as :class:`.live.FloatKalman`'s
    Python loop, so the same results to the bit.  ``state`` (n, 4): q, q̇, q̈,
    q⃛ per joint, updated in place; ``gains[measured]`` (n, 8): the rows of
    the gains with and without a measured q̇.  Calling it with the measured q
    (then q̇ when ``measured``) and the step ``h`` [s] returns q̇ then q̈ (2n floats).
    """

    def __init__(self, library: ctypes.CDLL, n: int) -> None:
        self._step = library.kalman_step
        self._step.argtypes = (ctypes.c_int64,) + (ctypes.c_void_p,) * 3 + (
            ctypes.c_double, ctypes.c_int, ctypes.c_void_p)
        self._step.restype = None
        self.state = np.zeros((n, 4))
        self.gains = {False: np.zeros((n, 8)), True: np.zeros((n, 8))}
        self._z, self._out = (ctypes.c_double * (2 * n))(), np.zeros(2 * n)
        self._addresses = {m: (n, self.state.ctypes.data, g.ctypes.data,
                               ctypes.addressof(self._z)) for m, g in self.gains.items()}
        self._out_address = self._out.ctypes.data

    def __call__(self, z: Sequence[float], h: float, measured: bool) -> list[float]:
        """Predict over ``h`` [s], correct with ``z``; return q̇ then q̈ (2n floats)."""
        self._z[:len(z)] = z
        self._step(*self._addresses[measured], h, measured, self._out_address)
        return self._out.tolist()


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
    when no C compiler is found or ``PRR_DYNAMICS_COMPILE=0`` (the fallback,
    logged once per process at INFO).  ``required`` ignores the variable and
    raises ``RuntimeError`` when the compiler is missing or fails.  A failed
    compilation is otherwise logged as a warning and falls back likewise.
    """
    compiler = _enabled_compiler(required)
    if isinstance(compiler, str):
        return _fallback(compiler, required)
    source = kernel_source(tracing.live_lines(trace, outputs), arguments, outputs)
    start = time.perf_counter()
    try:
        path, compiled = build(source, 'kernels', compiler)
        library = ctypes.CDLL(str(path))
    except (OSError, RuntimeError) as error:
        if required:
            raise RuntimeError(f'compiled dynamics kernels unavailable: {error}') from error
        _LOG.warning('compiling the dynamics kernels failed (%s); using the numpy kernels',
                     error)
        return None
    seconds = time.perf_counter() - start
    if compiled:
        _LOG.info('dynamics kernels compiled in %.1f s, cached in %s', seconds, path.parent)
    return CompiledKernels(library, len(arguments) // 3, len(outputs), path, compiled, seconds)


#: The live Kalman step over all joints (:class:`KalmanStep`): the operations of
#: :class:`.live.FloatKalman`'s Python loop, parenthesised as Python evaluates them.
KALMAN = '''/* The live Kalman step, generated by prr_dynamics_ros.core.codegen.compiled. */
#include <stdint.h>

void kalman_step(int64_t n, double *state, const double *gains, const double *z, double h,
                 int measured, double *out)
{
    const double h2 = 0.5 * h * h;
    const double h3 = h * h2 / 3.0;
    for (int64_t i = 0; i < n; i++) {
        double *x = state + 4 * i;
        const double *k = gains + 8 * i;
        const double p = x[0] + ((h * x[1] + h2 * x[2]) + h3 * x[3]);
        double v = x[1] + (h * x[2] + h2 * x[3]);
        double a = x[2] + h * x[3];
        const double j = x[3];
        const double e = z[i] - p;
        if (measured) {
            const double f = z[n + i] - v;
            v += k[2] * e + k[3] * f;
            a += k[4] * e + k[5] * f;
            x[0] = p + k[0] * e + k[1] * f;
            x[3] = j + k[6] * e + k[7] * f;
        } else {
            v += k[2] * e;
            a += k[4] * e;
            x[0] = p + k[0] * e;
            x[3] = j + k[6] * e;
        }
        x[1] = v;
        x[2] = a;
        out[i] = v;
        out[n + i] = a;
    }
}
'''


def kalman_step(n: int) -> KalmanStep | None:
    """
    Return the compiled Kalman step over ``n`` joints, or ``None`` for the Python loop.

    ``None`` when the dynamics kernels would not be compiled either (no
    compiler, ``PRR_DYNAMICS_COMPILE=0``) or the compilation failed.
    """
    compiler = _enabled_compiler(False)
    if isinstance(compiler, str):
        return None
    try:
        path, _ = build(KALMAN, 'kalman', compiler)
        return KalmanStep(ctypes.CDLL(str(path)), n)
    except (OSError, RuntimeError) as error:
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
#: runs in SIMD lanes.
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
#: over 2·10⁶ arguments up to 10⁶ rad in magnitude).  ``trig`` takes libm's
#: beyond :data:`SINCOS_LIMIT` and for NaN.
SINCOS = f'''#include <math.h>
#include <stdint.h>

#define LIMIT {SINCOS_LIMIT!r}

static inline void sincos_k(double x, double *sine, double *cosine)
{{
    const double n = (x * 6.36619772367581382433e-01 + 6755399441055744.0)
                     - 6755399441055744.0;
    double r = x - n * 1.57079632673412561417e+00;
    double w = n * 6.07710050630396597660e-11;
    double y = r - w;
    w = n * 2.02226624879595063154e-21 - ((r - y) - w);
    r = y;
    y = r - w;
    const double tail = (r - y) - w;
    const double z = y * y;
    const double v = z * y;
    double p = 8.33333333332248946124e-03 + z * (-1.98412698298579493134e-04 + z * (
        2.75573137070700676789e-06 + z * (-2.50507602534068634195e-08
                                          + z * 1.58969099521155010221e-10)));
    const double s = y - ((z * (0.5 * tail - v * p) - tail) - v * -1.66666666666666324348e-01);
    p = z * (4.16666666666666019037e-02 + z * (-1.38888888888741095749e-03 + z * (
        2.48015872894767294178e-05 + z * (-2.75573143513906633035e-07 + z * (
            2.08757232129817482790e-09 + z * -1.13596475577881948265e-11)))));
    const double h = 0.5 * z;
    w = 1.0 - h;
    const double c = w + (((1.0 - w) - h) + (z * p - y * tail));
    const int quadrant = (int)n & 3;
    const double a = (quadrant & 1) ? c : s;
    const double b = (quadrant & 1) ? s : c;
    *sine = (quadrant & 2) ? -a : a;
    *cosine = ((quadrant + 1) & 2) ? -b : b;
}}

static inline void trig_k(double x, double *sine, double *cosine)
{{
    if (fabs(x) <= LIMIT) {{
        sincos_k(x, sine, cosine);
    }} else {{
        *sine = sin(x);
        *cosine = cos(x);
    }}
}}

static inline double sign_k(double x)
{{
    return x > 0.0 ? 1.0 : x < 0.0 ? -1.0 : x;
}}
'''

#: The traced operations as C: the arithmetic as :mod:`.tracing` writes it, the sign by
#: :data:`SINCOS`'s ``sign_k`` (sine and cosine come from ``trig_k``/``sincos_k`` instead).
FORMATS = dict(tracing.FORMATS, sign='sign_k({0})')


def kernel_source(kept: Sequence[tuple[str, str, tuple]], arguments: Sequence[Sym],
                  outputs: Sequence[Scalar]) -> str:
    """
    Return the C source of the kernels of one robot.

    ``kernel_single(x, out)`` computes one sample (``x``: q, q̇, q̈); ``block`` the
    :data:`BLOCK` samples of a block, one row per value (``x[i·BLOCK + k]``),
    so that its loop over samples runs in SIMD lanes, plus a last row: the sum
    of the |q| whose sines it took, the samples to redo with ``kernel_single`` where
    that exceeds :data:`SINCOS_LIMIT`; ``kernel_batch`` copies blocks of
    samples in and out of it.  Both give the same results to the bit.
    """
    n, width, size = len(arguments) // 3, len(outputs), BLOCK
    angles = sorted({tracing.operand(args[0]) for _, op, args in kept if op in ('sin', 'cos')})

    def body(indent: str, load: Callable[[int], str], trig: str,
             store: Callable[[int], str]) -> list[str]:
        lines = [f'{indent}const double {a.name} = {load(i)};' for i, a in enumerate(arguments)]
        for a in angles:
            lines += [f'{indent}double sin_{a}, cos_{a};',
                      f'{indent}{trig}({a}, &sin_{a}, &cos_{a});']
        for name, op, args in kept:
            value = (f'{op}_{tracing.operand(args[0])}' if op in ('sin', 'cos')
                     else FORMATS[op].format(*map(tracing.operand, args)))
            lines.append(f'{indent}const double {name} = {value};')
        return lines + [f'{indent}{store(i)} = {tracing.operand(o)};'
                        for i, o in enumerate(outputs)]

    return '\n'.join([
        '/* Dynamics kernels of one robot, generated by '
        'prr_dynamics_ros.core.codegen.compiled. */',
        SINCOS,
        'void kernel_single(const double *restrict x, double *restrict out)',
        '{',
        *body('    ', lambda i: f'x[{i}]', 'trig_k', lambda i: f'out[{i}]'),
        '}',
        '',
        'static void block(const double *restrict x, double *restrict out)',
        '{',
        f'    for (int k = 0; k < {size}; k++) {{',
        *body('        ', lambda i: f'x[{i * size} + k]', 'sincos_k',
              lambda i: f'out[{i * size} + k]'),
        f'        out[{width * size} + k] = '
        + (' + '.join(f'fabs({a})' for a in angles) or '0.0') + ';',
        '    }',
        '}',
        '',
        'void kernel_batch(int64_t count, const double *q, const double *qd,',
        '                  const double *qdd, double *out)',
        '{',
        f'    double x[{3 * n * size}] = {{0.0}};',
        f'    double rows[{(width + 1) * size}];',
        f'    double one[{3 * n}];',
        f'    for (int64_t start = 0; start < count; start += {size}) {{',
        f'        const int m = count - start < {size} ? (int)(count - start) : {size};',
        '        for (int k = 0; k < m; k++) {',
        f'            for (int i = 0; i < {n}; i++) {{',
        f'                x[i * {size} + k] = q[(start + k) * {n} + i];',
        f'                x[({n} + i) * {size} + k] = qd[(start + k) * {n} + i];',
        f'                x[({2 * n} + i) * {size} + k] = qdd[(start + k) * {n} + i];',
        '            }',
        '        }',
        '        block(x, rows);',
        '        for (int k = 0; k < m; k++) {',
        f'            double *row = out + (start + k) * {width};',
        f'            for (int i = 0; i < {width}; i++) {{',
        f'                row[i] = rows[i * {size} + k];',
        '            }',
        f'            if (!(rows[{width * size} + k] <= LIMIT)) {{',
        f'                for (int i = 0; i < {3 * n}; i++) {{',
        f'                    one[i] = x[i * {size} + k];',
        '                }',
        '                kernel_single(one, row);',
        '            }',
        '        }',
        '    }',
        '}',
        ''])


def _enabled_compiler(required: bool) -> list[str] | str:
    """Return :func:`_compiler`, or why not (also ``PRR_DYNAMICS_COMPILE=0``, unless required)."""
    if not required and os.environ.get(COMPILE_ENV, '1').strip() == '0':
        return f'{COMPILE_ENV}=0'
    return _compiler()


def _compiler() -> list[str] | str:
    """Return the C compiler's command line (``$CC``, else ``cc``), or why there is none."""
    command = shlex.split(os.environ.get(CC_ENV) or 'cc')
    if not command or shutil.which(command[0]) is None:
        name = command[0] if command else os.environ.get(CC_ENV)
        return (f'no C compiler: {name!r} not found (install gcc or clang, '
                f'or set {CC_ENV})')
    return command


def _cpu() -> str:
    """Return what identifies this CPU for ``-march=native``: its feature flags on Linux."""
    try:
        with open('/proc/cpuinfo') as stream:
            for line in stream:
                if line.startswith(('flags', 'Features')):
                    return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


@functools.lru_cache(maxsize=None)
def _toolchain(compiler: tuple[str, ...]) -> bytes:
    """
    Return what a library depends on besides its source, read once per process and compiler.

    The compiler's command and executable (path, size, time), its options,
    the CPU (:func:`_cpu`), the platform and this generator's own source.
    """
    executable = os.path.realpath(shutil.which(compiler[0]))
    status = os.stat(executable)
    parts = (*compiler, executable, str(status.st_size), str(status.st_mtime_ns), *FLAGS,
             *NATIVE, _cpu(), sys.platform, platform.machine())
    return b'\0'.join(part.encode() for part in parts) + Path(__file__).read_bytes()


def _cache_key(source: str, compiler: list[str]) -> str:
    """Hash the source and the toolchain (:func:`_toolchain`)."""
    return hashlib.sha256(source.encode() + _toolchain(tuple(compiler))).hexdigest()[:24]


def build(source: str, prefix: str, compiler: list[str] | None = None) -> tuple[Path, bool]:
    """
    Return the shared library of C ``source`` in the cache directory, and whether it was built.

    The library is named ``prefix_<key>.so`` and built once: the compiler
    writes a temporary file that replaces the library's name atomically, so two
    processes building it at once both end with a complete library.  Raises
    ``RuntimeError`` with the compiler's message when it fails, ``OSError``
    when the directory is not writable.
    """
    compiler = compiler if compiler is not None else _compiler()
    if isinstance(compiler, str):
        raise RuntimeError(compiler)
    directory = cache_directory()
    path = directory / f'{prefix}_{_cache_key(source, compiler)}.so'
    if path.is_file():
        return path, False
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)  # machine code: the user's own
    handle, temporary = tempfile.mkstemp(dir=directory, prefix=f'.{path.stem}.', suffix='.tmp')
    os.close(handle)
    try:
        with tempfile.TemporaryDirectory(dir=directory, prefix='.build.') as scratch:
            c_file = Path(scratch) / f'{prefix}.c'
            c_file.write_text(source)
            result = subprocess.run([*compiler, *FLAGS, *NATIVE, '-o', temporary, str(c_file),
                                     '-lm'], capture_output=True, text=True)
        if result.returncode != 0:
            message = (result.stderr.strip().splitlines() or ['no message'])[-1]
            raise RuntimeError(f'{compiler[0]} exited with {result.returncode}: {message}')
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise
    return path, True
