"""The ROS 2 package as colcon and ros2cli see it: package.xml, type, installed layout."""

import importlib.metadata
import importlib.util
import os
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

from conftest import PACKAGE, REPO

COLCON = str(Path(sys.executable).with_name('colcon'))


def test_package_xml_is_format_3_with_the_declared_dependencies():
    root = ElementTree.parse(REPO / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert root.find('export/build_type').text == 'ament_python'
    exec_deps = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'sensor_msgs', 'std_msgs', 'python3-numpy', 'python3-yaml'} <= exec_deps
    test_deps = {e.text for e in root.findall('test_depend')}
    assert {'ament_flake8', 'ament_pep257', 'python3-pytest'} <= test_deps
    assert root.findtext('license')
    assert (REPO / 'LICENSE').is_file()


#: What the tests import beyond the package's own dependencies, and how package.xml names it:
#: a rosdep key, or (no key) the PyPI requirement that its comments and the README install.
TEST_ONLY = {'mujoco': 'python3-mujoco-pip', 'pandas': 'python3-pandas',
             'dask': 'dask[distributed]==', 'pyarrow': 'pyarrow=='}


def test_the_test_dependencies_are_installed_and_declared():
    """``colcon test`` needs them: missing, the suite fails (it does not skip them)."""
    text = (REPO / 'package.xml').read_text()
    root = ElementTree.fromstring(text)
    test_deps = {e.text for e in root.findall('test_depend')}
    readme = (REPO / 'README.md').read_text()
    workspace = readme[readme.index('## Quick start: a ROS 2 Jazzy workspace'):]
    workspace = workspace[:workspace.index('\n## ', 1)]
    for module, declared in TEST_ONLY.items():
        assert importlib.util.find_spec(module), f'{module} is missing: pip install -r ' \
                                                 'requirements-test.txt'
        if declared.endswith('=='):
            assert declared in text, f'package.xml does not say to pip install {declared}'
            assert declared in workspace, f'the README workspace does not pip install {module}'
        else:
            assert declared in test_deps, f'{declared} is not a test_depend of package.xml'


def test_colcon_identifies_an_ament_python_package():
    result = subprocess.run([COLCON, 'list', '--base-paths', str(REPO)], capture_output=True,
                            text=True, check=True, cwd=REPO)
    assert result.stdout.split() == [PACKAGE, str(REPO), '(ros.ament_python)']


def test_colcon_build_installs_the_ament_index_share_and_executables(colcon_install):
    prefix = colcon_install.prefix
    assert (prefix / 'share/ament_index/resource_index/packages' / PACKAGE).is_file()
    assert (prefix / 'share' / PACKAGE / 'package.xml').is_file()
    assert (prefix / 'share' / PACKAGE / 'config' / 'prr.yaml').is_file()
    site = next(prefix.glob('lib/python3*/site-packages'))
    dist = next(importlib.metadata.distributions(path=[str(site)]))
    assert dist.metadata['Name'].replace('-', '_') == PACKAGE
    scripts = {ep.name for ep in dist.entry_points if ep.group == 'console_scripts'}
    assert 'dynamics_table' in scripts
    for name in scripts:
        path = colcon_install.executable(name)
        assert path.is_file() and os.access(path, os.X_OK), name


def test_ament_index_finds_the_package_and_the_executable_runs(colcon_install):
    env = colcon_install.env
    code = ('from ament_index_python.packages import get_package_prefix, '
            'get_package_share_directory as share; '
            f"print(get_package_prefix('{PACKAGE}')); print(share('{PACKAGE}'))")
    found = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                           text=True, check=True).stdout.split()
    assert found == [str(colcon_install.prefix), str(colcon_install.prefix / 'share' / PACKAGE)]
    # What `ros2 run prr_dynamics_ros dynamics_table` does: execute <prefix>/lib/<pkg>/<exe>,
    # here from outside the source tree, so the installed module and config are used.
    result = subprocess.run([str(colcon_install.executable('dynamics_table')), '--times', '0'],
                            env=env, capture_output=True, text=True, cwd=colcon_install.workspace)
    assert result.returncode == 0, result.stderr
    assert 'joint3' in result.stdout and 'torque' in result.stdout
    assert str(colcon_install.prefix) in subprocess.run(
        [sys.executable, '-c', 'import prr_dynamics_ros; print(prr_dynamics_ros.__file__)'],
        env=env, capture_output=True, text=True, cwd=colcon_install.workspace).stdout


def test_dynamics_table_rejects_a_bad_config(tmp_path, colcon_install):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('inverse_dynamics:\n  ros__parameters:\n    joint_names: [a]\n')
    result = subprocess.run([str(colcon_install.executable('dynamics_table')), '--config',
                             str(bad)], env=colcon_install.env, capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip() == "dynamics_table: error: missing parameter 'gravity'"


def test_the_test_workspace_copies_a_source_tree_without_git(tmp_path):
    """A release tarball has no .git: its files, without what .gitignore names, are copied."""
    from conftest import source_files
    for name in ('package.xml', 'prr_dynamics_ros/core/model.py', 'doc/node.md', '.gitignore',
                 '.venv/bin/python', 'build/prr_dynamics_ros/x', 'install/setup.bash',
                 'log/latest', 'output/demo/a.png', 'test/__pycache__/t.cpython-311.pyc',
                 'prr_dynamics_ros.egg-info/PKG-INFO', '.pytest_cache/v', 'stale.pyc',
                 'doc/build/kept.md'):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text('x')
    (tmp_path / '.gitignore').write_text((REPO / '.gitignore').read_text())
    assert source_files(tmp_path) == ['.gitignore', 'doc/node.md', 'package.xml',
                                      'prr_dynamics_ros/core/model.py']
    listed = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard'], cwd=REPO,
                            capture_output=True, text=True)
    if listed.returncode == 0:   # a git checkout: the walk lists what git lists
        walked = source_files(REPO, use_git=False)
        assert walked == sorted(n for n in listed.stdout.splitlines() if (REPO / n).is_file())
