"""
``symbolic``: the closed forms against the numeric RNEA, their structure, outputs and errors.

The oracle for numbers is the numeric core (``load_robot(...).inverse_dynamics``,
the traced RNEA), evaluated at random states; the parameter values come from
the config files read here with yaml, not through the code under test.
"""

import io
import json
import subprocess

from conftest import REPO
import numpy as np
import pytest
import sympy as sp
import yaml

from prr_dynamics_ros.tools import symbolic
from prr_dynamics_ros.params.robot import load_robot

NAMES = {name: sp.Symbol(name) for name in
         'q1 q2 q3 qd1 qd2 qd3 qdd1 qdd2 qdd3 a2 a3 lc2 lc3 m1 m2 m3 I2 I3 g'.split()}
Q = [NAMES[f'q{i}'] for i in (1, 2, 3)]
QD = [NAMES[f'qd{i}'] for i in (1, 2, 3)]
QDD = [NAMES[f'qdd{i}'] for i in (1, 2, 3)]
PARAMETERS = [NAMES[n] for n in 'a2 a3 lc2 lc3 m1 m2 m3 I2 I3 g'.split()]
STATES = 300

OTHER_CONFIG = {'inverse_dynamics': {'ros__parameters': {
    'joint_names': ['slide', 'shoulder', 'elbow'],
    'gravity': [-8.0, 1.5, -3.0],
    'link1': {'length': 0.3, 'com_distance': 0.1, 'mass': 3.0,
              'inertia': [0.2, 0.01, 0.0, 0.3, 0.02, 0.4]},
    'link2': {'length': 0.7, 'com_distance': 0.25, 'mass': 7.0,
              'inertia': [0.5, 0.05, -0.02, 0.6, 0.03, 0.7]},
    'link3': {'length': 1.3, 'com_distance': 0.9, 'mass': 11.0,
              'inertia': [1.1, -0.04, 0.06, 0.9, 0.05, 1.2]},
    'friction': {'viscous': [0.5, 0.2, 0.1], 'coulomb': [1.0, 0.3, 0.0]},
}}}


def run(argv, capsys):
    """Run ``symbolic`` in-process: (exit code, stdout, stderr)."""
    out = io.StringIO()
    try:
        code = symbolic.main(argv, out=out)
    except SystemExit as exit_:
        code = exit_.code
    return code, out.getvalue(), capsys.readouterr().err


def parse(data):
    """Sympify the strings of a JSON value (nested lists) into a numpy object array."""
    return np.vectorize(lambda text: sp.sympify(text, locals=NAMES), otypes=[object])(
        np.array(data, dtype=object))


def evaluate(expressions, symbols, columns):
    """Evaluate an array of expressions at N samples (columns: one array per symbol)."""
    count = len(columns[0])
    flat = []
    for expression in expressions.ravel():
        value = sp.lambdify(symbols, expression, 'numpy')(*columns)
        flat.append(np.broadcast_to(np.asarray(value, dtype=float), (count,)))
    return np.stack(flat, axis=-1).reshape(count, *expressions.shape)


def random_states(seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-np.pi, np.pi, (STATES, 3)), rng.uniform(-3.0, 3.0, (STATES, 3)),
            rng.uniform(-5.0, 5.0, (STATES, 3)))


def columns_of(q, qd, qdd):
    return [*q.T, *qd.T, *qdd.T]


@pytest.fixture(scope='module')
def closed_json():
    out = io.StringIO()
    assert symbolic.main(['--json'], out=out) == 0
    return json.loads(out.getvalue())


def default_values():
    """Read the report's parameters from config/prr.yaml here (g along -x0)."""
    p = yaml.safe_load((REPO / 'config' / 'prr.yaml').read_text())
    p = p['inverse_dynamics']['ros__parameters']
    gravity = p['gravity']
    assert gravity[1] == gravity[2] == 0.0 and gravity[0] < 0.0
    izz = [p[f'link{i}']['inertia'][5] for i in (2, 3)]
    return [p['link2']['length'], p['link3']['length'], p['link2']['com_distance'],
            p['link3']['com_distance'], *(p[f'link{i}']['mass'] for i in (1, 2, 3)), *izz,
            -gravity[0]]


