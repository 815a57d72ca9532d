"""process_bag end to end: bags of the report trajectory in, the live node's topics out."""

from __future__ import annotations

import csv
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from bag_tools import (check_mcap_indexes, joint_state, JOINT_STATE, long_trajectory_bag,
                       MODEL_NAMES, ORDER, read_bag, REPO, run_on_terminal, run_tool, serialize,
                       stamp_ns, String, trajectory, trajectory_messages, tree_hash, write_bag)
import numpy as np
from prr_dynamics_ros.params.robot import load_robot
from prr_dynamics_ros.tools.bag_processing import process
import pytest
from rosbags.rosbag2 import Reader

TERMS = ('torque', 'inertia', 'coriolis', 'gravity')
MODEL = load_robot()


@pytest.fixture(scope='module')
def samples():
    """Return 3 s of the report trajectory at 1 kHz."""
    return trajectory(3.0)


@pytest.fixture(scope='module')
def trajectory_bags(tmp_path_factory, samples):
    """Return the trajectory recorded (permuted joints, with q̇) in both storages."""
    root = tmp_path_factory.mktemp('trajectory')
    messages = trajectory_messages(samples)
    return {storage: write_bag(root / storage, storage,
                               {'/joint_states': (JOINT_STATE, messages)})
            for storage in ('mcap', 'sqlite3')}


def _check_output(output: Path, source: Path, samples, storage: str, velocity_tolerance=0.0,
                  edge=1):
    """
    Check every topic of an output bag against the input and independent values.

    τ is checked against the analytic q̈ except ``edge`` samples at each end.
    """
    topics = read_bag(output)
    inputs = read_bag(source)['/joint_states']
    count = len(inputs)
    assert sorted(topics) == sorted(['/joint_states', '/inverse_dynamics/mass_matrix',
                                     *(f'/inverse_dynamics/{t}' for t in TERMS)])
    assert [(t, raw) for t, raw, _ in topics['/joint_states']] == [
        (t, raw) for t, raw, _ in inputs]
    recorded_q = np.array([m.position for _, _, m in inputs])[:, np.argsort(ORDER)]
    for term in TERMS:
        out = topics[f'/inverse_dynamics/{term}']
        assert len(out) == count
        assert [t for t, _, _ in out] == [t for t, _, _ in inputs]
        assert [stamp_ns(m) for _, _, m in out] == [stamp_ns(m) for _, _, m in inputs]
        assert all(list(m.name) == MODEL_NAMES and m.header.frame_id == '' for _, _, m in out)
        np.testing.assert_array_equal([m.position for _, _, m in out], recorded_q)
        np.testing.assert_allclose([m.velocity for _, _, m in out], samples.qd, rtol=0,
                                   atol=velocity_tolerance)
    value = {t: np.array([m.effort for _, _, m in topics[f'/inverse_dynamics/{t}']])
             for t in TERMS}
    q = recorded_q
    qd = np.array([m.velocity for _, _, m in topics['/inverse_dynamics/torque']])
    at_q = MODEL.inverse_dynamics(q, np.zeros_like(q), np.zeros_like(q))
    np.testing.assert_allclose(value['gravity'], at_q.gravity, rtol=0, atol=1e-9)
    matrices = topics['/inverse_dynamics/mass_matrix']
    assert len(matrices) == count
    assert [t for t, _, _ in matrices] == [t for t, _, _ in inputs]
    layout = matrices[0][2].layout
    assert [(d.label, d.size, d.stride) for d in layout.dim] == [('rows', 3, 9), ('cols', 3, 3)]
    assert layout.data_offset == 0
    mass = np.array([m.data for _, _, m in matrices]).reshape(count, 3, 3)
    np.testing.assert_allclose(mass, at_q.mass_matrix, rtol=0, atol=1e-9)
    # τ against the analytic q̈: the central differences are O(dt²).
    exact = MODEL.inverse_dynamics(samples.q, samples.qd, samples.qdd).torque
    scale = np.abs(exact).max(axis=0)
    error = np.abs(value['torque'] - exact)[edge:-edge] / scale
    assert error.max() < 1e-3
    np.testing.assert_allclose(value['torque'],
                               value['inertia'] + value['coriolis'] + value['gravity'],
                               rtol=0, atol=1e-9 * scale.max())
    np.testing.assert_allclose(value['coriolis'], MODEL.inverse_dynamics(
        q, qd, np.zeros_like(q)).coriolis, rtol=0, atol=1e-9 * scale.max())
    if storage == 'mcap':
        assert check_mcap_indexes(output / f'{output.name}.mcap') == 6 * count
    else:
        assert (output / f'{output.name}.db3').is_file()


