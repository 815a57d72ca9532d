"""
Trace scalar arithmetic into straight-line Python code.

The RNEA recursion (``rnea.py``) is written once, over plain scalars.  Run on
:class:`Sym` values it records every operation instead of computing it,
folding constants on the way (``0 * x``, ``1 * x``, ``x + 0``) and sharing
repeated subexpressions, so that the structure of a robot (axes along z,
rotations with zero entries, links without offsets) costs nothing at run time.
:func:`trace_kernel` records a computation of per-sample inputs (q, q̇, q̈) and
parameters (masses, gravity, friction), and splits it into what depends on the
parameters alone, done once per parameter set, and what is done per sample.
:class:`PythonKernel` runs the record as Python, on floats (one sample,
``math.sin``) or on numpy arrays (a batch, numpy ufuncs, sine and cosine from
tan(x/2) to within :data:`SIN_COS_ERROR`): one algorithm, two speeds.
:mod:`.compiled` writes the same straight-line code in C and compiles it to
machine code when a C compiler is installed; these functions are its fallback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence, Union

import numpy as np

Scalar = Union['Sym', float]

#: Bound on the absolute error of the batch kernels' sine and cosine, for any
#: finite angle (``_batch_body`` derives it): 6.5·2⁻⁵³ ≈ 7.2e-16.  Their relative
#: error is not bounded: it grows without limit near a zero of the cosine or sine.
SIN_COS_ERROR = 6.5 * 2.0 ** -53


class Trace:
    """The record of a traced computation: one assignment per operation."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str, tuple[Scalar, ...]]] = []
        self._cache: dict[tuple, Sym] = {}

    def inputs(self, prefix: str, count: int) -> list['Sym']:
        """Return ``count`` input symbols named ``prefix0``, ``prefix1``, ..."""
        return [Sym(self, f'{prefix}{i}') for i in range(count)]

    def emit(self, op: str, *args: Scalar) -> 'Sym':
        """Record ``op(args)`` once; a repeated operation returns the same symbol."""
        key = (op,) + tuple(_key(arg) for arg in args)
        if op in ('+', '*'):
            key = (op,) + tuple(sorted(key[1:], key=repr))
        found = self._cache.get(key)
        if found is not None:
            return found
        sym = Sym(self, f't{len(self.lines)}', neg_of=args[0] if op == 'neg' else None)
        if op == '*' and not isinstance(args[1], Sym):
            sym.scaled = (args[0], float(args[1]))
        self.lines.append((sym.name, op, args))
        self._cache[key] = sym
        return sym


class Sym:
    """A traced scalar.  Arithmetic with floats folds constants."""

    __slots__ = ('trace', 'name', 'neg_of', 'scaled')
    __array_priority__ = 1000

    def __init__(self, trace: Trace, name: str, neg_of: Scalar | None = None) -> None:
        self.trace = trace
        self.name = name
        self.neg_of = neg_of
        self.scaled: tuple[Sym, float] | None = None

    def __add__(self, other: Scalar) -> Scalar:
        return add(self, other)

    __radd__ = __add__

    def __sub__(self, other: Scalar) -> Scalar:
        return sub(self, other)

    def __rsub__(self, other: Scalar) -> Scalar:
        return sub(other, self)

    def __mul__(self, other: Scalar) -> Scalar:
        return mul(self, other)

    __rmul__ = __mul__

    def __neg__(self) -> Scalar:
        return neg(self)

    def __repr__(self) -> str:
        return self.name


def _key(value: Scalar) -> object:
    return value.name if isinstance(value, Sym) else float(value)


def _trace_of(*values: Scalar) -> Trace:
    return next(v.trace for v in values if isinstance(v, Sym))


def add(a: Scalar, b: Scalar) -> Scalar:
    """Return ``a + b``, folded."""
    if not isinstance(a, Sym) and not isinstance(b, Sym):
        return float(a) + float(b)
    if not isinstance(a, Sym) and a == 0.0:
        return b
    if not isinstance(b, Sym) and b == 0.0:
        return a
    if isinstance(b, Sym) and b.neg_of is not None:
        return sub(a, b.neg_of)
    if isinstance(a, Sym) and a.neg_of is not None:
        return sub(b, a.neg_of)
    return _trace_of(a, b).emit('+', a, b)


