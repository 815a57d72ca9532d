"""The traced kernels of one chain: :class:`InverseDynamics` and its :class:`Dynamics`."""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..codegen import tracing
from ..codegen.compiled import compile_kernels, CompiledKernels
from ..codegen.tracing import Scalar
from ..robot.chain import SerialChain
from ...schema import TERM_NAMES
from .composite import composite_dynamics
from .rnea import rnea_recursion
from .spatial import constants


#: Samples per chunk in batch evaluation; bounds memory whatever the batch size.
CHUNK = 8192


class Dynamics(NamedTuple):
    """
    Joint-space inverse dynamics: τ and its terms, in joint order.

    Forces are in N (prismatic joints), torques in N·m (revolute joints).
    Each vector field has shape (n,) for one sample, (N, n) for a batch;
    ``mass_matrix`` is (n, n) or (N, n, n) in kg, kg·m or kg·m².  The fields
    are views of one buffer (for a batch not C-contiguous: use
    ``np.ascontiguousarray`` where a C layout is needed).  Immutable, and
    cheap to build (a named tuple: one sample's call is a few µs).
    """

    torque: np.ndarray
    inertia: np.ndarray
    coriolis: np.ndarray
    gravity: np.ndarray
    friction: np.ndarray
    mass_matrix: np.ndarray

    #: Names of the per-joint terms (the schema's), as used on topics, in files and plots.
    TERMS = TERM_NAMES


@dataclass(frozen=True)
class _Kernels:
    """The kernels of one chain: compiled (:mod:`.compiled`) or else Python/numpy."""

    compiled: CompiledKernels | None
    single: Callable | None
    batch: Callable | None
    operations: int


def _trace_breakdown(chain: SerialChain, compiled: bool | None) -> _Kernels:
    trace = tracing.Trace()
    n = chain.dof
    q, qd, qdd = trace.inputs('q', n), trace.inputs('qd', n), trace.inputs('qdd', n)
    zeros = [0.0] * n
    gravity = constants(chain.gravity)
    no_gravity = (0.0, 0.0, 0.0)
    cor = rnea_recursion(chain, q, qd, zeros, no_gravity)
    mass, grav = composite_dynamics(chain, q, gravity)
    inertia = [_sum(mass[i][j] * qdd[j] for j in range(n)) for i in range(n)]
    # Viscous plus Coulomb friction, damping·q̇ + friction·sign(q̇), added to the rest last.
    friction = [joint.damping * v + (joint.friction * tracing.sign(v) if joint.friction else 0.0)
                for joint, v in zip(chain.joints, qd)]
    tau = [inertia[i] + cor[i] + grav[i] for i in range(n)]
    if any(j.damping or j.friction for j in chain.joints):
        tau = [tau[i] + friction[i] for i in range(n)]
    outputs = [*tau, *inertia, *cor, *grav, *friction, *(m for row in mass for m in row)]
    arguments = [*q, *qd, *qdd]
    operations = len(tracing.live_lines(trace, outputs))
    if compiled is not False:
        kernels = compile_kernels(trace, arguments, outputs, required=compiled is True)
        if kernels is not None:
            return _Kernels(kernels, None, None, operations)
    single = tracing.compile_function(trace, arguments, outputs, batch=False)
    batch = tracing.compile_function(trace, arguments, outputs, batch=True)
    return _Kernels(None, single, batch, operations)


def _sum(values) -> Scalar:
    total: Scalar = 0.0
    for value in values:
        total = total + value
    return total


