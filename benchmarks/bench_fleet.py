"""
Benchmark the many-bags runner: ``--jobs 1`` against ``--jobs 2`` and a Dask cluster, in one run.

Generates 16 one-minute 1 kHz JointState bags (one bag of the report
trajectory, copied; 960,000 messages in all), then times, as subprocesses
(interpreter start-up, imports and worker start-up included),

* ``process_bag BAGS --output-dir OUT --jobs 1``,
* ``... --jobs 2``,
* ``... --scheduler ADDRESS`` on a ``LocalCluster(n_workers=2, processes=True,
  threads_per_worker=1)`` started beforehand (its start-up is printed apart:
  a cluster outlives one run),

``--rounds`` times, in an order that turns round by round, the best of each
counting, so that a change in the load of a shared machine hits all three.
Each run starts with the inputs in the page cache (read before the first
round) and no dirty pages of an earlier run (``sync``; each output is hashed
and removed after its run).  Prints the ratios to ``--jobs 1`` (target for
``--jobs 2`` on 2 cores: >= 1.7x), checks that the three wrote the same bytes,
and the load average before and after.

Beside them, in each round, the two ceilings that no code change moves:

* the machine's: the same CPU-bound loop (Python and numpy in cache) and a
  memory-bound one (copies of 64 MB arrays) run twice in one process
  against once in each of two processes at the same time (the best time of
  each over the rounds): what two processes gain here on perfectly
  parallel work;
* the run's start-up: ``--jobs 1`` over one 1-second bag (interpreter,
  imports, the robot, the estimator's first loads).  ``--jobs 2`` pays it
  once too (its workers are forked from the client after it), so with the
  bags split evenly over two cores it is at best
  ``T1 / (start-up + (T1 - start-up) / 2)`` faster than ``T1``, the
  ``--jobs 1`` time.

The CPU time of each run (the command and its pool workers, from
``RUSAGE_CHILDREN``; not measurable for the cluster's workers) and the cores
it kept busy (CPU time / wall time) show the work itself, which a busy
machine changes less than the wall time.

Run by hand: ``python benchmarks/bench_fleet.py [--bags 16] [--minutes 1] [--parquet]``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'benchmarks'))

from bench_process_bag import generate  # noqa: E402
from common import digest  # noqa: E402

#: The ceiling loops' sizes: about 0.3 s each per unit on this machine.
LOOP_STEPS = 4_000_000
COPY_BYTES = 64 * 2**20
COPIES = 60


def load() -> str:
    """Return the load averages (1, 5, 15 min) and the core count."""
    one, five, fifteen = os.getloadavg()
    return f'load average {one:.2f}, {five:.2f}, {fifteen:.2f} on {os.cpu_count()} cores'


def cpu_of_children() -> float:
    """Return the CPU time [s] (user + system) of every finished, waited-for descendant."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run(inputs: Path, output: Path, extra: list[str]) -> tuple[float, float]:
    """
    Run the fleet over ``inputs`` into a fresh ``output``; return wall and CPU time [s].

    The CPU time is the command's and its pool workers' (not a Dask cluster's).
    """
    shutil.rmtree(output, ignore_errors=True)
    os.sync()
    command = [sys.executable, '-m', 'prr_dynamics_ros.tools.fleet', str(inputs),
               '--output-dir', str(output), '--quiet', *extra]
    cpu = cpu_of_children()
    began = time.perf_counter()
    result = subprocess.run(command, env=dict(os.environ, PYTHONPATH=str(REPO)),
                            capture_output=True, text=True)
    elapsed = time.perf_counter() - began
    if result.returncode:
        raise SystemExit(f'{" ".join(command)} failed ({result.returncode}):\n{result.stderr}')
    return elapsed, cpu_of_children() - cpu


def warm(inputs: Path) -> None:
    """Read every input file once, so that every run finds them in the page cache."""
    for path in inputs.rglob('*'):
        if path.is_file():
            path.read_bytes()


def _loop(units: int) -> None:
    """CPU-bound work: a Python loop and numpy on arrays that stay in the caches."""
    values = np.linspace(0.0, 1.0, 4096)
    total = 0.0
    for step in range(units * LOOP_STEPS):
        total += step % 7
        if step % 1000 == 0:
            values = np.sin(values) * 0.5 + 0.25
    if total < 0:
        raise AssertionError


