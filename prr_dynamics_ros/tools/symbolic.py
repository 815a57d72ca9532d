"""
``symbolic``: closed-form dynamics of the PRR arm, derived with sympy.

The robot is the one :func:`~prr_dynamics_ros.core.robot.prr.prr_chain` builds, in
Siciliano's frames (frame i at the distal end of link i, ``prr.R_1_0``, r_{0,1}^1 = [0, d1, 0],
R_i^{i-1} = Rz(q_i) and r_{i-1,i}^i = [a_i, 0, 0] for i = 2, 3, each centre of
mass lc_i from the link's proximal joint), with the parameters as symbols.
It is derived twice, independently:

* Newton-Euler: Siciliano's recursion (section 7.5), forward (ω, ω̇, p̈, p̈_C
  of each link in its own frame, from p̈_0 = -g_0) and backward (f_i, μ_i and
  τ_i), run on sympy symbols;
* Lagrange: kinetic energy K = Σ ½ m_i |v_Ci|² + ½ ω_iᵀ I_i ω_i and potential
  U = -Σ m_i g_0ᵀ p_Ci give B(q) = ∂²K/∂q̇², C(q, q̇) from the Christoffel
  symbols of B and G(q) = ∂U/∂q.

Both run with full symbolic inertia tensors (about each COM, in the link's
frame) and a general gravity vector g_0 = [g0x, g0y, g0z] in frame 0.  The
checks prove that τ_RNEA ≡ B·q̈ + C·q̇ + G, that dB/dt − 2C is skew-symmetric,
and that only izz of links 2 and 3 (I2, I3) and the in-plane gravity
components enter.  The symbolic output then takes g_0 = [-g, 0, 0] (the
config's direction); ``--numeric`` substitutes the configured values,
gravity vector included.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import functools
import json
import os
from pathlib import Path
import sys
from typing import Any, Callable, Mapping, Sequence, TextIO

import numpy as np
import sympy as sp
from sympy.simplify.fu import TR10i, TR8

from ..core.errors import ConfigError
from ..params.files import default_config_path, read_parameters
from ..core.robot.prr import R_1_0
from ..params.prr import validate_parameters
from ..params.node import node_only_parameters
from ..params.robot import payload, PAYLOAD_PARAMETERS, URDF_PARAMETERS
from .cli import report_stop, Staged, stop_signals

Q = sp.symbols('q1:4')
QD = sp.symbols('qd1:4')
QDD = sp.symbols('qdd1:4')
A2, A3, LC2, LC3, M1, M2, M3, I2, I3, G = sp.symbols('a2 a3 lc2 lc3 m1 m2 m3 I2 I3 g')
#: The parameters of the symbolic output (SI units: m, kg, kg·m², m/s²).
PARAMETERS = (A2, A3, LC2, LC3, M1, M2, M3, I2, I3, G)
#: Joint variables: positions (m, rad), velocities, accelerations.
VARIABLES = (*Q, *QD, *QDD)
#: Gravity in frame 0 during the derivation.
GRAVITY = sp.symbols('g0x g0y g0z')
#: COM distance of link 1: part of the description, absent from every result.
LC1 = sp.Symbol('lc1')
MASSES = (M1, M2, M3)
KEYS = ('tau', 'B', 'C', 'Cqd', 'G')

LATEX_NAMES = {
    **{s: f'q_{{{i}}}' for i, s in enumerate(Q, 1)},
    **{s: fr'\dot{{q}}_{{{i}}}' for i, s in enumerate(QD, 1)},
    **{s: fr'\ddot{{q}}_{{{i}}}' for i, s in enumerate(QDD, 1)},
    A2: 'a_{2}', A3: 'a_{3}', LC2: 'l_{c2}', LC3: 'l_{c3}',
    M1: 'm_{1}', M2: 'm_{2}', M3: 'm_{3}', I2: 'I_{2}', I3: 'I_{3}', G: 'g',
}


def _inertia(link: int, izz: sp.Symbol) -> sp.Matrix:
    """Full symmetric inertia tensor of a link, izz named ``izz``."""
    xx, xy, xz, yy, yz = sp.symbols(f'I{link}xx I{link}xy I{link}xz I{link}yy I{link}yz')
    return sp.Matrix([[xx, xy, xz], [xy, yy, yz], [xz, yz, izz]])


def _rz(angle: sp.Expr) -> sp.Matrix:
    c, s = sp.cos(angle), sp.sin(angle)
    return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass(frozen=True)
class Frame:
    """
    One link in Siciliano's frames, symbolic.

    ``rotation`` is R_i^{i-1}(q_i), ``offset`` r_{i-1,i}^i (from O_{i-1} to
    O_i, in frame i), ``com`` r_{i,Ci}^i (from O_i to the COM, in frame i) and
    ``inertia`` the tensor about the COM in frame i.  The joint axis is z_{i-1}.
    """

    prismatic: bool
    rotation: sp.Matrix
    offset: sp.Matrix
    com: sp.Matrix
    mass: sp.Expr
    inertia: sp.Matrix


def prr_frames() -> tuple[Frame, Frame, Frame]:
    """Return the PRR arm of :func:`.prr.prr_chain` with symbolic parameters."""
    r_1_0 = sp.Matrix(np.rint(R_1_0).astype(int).tolist())
    if not np.array_equal(np.array(r_1_0, dtype=float), R_1_0):
        raise ValueError('model.R_1_0 must be a signed permutation matrix')
    return (
        Frame(True, r_1_0, sp.Matrix([0, Q[0], 0]), sp.Matrix([0, -LC1, 0]), M1,
              _inertia(1, sp.Symbol('I1'))),
        Frame(False, _rz(Q[1]), sp.Matrix([A2, 0, 0]), sp.Matrix([LC2 - A2, 0, 0]), M2,
              _inertia(2, I2)),
        Frame(False, _rz(Q[2]), sp.Matrix([A3, 0, 0]), sp.Matrix([LC3 - A3, 0, 0]), M3,
              _inertia(3, I3)),
    )


def rnea(frames: Sequence[Frame], q: Sequence[sp.Expr], qd: Sequence[sp.Expr],
         qdd: Sequence[sp.Expr], gravity: Sequence[sp.Expr]) -> sp.Matrix:
    """
    Joint forces/torques τ from Siciliano's Newton-Euler recursion, symbolically.

    ``gravity`` is g_0 in frame 0.  Forward: ω_i, ω̇_i, p̈_i and p̈_Ci in frame
    i from ω_0 = ω̇_0 = 0, p̈_0 = -g_0.  Backward: f_i = R_{i+1}^i f_{i+1} +
    m_i p̈_Ci; μ_i = -f_i × (r_{i-1,i} + r_{i,Ci}) + R_{i+1}^i μ_{i+1} +
    (R_{i+1}^i f_{i+1}) × r_{i,Ci} + I_i ω̇_i + ω_i × (I_i ω_i); τ_i is
    f_iᵀ R_i^{i-1 T} z_0 (prismatic) or μ_iᵀ R_i^{i-1 T} z_0 (revolute).
    """
    z0 = sp.Matrix([0, 0, 1])
    omega, omega_dot = sp.zeros(3, 1), sp.zeros(3, 1)
    accel = -sp.Matrix(gravity)
    states = []
    for frame, qi, qdi, qddi in zip(frames, q, qd, qdd):
        back, r = frame.rotation.T, frame.offset
        if frame.prismatic:
            omega_new, omega_dot_new = back * omega, back * omega_dot
            accel = (back * (accel + qddi * z0) + 2 * qdi * omega_new.cross(back * z0)
                     + omega_dot_new.cross(r) + omega_new.cross(omega_new.cross(r)))
        else:
            omega_new = back * (omega + qdi * z0)
            omega_dot_new = back * (omega_dot + qddi * z0 + qdi * omega.cross(z0))
            accel = back * accel + omega_dot_new.cross(r) + omega_new.cross(omega_new.cross(r))
        omega, omega_dot = omega_new, omega_dot_new
        accel_com = accel + omega_dot.cross(frame.com) + omega.cross(omega.cross(frame.com))
        states.append((omega, omega_dot, accel_com))

    tau = [sp.S.Zero] * len(frames)
    force, moment, child = sp.zeros(3, 1), sp.zeros(3, 1), sp.eye(3)
    for i in reversed(range(len(frames))):
        frame = frames[i]
        omega, omega_dot, accel_com = states[i]
        child_force = child * force
        force = child_force + frame.mass * accel_com
        moment = (-force.cross(frame.offset + frame.com) + child * moment
                  + child_force.cross(frame.com) + frame.inertia * omega_dot
                  + omega.cross(frame.inertia * omega))
        axis = frame.rotation.T * z0
        tau[i] = sp.expand((force if frame.prismatic else moment).dot(axis))
        child = frame.rotation
    return sp.Matrix(tau)


def _trig(expression: sp.Expr) -> sp.Expr:
    """Products of sines and cosines to sums, then sums back to sines and cosines of sums."""
    return sp.expand(TR10i(sp.expand(TR8(sp.expand(expression)))))


def lagrange(frames: Sequence[Frame], q: Sequence[sp.Symbol], qd: Sequence[sp.Symbol],
             gravity: Sequence[sp.Expr]) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """
    B(q), C(q, q̇) and G(q) from the kinetic and potential energy.

    B = ∂²K/∂q̇²; C_ij = Σ_k ½ (∂B_ij/∂q_k + ∂B_ik/∂q_j − ∂B_jk/∂q_i) q̇_k
    (Christoffel symbols of the first kind); G = ∂U/∂q with U = -Σ m_i g_0ᵀ p_Ci.
    """
    n = len(frames)
    qd_vector, g0 = sp.Matrix(qd), sp.Matrix(gravity)
    rotation, origin = sp.eye(3), sp.zeros(3, 1)
    kinetic, potential = sp.S.Zero, sp.S.Zero
    for frame in frames:
        origin = origin + rotation * frame.rotation * frame.offset
        rotation = (rotation * frame.rotation).applyfunc(_trig)
        com = (origin + rotation * frame.com).applyfunc(_trig)
        velocity = com.jacobian(q) * qd_vector
        rotation_dot = sum((rotation.diff(qk) * qdk for qk, qdk in zip(q, qd)), sp.zeros(3, 3))
        spin = (rotation.T * rotation_dot).applyfunc(_trig)
        omega = sp.Matrix([spin[2, 1], spin[0, 2], spin[1, 0]])
        kinetic += (frame.mass * _trig(velocity.dot(velocity))
                    + sp.expand((omega.T * frame.inertia * omega)[0])) / 2
        potential -= frame.mass * g0.dot(com)
    mass = sp.hessian(sp.expand(kinetic), qd).applyfunc(sp.expand)
    gravity_term = sp.Matrix([sp.expand(potential.diff(qi)) for qi in q])
    coriolis = sp.zeros(n, n)
    for i in range(n):
        for j in range(n):
            coriolis[i, j] = sp.expand(sum(
                (mass[i, j].diff(q[k]) + mass[i, k].diff(q[j]) - mass[j, k].diff(q[i]))
                * qd[k] for k in range(n)) / 2)
    return mass, coriolis, gravity_term


def vanishes(expression: sp.Expr, angles: Sequence[sp.Symbol] = Q) -> bool:
    """
    Tell whether ``expression`` is identically zero, trigonometry included.

    Sines and cosines of sums are expanded, sin(q) and cos(q) become the
    variables s, c, and the polynomial is reduced modulo s² + c² − 1 per
    angle: the remainder (a normal form) is zero exactly for an identity.
    """
    expanded = sp.expand(sp.expand_trig(sp.expand(expression)))
    pairs = [(sp.Dummy('s'), sp.Dummy('c')) for _ in angles]
    replaced = expanded.xreplace({f(a): v for a, (s, c) in zip(angles, pairs)
                                  for f, v in ((sp.sin, s), (sp.cos, c))})
    if replaced.has(sp.sin, sp.cos):
        return False
    for s, c in pairs:
        replaced = sp.rem(sp.expand(replaced), s**2 + c**2 - 1, s)
    return sp.expand(replaced) == 0


def _matrix_vanishes(matrix: sp.Matrix) -> bool:
    return all(vanishes(entry) for entry in matrix)


@dataclass(frozen=True)
class Derivation:
    """Both derivations, in the general symbols, and the checks between them."""

    tau_rnea: sp.Matrix
    mass: sp.Matrix
    coriolis: sp.Matrix
    gravity: sp.Matrix
    checks: tuple[tuple[str, bool], ...]


@functools.lru_cache(maxsize=None)
def derive() -> Derivation:
    """Derive the PRR arm both ways (once per process) and check them against each other."""
    frames = prr_frames()
    tau_rnea = rnea(frames, Q, QD, QDD, GRAVITY)
    mass, coriolis, gravity = lagrange(frames, Q, QD, GRAVITY)
    qd, qdd = sp.Matrix(QD), sp.Matrix(QDD)
    tau_lagrange = mass * qdd + coriolis * qd + gravity
    mass_dot = sum((mass.diff(qk) * qdk for qk, qdk in zip(Q, QD)), sp.zeros(3, 3))
    skew = mass_dot - 2 * coriolis
    allowed = {*Q[1:], *QD, *QDD, *PARAMETERS, GRAVITY[0], GRAVITY[2]}
    used = set().union(*(m.free_symbols for m in (tau_rnea, mass, coriolis, gravity)))
    checks = (
        ('RNEA (Siciliano\'s forward and backward recursion) and Lagrange (energies, '
         'Christoffel symbols) give the same tau identically',
         _matrix_vanishes(tau_rnea - tau_lagrange)),
        ('B(q) is symmetric and dB/dt - 2C is skew-symmetric identically',
         _matrix_vanishes(mass - mass.T) and _matrix_vanishes(skew + skew.T)),
        ('derived with full inertia tensors and gravity g0 = [g0x, g0y, g0z] in frame 0: '
         'only izz of links 2 and 3 (I2, I3) and g0x, g0z enter; q1, lc1, link 1\'s '
         'inertia, the other tensor entries and g0y do not',
         used <= allowed),
    )
    return Derivation(tau_rnea, mass, coriolis, gravity, checks)


def _shortest(*candidates: sp.Expr) -> sp.Expr:
    return min(candidates, key=lambda e: (sp.count_ops(e), len(str(e))))


def _grouped(expression: sp.Expr, generators: Sequence[sp.Expr],
             inner: Callable[[sp.Expr], sp.Expr]) -> sp.Expr:
    groups = sp.collect(expression, list(generators), evaluate=False)
    return sp.Add(*(key * inner(value) for key, value in groups.items()))


def _factor_coefficient(expression: sp.Expr) -> sp.Expr:
    return _shortest(sp.factor(expression), _grouped(expression, QDD, sp.factor))


def tidy(expression: sp.Expr) -> sp.Expr:
    """
    Return a short form of an expression in the joint variables and parameters.

    The shortest (fewest operations) of: expanded; grouped per mass; grouped
    per sine and cosine with factored coefficients.
    """
    expanded = sp.expand(expression)
    if expanded == 0:
        return sp.S.Zero
    trigonometric = sorted(expanded.atoms(sp.sin, sp.cos), key=sp.default_sort_key)
    return _shortest(expanded, _grouped(expanded, MASSES, sp.factor_terms),
                     _grouped(expanded, trigonometric, _factor_coefficient))


@dataclass(frozen=True)
class ClosedForm:
    """τ, B(q), C(q, q̇), C(q, q̇)·q̇ and G(q), simplified (3-vectors and 3×3 matrices)."""

    tau: sp.Matrix
    B: sp.Matrix
    C: sp.Matrix
    Cqd: sp.Matrix
    G: sp.Matrix

    def entries(self) -> list[tuple[str, str, str, sp.Expr]]:
        """(key, plain name, LaTeX name, expression) of every entry, in output order."""
        names = {'tau': ('tau', r'\tau'), 'B': ('B', 'B'), 'C': ('C', 'C'),
                 'Cqd': ('Cqd', r'(C\dot{q})'), 'G': ('G', 'G')}
        rows = []
        for key in KEYS:
            value = getattr(self, key)
            plain, latex = names[key]
            for i in range(value.rows):
                for j in range(value.cols):
                    index = f'{i + 1}{j + 1}' if value.cols > 1 else f'{i + 1}'
                    rows.append((key, plain + index, f'{latex}_{{{index}}}', value[i, j]))
        return rows


@functools.lru_cache(maxsize=None)
def closed_form(values: tuple[tuple[str, float], ...] | None = None) -> ClosedForm:
    """
    Return the closed forms, symbolic or with parameter values substituted.

    ``values``: None for the symbols of :data:`PARAMETERS` with g_0 = [-g, 0, 0];
    else (name, value) pairs for every name of :func:`numeric_values`.
    """
    derivation = derive()
    if values is None:
        substitution = {GRAVITY[0]: -G, GRAVITY[1]: 0, GRAVITY[2]: 0}
        simplify: Callable[[sp.Expr], sp.Expr] = tidy
    else:
        names = {str(s): s for s in (*PARAMETERS, *GRAVITY)}
        substitution = {names[name]: sp.Rational(repr(float(value))) for name, value in values}

        def simplify(expression: sp.Expr) -> sp.Expr:
            return sp.expand(expression).evalf()
    mass = derivation.mass.xreplace(substitution)
    coriolis = derivation.coriolis.xreplace(substitution)
    gravity = derivation.gravity.xreplace(substitution)
    coriolis_qd = coriolis * sp.Matrix(QD)
    tau = mass * sp.Matrix(QDD) + coriolis_qd + gravity
    terms = (tau, mass, coriolis, coriolis_qd, gravity)
    return ClosedForm(*(term.applyfunc(simplify) for term in terms))


def numeric_values(parameters: Mapping[str, Any]) -> tuple[tuple[str, float], ...]:
    """
    Map validated robot parameters to the symbols of the derivation.

    I2, I3 are izz of links 2 and 3; the other tensor entries do not enter
    (checked by :func:`derive`).  The gravity vector is taken as configured.
    """
    p = parameters
    values = {
        'a2': p['link2.length'], 'a3': p['link3.length'],
        'lc2': p['link2.com_distance'], 'lc3': p['link3.com_distance'],
        'm1': p['link1.mass'], 'm2': p['link2.mass'], 'm3': p['link3.mass'],
        'I2': p['link2.inertia'][2, 2], 'I3': p['link3.inertia'][2, 2],
        **{str(s): v for s, v in zip(GRAVITY, p['gravity'])},
    }
    return tuple((name, float(value)) for name, value in values.items())


def _text(expression: sp.Expr) -> str:
    return sp.sstr(expression, full_prec=False)


def _latex(expression: sp.Expr) -> str:
    return sp.latex(expression, symbol_names=LATEX_NAMES)


def header(parameters: Mapping[str, Any], numeric: bool, source: str) -> list[str]:
    """Describe what the output is: model, parameters, gravity and the checks."""
    lines = ['Closed-form dynamics of the PRR arm: tau = B(q)*qdd + C(q, qd)*qd + G(q)',
             'joints: q1 = d1 [m] along z0, q2 = theta2, q3 = theta3 [rad]; '
             'qd, qdd: their first and second time derivatives']
    gravity = [float(v) for v in parameters['gravity']]
    if numeric:
        values = ', '.join(f'{name} = {value:g}' for name, value in numeric_values(parameters))
        lines.append(f'parameters from {source}: {values} (gravity g0 = [g0x, g0y, g0z] in '
                     'frame 0)')
        if any(np.any(parameters[f'friction.{kind}']) for kind in ('viscous', 'coulomb')):
            lines.append('note: the configured joint friction is not part of these forms '
                         '(their tau is the torque without friction)')
    else:
        lines.append('parameters: a2, a3, lc2, lc3 [m], m1, m2, m3 [kg], I2, I3 (izz of links 2 '
                     'and 3, about the COM) [kg m^2], g [m/s^2]; gravity g0 = [-g, 0, 0] in '
                     'frame 0')
        if gravity[0] >= 0.0 or gravity[2] != 0.0:
            lines.append(f'note: the configured gravity {gravity} is not along -x0; these '
                         'symbolic forms take g0 = [-g, 0, 0]; --numeric uses the configured '
                         'vector')
    lines += [f'check: {name}: {"yes" if ok else "NO"}' for name, ok in derive().checks]
    return lines


def render_text(form: ClosedForm, lines: Sequence[str], cse: bool = False) -> str:
    """Plain text: ``# `` comment lines, then ``name = expression`` in sympy syntax."""
    out = [f'# {line}' for line in lines]
    entries = form.entries()
    expressions = [entry[3] for entry in entries]
    if cse:
        shared, expressions = sp.cse(expressions, symbols=sp.numbered_symbols('x'))
        out.append('# common subexpressions')
        out += [f'{name} = {_text(value)}' for name, value in shared]
    key = None
    for (entry_key, name, _, _), expression in zip(entries, expressions):
        if entry_key != key:
            out.append(f'# {entry_key}')
            key = entry_key
        out.append(f'{name} = {_text(expression)}')
    return '\n'.join(out) + '\n'


