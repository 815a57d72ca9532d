"""
identify_dynamics: the window equations, the consistent fit, the URDF writer and the tool.

Oracles: exact synthetic data (the package's own inverse dynamics of known
parameters, and independent checks of consistency: the pseudo-inertia's
eigenvalues); Pinocchio reading the written URDF; MuJoCo simulating the
true arm, which the tool only sees through a URDF with CAD-like errors and
realistic sensors (:mod:`identification_data`).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from bag_tools import joint_state, serialize, write_bag
import identification_data as idata
import mujoco_truth as truth
import numpy as np
from prr_dynamics_ros import load_robot, load_urdf
from prr_dynamics_ros.core.effort.external import ExternalTorqueStage
from prr_dynamics_ros.core.identification.consistent import consistent_fit
from prr_dynamics_ros.core.identification.dynamics import fit_dynamics
from prr_dynamics_ros.core.identification.equations import window_equations
from prr_dynamics_ros.core.live import LivePipeline, LiveSample
from prr_dynamics_ros.core.robot.inertial import (
    body_names, chain_parameters, inconsistency, pseudo_inertia)
from prr_dynamics_ros.core.robot.urdf import urdf_chain
from prr_dynamics_ros.core.robot.urdf_writer import with_inertials
from prr_dynamics_ros.tools import identify_dynamics
import pytest
from urdf_oracle import PANDA, PANDA_FINGERS, pinocchio_model, UR5

RATE = 500.0


def _states(model, seconds: float, seed: int, rate: float = 1000.0):
    """Return time and an exact multi-sine q, q̇, q̈ of ``model``'s joints."""
    t = np.arange(int(seconds * rate)) / rate
    return (t, *truth.reference(t, model.dof, seed, speed=0.6))


def _friction(n: int) -> np.ndarray:
    return np.concatenate([np.linspace(0.3, 0.05, n), np.linspace(0.8, 0.3, n),
                           np.linspace(-2.0, 2.0, n)])


def _wrong(model, seed: int = 4):
    """Return ``model`` with every body's parameters scaled by 0.7..1.3 (still consistent)."""
    scale = np.random.default_rng(seed).uniform(0.7, 1.3, (model.dof, 1))
    return model.with_parameters((model.inertial_parameters.reshape(-1, 10) * scale).ravel())


def _nrmse(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean((got - want) ** 2, axis=0)) / want.std(axis=0)


def _positive_definite(parameters: np.ndarray) -> bool:
    """Whether every body's pseudo-inertia is positive definite (the oracle of consistency)."""
    return all(np.linalg.eigvalsh(pseudo_inertia(p)).min() > 0
               for p in parameters.reshape(-1, 10))


# --- the equations and the fit on exact data -------------------------------------------------


def test_window_equations_hold_for_the_true_parameters():
    model = load_urdf(UR5).with_parameters(friction=_friction(6))
    t, q, qd, qdd = _states(model, 4.0, 1)
    tau = model.inverse_dynamics(q, qd, qdd).torque
    x = np.concatenate([model.inertial_parameters, model.friction_parameters])
    equations = window_equations(model, t, q, qd, tau)
    a, b = equations.rows()
    # b is the window mean of τ and a·x the mean of the model's torque with the true q̈:
    # the same integral, both by the trapezoid rule over 1 ms (no q̈ in a)
    assert np.abs(a @ x - b).max() < 2e-3 * np.abs(b).max()
    # irregular stamps (0.7 to 8.8 ms) are integrated as they come
    rng = np.random.default_rng(2)
    irregular = np.cumsum(rng.uniform(0.7e-3, 8.8e-3, 1500))
    q, qd, qdd = truth.reference(irregular, 6, 1, speed=0.6)
    tau = model.inverse_dynamics(q, qd, qdd).torque
    a, b = window_equations(model, irregular, q, qd, tau).rows()
    assert np.sqrt(np.mean((a @ x - b) ** 2)) < 0.02 * np.sqrt(np.mean(b ** 2))
    # a gap leaves its window out; a joint slower than min_speed leaves its equations out
    gapped = np.concatenate([t[:2000], t[2000:] + 1.0])
    _, q, qd, qdd = _states(model, 4.0, 1)
    tau = model.inverse_dynamics(q, qd, qdd).torque
    fewer = window_equations(model, gapped, q, qd, tau)
    assert fewer.usable.any(axis=1).sum() < equations.usable.any(axis=1).sum()
    slow = window_equations(model, t, q, qd, tau, min_speed=10.0)
    assert not slow.usable.any()


