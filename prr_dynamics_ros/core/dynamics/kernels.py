"""
The kernels of one robot structure, traced once, and their evaluation over samples.

A structure is what the joints are: their types, axes and fixed transforms.
Its kernels take the parameters (the inertial parameters π, gravity,
friction) as run-time inputs, so that one set of kernels, and one compiled
library (:mod:`..codegen.compiled`), serves every mass, payload, friction
value and gravity of that structure; :func:`structure_kernels` keeps them
per process.  The kernels:

* ``dynamics``: τ = B(q)q̈ + C(q, q̇)q̇ + G(q) + friction, its terms and B
  (:mod:`.rnea`, :mod:`.composite`);
* ``regressor``: Y(q, q̇, q̈) with τ_rigid = Y·π (:mod:`.regressor`);
* ``coriolis``: the Christoffel-consistent C(q, q̇) (:mod:`.coriolis`);
* ``tip_jacobian``: the tip's Jacobian in its own frame (:mod:`.kinematics`).

:class:`Evaluation` runs one of them with one parameter set: one sample as
floats, or batches in chunks (compiled: in threads, without the GIL; else
numpy); :class:`InverseDynamics` is the ``dynamics`` kernel of one chain.
"""

from __future__ import annotations

import functools
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..codegen import compiled as codegen
from ..codegen import tracing
from ..codegen.cache import CACHE_ENV
from ..codegen.compiled import CC_ENV, COMPILE_ENV, CompiledKernel, load_kernels
from ..codegen.tracing import PythonKernel, Scalar, TracedKernel
from ..robot.chain import SerialChain
from ..robot.inertial import chain_parameters, PER_BODY
from ...schema import TERM_NAMES
from .composite import composite_dynamics
from .coriolis import coriolis_matrix
from .kinematics import tip_jacobian
from .regressor import regressor_recursion
from .rnea import rnea_recursion

#: Samples per chunk in batch evaluation; bounds memory whatever the batch size.
CHUNK = 8192
#: The kernels of every structure, by library: what the node and ``process_bag`` run, and
#: what identification adds (compiled when first used: they take longest to compile).
GROUPS = {'dynamics': ('dynamics', 'tip_jacobian'), 'identification': ('regressor', 'coriolis')}
#: Every kernel of a structure.
NAMES = tuple(name for names in GROUPS.values() for name in names)
#: The C optimisation of each library: the live and batch kernels as fast as they come, the
#: identification kernels (run over one recording at a time) quicker to compile.
OPTIMISATION = {'dynamics': '-O3', 'identification': '-O1'}
#: Environment variable: the threads of a compiled batch (default: the usable cores).
THREADS_ENV = 'PRR_DYNAMICS_THREADS'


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


def dynamics_parameters(chain: SerialChain) -> np.ndarray:
    """
    Return the ``dynamics`` kernel's parameters of a chain (13·n + 3 values).

    π (10·n, :mod:`..robot.inertial`), gravity g_0 (3, m/s²), then the
    viscous, Coulomb and offset friction of each joint (n each).
    """
    joints = chain.joints
    return np.concatenate([chain_parameters(chain), chain.gravity,
                           [j.damping for j in joints], [j.friction for j in joints],
                           [j.offset for j in joints]])