def _latex_blocks(form: ClosedForm) -> list[list[str]]:
    blocks: dict[str, list[str]] = {}
    for key, _, name, expression in form.entries():
        blocks.setdefault(key, []).append(f'{name} &= {_latex(expression)}')
    return [rows for rows in blocks.values()]


def render_latex(form: ClosedForm, lines: Sequence[str]) -> str:
    """Render as LaTeX (amsmath): ``%`` comment lines, one ``align*`` block per quantity."""
    out = [f'% {line}' for line in lines]
    for rows in _latex_blocks(form):
        out += [r'\begin{align*}', ' \\\\\n'.join(rows), r'\end{align*}']
    return '\n'.join(out) + '\n'


def render_json(form: ClosedForm) -> str:
    """JSON object: tau, Cqd, G as lists of 3 strings, B and C as 3×3 nested lists."""
    def strings(matrix: sp.Matrix) -> list:
        if matrix.cols == 1:
            return [_text(e) for e in matrix]
        return [[_text(e) for e in matrix.row(i)] for i in range(matrix.rows)]
    return json.dumps({key: strings(getattr(form, key)) for key in KEYS}, indent=2) + '\n'


REGENERATE = 'symbolic --markdown --output doc/closed_form.md'

#: The report's printed results (section 5) that can be read back, with the
#: OCR repairs: "Ic3" and "1c3" are lc3, "13" is I3; d_2dot is d̈1 = qdd1,
#: qN_dot and qN_2dot are q̇N and q̈N.  "B3(q)*q_dot" is B3·q̈; its second line
#: is printed after the "B2(q)*q_dot =" heading.
REPORT = {
    'Tau_3': 'I3*(q2_2dot + q3_2dot) + lc3*m3*(a3*(q2_2dot + q3_2dot) + cos(q3)*(a2*q2_2dot'
             ' + d_2dot*cos(q2) + g*sin(q2)) + lc3*(q2_2dot + q3_2dot) + sin(q3)*(a2*q2_dot^2'
             ' + g*cos(q2) - d_2dot*sin(q2)))',
    'G3(q)': 'lc3*m3*(g*cos(q2)*sin(q3) + g*cos(q3)*sin(q2))',
    'C3(q, q_dot)': 'lc3*m3*(sin(q3)*(a2*q2_dot^2 + g*cos(q2)) + g*cos(q3)*sin(q2))',
    'B3(q)*q_dot': 'I3*(q2_2dot + q3_2dot) + lc3*m3*(a3*(q2_2dot + q3_2dot) + lc3*(q2_2dot'
                   ' + q3_2dot) + cos(q3)*(a2*q2_2dot + g*sin(q2)) + g*cos(q2)*sin(q3))',
    'b1': '2*I3 + lc3*m3*(2*a3 + 2*lc3 - sin(q3)*(sin(q2) - g*cos(q2)) + cos(q3)*(a2 + cos(q2)'
          ' + g*sin(q2)))',
}


