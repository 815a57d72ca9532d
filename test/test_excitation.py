"""Excitation trajectories: rest, periodicity, limits between samples, the criterion, the tool."""

import csv
import math

import numpy as np
import pytest

from bag_tools import REPO, run_tool
from prr_dynamics_ros import load_urdf
from prr_dynamics_ros.core.errors import ConfigError, ExcitationError
from prr_dynamics_ros.core.identification.excitation import (Bounds, check_samples,
                                                             ExcitationProblem, optimise)
from prr_dynamics_ros.io.trajectory_csv import read_trajectory_csv
from urdf_oracle import PANDA, PANDA_FINGERS

PRR_URDF = REPO / 'urdf' / 'prr.urdf'
PRR = ('--urdf', PRR_URDF, '--gravity', '-9.81', '0', '0')
#: A short search for the tool's tests.
QUICK = ('--starts', '1', '--iterations', '10')


def prr():
    return load_urdf(PRR_URDF, gravity=(-9.81, 0.0, 0.0))


def urdf_bounds(model, acceleration=5.0):
    joints = model.chain.joints
    return Bounds(tuple(model.joint_names), [j.lower for j in joints],
                  [j.upper for j in joints], [j.velocity for j in joints],
                  [acceleration] * model.dof)


@pytest.fixture(scope='module')
def problem():
    model = prr()
    bounds = urdf_bounds(model)
    # a start off the middle, so that the position limits are asymmetric about it
    return ExcitationProblem(model, bounds, [0.5, -1.0, 2.0], period=4.0)


@pytest.fixture(scope='module')
def optimised(problem):
    return optimise(problem, seed=3, starts=1, iterations=25)


def fine(trajectory, points=200_001, periods=1.0):
    return trajectory.evaluate(np.linspace(0.0, periods * trajectory.period, points))