def _trace(chain: SerialChain, name: str) -> TracedKernel:
    """Trace kernel ``name`` (one of :data:`NAMES`) of ``chain``'s structure."""
    n = chain.dof
    inertial = PER_BODY * n
    motion = (('q', n), ('qd', n), ('qdd', n))
    if name == 'dynamics':
        def build(q, qd, qdd, p):
            pi, gravity = p[:inertial], tuple(p[inertial:inertial + 3])
            viscous, coulomb, offset = (p[inertial + 3 + k * n:inertial + 3 + (k + 1) * n]
                                        for k in range(3))
            cor = rnea_recursion(chain, q, qd, [0.0] * n, (0.0, 0.0, 0.0), pi)
            mass, grav = composite_dynamics(chain, q, gravity, pi)
            inertia = [_sum(mass[i][j] * qdd[j] for j in range(n)) for i in range(n)]
            # Viscous, Coulomb and offset friction, added to the rest last.
            friction = [b * v + c * tracing.sign(v) + o
                        for b, c, o, v in zip(viscous, coulomb, offset, qd)]
            tau = [inertia[i] + cor[i] + grav[i] + friction[i] for i in range(n)]
            return [*tau, *inertia, *cor, *grav, *friction, *(m for row in mass for m in row)]
        return tracing.trace_kernel(name, motion, inertial + 3 + 3 * n, build)
    if name == 'regressor':
        def build(q, qd, qdd, p):
            return [y for row in regressor_recursion(chain, q, qd, qdd, tuple(p)) for y in row]
        return tracing.trace_kernel(name, motion, 3, build)
    if name == 'coriolis':
        def build(q, qd, p):
            return [c for row in coriolis_matrix(chain, q, qd, p) for c in row]
        return tracing.trace_kernel(name, motion[:2], inertial, build)
    if name == 'tip_jacobian':
        return tracing.trace_kernel(name, motion[:1], 0, lambda q, p: tip_jacobian(chain, q))
    raise ValueError(f'no kernel {name!r} (kernels: {", ".join(NAMES)})')


def _sum(values) -> Scalar:
    total: Scalar = 0.0
    for value in values:
        total = total + value
    return total


@functools.cache
def _sources() -> bytes:
    """Return the source of the modules that define what the kernels compute."""
    here = Path(__file__).parent
    return b''.join((here / f'{name}.py').read_bytes() for name in (
        'spatial', 'rnea', 'composite', 'regressor', 'coriolis', 'kinematics', 'kernels'))


def structure_identity(chain: SerialChain) -> bytes:
    """
    Return what identifies the kernels of ``chain``: its structure and the code that traces it.

    Joint types, axes and fixed transforms, to the bit; never the inertial
    parameters, gravity or friction, which are the kernels' inputs.
    """
    parts = [str(chain.dof).encode()]
    for joint in chain.joints:
        parts.append(joint.type.encode())
        for array in (joint.axis, joint.origin.rotation, joint.origin.translation,
                      joint.tip.rotation, joint.tip.translation):
            parts.append(np.ascontiguousarray(array, dtype='<f8').tobytes())
    return b'\0'.join(parts) + _sources()


class StructureKernels:
    """
    The kernels of one robot structure: compiled when a C compiler is there, else numpy.

    ``compiled``: ``None`` compiles them (or loads them from the cache) when
    a C compiler is installed and ``PRR_DYNAMICS_COMPILE`` is not ``0``;
    ``True`` requires the compiled kernels, ``False`` the Python/numpy ones.
    Each library of :data:`GROUPS` is loaded (or compiled) when one of its
    kernels is first asked for; the Python/numpy kernels are traced then too.
    ``build=False`` only loads libraries that are already in the cache, and
    runs the Python/numpy kernels of the others.
    """

    def __init__(self, chain: SerialChain, compiled: bool | None = None,
                 build: bool = True) -> None:
        self.chain = chain
        self._compiled = compiled
        self._build = build
        self._identity = structure_identity(chain)
        self._libraries: dict[str, codegen.Library | None] = {}
        self._python: dict[str, PythonKernel] = {}
        self._lock = threading.Lock()

    def library(self, group: str = 'dynamics') -> codegen.Library | None:
        """Return the loaded library of ``group`` (path, whether built now), or ``None``."""
        with self._lock:
            if group not in self._libraries:
                self._libraries[group] = None if self._compiled is False else load_kernels(
                    self._identity + group.encode(), GROUPS[group],
                    lambda: [_trace(self.chain, name) for name in GROUPS[group]],
                    required=self._compiled is True, build=self._build,
                    optimisation=OPTIMISATION[group])
            return self._libraries[group]

    @property
    def compiled(self) -> bool:
        """Whether the dynamics kernels run as machine code (else as Python/numpy)."""
        return self.library() is not None

    def kernel(self, name: str) -> CompiledKernel | PythonKernel:
        """Return kernel ``name`` (:data:`NAMES`), compiled, else traced as Python/numpy."""
        group = next((g for g, names in GROUPS.items() if name in names), None)
        if group is None:
            raise ValueError(f'no kernel {name!r} (kernels: {", ".join(NAMES)})')
        library = self.library(group)
        if library is not None:
            return library.kernels[name]
        with self._lock:
            if name not in self._python:
                self._python[name] = PythonKernel(_trace(self.chain, name))
            return self._python[name]


