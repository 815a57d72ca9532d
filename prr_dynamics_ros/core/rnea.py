"""
Recursive Newton-Euler inverse dynamics and the B/C/G breakdown, over batches.

The recursion is Siciliano's (*Robotics: Modelling, Planning and Control*,
section 7.5, equations (7.107)–(7.114)): a forward pass of the angular
velocity ω_i, angular acceleration ω̇_i, origin acceleration p̈_i and
centre-of-mass acceleration p̈_Ci of each link, in the link's own frame,
starting from p̈_0 = −g_0; then a backward pass of the force f_i and moment
μ_i exerted on link i by link i−1 at O_{i−1}, and τ_i, their projection on
the joint axis z_{i−1}.  :func:`newton_euler_links` puts each chain, whatever
its ``origin · motion · tip`` joints (:mod:`.chain`; URDF robots among them),
into Siciliano's terms, one small record per link, so that
:func:`rnea_recursion` is his equations line by line.

The breakdown τ = B(q)·q̈ + C(q, q̇)·q̇ + G(q) (+ friction): C·q̇ = RNEA(q, q̇,
0) without gravity; B(q) by the composite rigid body algorithm and G(q) from
the same composite bodies (:func:`composite_dynamics`), and τ is the sum of
the terms.  Each term has its own oracle in the tests (a Lagrangian model,
Pinocchio), and :func:`rnea_recursion` run directly gives τ in one pass.

The algorithms are written once over scalars and traced (:mod:`.tracing`)
into straight-line code per robot, compiled to machine code when a C compiler
is installed (:mod:`.compiled`: one sample, and a batch loop in threads over
chunks), and else run on floats for one sample and on numpy arrays, chunk by
chunk, for a batch.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike

from . import tracing
from ..schema import TERM_NAMES
from .chain import Joint, SerialChain
from .compiled import compile_kernels, CompiledKernels
from .tracing import Scalar

Vec = tuple[Scalar, Scalar, Scalar]
Mat = tuple[Vec, Vec, Vec]

ZERO: Vec = (0.0, 0.0, 0.0)
IDENTITY: Mat = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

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


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0])


def _plus(*vectors: Vec) -> Vec:
    x, y, z = vectors[0]
    for v in vectors[1:]:
        x, y, z = x + v[0], y + v[1], z + v[2]
    return (x, y, z)


def _scale(s: Scalar, v: Vec) -> Vec:
    return (s * v[0], s * v[1], s * v[2])


def _dot(a: Vec, b: Vec) -> Scalar:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _apply(m: Mat, v: Vec) -> Vec:
    return tuple(_dot(row, v) for row in m)


def _apply_t(m: Mat, v: Vec) -> Vec:
    return tuple(m[0][j] * v[0] + m[1][j] * v[1] + m[2][j] * v[2] for j in range(3))


def _consts(array: np.ndarray) -> tuple:
    return tuple(_consts(row) for row in array) if array.ndim > 1 else tuple(map(float, array))


def _rotation(joint: Joint, q: Scalar) -> Mat:
    """R_i^{i−1}(q): orientation of frame i in frame i−1."""
    fixed_r, tip_r = joint.origin.rotation, joint.tip.rotation
    if joint.type == 'prismatic':
        return _consts(fixed_r @ tip_r)
    u = joint.axis
    skew = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    along = fixed_r @ np.outer(u, u) @ tip_r
    across = fixed_r @ (np.eye(3) - np.outer(u, u)) @ tip_r
    turn = fixed_r @ skew @ tip_r
    c, s = tracing.cos(q), tracing.sin(q)
    return tuple(tuple(float(along[i, j]) + c * float(across[i, j]) + s * float(turn[i, j])
                       for j in range(3)) for i in range(3))


class NewtonEulerLink(NamedTuple):
    """
    Link i as Siciliano's recursion reads it (section 7.5): vectors in frame i.

    Frame i has the axes of the chain's frame i and its origin O_i on the axis
    of joint i + 1, at the origin of that joint's frame (the chain's O_i for
    the last link), as Siciliano's frames do: O_{i−1} lies on the axis of
    joint i, and r_{i−1,i} is fixed in link i for a revolute joint.  The
    entries are constants or traced expressions of q_i.
    """

    R: Mat           #: R_i^{i−1}(q_i), the orientation of frame i in frame i−1
    r: Vec           #: r_{i−1,i}^i, O_{i−1} → O_i (m); with d_i z for a prismatic joint
    r_c: Vec         #: r_{i,Ci}^i, O_i → C_i, the centre of mass (m)
    m: float         #: m_i (kg)
    I: Mat           #: Ī_i^i, the inertia tensor about C_i (kg·m²)
    z: Vec           #: R_i^{i−1 T} z_{i−1}, the unit axis of joint i
    prismatic: bool  #: joint i slides (else it turns)


def newton_euler_links(chain: SerialChain, q: Sequence[Scalar]) -> list[NewtonEulerLink]:
    """Return the links of ``chain`` at joint positions ``q`` (m or rad) in Siciliano's terms."""
    links = []
    for i, (joint, qi) in enumerate(zip(chain.joints, q)):
        # O_i moves from the chain's frame origin to the next joint's origin.
        shift = chain.joints[i + 1].origin.translation if i + 1 < chain.dof else np.zeros(3)
        z = joint.tip.rotation.T @ joint.axis
        r = _consts(joint.tip.rotation.T @ joint.tip.translation + shift)
        if joint.type == 'prismatic':
            r = _plus(_scale(qi, _consts(z)), r)
        links.append(NewtonEulerLink(
            R=_rotation(joint, qi), r=r, r_c=_consts(joint.link.com - shift), m=joint.link.mass,
            I=_consts(joint.link.inertia), z=_consts(z), prismatic=joint.type == 'prismatic'))
    return links