def test_json_has_the_keys_shapes_and_symbols_of_the_issue(closed_json):
    assert set(closed_json) == {'tau', 'B', 'C', 'Cqd', 'G'}
    shapes = {key: parse(value).shape for key, value in closed_json.items()}
    assert shapes == {'tau': (3,), 'B': (3, 3), 'C': (3, 3), 'Cqd': (3,), 'G': (3,)}
    used = set().union(*(e.free_symbols for v in closed_json.values() for e in parse(v).ravel()))
    assert used <= set(NAMES.values())
    assert NAMES['q1'] not in used  # sliding along z0 changes no dynamics
    assert NAMES['a3'] not in used  # nothing lies beyond the COM of link 3
    assert closed_json['G'][2] == 'g*lc3*m3*sin(q2 + q3)'
    assert closed_json['G'][0] == '0'


def test_json_equals_the_numeric_rnea_at_random_states(closed_json):
    q, qd, qdd = random_states(5)
    values = default_values()
    columns = columns_of(q, qd, qdd) + [np.full(STATES, v) for v in values]
    symbols = [*Q, *QD, *QDD, *PARAMETERS]
    got = {key: evaluate(parse(value), symbols, columns) for key, value in closed_json.items()}
    expected = load_robot().inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(got['tau'], expected.torque, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got['B'], expected.mass_matrix, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got['Cqd'], expected.coriolis, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got['G'], expected.gravity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.einsum('nij,nj->ni', got['C'], qd), got['Cqd'],
                               rtol=0, atol=1e-9)
    # The model page's sanity values at the horizontal arm: 981 N·m and 245.25 N·m.
    g_horizontal = evaluate(parse(closed_json['G']), [*Q, *PARAMETERS],
                            [np.zeros(1), np.full(1, np.pi / 2), np.zeros(1)]
                            + [np.full(1, v) for v in values])
    np.testing.assert_allclose(g_horizontal[0], [0.0, 981.0, 245.25], rtol=1e-12)


def test_c_is_the_christoffel_matrix_and_dbdt_minus_2c_is_skew(closed_json):
    mass, coriolis = parse(closed_json['B']), parse(closed_json['C'])
    christoffel = np.empty((3, 3), dtype=object)
    for i in range(3):
        for j in range(3):
            christoffel[i, j] = sum(
                (mass[i, j].diff(Q[k]) + mass[i, k].diff(Q[j]) - mass[j, k].diff(Q[i]))
                * QD[k] for k in range(3)) / 2
    mass_dot = np.vectorize(lambda e: sum(e.diff(qk) * qdk for qk, qdk in zip(Q, QD)),
                            otypes=[object])(mass)
    rng = np.random.default_rng(11)
    q, qd, _ = random_states(12)
    values = [np.full(STATES, v) for v in rng.uniform(0.2, 3.0, len(PARAMETERS))]
    symbols = [*Q, *QD, *PARAMETERS]
    columns = [*q.T, *qd.T, *values]
    b, c, b_dot, gamma = (evaluate(m, symbols, columns)
                          for m in (mass, coriolis, mass_dot, christoffel))
    np.testing.assert_allclose(c, gamma, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b, b.transpose(0, 2, 1), rtol=0, atol=1e-12)
    skew = b_dot - 2 * c
    assert np.abs(skew).max() > 1.0  # not trivially zero
    np.testing.assert_allclose(skew + skew.transpose(0, 2, 1), 0.0, rtol=0, atol=1e-9)


