"""
Many bags at once (tools/fleet.py): serial, a process pool and a Dask cluster agree.

The outputs are checked against the single-bag :func:`process` run in this
process (bytes of every file), the Parquet dataset against the output bags'
messages read with rosbags, and interruption and resumption on a real child
process.  The pool's workers are forked (the command line) or spawned (a
threaded client), and a Dask worker builds a robot once and again only when
its file changes: all give the single-bag outputs.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from bag_tools import (JOINT_STATE, long_trajectory_bag, MODEL_NAMES, ORDER, read_bag, REPO,
                       run_on_terminal, stamp_ns, trajectory, trajectory_messages, tree_hash,
                       write_bag)
import numpy as np
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.io import bags
from prr_dynamics_ros.schema import force_unit, MOTION_UNITS, published_terms
from prr_dynamics_ros.tools import fleet
from prr_dynamics_ros.tools.bag_processing import process
import pytest

MODEL = load_robot()
TERMS = published_terms(MODEL)
GOOD = ['run0', 'run1', 'run2', 'run3', 'run4', 'run5', 'run6']


def _env(path: Path = REPO) -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=f'{path}{os.pathsep}{REPO / "test"}')


def _fleet(*args, path: Path = REPO) -> subprocess.CompletedProcess:
    """Run ``python -m prr_dynamics_ros.tools.process_bag`` with ``args`` (--output-dir)."""
    return subprocess.run([sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag',
                           *map(str, args)], env=_env(path), cwd=path, capture_output=True,
                          text=True, timeout=120)


def _rows(stdout: str) -> dict[str, list[str]]:
    """Return bag -> [samples, dropped, time..., status...] of the summary table."""
    lines = stdout.splitlines()
    assert lines[0].split() == ['bag', 'samples', 'dropped', 'time', 'status']
    return {line.split()[0]: line.split()[1:] for line in lines[1:-1]}


def _ros1_bag(path: Path, seconds: float) -> Path:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import get_typestore, Stores
    noetic = get_typestore(Stores.ROS1_NOETIC)
    types = noetic.types
    samples = trajectory(seconds)
    names = [MODEL_NAMES[i] for i in ORDER]
    with Writer(path) as writer:
        connection = writer.add_connection('/joint_states', JOINT_STATE, typestore=noetic)
        for k, stamp in enumerate(samples.stamp_ns.tolist()):
            header = types['std_msgs/msg/Header'](
                seq=k, stamp=types['builtin_interfaces/msg/Time'](sec=stamp // 10**9,
                                                                  nanosec=stamp % 10**9),
                frame_id='world')
            message = types[JOINT_STATE](header=header, name=names,
                                         position=samples.q[k, ORDER],
                                         velocity=samples.qd[k, ORDER], effort=np.zeros(0))
            writer.write(connection, stamp, noetic.serialize_ros1(message, JOINT_STATE))
    return path


@pytest.fixture(scope='module')
def inputs(tmp_path_factory):
    """
    Return the input root: 8 bags in two directories, one of them truncated.

    a/run0..run3: mcap bags of different lengths; b/run4: sqlite3; b/run5.mcap:
    a bare mcap file; b/run6.bag: ROS 1; b/bad: an mcap bag cut inside its header (one cut
    in half is read up to its last complete record: test_recovery.py).
    """
    root = tmp_path_factory.mktemp('inputs')
    (root / 'a').mkdir()
    (root / 'b').mkdir()
    for k in range(4):
        write_bag(root / 'a' / f'run{k}', 'mcap', {'/joint_states': (
            JOINT_STATE, trajectory_messages(trajectory(0.2 + 0.05 * k)))})
    write_bag(root / 'b' / 'run4', 'sqlite3', {'/joint_states': (
        JOINT_STATE, trajectory_messages(trajectory(0.3), velocity=False))})
    bare = write_bag(root / 'tmp5', 'mcap', {'/joint_states': (
        JOINT_STATE, trajectory_messages(trajectory(0.25)))})
    shutil.move(bare / 'tmp5.mcap', root / 'b' / 'run5.mcap')
    shutil.rmtree(bare)
    _ros1_bag(root / 'b' / 'run6.bag', 0.15)
    shutil.copytree(root / 'a' / 'run0', root / 'b' / 'bad')
    data = root / 'b' / 'bad' / 'run0.mcap'
    data.write_bytes(data.read_bytes()[:20])
    return root


def _source(inputs: Path, name: str) -> Path:
    return {'run4': inputs / 'b' / 'run4', 'run5': inputs / 'b' / 'run5.mcap',
            'run6': inputs / 'b' / 'run6.bag'}.get(name, inputs / 'a' / name)


@pytest.fixture(scope='module')
def reference(inputs, tmp_path_factory):
    """Return name -> (tree hash of the single-bag output, its CSV bytes)."""
    root = tmp_path_factory.mktemp('reference')
    result = {}
    for name in GOOD:
        stream = io.StringIO(newline='')
        process(_source(inputs, name), root / name, MODEL, csv=stream)
        result[name] = (tree_hash(root / name), stream.getvalue().encode())
    return result


@pytest.fixture(scope='module')
def cluster():
    """Start a Dask LocalCluster of 2 worker processes; return its scheduler address."""
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                      dashboard_address=None) as local:
        yield local.scheduler_address


@pytest.fixture(scope='module')
def runs(inputs, tmp_path_factory, cluster):
    """Run the 8 bags with --jobs 1, --jobs 2 and on the cluster; return name -> (dir, result)."""
    root = tmp_path_factory.mktemp('runs')
    common = [inputs, '--parquet', '--csv']
    return {kind: (root / kind, _fleet(*common, '--output-dir', root / kind, *extra))
            for kind, extra in [('jobs1', ['--jobs', '1']), ('jobs2', ['--jobs', '2']),
                                ('dask', ['--scheduler', cluster])]}


def _entries(directory: Path) -> list[str]:
    return sorted(str(p.relative_to(directory)) for p in directory.rglob('*'))


@pytest.mark.parametrize('kind', ['jobs1', 'jobs2', 'dask'])
def test_every_good_bag_done_and_the_bad_one_reported(runs, reference, kind):
    directory, result = runs[kind]
    assert result.returncode == 1, result.stderr
    rows = _rows(result.stdout)
    assert sorted(rows) == sorted([*GOOD, 'bad'])
    assert rows['bad'][:2] == ['0', '0'] and rows['bad'][4] == 'failed:'
    assert 'cannot read bag' in ' '.join(rows['bad'])
    samples = {'run0': 200, 'run1': 250, 'run2': 300, 'run3': 350, 'run4': 300, 'run5': 250,
               'run6': 150}
    for name in GOOD:
        assert rows[name][0] == str(samples[name]) and rows[name][-1] == 'done', rows[name]
    assert result.stdout.splitlines()[-1].startswith('process_bag: 8 bags: 7 done, 0 skipped, '
                                                     '1 failed; 1800 samples -> ')
    errors = result.stderr.strip().splitlines()
    assert len(errors) == 1 and errors[0].startswith('process_bag: error: bad: cannot read bag')
    # Exactly the outputs, markers and partitions: nothing for the bad bag, no temporaries.
    expected = ['dynamics.parquet']
    for name in GOOD:
        expected += [name, f'.{name}.complete', f'{name}.csv', f'dynamics.parquet/bag={name}',
                     f'dynamics.parquet/bag={name}/part-0.parquet',
                     *(f'{name}/{p.name}' for p in (directory / name).iterdir())]
    assert _entries(directory) == sorted(expected)
    for name in GOOD:
        assert sorted(p.name for p in (directory / name).iterdir()) == [
            'metadata.yaml', f'{name}.mcap']
        assert tree_hash(directory / name) == reference[name][0], name
        assert (directory / f'{name}.csv').read_bytes() == reference[name][1], name


def test_parquet_is_identical_across_runners(runs):
    for name in GOOD:
        parts = {kind: (directory / 'dynamics.parquet' / f'bag={name}' / 'part-0.parquet'
                        ).read_bytes() for kind, (directory, _) in runs.items()}
        assert parts['jobs1'] == parts['jobs2'] == parts['dask'], name


def test_parquet_against_the_output_bags(runs):
    import pandas as pd
    import pyarrow.dataset as ds
    directory = runs['jobs2'][0]
    dataset = ds.dataset(directory / 'dynamics.parquet', format='parquet', partitioning='hive')
    table = dataset.to_table()
    frame = pd.read_parquet(directory / 'dynamics.parquet')
    assert len(frame) == table.num_rows == 1800
    assert sorted(frame['bag'].unique()) == GOOD
    columns = ['time', 'stamp_ns', *(f'{quantity}.{joint}' for quantity in
                                     ('q', 'qd', 'qdd', *TERMS) for joint in MODEL_NAMES)]
    assert list(frame.columns) == [*columns, 'bag']
    types = {joint.name: joint.type for joint in MODEL.chain.joints}
    schema = dataset.schema
    for joint in MODEL_NAMES:
        for k, quantity in enumerate(('q', 'qd', 'qdd')):
            field = schema.field(f'{quantity}.{joint}')
            assert field.metadata[b'unit'].decode() == MOTION_UNITS[types[joint]][k]
        for term in TERMS:
            unit = schema.field(f'{term}.{joint}').metadata[b'unit'].decode()
            assert unit == force_unit(types[joint])
    for name in GOOD:
        rows = frame[frame['bag'] == name]
        topics = read_bag(directory / name)
        torque = topics['/inverse_dynamics/torque']
        assert len(rows) == len(torque)
        stamps = [stamp_ns(m) for _, _, m in torque]
        assert rows['stamp_ns'].tolist() == stamps
        np.testing.assert_allclose(rows['time'], np.array(stamps) * 1e-9, rtol=1e-15, atol=0)
        for term in TERMS:
            effort = np.array([m.effort for _, _, m in topics[f'/inverse_dynamics/{term}']])
            np.testing.assert_array_equal(rows[[f'{term}.{j}' for j in MODEL_NAMES]], effort)
        q = np.array([m.position for _, _, m in torque])
        qd = np.array([m.velocity for _, _, m in torque])
        np.testing.assert_array_equal(rows[[f'q.{j}' for j in MODEL_NAMES]], q)
        np.testing.assert_array_equal(rows[[f'qd.{j}' for j in MODEL_NAMES]], qd)
        # q̈ is the one the bag's inertia term was computed with: B(q)·q̈
        qdd = rows[[f'qdd.{j}' for j in MODEL_NAMES]].to_numpy()
        inertia = np.array([m.effort for _, _, m in topics['/inverse_dynamics/inertia']])
        mass = MODEL.inverse_dynamics(q, qd, qdd).mass_matrix
        np.testing.assert_allclose(np.einsum('kij,kj->ki', mass, qdd), inertia, rtol=0,
                                   atol=1e-9 * np.abs(inertia).max())


def test_single_bag_parquet_equals_the_fleet_partition(tmp_path, inputs, runs):
    """``process_bag INPUT OUTPUT --parquet FILE`` writes the table the fleet writes per bag."""
    table = tmp_path / 'run0.parquet'
    result = subprocess.run([sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag',
                             str(inputs / 'a' / 'run0'), str(tmp_path / 'run0'), '--parquet',
                             str(table), '--quiet'], env=_env(), capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    reference = runs['jobs1'][0]
    part = reference / 'dynamics.parquet' / 'bag=run0' / 'part-0.parquet'
    assert table.read_bytes() == part.read_bytes()
    assert tree_hash(tmp_path / 'run0') == tree_hash(reference / 'run0')


#: Bags of the interrupted run: enough that the run is still going when the test
#: sees the first marker and signals, even on a loaded machine (the workers start warm).
LONG_BAGS = 24


@pytest.fixture(scope='module')
def long_inputs(tmp_path_factory):
    """Return a directory of LONG_BAGS bags of 20 s at 1 kHz (copies of one)."""
    root = tmp_path_factory.mktemp('long')
    first = long_trajectory_bag(root / 'long00', 20.0)
    for k in range(1, LONG_BAGS):
        shutil.copytree(first, root / f'long{k:02d}')
    return root


def test_interrupted_run_resumes(tmp_path, long_inputs):
    output = tmp_path / 'out'
    marker = re.compile(r'\.long\d\d\.complete')   # not the staged ..long03.*.partial.complete
    child = subprocess.Popen([sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag',
                              long_inputs, '--output-dir', output, '--jobs', '2', '--parquet'],
                             env=_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (output.is_dir() and any(marker.fullmatch(p.name) for p in output.iterdir())):
        assert child.poll() is None and time.monotonic() < deadline
        time.sleep(0.01)
    child.send_signal(signal.SIGINT)
    stdout, stderr = child.communicate(timeout=60)
    assert child.returncode == 130, stderr
    assert 'interrupted' in stderr and 'Traceback' not in stderr
    assert not [p for p in output.rglob('*') if 'partial' in p.name]
    complete = sorted(p.name[1:-len('.complete')] for p in output.iterdir()
                      if marker.fullmatch(p.name))
    assert 1 <= len(complete) < LONG_BAGS
    assert f'{len(complete)} of {LONG_BAGS} bags complete' in stderr
    kept = {name: (output / name / f'{name}.mcap').stat().st_mtime_ns for name in complete}
    again = _fleet(long_inputs, '--output-dir', output, '--jobs', '2', '--parquet')
    assert again.returncode == 0, again.stderr
    rows = _rows(again.stdout)
    assert sorted(name for name, row in rows.items() if row[-1] == 'skipped') == complete
    assert sorted(name for name, row in rows.items() if row[-1] == 'done') == sorted(
        set(rows) - set(complete))
    assert all(row[0] == '20000' for row in rows.values())
    assert kept == {name: (output / name / f'{name}.mcap').stat().st_mtime_ns
                    for name in complete}
    import pyarrow.dataset as ds
    table = ds.dataset(output / 'dynamics.parquet', partitioning='hive').to_table()
    assert table.num_rows == LONG_BAGS * 20000
    for k in range(LONG_BAGS):
        with bags.JointStateBag(output / f'long{k:02d}', '/inverse_dynamics/torque') as bag:
            assert bag.message_count == 20000


def test_payload_options_reach_the_workers(tmp_path, inputs, reference):
    """``--payload-*`` give the single-bag form's output, in the pool's workers too."""
    payload = ['--payload-mass', '2.5', '--payload-com', '0', '0.05', '0.1']
    single = tmp_path / 'single' / 'run1'
    single.parent.mkdir()
    result = subprocess.run([sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag',
                             str(inputs / 'a' / 'run1'), str(single), '--quiet', *payload],
                            env=_env(), capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    output = tmp_path / 'out'
    result = _fleet(inputs / 'a' / 'run0', inputs / 'a' / 'run1', '--output-dir', output,
                    '--jobs', '2', '--quiet', *payload)
    assert result.returncode == 0, result.stderr
    assert tree_hash(output / 'run1') == tree_hash(single) != reference['run1'][0]


def test_pool_of_a_threaded_client_spawns_its_workers(tmp_path, inputs, reference):
    """A client running other threads spawns its workers (no fork): the same outputs."""
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait)
    thread.start()
    try:
        assert fleet.start_method() == 'spawn'
        code = fleet.main_many([str(inputs / 'a'), '--output-dir', str(tmp_path), '--jobs', '2',
                                '--quiet'])
    finally:
        stop.set()
        thread.join()
    assert code == 0
    for name in ('run0', 'run1', 'run2', 'run3'):
        assert tree_hash(tmp_path / name) == reference[name][0], name


def test_a_dask_worker_builds_a_robot_once_and_again_when_its_file_changes(
        tmp_path, inputs, reference, cluster):
    from distributed import Client
    config = tmp_path / 'robot.yaml'
    default = (REPO / 'config' / 'prr.yaml').read_text(encoding='utf-8')
    config.write_text(default, encoding='utf-8')
    output = tmp_path / 'out'
    sources = [inputs / 'a' / f'run{k}' for k in range(4)]

    def run_and_count(*extra: str) -> int:
        """Run the 4 bags on the cluster; return the robots its workers built."""
        before = client.run(fleet.robot_model.cache_info)
        result = _fleet(*sources, '--output-dir', output, '--config', config, '--scheduler',
                        cluster, '--quiet', *extra)
        assert result.returncode == 0, result.stderr
        after = client.run(fleet.robot_model.cache_info)
        built = sum(after[w].misses - before[w].misses for w in after)
        assert built + sum(after[w].hits - before[w].hits for w in after) == 4
        return built

    with Client(cluster, set_as_default=False) as client:
        assert 1 <= run_and_count() <= len(client.scheduler_info()['workers'])
        first = tree_hash(output / 'run2')
        assert first == reference['run2'][0]
        heavier = default.replace('mass: 50.0', 'mass: 60.0', 2)
        assert heavier != default
        config.write_text(heavier, encoding='utf-8')
        assert run_and_count('--overwrite') >= 1
    expected = tmp_path / 'expected' / 'run2'
    expected.parent.mkdir()
    process(inputs / 'a' / 'run2', expected, load_robot(config))
    assert tree_hash(output / 'run2') == tree_hash(expected) != first


def test_other_options_are_not_overwritten(tmp_path, inputs):
    output = tmp_path / 'out'
    source = inputs / 'a' / 'run1'
    assert _fleet(source, '--output-dir', output, '--quiet').returncode == 0
    before = tree_hash(output / 'run1')
    result = _fleet(source, '--output-dir', output, '--storage', 'sqlite3')
    assert result.returncode == 1
    assert result.stderr.strip() == (f"process_bag: error: run1: '{output / 'run1'}' exists, "
                                     'made with other --storage; use --overwrite to replace it')
    assert tree_hash(output / 'run1') == before
    result = _fleet(source, '--output-dir', output, '--storage', 'sqlite3', '--overwrite')
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in (output / 'run1').iterdir()) == ['metadata.yaml', 'run1.db3']
    assert len(read_bag(output / 'run1')['/inverse_dynamics/torque']) == 250


def test_same_names_refused_before_any_work(tmp_path, inputs):
    (tmp_path / 'x').mkdir()
    shutil.copy(inputs / 'b' / 'run5.mcap', tmp_path / 'x' / 'run1.mcap')
    output = tmp_path / 'out'
    result = _fleet(inputs / 'a', tmp_path / 'x', '--output-dir', output)
    assert result.returncode == 2
    assert result.stderr.startswith('process_bag: error: inputs with the same name would '
                                    "write the same output: 'run1': ")
    assert 'Traceback' not in result.stderr and result.stdout == ''
    assert not output.exists()


def test_scheduler_without_dask(tmp_path, inputs):
    output = tmp_path / 'out'
    code = ('import sys; sys.modules["distributed"] = None; '
            'from prr_dynamics_ros.tools.fleet import main_many; '
            f'sys.exit(main_many([{str(inputs)!r}, "--output-dir", {str(output)!r}, '
            '"--scheduler", "tcp://127.0.0.1:1"]))')
    result = subprocess.run([sys.executable, '-c', code], env=_env(), capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr == ('process_bag: error: --scheduler needs Dask: pip install '
                             f'"{fleet.DASK_REQUIREMENT}"\n')
    assert not output.exists()


def test_progress_bar_on_a_terminal_only(tmp_path, inputs):
    shown = run_on_terminal(inputs / 'a', '--output-dir', tmp_path / 'a', '--jobs', '1')
    assert b'process_bag:   0%|' in shown and b'bag/s' in shown and b'samples=200' in shown
    assert b'process_bag: 4 bags: 4 done, 0 skipped, 0 failed; 1100 samples' in shown
    assert run_on_terminal(inputs / 'a', '--output-dir', tmp_path / 'b', '--jobs', '1',
                           '--quiet') == b''