def report_expression(text: str) -> sp.Expr:
    """Parse one of the report's printed results into this module's symbols."""
    for old, new in (('d_2dot', 'qdd1'), ('_2dot', 'dd'), ('_dot', 'd'), ('^', '**')):
        text = text.replace(old, new)
    for i in (1, 2, 3):
        text = text.replace(f'q{i}dd', f'qdd{i}').replace(f'q{i}d', f'qd{i}')
    names = {str(s): s for s in (*VARIABLES, *PARAMETERS)}
    return sp.sympify(text, locals=names)


def report_differences(form: ClosedForm) -> list[tuple[str, list[tuple[str, sp.Expr]]]]:
    """
    Compare the readable printed results of the report with ours.

    Returns, per entry of :data:`REPORT`, its name and (what it is compared
    with, report − that) pairs, each difference simplified.
    """
    qdd = sp.Matrix(QDD)
    report = {name: report_expression(text) for name, text in REPORT.items()}
    tau3 = report['Tau_3']
    no_qd = {s: 0 for s in QD}
    comparisons = {
        'Tau_3': [('tau3', form.tau[2])],
        'G3(q)': [('G3', form.G[2])],
        'C3(q, q_dot)': [('Cqd3', form.Cqd[2]),
                         ("the report's Tau_3 at qdd = 0", tau3.xreplace({s: 0 for s in QDD}))],
        'B3(q)*q_dot': [('(B*qdd)3', (form.B * qdd)[2]),
                        ("the report's Tau_3 at qd = 0, qdd1 = 0",
                         tau3.xreplace({**no_qd, QDD[0]: 0}))],
        'b1': [("the report's Tau_3 at qd = 0, qdd = (1, 1, 1)",
                tau3.xreplace({**no_qd, **{s: 1 for s in QDD}}))],
    }
    return [(name, [(label, tidy(_trig(report[name] - value))) for label, value in pairs])
            for name, pairs in comparisons.items()]


