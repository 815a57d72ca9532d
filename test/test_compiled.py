"""
The compiled kernels equal the Python/numpy ones and pass the same oracles.

These tests run both, through the session's kernel cache, so that each robot
structure compiles once per run; the cache's rules (whose files it loads, its
size, its temporary files, the compiler's time limit) are tested on caches of
their own.
"""

import math
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import test_oracles
from oracles import config_of, DEFAULTS, pinocchio_prr, random_parameters, random_states
from test_urdf import check_against_pinocchio
from urdf_oracle import PANDA, PANDA_FINGERS, pinocchio_model
from prr_dynamics_ros import load_robot
from prr_dynamics_ros.core.codegen import cache, compiled
from prr_dynamics_ros.core.dynamics.kernels import (CHUNK, dynamics_parameters, InverseDynamics,
                                                    THREADS_ENV)
from prr_dynamics_ros.params.robot import load_urdf


REPO = Path(__file__).resolve().parent.parent
FIELDS = ('torque', 'inertia', 'coriolis', 'gravity', 'friction', 'mass_matrix')


def panda():
    return load_urdf(PANDA, fixed_joints=PANDA_FINGERS)


def assert_same(got, expected, rtol=1e-12):
    """Agree to ``rtol`` relative to the largest magnitude of each field, sample by sample."""
    for name in FIELDS:
        a, b = getattr(got, name), getattr(expected, name)
        assert a.shape == b.shape, name
        axes = tuple(range(1, b.ndim)) if b.ndim > 1 else None
        scale = np.maximum(np.abs(b).max(axis=axes, keepdims=True), 1e-300)
        error = (np.abs(a - b) / scale).max()
        assert error <= rtol, f'{name}: relative error {error:.3g}'


@pytest.mark.parametrize('robot', ['prr', 'prr-friction', 'panda'])
def test_compiled_equals_the_numpy_kernels(robot):
    if robot == 'panda':
        chain = panda().chain
    else:
        params = dict(DEFAULTS, viscous=[0.3, 0.2, 0.1], coulomb=[1.0, 0.5, 0.25])
        chain = load_robot(config_of(params if robot == 'prr-friction' else DEFAULTS)).chain
    fast, slow = InverseDynamics(chain, compiled=True), InverseDynamics(chain, compiled=False)
    assert fast.compiled and not slow.compiled and fast.operations == slow.operations
    rng = np.random.default_rng(5)
    # More than one chunk, and a ragged last one; inputs neither C-ordered nor writable.
    q, qd, qdd = (np.asfortranarray(rng.uniform(-3, 3, (CHUNK + 77, chain.dof)))
                  for _ in range(3))
    for array in (q, qd, qdd):
        array.flags.writeable = False
    # Batch against the numpy batch (sine and cosine from tan(x/2), within 7.2e-16).
    assert_same(fast(q, qd, qdd), slow(q, qd, qdd))
    for k in (0, 1, CHUNK + 76):
        # One sample against the Python floats kernel (math.sin and math.cos), and
        # against the compiled batch's row of the same sample.
        one = fast(q[k], qd[k], qdd[k])
        assert_same(one, slow(q[k], qd[k], qdd[k]))
        assert one.torque.shape == (chain.dof,)
        row = fast(q[k:k + 1], qd[k:k + 1], qdd[k:k + 1])
        assert_same(one, SimpleNamespace(**{f: getattr(row, f)[0] for f in FIELDS}), rtol=0)