def rnea_recursion(chain: SerialChain, q: Sequence[Scalar], qd: Sequence[Scalar],
                   qdd: Sequence[Scalar], gravity: Vec) -> list[Scalar]:
    """
    Joint forces/torques τ of one Newton-Euler pass over scalars.

    Siciliano's equations (7.107)–(7.110) forward and (7.112)–(7.114)
    backward, on :func:`newton_euler_links`; no motor rotors (7.111) and no
    friction (added by :class:`InverseDynamics`).  ``gravity`` is g_0 in the
    base frame (m/s²); pass zeros to leave it out.  Works on floats, numpy
    arrays or traced symbols alike.
    """
    links = newton_euler_links(chain, q)
    # Forward, base to tip, from ω_0 = ω̇_0 = 0 and p̈_0 = −g_0.
    w, dw, ddp = ZERO, ZERO, tuple(-g for g in gravity)
    forward = []
    for link, dq, ddq in zip(links, qd, qdd):
        R, r, z = link.R, link.r, link.z
        w_prev = _apply_t(R, w)  # ω_{i−1} in frame i
        if link.prismatic:
            w = w_prev                                                           # (7.107)
            dw = _apply_t(R, dw)                                                 # (7.108)
            ddp = _plus(_apply_t(R, ddp), _scale(ddq, z), _scale(2.0 * dq, _cross(w, z)),
                        _cross(dw, r), _cross(w, _cross(w, r)))                  # (7.109)
        else:
            w = _plus(w_prev, _scale(dq, z))                                     # (7.107)
            dw = _plus(_apply_t(R, dw), _scale(ddq, z),
                       _scale(dq, _cross(w_prev, z)))                            # (7.108)
            ddp = _plus(_apply_t(R, ddp), _cross(dw, r), _cross(w, _cross(w, r)))  # (7.109)
        ddp_c = _plus(ddp, _cross(dw, link.r_c), _cross(w, _cross(w, link.r_c)))  # (7.110)
        forward.append((w, dw, ddp_c))

    # Backward, tip to base, from f_{n+1} = μ_{n+1} = 0.
    tau: list[Scalar] = [0.0] * len(links)
    f, mu, R_next = ZERO, ZERO, IDENTITY
    for i in reversed(range(len(links))):
        link, (w, dw, ddp_c) = links[i], forward[i]
        f_next, mu_next = _apply(R_next, f), _apply(R_next, mu)  # f_{i+1}, μ_{i+1} in frame i
        f = _plus(f_next, _scale(link.m, ddp_c))                                 # (7.112)
        # −f_i × (r_{i−1,i} + r_{i,Ci}), written (r_{i−1,i} + r_{i,Ci}) × f_i:
        mu = _plus(_cross(_plus(link.r, link.r_c), f), mu_next, _cross(f_next, link.r_c),
                   _apply(link.I, dw), _cross(w, _apply(link.I, w)))             # (7.113)
        tau[i] = _dot(f if link.prismatic else mu, link.z)                       # (7.114)
        R_next = link.R
    return tau


def _joint_geometry(joint: Joint, q: Scalar) -> tuple[Mat, Vec, Vec, Vec]:
    """
    R_i^{i−1}, the axis z, J→O_i and O_{i−1}→O_i of joint ``i``.

    The axis z and the vector from the joint point J to the origin O_i are
    in frame i; O_{i−1}→O_i is in frame i−1.
    """
    rot = _rotation(joint, q)
    z = _consts(joint.tip.rotation.T @ joint.axis)
    tip_offset = _consts(joint.tip.rotation.T @ joint.tip.translation)
    origin = _consts(joint.origin.translation)
    if joint.type == 'revolute':
        return rot, z, tip_offset, _plus(origin, _apply(rot, tip_offset))
    moved = _plus(tip_offset, _scale(q, z))
    return rot, z, _plus(_apply_t(rot, origin), moved), _plus(origin, _apply(rot, moved))