def test_consistent_fit_recovers_exact_parameters():
    model = load_urdf(UR5)
    truth_model = _wrong(model, seed=5).with_parameters(friction=_friction(6))
    rng = np.random.default_rng(3)
    q, qd, qdd = (rng.normal(0, 1.5, (400, 6)) for _ in range(3))
    a = np.concatenate([truth_model.regressor(q, qd, qdd),
                        truth_model.friction_regressor(qd)], axis=2).reshape(-1, 78)
    x = np.concatenate([truth_model.inertial_parameters, truth_model.friction_parameters])
    b = a @ x
    weights = np.full(len(b), 1e3 / np.sqrt(np.mean(b ** 2)))     # 0.1 % noise
    solution = consistent_fit(a, b, weights, model.inertial_parameters, 1.0,
                              nonnegative=range(60, 72))
    np.testing.assert_allclose(a @ solution.parameters, b, atol=1e-5 * np.abs(b).max())
    np.testing.assert_allclose(solution.parameters[60:], x[60:], rtol=1e-5, atol=1e-6)
    assert _positive_definite(solution.parameters[:60])


def test_consistent_fit_stays_consistent_where_least_squares_does_not():
    model = load_urdf(UR5)
    bodies = model.inertial_parameters.reshape(6, 10).copy()
    bodies[3, 4:] *= -1.0            # wrist 1 with a negative inertia: no body has that
    assert not _positive_definite(bodies.ravel())
    rng = np.random.default_rng(4)
    q, qd, qdd = (rng.normal(0, 1.5, (300, 6)) for _ in range(3))
    friction = np.concatenate([np.full(6, -0.2), np.full(6, 0.5), np.zeros(6)])
    a = np.concatenate([model.regressor(q, qd, qdd), model.friction_regressor(qd)],
                       axis=2).reshape(-1, 78)
    b = a @ np.concatenate([bodies.ravel(), friction])
    unconstrained = np.linalg.lstsq(a, b, rcond=None)[0]
    assert not _positive_definite(unconstrained[:60])
    solution = consistent_fit(a, b, np.ones(len(b)), model.inertial_parameters, 0.0,
                              nonnegative=range(60, 72))
    assert _positive_definite(solution.parameters[:60])
    assert all(inconsistency(p) is None for p in solution.parameters[:60].reshape(6, 10))
    assert np.all(solution.parameters[60:72] >= 0)        # the negative viscous held at 0


def test_fit_dynamics_on_exact_data_predicts_another_trajectory():
    truth_model = load_urdf(UR5).with_parameters(friction=_friction(6))
    nominal = _wrong(truth_model)
    t, q, qd, qdd = _states(truth_model, 12.0, 1)
    equations = window_equations(nominal, t, q, qd,
                                 truth_model.inverse_dynamics(q, qd, qdd).torque)
    fit = fit_dynamics(nominal, equations)
    identified = nominal.with_parameters(fit.inertial, fit.friction)
    _, q, qd, qdd = _states(truth_model, 4.0, 9)
    want = truth_model.inverse_dynamics(q, qd, qdd).torque
    assert np.all(_nrmse(identified.inverse_dynamics(q, qd, qdd).torque, want) < 0.005)
    assert np.all(_nrmse(nominal.inverse_dynamics(q, qd, qdd).torque, want) > 0.02)
    np.testing.assert_allclose(fit.friction, truth_model.friction_parameters, rtol=0.01,
                               atol=0.01)
    assert _positive_definite(fit.inertial)
    np.testing.assert_allclose(fit.base_values, fit.base.values(truth_model.inertial_parameters),
                               rtol=0.02, atol=2e-3)
    assert fit.identified.sum() > 0.8 * fit.base.rank and fit.condition > 1