_registry: dict[tuple, StructureKernels] = {}
_registry_lock = threading.Lock()


def structure_kernels(chain: SerialChain, compiled: bool | None = None,
                      build: bool = True) -> StructureKernels:
    """
    Return the :class:`StructureKernels` of ``chain``'s structure, made once per process.

    Chains of the same structure (another payload, identified masses,
    friction, gravity) share them, whatever their parameters.
    """
    key = (structure_identity(chain), compiled, build,
           *(os.environ.get(name) for name in (COMPILE_ENV, CC_ENV, CACHE_ENV)))
    with _registry_lock:
        found = _registry.get(key)
        if found is None:
            found = _registry[key] = StructureKernels(chain, compiled, build)
    return found


def kernels_ready(chain: SerialChain) -> bool:
    """
    Whether a model of ``chain``'s structure can be made without compiling anything.

    True when its dynamics library is loaded or in the cache, or when the
    kernels would not be compiled (no compiler, ``PRR_DYNAMICS_COMPILE=0``).
    """
    if isinstance(codegen.compiler_command(), str):
        return True
    return structure_kernels(chain, build=False).library() is not None


class Evaluation:
    """
    One kernel with one parameter set: one sample, or batches of samples.

    ``parameters`` are the kernel's (``prepare``d here, once).  Batches go
    in chunks of :data:`CHUNK` samples: compiled, to a pool of threads (one
    per core, taken as they come free, each running without the GIL); else
    through the numpy kernel, whose outputs come as rows.
    """

    def __init__(self, kernel: CompiledKernel | PythonKernel, parameters: ArrayLike) -> None:
        self.kernel = kernel
        self.compiled = isinstance(kernel, CompiledKernel)
        self.width = kernel.width
        self.groups = kernel.groups
        self.prepared = kernel.prepare(np.asarray(parameters, dtype=float))

    def values(self, x: Sequence[float]) -> list[float]:
        """Return one sample's outputs as floats, of its inputs ``x`` (the groups in order)."""
        return self.kernel.values(x, self.prepared)

    def single(self, inputs: Sequence[np.ndarray]) -> np.ndarray:
        """Return one sample's outputs (a new array) of one vector per group."""
        if self.compiled:
            return self.kernel.single(inputs, self.prepared)
        return np.array(self.kernel.values(
            [v for vector in inputs for v in np.asarray(vector, dtype=float).tolist()],
            self.prepared))

    def batch(self, inputs: Sequence[np.ndarray], out: np.ndarray | None = None) -> np.ndarray:
        """
        Return the outputs (N, width) of a batch: one (N, size) float array per group.

        ``out``: an (>= N, width) C-ordered float64 array to write into (the
        result is a view of it).  Without ``out`` the numpy kernels' result
        is a transposed view of their rows (not C-contiguous).
        """
        count = inputs[0].shape[0]
        if self.compiled:
            out = np.empty((count, self.width)) if out is None else out[:count]
            self._compiled_batch([np.ascontiguousarray(a, dtype=np.float64) for a in inputs],
                                 out)
            return out
        rows = self._numpy_rows(inputs)
        if out is None:
            return rows.T
        out = out[:count]
        out[...] = rows.T
        return out

    def _numpy_rows(self, inputs: Sequence[np.ndarray]) -> np.ndarray:
        # The numpy kernels compute one row per output over a chunk of samples.
        count = inputs[0].shape[0]
        rows = np.empty((self.width, count))
        work = np.empty((self.kernel.slots, min(CHUNK, count)))
        for start in range(0, count, CHUNK):
            stop = min(start + CHUNK, count)
            columns = np.concatenate([a[start:stop].T for a in inputs])
            values = self.kernel.rows(columns, self.prepared, work[:, :stop - start])
            for row, value in zip(rows[:, start:stop], values):
                row[...] = value
        return rows

    def _compiled_batch(self, inputs: list[np.ndarray], out: np.ndarray) -> None:
        count = out.shape[0]
        starts = range(0, count, CHUNK)
        kernel, prepared = self.kernel, self.prepared

        def run(start: int) -> None:
            stop = start + CHUNK
            kernel.batch([a[start:stop] for a in inputs], prepared, out[start:stop])

        threads = batch_threads()
        if len(starts) > 1 and threads > 1:
            list(_pool(threads).map(run, starts))
        else:
            for start in starts:
                run(start)