MARKDOWN_NOTES = '''\
Why they differ:

- **Centre of mass of link 3.** The report writes r_{3,C3}^3 = [lc3, 0, 0]ᵀ
  from frame 3, which sits at the distal end of link 3: in the accelerations
  its COM lies a3 + lc3 from joint 3, in the moment arm lc3.  Here the COM is
  lc3 from joint 3, r_{3,C3}^3 = [lc3 − a3, 0, 0]ᵀ, and a3 enters nothing:
  hence the extra a3·lc3·m3·(q̈2 + q̈3) in its Tau_3 and B3·q̈.  Link 2 has the
  same mistake: its p̈_C2 uses (lc2 + a2)·θ̇2², where the COM is lc2 from
  joint 2 (r_{2,C2}^2 = [lc2 − a2, 0, 0]ᵀ).
- **Gravity inside C and B·q̈.** The report's "C" is its τ with q̈ = 0 and
  its "B·q̈" its τ with q̇ = 0 and d̈1 = 0, gravity left in (computed above):
  each contains G (the g·lc3·m3·sin(q2 + q3) above), and B3·q̈ misses the
  d̈1 term.  Its b1, printed with the mass-matrix results, is its Tau_3 at
  q̇ = 0, q̈ = (1, 1, 1): a row sum of B plus G, not an entry of B; b2 holds
  g as well.  Here C·q̇ and B·q̈ hold no gravity, B = ∂²K/∂q̇² and C comes
  from the Christoffel symbols of B.
- **τ1 and the joint-2 terms.** The printed Tau_1, Tau_2, G2, C1, C2 and the
  B1·q̈, B2·q̈ block are OCR-damaged beyond reading back, but what can be
  read is wrong: Tau_1, a force along the prismatic axis, starts with
  I2·q̈2 (printed "12*q2_2dot"), a moment term; Tau_1, G2, C1 and the
  B·q̈ and b blocks contain d1 and lc1, and G2 contains g·m1.  Sliding the
  arm along z0 changes none of its dynamics (the checks above prove that q1
  and lc1 enter no result), and joint 2 carries only links 2 and 3.  The
  report's backward recursion mixes frames (its μ2 uses vectors of frame 1)
  and takes τ1 from a moment, where Siciliano's τ1 = f_1ᵀ R_1^{0 T} z0 for a
  prismatic joint.
- **Gravity direction.** The report writes p̈0 − g0 = [0, g, 0]ᵀ, but its
  own p̈_1^1 = [−g, d̈1, 0]ᵀ and its G3 need gravity in the plane of the arm:
  g0 = [−g, 0, 0]ᵀ in frame 0, as here (its G3 agrees with ours).
'''


