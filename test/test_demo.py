"""The demo (``make demo``): where it writes, on the colcon-installed package."""

from __future__ import annotations

import re
import subprocess
import sys

from bag_tools import read_bag, stamp_ns
import numpy as np
import pytest

DURATION = '0.5'


def run_demo(env: dict[str, str], cwd, *args: str) -> subprocess.CompletedProcess:
    """Run ``python -m prr_dynamics_ros.tools.demo`` in ``cwd``."""
    return subprocess.run([sys.executable, '-m', 'prr_dynamics_ros.tools.demo', *args],
                          cwd=cwd, env=dict(env, MPLBACKEND='Agg'), capture_output=True,
                          text=True, timeout=300)


def check_run(directory, stdout: str) -> None:
    """Check the demo's bags (live, noisy, pushed) and figures in ``directory``."""
    assert sorted(p.name for p in directory.iterdir()) == [
        'bag', 'dynamics.png', 'effort.png', 'estimation.png', 'identify', 'noisy', 'pushed',
        'pushed_processed']
    processed = read_bag(directory / 'pushed_processed')
    assert '/inverse_dynamics/external_torque' in processed
    # the collision flag: false at the start, then the push on and off
    assert [m.data for _, _, m in processed['/inverse_dynamics/collision']] == [
        False, True, False]
    assert (directory / 'effort.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    topics = read_bag(directory / 'bag')
    inputs = len(topics['/joint_states'])
    assert inputs > 10   # published for 0.5 s at 1 kHz, fewer on a loaded machine
    assert len(topics['/inverse_dynamics/torque']) == inputs - 2   # the first 2: no q̈ yet
    for figure in ('dynamics.png', 'estimation.png'):
        assert (directory / figure).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    noisy = directory / 'noisy'
    assert sorted(p.name for p in noisy.iterdir()) == ['finite_difference', 'local_polynomial',
                                                       'recording']
    recording = read_bag(noisy / 'recording')['/joint_states']
    assert 6200 <= len(recording) < 6284   # one period, 2π s at 1 kHz, 0.5 % dropped
    assert all(len(m.position) == len(m.velocity) == 3 and not len(m.effort)
               for _, _, m in recording)
    stamps = [stamp_ns(m) for _, _, m in recording]
    steps = np.diff(stamps)
    assert steps.min() > 0 and np.abs(steps - 1_000_000).min() > 0   # jittered
    for method in ('finite_difference', 'local_polynomial'):
        torque = read_bag(noisy / method)['/inverse_dynamics/torque']
        assert [stamp_ns(m) for _, _, m in torque] == stamps
    # the printed RMS errors, % of peak per joint: finite differences are noise; the
    # local polynomial is ~1.4 % on joint 3 (the 50 µs stamp jitter at 3 rad/s dominates)
    errors = {method: [float(v) for v in re.findall(r'joint\d +([0-9.]+) %', line)]
              for method, line in re.findall(r'^  (finite_difference|local_polynomial) +(.*)$',
                                             stdout, re.M)}
    assert min(errors['finite_difference']) > 20 and max(errors['local_polynomial']) < 2, errors
    # step 6: the identified model predicts the validation recording within 5 % per joint,
    # the CAD URDF does not (its errors are drawn at up to 30 %), and its files are written
    identify = directory / 'identify'
    assert {'cad.urdf', 'excitation.csv', 'identified.urdf', 'identified.yaml', 'report.json',
            'train', 'valid'} <= {p.name for p in identify.iterdir()}
    nrmse = [(float(a), float(b)) for a, b in re.findall(
        r'^  joint\d +([0-9.]+) % → +([0-9.]+) %$', stdout, re.M)]
    assert len(nrmse) == 3 and all(b <= 5.0 < a for a, b in nrmse), nrmse


def test_installed_demo_writes_under_the_working_directory(colcon_install, tmp_path):
    result = run_demo(colcon_install.env, tmp_path, '--duration', DURATION)
    assert result.returncode == 0, result.stderr
    runs = list((tmp_path / 'output').iterdir())
    assert len(runs) == 1 and re.fullmatch(r'demo_\d{8}_\d{6}', runs[0].name)
    check_run(runs[0], result.stdout)
    assert result.stdout.rstrip().endswith(f'Everything is in {runs[0]}')
    detected = re.search(r'push detected at t = ([\d.]+) s until ([\d.]+) s', result.stdout)
    assert detected and abs(float(detected[1]) - 2.0) <= 0.03, result.stdout
    force = re.search(r'estimated force .* error ([\d.]+)%', result.stdout)
    assert force and float(force[1]) <= 10.0, result.stdout
    site = next(colcon_install.prefix.glob('lib/python3*/site-packages'))
    assert not (site / 'output').exists() and not (colcon_install.prefix / 'output').exists()


def test_output_dir_option(colcon_install, tmp_path):
    work = tmp_path / 'work'
    work.mkdir()
    result = run_demo(colcon_install.env, work, '--output-dir', '../chosen',
                      '--duration', DURATION)
    assert result.returncode == 0, result.stderr
    check_run(tmp_path / 'chosen', result.stdout)
    assert list(work.iterdir()) == []
    again = run_demo(colcon_install.env, work, '--output-dir', str(tmp_path / 'chosen'))
    assert again.returncode == 1 and 'Traceback' not in again.stderr
    assert f"demo: error: {tmp_path / 'chosen' / 'bag'} exists already" in again.stderr


@pytest.mark.parametrize('duration', ['0', '-1', 'nan'])
def test_bad_duration(colcon_install, tmp_path, duration):
    result = run_demo(colcon_install.env, tmp_path, '--duration', duration)
    assert result.returncode == 2 and 'demo: error: --duration must be' in result.stderr
    assert list(tmp_path.iterdir()) == []
