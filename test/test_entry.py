"""A stop signal while an executable imports its modules ends it cleanly, without a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
NODES = ('inverse_dynamics_node', 'trajectory_publisher')
TOOLS = ('process_bag', 'plot_dynamics', 'compare_effort', 'identify_friction',
         'identify_dynamics', 'identify_payload', 'dynamics_table', 'symbolic',
         'excitation_trajectory', 'repair_bag')

#: Runs an entry point with a finder that sends the signal to the process when the import of
#: numpy starts, i.e. in the middle of the tool's imports (before any main() runs).
SIGNAL_DURING_IMPORT = '''
import os, signal, sys
class SignalOnImport:
    def find_spec(self, name, path=None, target=None):
        if name == 'numpy':
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.{signal})
        return None
import prr_dynamics_ros.entry as entry
assert 'numpy' not in sys.modules, 'the entry points import numpy before the handlers'
sys.meta_path.insert(0, SignalOnImport())
sys.argv = ['{name}']
sys.exit(getattr(entry, '{name}')())
'''


def run_entry(name: str, signal: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, '-c', SIGNAL_DURING_IMPORT.format(
        name=name, signal=signal)], capture_output=True, text=True, env=env, timeout=120)


@pytest.mark.parametrize('name', NODES)
@pytest.mark.parametrize('signal', ['SIGINT', 'SIGTERM'])
def test_node_stopped_while_importing_exits_zero(name, signal):
    result = run_entry(name, signal)
    assert result.returncode == 0, result.stderr
    assert result.stdout == '' and result.stderr == ''


@pytest.mark.parametrize('name', TOOLS)
def test_tool_interrupted_while_importing_says_nothing_done(name):
    result = run_entry(name, 'SIGINT')
    assert result.returncode == 130, result.stderr
    assert result.stderr == f'{name}: interrupted while starting; nothing done\n'


def test_tool_terminated_while_importing():
    result = run_entry('process_bag', 'SIGTERM')
    assert result.returncode == 143, result.stderr
    assert result.stderr == 'process_bag: terminated while starting; nothing done\n'


def test_without_a_signal_main_runs():
    env = dict(os.environ, PYTHONPATH=str(REPO))
    result = subprocess.run([sys.executable, '-c', 'import sys, prr_dynamics_ros.entry as e; '
                             "sys.argv = ['process_bag', '--help']; sys.exit(e.process_bag())"],
                            capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 0 and result.stdout.startswith('usage: process_bag'), result


def test_main_runs_with_the_imports_frozen_and_freezes_what_it_made():
    """run_frozen: the collector skips the imports' objects during main, and all after it."""
    code = ('import gc, sys, prr_dynamics_ros.entry as e, prr_dynamics_ros.tools.cli\n'
            'assert gc.get_freeze_count() == 0\n'
            'during, made = [], []\n'
            'def main():\n'
            '    during.append(gc.get_freeze_count())\n'
            '    made.extend([[k] for k in range(1000)])\n'
            '    raise SystemExit(7)\n'
            'try:\n'
            '    e.run_frozen(main)\n'
            'finally:\n'
            '    print(during[0], gc.get_freeze_count() - during[0])')
    env = dict(os.environ, PYTHONPATH=str(REPO))
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            env=env, timeout=120)
    assert result.returncode == 7, result.stderr
    before, after = map(int, result.stdout.split())
    assert before > 10_000 and after >= 1000