#: The default estimator's q̇ on the clean trajectory: the fitted one, not the measured.
FITTED_VELOCITY = 2e-6


@pytest.mark.parametrize('source_storage, storage, estimator', [
    ('mcap', 'sqlite3', 'finite_difference'), ('sqlite3', 'mcap', 'default')])
def test_trajectory_bag(tmp_path, trajectory_bags, samples, source_storage, storage, estimator):
    source = trajectory_bags[source_storage]
    before = tree_hash(source)
    output = tmp_path / 'out'
    chosen = ['--estimator', estimator] if estimator != 'default' else []
    result = run_tool('process_bag', source, output, '--storage', storage, *chosen)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ''
    assert f'{len(samples.q)} samples' in result.stdout and '0 dropped' in result.stdout
    _check_output(output, source, samples, storage,
                  velocity_tolerance=FITTED_VELOCITY if estimator == 'default' else 0.0)
    assert tree_hash(source) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']


def test_installed_executables(colcon_install, tmp_path, trajectory_bags, samples):
    """The colcon-installed process_bag (with --csv and --plot) and plot_dynamics."""
    env = dict(colcon_install.env, MPLBACKEND='Agg',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=os.environ['ROS_DOMAIN_ID'])
    output, table, figure = tmp_path / 'out', tmp_path / 'terms.csv', tmp_path / 'terms.png'
    result = run_tool('', trajectory_bags['mcap'], output, '--csv', table, '--plot', figure,
                      executable=colcon_install.executable('process_bag'), env=env)
    assert result.returncode == 0, result.stderr
    _check_output(output, trajectory_bags['mcap'], samples, 'mcap',
                  velocity_tolerance=FITTED_VELOCITY)
    with open(table, newline='') as stream:
        rows = list(csv.reader(stream))
    assert len(rows) == 1 + len(samples.q)
    assert figure.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    replot = tmp_path / 'again.svg'
    result = run_tool('', output, '--output', replot, '--joint', '2',
                      executable=colcon_install.executable('plot_dynamics'), env=env)
    assert result.returncode == 0, result.stderr
    assert replot.read_text().lstrip().startswith('<?xml')


def test_csv_rows_match_the_bag(tmp_path, trajectory_bags, samples):
    output, table = tmp_path / 'out', tmp_path / 'terms.csv'
    result = run_tool('process_bag', trajectory_bags['mcap'], output, '--csv', table, '--quiet',
                      '--estimator', 'finite_difference')
    assert result.returncode == 0, result.stderr
    assert result.stdout == ''
    with open(table, newline='') as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == len(samples.q)
    columns = ['time'] + [f'{quantity}_{name}' for quantity in ('q', 'qd', 'qdd', *TERMS)
                          for name in MODEL_NAMES]
    assert list(rows[0]) == columns
    assert [r['time'] for r in rows] == [f'{s // 10**9}.{s % 10**9:09d}'
                                         for s in samples.stamp_ns]
    torque = np.array([m.effort for _, _, m in read_bag(output)['/inverse_dynamics/torque']])
    table_torque = np.array([[float(r[f'torque_{n}']) for n in MODEL_NAMES] for r in rows])
    np.testing.assert_allclose(table_torque, torque, rtol=1e-11, atol=1e-9)
    qdd = np.array([[float(r[f'qdd_{n}']) for n in MODEL_NAMES] for r in rows])
    np.testing.assert_allclose(qdd[1:-1], samples.qdd[1:-1], rtol=0, atol=1e-4)


