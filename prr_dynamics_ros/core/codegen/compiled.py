"""
The traced kernels compiled to machine code by the C compiler, cached on disk per robot.

:mod:`.tracing` records the dynamics of one robot structure as straight-line
scalar code of the per-sample inputs (q, q̇, q̈) and of the parameters (masses,
gravity, friction).  Here each traced kernel becomes C functions: ``prepare``
(the parameters' share, once per parameter set), one sample, and a batch
(blocks of samples in SIMD lanes, no temporaries per operation; callers run
chunks of it in threads, without the GIL).  The system's C compiler (``$CC``,
else ``cc``: the compiler every ROS workspace builds with) turns the kernels
of one robot structure into one shared library in the cache (:mod:`.cache`),
under a name that hashes the structure, the compiler, the CPU and the
generators' code, never the parameters: a new payload or identified masses
reuse it.  :mod:`ctypes` loads it.  The first process that meets a structure
compiles it (a few seconds for a 7-joint arm, here); later ones load the
library in well under a millisecond, without tracing anything.

The compiler is optional at run time: without one (or with
``PRR_DYNAMICS_COMPILE=0``) :func:`load_kernels` returns ``None`` and the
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
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import cache, tracing
from ..errors import CompileError, UntrustedCacheError
from .tracing import TracedKernel

#: Environment variable: ``0`` forces the pure-Python/numpy kernels.
COMPILE_ENV = 'PRR_DYNAMICS_COMPILE'
#: Environment variable: the C compiler (a command line; default ``cc``).
CC_ENV = 'CC'
#: The compiler's options (beside ``-O``): for this CPU (the cache key holds the CPU's
#: features), and no contraction of a multiply and an add into one FMA, so
#: that every operation is rounded as written: the same results in SIMD lanes
#: or not, and as the numpy kernels' operations.
FLAGS = ('-ffp-contract=off', '-fno-math-errno', '-fPIC', '-shared')
NATIVE = ('-march=native',) if platform.machine().lower() in ('x86_64', 'amd64') else ()

_LOG = logging.getLogger(__name__)
_reported: set[str] = set()


class Prepared:
    """The derived values of one parameter set, for a :class:`CompiledKernel` (read-only)."""

    __slots__ = ('values', 'address')

    def __init__(self, values: np.ndarray) -> None:
        self.values = values
        self.address = values.ctypes.data


class CompiledKernel:
    """
    One traced kernel in a loaded library: its ``prepare``, one sample, and a batch.

    ``groups``: the sizes of the per-sample input groups (q, q̇, q̈: n each);
    ``width``: outputs per sample.  :meth:`values` runs one sample through
    two buffers of this object, under a lock; :meth:`batch` runs without the
    GIL, and is safe to call from several threads at once.
    """

    def __init__(self, library: ctypes.CDLL, name: str) -> None:
        count = ctypes.c_int64.in_dll(library, f'{name}_layout').value
        layout = list((ctypes.c_int64 * (count + 5)).in_dll(library, f'{name}_layout'))
        self.name = name
        self.groups = tuple(layout[1:count + 1])
        self.parameters, self.derived, self.width, self.operations = layout[count + 1:]
        self._prepare = library[f'{name}_prepare']
        self._prepare.argtypes, self._prepare.restype = (ctypes.c_void_p,) * 2, None
        self._single = library[f'{name}_single']
        self._single.argtypes, self._single.restype = (ctypes.c_void_p,) * 3, None
        self._batch = library[f'{name}_batch']
        self._batch.argtypes = (ctypes.c_int64,) + (ctypes.c_void_p,) * (count + 2)
        self._batch.restype = ctypes.c_int
        inputs = sum(self.groups)
        # One sample's inputs are a ctypes array (filled from a list fastest).
        self._x = (ctypes.c_double * max(inputs, 1))()
        self._y = np.zeros(self.width)
        self._addresses = (ctypes.addressof(self._x), self._y.ctypes.data)
        self._lock = threading.Lock()

    def prepare(self, parameters: Sequence[float]) -> Prepared:
        """Return the derived values of ``parameters`` (:attr:`parameters` floats)."""
        given = np.ascontiguousarray(parameters, dtype=np.float64)
        if given.shape != (self.parameters,):
            raise ValueError(f'{self.name} takes {self.parameters} parameters, '
                             f'got shape {given.shape}')
        derived = np.zeros(max(self.derived, 1))
        self._prepare(given.ctypes.data, derived.ctypes.data)
        derived.flags.writeable = False
        return Prepared(derived)

    def values(self, x: Sequence[float], prepared: Prepared) -> list[float]:
        """Return one sample's outputs as floats, of its inputs ``x`` (the groups in order)."""
        with self._lock:
            self._x[:] = x
            self._single(self._addresses[0], prepared.address, self._addresses[1])
            return self._y.tolist()

    def single(self, inputs: Sequence[np.ndarray], prepared: Prepared) -> np.ndarray:
        """Return one sample's outputs (a new array) of one vector per group."""
        with self._lock:
            x = np.frombuffer(self._x)
            start = 0
            for size, values in zip(self.groups, inputs):
                x[start:start + size] = values
                start += size
            self._single(self._addresses[0], prepared.address, self._addresses[1])
            return self._y.copy()

    def batch(self, inputs: Sequence[np.ndarray], prepared: Prepared, out: np.ndarray) -> None:
        """Write the outputs of ``inputs`` (an (N, size) array per group) to ``out`` (N, width)."""
        for array in (*inputs, out):
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                raise TypeError('batch takes C-ordered float64 arrays')
        count = out.shape[0]
        if not (len(inputs) == len(self.groups)
                and all(a.shape == (count, size) for a, size in zip(inputs, self.groups))
                and out.shape == (count, self.width)):
            raise ValueError(f'batch takes inputs of shapes (N, {self.groups}) and out of '
                             f'shape (N, {self.width})')
        if self._batch(count, *(a.ctypes.data for a in inputs), prepared.address,
                       out.ctypes.data):
            raise MemoryError(f'{self.name}: no memory for a batch block')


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