def test_the_batch_kernel_refuses_arrays_it_cannot_read():
    # The library reads raw memory: anything but C-ordered float64 of matching shapes
    # is refused before the call (InverseDynamics converts before it calls).
    dynamics = InverseDynamics(load_robot().chain, compiled=True)
    kernel = dynamics.kernels.kernel('dynamics')
    prepared = kernel.prepare(dynamics_parameters(dynamics.chain))
    q = np.zeros((4, 3))
    out = np.zeros((4, 24))
    kernel.batch([q, q, q], prepared, out)
    for args, error in (((np.asfortranarray(np.zeros((4, 3))), q, q, out), TypeError),
                        ((q, q, q.astype(np.float32), out), TypeError),
                        ((q, q, q, out[:, ::2]), TypeError),
                        ((q, q, q[:3], out), ValueError),
                        ((q, q, q, out[:3]), ValueError),
                        ((q, q, q, np.zeros((4, 23))), ValueError)):
        with pytest.raises(error, match='batch takes'):
            kernel.batch(args[:3], prepared, args[3])
    with pytest.raises(ValueError, match='takes 42 parameters'):
        kernel.prepare(np.zeros(41))


def test_empty_batch():
    fast = InverseDynamics(load_robot().chain, compiled=True)
    empty = np.zeros((0, 3))
    assert fast(empty, empty, empty).mass_matrix.shape == (0, 3, 3)


@pytest.mark.parametrize('params', test_oracles.CASES)
def test_prr_oracles_on_the_compiled_path(params, monkeypatch):
    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    assert load_robot(config_of(params)).compiled
    test_oracles.test_matches_lagrangian(params)
    test_oracles.test_matches_pinocchio(params)


@pytest.mark.parametrize('arm', ['prr', 'panda'])
def test_newton_euler_and_pinocchio_rnea_on_the_compiled_path(arm, monkeypatch):
    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    test_oracles.test_torque_against_one_newton_euler_pass_and_pinocchio_rnea(arm)


def test_panda_against_pinocchio_on_both_paths(monkeypatch):
    model = panda()
    pmodel = pinocchio_model(PANDA, model.chain.gravity, locked=PANDA_FINGERS)
    for setting in ('0', '1'):
        monkeypatch.setenv(compiled.COMPILE_ENV, setting)
        model = panda()
        assert model.compiled == (setting == '1')
        check_against_pinocchio(model, pmodel, seed=4)


def test_prr_single_samples_against_pinocchio_on_the_compiled_path():
    import pinocchio as pin

    model = InverseDynamics(load_robot().chain, compiled=True)
    pmodel = pinocchio_prr()
    data = pmodel.createData()
    q, qd, qdd = random_states(50, seed=9)
    for k in range(len(q)):
        got = model(q[k], qd[k], qdd[k])
        np.testing.assert_allclose(got.torque, pin.rnea(pmodel, data, q[k], qd[k], qdd[k]),
                                   rtol=0, atol=1e-9)


def test_fallback_when_asked_or_the_compiler_missing(monkeypatch, caplog):
    monkeypatch.setenv(compiled.COMPILE_ENV, '0')
    assert not load_robot().compiled
    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    assert load_robot().compiled
    # No compiler: the fallback, with one INFO line saying so, and the Python Kalman loop.
    monkeypatch.setenv(compiled.CC_ENV, 'no-such-cc --version')
    monkeypatch.setattr(compiled, '_reported', set())
    with caplog.at_level('INFO', logger=compiled.__name__):
        assert not load_robot().compiled
        assert not load_robot().compiled
    lines = [r for r in caplog.records if r.name == compiled.__name__]
    assert len(lines) == 1 and lines[0].levelname == 'INFO'
    assert "no C compiler: 'no-such-cc' not found" in lines[0].getMessage()
    assert compiled.kalman_step(3) is None
    with pytest.raises(RuntimeError, match='no C compiler'):
        InverseDynamics(load_robot().chain, compiled=True)


def test_a_failing_compiler_falls_back_with_its_message(monkeypatch, tmp_path, caplog):
    # A compiler that runs and fails (here: cc given an option it rejects): a warning
    # that quotes it, the numpy kernels, no library and no temporary file left.
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    monkeypatch.setenv(compiled.CC_ENV, 'cc --no-such-option')
    with caplog.at_level('WARNING', logger=compiled.__name__):
        assert not load_robot(config_of(random_parameters(32))).compiled
    [line] = [r for r in caplog.records if r.name == compiled.__name__]
    assert 'compiled dynamics kernels unavailable (cc exited with 1' in line.getMessage()
    assert 'no-such-option' in line.getMessage()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RuntimeError, match='no-such-option'):
        InverseDynamics(load_robot().chain, compiled=True)