def test_the_prior_keeps_what_the_data_cannot_see():
    # The PRR's link 1 only slides: no torque depends on its inertia, which the prior
    # keeps at the nominal value; the base parameters, which the data see, are identified.
    truth_model = load_robot()
    nominal = _wrong(truth_model, seed=8)
    t, q, qd, qdd = _states(truth_model, 10.0, 2)
    equations = window_equations(nominal, t, q, qd,
                                 truth_model.inverse_dynamics(q, qd, qdd).torque)
    fit = fit_dynamics(nominal, equations, prior_weight=1.0)
    names = body_names(nominal.joint_names)
    index = names.index(f'{nominal.joint_names[0]}.Izz')
    assert fit.inertial[index] == pytest.approx(nominal.inertial_parameters[index], rel=0.02)
    assert fit.inertial[index] != pytest.approx(truth_model.inertial_parameters[index],
                                                rel=0.02)
    np.testing.assert_allclose(fit.base_values,
                               fit.base.values(truth_model.inertial_parameters), rtol=0.01,
                               atol=1e-3)


def test_a_joint_that_never_moves_or_too_little_motion_is_refused():
    model = load_urdf(UR5)
    t, q, qd, qdd = _states(model, 6.0, 1)
    q[:, 2], qd[:, 2], qdd[:, 2] = 0.3, 0.0, 0.0
    tau = model.inverse_dynamics(q, qd, qdd).torque
    with pytest.raises(ValueError, match='joint elbow_joint never moves enough'):
        fit_dynamics(model, window_equations(model, t, q, qd, tau))
    t, q, qd, qdd = _states(model, 1.0, 1)
    tau = model.inverse_dynamics(q, qd, qdd).torque
    with pytest.raises(ValueError, match='too little motion'):
        fit_dynamics(model, window_equations(model, t, q, qd, tau))


# --- the URDF writer ----------------------------------------------------------------------


def test_written_urdf_reads_back_as_the_identified_bodies_and_nothing_twice():
    text = Path(PANDA).read_text()
    chain = urdf_chain(text, fixed_joints=PANDA_FINGERS)
    identified = _wrong(load_urdf(PANDA, fixed_joints=PANDA_FINGERS)).inertial_parameters
    written = with_inertials(text, chain.links, identified)
    again = urdf_chain(written, fixed_joints=PANDA_FINGERS)
    np.testing.assert_allclose(chain_parameters(again.chain), identified, atol=1e-14)
    # the hand, its fingers and the flange are merged into link 7 and lose their inertials
    for link in chain.links[-1][1:]:
        body = re.search(rf'<link name="{link}".*?</link>|<link name="{link}"\s*/>', written,
                         re.DOTALL)
        assert body is not None and '<inertial' not in body.group(0)
    # Pinocchio (another URDF parser) reads the same bodies
    pmodel = pinocchio_model(written, (0, 0, -9.81), PANDA_FINGERS)
    dynamic = np.concatenate([pmodel.inertias[i].toDynamicParameters()
                              for i in range(1, pmodel.njoints)])
    np.testing.assert_allclose(dynamic, identified, atol=1e-12)
    # outside the <inertial> elements the document is as it was
    strip = re.compile(r'\s*<inertial>.*?</inertial>', re.DOTALL)
    assert strip.sub('', written) == strip.sub('', text)