def test_velocities_estimated_when_absent(tmp_path, samples):
    source = write_bag(tmp_path / 'in', 'mcap', {
        '/joint_states': (JOINT_STATE, trajectory_messages(samples, velocity=False))})
    output = tmp_path / 'out'
    result = run_tool('process_bag', source, output)
    assert result.returncode == 0, result.stderr
    assert f'velocities estimated from positions for {len(samples.q)}' in result.stdout
    # Central differences at 1 kHz: |q̇ error| ≈ dt² |q⁽³⁾| / 6 inside, twice that at the ends;
    # q̈ (differenced twice) is O(dt²) from the third sample in, O(dt) next to the ends.
    _check_output(output, source, samples, 'mcap', velocity_tolerance=3e-5, edge=2)


def _bag_with_bad_samples(path: Path, samples, storage='mcap'):
    """Return the bag and the indices of the samples process_bag must keep."""
    messages = trajectory_messages(samples)
    names = [MODEL_NAMES[i] for i in ORDER]
    stamps = samples.stamp_ns

    def replace(k, **fields):
        message = dict(stamp=int(stamps[k]), names=names, position=samples.q[k, ORDER],
                       velocity=samples.qd[k, ORDER])
        message.update(fields)
        messages[k] = (messages[k][0], serialize(joint_state(
            message['stamp'], message['names'], message['position'], message['velocity'])))

    replace(10, names=names[:2], position=samples.q[10, ORDER][:2],
            velocity=samples.qd[10, ORDER][:2])                            # missing joint
    replace(20, position=[0.0, math.nan, 0.0])                               # NaN
    replace(30, velocity=[0.0, math.inf, 0.0])                               # inf
    replace(40, position=samples.q[40, ORDER][:2])                           # lengths
    replace(50, stamp=int(stamps[49]))                                       # repeated stamp
    replace(60, stamp=int(stamps[55]))                                       # goes back
    replace(70, names=[*names, 'gripper'], position=[*samples.q[70, ORDER], math.nan],
            velocity=[*samples.qd[70, ORDER], 1.0])                          # extra: kept
    replace(80, names=[*names, names[0]], position=[*samples.q[80, ORDER], 0.0],
            velocity=[*samples.qd[80, ORDER], 0.0])                          # duplicate name
    dropped = [10, 20, 30, 40, 50, 60, 80]
    bag = write_bag(path, storage, {'/joint_states': (JOINT_STATE, messages)})
    return bag, np.setdiff1d(np.arange(len(messages)), dropped)


def test_bad_samples_are_dropped_and_counted(tmp_path, samples):
    source, kept = _bag_with_bad_samples(tmp_path / 'in', samples)
    output = tmp_path / 'out'
    result = run_tool('process_bag', source, output)
    assert result.returncode == 0, result.stderr
    for text in ('7 dropped', '2 stamp does not increase', '2 NaN or inf value', '1 missing joint',
                 '1 mismatched array lengths', '1 duplicate joint name', f'{len(kept)} samples'):
        assert text in result.stdout
    topics = read_bag(output)
    inputs = read_bag(source)['/joint_states']
    assert [raw for _, raw, _ in topics['/joint_states']] == [raw for _, raw, _ in inputs]
    for topic in [f'/inverse_dynamics/{t}' for t in TERMS] + ['/inverse_dynamics/mass_matrix']:
        assert [t for t, _, _ in topics[topic]] == [inputs[k][0] for k in kept]
    assert check_mcap_indexes(output / 'out.mcap') == len(inputs) + 5 * len(kept)
    torque = np.array([m.effort for _, _, m in topics['/inverse_dynamics/torque']])
    exact = MODEL.inverse_dynamics(samples.q[kept], samples.qd[kept], samples.qdd[kept]).torque
    scale = np.abs(exact).max(axis=0)
    assert (np.abs(torque - exact)[1:-1] / scale).max() < 1e-3   # gaps: non-uniform dt


@pytest.mark.parametrize('velocity, estimator', [(True, 'finite_difference'),
                                                 (False, 'finite_difference'),
                                                 (True, 'local_polynomial'),
                                                 (False, 'local_polynomial')])