CHILD = '''
import sys
sys.path.insert(0, {repo!r})
import prr_dynamics_ros
assert 'prr_dynamics_ros.core.codegen.compiled' not in sys.modules, 'importing compiled'
from prr_dynamics_ros.core.codegen import compiled
model = prr_dynamics_ros.load_robot({config!r})
library = model.kernels.library()
model.inverse_dynamics(*[[[0.1, 0.2, 0.3]] * 2] * 3)
print(library.built, library.path)
'''


CACHE_ENV = cache.CACHE_ENV


def start_child(cache: Path, config: dict) -> subprocess.Popen:
    env = dict(os.environ, **{CACHE_ENV: str(cache), compiled.COMPILE_ENV: '1'})
    return subprocess.Popen([sys.executable, '-c', CHILD.format(repo=str(REPO), config=config)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(child: subprocess.Popen) -> tuple[bool, Path]:
    out, err = child.communicate(timeout=300)
    assert child.returncode == 0, err
    built, path = out.split()
    return built == 'True', Path(path)


def test_two_processes_at_once_then_a_third_loads_from_the_cache(tmp_path):
    # A robot this session has not compiled: two processes start together on an
    # empty cache, both compile (neither waits for the other) and both succeed;
    # a third process loads the library without compiling.
    config = config_of(random_parameters(31))
    first = [start_child(tmp_path, config) for _ in range(2)]
    results = [finish(child) for child in first]
    assert results[0][1] == results[1][1]
    library = results[0][1]
    assert library.parent == tmp_path and library.is_file() and library.suffix == '.so'
    assert sorted(p.name for p in tmp_path.iterdir()) == [library.name], 'files left behind'
    assert finish(start_child(tmp_path, config)) == (False, library)


def test_one_library_per_structure_whatever_the_parameters(monkeypatch, tmp_path):
    # The library hashes the structure (joint types, axes, transforms), the compiler and
    # the generators, never the parameters: masses, payload, friction and gravity reuse it.
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    base = random_parameters(33)
    first = load_robot(config_of(base))
    assert first.compiled and first.kernels.library().built
    heavier = dict(base, m1=base['m1'] * 2, I3=base['I3'] + 1.0, g=base['g'] + 1.0,
                   viscous=[0.1, 0.2, 0.3], coulomb=[1.0, 0.0, 0.5])
    for params in (heavier, dict(base, m2=7.0)):
        model = load_robot(config_of(params))
        assert model.compiled and model.kernels.library().path == first.kernels.library().path
    libraries = sorted(tmp_path.glob('*.so'))
    assert len(libraries) == 1
    # Another structure (a link length is a fixed transform) and another compiler
    # command line each build their own library.
    assert load_robot(config_of(dict(base, a2=base['a2'] + 0.1))).kernels.library().built
    monkeypatch.setenv(compiled.CC_ENV, 'cc -g0')
    assert load_robot(config_of(base)).kernels.library().built
    assert len(sorted(tmp_path.glob('*.so'))) == 3


def test_cache_directory(monkeypatch, tmp_path):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / 'kernels'))
    assert cache.cache_directory() == tmp_path / 'kernels'
    monkeypatch.delenv(cache.CACHE_ENV)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path))
    assert cache.cache_directory() == tmp_path / 'prr_dynamics_ros'
    monkeypatch.delenv('XDG_CACHE_HOME')
    assert cache.cache_directory() == Path.home() / '.cache' / 'prr_dynamics_ros'


TWICE = 'double twice(double x) { return 2.0 * x; }\n'
FLAGS = ('-O1', *compiled.FLAGS)


def _build(key: str, source: str = TWICE, compiler: tuple = ('cc',)) -> tuple[Path, bool]:
    return cache.library('test', key, source, compiler, FLAGS)