class EffortStep:
    """
    The live effort stage's per-sample work over n joints, compiled (:func:`effort_step`).

    τ_ext by the momentum observer (the same operations, in the same order, as
    :class:`..effort.observer.MomentumObserver`, so the same results to the
    bit) or the direct residual, then the tip wrench w = (J Jᵀ + λ² 1)⁻¹ J τ_ext,
    then, once :meth:`watch` has set its thresholds, the collision detector's
    update (:meth:`..effort.collision.CollisionDetector.update`'s operations in
    its order: the same flags and filtered τ_ext, to the bit).  :attr:`inputs`
    is the buffer of one sample's inputs (B row-major, q̇, τ_measured, the
    Coriolis, gravity and friction terms, τ, then J row-major: n² + 6n + 6n
    floats), filled by the caller; calling returns τ_ext (n), the wrench (6),
    the collision flag (1: raised) and, per joint, whether it is over its
    threshold (n; 0 while not watching).
    """

    def __init__(self, library: ctypes.CDLL, n: int) -> None:
        self._step = library.effort_step
        self._step.argtypes = (ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p,
                               ctypes.c_double, ctypes.c_int, ctypes.c_int, ctypes.c_double,
                               ctypes.c_double, ctypes.c_void_p, ctypes.c_int64,
                               ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int)
        self._step.restype = None
        self.n = n
        self._state = (ctypes.c_double * (n * n + 4 * n))()
        self.inputs = (ctypes.c_double * (n * n + 12 * n))()
        self._out = (ctypes.c_double * (2 * n + 7))()
        self._clock = (ctypes.c_int64 * (5 + n))()
        self._settings = (ctypes.c_double * (5 + n))()
        self._watching = False
        self._addresses = tuple(ctypes.addressof(a) for a in (
            self._state, self.inputs, self._out, self._clock, self._settings))
        self.restart_collision()

    def watch(self, limits: Sequence[float], filter: float, settle_ns: int, duration_ns: int,
              hold_ns: int, max_gap_ns: float) -> None:
        """
        Run the collision detector from the next sample on, with these settings (restarted).

        ``limits``: per joint [N or N·m], ``inf`` for a joint not watched;
        ``filter``: the low-pass time constant [s] (0: none); the arming
        delay, the persistences and the gap that restarts it [ns], below 2⁵³.
        """
        self._settings[:] = [filter, max_gap_ns, settle_ns, duration_ns, hold_ns, *limits]
        self._watching = True
        self.restart_collision()

    def restart_collision(self) -> None:
        """Restart the detector: the filter from the next τ_ext, the flag cleared."""
        self._clock[:] = [0, 0, 0, -1, 0] + [-1] * self.n
        self._updated = False

    @property
    def filtered(self) -> list[float]:
        """Return the detector's filtered τ_ext at the last sample (n floats; [] before one)."""
        n = self.n
        return self._state[n * n + 3 * n:] if self._updated else []

    def __call__(self, h: float, first: bool, observer: bool, gain: float, damping: float,
                 stamp_ns: int = 0) -> list[float]:
        """Run one sample of :attr:`inputs` over ``h`` [s] at ``stamp_ns`` (``first``: no past)."""
        state, inputs, out, clock, settings = self._addresses
        self._step(self.n, state, inputs, h, first, observer, gain, damping, out, stamp_ns,
                   clock, settings, self._watching)
        self._updated = self._watching
        return self._out[:]


