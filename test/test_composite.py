"""The core's composite-body B and G, and the batch kernels, for general chains."""

import math

import numpy as np
import pytest

from oracles import full_range_states, pinocchio_prr
from urdf_oracle import (PANDA, PANDA_FINGERS, pinocchio_model, pinocchio_terms, random_urdf,
                         UR5)
from prr_dynamics_ros import load_robot
from prr_dynamics_ros.core.codegen import tracing
from prr_dynamics_ros.core.dynamics.composite import composite_dynamics
from prr_dynamics_ros.core.dynamics.kernels import InverseDynamics
from prr_dynamics_ros.core.dynamics.rnea import newton_euler_links, rnea_recursion
from prr_dynamics_ros.core.robot.chain import Transform
from prr_dynamics_ros.core.codegen.tracing import PythonKernel, trace_kernel
from prr_dynamics_ros.params.robot import load_urdf

# Many random structures: the numpy kernels (test_compiled.py runs the same oracles
# compiled).
pytestmark = pytest.mark.usefixtures('numpy_kernels')

GRAVITY = (0.4, -2.0, -9.0)
NO_GRAVITY = (0.0, 0.0, 0.0)


def chains():
    yield load_robot().chain  # Siciliano's frames: tips with offsets
    yield load_urdf(PANDA, fixed_joints=PANDA_FINGERS, gravity=GRAVITY).chain
    for seed in range(3):
        yield load_urdf(random_urdf(seed, joints=4 + seed)[0], gravity=GRAVITY).chain


def robots():
    """Yield (chain, its Pinocchio model): the PRR, two real arms, random URDF chains."""
    yield pytest.param(load_robot().chain, pinocchio_prr(), id='prr')
    # The UR5 file writes π/2 as 1.57079632679, which the loader takes as exact
    # (urdf.SNAP) and Pinocchio does not: give both the same, exact, quarter turn.
    ur5 = UR5.read_text().replace('1.57079632679', repr(math.pi / 2))
    yield pytest.param(load_urdf(ur5, gravity=GRAVITY).chain, pinocchio_model(ur5, GRAVITY),
                       id='ur5')
    yield pytest.param(load_urdf(PANDA, fixed_joints=PANDA_FINGERS, gravity=GRAVITY).chain,
                       pinocchio_model(PANDA, GRAVITY, locked=PANDA_FINGERS), id='panda')
    for seed in range(3):
        text = random_urdf(seed, joints=4 + seed)[0]
        yield pytest.param(load_urdf(text, gravity=GRAVITY).chain,
                           pinocchio_model(text, GRAVITY), id=f'random-{seed}')


def direct_terms(chain, q, qd, qdd) -> dict:
    """τ, C·q̇, G, B and B·q̈ of the algorithms run directly on arrays (np.sin, np.cos)."""
    count, n = q.shape
    zeros = [np.zeros(count)] * n
    mass, grav = composite_dynamics(chain, list(q.T), tuple(chain.gravity))
    mass = np.stack([np.stack([np.broadcast_to(b, (count,)) for b in row], axis=1)
                     for row in mass], axis=1)
    return {'torque': np.stack(rnea_recursion(chain, q.T, qd.T, qdd.T, tuple(chain.gravity)),
                               axis=1),
            'coriolis': np.stack(rnea_recursion(chain, q.T, qd.T, zeros, NO_GRAVITY), axis=1),
            'gravity': np.stack([np.broadcast_to(g, (count,)) for g in grav], axis=1),
            'mass_matrix': mass, 'inertia': np.einsum('nij,nj->ni', mass, qdd)}


def assert_per_sample(actual, expected, bound, what):
    """|actual − expected| <= bound · (1 + max |expected|), sample by sample."""
    axes = tuple(range(1, expected.ndim))
    error = np.abs(actual - expected).max(axis=axes)
    scale = 1.0 + np.abs(expected).max(axis=axes)
    worst = int(np.argmax(error / scale))
    assert error[worst] <= bound * scale[worst], (
        f'{what}: error {error[worst]:.3g} at scale {scale[worst]:.3g} (sample {worst})')