def test_a_cache_directory_others_can_write_is_refused(monkeypatch, tmp_path, caplog):
    # Machine code is loaded only from a directory of this user's, closed to others:
    # a group- or world-writable one (a shared PRR_DYNAMICS_CACHE_DIR) is refused with
    # one warning, and the numpy kernels run.
    shared = tmp_path / 'shared'
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setenv(cache.CACHE_ENV, str(shared))
    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    monkeypatch.setattr(compiled, '_reported', set())
    with pytest.raises(compiled.UntrustedCacheError, match='writable by group or others'):
        _build('a')
    with caplog.at_level('WARNING', logger=compiled.__name__):
        model = load_robot(config_of(random_parameters(34)))
        assert not model.compiled
    [line] = [r for r in caplog.records if r.name == compiled.__name__]
    assert 'writable by group or others' in line.getMessage() and str(shared) in line.getMessage()
    assert list(shared.iterdir()) == []
    with pytest.raises(RuntimeError, match='writable by group or others'):
        InverseDynamics(model.chain, compiled=True)
    if os.geteuid() == 0:  # root can make a directory another user's
        shared.chmod(0o700)
        os.chown(shared, 12345, -1)
        with pytest.raises(compiled.UntrustedCacheError, match='owned by user 12345'):
            _build('a')


def test_a_planted_library_is_refused(monkeypatch, tmp_path):
    # A file in the cache that another user could have written (group- or world-writable,
    # another owner, a symbolic link) is never loaded.
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / 'cache'))
    path, built = _build('b')
    assert built and _build('b') == (path, False)
    path.chmod(0o766)
    with pytest.raises(compiled.UntrustedCacheError, match='writable by group or others'):
        _build('b')
    path.unlink()
    path.symlink_to(tmp_path)
    with pytest.raises(compiled.UntrustedCacheError, match='not a regular file'):
        _build('b')
    if os.geteuid() == 0:
        path.unlink()
        path, _ = _build('b')
        os.chown(path, 12345, -1)
        with pytest.raises(compiled.UntrustedCacheError, match='owned by user 12345'):
            _build('b')


def test_stale_temporary_files_are_swept(monkeypatch, tmp_path):
    # A build killed midway leaves its temporary file and directory; the next build
    # removes those older than the staleness limit, and leaves a build under way alone.
    directory = tmp_path / 'cache'
    monkeypatch.setenv(cache.CACHE_ENV, str(directory))
    _build('c')
    old = time.time() - 2 * cache.STALE_AFTER - 2 * cache.DEFAULT_TIMEOUT
    stale = [directory / '.kernels_x.abc.tmp', directory / '.build.killed']
    fresh = [directory / '.kernels_y.def.tmp', directory / '.build.running']
    for path in (*stale, *fresh):
        path.mkdir() if path.name.startswith('.build.') else path.write_bytes(b'x')
    for path in stale:
        os.utime(path, (old, old))
    _build('d')
    assert all(not p.exists() for p in stale) and all(p.exists() for p in fresh)


def test_the_cache_keeps_within_its_size_limit(monkeypatch, tmp_path):
    # Past the limit the least recently used libraries go; loading one marks it used.
    directory = tmp_path / 'cache'
    monkeypatch.setenv(cache.CACHE_ENV, str(directory))
    first, _ = _build('e')
    size = first.stat().st_size
    monkeypatch.setenv(cache.SIZE_ENV, str(2.5 * size / 2 ** 20))
    second, _ = _build('f', TWICE.replace('2.0', '3.0'))
    past = time.time() - 100
    os.utime(first, (past - 10, past - 10))
    os.utime(second, (past, past))
    assert _build('e') == (first, False)  # used now: the newest
    third, _ = _build('g', TWICE.replace('2.0', '4.0'))
    assert sorted(directory.glob('*.so')) == sorted([first, third])