def compiler_command(required: bool = False) -> list[str] | str:
    """
    Return the C compiler's command line (``$CC``, else ``cc``), or why none is used.

    Unless ``required``, ``PRR_DYNAMICS_COMPILE=0`` is a reason too.
    """
    if not required and os.environ.get(COMPILE_ENV, '1').strip() == '0':
        return f'{COMPILE_ENV}=0'
    command = shlex.split(os.environ.get(CC_ENV) or 'cc')
    if not command or shutil.which(command[0]) is None:
        name = command[0] if command else os.environ.get(CC_ENV)
        return (f'no C compiler: {name!r} not found (install gcc or clang, '
                f'or set {CC_ENV})')
    return command


def load_kernels(identity: bytes, names: Sequence[str],
                 trace: Callable[[], Sequence[TracedKernel]], *, required: bool = False,
                 build: bool = True, optimisation: str = '-O3') -> Library | None:
    """
    Load (or compile, then load) the library of one robot structure.

    ``identity`` says what the kernels compute (the structure and the code
    that traces it); the library's name hashes it with the toolchain.
    ``trace()`` returns the :class:`TracedKernel` s named ``names``; it is
    called only when the library is not in the cache.  Returns ``None`` when
    no compiler is used (the fallback, logged once per process at INFO), or
    when the compilation fails or the cache is not to be trusted (a
    warning); ``required`` raises ``RuntimeError`` instead.  ``build=False``
    only loads a library that is in the cache (``None``, silently, if it is
    not); ``optimisation`` is the compiler's ``-O`` option.
    """
    compiler = compiler_command(required)
    if isinstance(compiler, str):
        return _fallback(compiler, required, 'info')
    flags = (optimisation, *FLAGS, *NATIVE)
    key = hashlib.sha256(identity + _toolchain(tuple(compiler))
                         + optimisation.encode()).hexdigest()[:24]
    start = time.perf_counter()
    try:
        try:
            path, built = cache.library('kernels', key, None, compiler, flags)
        except FileNotFoundError:
            if not build:
                return None
            path, built = cache.library('kernels', key, library_source(trace()), compiler,
                                        flags)
        loaded = ctypes.CDLL(str(path))
        kernels = {name: CompiledKernel(loaded, name) for name in names}
    except (OSError, CompileError, UntrustedCacheError) as error:
        return _fallback(f'{error}', required, 'warning')
    seconds = time.perf_counter() - start
    if built:
        _LOG.info('dynamics kernels compiled in %.1f s, cached in %s', seconds, path.parent)
    return Library(kernels, path, built, seconds)


