"""
Benchmark the start-up of the offline tools: whole processes, against the interpreter's floor.

Each figure is the median of ``--runs`` (default 3) fresh processes, timed by
this one from the child's start to its exit, the commands of a group
interleaved run by run so that a change of the machine's load hits them all:

* the floor: ``python -c "import numpy; from rosbags.highlevel import AnyReader"``,
  the interpreter with numpy and rosbags' reader, which any bag tool needs;
* ``process_bag --help``;
* ``process_bag IN OUT --quiet`` over a 1 s, 1 kHz bag of positions,
  velocities and efforts (the default pipeline, external torque included);

with their ratios to the floor (targets: ``--help`` <= 2x, the 1 s bag <= 3x).
Then many short bags: ``--bags`` (7) bags of ``--seconds`` (20) s at 1 kHz
through ``process_bag BAGS --output-dir DIR --parquet``, ``--jobs 1`` against
``--jobs 2``, interleaved, medians, and whether their outputs are identical
(target: ``--jobs 2`` >= 1.6x faster).

The kernels are those of the environment (``PRR_DYNAMICS_COMPILE``: compiled by
default), loaded from a cache of this run made before the timed runs.  Each run
starts with the inputs in the page cache and without dirty pages of an earlier
run.  ``PYTHONDONTWRITEBYTECODE`` is said too: with it set, every start compiles
this package's sources again (no ``__pycache__``).

Run by hand: ``make bench-startup`` or
``python benchmarks/bench_startup.py [--runs 3] [--bags 7] [--seconds 20]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'benchmarks'))

from bench_process_bag import generate  # noqa: E402
from common import digest, machine  # noqa: E402

FLOOR = 'import numpy; from rosbags.highlevel import AnyReader'
TOOL = [sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag']


def timed(command: Sequence[str], env: dict[str, str],
          before: Callable[[], None] = lambda: None) -> float:
    """Return the wall time [s] of ``command`` from its start to its exit (after ``before``)."""
    before()
    os.sync()
    began = time.perf_counter()
    result = subprocess.run(list(command), env=env, capture_output=True, text=True)
    elapsed = time.perf_counter() - began
    if result.returncode:
        raise SystemExit(f'{" ".join(command)} failed ({result.returncode}):\n{result.stderr}')
    return elapsed


def interleaved(commands: dict[str, tuple[Sequence[str], Callable[[], None]]],
                env: dict[str, str], runs: int) -> dict[str, list[float]]:
    """Return name -> wall times of ``runs`` runs of each command, the order turning per run."""
    names = list(commands)
    times: dict[str, list[float]] = {name: [] for name in names}
    for run in range(runs):
        for name in names[run % len(names):] + names[:run % len(names)]:
            command, before = commands[name]
            times[name].append(timed(command, env, before))
    return times


def show(times: dict[str, list[float]], base: str) -> dict[str, float]:
    """Print the median, min and max of each, and its ratio to ``base``; return the medians."""
    medians = {name: statistics.median(values) for name, values in times.items()}
    for name, values in times.items():
        print(f'  {name:<28} median {medians[name]:6.3f} s  (min {min(values):.3f}, max '
              f'{max(values):.3f})  {medians[name] / medians[base]:5.2f}x the time of {base}')
    return medians


def main() -> int:
    """Make the bags, time the commands, print the figures and the targets."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=3, help='runs of each command (median)')
    parser.add_argument('--bags', type=int, default=7, help='short bags (default 7)')
    parser.add_argument('--seconds', type=float, default=20.0,
                        help='length of each short bag at 1 kHz (default 20)')
    args = parser.parse_args()
    print(machine())
    print(f'PRR_DYNAMICS_COMPILE={os.environ.get("PRR_DYNAMICS_COMPILE", "(unset: compiled)")}, '
          f'PYTHONDONTWRITEBYTECODE={os.environ.get("PYTHONDONTWRITEBYTECODE", "(unset)")}')
    with tempfile.TemporaryDirectory(prefix='bench_startup.') as scratch:
        root = Path(scratch)
        path = os.pathsep.join(filter(None, [str(REPO), os.environ.get('PYTHONPATH')]))
        env = dict(os.environ, PYTHONPATH=path, PRR_DYNAMICS_CACHE_DIR=str(root / 'cache'))
        one = root / 'one_second'
        generate(one, 1000, 1000.0, 'mcap')
        short = root / 'short'
        short.mkdir()
        generate(short / 'bag0', round(args.seconds * 1000), 1000.0, 'mcap')
        for k in range(1, args.bags):
            shutil.copytree(short / 'bag0', short / f'bag{k}')
        for path in root.rglob('*'):
            if path.is_file():
                path.read_bytes()
        out = root / 'out'

        def fresh(path: Path) -> Callable[[], None]:
            return lambda: shutil.rmtree(path, ignore_errors=True)

        timed([*TOOL, str(one), str(out), '--quiet'], env, fresh(out))   # fills the cache
        print(f'\nstart-up, median of {args.runs} whole processes each, interleaved:')
        times = interleaved({
            'floor (numpy + rosbags)': ([sys.executable, '-c', FLOOR], lambda: None),
            'process_bag --help': ([*TOOL, '--help'], lambda: None),
            'process_bag, 1 s bag': ([*TOOL, str(one), str(out), '--quiet'], fresh(out)),
        }, env, args.runs)
        medians = show(times, 'floor (numpy + rosbags)')
        floor = medians['floor (numpy + rosbags)']
        print(f'  targets: --help {medians["process_bag --help"] / floor:.2f}x <= 2x, '
              f'1 s bag {medians["process_bag, 1 s bag"] / floor:.2f}x <= 3x the floor')

        print(f'\n{args.bags} bags of {args.seconds:g} s at 1 kHz, --output-dir, --parquet, '
              f'median of {args.runs}, interleaved:')
        outputs = {jobs: root / f'jobs{jobs}' for jobs in ('1', '2')}
        digests: dict[str, set[str]] = {jobs: set() for jobs in outputs}

        def command(jobs: str) -> list[str]:
            return [*TOOL, str(short), '--output-dir', str(outputs[jobs]), '--quiet',
                    '--parquet', '--jobs', jobs]

        def before(jobs: str) -> Callable[[], None]:
            def clear() -> None:
                if outputs[jobs].exists():
                    digests[jobs].add(digest(outputs[jobs]))
                shutil.rmtree(outputs[jobs], ignore_errors=True)
            return clear

        times = interleaved({'--jobs 1': (command('1'), before('1')),
                             '--jobs 2': (command('2'), before('2'))}, env, args.runs)
        for jobs in outputs:
            before(jobs)()
        medians = show(times, '--jobs 1')
        same = len(digests['1'] | digests['2']) == 1
        print(f'  target: --jobs 2 {medians["--jobs 1"] / medians["--jobs 2"]:.2f}x faster '
              f'than --jobs 1 (>= 1.6x); outputs identical across runs and --jobs: '
              f'{"yes" if same else "NO"}')
    print(f'\nat the end: {machine()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
