"""
Shared pieces of the dynamics benchmarks: states, timings, the Pinocchio-per-sample baseline.

The batch and Pinocchio runs alternate, round by round, and the best round of
each counts, so that a load change on a shared machine hits both.
"""

import hashlib
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

#: The baseline, named as every table says it: mostly Python call overhead, not
#: Pinocchio's C++ algorithms.
BASELINE = 'Pinocchio called once per sample from Python'

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))


def digest(output: Path) -> str:
    """Return a hash of every file under ``output`` (names and bytes), markers excepted."""
    hasher = hashlib.sha256()
    for path in sorted(p for p in output.rglob('*') if p.is_file()):
        if not path.name.endswith('.complete'):
            hasher.update(str(path.relative_to(output)).encode())
            hasher.update(path.read_bytes())
    return hasher.hexdigest()


def machine() -> str:
    """Describe the machine and its current load."""
    return (f'machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
            f'Python {platform.python_version()}, numpy {np.__version__}; '
            f'load average {os.getloadavg()[0]:.2f}')


def states(count: int, n: int, seed: int = 0):
    """Return random (q, qd, qdd) of shape (count, n), uniform in [-3, 3]."""
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-3, 3, (count, n)) for _ in range(3))


def time_batch(model, q, qd, qdd) -> float:
    """Return the wall time [s] of one batch ``inverse_dynamics`` call."""
    start = time.perf_counter()
    model.inverse_dynamics(q, qd, qdd)
    return time.perf_counter() - start


def time_pinocchio(pmodel, configurations, qd, qdd) -> float:
    """Return the wall time [s] of rnea + crba + gravity + nonLinearEffects, per sample."""
    import pinocchio as pin

    data = pmodel.createData()
    start = time.perf_counter()
    for k, qk in enumerate(configurations):
        pin.rnea(pmodel, data, qk, qd[k], qdd[k])
        pin.crba(pmodel, data, qk)
        pin.computeGeneralizedGravity(pmodel, data, qk)
        pin.nonLinearEffects(pmodel, data, qk, qd[k])
    return time.perf_counter() - start


def single_latencies(dynamics, calls: int) -> list[float]:
    """Return per-call latencies [s] of single-sample ``dynamics(q, qd, qdd)``."""
    q, qd, qdd = states(calls, dynamics.chain.dof, seed=1)
    latencies = []
    for k in range(calls):
        args = (q[k], qd[k], qdd[k])
        start = time.perf_counter()
        dynamics(*args)
        latencies.append(time.perf_counter() - start)
    return latencies


def peak_rate(size: int = 1 << 24, repeats: int = 5) -> float:
    """Return this machine's numpy multiply-add rate [operations/s] over large arrays."""
    rng = np.random.default_rng(2)
    a, b, c = (rng.uniform(size=size) for _ in range(3))
    out = np.empty(size)
    best = float('inf')
    for _ in range(repeats):
        start = time.perf_counter()
        np.multiply(a, b, out=out)
        np.add(out, c, out=out)
        best = min(best, time.perf_counter() - start)
    return 2 * size / best


def one_joint_model():
    """Return a Pinocchio model of one revolute joint: its calls cost about the Python overhead."""
    import pinocchio as pin

    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), 'joint')
    model.appendBodyToJoint(joint, pin.Inertia.Random(), pin.SE3.Identity())
    return model


def time_calls(dynamics, q, qd, qdd, out=None) -> float:
    """Return the wall time [s] of one batch call of ``dynamics`` (into ``out``, if given)."""
    start = time.perf_counter()
    dynamics(q, qd, qdd, out=out)
    return time.perf_counter() - start


def time_threads(dynamics, threads: int, q, qd, qdd, out=None) -> float:
    """Return :func:`time_calls` with the compiled batch in ``threads`` threads."""
    from prr_dynamics_ros.core.dynamics.kernels import THREADS_ENV

    os.environ[THREADS_ENV] = str(threads)
    try:
        return time_calls(dynamics, q, qd, qdd, out)
    finally:
        del os.environ[THREADS_ENV]