def render_markdown(form: ClosedForm, lines: Sequence[str]) -> str:
    """Render the page ``doc/closed_form.md``: closed forms and the report comparison."""
    out = [
        '# Closed-form dynamics of the PRR arm', '',
        f'<!-- Generated by `{REGENERATE}`: edit prr_dynamics_ros/tools/symbolic.py, '
        'not this file. -->', '',
        'Everything below is printed by the `symbolic` command from the same robot '
        'description the numeric code uses; regenerate it with', '',
        f'    ros2 run prr_dynamics_ros {REGENERATE}', '',
        '(or `python -m prr_dynamics_ros.tools.symbolic --markdown --output doc/closed_form.md` '
        'in the source tree). A test fails when this file differs from the command\'s '
        'output. Frames, parameters and gravity: [model.md](model.md).', '',
        '## Derivation', '',
        'Siciliano\'s recursive Newton-Euler algorithm runs forward and backward on sympy '
        'symbols; independently, B(q) = ∂²K/∂q̇² from the kinetic energy, C(q, q̇) from '
        'the Christoffel symbols of B, and G(q) = ∂U/∂q from the potential energy. '
        'Both use full symbolic inertia tensors and a general gravity vector; the '
        'results below then take g0 = [−g, 0, 0] in frame 0.', '',
        *(f'- {line}' for line in lines[1:]), '',
        'a3 enters no result: nothing lies beyond the COM of link 3. '
        '`symbolic --numeric` substitutes the configured values (gravity vector '
        'included); `--json` gives the same expressions as sympy strings.', '',
    ]
    titles = {'tau': 'Joint forces and torques τ', 'B': 'Mass matrix B(q)',
              'C': 'Coriolis matrix C(q, q̇) (Christoffel symbols of B)',
              'Cqd': 'Centrifugal and Coriolis term C(q, q̇)·q̇', 'G': 'Gravity term G(q)'}
    plain: dict[str, list[str]] = {}
    for key, name, _, expression in form.entries():
        plain.setdefault(key, []).append(f'{name} = {_text(expression)}')
    for key, rows in zip(KEYS, _latex_blocks(form)):
        out += [f'## {titles[key]}', '', '$$', r'\begin{aligned}', ' \\\\\n'.join(rows),
                r'\end{aligned}', '$$', '', '```text', *plain[key], '```', '']
    out += ['## Differences from the report\'s printed results', '',
            'The report (section 5) prints its results from a symbolic tool; the ones that '
            'can be read back are parsed here and compared (report − ours, computed). '
            'They are transcribed with the OCR repairs Ic3, 1c3 → lc3 and 13 → I3; d_2dot is '
            'd̈1, qN_dot and qN_2dot are q̇N and q̈N; B3(q)*q_dot means B3·q̈ (its second line '
            'is printed after the B2 heading).', '']
    for name, pairs in report_differences(form):
        out.append(f'- report {name} = `{REPORT[name]}`')
        out += [f'  - report {name} − {label} = `{_text(difference)}`'
                for label, difference in pairs]
    out += ['', MARKDOWN_NOTES]
    return '\n'.join(out)