def sub(a: Scalar, b: Scalar) -> Scalar:
    """Return ``a - b``, folded."""
    if not isinstance(a, Sym) and not isinstance(b, Sym):
        return float(a) - float(b)
    if not isinstance(b, Sym) and b == 0.0:
        return a
    if not isinstance(a, Sym) and a == 0.0:
        return neg(b)
    if a is b:
        return 0.0
    if isinstance(b, Sym) and b.neg_of is not None:
        return add(a, b.neg_of)
    if isinstance(a, Sym) and a.neg_of is not None:
        return neg(add(a.neg_of, b))
    return _trace_of(a, b).emit('-', a, b)


def mul(a: Scalar, b: Scalar) -> Scalar:
    """Return ``a * b``, folded."""
    if not isinstance(a, Sym) and not isinstance(b, Sym):
        return float(a) * float(b)
    if not isinstance(a, Sym):
        a, b = b, a
    if not isinstance(b, Sym):
        if b == 0.0:
            return 0.0
        if b == 1.0:
            return a
        if b == -1.0:
            return neg(a)
        if a.neg_of is not None:
            return mul(a.neg_of, -b)
        if a.scaled is not None:
            return mul(a.scaled[0], a.scaled[1] * b)
    elif a.neg_of is not None and b.neg_of is not None:
        return mul(a.neg_of, b.neg_of)
    elif a.neg_of is not None:
        # (-x)·y = -(x·y): the sign moves on, to be absorbed by an addition.
        return neg(mul(a.neg_of, b))
    elif b.neg_of is not None:
        return neg(mul(a, b.neg_of))
    return _trace_of(a, b).emit('*', a, b)


def neg(a: Scalar) -> Scalar:
    """Return ``-a``, folded."""
    if not isinstance(a, Sym):
        return -float(a)
    if a.neg_of is not None:
        return a.neg_of
    return a.trace.emit('neg', a)


def sin(a: Scalar) -> Scalar:
    """Return the sine: traced for a symbol, computed for a float or an array."""
    return a.trace.emit('sin', a) if isinstance(a, Sym) else np.sin(a)


def cos(a: Scalar) -> Scalar:
    """Return the cosine: traced for a symbol, computed for a float or an array."""
    return a.trace.emit('cos', a) if isinstance(a, Sym) else np.cos(a)


def sign(a: Scalar) -> Scalar:
    """Return −1, 0 or 1 (NaN for NaN) by the sign: traced for a symbol, else numpy's."""
    return a.trace.emit('sign', a) if isinstance(a, Sym) else np.sign(a)


def float_sign(x: float) -> float:
    """Return ``np.sign(x)`` of a float without numpy: −1.0, 1.0, or ``x`` itself (0, NaN)."""
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else x


#: The source text of each traced operation, as Python and C write it.
FORMATS = {'+': '{0} + {1}', '-': '{0} - {1}', '*': '{0} * {1}',
           'neg': '-{0}', 'sin': 'sin({0})', 'cos': 'cos({0})', 'sign': 'sign({0})'}


def operand(value: Scalar) -> str:
    """Return the source text of a traced value or a folded constant."""
    if isinstance(value, Sym):
        return value.name
    text = repr(float(value))
    return f'({text})' if text.startswith('-') else text


_UFUNCS = {'+': 'add', '-': 'subtract', '*': 'multiply', 'neg': 'negative',
           'sign': 'sign'}

Line = tuple[str, str, tuple]


def live_lines(trace: Trace, outputs: Sequence[Scalar]) -> list[Line]:
    """Return the recorded operations that ``outputs`` depend on, in order."""
    needed = {o.name for o in outputs if isinstance(o, Sym)}
    kept = []
    for name, op, args in reversed(trace.lines):
        if name in needed:
            kept.append((name, op, args))
            needed.update(a.name for a in args if isinstance(a, Sym))
    kept.reverse()
    return kept


def straight_line(kept: Sequence[Line], indent: str) -> list[str]:
    """Return one scalar assignment per operation, ``t7 = t3 * q1``; functions by name."""
    return [f'{indent}{name} = ' + FORMATS[op].format(*map(operand, args))
            for name, op, args in kept]