def compare(model, pmodel, samples: int, pinocchio_samples: int, repeats: int,
            targets: tuple[float, float],
            configuration: Callable = lambda pmodel, q: q) -> None:
    """
    Print the compiled and numpy kernels against Pinocchio per sample, on the same states.

    ``targets``: the single-sample median [µs] and the batch / Pinocchio ratio aimed at.
    The numpy kernels (``PRR_DYNAMICS_COMPILE=0``'s path) are the in-run baseline of
    the compiled ones; the compiled batch runs in its threads (one per core) and in one.
    """
    from prr_dynamics_ros.core.dynamics.kernels import batch_threads, InverseDynamics

    fast = InverseDynamics(model.chain)
    slow = InverseDynamics(model.chain, compiled=False)
    q, qd, qdd = states(samples, model.dof)
    count = min(pinocchio_samples, samples)
    configurations = [configuration(pmodel, qk) for qk in q[:count]]
    small = one_joint_model()
    small_q = [qk[:1] for qk in q[:count]]
    peak = peak_rate()
    threads = batch_threads() if fast.compiled else 1
    buffer = fast.buffer(samples)
    # Fresh output arrays (each call allocates, and the kernel's first writes page
    # them in) and one reused buffer (out=, as a chunked caller does), each in the
    # batch's threads and in one, interleaved round by round with the baselines.
    variants = {('fresh output', threads): None, ('reused buffer, out=', threads): buffer}
    if threads > 1:
        variants.update({('fresh output', 1): None, ('reused buffer, out=', 1): buffer})
    best = dict.fromkeys(variants, float('inf'))
    slow_batch = pin_time = small_time = float('inf')
    for _ in range(repeats):
        for key, out in variants.items():
            best[key] = min(best[key], time_threads(fast, key[1], q, qd, qdd, out))
        slow_batch = min(slow_batch, time_calls(slow, q, qd, qdd))
        pin_time = min(pin_time, time_pinocchio(pmodel, configurations, qd, qdd))
        small_time = min(small_time, time_pinocchio(small, small_q, qd[:, :1], qdd[:, :1]))
    single = single_latencies(fast, 20_000)
    slow_single = single_latencies(slow, 20_000)
    pin_rate = count / pin_time
    operations = fast.operations
    kind = 'compiled (C)' if fast.compiled else 'NOT compiled (no C compiler)'
    print(f'  {operations} operations per sample; kernels {kind}; machine peak '
          f'(numpy multiply-add over 2^24 elements) {peak / 1e9:.2f} Gop/s')
    print(f'  {BASELINE}, rnea + crba + computeGeneralizedGravity + nonLinearEffects '
          f'({count} samples, best of {repeats}): {pin_rate:,.0f} samples/s '
          f'({1e6 / pin_rate:.3f} µs/sample)')
    print(f'    the same four calls on a one-joint model, about the Python call overhead: '
          f'{1e6 * small_time / count:.3f} µs/sample')
    rows = [(f'batch, compiled, {kind_}', seconds, used)
            for (kind_, used), seconds in best.items()]
    rows.append(('batch, numpy kernels, fresh output', slow_batch, 1))
    for label, seconds, used in rows:
        rate = samples / seconds
        print(f'  {label} ({used} thread{"s" if used > 1 else ""}, {samples} samples, best of '
              f'{repeats}): {1e6 / rate:.3f} µs/sample, {rate * operations / 1e9:.2f} Gop/s '
              f'= {rate * operations / peak:.2f}x peak; / Pinocchio loop {rate / pin_rate:.1f}x')
    batch = best['fresh output', threads]
    reused = best['reused buffer, out=', threads]
    print(f'  ratio batch compiled / {BASELINE}: fresh output {samples / batch / pin_rate:.1f}x, '
          f'reused buffer {samples / reused / pin_rate:.1f}x  (target >= {targets[1]:g}x); '
          f'compiled / numpy kernels {slow_batch / batch:.1f}x')
    median, slow_median = statistics.median(single), statistics.median(slow_single)
    print(f'  single-sample inverse_dynamics, compiled: median {median * 1e6:.1f} µs, '
          f'p99 {np.percentile(single, 99) * 1e6:.1f} µs  (target median <= {targets[0]:g} µs)')
    print(f'  single-sample inverse_dynamics, numpy kernels: median {slow_median * 1e6:.1f} µs, '
          f'p99 {np.percentile(slow_single, 99) * 1e6:.1f} µs; compiled faster '
          f'{slow_median / median:.1f}x; Pinocchio\'s four calls {1e6 / pin_rate:.1f} µs')