def render(form: ClosedForm, lines: Sequence[str], kind: str, cse: bool = False) -> str:
    """Return the closed forms as ``kind``: ``json``, ``latex``, ``markdown`` or ``text``."""
    if kind == 'json':
        return render_json(form)
    if kind == 'latex':
        return render_latex(form, lines)
    if kind == 'markdown':
        return render_markdown(form, lines)
    return render_text(form, lines, cse=cse)


def main(argv: Sequence[str] | None = None, out: TextIO | None = None) -> int:
    """Print the closed forms; exit 2 with a message on a bad config or option."""
    out = sys.stdout if out is None else out
    parser = argparse.ArgumentParser(
        prog='symbolic',
        description='Closed-form inverse dynamics of the PRR arm (tau, B, C, C*qd, G), '
                    'derived with sympy by Newton-Euler and by Lagrange, checked against '
                    'each other.')
    formats = parser.add_mutually_exclusive_group()
    for option, help_text in (('--latex', 'LaTeX (amsmath align*) instead of plain text'),
                              ('--json', 'JSON object {tau, B, C, Cqd, G} of sympy strings'),
                              ('--markdown', 'the page doc/closed_form.md')):
        formats.add_argument(option, dest='format', action='store_const',
                             const=option[2:], help=help_text)
    parser.set_defaults(format='text')
    parser.add_argument('--numeric', action='store_true',
                        help='substitute the configured parameter values and gravity vector')
    parser.add_argument('--config', metavar='FILE',
                        help='ROS 2 params file (default: the installed config/prr.yaml)')
    parser.add_argument('--cse', action='store_true',
                        help='plain text with common subexpressions x0, x1, ... pulled out')
    parser.add_argument('--output', metavar='FILE',
                        help='write to FILE (replaced whole, never half-written)')
    args = parser.parse_args(argv)
    if args.cse and args.format != 'text':
        parser.error('--cse applies to the plain-text output only')
    if args.numeric and args.format == 'markdown':
        parser.error('--markdown documents the symbolic forms; it does not take --numeric')
    try:
        source = args.config if args.config else default_config_path()
        values = read_parameters(source)
        if payload(values).mass:
            raise ConfigError('payload.mass: the closed forms are of the PRR without a payload '
                              '(set payload.mass to 0)')
        parameters = validate_parameters(values, ignored={
            *node_only_parameters(), *URDF_PARAMETERS, *PAYLOAD_PARAMETERS})
    except ConfigError as error:
        parser.exit(2, f'symbolic: error: {error}\n')
    staged = Staged()
    with stop_signals():
        try:
            failed = [name for name, ok in derive().checks if not ok]
            if failed:
                parser.exit(1, f'symbolic: error: derivation check failed: {failed[0]}\n')
            form = closed_form(numeric_values(parameters) if args.numeric else None)
            lines = header(parameters, args.numeric, os.fspath(source))
            text = render(form, lines, args.format, args.cse)
            if args.output:
                try:
                    staged.file(Path(args.output)).write_text(text, encoding='utf-8')
                    staged.commit()
                except OSError as error:
                    parser.exit(2, f'symbolic: error: cannot write {args.output!r}: '
                                   f'{error.strerror}\n')
            else:
                out.write(text)
        except KeyboardInterrupt as interrupt:
            return report_stop('symbolic', interrupt,
                               staged.outcome() if args.output else '')
        finally:
            staged.discard()
    if args.format == 'json':
        for line in lines:
            if line.startswith(('note:', 'check:')):
                print(line, file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