class Library:
    """A loaded library of kernels: ``kernels`` by name, its ``path``, whether ``built`` now."""

    def __init__(self, kernels: dict[str, CompiledKernel], path: Path, built: bool,
                 seconds: float) -> None:
        self.kernels = kernels
        self.path = path          #: the shared library in the cache directory
        self.built = built        #: this process compiled it (else it came from the cache)
        self.seconds = seconds    #: time spent compiling and loading it


def _fallback(reason: str, required: bool, level: str) -> None:
    """Report (once per reason and process) why the numpy kernels run; raise if ``required``."""
    if required:
        raise RuntimeError(f'compiled dynamics kernels unavailable: {reason}')
    if reason not in _reported:
        _reported.add(reason)
        if level == 'info':
            _LOG.info('dynamics kernels: pure Python/numpy, not compiled (%s)', reason)
        else:
            _LOG.warning('compiled dynamics kernels unavailable (%s); using the numpy kernels',
                         reason)
    return None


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
    compiler, ``PRR_DYNAMICS_COMPILE=0``), the cache is not to be trusted, or
    the compilation failed (a warning).
    """
    compiler = compiler_command()
    if isinstance(compiler, str):
        return None
    key = hashlib.sha256(KALMAN.encode() + _toolchain(tuple(compiler))).hexdigest()[:24]
    try:
        path, _ = cache.library('kalman', key, KALMAN, compiler, ('-O3', *FLAGS, *NATIVE))
        return KalmanStep(ctypes.CDLL(str(path)), n)
    except (OSError, CompileError, UntrustedCacheError) as error:
        _LOG.warning('compiling the Kalman step failed (%s); using the Python loop', error)
        return None


#: The live effort step (:class:`EffortStep`): the momentum observer's update of
#: :class:`..effort.observer.MomentumObserver` (its operations, in its order) or the direct
#: residual, then the tip wrench of :func:`..effort.external.contact_wrench` by a Cholesky
#: solve of (J Jᵀ + λ² 1) w = J τ_ext, then the collision detector's update.
EFFORT = '''/* The live effort step, generated by prr_dynamics_ros.core.codegen.compiled. */
#include <math.h>
#include <stdint.h>

/* The collision detector's update of one sample (CollisionDetector.update: its
   operations, in its order).  clock: has_last, last, armed, quiet, colliding, then since
   (n) [ns; -1: not over]; settings: filter [s], max_gap, settle, duration, hold [ns],
   then the limits (n); y: the filtered tau_ext (n).  Writes the flag, then per joint
   whether it is over (n). */
static void collision_step(int64_t n, int64_t *clock, const double *settings, double *y,
                           const double *tau, int64_t stamp, double *out)
{
    const double filter = settings[0], max_gap = settings[1], *limits = settings + 5;
    const int64_t settle = (int64_t)settings[2], duration = (int64_t)settings[3];
    const int64_t hold = (int64_t)settings[4];
    int64_t *since = clock + 5;
    if (clock[0] && (double)(stamp - clock[1]) > max_gap) {
        clock[0] = 0;
        clock[3] = -1;
        clock[4] = 0;
        for (int64_t i = 0; i < n; i++) {
            since[i] = -1;
        }
    }
    if (!clock[0]) {
        clock[2] = stamp + settle;
        for (int64_t i = 0; i < n; i++) {
            y[i] = tau[i];
        }
    } else if (filter > 0.0) {
        const double a = exp((double)(clock[1] - stamp) * 1e-9 / filter);
        for (int64_t i = 0; i < n; i++) {
            y[i] = a * y[i] + (1.0 - a) * tau[i];
        }
    } else {
        for (int64_t i = 0; i < n; i++) {
            y[i] = tau[i];
        }
    }
    clock[0] = 1;
    clock[1] = stamp;
    const int armed = stamp >= clock[2];
    int any = 0, rise = 0;
    for (int64_t i = 0; i < n; i++) {
        const int over = armed && fabs(y[i]) > limits[i];
        out[1 + i] = over;
        if (over) {
            any = 1;
            if (since[i] < 0) {
                since[i] = stamp;
            }
            rise = rise || stamp - since[i] >= duration;
        } else {
            since[i] = -1;
        }
    }
    if (any) {
        clock[3] = -1;
    } else if (clock[3] < 0) {
        clock[3] = stamp;
    }
    if (rise) {
        clock[4] = 1;
    } else if (clock[4] && !any && stamp - clock[3] >= hold) {
        clock[4] = 0;
    }
    out[0] = (double)clock[4];
}

/* in: B (n*n), qd, tau_measured, coriolis, gravity, friction, torque (n each), J (6*n).
   state: e, B_old (n*n), qd_old, residual_old, y (the collision filter's).
   out: tau_ext (n), wrench (6), collision flag (1), over (n).  watch: run the detector. */
void effort_step(int64_t n, double *state, const double *in, double h, int first,
                 int observer, double gain, double damping, double *out, int64_t stamp,
                 int64_t *clock, const double *settings, int watch)
{
    const double *mass = in, *qd = in + n * n, *measured = qd + n, *coriolis = measured + n;
    const double *gravity = coriolis + n, *friction = gravity + n, *torque = friction + n;
    const double *jacobian = torque + n;
    double *e = state, *mass_old = e + n, *qd_old = mass_old + n * n;
    double *residual_old = qd_old + n;
    if (observer) {
        if (!first) {
            const double decay = exp(-gain * h);
            const double scale = (1.0 - decay) / gain;
            for (int64_t i = 0; i < n; i++) {
                double inertial = 0.0;
                for (int64_t j = 0; j < n; j++) {
                    inertial += 0.5 * (mass[i * n + j] + mass_old[i * n + j])
                                * (qd[j] - qd_old[j]);
                }
                const double residual = ((coriolis[i] + gravity[i]) + friction[i]) - measured[i];
                const double drive = inertial / h + 0.5 * (residual + residual_old[i]);
                e[i] = decay * e[i] + scale * drive;
            }
        } else {
            for (int64_t i = 0; i < n; i++) {
                e[i] = 0.0;
            }
        }
        for (int64_t i = 0; i < n; i++) {
            residual_old[i] = ((coriolis[i] + gravity[i]) + friction[i]) - measured[i];
            qd_old[i] = qd[i];
            out[i] = gain * e[i];
        }
        for (int64_t k = 0; k < n * n; k++) {
            mass_old[k] = mass[k];
        }
    } else {
        for (int64_t i = 0; i < n; i++) {
            out[i] = torque[i] - measured[i];
        }
    }
    /* w = (J J^T + damping^2 1)^-1 J tau_ext, by Cholesky: A = L L^T. */
    double a[36], b[6];
    for (int r = 0; r < 6; r++) {
        double jt = 0.0;
        for (int64_t j = 0; j < n; j++) {
            jt += jacobian[r * n + j] * out[j];
        }
        b[r] = jt;
        for (int c = 0; c <= r; c++) {
            double sum = r == c ? damping * damping : 0.0;
            for (int64_t j = 0; j < n; j++) {
                sum += jacobian[r * n + j] * jacobian[c * n + j];
            }
            a[r * 6 + c] = sum;
        }
    }
    for (int r = 0; r < 6; r++) {
        for (int c = 0; c <= r; c++) {
            double sum = a[r * 6 + c];
            for (int k = 0; k < c; k++) {
                sum -= a[r * 6 + k] * a[c * 6 + k];
            }
            a[r * 6 + c] = r == c ? sqrt(sum) : sum / a[c * 6 + c];
        }
    }
    for (int r = 0; r < 6; r++) {
        double sum = b[r];
        for (int k = 0; k < r; k++) {
            sum -= a[r * 6 + k] * b[k];
        }
        b[r] = sum / a[r * 6 + r];
    }
    for (int r = 5; r >= 0; r--) {
        double sum = b[r];
        for (int k = r + 1; k < 6; k++) {
            sum -= a[k * 6 + r] * b[k];
        }
        b[r] = sum / a[r * 6 + r];
        out[n + r] = b[r];
    }
    if (watch) {
        collision_step(n, clock, settings, state + n * n + 3 * n, out, stamp, out + n + 6);
    }
}
'''


def effort_step(n: int) -> EffortStep | None:
    """
    Return the compiled live effort step over ``n`` joints, or ``None`` for the Python forms.

    ``None`` as for :func:`kalman_step`.
    """
    compiler = compiler_command()
    if isinstance(compiler, str):
        return None
    key = hashlib.sha256(EFFORT.encode() + _toolchain(tuple(compiler))).hexdigest()[:24]
    try:
        path, _ = cache.library('effort', key, EFFORT, compiler, ('-O3', *FLAGS, *NATIVE))
        return EffortStep(ctypes.CDLL(str(path)), n)
    except (OSError, CompileError, UntrustedCacheError) as error:
        _LOG.warning('compiling the effort step failed (%s); using the Python forms', error)
        return None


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


def library_source(kernels: Sequence[TracedKernel]) -> str:
    """Return the C source of a library of ``kernels`` (:func:`kernel_source` each)."""
    return '\n'.join(['/* Dynamics kernels of one robot structure, generated by '
                      'prr_dynamics_ros.core.codegen.compiled. */',
                      '#include <stdlib.h>', SINCOS, *map(kernel_source, kernels)])


def kernel_source(kernel: TracedKernel) -> str:
    """
    Return the C functions of one traced kernel ``<name>_...``.

    ``prepare(p, d)`` computes the derived values ``d`` of the parameters
    ``p``; ``single(x, d, out)`` one sample (``x``: the groups' inputs
    concatenated); ``block`` the :data:`BLOCK` samples of a block, one row
    per value (``x[i·BLOCK + k]``), so that its loop over samples runs in
    SIMD lanes, plus a last row: the sum of the |q| whose sines it took, the
    samples to redo with ``single`` where that exceeds :data:`SINCOS_LIMIT`;
    ``batch`` copies blocks of samples in and out of it, through buffers on
    the heap (returns 1 when there is no memory for them).  Both give the
    same results to the bit.  ``<name>_layout`` holds the number of groups,
    their sizes, then the numbers of parameters, derived values, outputs and
    operations per sample.
    """
    name, size = kernel.name, BLOCK
    groups = [count for _, count in kernel.groups]
    inputs, width = sum(groups), kernel.width
    arguments, derived, outputs = kernel.arguments, kernel.derived, kernel.outputs
    angles = sorted({tracing.operand(args[0]) for _, op, args in kernel.lines
                     if op in ('sin', 'cos')})

    def line(name_: str, op: str, args: tuple, trig: bool) -> str:
        value = (f'{op}_{tracing.operand(args[0])}' if trig and op in ('sin', 'cos')
                 else FORMATS[op].format(*map(tracing.operand, args)))
        return f'const double {name_} = {value};'

    def body(indent: str, load: Callable[[int], str], trig: str,
             store: Callable[[int], str]) -> list[str]:
        lines = [f'{indent}const double {a.name} = {load(i)};' for i, a in enumerate(arguments)]
        for a in angles:
            lines += [f'{indent}double sin_{a}, cos_{a};',
                      f'{indent}{trig}({a}, &sin_{a}, &cos_{a});']
        lines += [indent + line(*entry, trig=True) for entry in kernel.lines]
        return lines + [f'{indent}{store(i)} = {tracing.operand(o)};'
                        for i, o in enumerate(outputs)]

    loads = [f'    const double {d.name} = d[{j}];' for j, d in enumerate(derived)]
    copy_in = []
    offset = 0
    for g, count in enumerate(groups):
        copy_in.append(f'                for (int i = 0; i < {count}; i++) '
                       f'x[({offset} + i) * {size} + k] = a{g}[(start + k) * {count} + i];')
        offset += count
    layout = ', '.join(map(str, [len(groups), *groups, len(kernel.parameter_inputs),
                                 len(derived), width, kernel.operations]))
    return '\n'.join([
        f'const int64_t {name}_layout[] = {{{layout}}};',
        '',
        f'void {name}_prepare(const double *restrict p, double *restrict d)',
        '{',
        *(f'    const double {a.name} = p[{i}];'
          for i, a in enumerate(kernel.parameter_inputs)),
        *('    ' + line(*entry, trig=False) for entry in kernel.prepare),
        *(f'    d[{j}] = {d.name};' for j, d in enumerate(derived)),
        '    (void)p; (void)d;',
        '}',
        '',
        f'void {name}_single(const double *restrict x, const double *restrict d, '
        'double *restrict out)',
        '{',
        *loads,
        *body('    ', lambda i: f'x[{i}]', 'trig_k', lambda i: f'out[{i}]'),
        '    (void)x; (void)d;',
        '}',
        '',
        f'static void {name}_block(const double *restrict x, const double *restrict d, '
        'double *restrict out)',
        '{',
        *loads,
        f'    for (int k = 0; k < {size}; k++) {{',
        *body('        ', lambda i: f'x[{i * size} + k]', 'sincos_k',
              lambda i: f'out[{i * size} + k]'),
        f'        out[{width * size} + k] = '
        + (' + '.join(f'fabs({a})' for a in angles) or '0.0') + ';',
        '    }',
        '    (void)x; (void)d;',
        '}',
        '',
        f'int {name}_batch(int64_t count, '
        + ''.join(f'const double *a{g}, ' for g in range(len(groups)))
        + 'const double *d, double *out)',
        '{',
        f'    double *x = calloc({max(inputs, 1) * size}, sizeof(double));',
        f'    double *rows = malloc({(width + 1) * size} * sizeof(double));',
        f'    double one[{max(inputs, 1)}];',
        '    if (x == NULL || rows == NULL) {',
        '        free(x);',
        '        free(rows);',
        '        return 1;',
        '    }',
        f'    for (int64_t start = 0; start < count; start += {size}) {{',
        f'        const int m = count - start < {size} ? (int)(count - start) : {size};',
        '        for (int k = 0; k < m; k++) {',
        *copy_in,
        '        }',
        f'        {name}_block(x, d, rows);',
        '        for (int k = 0; k < m; k++) {',
        f'            double *row = out + (start + k) * {width};',
        f'            for (int i = 0; i < {width}; i++) {{',
        f'                row[i] = rows[i * {size} + k];',
        '            }',
        f'            if (!(rows[{width * size} + k] <= LIMIT)) {{',
        f'                for (int i = 0; i < {inputs}; i++) {{',
        f'                    one[i] = x[i * {size} + k];',
        '                }',
        f'                {name}_single(one, d, row);',
        '            }',
        '        }',
        '    }',
        '    free(x);',
        '    free(rows);',
        '    return 0;',
        '}',
        ''])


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
    Return what a library depends on besides what it computes, once per process and compiler.

    The compiler's command and executable (path, size, time), its options,
    the CPU (:func:`_cpu`), the platform and the generators' own source
    (this module and :mod:`.tracing`).
    """
    executable = os.path.realpath(shutil.which(compiler[0]))
    status = os.stat(executable)
    parts = (*compiler, executable, str(status.st_size), str(status.st_mtime_ns), *FLAGS,
             *NATIVE, _cpu(), sys.platform, platform.machine())
    return (b'\0'.join(part.encode() for part in parts) + Path(__file__).read_bytes()
            + Path(tracing.__file__).read_bytes())