@dataclass(frozen=True)
class TracedKernel:
    """
    A traced computation of per-sample inputs and parameters, split by what it depends on.

    ``groups`` are the per-sample inputs: (prefix, size) each, e.g. q, q̇, q̈;
    ``parameters`` the number of parameter inputs ``p0``, ``p1``, ...: values
    that change rarely (masses, gravity, friction).  ``prepare`` holds the
    operations on parameters alone, done once per parameter set, and
    ``derived`` the values of them that the per-sample operations ``lines``
    (or the outputs directly) read.  One sample's ``outputs`` are the values
    of ``outputs`` given the sample inputs and ``derived``.
    """

    name: str
    groups: tuple[tuple[str, int], ...]
    arguments: tuple[Sym, ...]
    parameter_inputs: tuple[Sym, ...]
    prepare: tuple[Line, ...]
    derived: tuple[Sym, ...]
    lines: tuple[Line, ...]
    outputs: tuple[Scalar, ...]

    @property
    def width(self) -> int:
        """Return the number of outputs per sample."""
        return len(self.outputs)

    @property
    def operations(self) -> int:
        """Return the arithmetic operations per sample (those on parameters alone excluded)."""
        return len(self.lines)


def trace_kernel(name: str, groups: Sequence[tuple[str, int]], parameters: int,
                 build: Callable[..., Sequence[Scalar]]) -> TracedKernel:
    """
    Trace ``build(*groups, parameters)`` into a :class:`TracedKernel`.

    ``build`` receives one list of input symbols per group and the list of
    ``parameters`` parameter symbols, and returns the outputs (symbols or
    constants).  The operations are split into those on the parameters alone
    and those on the sample inputs (:class:`TracedKernel`).
    """
    trace = Trace()
    inputs = [trace.inputs(prefix, size) for prefix, size in groups]
    parameter_inputs = trace.inputs('p', parameters)
    outputs = tuple(build(*inputs, parameter_inputs))
    per_sample = {a.name for group in inputs for a in group}
    prepare, lines = [], []
    for line in live_lines(trace, outputs):
        if any(isinstance(a, Sym) and a.name in per_sample for a in line[2]):
            per_sample.add(line[0])
            lines.append(line)
        else:
            prepare.append(line)
    derived: dict[str, Sym] = {}
    for value in (*(a for _, _, args in lines for a in args), *outputs):
        if isinstance(value, Sym) and value.name not in per_sample:
            derived.setdefault(value.name, value)
    return TracedKernel(name, tuple(groups), tuple(a for group in inputs for a in group),
                        tuple(parameter_inputs), tuple(prepare), tuple(derived.values()),
                        tuple(lines), outputs)


class PythonKernel:
    """
    A :class:`TracedKernel` run as Python: floats for one sample, numpy for a batch.

    :meth:`prepare` computes the derived values of a parameter set;
    :meth:`values` one sample (``math.sin``); :meth:`rows` a batch, in numpy
    ufuncs writing every result into a row of one preallocated 2-D work
    array, a row being reused as soon as its value is dead: no allocation per
    operation, and a working set that stays in cache.
    """

    def __init__(self, traced: TracedKernel) -> None:
        self.traced = traced
        self.width = traced.width
        self.operations = traced.operations
        self.groups = tuple(size for _, size in traced.groups)
        derived = ', '.join(d.name for d in traced.derived)
        unpack = [f'    {derived}, = derived'] if traced.derived else []
        parameters = ', '.join(p.name for p in traced.parameter_inputs)
        self._prepare = _function(
            [f'def prepare({parameters}):', *straight_line(traced.prepare, '    '),
             f'    return ({derived}{"," if traced.derived else ""})'],
            {'sin': math.sin, 'cos': math.cos, 'sign': float_sign}, traced.name)
        arguments = ', '.join(a.name for a in traced.arguments)
        self._single = _function(
            [f'def single({arguments}, derived):', *unpack,
             *straight_line(traced.lines, '    '),
             f"    return [{', '.join(map(operand, traced.outputs))}]"],
            {'sin': math.sin, 'cos': math.cos, 'sign': float_sign}, traced.name)
        body, self.slots = _batch_body(list(traced.lines), traced.outputs)
        self._batch = _function(
            [f'def batch({arguments}, derived, work):', *unpack,
             *([f"    {', '.join(f'w{k}' for k in range(self.slots))}, = work"]
               if self.slots else []), *body],
            {'tan': np.tan, 'divide': np.divide, **{f: getattr(np, f) for f in _UFUNCS.values()}},
            traced.name)

    def prepare(self, parameters: Sequence[float]) -> tuple[float, ...]:
        """Return the derived values of a parameter set (floats)."""
        return self._prepare(*map(float, parameters))

    def values(self, x: Sequence[float], derived: tuple[float, ...]) -> list[float]:
        """Return one sample's outputs (floats) of its inputs ``x``, the groups concatenated."""
        return self._single(*x, derived)

    def rows(self, columns: Sequence[np.ndarray], derived: tuple[float, ...],
             work: np.ndarray | None = None) -> tuple:
        """
        Return the outputs of a batch: one array per output, or a float for a constant.

        ``columns``: one 1-D array per input (the groups' inputs in order), of
        equal length; never written to.  ``work``: an array of shape
        (:attr:`slots`, length) to reuse across calls; the arrays returned are
        rows of it.
        """
        if work is None:
            work = np.empty((self.slots, len(columns[0])))
        return self._batch(*columns, derived, work)