def test_the_compiler_has_a_time_limit(monkeypatch, tmp_path, caplog):
    # A compiler that hangs is stopped after PRR_DYNAMICS_COMPILE_TIMEOUT seconds: one
    # warning, the numpy kernels, and nothing left in the cache.
    directory = tmp_path / 'cache'
    monkeypatch.setenv(cache.CACHE_ENV, str(directory))
    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    monkeypatch.setenv(cache.TIMEOUT_ENV, '0.5')
    hanging = (sys.executable, '-c', 'import time; time.sleep(60)')
    monkeypatch.setenv(compiled.CC_ENV, ' '.join(f"'{part}'" for part in hanging))
    monkeypatch.setattr(compiled, '_reported', set())
    with pytest.raises(compiled.CompileError, match='did not finish within 0.5 s'):
        _build('h', compiler=hanging)
    with caplog.at_level('WARNING', logger=compiled.__name__):
        assert not load_robot(config_of(random_parameters(35))).compiled
    [line] = [r for r in caplog.records if r.name == compiled.__name__]
    assert 'did not finish within 0.5 s' in line.getMessage()
    assert list(directory.iterdir()) == []


LONG_CHAIN_IN_A_SMALL_STACK = '''
import sys, threading
sys.path.insert(0, {repo!r})
import numpy as np
from prr_dynamics_ros.core.dynamics.kernels import InverseDynamics
from prr_dynamics_ros.core.robot.chain import Joint, Link, SerialChain, Transform
n = 14
joints = [Joint(f'j{{i}}', 'revolute', [0.0, 0.3 * (i % 2), 1.0],
                Link(1.0 + i, [0.1, 0.0, 0.05], np.eye(3) * 0.1),
                origin=Transform(np.eye(3), [0.0, 0.1, 0.2])) for i in range(n)]
chain = SerialChain(joints, [0.0, 0.0, -9.81])
fast, slow = InverseDynamics(chain, compiled=True), InverseDynamics(chain, compiled=False)
q, qd, qdd = (np.random.default_rng(k).uniform(-2, 2, (40, n)) for k in range(3))
threading.stack_size(64 * 1024)
done = []
thread = threading.Thread(target=lambda: done.append(fast(q, qd, qdd)))
thread.start()
thread.join()
assert np.allclose(done[0].torque, slow(q, qd, qdd).torque, rtol=1e-10, atol=1e-9)
print('ok')
'''


def test_a_long_chain_batch_in_a_small_thread_stack():
    # The batch's per-block work arrays ((outputs + 1) x 32 doubles: 100 kB for 14 joints)
    # are on the heap, not the thread's stack: a 64 KiB thread stack runs it.
    result = subprocess.run([sys.executable, '-c', LONG_CHAIN_IN_A_SMALL_STACK.format(
        repo=str(REPO))], capture_output=True, text=True, timeout=600,
        env=dict(os.environ, **{compiled.COMPILE_ENV: '1'}))
    assert result.returncode == 0 and result.stdout.strip() == 'ok', result.stderr


def test_threads_do_not_change_the_batch(monkeypatch):
    fast = InverseDynamics(load_robot().chain, compiled=True)
    q, qd, qdd = random_states(3 * CHUNK + 5, seed=12)
    monkeypatch.setenv(THREADS_ENV, '1')
    one = fast(q, qd, qdd)
    monkeypatch.setenv(THREADS_ENV, '3')
    assert_same(fast(q, qd, qdd), one, rtol=0)


@pytest.mark.parametrize('compiled_', [True, False])
def test_batch_into_a_reused_buffer(compiled_):
    params = dict(DEFAULTS, viscous=[0.3, 0.2, 0.1], coulomb=[1.0, 0.5, 0.25])
    dynamics = InverseDynamics(load_robot(config_of(params)).chain, compiled=compiled_)
    q, qd, qdd = random_states(CHUNK + 9, seed=21)
    qd[:5] = 0.0  # sign(0) = 0: no Coulomb friction at rest
    buffer = dynamics.buffer(CHUNK + 20)
    expected = dynamics(q, qd, qdd)
    for _ in range(2):  # the second call overwrites the first's results in place
        got = dynamics(q, qd, qdd, out=buffer)
        assert_same(got, expected, rtol=0)
        for name in FIELDS:
            assert np.shares_memory(getattr(got, name), buffer), name
    np.testing.assert_array_equal(expected.friction[:5], 0.0)
    for wrong in (np.empty((CHUNK, dynamics.width)), np.empty((CHUNK + 9, dynamics.width + 1)),
                  np.empty((dynamics.width, CHUNK + 9)).T, buffer.astype(np.float32)):
        with pytest.raises(ValueError, match='InverseDynamics.buffer'):
            dynamics(q, qd, qdd, out=wrong)