def _rotate_inertia(rot: Mat, inertia: Mat) -> Mat:
    """R·I·Rᵀ for a symmetric I, computing the upper triangle only."""
    left = tuple(tuple(_dot(rot[a], tuple(inertia[k][b] for k in range(3))) for b in range(3))
                 for a in range(3))
    upper = {(a, b): _dot(left[a], rot[b]) for a in range(3) for b in range(a, 3)}
    return tuple(tuple(upper[min(a, b), max(a, b)] for b in range(3)) for a in range(3))


def _shift_inertia(inertia: Mat, mass: Scalar, first: Vec, p: Vec) -> Mat:
    """
    Rotational inertia about O' of a body known about O, where p = O'→O.

    ``first`` is the first moment of mass about O (mass × O→COM); all in one frame.
    I_O' = I_O + m(|p|²·1 − p·pᵀ) + 2(p·h)·1 − (h·pᵀ + p·hᵀ).
    """
    diagonal = _plus((mass * _dot(p, p),) * 3, (2.0 * _dot(p, first),) * 3)
    out = {}
    for a in range(3):
        for b in range(a, 3):
            term = inertia[a][b] - mass * p[a] * p[b] - (first[a] * p[b] + p[a] * first[b])
            out[a, b] = term + diagonal[a] if a == b else term
    return tuple(tuple(out[min(a, b), max(a, b)] for b in range(3)) for a in range(3))


def composite_dynamics(chain: SerialChain, q: Sequence[Scalar],
                       gravity: Vec) -> tuple[list[list[Scalar]], list[Scalar]]:
    """
    Mass matrix B(q) and gravity torques G(q) from composite bodies, over scalars.

    The composite rigid body algorithm: the composite body of link i (links
    i..n) is carried as mass, first moment and rotational inertia about O_i in
    frame i.  Column i of B is the wrench that accelerating joint i alone
    needs, carried down the chain as in the backward pass of
    :func:`rnea_recursion`; G_i is the joint's share of the weight of the
    composite body (``gravity`` g_0 in the base frame, m/s²).  Works on
    floats, arrays or traced symbols alike.
    """
    n = chain.dof
    geometry = [_joint_geometry(joint, qi) for joint, qi in zip(chain.joints, q)]
    weight = [gravity]
    for rot, _, _, _ in geometry:
        weight.append(_apply_t(rot, weight[-1]))
    bmat: list[list[Scalar]] = [[0.0] * n for _ in range(n)]
    grav: list[Scalar] = [0.0] * n
    mass: Scalar = 0.0
    first: Vec = (0.0, 0.0, 0.0)
    inertia: Mat = ((0.0,) * 3,) * 3
    for i in reversed(range(n)):
        link = chain.joints[i].link
        com = link.com
        own = link.inertia + link.mass * (float(com @ com) * np.eye(3) - np.outer(com, com))
        own_first = _consts(link.mass * com)
        if i == n - 1:
            mass, first, inertia = link.mass, own_first, _consts(own)
        else:
            rot, _, _, p = geometry[i + 1]
            moved = _apply(rot, first)
            shifted = _shift_inertia(_rotate_inertia(rot, inertia), mass, moved, p)
            first = _plus(own_first, moved, _scale(mass, p))
            mass = mass + link.mass
            inertia = tuple(tuple(float(own[a, b]) + shifted[a][b] for b in range(3))
                            for a in range(3))
        _, z, offset, _ = geometry[i]
        g = weight[i + 1]
        if chain.joints[i].type == 'revolute':
            velocity = _cross(z, offset)
            force = _plus(_scale(mass, velocity), _cross(z, first))
            moment = _plus(_apply(inertia, z), _cross(first, velocity))
            grav[i] = -_dot(_cross(_plus(first, _scale(mass, offset)), g), z)
        else:
            force, moment = _scale(mass, z), _cross(first, z)
            grav[i] = -(mass * _dot(g, z))
        for j in range(i, -1, -1):
            _, zj, offset_j, _ = geometry[j]
            if j < i:
                rot, _, _, p = geometry[j + 1]
                force = _apply(rot, force)
                moment = _plus(_apply(rot, moment), _cross(p, force))
            if chain.joints[j].type == 'revolute':
                entry = _dot(_plus(moment, _cross(offset_j, force)), zj)
            else:
                entry = _dot(force, zj)
            bmat[j][i] = bmat[i][j] = entry
    return bmat, grav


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
    gravity = _consts(chain.gravity)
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
