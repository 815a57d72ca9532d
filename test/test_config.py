"""Loading config/prr.yaml and rejecting every kind of bad parameter clearly."""

import copy
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import REPO
from oracles import config_of, DEFAULTS
from prr_dynamics_ros import ConfigError, load_robot
from prr_dynamics_ros.params.files import default_config_path, read_parameters

REPO_CONFIG = default_config_path()


def test_default_config_is_the_reports_robot():
    params = read_parameters(REPO_CONFIG)
    assert params['joint_names'] == ['joint1', 'joint2', 'joint3']
    assert params['gravity'] == [-9.81, 0.0, 0.0]
    for link in ('link1', 'link2', 'link3'):
        assert params[f'{link}.length'] == 1.0 and params[f'{link}.com_distance'] == 0.5
        assert params[f'{link}.mass'] == 50.0
        assert params[f'{link}.inertia'] == [10.0, 0.0, 0.0, 10.0, 0.0, 10.0]
    loaded = load_robot(REPO_CONFIG).inverse_dynamics([0, 1, 2], [1, 2, 3], [3, 2, 1])
    default = load_robot().inverse_dynamics([0, 1, 2], [1, 2, 3], [3, 2, 1])
    np.testing.assert_array_equal(loaded.torque, default.torque)


def test_scalar_and_full_inertia_forms_agree():
    base = config_of(DEFAULTS)
    scalar, full = copy.deepcopy(base), copy.deepcopy(base)
    scalar['link2']['inertia'] = 10.0
    full['link2']['inertia'] = [10.0, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 10.0]
    state = ([0.1, 0.5, -0.3], [0.2, 1.0, 2.0], [1.0, -1.0, 0.5])
    expected = load_robot(base).inverse_dynamics(*state).torque
    for config in (scalar, full):
        np.testing.assert_array_equal(load_robot(config).inverse_dynamics(*state).torque,
                                      expected)


def _with(path, value):
    config = config_of(DEFAULTS)
    node = config
    *parents, leaf = path.split('.')
    for key in parents:
        node = node[key]
    if value is KeyError:
        del node[leaf]
    else:
        node[leaf] = value
    return config