@pytest.mark.parametrize('chain, pmodel', list(robots()))
def test_batch_kernels_over_the_whole_angle_range(chain, pmodel):
    # The batch kernels take sine and cosine from tan(x/2) (tracing.py): their
    # absolute error is bounded, their relative error is not (near zeros of cos
    # and sin). What matters is the error of τ, each term and B, relative to
    # the term's size: here at exact quarter turns, next to them, at large and
    # negative angles, against the same algorithms run on np.sin and np.cos,
    # and against Pinocchio (its own sin and cos).
    revolute = [joint.type == 'revolute' for joint in chain.joints]
    q, qd, qdd = full_range_states(revolute, 4000, seed=40)
    ours = InverseDynamics(chain)(q, qd, qdd)
    terms = {'torque': ours.torque - ours.friction, 'coriolis': ours.coriolis,
             'gravity': ours.gravity, 'mass_matrix': ours.mass_matrix, 'inertia': ours.inertia}
    for name, want in direct_terms(chain, q, qd, qdd).items():
        assert_per_sample(terms[name], want, 1e-13, f'{name} against np.sin/np.cos')
    tau, mass, cor, grav = pinocchio_terms(pmodel, q, qd, qdd)
    for name, want in (('torque', tau), ('mass_matrix', mass), ('coriolis', cor),
                       ('gravity', grav), ('inertia', np.einsum('nij,nj->ni', mass, qdd))):
        assert_per_sample(terms[name], want, 1e-12, f'{name} against Pinocchio')


def test_newton_euler_links_of_the_prr_are_siciliano_s():
    # The per-link record the recursion reads, against doc/model.md's frames:
    # R_1^0 constant, r_{0,1} = [0, d1, 0], R_i^{i-1} = Rz(θi), r_{i-1,i} = [a_i, 0, 0],
    # r_{i,Ci} = [lc_i - a_i, 0, 0] (link 1: [0, -lc1, 0]); joint axes z_{i-1} in frame i;
    # the mass, the first moment m·r_{i,Ci} and the inertia about O_i (parallel axes).
    d1, t2, t3 = 0.3, 0.7, -2.1
    links = newton_euler_links(load_robot().chain, [d1, t2, t3])
    assert [link.prismatic for link in links] == [True, False, False]

    def rz(t):
        return [[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]]

    expected = [([[-1, 0, 0], [0, 0, 1], [0, 1, 0]], [0, d1, 0], [0, -0.5, 0], [0, 1, 0]),
                (rz(t2), [1, 0, 0], [-0.5, 0, 0], [0, 0, 1]),
                (rz(t3), [1, 0, 0], [-0.5, 0, 0], [0, 0, 1])]
    for link, (rotation, r, r_c, z) in zip(links, expected):
        np.testing.assert_allclose(np.array(link.R, dtype=float), rotation, atol=1e-15)
        np.testing.assert_allclose([link.r, link.h, link.z], [r, 50.0 * np.array(r_c), z],
                                   atol=1e-13)
        assert link.m == 50.0
        c = np.array(r_c, dtype=float)
        np.testing.assert_allclose(link.I, 10.0 * np.eye(3) + 50.0 * (c @ c * np.eye(3)
                                                                      - np.outer(c, c)),
                                   atol=1e-12)


def test_newton_euler_links_put_each_origin_on_the_next_joint_axis():
    # Siciliano's frames for any chain: O_{i-1} on the axis of joint i, so that
    # r_{i-1,i} is fixed in link i for a revolute joint, and the COM positions
    # composed from the records are those of the chain's own frames.
    rng = np.random.default_rng(7)
    for chain in chains():
        q = rng.uniform(-3, 3, chain.dof)
        links = newton_euler_links(chain, q)
        moved = newton_euler_links(chain, np.where(
            [j.type == 'revolute' for j in chain.joints], q + 1.0, q))
        rotation, origin = np.eye(3), chain.joints[0].origin.translation
        pose = np.eye(3)
        position = np.zeros(3)
        for joint, link, other, qi in zip(chain.joints, links, moved, q):
            if not link.prismatic:
                np.testing.assert_allclose(link.r, other.r, atol=1e-15)
            rotation = rotation @ np.array(link.R, dtype=float)
            origin = origin + rotation @ np.array(link.r, dtype=float)
            # The same pose, and COM, from the chain's transforms, origin · motion · tip.
            motion = _motion(joint, qi)
            pose, position = (pose @ motion.rotation,
                              position + pose @ motion.translation)
            np.testing.assert_allclose(rotation, pose, atol=1e-12)
            if link.m:  # the first moment about O_i over the mass
                com = origin + rotation @ (np.array(link.h, dtype=float) / link.m)
                np.testing.assert_allclose(com, position + pose @ joint.link.com, atol=1e-12)


def _motion(joint, q):
    """T_{i-1,i}(q) = origin · motion(axis, q) · tip, written out with numpy."""
    u = joint.axis
    if joint.type == 'revolute':
        skew = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
        moving = Transform(np.eye(3) + np.sin(q) * skew + (1 - np.cos(q)) * skew @ skew)
    else:
        moving = Transform(np.eye(3), q * u)
    return joint.origin @ moving @ joint.tip


