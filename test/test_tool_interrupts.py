"""
Every offline tool ends a stop signal with its one line and 130/143, leaving nothing.

The signal lands while a library runs an ``exec`` of a string (scipy does while it
is imported, lazily inside process_bag's work): CPython then marks a plain
KeyboardInterrupt as unhandled and ``python -m`` dies by SIGINT at exit, after the
tool has printed its line (seen in 2 of 6 process_bag runs with both cores busy).
The tools raise subclasses from their own handlers (``cli.stop_signals``), which
are not marked.  ``interrupt_in_exec`` runs each tool's main with its work replaced.
"""

import os
import subprocess
import sys

import pytest

from bag_tools import JOINT_STATE, REPO, trajectory, trajectory_messages, write_bag


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp('bag') / 'in', 'mcap',
                     {'/joint_states': (JOINT_STATE, trajectory_messages(trajectory(0.5)))})


def run(tool: str, args: list, signal_name: str = 'INT') -> subprocess.CompletedProcess:
    env = dict(os.environ, STOP_SIGNAL=signal_name,
               PYTHONPATH=os.pathsep.join([str(REPO / 'test'), str(REPO)]))
    return subprocess.run([sys.executable, '-m', 'interrupt_in_exec', tool, *map(str, args)],
                          env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('signal_name, code, word', [('INT', 130, 'interrupted'),
                                                     ('TERM', 143, 'terminated')])
@pytest.mark.parametrize('tool', ['process_bag', 'process_bag --output-dir', 'plot_dynamics',
                                  'compare_effort', 'identify_friction', 'identify_dynamics',
                                  'identify_payload', 'symbolic', 'excitation_trajectory',
                                  'repair_bag'])
def test_a_stop_signal_inside_a_library_exec(tmp_path, bag, tool, signal_name, code, word):
    out = tmp_path / 'out'
    out.mkdir()
    target = out / 'result'
    name = tool.split()[0]
    args, outcome = {
        'process_bag': ([bag, target], f"; nothing written to '{target}'"),
        'process_bag --output-dir': (
            [bag, '--output-dir', target],
            f"; 0 of 1 bags complete in '{target}', nothing written for the others (run "
            'again to finish)'),
        'plot_dynamics': ([bag, '--output', target.with_suffix('.png')],
                          f"; nothing written to '{target.with_suffix('.png')}'"),
        'compare_effort': ([bag, '--json', target.with_suffix('.json'),
                            '--plot', target.with_suffix('.png')], '; nothing written'),
        'identify_friction': ([bag, '--output', target.with_suffix('.yaml')],
                              '; nothing written'),
        'identify_dynamics': ([bag, '--urdf', REPO / 'urdf' / 'prr.urdf', '--gravity', -9.81, 0,
                               0, '--output', target.with_suffix('.yaml')], '; nothing written'),
        'identify_payload': ([bag, '--output', target.with_suffix('.yaml')],
                             '; nothing written'),
        'symbolic': (['--output', target.with_suffix('.md')], '; nothing written'),
        'excitation_trajectory': (['--duration', '1', '--output', target.with_suffix('.csv')],
                                  '; nothing written'),
        'repair_bag': ([bag, target], '; nothing written'),
    }[tool]
    result = run(name, args, signal_name)
    assert result.returncode == code, result.stderr
    assert result.stderr == f'{name}: {word}{outcome}\n'
    assert list(out.iterdir()) == [], 'an output or a temporary file was left'


@pytest.mark.parametrize('tool', ['process_bag', 'plot_dynamics', 'symbolic'])
def test_a_stop_signal_inside_the_commit_leaves_a_complete_output(tmp_path, bag, monkeypatch,
                                                                  capsys, tool):
    """
    SIGINT between the two renames of replacing an output: the new output is in place.

    The commit moves the old output aside, then the new one into place; the
    signal comes right after the first rename (``os.replace`` wrapped to send
    it).  The commit holds it back until both are done: the tool then stops
    (130) with the new output complete, not with neither.
    """
    import signal
    from pathlib import Path

    from prr_dynamics_ros.tools import plot_dynamics, process_bag, symbolic

    out = tmp_path / 'out'
    out.mkdir()
    processed = tmp_path / 'processed'
    assert process_bag.main([str(bag), str(processed), '--quiet']) == 0
    module, target, args = {
        'process_bag': (process_bag, out / 'result', [bag, out / 'result', '--overwrite',
                                                      '--quiet']),
        'plot_dynamics': (plot_dynamics, out / 'result.png',
                          [processed, '--output', out / 'result.png']),
        'symbolic': (symbolic, out / 'result.md', ['--output', out / 'result.md']),
    }[tool]
    if tool == 'process_bag':
        target.mkdir()
        (target / 'old').write_text('the previous output')
    else:
        target.write_text('the previous output')
    replace = os.replace

    def interrupted_replace(source, destination):
        replace(source, destination)
        if Path(destination).parent.name.endswith('.old'):  # the old output moved aside
            os.kill(os.getpid(), signal.SIGINT)

    capsys.readouterr()
    monkeypatch.setattr(os, 'replace', interrupted_replace)
    assert module.main([str(a) for a in args]) == 130
    assert capsys.readouterr().err == (f'{tool}: interrupted; the outputs were complete and '
                                       'are written\n')
    assert [p.name for p in out.iterdir()] == [target.name], 'a temporary path was left'
    if tool == 'process_bag':
        assert (target / 'metadata.yaml').is_file() and not (target / 'old').exists()
    else:
        assert target.read_bytes() != b'the previous output' and target.stat().st_size > 100