def test_chunked_run_equals_one_pass(tmp_path, samples, velocity, estimator):
    """
    Chunks of 7 messages (drops at chunk edges) give what one big chunk gives.

    The bytes with finite differences; the values to 1e-9 of each joint's
    peak with the local polynomial (the same sums in another order).
    """
    source, _ = _bag_with_bad_samples(tmp_path / 'in', samples)
    if not velocity:
        source = write_bag(tmp_path / 'in2', 'mcap', {
            '/joint_states': (JOINT_STATE, trajectory_messages(samples, velocity=False))})
    model = load_robot()
    small = process(source, tmp_path / 'small', model, chunk=7, estimator=estimator)
    large = process(source, tmp_path / 'large', model, chunk=10**6, estimator=estimator)
    assert small.samples == large.samples and small.dropped == large.dropped
    small_topics, large_topics = read_bag(tmp_path / 'small'), read_bag(tmp_path / 'large')
    assert sorted(small_topics) == sorted(large_topics)
    for topic, messages in large_topics.items():
        if estimator == 'finite_difference' or topic == '/joint_states':
            assert [(t, raw) for t, raw, _ in small_topics[topic]] == [
                (t, raw) for t, raw, _ in messages], topic
            continue
        assert [t for t, _, _ in small_topics[topic]] == [t for t, _, _ in messages], topic
        fields = ('data',) if topic.endswith('mass_matrix') else ('position', 'velocity',
                                                                  'effort')
        for name in fields:
            got = np.array([getattr(m, name) for _, _, m in small_topics[topic]])
            want = np.array([getattr(m, name) for _, _, m in messages])
            np.testing.assert_allclose(got, want, rtol=0,
                                       atol=1e-9 * max(1.0, np.abs(want).max()))


def test_estimator_options(tmp_path, small_bags):
    """--estimator, --max-gap and the noise options reach the estimator; bad ones exit 2."""
    outputs = {}
    for label, args in (('default', []), ('fd', ['--estimator', 'finite_difference']),
                        ('coarse', ['--position-resolution', '1e-2', '--velocity-noise',
                                    '1e-4', '1e-4', '1e-4', '--max-gap', '0.2'])):
        result = run_tool('process_bag', small_bags['mcap'], tmp_path / label, *args)
        assert result.returncode == 0, result.stderr
        outputs[label] = np.array([m.effort for _, _, m in
                                   read_bag(tmp_path / label)['/inverse_dynamics/torque']])
    assert not np.array_equal(outputs['default'], outputs['fd'])
    assert not np.array_equal(outputs['default'], outputs['coarse'])
    for args, text in ((['--estimator', 'savgol'], "invalid choice: 'savgol'"),
                       (['--max-gap', '0'], '--max-gap must be > 0'),
                       (['--velocity-noise', '0.01', '0.01'], '--velocity-noise must be one'),
                       (['--position-resolution', '-1'], '--position-resolution must be one')):
        result = run_tool('process_bag', small_bags['mcap'], tmp_path / 'bad', *args)
        assert result.returncode == 2, args
        assert text in result.stderr and 'Traceback' not in result.stderr, result.stderr
        assert not (tmp_path / 'bad').exists()


def test_friction_topic_when_configured(tmp_path, trajectory_bags, samples):
    config = tmp_path / 'friction.yaml'
    text = (REPO / 'config' / 'prr.yaml').read_text()
    text = text.replace('viscous: [0.0, 0.0, 0.0]', 'viscous: [2.0, 3.0, 4.0]')
    text = text.replace('coulomb: [0.0, 0.0, 0.0]', 'coulomb: [5.0, 0.0, 1.0]')
    config.write_text(text)
    output = tmp_path / 'out'
    result = run_tool('process_bag', trajectory_bags['mcap'], output, '--config', config)
    assert result.returncode == 0, result.stderr
    topics = read_bag(output)
    value = {t: np.array([m.effort for _, _, m in topics[f'/inverse_dynamics/{t}']])
             for t in (*TERMS, 'friction')}
    qd = np.array([m.velocity for _, _, m in topics['/inverse_dynamics/friction']])
    np.testing.assert_allclose(value['friction'],
                               np.array([2.0, 3.0, 4.0]) * qd + [5.0, 0.0, 1.0] * np.sign(qd),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(value['torque'], value['inertia'] + value['coriolis']
                               + value['gravity'] + value['friction'], rtol=0, atol=1e-6)


def test_ros1_bag_input(tmp_path, samples):
    from rosbags.rosbag1 import Writer as Ros1Writer
    from rosbags.typesys import get_typestore, Stores
    noetic = get_typestore(Stores.ROS1_NOETIC)
    JointState = noetic.types['sensor_msgs/msg/JointState']
    Header = noetic.types['std_msgs/msg/Header']
    Time = noetic.types['builtin_interfaces/msg/Time']
    source = tmp_path / 'in.bag'
    names = [MODEL_NAMES[i] for i in ORDER]
    count = 200
    with Ros1Writer(source) as writer:
        connection = writer.add_connection('/joint_states', JOINT_STATE, typestore=noetic)
        for k in range(count):
            stamp = int(samples.stamp_ns[k])
            message = JointState(
                header=Header(seq=k, stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9),
                              frame_id='world'),
                name=names, position=samples.q[k, ORDER], velocity=samples.qd[k, ORDER],
                effort=np.zeros(0))
            writer.write(connection, stamp, noetic.serialize_ros1(message, JOINT_STATE))
    output = tmp_path / 'out'
    result = run_tool('process_bag', source, output)
    assert result.returncode == 0, result.stderr
    topics = read_bag(output)
    copies = topics['/joint_states']
    assert len(copies) == count
    np.testing.assert_array_equal([m.position for _, _, m in copies], samples.q[:count, ORDER])
    gravity = topics['/inverse_dynamics/gravity']
    assert [m.header.frame_id for _, _, m in gravity] == ['world'] * count
    assert [stamp_ns(m) for _, _, m in gravity] == samples.stamp_ns[:count].tolist()
    np.testing.assert_allclose([m.effort for _, _, m in gravity], MODEL.inverse_dynamics(
        samples.q[:count], 0 * samples.q[:count], 0 * samples.q[:count]).gravity, atol=1e-9)