def test_large_angles_and_nan_take_libm_sine_and_cosine():
    # Beyond SINCOS_LIMIT the kernels' own reduction would be inexact: those samples
    # (and NaN ones) are redone with libm's sin and cos, in the batch and in one sample.
    chain = panda().chain
    fast, slow = InverseDynamics(chain, compiled=True), InverseDynamics(chain, compiled=False)
    rng = np.random.default_rng(3)
    q, qd, qdd = (rng.uniform(-3, 3, (200, chain.dof)) for _ in range(3))
    q[7, 2] = 3.0e6
    q[40, 0] = -compiled.SINCOS_LIMIT * 1.5
    q[41, 0] = compiled.SINCOS_LIMIT  # still the kernels' own, exactly at the limit
    q[99, 4] = np.nan
    got = fast(q, qd, qdd)
    finite = np.isfinite(q).all(axis=1)
    assert_same(SimpleNamespace(**{f: getattr(got, f)[finite] for f in FIELDS}),
                slow(q[finite], qd[finite], qdd[finite]))
    assert np.isnan(got.torque[99]).all()
    for k in (7, 40, 41, 42):
        one = fast(q[k], qd[k], qdd[k])
        assert_same(one, SimpleNamespace(**{f: getattr(got, f)[k] for f in FIELDS}), rtol=0)
        assert_same(one, slow(q[k], qd[k], qdd[k]))


SINCOS_TEST = compiled.SINCOS + '''
void both(int64_t count, const double *x, double *s, double *c)
{
    for (int64_t k = 0; k < count; k++) {
        sincos_k(x[k], s + k, c + k);
    }
}
'''


def test_sincos_within_one_ulp_of_libm(monkeypatch, tmp_path):
    import ctypes

    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    path, built = cache.library('sincos', 'test', SINCOS_TEST, ['cc'],
                                ('-O3', *compiled.FLAGS, *compiled.NATIVE))
    both = ctypes.CDLL(str(path)).both
    both.argtypes = (ctypes.c_int64,) + (ctypes.c_void_p,) * 3
    rng = np.random.default_rng(8)
    x = np.concatenate([rng.uniform(-bound, bound, 200_000)
                        for bound in (1.0, 4.0, 100.0, compiled.SINCOS_LIMIT)]
                       + [np.arange(-64, 65) * (np.pi / 4), [0.0, -0.0, 5e-324, 1e-300]])
    s, c = np.empty_like(x), np.empty_like(x)
    both(len(x), x.ctypes.data, s.ctypes.data, c.ctypes.data)
    for got, function in ((s, math.sin), (c, math.cos)):
        expected = np.array([function(v) for v in x])
        ulps = np.abs(got - expected) / np.spacing(np.abs(expected))
        assert ulps.max() <= 1.0