def test_writer_keeps_comments_and_adds_missing_inertials():
    text = ('<?xml version="1.0"?>\n<!-- <link name="a"><inertial/></link> -->\n'
            '<robot name="r">\n  <link name="base"/>\n  <link name="a"/>\n'
            '  <link name="b">\n    <!-- <inertial>kept</inertial> -->\n  </link>\n'
            '  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>'
            '<axis xyz="0 0 1"/></joint>\n'
            '  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>'
            '<origin xyz="0.5 0 0"/><axis xyz="0 1 0"/></joint>\n</robot>\n')
    chain = urdf_chain(text)
    values = np.array([[2.0, 0.2, 0.0, 0.0, 0.1, 0.0, 0.12, 0.0, 0.0, 0.13],
                       [1.0, 0.0, 0.1, 0.0, 0.05, 0.0, 0.04, 0.0, 0.0, 0.06]]).ravel()
    written = with_inertials(text, chain.links, values)
    np.testing.assert_allclose(chain_parameters(urdf_chain(written).chain), values,
                               atol=1e-14)
    assert written.startswith('<?xml version="1.0"?>\n<!-- <link name="a"><inertial/></link>')
    assert '<!-- <inertial>kept</inertial> -->' in written


# --- the tool on MuJoCo recordings ----------------------------------------------------------

DAMPING = np.array([0.3, 0.3, 0.25, 0.25, 0.1, 0.1, 0.05])
COULOMB = np.array([0.8, 0.8, 0.6, 0.6, 0.5, 0.4, 0.3])
OFFSETS = np.array([1.5, -3.0, 0.5, 2.0, -1.0, 0.8, -0.4])
THRESHOLDS = [3.0, 3.0, 3.0, 3.0, 1.5, 1.5, 1.0]


@pytest.fixture(scope='module')
def panda_recordings(tmp_path_factory):
    """
    Simulate a Panda's training and validation bags (MuJoCo); write the URDF with CAD errors.

    The training bag has irregular stamps and held samples; the validation
    bag not (the live estimator's own errors at gaps and held samples, which
    no parameter removes, stay out of the live collision check).
    """
    directory = tmp_path_factory.mktemp('identify')
    names = truth.package_model('panda').joint_names
    center = idata.center('panda')
    bags = []
    for label, seconds, seed in (('train', 10.0, 0), ('valid', 4.0, 1)):
        run = truth.simulate('panda', seconds, rate=RATE, substeps=4, seed=seed,
                             continuous=True, damping=DAMPING, coulomb=COULOMB, speed=0.6,
                             center=center, compensate=True)
        stream = idata.recording(run, OFFSETS, seed + 5, irregular=label == 'train',
                                 held=0.03 if label == 'train' else 0.0)
        bags.append(idata.write_recording(directory / label, names, *stream))
    nominal = directory / 'nominal.urdf'
    nominal.write_text(idata.cad_urdf('panda', 3, hand_twice=True))
    return directory, bags[0], bags[1], nominal


def _run(directory: Path, *args) -> int:
    return identify_dynamics.main([*map(str, args), '--fixed-joints', *PANDA_FINGERS])


def _live_flagged(model, bag: Path) -> float:
    """Return the fraction of the samples the live collision detector flags on ``bag``."""
    from bag_tools import read_bag

    stage = ExternalTorqueStage(model, 'total', 'direct', thresholds=THRESHOLDS)
    pipeline = LivePipeline(model, estimator='kalman', external=stage)
    flagged = total = 0
    for _, _, message in read_bag(bag)['/joint_states']:
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        result = pipeline.process(stamp, list(message.name), list(message.position),
                                  list(message.velocity), list(message.effort))
        if result.__class__ is LiveSample:
            total += 1
            flagged += stage.colliding
    return flagged / total