BAD = [
    ('link2.mass', 0.0, r'link2\.mass must be > 0, got 0\.0'),
    ('link3.mass', -5.0, r'link3\.mass must be > 0, got -5\.0'),
    ('link1.mass', 'heavy', r"link1\.mass must be a number, got 'heavy'"),
    ('link1.mass', True, r'link1\.mass must be a number, got True'),
    ('link2.length', -1.0, r'link2\.length must be >= 0, got -1\.0'),
    ('link2.length', math.nan, r'link2\.length must be finite, got nan'),
    ('link3.com_distance', math.inf, r'link3\.com_distance must be finite, got inf'),
    ('link2.com_distance', -0.5, r'link2\.com_distance must be >= 0, got -0\.5'),
    ('link2.inertia', [1.0, 0.0, 0.0, 1.0, 0.0, -1.0],
     r'link2\.inertia must be positive definite, got \[1\.0, 0\.0, 0\.0, 1\.0, 0\.0, -1\.0\]'),
    ('link3.inertia', [1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
     r'link3\.inertia must be symmetric'),
    ('link1.inertia', [1.0, 2.0], r'link1\.inertia must be one number, 6 values'),
    ('link1.inertia', 0.0, r'link1\.inertia must be positive definite, got 0\.0'),
    ('link2.inertia', [1.0, 0.0, 0.0, 1.0, 0.0, math.nan], r'link2\.inertia\[5\] must be finite'),
    ('gravity', [0.0, -9.81], r'gravity must be a list of 3 numbers, got \[0\.0, -9\.81\]'),
    ('gravity', [0.0, math.nan, 0.0], r'gravity\[1\] must be finite, got nan'),
    ('joint_names', ['a', 'a', 'b'], r"joint_names must be distinct, got \['a', 'a', 'b'\]"),
    ('joint_names', ['a', '', 'b'], r'joint_names must be 3 non-empty strings'),
    ('joint_names', ['a', 'b'], r'joint_names must be 3 non-empty strings'),
    ('friction.viscous', [0.0, -1.0, 0.0], r'friction\.viscous\[1\] must be >= 0, got -1\.0'),
    ('friction.coulomb', [0.0, 0.0], r'friction\.coulomb must be a list of 3 numbers'),
    ('link2.mas', 50.0, r"unknown parameter 'link2\.mas'"),
    ('link2.mass', KeyError, r"missing parameter 'link2\.mass'"),
]


@pytest.mark.parametrize('name, value, message', BAD, ids=[f'{n}={v!r}' for n, v, _ in BAD])
def test_bad_parameter_is_rejected_with_its_name_and_value(name, value, message):
    with pytest.raises(ConfigError, match=message):
        load_robot(_with(name, value))


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def _write(tmp_path, text):
    path = tmp_path / 'config.yaml'
    path.write_text(text)
    return path


def test_params_file_round_trip_and_wildcard_section(tmp_path):
    params = {'/**': {'ros__parameters': config_of(DEFAULTS)}}
    model = load_robot(_write(tmp_path, yaml.safe_dump(params)))
    assert model.joint_names == ['joint1', 'joint2', 'joint3']


@pytest.mark.parametrize('text, message', [
    ('a: [1, 2', r'is not valid YAML'),
    ('- 1\n- 2\n', r'must be a ROS 2 params file'),
    ('other_node:\n  ros__parameters: {}\n',
     r'has no "inverse_dynamics: ros__parameters:" section \(found: other_node\)'),
    ('inverse_dynamics:\n  ros__parameters:\n    gravity: !!python/object/apply:os.getcwd []\n',
     r'is not valid YAML'),
])
def test_bad_files_are_rejected(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_robot(_write(tmp_path, text))


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"cannot read config '.*nope\.yaml'"):
        load_robot(tmp_path / 'nope.yaml')


# --- where the default config is found -------------------------------------------------

def test_source_checkout_uses_its_own_files(colcon_install, monkeypatch):
    """Run from the repository (package.xml beside the package): its config/ and urdf/."""
    from prr_dynamics_ros.params.robot import resolve_path
    monkeypatch.setenv('AMENT_PREFIX_PATH', colcon_install.env['AMENT_PREFIX_PATH'])
    assert default_config_path() == REPO / 'config' / 'prr.yaml'
    assert resolve_path('package://prr_dynamics_ros/urdf/prr.urdf') == str(
        REPO / 'urdf' / 'prr.urdf')


@pytest.fixture
def installed_copy(colcon_install, tmp_path):
    """
    Copy the colcon install; its share config gets link2.mass 40 (not 50).

    Beside the installed package (in site-packages, which is no source
    checkout: no package.xml) lie a config/prr.yaml and urdf/prr.urdf with
    link2.mass 70, which must not be used.  Returns (prefix, environment).
    """
    prefix = tmp_path / 'install'
    shutil.copytree(colcon_install.prefix, prefix, symlinks=True)
    share = prefix / 'share' / 'prr_dynamics_ros'
    text = (REPO / 'config' / 'prr.yaml').read_text()
    assert text.count('mass: 50.0') == 3
    (share / 'config' / 'prr.yaml').write_text(text.replace('mass: 50.0', 'mass: 40.0', 2)
                                               .replace('mass: 40.0', 'mass: 50.0', 1))
    site = next(prefix.glob('lib/python3*/site-packages'))
    (site / 'config').mkdir()
    (site / 'config' / 'prr.yaml').write_text(text.replace('mass: 50.0', 'mass: 70.0'))
    (site / 'urdf').mkdir()
    (site / 'urdf' / 'prr.urdf').write_text('<robot name="decoy"/>')
    old = str(colcon_install.prefix)
    env = dict(colcon_install.env)
    for name in ('AMENT_PREFIX_PATH', 'PYTHONPATH', 'PATH'):
        env[name] = env.get(name, '').replace(old, str(prefix))
    return prefix, env


def _table(prefix, env, cwd, *args):
    result = subprocess.run([str(prefix / 'lib' / 'prr_dynamics_ros' / 'dynamics_table'),
                             '--times', '0.5', *map(str, args)],
                            env=env, cwd=cwd, capture_output=True, text=True, timeout=60)
    return result


def test_installed_package_uses_the_installed_config(installed_copy, tmp_path):
    prefix, env = installed_copy
    share = prefix / 'share' / 'prr_dynamics_ros'
    default = _table(prefix, env, tmp_path)
    assert default.returncode == 0, default.stderr
    assert default.stdout == _table(prefix, env, tmp_path, '--config',
                                    share / 'config' / 'prr.yaml').stdout
    assert default.stdout != _table(prefix, env, tmp_path, '--config',
                                    REPO / 'config' / 'prr.yaml').stdout
    code = ('from prr_dynamics_ros.params.files import default_config_path; '
            'from prr_dynamics_ros.params.robot import resolve_path; '
            'from prr_dynamics_ros import load_robot; '
            'print(default_config_path()); '
            "print(resolve_path('package://prr_dynamics_ros/urdf/prr.urdf')); "
            'print(load_robot().chain.joints[1].link.mass)')
    found = subprocess.run([sys.executable, '-c', code], env=env, cwd=tmp_path,
                           capture_output=True, text=True, check=True).stdout.split()
    assert found == [str(share / 'config' / 'prr.yaml'), str(share / 'urdf' / 'prr.urdf'),
                     '40.0']


def test_installed_package_without_its_share_directory(installed_copy, tmp_path):
    prefix, env = installed_copy
    (prefix / 'share' / 'prr_dynamics_ros' / 'config' / 'prr.yaml').unlink()
    missing = _table(prefix, env, tmp_path)
    assert missing.returncode == 2 and 'Traceback' not in missing.stderr
    assert missing.stderr.startswith('dynamics_table: error: cannot find config/prr.yaml')
    assert str(prefix / 'share' / 'prr_dynamics_ros') in missing.stderr
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
     / 'prr_dynamics_ros').unlink()
    unindexed = _table(prefix, env, tmp_path)
    assert unindexed.returncode == 2 and 'Traceback' not in unindexed.stderr
    assert unindexed.stderr.startswith('dynamics_table: error: cannot find config/prr.yaml')
    assert 'ament index' in unindexed.stderr and 'source checkout' in unindexed.stderr