STARTUP_CHILD = """
import sys, time
start = time.perf_counter()
sys.path.insert(0, {root!r})
sys.path.insert(0, {test!r})
import prr_dynamics_ros.tools.process_bag  # what the node and process_bag import (scipy too)
{load}
model.inverse_dynamics(*[[0.1] * model.dof] * 3)  # the first output
print(time.perf_counter() - start, model.compiled)
"""


def report_starts(what: str, run: Callable[[str], float], runs: int) -> None:
    """
    Print the start-up figures of ``what``: compiling, then numpy and cached starts.

    ``run(setting)`` starts a fresh process with ``PRR_DYNAMICS_COMPILE=setting``
    and returns its time [s]; the first, on an empty cache, compiles; then
    ``runs`` numpy and cached starts, interleaved, and their medians.
    """
    first = run('1')
    numpy_runs, cached_runs = [], []
    for _ in range(runs):
        numpy_runs.append(run('0'))
        cached_runs.append(run('1'))
    base, cached = statistics.median(numpy_runs), statistics.median(cached_runs)
    print(f'  {what} (median of {runs}, interleaved): numpy kernels {base:.2f} s; first start, '
          f'compiling {first:.2f} s; later starts, from the cache {cached:.2f} s (min '
          f'{min(cached_runs):.2f}, max {max(cached_runs):.2f}): the cache adds '
          f'{cached - base:+.2f} s  (target <= 0.5 s)')


def startup(load: str, label: str, runs: int = 5) -> None:
    """
    Print what a fresh process spends to import process_bag and load a robot.

    With the numpy kernels, then compiled on an empty cache directory of its
    own (the first start compiles) and again from that cache (later starts
    load the machine code): ``runs`` times each, numpy and cached starts
    interleaved, and their medians.  ``load``: Python statements that set ``model``.
    """
    import subprocess
    import tempfile

    code = STARTUP_CHILD.format(root=str(ROOT), test=str(ROOT / 'test'), load=load)

    def start(setting: str, env: dict) -> float:
        out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                             check=True, env=dict(env, PRR_DYNAMICS_COMPILE=setting)).stdout
        return float(out.split()[0])

    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, PRR_DYNAMICS_CACHE_DIR=cache)
        report_starts(f'import process_bag + {label} in a fresh process',
                      lambda setting: start(setting, env), runs)


def command_startup(robot_args: list[str], joint_names: list[str], runs: int = 5) -> None:
    """
    Print what the whole ``process_bag`` command over a 1 s bag costs, numpy vs cached kernels.

    The command as a user runs it (``python -m prr_dynamics_ros.tools.process_bag
    BAG OUT --quiet`` plus ``robot_args``), timed by this process from the
    child's start to its exit: the interpreter, the imports (scipy for the
    estimator; ctypes and the kernels' library when compiled), the
    robot, 1000 samples and the output bag.  First on an empty cache
    directory (the start that compiles), then ``runs`` times each with the
    numpy kernels and from that cache, interleaved; medians.
    """
    import subprocess
    import tempfile

    from bag_tools import joint_state, serialize, write_bag

    t = np.arange(1000) * 1e-3
    positions = 0.3 * np.sin(2 * np.pi * np.outer(t, np.linspace(0.5, 1.0, len(joint_names))))
    messages = [(int(1e9 + k * 1e6), serialize(joint_state(int(1e9 + k * 1e6), joint_names, q)))
                for k, q in enumerate(positions)]
    with tempfile.TemporaryDirectory() as directory:
        directory = Path(directory)
        bag = write_bag(directory / 'one_second', 'mcap',
                        {'/joint_states': ('sensor_msgs/msg/JointState', messages)})
        env = dict(os.environ, PRR_DYNAMICS_CACHE_DIR=str(directory / 'cache'),
                   PYTHONPATH=str(ROOT))
        count = iter(range(10 ** 6))

        def run(setting: str) -> float:
            command = [sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag', str(bag),
                       str(directory / f'out{next(count)}'), '--quiet', *robot_args]
            began = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True,
                           env=dict(env, PRR_DYNAMICS_COMPILE=setting))
            return time.perf_counter() - began

        report_starts('the process_bag command over a 1 s bag, start to exit', run, runs)