def test_identify_dynamics_on_a_simulated_panda(panda_recordings, capsys):
    directory, train, valid, nominal = panda_recordings
    output = directory / 'identified.yaml'
    report = directory / 'report.json'
    assert _run(directory, train, '--urdf', nominal, '--output', output, '--validate', valid,
                '--json', report, '--plot', directory / 'fit.png') == 0
    printed = capsys.readouterr().out
    assert 'validation' in printed and 'condition number' in printed
    result = json.loads(report.read_text())
    validation = result['errors']['validation']
    identified = np.array(validation['identified']['nrmse'])
    before = np.array(validation['nominal']['nrmse'])
    assert np.all(identified < 0.08), identified
    assert np.all(identified < 0.5 * before), (identified, before)
    assert all(body['consistent'] for body in result['bodies'])
    assert result['repeated_samples_left_out'] > 0    # the held samples of the training
    # the params file loads as the node and --config load it: the identified bodies
    robot = load_robot(output)
    assert all(inconsistency(p) is None for p in robot.inertial_parameters.reshape(7, 10))
    offsets = [j.offset for j in robot.chain.joints]
    np.testing.assert_allclose(offsets, OFFSETS, atol=0.15)
    np.testing.assert_allclose([j.friction for j in robot.chain.joints], COULOMB, atol=0.1)
    assert output.with_suffix('.urdf').is_file() and (directory / 'fit.png').stat().st_size
    # the live collision detector, fed the validation recording, flags nothing with the
    # identified robot where the nominal URDF flags most of the time
    before = load_urdf(nominal, fixed_joints=PANDA_FINGERS)
    assert _live_flagged(before, valid) > 0.3
    assert _live_flagged(robot, valid) == 0.0


def test_identify_dynamics_holdout_and_bad_input(panda_recordings, tmp_path, capsys):
    directory, train, _, nominal = panda_recordings
    output = tmp_path / 'out.yaml'
    assert _run(directory, train, '--urdf', nominal, '--output', output, '--holdout',
                '0.3', '--json', tmp_path / 'r.json') == 0
    result = json.loads((tmp_path / 'r.json').read_text())
    assert {'training', 'validation'} <= set(result['errors'])
    capsys.readouterr()
    empty = tmp_path / 'empty'
    empty.mkdir()
    # bad input: no efforts, a joint that never moves, a bad holdout; nothing written
    names = truth.package_model('panda').joint_names
    still = write_bag(tmp_path / 'no_effort', 'mcap', {'/joint_states': (
        'sensor_msgs/msg/JointState',
        [(k * 2_000_000, serialize(joint_state(k * 2_000_000, names, [0.1 * k] * 7,
                                               [0.0] * 7, [])))
         for k in range(1, 200)])})
    assert _run(directory, still, '--urdf', nominal, '--output', empty / 'x.yaml') == 1
    assert 'usable samples with efforts' in capsys.readouterr().err
    t = np.arange(3000) / RATE
    q, qd, _ = truth.reference(t, 7, 3, speed=0.6)
    q[:, 3], qd[:, 3] = -1.5, 0.0
    locked = write_bag(tmp_path / 'locked', 'mcap', {'/joint_states': (
        'sensor_msgs/msg/JointState',
        [(int(1e9 * s) + 1, serialize(joint_state(int(1e9 * s) + 1, names, a, b,
                                                  np.sin(a) + b)))
         for s, a, b in zip(t, q, qd)])})
    assert _run(directory, locked, '--urdf', nominal, '--output', empty / 'x.yaml') == 1
    assert 'joint panda_joint4 never moves' in capsys.readouterr().err
    assert _run(directory, train, '--urdf', nominal, '--output', empty / 'x.yaml',
                '--holdout', '1.5') == 2
    assert '--holdout must be between 0 and 1' in capsys.readouterr().err
    assert identify_dynamics.main([str(train), '--output', str(empty / 'x.yaml')]) == 2
    assert 'needs a URDF robot' in capsys.readouterr().err
    assert _run(directory, train, '--urdf', nominal, '--output', empty / 'x.yaml',
                '--json', empty / 'missing' / 'r.json') == 1
    assert f"--json '{empty / 'missing' / 'r.json'}': directory" in capsys.readouterr().err
    assert list(empty.iterdir()) == []
