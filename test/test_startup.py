"""
What the default paths of ``process_bag`` and of the node import: nothing known to be slow.

Each runs as a user runs it, the installed executable, with Python's own
import profiling on (``PYTHONPROFILEIMPORTTIME=1``, one stderr line per module
imported, by this process or a forked worker).  The modules listed in
:data:`SLOW` may be loaded only when an option asks for them; a run with such
an option shows that the profile sees them.  The start-up times themselves are
figures of ``benchmarks/bench_startup.py``, not of these tests.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from bag_tools import joint_state, MODEL_NAMES, ORDER, serialize, trajectory, write_bag
from node_harness import joint_state as ros_joint_state
from node_harness import Peer, ros_env, sample, stamp_ns, start_node
import pytest

#: Modules that take a tenth of a second or more to import, and why they are not needed.
SLOW = {
    'scipy.signal': 'pulls in scipy.stats (about 1 s); the estimator uses numpy.fft',
    'scipy.stats': 'not used',
    'scipy.interpolate': 'not used',
    'scipy.optimize': 'not used',
    'scipy.sparse': 'not used',
    'matplotlib': 'plotting: --plot, plot_dynamics',
    'pyarrow': 'Parquet: --parquet',
    'dask': '--scheduler',
    'distributed': '--scheduler',
    'sympy': 'the symbolic tool',
    'pandas': 'not used',
    'tqdm': 'the progress bar, on a terminal only',
    'numba': 'not used (the kernels are C)',
    'cvxpy': 'identification only',
    'rosbags.typesys.stores.ros2_jazzy': 'every Jazzy type (60 ms): the bags\' own definitions do',
}


def imported(profile: str) -> set[str]:
    """Return the modules named in the PYTHONPROFILEIMPORTTIME lines of ``profile``."""
    return {line.rsplit('|', 1)[1].strip() for line in profile.splitlines()
            if line.startswith('import time:') and '|' in line
            and not line.rstrip().endswith('imported package')}


def slow_ones(modules: set[str], allowed: tuple[str, ...] = ()) -> dict[str, str]:
    """Return the modules of :data:`SLOW` (themselves or a submodule) among ``modules``."""
    return {root: reason for root, reason in SLOW.items() if root not in allowed
            and any(name == root or name.startswith(root + '.') for name in modules)}


def run_profiled(colcon_install, name: str, *args: object) -> tuple[set[str], str]:
    """Run installed ``name`` with import profiling; return the modules and its stdout."""
    env = {**ros_env(colcon_install), 'PYTHONPROFILEIMPORTTIME': '1'}
    result = subprocess.run([str(colcon_install.executable(name)), *map(str, args)], env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    return imported(result.stderr), result.stdout


@pytest.fixture(scope='module')
def one_second_bag(tmp_path_factory) -> Path:
    """Write a 1 s, 1 kHz JointState bag of positions, velocities and efforts (the usual)."""
    samples = trajectory(1.0)
    names = [MODEL_NAMES[i] for i in ORDER]
    messages = [(int(stamp), serialize(joint_state(int(stamp), names, q[ORDER], qd[ORDER],
                                                   effort=qd[ORDER])))
                for stamp, q, qd in zip(samples.stamp_ns, samples.q, samples.qd)]
    return write_bag(tmp_path_factory.mktemp('startup') / 'one_second', 'mcap',
                     {'/joint_states': ('sensor_msgs/msg/JointState', messages)})


def test_process_bag_default_path_imports_nothing_slow(colcon_install, one_second_bag,
                                                       tmp_path):
    modules, out = run_profiled(colcon_install, 'process_bag', one_second_bag,
                                tmp_path / 'out')
    assert 'external torque for 1000' in out   # the whole default pipeline ran
    assert {'numpy', 'rosbags.highlevel', 'prr_dynamics_ros.core.estimation.offline'} <= modules
    assert slow_ones(modules) == {}
    assert not any(name.startswith('scipy') for name in modules)
    help_modules, _ = run_profiled(colcon_install, 'process_bag', '--help')
    assert slow_ones(help_modules) == {}
    assert 'prr_dynamics_ros.tools.fleet' not in help_modules


def test_an_option_loads_its_module_and_the_profile_sees_it(colcon_install, one_second_bag,
                                                            tmp_path):
    """--plot and --parquet import matplotlib and pyarrow: the check above can fail."""
    modules, _ = run_profiled(colcon_install, 'process_bag', one_second_bag, tmp_path / 'out',
                              '--plot', tmp_path / 'terms.png', '--parquet',
                              tmp_path / 'table.parquet')
    assert set(slow_ones(modules)) >= {'matplotlib', 'pyarrow'}
    assert slow_ones(modules, allowed=('matplotlib', 'pyarrow')) == {}


@pytest.mark.parametrize('jobs', ['1', '2'])
def test_many_bags_import_nothing_slow_but_what_parquet_asks_for(colcon_install,
                                                                 one_second_bag, tmp_path,
                                                                 jobs):
    """Two bags: with --jobs 2 one in each forked worker, whose imports are profiled too."""
    for name in ('first', 'second'):
        shutil.copytree(one_second_bag, tmp_path / 'in' / name)
    modules, _ = run_profiled(colcon_install, 'process_bag', tmp_path / 'in',
                              '--output-dir', tmp_path / 'a', '--jobs', jobs)
    assert 'prr_dynamics_ros.tools.fleet' in modules
    assert slow_ones(modules) == {}
    modules, _ = run_profiled(colcon_install, 'process_bag', tmp_path / 'in',
                              '--output-dir', tmp_path / 'b', '--jobs', jobs, '--parquet')
    assert set(slow_ones(modules)) == {'pyarrow'}


def test_node_default_path_imports_nothing_slow(colcon_install, context, processes, peers,
                                                tmp_path):
    """The node with its defaults (the PRR, the Kalman filter), through its first outputs."""
    node = start_node(colcon_install, processes, tmp_path,
                      env={'PYTHONPROFILEIMPORTTIME': '1'})
    peer = Peer(context, 'joint_states', '/inverse_dynamics')
    peers.append(peer)
    peer.wait_connected()
    k0 = peer.prime(MODEL_NAMES, 0)
    messages = [ros_joint_state(sample(k)[0], MODEL_NAMES, sample(k)[1], sample(k)[2])
                for k in range(k0, 200)]
    peer.send(messages, [stamp_ns(m) for m in messages])
    assert node.stop() == 0
    log = node.output()
    assert '(estimator kalman' in log
    modules = imported(log)
    assert {'rclpy', 'numpy', 'prr_dynamics_ros.core.live'} <= modules
    assert slow_ones(modules) == {}