@pytest.mark.parametrize('compiled_', [True, False])
def test_one_sample_from_any_array_like_and_as_values(compiled_):
    # The compiled call's fast path takes three C-ordered float64 vectors; lists,
    # strided views and integer arrays take the general path, to the same results.
    dynamics = InverseDynamics(panda().chain, compiled=compiled_)
    rng = np.random.default_rng(17)
    q, qd, qdd = rng.uniform(-3, 3, (3, 7))
    expected = dynamics(q, qd, qdd)
    assert isinstance(expected.torque, np.ndarray) and expected.mass_matrix.shape == (7, 7)
    wide = np.stack([q, qd, qdd], axis=1)  # columns: strided vectors
    variants = [(q.tolist(), qd.tolist(), qdd.tolist()), tuple(wide.T),
                (q, qd, np.zeros(7, dtype=int))]
    for k, args in enumerate(variants):
        got = dynamics(*args)
        reference = expected if k < 2 else dynamics(q, qd, np.zeros(7))
        assert_same(got, reference, rtol=0)
    values = dynamics.values(q.tolist(), qd.tolist(), qdd.tolist())
    assert isinstance(values, list) and all(type(v) is float for v in values)
    np.testing.assert_array_equal(values, np.concatenate([np.ravel(f) for f in expected]))
    with pytest.raises(ValueError, match='shape'):
        dynamics(q[:6], qd[:6], qdd[:6])


def kalman_run(setting: str, monkeypatch, measured: bool) -> list:
    from prr_dynamics_ros.core.estimation.live import FloatKalman

    monkeypatch.setenv(compiled.COMPILE_ENV, setting)
    estimator = FloatKalman([1e-4, 2e-5, 1e-6], [0.01, 0.02, 0.03], [1e4, 1e3, 1e5])
    assert (estimator._step is not None) == (setting == '1')
    rng = np.random.default_rng(6)
    stamps = np.cumsum(rng.integers(900_000, 1_100_000, 3000))
    stamps[1500:] += 10**8  # a long step: the state re-seeds
    stamps[2000:] += np.arange(1000) * 400_000  # the period drifts: new gains
    results = []
    for stamp in stamps:
        t = int(stamp) * 1e-9
        q = [math.sin(t), math.cos(2 * t), 0.1 * t]
        qd = [math.cos(t), -2 * math.sin(2 * t), 0.1] if measured else None
        results.append(estimator.update(int(stamp), q, qd))
    return results


@pytest.mark.parametrize('measured', [True, False])
def test_compiled_kalman_step_equals_the_python_loop(monkeypatch, measured):
    fast = kalman_run('1', monkeypatch, measured)
    slow = kalman_run('0', monkeypatch, measured)
    assert sum(r is not None for r in fast) > 2900
    assert fast == slow  # to the bit, None (warm-up) alike
    assert all(type(v) is float for r in fast if r is not None for part in r for v in part)


@pytest.mark.parametrize('observer', [True, False])
def test_compiled_effort_step_equals_the_python_forms(monkeypatch, observer):
    # The observer's update to the bit (the same operations in the same order), the
    # direct residual, and the tip wrench against numpy's solve of the damped least squares.
    from prr_dynamics_ros.core.effort.external import contact_wrench
    from prr_dynamics_ros.core.effort.observer import MomentumObserver

    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    model = panda()
    n = model.dof
    step = compiled.effort_step(n)
    assert step is not None
    python = MomentumObserver(n, gain=40.0)
    rng = np.random.default_rng(19)
    t = 0.0
    for k in range(400):
        q, qd, qdd = rng.uniform(-2, 2, (3, n))
        values = model.dynamics_values(q, qd, qdd)
        terms = [values[i * n:(i + 1) * n] for i in range(5)]
        mass = values[5 * n:]
        measured = [v + rng.normal(0, 0.5) for v in terms[0]]
        jacobian = model.jacobian(q, frame='local')
        step.inputs[:] = [*mass, *qd, *measured, *terms[2], *terms[3], *terms[4], *terms[0],
                          *jacobian.ravel()]
        h = float(rng.uniform(0.5e-3, 1.5e-3))
        t_next = t + h
        got = step(t_next - t, k == 0, observer, 40.0, 1e-3)
        if observer:
            expected = python.update(t_next, mass, qd, measured, terms[2], terms[3], terms[4])
            assert got[:n] == expected
        else:
            np.testing.assert_array_equal(got[:n], np.array(terms[0]) - measured)
        assert got[n + 6:] == [0.0] * (n + 1)   # no detector: no flag, none over
        np.testing.assert_allclose(got[n:n + 6], contact_wrench(jacobian, got[:n], 1e-3),
                                   rtol=1e-9, atol=1e-9)
        t = t_next