class InverseDynamics:
    """
    Inverse dynamics of one serial chain: the ``dynamics`` kernel with the chain's parameters.

    ``compiled``: as :class:`StructureKernels`.  Both paths give the same
    results to rounding.  Building one for a chain of a known structure (a
    new payload, identified masses) traces and compiles nothing.
    """

    def __init__(self, chain: SerialChain, compiled: bool | None = None) -> None:
        self.chain = chain
        self.kernels = structure_kernels(chain, compiled)
        self._evaluation = Evaluation(self.kernels.kernel('dynamics'), dynamics_parameters(chain))
        self._shape = (chain.dof,)

    @property
    def compiled(self) -> bool:
        """Whether the kernels run as machine code (else as Python/numpy)."""
        return self.kernels.compiled

    @property
    def operations(self) -> int:
        """Arithmetic operations per sample (those on the parameters alone excluded)."""
        return self._evaluation.kernel.operations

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
        evaluation = self._evaluation
        if evaluation.compiled and out is None:
            # The common live case, cheaply: three float vectors (numpy arrays).
            try:
                if q.shape == qd.shape == qdd.shape == self._shape:
                    return self._unpack(evaluation.single((q, qd, qdd)))
            except (AttributeError, TypeError, ValueError):
                pass
        n = self.chain.dof
        q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
        if not q.shape == qd.shape == qdd.shape or q.ndim not in (1, 2) or q.shape[-1] != n:
            raise ValueError(f'q, qd and qdd must all have shape ({n},) or (N, {n}); '
                             f'got {q.shape}, {qd.shape}, {qdd.shape}')
        if q.ndim == 1:
            return self._unpack(evaluation.single((q, qd, qdd)))
        count = q.shape[0]
        if out is not None and not (
                out.dtype == np.float64 and out.ndim == 2 and out.shape[0] >= count
                and out.shape[1] == self.width and out.flags.c_contiguous
                and out.flags.writeable):
            raise ValueError(f'out must be a writable C-contiguous float64 array of shape '
                             f'(>= {count}, {self.width}) (InverseDynamics.buffer); '
                             f'got {out.dtype} {out.shape}')
        out = evaluation.batch((q, qd, qdd), out)
        vectors = out[:, :5 * n].reshape(count, 5, n).transpose(1, 0, 2)
        return Dynamics(*vectors, mass_matrix=out[:, 5 * n:].reshape(count, n, n))

    def values(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]) -> list[float]:
        """
        Return one sample's outputs as floats, for callers of lists (the live pipeline).

        ``q``, ``qd``, ``qdd``: n floats each (units as in ``__call__``);
        returns τ, inertia, Coriolis, gravity and friction terms (n each),
        then B row-major (n²): the fields of :class:`Dynamics` in order.
        """
        return self._evaluation.values([*q, *qd, *qdd])

    def _unpack(self, out: np.ndarray) -> Dynamics:
        """Return one sample's :class:`Dynamics`: views of the kernel's output vector."""
        n = self.chain.dof
        return Dynamics(out[:n], out[n:2 * n], out[2 * n:3 * n], out[3 * n:4 * n],
                        out[4 * n:5 * n], out[5 * n:].reshape(n, n))


def batch_threads() -> int:
    """Return the threads a compiled batch runs in: ``$PRR_DYNAMICS_THREADS`` or the cores."""
    setting = os.environ.get(THREADS_ENV, '').strip()
    if setting.isdigit() and int(setting) > 0:
        return int(setting)
    return len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()


@functools.lru_cache(maxsize=None)
def _pool(threads: int) -> ThreadPoolExecutor:
    """Return a pool of ``threads`` threads for compiled batches, made at its first use."""
    return ThreadPoolExecutor(threads, thread_name_prefix='prr_dynamics_batch')