class InverseDynamics:
    """
    Inverse dynamics of one serial chain, compiled once, evaluated many times.

    ``compiled``: ``None`` compiles the kernels to machine code when a C
    compiler is installed (:mod:`.compiled`, ``PRR_DYNAMICS_COMPILE=0`` forbids it) and
    else runs them as Python/numpy; ``True`` requires the compiled kernels,
    ``False`` the Python/numpy ones.  Both give the same results to rounding.
    """

    def __init__(self, chain: SerialChain, compiled: bool | None = None) -> None:
        self.chain = chain
        self._kernels = _trace_breakdown(chain, compiled)
        self._shape = (chain.dof,)
        kernels = self._kernels.compiled
        self._compiled_single = kernels.single if kernels is not None else None
        self._compiled_values = kernels.values if kernels is not None else None

    @property
    def compiled(self) -> bool:
        """Whether the kernels run as machine code (else as Python/numpy)."""
        return self._kernels.compiled is not None

    @property
    def operations(self) -> int:
        """Arithmetic operations per sample in the compiled breakdown."""
        return self._kernels.operations

    @property
    def width(self) -> int:
        """Values per sample in an output buffer: τ and its four terms (5n), then B (n²)."""
        n = self.chain.dof
        return 5 * n + n * n

    def buffer(self, count: int) -> np.ndarray:
        """Return an output buffer for batches of up to ``count`` samples (see ``__call__``)."""
        return np.empty((count, self.width))

    def __call__(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, *,
                 out: np.ndarray | None = None) -> Dynamics:
        """
        τ and its terms at joint positions, velocities and accelerations.

        Inputs are array-likes of shape (n,) or (N, n), in chain joint order
        (m or rad, m/s or rad/s, m/s² or rad/s²).  ``out``, for a batch: an
        array from :meth:`buffer` (at least N rows) to write the results into
        instead of a new one, which spares a caller that runs chunk after
        chunk the cost of fresh memory (its page faults); the returned fields
        are views of it, valid until it is used again.
        """
        single = self._compiled_single
        if single is not None and out is None:
            # The common live case, cheaply: three float vectors (numpy arrays).
            try:
                if q.shape == qd.shape == qdd.shape == self._shape:
                    return self._unpack(single(q, qd, qdd))
            except (AttributeError, TypeError, ValueError):
                pass
        n = self.chain.dof
        q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
        if not q.shape == qd.shape == qdd.shape or q.ndim not in (1, 2) or q.shape[-1] != n:
            raise ValueError(f'q, qd and qdd must all have shape ({n},) or (N, {n}); '
                             f'got {q.shape}, {qd.shape}, {qdd.shape}')
        if q.ndim == 1:
            return self._single(q, qd, qdd)
        count = q.shape[0]
        if out is not None and not (
                out.dtype == np.float64 and out.ndim == 2 and out.shape[0] >= count
                and out.shape[1] == self.width and out.flags.c_contiguous
                and out.flags.writeable):
            raise ValueError(f'out must be a writable C-contiguous float64 array of shape '
                             f'(>= {count}, {self.width}) (InverseDynamics.buffer); '
                             f'got {out.dtype} {out.shape}')
        if self._kernels.compiled is not None:
            out = self.buffer(count) if out is None else out[:count]
            self._compiled_batch(q, qd, qdd, out)
        elif out is None:
            # Its rows are the numpy kernels' own (one per output): views, not copies.
            out = self._numpy_batch(q, qd, qdd).T
        else:
            out = out[:count]
            out[...] = self._numpy_batch(q, qd, qdd).T
        vectors = out[:, :5 * n].reshape(count, 5, n).transpose(1, 0, 2)
        return Dynamics(*vectors, mass_matrix=out[:, 5 * n:].reshape(count, n, n))

    def values(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]) -> list[float]:
        """
        Return one sample's outputs as floats, for callers of lists (the live pipeline).

        ``q``, ``qd``, ``qdd``: n floats each (units as in ``__call__``);
        returns τ, inertia, Coriolis, gravity and friction terms (n each),
        then B row-major (n²): the fields of :class:`Dynamics` in order.
        """
        if self._compiled_values is not None:
            return self._compiled_values([*q, *qd, *qdd])
        return list(self._kernels.single(*q, *qd, *qdd))

    def _unpack(self, out: np.ndarray) -> Dynamics:
        """Return one sample's :class:`Dynamics`: views of the kernel's output vector."""
        n = self.chain.dof
        return Dynamics(out[:n], out[n:2 * n], out[2 * n:3 * n], out[3 * n:4 * n],
                        out[4 * n:5 * n], out[5 * n:].reshape(n, n))

    def _single(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> Dynamics:
        if self._compiled_single is not None:
            return self._unpack(self._compiled_single(q, qd, qdd))
        return self._unpack(np.array(self._kernels.single(*q.tolist(), *qd.tolist(),
                                                          *qdd.tolist())))

    def _numpy_batch(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        # The numpy kernels compute one row per output over a chunk of samples.
        count = q.shape[0]
        rows = np.empty((self.width, count))
        work = np.empty((self._kernels.batch.slots, min(CHUNK, count)))
        for start in range(0, count, CHUNK):
            stop = min(start + CHUNK, count)
            columns = np.concatenate((q[start:stop].T, qd[start:stop].T, qdd[start:stop].T))
            values = self._kernels.batch(*columns, work=work[:, :stop - start])
            for row, value in zip(rows[:, start:stop], values):
                row[...] = value
        return rows

    def _compiled_batch(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                        out: np.ndarray) -> None:
        # One row of outputs per sample, written by the compiled loop.  Chunks
        # go to threads, one per core, taken as they come free (a thread
        # stalled by another process's load does not hold the others), each
        # loop running without the GIL.
        count = q.shape[0]
        q, qd, qdd = (np.ascontiguousarray(x) for x in (q, qd, qdd))
        batch = self._kernels.compiled.batch
        starts = range(0, count, CHUNK)

        def run(start: int) -> None:
            stop = start + CHUNK
            batch(q[start:stop], qd[start:stop], qdd[start:stop], out[start:stop])

        threads = _threads()
        if len(starts) > 1 and threads > 1:
            list(_pool(threads).map(run, starts))
        else:
            for start in starts:
                run(start)


#: Environment variable: the threads of a compiled batch (default: the usable cores).
THREADS_ENV = 'PRR_DYNAMICS_THREADS'


def _threads() -> int:
    """Return the threads a compiled batch runs in: ``$PRR_DYNAMICS_THREADS`` or the cores."""
    setting = os.environ.get(THREADS_ENV, '').strip()
    if setting.isdigit() and int(setting) > 0:
        return int(setting)
    return len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()


@functools.lru_cache(maxsize=None)
def _pool(threads: int) -> ThreadPoolExecutor:
    """Return a pool of ``threads`` threads for compiled batches, made at its first use."""
    return ThreadPoolExecutor(threads, thread_name_prefix='prr_dynamics_batch')