@pytest.mark.parametrize('method', ['observer', 'direct'])
def test_the_live_effort_stage_is_the_same_compiled(monkeypatch, method):
    # The node's effort stage with its compiled step and with the Python forms: the same
    # τ_ext to the bit, the same collision flags, the wrench to rounding; across a restart.
    from prr_dynamics_ros.core.effort.external import ExternalTorqueStage

    model = panda()
    n = model.dof
    stages = {}
    for setting in ('1', '0'):
        monkeypatch.setenv(compiled.COMPILE_ENV, setting)
        stages[setting] = ExternalTorqueStage(model, 'total', method, 50.0, [2.0] * n)
    assert stages['1'].compiled and not stages['0'].compiled
    rng = np.random.default_rng(23)
    stamp = 10**9
    for k in range(300):
        if k == 150:
            for stage in stages.values():
                stage.reset()
        stamp += int(rng.integers(800_000, 1_200_000))
        q, qd, qdd = rng.uniform(-2, 2, (3, n))
        values = model.dynamics_values(q, qd, qdd)
        terms = {name: values[i * n:(i + 1) * n] for i, name in enumerate(FIELDS[:5])}
        mass = values[5 * n:]
        effort = [v + rng.normal(0, 3.0) for v in terms['torque']]
        fast = stages['1'].update(stamp, q.tolist(), qd.tolist(), terms, mass, effort)
        slow = stages['0'].update(stamp, q.tolist(), qd.tolist(), terms, mass, effort)
        assert fast == slow
        assert stages['1'].colliding is stages['0'].colliding
        assert stages['1'].over == stages['0'].over
        assert stages['1'].filtered == stages['0'].filtered
        np.testing.assert_allclose(stages['1'].wrench, stages['0'].wrench, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize('filter_', [0.005, 0.0])
def test_compiled_collision_detector_equals_the_python_one(monkeypatch, filter_):
    # CollisionDetector.update's flags, joints over and filtered τ_ext, to the bit, in the
    # effort step: through rises and clears (exact periods, on the persistences' bounds, and
    # jittered ones), unwatched joints, restarts at gaps and resets.
    from prr_dynamics_ros.core.effort.collision import CollisionDetector

    monkeypatch.setenv(compiled.COMPILE_ENV, '1')
    n = 7
    detector = CollisionDetector([2.0, 0.0, 1.5, 3.0, 2.5, 0.0, 1.0], n, filter=filter_,
                                 duration=0.004, hold=0.02, settle=0.05, max_gap=0.1)
    step = compiled.effort_step(n)
    step.watch(*detector.settings_ns())
    assert step.filtered == []
    rng = np.random.default_rng(31)
    stamp, flags, over = 10**9, [], set()
    for k in range(6000):
        period = 1_000_000 if (k // 500) % 2 else int(rng.integers(800_000, 1_200_000))
        stamp += period + (150_000_000 if k % 1700 == 999 else 0)   # exact 1 ms, or jitter
        if k % 2500 == 1234:
            detector.reset()
            step.restart_collision()
        push = 4.0 if (k // 300) % 3 == 2 else 0.0
        tau = (rng.normal(0.0, 0.8, n) + push * rng.uniform(0.5, 1.5, n)).tolist()
        step.inputs[:] = [0.0] * (n * n + 5 * n) + tau + [0.0] * (6 * n)   # direct: τ − 0
        got = step(1e-3, k == 0, False, 50.0, 1e-3, stamp)
        assert got[:n] == tau
        flag = detector.update(stamp, tau)
        assert got[n + 6] == float(flag)
        assert [i for i in range(n) if got[n + 7 + i]] == detector.over
        assert step.filtered == detector.filtered
        flags.append(flag)
        over.update(detector.over)
    changes = np.count_nonzero(np.diff(np.array(flags, dtype=int)))
    assert changes >= 8 and 0.1 < np.mean(flags) < 0.9 and over == {0, 2, 3, 4, 6}