# ------------------------------------------------------------------- bad input

def _bad_case(name: str, tmp_path: Path, good: dict[str, Path]) -> tuple[list, Path, Path]:
    """Build the input of one bad case; return (extra args, input, output)."""
    source = tmp_path / 'input'
    output = tmp_path / 'out'
    args: list = []
    if name == 'missing input':
        source = tmp_path / 'nowhere'
    elif name == 'not a bag':
        source.mkdir()
        (source / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, bag]\n')
    elif name == 'garbage mcap':
        source = tmp_path / 'input.mcap'
        source.write_bytes(os.urandom(4096))
    elif name in ('mcap cut inside its header', 'corrupt mcap chunk'):
        shutil.copytree(good['mcap'], source)
        data = source / 'mcap.mcap'
        raw = bytearray(data.read_bytes())
        if name == 'mcap cut inside its header':   # cut in half, it is read: test_recovery.py
            raw = raw[:20]
        else:   # overwrite message records in the middle of the first chunk
            chunk = 8 + 9 + int.from_bytes(raw[9:17], 'little')
            assert raw[chunk] == 0x06
            raw[chunk + 20000:chunk + 21000] = b'\xff' * 1000
        (source / 'mcap.mcap').write_bytes(bytes(raw))
    elif name == 'truncated sqlite3':
        shutil.copytree(good['sqlite3'], source)
        data = source / 'sqlite3.db3'
        data.write_bytes(data.read_bytes()[:len(data.read_bytes()) // 3])
    elif name == 'topic absent':
        source = good['mcap']
        args = ['--topic', '/robot/joint_states']
    elif name == 'wrong type':
        write_bag(source, 'mcap', {'/joint_states': (
            'std_msgs/msg/String', [(1, serialize(String(data='hi'), 'std_msgs/msg/String'))])})
    elif name == 'output exists':
        source = good['mcap']
        output.mkdir()
        (output / 'precious.txt').write_text('keep me')
    elif name == 'output is the input':
        source = good['mcap']
        output = source
        args = ['--overwrite']
    elif name == 'bad config':
        source = good['mcap']
        config = tmp_path / 'bad.yaml'
        config.write_text((REPO / 'config' / 'prr.yaml').read_text().replace(
            'mass: 50.0', 'mass: -5.0', 1))
        args = ['--config', config]
    elif name == 'joints not in the model':
        write_bag(source, 'mcap', {'/joint_states': (JOINT_STATE, [
            (1, serialize(joint_state(1, ['a', 'b', 'c'], [0, 0, 0])))])})
    elif name == 'too few samples':
        write_bag(source, 'mcap', {'/joint_states': (JOINT_STATE, [
            (k, serialize(joint_state(k, MODEL_NAMES, [0, 0, 0]))) for k in (1, 2)])})
    return args, source, output


BAD_CASES = {
    'missing input': (1, 'does not exist'),
    'not a bag': (1, 'cannot read bag'),
    'garbage mcap': (1, 'cannot read bag'),
    'mcap cut inside its header': (1, 'cannot read bag'),
    'corrupt mcap chunk': (1, 'cannot read bag'),
    'truncated sqlite3': (1, 'cannot read bag'),
    'topic absent': (1, "topics there: /joint_states (sensor_msgs/msg/JointState)"),
    'wrong type': (1, 'has type std_msgs/msg/String, expected sensor_msgs/msg/JointState'),
    'output exists': (1, 'exists (use --overwrite to replace it)'),
    'output is the input': (1, 'would overwrite the input'),
    'bad config': (2, 'link1.mass must be > 0'),
    'too few samples': (1, 'has 2 usable JointState samples'),
    'joints not in the model': (1, "1 missing joint (the model's joints: joint1, joint2"),
}


@pytest.fixture(scope='module')
def small_bags(tmp_path_factory, samples):
    """Return 0.2 s of the trajectory in both storages."""
    root = tmp_path_factory.mktemp('small')
    short = trajectory(0.2)
    return {storage: write_bag(root / storage, storage,
                               {'/joint_states': (JOINT_STATE, trajectory_messages(short))})
            for storage in ('mcap', 'sqlite3')}


@pytest.mark.parametrize('case', sorted(BAD_CASES))
def test_bad_input(tmp_path, small_bags, case):
    args, source, output = _bad_case(case, tmp_path, small_bags)
    code, message = BAD_CASES[case]
    before = tree_hash(source) if source.exists() else None
    output_before = tree_hash(output) if output.exists() else None
    entries = sorted(p.name for p in tmp_path.iterdir())
    result = run_tool('process_bag', source, output, *args)
    assert result.returncode == code, result.stderr
    assert message in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('process_bag: error: '), result.stderr
    assert result.stdout == ''
    assert sorted(p.name for p in tmp_path.iterdir()) == entries   # nothing left behind
    assert (tree_hash(source) if source.exists() else None) == before
    assert (tree_hash(output) if output.exists() else None) == output_before


def test_overwrite_replaces_output(tmp_path, small_bags):
    output = tmp_path / 'out'
    output.mkdir()
    (output / 'old.txt').write_text('old')
    result = run_tool('process_bag', small_bags['sqlite3'], output, '--overwrite',
                      '--storage', 'sqlite3')
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in output.iterdir()) == ['metadata.yaml', 'out.db3']
    assert len(read_bag(output)['/inverse_dynamics/torque']) == 200
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']


@pytest.fixture(scope='module')
def long_bag(tmp_path_factory):
    """Return 150,000 messages (2.5 min at 1 kHz): long enough to interrupt a run."""
    return long_trajectory_bag(tmp_path_factory.mktemp('long') / 'bag', 150.0)


@pytest.mark.parametrize('signum, code, word', [(signal.SIGINT, 130, 'interrupted'),
                                                (signal.SIGTERM, 143, 'terminated')])
def test_interrupt_leaves_nothing(tmp_path, long_bag, signum, code, word):
    output = tmp_path / 'out'
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen([sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag', long_bag,
                              output, '--csv', tmp_path / 'rows.csv'], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not any(p.name.endswith('.partial') for p in tmp_path.iterdir()):
        assert child.poll() is None and time.monotonic() < deadline
        time.sleep(0.01)
    time.sleep(0.2)
    child.send_signal(signum)
    stdout, stderr = child.communicate(timeout=60)
    assert child.returncode == code, stderr
    assert stderr == f"process_bag: {word}; nothing written to '{output}'\n"
    assert list(tmp_path.iterdir()) == []


def test_progress_bar_on_a_terminal_only(tmp_path, trajectory_bags):
    shown = run_on_terminal(trajectory_bags['mcap'], tmp_path / 'a')
    assert b'process_bag:   0%|' in shown and b'msg/s]' in shown
    bar, summary = shown.rsplit(b'\r', 2)[0], shown.rsplit(b'\r', 2)[1]
    assert bar.count(b'%|') >= 1 and summary.startswith(b'process_bag: 3000 samples -> ')
    assert run_on_terminal(trajectory_bags['mcap'], tmp_path / 'b', '--quiet') == b''


# ------------------------------------------------- fast and public rosbags paths

@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_fast_and_public_paths_write_equal_bags(tmp_path, samples, storage):
    """Same topics, bytes and log times through rosbags_fast and through the public API."""
    source, kept = _bag_with_bad_samples(tmp_path / 'in', samples, storage)
    written = {}
    for fast in (True, False):
        output = tmp_path / f'out_{fast}'
        summary = process(source, output, MODEL, storage=storage, fast=fast)
        assert summary.samples == len(kept)
        assert summary.io == ('fast rosbags storage path' if fast else 'public rosbags API')
        with Reader(output) as reader:
            written[fast] = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
            assert {c.topic: c.msgcount for c in reader.connections}['/joint_states'] == \
                len(samples.q)
    assert written[True] == written[False]
    assert len(written[True]) == len(samples.q) + 5 * len(kept)


def test_switch_selects_the_public_path_and_says_so(tmp_path, small_bags):
    """PRR_DYNAMICS_FAST_BAGS=0: the INFO record (one, at the probe) and the summary say so."""
    env = dict(os.environ, PYTHONPATH=str(REPO), PRR_DYNAMICS_FAST_BAGS='0')
    result = run_tool('process_bag', small_bags['mcap'], tmp_path / 'slow', env=env)
    assert result.returncode == 0, result.stderr
    assert result.stdout.rstrip().endswith('; bags: public rosbags API (PRR_DYNAMICS_FAST_BAGS=0)')
    result = run_tool('process_bag', small_bags['mcap'], tmp_path / 'fast')
    assert result.stdout.rstrip().endswith('; bags: fast rosbags storage path')
    assert read_bag(tmp_path / 'slow').keys() == read_bag(tmp_path / 'fast').keys()
    for switch, status in (('0', 'public rosbags API (PRR_DYNAMICS_FAST_BAGS=0)'),
                           ('1', 'fast rosbags storage path')):
        logged = subprocess.run(
            [sys.executable, '-c', 'import logging; logging.basicConfig(level=logging.INFO); '
             'from prr_dynamics_ros.io import rosbags_fast; '
             'rosbags_fast.available(); rosbags_fast.status()'],
            env=dict(env, PRR_DYNAMICS_FAST_BAGS=switch), capture_output=True, text=True,
            timeout=60)
        assert logged.stderr.splitlines() == [
            f'INFO:prr_dynamics_ros.io.rosbags_fast:mcap bag reading and writing: {status}']


# --------------------------------------------------------------------- namespace

def test_namespace_option(tmp_path, small_bags):
    output, figure = tmp_path / 'out', tmp_path / 'terms.png'
    result = run_tool('process_bag', small_bags['mcap'], output, '--namespace', '/robot/dyn/',
                      '--plot', figure)
    assert result.returncode == 0, result.stderr
    topics = read_bag(output)
    assert sorted(topics) == sorted(['/joint_states', '/robot/dyn/mass_matrix',
                                     *(f'/robot/dyn/{t}' for t in TERMS)])
    assert len(topics['/robot/dyn/torque']) == 200
    assert figure.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    root = run_tool('process_bag', small_bags['mcap'], tmp_path / 'root', '--namespace', '/')
    assert root.returncode == 0, root.stderr
    assert '/torque' in read_bag(tmp_path / 'root')
    for namespace, topic in (('/robot/dyn', '/robot/dyn/joint_states'),
                             ('/inverse_dynamics', '/inverse_dynamics/torque'),
                             ('/', '/gravity')):
        refused = run_tool('process_bag', small_bags['mcap'], tmp_path / 'no', '--namespace',
                           namespace, '--topic', topic)
        assert refused.returncode == 1
        assert refused.stderr.strip() == (f'process_bag: error: --topic {topic!r} lies under '
                                          f'the output namespace {namespace!r}')
    for bad in ('inverse_dynamics', '/a//b', '/1x', '/a-b'):
        refused = run_tool('process_bag', small_bags['mcap'], tmp_path / 'no',
                           '--namespace', bad)
        assert refused.returncode == 2 and 'not an absolute ROS namespace' in refused.stderr
        assert 'Traceback' not in refused.stderr
    assert not (tmp_path / 'no').exists()


# ------------------------------------------------- the node's metadata, offline

def _topic_metadata(bag: Path) -> dict[str, dict]:
    """Return each topic's metadata.yaml entry (without its message count), by name."""
    import yaml
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    return {entry['topic_metadata']['name']: entry['topic_metadata']
            for entry in info['topics_with_message_count']}


def test_process_bag_writes_the_metadata_of_a_node_recording(colcon_install, tmp_path):
    """A real node recording and process_bag over it: same topics, types, format, QoS, hashes."""
    from node_harness import Process, run as run_installed
    from prr_dynamics_ros.ros.node import NODE_SETTINGS
    recorded = tmp_path / 'recorded'
    node = Process(colcon_install, 'inverse_dynamics_node',
                   ['--ros-args', '-p', f'record_bag:={recorded}'], tmp_path / 'node.log')
    try:
        publisher = run_installed(colcon_install, 'trajectory_publisher', [
            '--ros-args', '-p', 'duration:=0.3', '-p', 'wait_for_subscribers:=1'], timeout=60)
        assert publisher.returncode == 0, publisher.stdout + publisher.stderr
        assert node.stop() == 0, node.output()
    finally:
        node.kill()
    output = tmp_path / 'offline'
    result = run_tool('process_bag', recorded, output)
    assert result.returncode == 0, result.stderr
    live, offline = _topic_metadata(recorded), _topic_metadata(output)
    assert live == offline
    assert sorted(live) == sorted(['/joint_states', '/inverse_dynamics/mass_matrix',
                                   *(f'/inverse_dynamics/{t}' for t in TERMS)])
    depths = {name: [p['depth'] for p in entry['offered_qos_profiles']]
              for name, entry in live.items()}
    assert depths.pop('/joint_states') == [NODE_SETTINGS['input_qos_depth']]
    assert set(map(tuple, depths.values())) == {(NODE_SETTINGS['output_qos_depth'],)}
    assert all(entry['serialization_format'] == 'cdr' and
               entry['type_description_hash'].startswith('RIHS01_') for entry in live.values())
    # a bag without offered QoS (as rosbags writes by default) gets the node's
    source = write_bag(tmp_path / 'plain', 'sqlite3', {
        '/joint_states': (JOINT_STATE, trajectory_messages(trajectory(0.1)))})
    assert run_tool('process_bag', source, tmp_path / 'plain_out').returncode == 0
    assert _topic_metadata(tmp_path / 'plain_out') == offline


@pytest.mark.parametrize('estimator', ['finite_difference', 'local_polynomial'])
def test_held_samples_are_dropped_and_counted(tmp_path, samples, estimator):
    # Messages that repeat the one before on their own stamp (a driver with nothing new):
    # estimated through, each is a stop and a restart (torque errors of 10-20 % of the peak
    # on the samples around it, more on itself); dropped as held samples, the others are
    # within the bound of the clean recording.  The chunk size splits runs across chunks.
    names = [MODEL_NAMES[i] for i in ORDER]
    q, qd = samples.q.copy(), samples.qd.copy()
    rng = np.random.default_rng(4)
    held = np.flatnonzero(rng.random(len(q)) < 0.03)
    held = held[held > 0]
    for k in held:
        q[k], qd[k] = q[k - 1], qd[k - 1]
    messages = [(int(s) + 50_000, serialize(joint_state(int(s), names, a[ORDER], b[ORDER])))
                for s, a, b in zip(samples.stamp_ns, q, qd)]
    source = write_bag(tmp_path / 'in', 'mcap', {'/joint_states': (JOINT_STATE, messages)})
    summary = process(source, tmp_path / 'out', MODEL, estimator=estimator, chunk=97)
    assert summary.dropped == {'held sample': len(held)}
    kept = np.setdiff1d(np.arange(len(q)), held)
    torque = np.array([m.effort for _, _, m in read_bag(tmp_path / 'out')[
        '/inverse_dynamics/torque']])
    exact = MODEL.inverse_dynamics(samples.q[kept], samples.qd[kept], samples.qdd[kept]).torque
    assert (np.abs(torque - exact)[1:-1] / np.abs(exact).max(axis=0)).max() < 1e-3