def test_composite_bodies_agree_with_newton_euler_passes():
    # Column j of B is the RNEA torque of a unit acceleration of joint j alone,
    # G the RNEA torque at rest; both computed here by the recursion itself.
    rng = np.random.default_rng(5)
    for chain in chains():
        n = chain.dof
        q = list(rng.uniform(-3, 3, (n, 64)))
        zeros = [np.zeros(64)] * n
        mass, grav = composite_dynamics(chain, q, tuple(chain.gravity))
        for j in range(n):
            unit = [np.full(64, float(k == j)) for k in range(n)]
            column = rnea_recursion(chain, q, zeros, unit, (0.0, 0.0, 0.0))
            for i in range(n):
                np.testing.assert_allclose(mass[i][j] + np.zeros(64), column[i],
                                           rtol=1e-12, atol=1e-12)
        at_rest = rnea_recursion(chain, q, zeros, zeros, tuple(chain.gravity))
        for got, want in zip(grav, at_rest):
            np.testing.assert_allclose(got + np.zeros(64), want, rtol=1e-12, atol=1e-11)


def _python_kernel(count: int, build) -> PythonKernel:
    """Return the Python/numpy kernel of ``build`` over ``count`` inputs (no parameters)."""
    return PythonKernel(trace_kernel('test', [('x', count)], 0, lambda x, p: build(*x)))


def test_batch_kernel_work_array_and_inputs():
    def build(x, y):
        return [(-x) * y + x * (-y), x * x - (-y) * 3.0, 2.0 * (x - (-y)), 5.0]

    kernel = _python_kernel(2, build)
    prepared = kernel.prepare(())
    a, b = np.linspace(-2, 2, 7), np.linspace(3, -1, 7)
    a0, b0 = a.copy(), b.copy()
    expected = [-2 * a * b, a * a + 3 * b, 2 * (a + b), 5.0]
    for result in (kernel.rows([a, b], prepared),
                   kernel.rows([a, b], prepared, work=np.empty((kernel.slots, 7)))):
        for got, want in zip(result, expected):
            np.testing.assert_allclose(got, want, rtol=1e-15)
    np.testing.assert_array_equal(a, a0)
    np.testing.assert_array_equal(b, b0)
    for k in range(7):
        np.testing.assert_allclose(kernel.values([a[k], b[k]], prepared),
                                   [float(np.broadcast_to(w, (7,))[k]) for w in expected])


def test_parameters_are_inputs_prepared_once():
    # Operations on the parameters alone are split off (prepare) and done once per
    # parameter set; the per-sample code reads their results.
    def build(x, p):
        return [x[0] * (p[0] * p[1]) + p[2], p[0] + p[1], x[0] * x[0]]

    traced = trace_kernel('test', [('x', 1)], 3, build)
    assert len(traced.prepare) == 2 and traced.operations == 3
    kernel = PythonKernel(traced)
    a = np.linspace(-1, 1, 5)
    for p in ((2.0, 3.0, 1.0), (-1.0, 0.5, 0.0)):
        prepared = kernel.prepare(p)
        rows = kernel.rows([a], prepared)
        np.testing.assert_allclose(rows[0], a * p[0] * p[1] + p[2], rtol=1e-15)
        assert rows[1] == p[0] + p[1]
        np.testing.assert_allclose(kernel.values([0.5], prepared),
                                   [0.5 * p[0] * p[1] + p[2], p[0] + p[1], 0.25])


def test_batch_sine_and_cosine_of_any_argument():
    # The batch kernels take sin and cos from tan(x/2): their absolute error is
    # within tracing.SIN_COS_ERROR (np.sin and np.cos add up to 1 ulp of their
    # own) for any angle: every quadrant, exact quarter turns and their float
    # neighbours, large and negative angles, and an argument itself computed.
    def build(x):
        y = x * 3.0 - 1.0
        return [tracing.sin(x), tracing.cos(x), tracing.cos(y), tracing.sin(y) * x]

    kernel = _python_kernel(1, build)
    rng = np.random.default_rng(41)
    quarter = np.arange(-40_000, 40_001) * (np.pi / 2)
    large = 10.0 ** rng.uniform(4, 300, 20_000)
    a = np.concatenate([np.linspace(-20, 20, 4001), quarter, np.nextafter(quarter, np.inf),
                        np.nextafter(quarter, -np.inf), rng.uniform(-1e4, 1e4, 20_000),
                        large, -large, [np.pi, -np.pi, 0.0, 1e-300, -5e-324]])
    got = kernel.rows([a], kernel.prepare(()))
    b = 3.0 * a - 1.0
    bound = tracing.SIN_COS_ERROR + np.spacing(1.0)
    for value, want in zip(got[:3], [np.sin(a), np.cos(a), np.cos(b)]):
        assert np.abs(value - want).max() <= bound
    assert np.all(np.abs(got[3] - np.sin(b) * a) <= bound * (1.0 + np.abs(a)))