def test_at_rest_at_the_start_at_both_ends_and_periodic(problem, optimised):
    rng = np.random.default_rng(0)
    for trajectory in (optimised.trajectory, problem.trajectory(problem.random(rng))):
        period = trajectory.period
        assert period == pytest.approx(4.0, rel=1e-15)
        q, qd, qdd = trajectory.evaluate([0.0, period, 3 * period])
        np.testing.assert_allclose(q, np.tile(problem.start, (3, 1)), rtol=0, atol=1e-12)
        np.testing.assert_allclose(qd, 0.0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(qdd, 0.0, rtol=0, atol=1e-11)
        t = rng.uniform(0, period, 50)
        for a, b in zip(trajectory.evaluate(t), trajectory.evaluate(t + 2 * period)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-11)
        # and it moves: every joint by more than a tenth of its range
        q, _, _ = fine(trajectory, 2001)
        assert np.all(np.ptp(q, axis=0) > 0.1 * (problem.bounds.upper - problem.bounds.lower)
                      * 0.5)


def test_derivatives_are_exact(optimised):
    trajectory = optimised.trajectory
    t = np.linspace(0.1, 3.9, 40)
    h = 1e-5
    q, qd, qdd = trajectory.evaluate(t)
    up, down = trajectory.evaluate(t + h), trajectory.evaluate(t - h)
    np.testing.assert_allclose(qd, (up[0] - down[0]) / (2 * h), rtol=0, atol=1e-7)
    np.testing.assert_allclose(qdd, (up[1] - down[1]) / (2 * h), rtol=0, atol=1e-6)


def test_every_limit_holds_between_the_constraint_samples(problem, optimised):
    # The constraints are imposed at 32·L samples per period; the trajectory keeps every limit
    # on a grid 1250 times as fine, and comes close to some (the limits do bind).
    bounds = problem.bounds
    rng = np.random.default_rng(1)
    random = [problem.trajectory(problem.random(rng)) for _ in range(5)]
    for trajectory in [optimised.trajectory, *random]:
        q, qd, qdd = fine(trajectory)
        assert check_samples(bounds, q, qd, qdd, tolerance=0.0) == []
        assert np.all(q >= bounds.lower) and np.all(q <= bounds.upper)
        assert np.all(np.abs(qd) <= bounds.velocity)
        assert np.all(np.abs(qdd) <= bounds.acceleration)
        use = max(np.max((q - bounds.middle) / bounds.half_range),
                  np.max((bounds.middle - q) / bounds.half_range),
                  np.max(np.abs(qd) / bounds.velocity),
                  np.max(np.abs(qdd) / bounds.acceleration))
        assert use > 0.98


def test_check_samples_names_what_is_exceeded(problem):
    bounds = problem.bounds
    q = np.zeros((2, 3))
    q[1, 1] = 4.0
    qd = np.zeros((2, 3))
    qd[0, 2] = -3.5
    assert check_samples(bounds, q, qd, np.zeros((2, 3))) == [
        'joint2: position outside [-3.14159, 3.14159]', 'joint3: velocity above 3']


def base_regressor_condition(model, trajectory, base, scale, samples):
    """Return cond([Y_b, q̇, sign(q̇)] / scale) over one period, built here from the model."""
    t = np.arange(samples) * trajectory.period / samples
    q, qd, qdd = trajectory.evaluate(t)
    y = model.regressor(q, qd, qdd)[..., base.independent]
    n = model.dof
    friction = np.zeros((samples, n, 2 * n))
    for i in range(n):
        friction[:, i, i] = qd[:, i]
        friction[:, i, n + i] = np.sign(qd[:, i])
    w = (np.concatenate([y, friction], axis=-1) / scale).reshape(samples * n, -1)
    singular = np.linalg.svd(w, compute_uv=False)
    return singular[0] / singular[-1]


def test_the_condition_number_is_that_of_the_scaled_base_regressor(problem, optimised):
    model = problem.model
    expected = base_regressor_condition(model, optimised.trajectory, problem.base,
                                        problem.scale, 4000)
    assert problem.condition(optimised.trajectory, 4000) == pytest.approx(expected, rel=1e-9)
    # the scale is each column's RMS over states uniform within the bounds (here other ones)
    bounds = problem.bounds
    rng = np.random.default_rng(5)
    size = (20000, 3)
    q = rng.uniform(bounds.lower, bounds.upper, size)
    qd = rng.uniform(-bounds.velocity, bounds.velocity, size)
    qdd = rng.uniform(-bounds.acceleration, bounds.acceleration, size)
    y = np.concatenate([model.regressor(q, qd, qdd)[..., problem.base.independent],
                        model.friction_regressor(qd)[..., :6]], axis=-1)
    np.testing.assert_allclose(problem.scale, np.sqrt(np.mean(y ** 2, axis=(0, 1))), rtol=0.05)
    # and the criterion's 120 samples give nearly the dense figure
    assert optimised.condition == pytest.approx(expected, rel=0.02)


def test_the_gradient_agrees_with_finite_differences(problem):
    x = problem.random(np.random.default_rng(2))
    value, gradient = problem.log_condition(x)
    assert math.exp(value) == pytest.approx(problem.condition(problem.trajectory(x)), rel=1e-6)
    h = 1e-5
    central = np.array([(problem.log_condition(x + h * e)[0]
                         - problem.log_condition(x - h * e)[0]) / (2 * h)
                        for e in np.eye(len(x))])
    np.testing.assert_allclose(gradient, central, rtol=0, atol=1e-4 * np.abs(central).max())


def test_optimised_beats_random_multisines_of_the_same_bounds(problem, optimised):
    rng = np.random.default_rng(7)
    random = [problem.condition(problem.trajectory(problem.random(rng))) for _ in range(20)]
    assert optimised.condition < optimised.baseline_condition
    assert optimised.condition < 0.5 * np.median(random)
    assert optimised.condition < min(random)
    assert (optimised.starts, optimised.starts_planned, optimised.out_of_time) == (1, 1, False)


def test_the_same_seed_gives_the_same_trajectory(problem, optimised):
    again = optimise(problem, seed=3, starts=1, iterations=25)
    np.testing.assert_array_equal(again.trajectory.a, optimised.trajectory.a)
    np.testing.assert_array_equal(again.trajectory.b, optimised.trajectory.b)
    other = optimise(problem, seed=4, starts=1, iterations=2)
    assert not np.array_equal(other.baseline.a, optimised.baseline.a)


def test_the_time_budget_keeps_the_best_so_far(problem):
    found = optimise(problem, seed=3, starts=3, iterations=100, max_time=1e-6)
    assert found.out_of_time and found.starts == 0 and len(found.per_start) == 1
    q, qd, qdd = fine(found.trajectory, 20001)
    assert check_samples(problem.bounds, q, qd, qdd, tolerance=0.0) == []
    assert found.condition < 1e3


def test_without_friction_the_rigid_body_base_regressor():
    model = prr()
    bounds = urdf_bounds(model)
    problem = ExcitationProblem(model, bounds, bounds.middle, 4.0, friction=False)
    assert len(problem.scale) == problem.base.rank == 7
    x = problem.random(np.random.default_rng(0))
    trajectory = problem.trajectory(x)
    t = np.arange(500) * trajectory.period / 500
    w = problem.base.columns(model.regressor(*trajectory.evaluate(t))) / problem.scale
    singular = np.linalg.svd(w.reshape(-1, 7), compute_uv=False)
    expected = singular[0] / singular[-1]
    assert problem.condition(trajectory, 500) == pytest.approx(expected, rel=1e-9)


def test_a_seven_joint_arm():
    # The Panda's joint 4 lives in [-3.07, -0.07]: the middle of its limits is the start.
    model = load_urdf(PANDA, fixed_joints=PANDA_FINGERS)
    bounds = urdf_bounds(model)
    problem = ExcitationProblem(model, bounds, bounds.middle, 8.0, harmonics=4)
    assert problem.variables == 7 * 6 and problem.base.rank == 43
    found = optimise(problem, seed=0, starts=1, iterations=8)
    assert found.condition < found.baseline_condition
    q, qd, qdd = fine(found.trajectory, 50001)
    assert check_samples(bounds, q, qd, qdd, tolerance=0.0) == []
    np.testing.assert_allclose(found.trajectory.start, bounds.middle, rtol=0, atol=1e-12)


@pytest.mark.parametrize('change, message', [
    ({'lower': [-1, 1, -3]}, "joint 'joint2': the position limits [1, 1] leave no room"),
    ({'velocity': [1, 0, 1]}, "joint 'joint2': the velocity limit must be finite and > 0"),
    ({'acceleration': [1, 1, math.inf]}, "joint 'joint3': the acceleration limit must be"),
    ({'upper': [1, math.inf, 3]}, "joint 'joint2' has no position limits"),
])
def test_bad_bounds(change, message):
    values = {'lower': [-1, -3, -3], 'upper': [1, 1, 3], 'velocity': [1, 1, 1],
              'acceleration': [1, 1, 1], **change}
    with pytest.raises(ConfigError, match=message.replace('[', r'\[').replace(']', r'\]')):
        Bounds(('joint1', 'joint2', 'joint3'), **values)


def test_a_start_outside_the_limits(problem):
    with pytest.raises(ConfigError, match="joint 'joint1': the start 1 is not inside"):
        ExcitationProblem(problem.model, problem.bounds, [1.0, 0.0, 0.0], 4.0)
    with pytest.raises(ConfigError, match='the period must be > 0 s'):
        ExcitationProblem(problem.model, problem.bounds, [0.0, 0.0, 0.0], 0.0)


def test_bounds_that_excite_nothing(problem):
    model = problem.model
    tiny = Bounds(tuple(model.joint_names), [-1e-7] * 3, [1e-7] * 3, [1.0] * 3, [1.0] * 3)
    with pytest.raises(ExcitationError, match='no trajectory within the bounds excites every'):
        optimise(ExcitationProblem(model, tiny, [0.0] * 3, 4.0), starts=1, iterations=3)


# --- the tool ----------------------------------------------------------------------------


def read_csv(path):
    with open(path, newline='') as stream:
        rows = list(csv.reader(stream))
    return rows[0], np.array(rows[1:], dtype=float)


def test_the_tool_writes_the_csv(tmp_path):
    output = tmp_path / 'excitation.csv'
    result = run_tool('excitation_trajectory', *PRR, '--duration', '4', '--periods', '2',
                      '--rate', '500', '--start', '0.2', '0.5', '-0.5', *QUICK,
                      '--output', output)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ''
    lines = result.stdout.splitlines()
    optimised = float(next(line for line in lines if 'optimised' in line).split()[1])
    baseline = float(next(line for line in lines if 'random multi-sine' in line).split()[2])
    assert optimised < baseline
    assert 'period 2 s × 2' in result.stdout and 'self-collision' in result.stdout
    assert lines[-1] == f'excitation_trajectory: wrote {output} (2001 samples at 500 Hz)'
    header, table = read_csv(output)
    names = ['joint1', 'joint2', 'joint3']
    assert header == (['time'] + [f'q.{n}' for n in names] + [f'qd.{n}' for n in names]
                      + [f'qdd.{n}' for n in names])
    assert table.shape == (2001, 10)
    time, q, qd, qdd = table[:, 0], table[:, 1:4], table[:, 4:7], table[:, 7:]
    np.testing.assert_allclose(time, np.arange(2001) / 500, rtol=0, atol=1e-12)
    # at rest at the start at both ends and at the period boundary, and periodic
    for row in (0, 1000, 2000):
        np.testing.assert_allclose(q[row], [0.2, 0.5, -0.5], rtol=0, atol=1e-11)
        np.testing.assert_allclose(qd[row], 0.0, rtol=0, atol=1e-11)
        np.testing.assert_allclose(qdd[row], 0.0, rtol=0, atol=1e-10)
    np.testing.assert_allclose(table[:1000, 1:], table[1000:2000, 1:], rtol=0, atol=1e-10)
    # q̇ and q̈ are the derivatives of q: central differences agree to O(h²)
    h = 1 / 500
    np.testing.assert_allclose((q[2:] - q[:-2]) / (2 * h), qd[1:-1], rtol=0, atol=2e-4)
    np.testing.assert_allclose((qd[2:] - qd[:-2]) / (2 * h), qdd[1:-1], rtol=0, atol=2e-3)
    # within the URDF's limits and the default acceleration limit
    model = prr()
    assert check_samples(urdf_bounds(model), q, qd, qdd, tolerance=0.0) == []
    # the package's reader agrees
    table_read = read_trajectory_csv(output)
    assert table_read.names == tuple(names)
    np.testing.assert_array_equal(table_read.qdd, qdd)


def test_the_tool_takes_limits_from_the_command_line(tmp_path):
    output = tmp_path / 'limited.csv'
    result = run_tool('excitation_trajectory', '--duration', '3', '--rate', '200', *QUICK,
                      '--limit', 'joint1', '-0.2', '0.3', '--limit', 'all', '-1', '1.5',
                      '--velocity-limit', 'all', '0.5', '--velocity-limit', 'joint3', '0.8',
                      '--acceleration-limit', 'joint2', '1', '--output', output)
    # the PRR of config/prr.yaml (no URDF limits)
    assert result.returncode == 0, result.stderr
    _, table = read_csv(output)
    q, qd, qdd = table[:, 1:4], table[:, 4:7], table[:, 7:]
    bounds = Bounds(('joint1', 'joint2', 'joint3'), [-0.2, -1, -1], [0.3, 1.5, 1.5],
                    [0.5, 0.5, 0.8], [5, 1, 5])
    assert check_samples(bounds, q, qd, qdd, tolerance=0.0) == []
    np.testing.assert_allclose(q[0], [0.05, 0.25, 0.25], rtol=0, atol=1e-12)


@pytest.mark.parametrize('args, message, code', [
    (('--duration', '2'), 'no position limits for joints joint1, joint2, joint3 (give --limit '
     'JOINT LOWER UPPER)', 2),
    ((*PRR, '--duration', '0'), '--duration must be > 0 s, got 0', 2),
    ((*PRR, '--duration', '-1'), '--duration must be > 0 s, got -1', 2),
    ((*PRR, '--duration', '1.0005'), 'the duration 1.0005 s is not a whole number of samples '
     'at 1000 Hz', 2),
    ((*PRR, '--duration', '2', '--limit', 'joint2', '1', '1'),
     "joint 'joint2': the position limits [1, 1] leave no room to move", 2),
    ((*PRR, '--duration', '2', '--limit', 'elbow', '1', '2'),
     "--limit: no joint named 'elbow' (the joints: joint1, joint2, joint3; or all)", 2),
    ((*PRR, '--duration', '2', '--velocity-limit', 'all', '0'),
     "joint 'joint1': the velocity limit must be finite and > 0, got 0", 2),
    ((*PRR, '--duration', '2', '--start', '0', '4', '0'),
     "joint 'joint2': the start 4 is not inside the position limits", 2),
    ((*PRR, '--duration', '2', '--start', '0', '0'), '--start needs 3 values', 2),
    ((*PRR, '--duration', '2', '--publish', 'bad topic'),
     "--publish 'bad topic': Invalid topic name: topic name must not contain characters", 2),
    ((*PRR, '--duration', '2', '--publish', '/arm/joint_trajectory', '--publish-rate', '0.75'),
     'the duration 2 s is not a whole number of samples at 0.75 Hz', 2),
    ((*PRR, '--duration', '2', '--seed', '-1'), '--seed must be >= 0, got -1', 2),
    ((*PRR, '--duration', '2', *QUICK, '--limit', 'all', '-0.0000001', '0.0000001'),
     'no trajectory within the bounds excites every base parameter', 1),
])
def test_bad_input_one_message_nothing_written(tmp_path, args, message, code):
    output = tmp_path / 'out'
    output.mkdir()
    result = run_tool('excitation_trajectory', *args, '--output', output / 'x.csv')
    assert result.returncode == code, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith('excitation_trajectory: error: '), \
        result.stderr
    assert message in lines[0]
    assert list(output.iterdir()) == []


def test_an_output_or_a_topic_is_needed():
    result = run_tool('excitation_trajectory', *PRR, '--duration', '2')
    assert result.returncode == 2
    assert 'give --output FILE.csv, --publish TOPIC or both' in result.stderr