def _copies(units: int) -> None:
    """Memory-bound work: copies of an array much larger than the caches."""
    source = np.ones(COPY_BYTES // 8)
    target = np.empty_like(source)
    for _ in range(units * COPIES):
        np.copyto(target, source)


def _timed(work, units: int, processes: int) -> float:
    """Return the wall time [s] of ``processes`` processes each doing ``units`` at once."""
    context = multiprocessing.get_context('spawn')   # this process runs the cluster's threads
    start = context.Barrier(processes + 1)
    children = [context.Process(target=_after, args=(start, work, units))
                for _ in range(processes)]
    for child in children:
        child.start()
    start.wait()   # every child started and imported
    began = time.perf_counter()
    for child in children:
        child.join()
    return time.perf_counter() - began


def _after(start, work, units: int) -> None:
    start.wait()
    work(units)


def ceilings() -> dict[str, tuple[float, float]]:
    """Return kind -> wall times [s] of 2 units in 1 process and of 1 unit in each of 2."""
    return {name: (_timed(work, 2, 1), _timed(work, 1, 2))
            for name, work in (('CPU-bound loop', _loop), ('memory copies', _copies))}


def main() -> None:
    """Generate the bags, time the three runners and the ceilings, print figures and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--bags', type=int, default=16)
    parser.add_argument('--minutes', type=float, default=1.0)
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--parquet', action='store_true', help='also write the Parquet dataset')
    args = parser.parse_args()
    from distributed import LocalCluster

    print(f'before: {load()}')
    with tempfile.TemporaryDirectory(prefix='bench_fleet_') as scratch:
        root = Path(scratch)
        inputs, short = root / 'bags', root / 'short'
        inputs.mkdir()
        short.mkdir()
        count = int(args.minutes * 60 * 1000)
        generate(inputs / 'bag00', count, 1000.0, 'mcap')
        for k in range(1, args.bags):
            shutil.copytree(inputs / 'bag00', inputs / f'bag{k:02d}')
        generate(short / 'one_second', 1000, 1000.0, 'mcap')
        warm(inputs)
        total = count * args.bags
        print(f'{args.bags} bags of {count} messages (1 kHz, {args.minutes:g} min), '
              f'{total} in all{", with --parquet" if args.parquet else ""}')
        began = time.perf_counter()
        with LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                          dashboard_address=':0', silence_logs=40) as cluster:
            print(f'LocalCluster(n_workers=2, processes=True, threads_per_worker=1) started in '
                  f'{time.perf_counter() - began:.2f} s')
            extra = ['--parquet'] if args.parquet else []
            runners = {'--jobs 1': ['--jobs', '1'], '--jobs 2': ['--jobs', '2'],
                       'dask (2 workers)': ['--scheduler', cluster.scheduler_address]}
            folders = dict(zip(runners, ('jobs1', 'jobs2', 'dask')))
            names = list(runners)
            best = {name: float('inf') for name in [*runners, 'start-up']}
            limits = {kind: [math.inf, math.inf] for kind in ('CPU-bound loop', 'memory copies')}
            digests: dict[str, set[str]] = {name: set() for name in runners}
            for round_ in range(args.rounds):
                for kind, (one, two) in ceilings().items():
                    limits[kind] = [min(limits[kind][0], one), min(limits[kind][1], two)]
                    print(f'  round {round_ + 1}: machine, {kind:<14} 1 process {one:5.2f} s, '
                          f'2 processes {two:5.2f} s: {one / two:4.2f}x  ({load()})')
                seconds, _ = run(short, root / 'short_out', ['--jobs', '1'])
                best['start-up'] = min(best['start-up'], seconds)
                print(f'  round {round_ + 1}: start-up (1 s bag)  {seconds:6.2f} s')
                for name in names[round_ % 3:] + names[:round_ % 3]:
                    seconds, cpu = run(inputs, root / folders[name], runners[name] + extra)
                    best[name] = min(best[name], seconds)
                    cores = f'{cpu / seconds:4.2f} cores' if 'dask' not in name else ''
                    print(f'  round {round_ + 1}: {name:<17} {seconds:6.2f} s, CPU '
                          f'{cpu:6.2f} s {cores:<10}  ({load()})')
                    digests[name].add(digest(root / folders[name]))
                    shutil.rmtree(root / folders[name])
        base = best['--jobs 1']
        print(f'best of {args.rounds}:')
        for name in runners:
            seconds = best[name]
            print(f'  {name:<17} {seconds:6.2f} s = {total / seconds:>10,.0f} samples/s   '
                  f'{base / seconds:4.2f}x --jobs 1')
        startup = best['start-up']
        bound = base / (startup + (base - startup) / 2)
        print(f'ratio --jobs 1 / --jobs 2: {base / best["--jobs 2"]:.2f}x (target >= 1.7x); '
              f'--jobs 1 / dask: {base / best["dask (2 workers)"]:.2f}x')
        print('ceilings: the machine, 2 processes against 1 on parallel work (best times): '
              + ', '.join(f'{kind} {one / two:.2f}x' for kind, (one, two) in limits.items())
              + f'; start-up {startup:.2f} s paid once by both, the bags split evenly over 2 '
              f'cores: {bound:.2f}x')
        same = len(set().union(*digests.values())) == 1
        print(f'outputs identical across the three and the rounds: {"yes" if same else "NO"}')
    print(f'after: {load()}')


if __name__ == '__main__':
    main()