def _function(lines: list[str], namespace: dict, name: str) -> Callable:
    """Define the function of source ``lines`` in ``namespace``; return it."""
    source = '\n'.join(lines)
    exec(compile(source, f'<traced kernel {name}>', 'exec'), namespace)
    return namespace[lines[0][4:lines[0].index('(')]]


def _batch_body(kept: list, outputs: Sequence[Scalar]) -> tuple[list[str], int]:
    """
    Emit ufunc calls into work rows ``w<k>``; return the lines and the row count.

    Sine and cosine of one argument come together from t = tan(x/2):
    cos x = (1 − t²)/(1 + t²), sin x = 2t/(1 + t²).  numpy's float64 tan and
    the seven cheap ufuncs around it cost about 4.5 ns per element here, its
    sin and cos together about 19 ns; with np.sin and np.cos a PRR batch
    took about 40 % longer, a Panda (7 joints) batch about 30 % (make
    bench-core, bench-urdf).

    The error bound is absolute.  x/2 is exact, and a relative error a of tan
    (a ≤ 2u for a tan within 1 ulp; u = 2⁻⁵³) is damped, |t ∂cos/∂t| ≤ 1 and
    |t ∂sin/∂t| = |sin x cos x| ≤ 1/2; squaring t, the divisions and the sums
    add at most 4.5u: |error| ≤ a + 4.5u ≤ 6.5u for the cosine, a/2 + 4u for
    the sine, whatever the size of x (:data:`SIN_COS_ERROR`; measured: 2u).
    The relative error is unbounded near zeros: at x = fl(π/2) the cosine
    comes out as 1.1e-16 against 6.1e-17.  A torque is a sum of products of
    these with lengths, masses and velocities, so its error is a few u of the
    size of those products, as for any other rounding in the kernel.
    """
    final = {o.name for o in outputs if isinstance(o, Sym)}
    last_use: dict[str, int] = {}
    for index, (_, _, args) in enumerate(kept):
        for arg in args:
            if isinstance(arg, Sym):
                last_use[arg.name] = index
    trig: dict[tuple[str, str], str] = {}  # (op, argument) -> traced name
    for name, op, args in kept:
        if op in ('sin', 'cos'):
            trig[op, operand(args[0])] = name
    row: dict[str, str] = {}  # traced name -> its work row
    free: list[str] = []
    count = 0

    def allocate(name: str | None = None) -> str:
        nonlocal count
        if free:
            target = free.pop()
        else:
            target, count = f'w{count}', count + 1
        if name is not None:
            row[name] = target
        return target

    def row_of(value: Scalar) -> str:
        return row.get(value.name, value.name) if isinstance(value, Sym) else operand(value)

    body = []
    for index, (name, op, args) in enumerate(kept):
        if name in row:  # computed with its trigonometric partner
            continue
        operands = ', '.join(map(row_of, args))
        for arg in args:  # an operand dead after this operation gives its row back
            if (isinstance(arg, Sym) and arg.name in row and arg.name not in final
                    and last_use[arg.name] == index and row[arg.name] not in free):
                free.append(row[arg.name])
        if op not in ('sin', 'cos'):
            body.append(f'    {_UFUNCS[op]}({operands}, {allocate(name)})')
            continue
        half, square = allocate(), allocate()
        body += [f'    multiply({operands}, 0.5, {half})', f'    tan({half}, {half})',
                 f'    multiply({half}, {half}, {square})']
        scale = allocate()
        body += [f'    add({square}, 1.0, {scale})', f'    divide(1.0, {scale}, {scale})']
        key = operand(args[0])
        cos_name, sin_name = trig.get(('cos', key)), trig.get(('sin', key))
        if cos_name is not None:
            target = allocate(cos_name)
            body += [f'    subtract(1.0, {square}, {target})',
                     f'    multiply({target}, {scale}, {target})']
        if sin_name is not None:
            target = allocate(sin_name)
            body += [f'    add({half}, {half}, {target})',
                     f'    multiply({target}, {scale}, {target})']
        free.extend((scale, square, half))
    body.append(f"    return ({', '.join(map(row_of, outputs))},)")
    return body, count