def write_config(tmp_path, tree, name='other.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(tree))
    return path


def test_numeric_equals_the_numeric_rnea_for_another_config(tmp_path, capsys):
    path = write_config(tmp_path, OTHER_CONFIG)
    code, out, err = run(['--numeric', '--json', '--config', str(path)], capsys)
    assert code == 0, err
    forms = {key: parse(value) for key, value in json.loads(out).items()}
    used = set().union(*(e.free_symbols for f in forms.values() for e in f.ravel()))
    assert used <= {*Q, *QD, *QDD}
    q, qd, qdd = random_states(7)
    got = {key: evaluate(f, [*Q, *QD, *QDD], columns_of(q, qd, qdd))
           for key, f in forms.items()}
    expected = load_robot(path).inverse_dynamics(q, qd, qdd)
    assert np.abs(expected.friction).max() > 0.1  # the closed forms leave friction out
    np.testing.assert_allclose(got['tau'], expected.torque - expected.friction,
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(got['B'], expected.mass_matrix, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got['Cqd'], expected.coriolis, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got['G'], expected.gravity, rtol=0, atol=1e-9)
    assert np.abs(expected.gravity[:, 0]).max() > 1.0  # gravity along z0 reaches joint 1


def test_symbolic_rnea_with_full_tensors_equals_the_numeric_rnea(tmp_path):
    """The sympy recursion itself, every tensor entry and gravity component substituted."""
    p = OTHER_CONFIG['inverse_dynamics']['ros__parameters']
    derivation = symbolic.derive()
    values = {'g0x': p['gravity'][0], 'g0y': p['gravity'][1], 'g0z': p['gravity'][2],
              'lc1': p['link1']['com_distance']}
    for i in (1, 2, 3):
        link = p[f'link{i}']
        values[f'm{i}'] = link['mass']
        xx, xy, xz, yy, yz, zz = link['inertia']
        values.update({f'I{i}xx': xx, f'I{i}xy': xy, f'I{i}xz': xz, f'I{i}yy': yy,
                       f'I{i}yz': yz, f'I{i}': zz})
        if i > 1:
            values[f'a{i}'] = link['length']
            values[f'lc{i}'] = link['com_distance']
    substitution = {s: values[s.name] for s in derivation.tau_rnea.free_symbols
                    if s.name in values}
    tau = derivation.tau_rnea.xreplace(substitution)
    assert tau.free_symbols <= {*Q, *QD, *QDD}
    q, qd, qdd = random_states(9)
    got = evaluate(np.array(list(tau), dtype=object), [*Q, *QD, *QDD], columns_of(q, qd, qdd))
    expected = load_robot(write_config(tmp_path, OTHER_CONFIG)).inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(got, expected.torque - expected.friction, rtol=0, atol=1e-9)


def test_the_rnea_versus_lagrange_checks_pass_and_are_printed(capsys):
    checks = symbolic.derive().checks
    assert len(checks) == 3 and all(ok for _, ok in checks)
    code, out, _ = run([], capsys)
    assert code == 0
    printed = [line for line in out.splitlines() if line.startswith('# check:')]
    assert len(printed) == 3 and all(line.endswith(': yes') for line in printed)
    assert 'RNEA' in printed[0] and 'Lagrange' in printed[0]


def test_vanishes_decides_trigonometric_identities():
    q2, q3 = Q[1], Q[2]
    s2, c2 = sp.sin(q2), sp.cos(q2)
    assert symbolic.vanishes(s2**2 + c2**2 - 1)
    assert symbolic.vanishes(sp.sin(q2 + q3) - s2 * sp.cos(q3) - c2 * sp.sin(q3))
    assert symbolic.vanishes(s2**3 + s2 * c2**2 - s2)
    assert not symbolic.vanishes(sp.sin(q2 + q3) - s2 * sp.cos(q3))
    assert not symbolic.vanishes(s2**2 - c2**2)
    assert not symbolic.vanishes(NAMES['m2'] * s2)


def plain_entries(text):
    entries = {}
    for line in text.splitlines():
        if line and not line.startswith('#'):
            name, expression = line.split(' = ', 1)
            entries[name] = sp.sympify(expression, locals={**NAMES, **entries})
    return entries


def json_entries(closed_json):
    entries = {}
    for key, value in closed_json.items():
        forms = parse(value)
        for index in np.ndindex(forms.shape):
            entries[key + ''.join(str(i + 1) for i in index)] = forms[index]
    return entries


def test_plain_text_is_the_json_expressions_line_by_line(closed_json, capsys):
    code, out, _ = run([], capsys)
    assert code == 0
    assert plain_entries(out) == json_entries(closed_json)
    assert 'G3 = g*lc3*m3*sin(q2 + q3)' in out.splitlines()


def test_plain_text_with_common_subexpressions_means_the_same(closed_json, capsys):
    code, out, _ = run(['--cse'], capsys)
    assert code == 0 and '# common subexpressions' in out
    entries = plain_entries(out)
    expected = json_entries(closed_json)
    for name, expression in expected.items():
        assert sp.expand(entries[name] - expression) == 0, name
    assert len(entries) > len(expected)


def test_latex_output_has_every_entry_in_align_blocks(capsys):
    code, out, _ = run(['--latex'], capsys)
    assert code == 0
    body = [line for line in out.splitlines() if not line.startswith('%')]
    assert body.count(r'\begin{align*}') == body.count(r'\end{align*}') == 5
    assert out.count('{') == out.count('}')
    assert out.count(' &= ') == 3 + 9 + 9 + 3 + 3
    assert r'G_{3} &= g l_{c3} m_{3} \sin{\left(q_{2} + q_{3} \right)}' in out
    assert r'\tau_{1} &= ' in out and r'\ddot{q}_{1}' in out


def test_committed_doc_is_the_commands_output(capsys):
    code, out, _ = run(['--markdown'], capsys)
    assert code == 0
    committed = (REPO / 'doc' / 'closed_form.md').read_text(encoding='utf-8')
    assert committed == out, f'doc/closed_form.md is stale: run `{symbolic.REGENERATE}`'


def test_doc_compares_the_report_results_by_computation():
    differences = dict(symbolic.report_differences(symbolic.closed_form()))
    a3, lc3, m3, g = NAMES['a3'], NAMES['lc3'], NAMES['m3'], NAMES['g']
    (_, tau3), = differences['Tau_3']
    assert sp.expand(tau3 - a3 * lc3 * m3 * (QDD[1] + QDD[2])) == 0
    (_, g3), = differences['G3(q)']
    assert g3 == 0
    (_, c3), (_, c3_as_tau) = differences['C3(q, q_dot)']
    assert symbolic.vanishes(c3 - g * lc3 * m3 * sp.sin(Q[1] + Q[2])) and c3_as_tau == 0


def test_output_option_writes_the_whole_file_or_nothing(tmp_path, capsys):
    target = tmp_path / 'closed.md'
    code, out, _ = run(['--markdown', '--output', str(target)], capsys)
    assert code == 0 and out == ''
    assert target.read_text(encoding='utf-8') == run(['--markdown'], capsys)[1]
    missing = tmp_path / 'no' / 'such' / 'dir' / 'closed.md'
    code, _, err = run(['--json', '--output', str(missing)], capsys)
    assert code == 2 and err.startswith('symbolic: error: cannot write')
    assert not missing.parent.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['closed.md']


@pytest.mark.parametrize('change, message', [
    ({'link2': {'mass': -1.0}}, 'link2.mass must be > 0'),
    ({'gravity': [0.0, 9.81]}, 'gravity must be a list of 3 numbers'),
])
def test_a_bad_config_gives_one_clear_message(tmp_path, capsys, change, message):
    tree = json.loads(json.dumps(OTHER_CONFIG))
    for key, value in change.items():
        section = tree['inverse_dynamics']['ros__parameters']
        if isinstance(value, dict):
            section[key].update(value)
        else:
            section[key] = value
    path = write_config(tmp_path, tree)
    for argv in (['--config', str(path)], ['--numeric', '--json', '--config', str(path)]):
        code, out, err = run(argv, capsys)
        assert code == 2 and out == ''
        assert err.startswith('symbolic: error: ') and message in err
        assert len(err.strip().splitlines()) == 1


def test_options_that_do_not_combine_are_refused(capsys):
    for argv in (['--markdown', '--numeric'], ['--json', '--cse'], ['--json', '--latex']):
        code, out, err = run(argv, capsys)
        assert code == 2 and out == '' and 'symbolic: error:' in err


def test_installed_executable_runs_and_rejects_a_missing_config(tmp_path, colcon_install):
    executable = str(colcon_install.executable('symbolic'))
    result = subprocess.run([executable, '--json'], env=colcon_install.env,
                            capture_output=True, text=True, cwd=colcon_install.workspace,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)['G'][2] == 'g*lc3*m3*sin(q2 + q3)'
    assert result.stderr.count(': yes') == 3
    missing = tmp_path / 'missing.yaml'
    result = subprocess.run([executable, '--numeric', '--config', str(missing)],
                            env=colcon_install.env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and result.stdout == ''
    assert result.stderr.startswith(f"symbolic: error: cannot read config '{missing}'")
    assert 'Traceback' not in result.stderr
