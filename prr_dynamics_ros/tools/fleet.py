"""
``process_bag INPUT... --output-dir DIR``: many bags at once, in parallel or on a Dask cluster.

Each input bag gets ``DIR/<name>``, the bag the single-bag form
``process_bag INPUT DIR/<name>`` writes (byte for byte), computed by
:func:`.bag_processing.process` in a worker and staged as the single-bag form
stages it.  Options:

* ``--csv``: also ``DIR/<name>.csv``, the single-bag form's ``--csv`` table;
* ``--parquet``: also one Parquet dataset for all bags,
  ``DIR/dynamics.parquet/bag=<name>/part-0.parquet`` (hive partitioned by
  bag name; columns in :mod:`..io.parquet`);
* ``--jobs N``: N worker processes on this machine (default: all cores),
  forked (on Linux) from the client once it has imported everything and
  built the robot, so that they start at once; each runs its batches in
  ``cores // N`` threads;
* ``--scheduler ADDRESS``: one task per bag on a Dask distributed cluster,
  whose workers must see INPUT and DIR under the same paths.

When every output of a bag is in place, a marker ``DIR/.<name>.complete``
(JSON: the input's identity, the options, the run's figures) is renamed in
last, beside the bag so that bag readers never see it.  A second run skips
the bags whose marker matches; anything without a marker is redone.  A bag
that fails is reported in the summary table and the others go on.

Exit codes: 0 all done or skipped, 1 a bag failed (or bad input paths),
2 bad usage or config, 130 interrupted, 143 terminated.
"""

from __future__ import annotations

import argparse
import functools
import gc
import hashlib
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
import uuid
from concurrent.futures import as_completed, ProcessPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence
from urllib.parse import quote

import numpy as np

from . import bag_processing
from .cli import (add_robot_arguments, raise_stop, report_stop, robot_from_arguments, Staged,
                  stop_signals, Terminated)
from .bag_processing import process
from ..core.errors import ConfigError
from ..core.model import RobotModel
from ..core.dynamics.kernels import THREADS_ENV
from ..io import bags
from ..io.bags import BagError
from ..io.parquet import ParquetSampleWriter
from ..schema import JOINT_STATES_BAG, OUTPUT_NAMESPACE, published_terms

PROG = 'process_bag'
#: The optional dependency of ``--scheduler``, as users install it.
DASK_REQUIREMENT = 'dask[distributed]==2026.8.0'
#: Files taken as bags (rosbag2 mcap or sqlite3 without metadata.yaml, ROS 1).
BAG_SUFFIXES = ('.mcap', '.db3', '.bag')
#: The Parquet dataset directory under DIR and the file of each partition.
PARQUET_DATASET = 'dynamics.parquet'
PARQUET_PART = 'part-0.parquet'
MARKER_SUFFIX = '.complete'


class FleetError(Exception):
    """A problem found before any work: the message and the exit code."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Job:
    """One bag's work: everything a worker needs, small and picklable."""

    name: str
    source: str
    output_dir: str
    topic: str
    storage: str
    csv: bool
    parquet: bool
    #: The robot options of :func:`.cli.add_robot_arguments`, as (name, value) pairs.
    robot: tuple[tuple[str, object], ...]
    #: The SHA-256 of the robot's files (config, URDF), as (option, digest) pairs.
    robot_files: tuple[tuple[str, str], ...]
    #: The keywords of :func:`.bag_processing.process` of the processing options, as pairs.
    options: tuple[tuple[str, object], ...]
    #: What the marker must match for a later run to skip the bag: input and options.
    identity: dict


# ------------------------------------------------------------------------ inputs

def bag_name(path: Path) -> str:
    """Return the output name of a bag: a directory's name, a file's stem."""
    path = path.resolve() if path.name in ('', '.', '..') else path
    return path.stem if path.is_file() and path.suffix in BAG_SUFFIXES else path.name


def _is_bag_dir(path: Path) -> bool:
    return (path / 'metadata.yaml').is_file()


def _search(root: Path, exclude: Path) -> Iterator[Path]:
    """Yield the bags under directory ``root`` (not under ``exclude`` nor hidden directories)."""
    for directory, subdirectories, files in os.walk(root):
        here = Path(directory)
        if _is_bag_dir(here):
            subdirectories.clear()
            yield here
            continue
        subdirectories[:] = sorted(d for d in subdirectories if not d.startswith('.')
                                   and (here / d).resolve() != exclude)
        yield from (here / f for f in sorted(files)
                    if Path(f).suffix in BAG_SUFFIXES and not f.startswith('.'))


def find_bags(inputs: Sequence[Path], exclude: Path) -> list[Path]:
    """
    Return the bags that ``inputs`` name, in order, each once.

    An input is a bag (a directory with metadata.yaml, or a file) or a
    directory searched for bags (directories with metadata.yaml, .mcap,
    .db3 and .bag files), skipping ``exclude`` (the output directory) and
    hidden directories.  Raises :class:`FleetError` for a missing input or
    a directory without bags.
    """
    found: dict[Path, Path] = {}
    for given in inputs:
        if not given.exists():
            raise FleetError(f'input {str(given)!r} does not exist', 1)
        if given.is_dir() and not _is_bag_dir(given):
            bags_here = list(_search(given, exclude))
            if not bags_here:
                raise FleetError(f'no bags in directory {str(given)!r} (a rosbag2 bag is a '
                                 'directory with metadata.yaml, or an .mcap or .db3 file; a '
                                 'ROS 1 bag is a .bag file)', 1)
        else:
            bags_here = [given]
        for bag in bags_here:
            found.setdefault(bag.resolve(), bag)
    return list(found.values())


def _check_names(sources: Sequence[Path], output_dir: Path) -> dict[str, Path]:
    """Return name -> bag; FleetError for two bags of one name or an output over an input."""
    by_name: dict[str, list[Path]] = {}
    for source in sources:
        by_name.setdefault(bag_name(source), []).append(source)
    clashes = {name: paths for name, paths in by_name.items() if len(paths) > 1}
    if clashes:
        text = '; '.join(f'{name!r}: ' + ', '.join(repr(str(p)) for p in paths)
                         for name, paths in sorted(clashes.items()))
        raise FleetError(f'inputs with the same name would write the same output: {text}')
    out = output_dir.resolve()
    for name, (source,) in by_name.items():
        if name == PARQUET_DATASET:
            raise FleetError(f'bag {str(source)!r}: its name {name!r} is the Parquet dataset\'s')
        target, where = out / name, source.resolve()
        if where == target or target in where.parents or where in target.parents:
            raise FleetError(f'output {str(output_dir / name)!r} would overwrite the input '
                             f'bag {str(source)!r}')
    return {name: paths[0] for name, paths in by_name.items()}


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _input_identity(source: Path) -> list:
    """Return [relative name, size, mtime_ns] of every file of the bag (changes if it does)."""
    files = sorted(p for p in source.rglob('*') if p.is_file()) if source.is_dir() else [source]
    return [[str(f.relative_to(source) if source.is_dir() else f.name), f.stat().st_size,
             f.stat().st_mtime_ns] for f in files]


#: The options of :func:`.cli.add_robot_arguments` that take several values.
_LISTS = ('fixed_joints', 'gravity', 'payload_com', 'payload_inertia')


def _robot_options(args: argparse.Namespace) -> tuple[tuple[str, object], ...]:
    """Return the robot options with paths made absolute (workers may run elsewhere)."""
    urdf = args.urdf
    if urdf is not None and '://' not in urdf:
        urdf = str(Path(urdf).resolve())
    options = {'config': str(args.config.resolve()) if args.config else None, 'urdf': urdf,
               'root_link': args.root_link, 'tip_link': args.tip_link,
               'fixed_joints': args.fixed_joints, 'gravity': args.gravity,
               'payload_mass': args.payload_mass, 'payload_com': args.payload_com,
               'payload_inertia': args.payload_inertia}
    return tuple((key, tuple(value) if key in _LISTS and value is not None else value)
                 for key, value in options.items())


def _robot_files(robot: tuple[tuple[str, object], ...]) -> tuple[tuple[str, str], ...]:
    """Return (option, SHA-256) of the robot's config and URDF files that exist."""
    paths = ((key, dict(robot)[key]) for key in ('config', 'urdf'))
    return tuple((key, _file_digest(Path(value))) for key, value in paths
                 if value is not None and Path(value).is_file())


def _settings(args: argparse.Namespace, robot: tuple[tuple[str, object], ...],
              files: tuple[tuple[str, str], ...], options: tuple[tuple[str, object], ...]
              ) -> dict:
    """Return the options an output depends on (with the robot files' contents' digests)."""
    return {'topic': args.topic, 'storage': args.storage,
            'robot': {key: list(value) if isinstance(value, tuple) else value
                      for key, value in robot if not key.startswith('payload_')
                      or value is not None}, 'robot_files': dict(files),
            'processing': {key: list(value) if isinstance(value, tuple) else value
                           for key, value in options}}


# ------------------------------------------------------------------------ worker

@functools.lru_cache(maxsize=4)
def robot_model(robot: tuple[tuple[str, object], ...], files: tuple[tuple[str, str], ...]
                ) -> RobotModel:
    """
    Return the robot of the robot options ``robot``, built once per process.

    ``files`` (the digests of the robot's files) is part of the key only: a
    long-lived worker (a Dask worker serves run after run) builds the robot
    again when its config or URDF file has changed.  The client builds it
    first (to check the options) and the pool workers it forks inherit it.
    """
    options = {key: list(value) if key in _LISTS and value is not None else value
               for key, value in robot}
    options['config'] = Path(options['config']) if options['config'] else None
    return robot_from_arguments(argparse.Namespace(**options))


def marker_path(output_dir: Path, name: str) -> Path:
    """Return the marker of a complete output: ``DIR/.<name>.complete``."""
    return output_dir / f'.{name}{MARKER_SUFFIX}'


def partition_dir(output_dir: Path, name: str) -> Path:
    """Return the bag's partition of the Parquet dataset (the name percent-encoded)."""
    return output_dir / PARQUET_DATASET / f'bag={quote(name, safe="")}'


def _outputs(job: Job) -> dict[str, Path]:
    """Return what the job writes: kind -> path."""
    directory = Path(job.output_dir)
    paths = {'bag': directory / job.name}
    if job.csv:
        paths['csv'] = directory / f'{job.name}.csv'
    if job.parquet:
        paths['parquet'] = partition_dir(directory, job.name) / PARQUET_PART
    return paths


def _result(job: Job, status: str, **figures: object) -> dict:
    result = {'bag': job.name, 'source': job.source, 'status': status, 'samples': 0,
              'dropped': 0, 'reasons': {}, 'messages': 0, 'seconds': 0.0, 'message': '',
              'recovered': ''}
    result.update(figures)
    return result


def _describe(error: BaseException) -> str:
    if isinstance(error, OSError):
        return f'{error.strerror or error}{f": {error.filename}" if error.filename else ""}'
    if isinstance(error, (BagError, ConfigError)):
        return str(error)
    return f'internal error: {type(error).__name__}: {error}'


def _compute(job: Job, model: RobotModel, output: Path, csv_path: Path | None,
             parquet_path: Path | None) -> bag_processing.Summary:
    """Run ``process`` into the staged paths, the Parquet table fed as a sink."""
    types = [joint.type for joint in model.chain.joints]
    with (open(csv_path, 'w', encoding='utf-8', newline='') if csv_path
          else nullcontext()) as csv, \
            (ParquetSampleWriter(parquet_path, model.joint_names, published_terms(model), types)
             if parquet_path is not None else nullcontext()) as parquet:
        return process(job.source, output, model, csv=csv, topic=job.topic,
                       storage=job.storage, sinks=[parquet] if parquet else (),
                       **dict(job.options))


@contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back (in this thread) until the block is done."""
    held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)


def run_job(job: Job) -> dict:
    """
    Process one bag into ``DIR/<name>`` (+ CSV, Parquet), then write its marker; never raises.

    Everything is written under temporary names beside the targets and
    renamed into place at the end, the marker last; on failure nothing is
    left.  Returns a small summary: bag, source, status (``done`` or
    ``failed``), samples, dropped, reasons, messages, seconds, message, and
    ``recovered``: how an incomplete recording was read ('' if complete).
    """
    began = time.perf_counter()
    directory = Path(job.output_dir)
    marker = marker_path(directory, job.name)
    paths = _outputs(job)
    staged = Staged()
    result = _result(job, 'failed')
    try:
        model = robot_model(job.robot, job.robot_files)
        marker.unlink(missing_ok=True)
        # Signals wait while a temporary path is made and registered for the clean-up.
        with _signals_held():
            output = staged.directory(paths['bag'])
            csv_path = staged.file(paths['csv']) if job.csv else None
            parquet_path = None
            if job.parquet:
                paths['parquet'].parent.mkdir(parents=True, exist_ok=True)
                parquet_path = staged.file(paths['parquet'])
        summary = _compute(job, model, output, csv_path, parquet_path)
        figures = {'samples': summary.samples, 'dropped': sum(summary.dropped.values()),
                   'reasons': dict(summary.dropped), 'messages': summary.messages}
        with _signals_held():
            marker_text = staged.file(marker)
        marker_text.write_text(json.dumps(
            {**job.identity, 'outputs': sorted(paths), 'summary': figures}, indent=1) + '\n',
            encoding='utf-8')
        with _signals_held():   # all of the outputs and the marker, or none
            staged.commit()
        result.update(figures, status='done', recovered=summary.recovered)
    except Exception as error:   # one bag's failure, whatever it is, must not stop the others
        result['message'] = _describe(error)
    finally:
        staged.discard()
        if job.parquet and result['status'] != 'done':
            try:
                paths['parquet'].parent.rmdir()   # only if empty
            except OSError:
                pass
    result['seconds'] = time.perf_counter() - began
    return result


def _pool_initializer(threads: int) -> None:
    """
    Leave SIGINT to the parent, which stops the workers with SIGTERM; run batches in ``threads``.

    The workers start with both signals blocked (the parent's handlers are
    copied by fork) and take them once their own handlers are set.  The
    thread count applies unless ``$PRR_DYNAMICS_THREADS`` sets one.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.environ.setdefault(THREADS_ENV, str(threads))
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})


def _stop_once(signum: int, frame: object) -> None:
    """Stop at the first SIGINT or SIGTERM, ignoring further ones so the clean-up runs whole."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise_stop(signum, frame)


def _pool_run(job: Job) -> dict:
    """Run a job in a pool worker; on SIGTERM clean up (run_job's staging) and exit."""
    signal.signal(signal.SIGTERM, _stop_once)
    try:
        return run_job(job)
    except Terminated:
        os._exit(143)
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


# ------------------------------------------------------------------------ runners

Report = Callable[[dict], None]


def _run_serial(jobs: Sequence[Job], report: Report) -> None:
    for job in jobs:
        report(run_job(job))


def start_method() -> str:
    """
    Return how pool workers start: ``fork`` on Linux when this process runs one thread only.

    A forked worker has the client's imports and robot from the start; a
    spawned one (``spawn``: elsewhere, or in a threaded client, which fork
    could leave with a lock held) imports and builds them again, which
    takes as long as a bag or two.
    """
    if sys.platform.startswith('linux') and threading.active_count() == 1:
        return 'fork'
    return 'spawn'


#: Samples of the warm-up: enough for the estimator's smoothing windows at 1 kHz.
WARM_UP_SAMPLES = 1000


def warm_up(job: Job) -> RobotModel:
    """
    Return the job's robot after running its estimator and dynamics once on synthetic samples.

    What a process loads at its first bag (the estimator's kernels at 1 kHz,
    the compiled batch kernel, the probe of the fast bag path and the output
    topics' message definitions, :func:`.bags.prepare_writing`) is loaded
    here: the client does it once before forking its workers, instead of each
    worker at its first bag.  1 s of samples at 1 kHz at rest; the batch is of
    2 samples (no batch threads).  Parquet's pyarrow is not imported: it
    starts a thread (jemalloc's) at import, and forking is safe without.
    """
    model = robot_model(job.robot, job.robot_files)
    options = dict(job.options)
    derivatives = bag_processing.derivative_estimator(model, *(options[key] for key in (
        'estimator', 'max_gap', 'position_resolution', 'velocity_noise')))
    stamps = np.arange(WARM_UP_SAMPLES, dtype=np.int64) * 1_000_000
    rest = np.zeros((WARM_UP_SAMPLES, model.dof))
    derivatives.push(stamps, rest, rest, np.ones(WARM_UP_SAMPLES, bool))
    q, qd, qdd = derivatives.pop(True)
    model.inverse_dynamics(q[:2], qd[:2], qdd[:2])
    bags.prepare_writing(published_terms(model), job.storage)
    return model


def _run_pool(jobs: Sequence[Job], workers: int, report: Report,
              started: Callable[[], None]) -> None:
    """Run the jobs on ``workers`` processes; call ``started`` once they are all started."""
    method = start_method()
    if method == 'fork':
        try:
            warm_up(jobs[0])
        except Exception:   # noqa: BLE001 - only a head start: each bag reports its own error
            pass
        gc.freeze()   # the workers' collections skip (and so do not copy) what they inherit
    context = multiprocessing.get_context(method)
    executor = ProcessPoolExecutor(workers, mp_context=context, initializer=_pool_initializer,
                                   initargs=(max(1, (os.cpu_count() or 1) // workers),))
    try:
        # Submitting starts the workers (every one at the first submit when forking).
        with _signals_held():
            futures = {executor.submit(_pool_run, job): job for job in jobs}
        started()
        for future in as_completed(futures):
            job = futures.pop(future)
            try:
                report(future.result())
            except Exception as error:   # the worker process died
                report(_result(job, 'failed', message=f'worker failed: {error}'))
    except BaseException:
        # Interrupted: the workers clean up their staged outputs on SIGTERM.
        processes = list((getattr(executor, '_processes', None) or {}).values())
        executor.shutdown(wait=False, cancel_futures=True)
        for worker in processes:
            if worker.is_alive():
                worker.terminate()
        for worker in processes:
            worker.join(30)
        raise
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def _dask():
    """Return dask.distributed's Client and as_completed, or FleetError (exit 2)."""
    try:
        from distributed import as_completed as completed, Client
    except ImportError:
        raise FleetError(f'--scheduler needs Dask: pip install "{DASK_REQUIREMENT}"') from None
    return Client, completed


def _connect(address: str):
    """Return a dask.distributed Client of the scheduler at ``address`` (FleetError if none)."""
    client_type, _ = _dask()
    try:
        return client_type(address, timeout='20s', set_as_default=False)
    except (OSError, ValueError) as error:
        raise FleetError(f'cannot connect to the Dask scheduler {address!r}: {error}', 1
                         ) from None


def _run_dask(jobs: Sequence[Job], client, report: Report) -> None:
    """Submit one task per bag to the Dask ``client``; keep only the summaries."""
    _, completed = _dask()
    token = uuid.uuid4().hex[:8]
    pending: dict[str, object] = {}
    try:
        jobs_by_key = {}
        for job in jobs:
            future = client.submit(run_job, job, key=f'{PROG}-{job.name}-{token}', pure=False)
            jobs_by_key[future.key] = job
            pending[future.key] = future
        for future in completed(list(pending.values()), loop=client.loop):
            del pending[future.key]
            job = jobs_by_key.pop(future.key)
            try:
                result = future.result()
            except Exception as error:   # the task or its worker died
                result = _result(job, 'failed', message=f'task failed: {_describe(error)}')
            future.release()
            report(result)
    except BaseException:
        client.cancel(list(pending.values()))
        raise


# ------------------------------------------------------------------------ client

def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Compute the inverse dynamics of many bags: each INPUT bag (or every bag '
                    'in an INPUT directory) gets DIR/<name>, the bag the single-bag form '
                    'writes, with its input topic plus '
                    f'{OUTPUT_NAMESPACE}/{{torque,inertia,coriolis,gravity,mass_matrix}}. '
                    'Complete outputs are skipped on a second run.')
    parser.add_argument('inputs', metavar='INPUT', type=Path, nargs='+',
                        help='rosbag2 bag (directory, .mcap or .db3), ROS 1 .bag, or a '
                             'directory searched for bags')
    parser.add_argument('--output-dir', metavar='DIR', type=Path, required=True,
                        help='where the outputs go (created if missing)')
    parser.add_argument('--topic', default=JOINT_STATES_BAG,
                        help=f'JointState topic (default: {JOINT_STATES_BAG})')
    parser.add_argument('--storage', choices=sorted(bags.STORAGES), default='mcap',
                        help='storage of the output bags (default: mcap)')
    parser.add_argument('--csv', action='store_true',
                        help='also write DIR/<name>.csv: one row per sample')
    parser.add_argument('--parquet', action='store_true',
                        help=f'also write the dataset DIR/{PARQUET_DATASET}/bag=<name>/'
                             f'{PARQUET_PART}: one row per sample, one table for all bags')
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--jobs', type=int, metavar='N',
                       help=f'worker processes on this machine (default: {os.cpu_count()}, '
                            'the cores)')
    where.add_argument('--scheduler', metavar='ADDRESS',
                       help='run on the Dask distributed cluster of this scheduler (e.g. '
                            'tcp://host:8786); its workers must see INPUT and DIR under the '
                            f'same paths; needs "{DASK_REQUIREMENT}"')
    parser.add_argument('--overwrite', action='store_true',
                        help='redo every bag, even complete ones')
    parser.add_argument('--quiet', action='store_true',
                        help='no progress bar and no summary table (errors are still shown)')
    bag_processing.add_processing_arguments(parser)
    add_robot_arguments(parser)
    return parser


def _read_marker(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return None


_OPTION_NAMES = {'topic': '--topic', 'storage': '--storage', 'robot': 'robot options',
                 'robot_files': 'robot files'}


def _difference(marker: dict, identity: dict) -> str:
    """Say how the run that wrote ``marker`` differs from this one ('' if it does not)."""
    if marker.get('source') != identity['source']:
        return f'made from {marker.get("source")!r}'
    if marker.get('input') != identity['input']:
        return 'made before its input changed'
    settings, now = marker.get('settings') or {}, identity['settings']
    changed = [_OPTION_NAMES[key] for key in now if settings.get(key) != now[key]]
    return f'made with other {" and ".join(changed)}' if changed else ''


def _plan(job: Job, overwrite: bool) -> dict | None:
    """Return a skipped or failed result for a bag with an output already, None to run it."""
    if overwrite:
        return None
    marker = _read_marker(marker_path(Path(job.output_dir), job.name))
    if marker is None:
        return None
    difference = _difference(marker, job.identity)
    if difference:
        return _result(job, 'failed', message=(
            f'{str(Path(job.output_dir) / job.name)!r} exists, {difference}; use --overwrite '
            'to replace it'))
    paths = _outputs(job)
    if not set(paths) <= set(marker.get('outputs', ())) or not all(
            p.exists() for p in paths.values()):
        return None
    return _result(job, 'skipped', **marker.get('summary', {}))


def _table(results: Sequence[dict]) -> str:
    """Return the summary table: bag, samples, dropped, time, status."""
    rows = [('bag', 'samples', 'dropped', 'time', 'status')]
    for r in results:
        status = r['status'] + (f': {r["message"]}' if r['message'] else '')
        seconds = '-' if r['status'] == 'skipped' else f'{r["seconds"]:.2f} s'
        rows.append((r['bag'], str(r['samples']), str(r['dropped']), seconds, status))
    widths = [max(len(row[k]) for row in rows) for k in range(4)]
    return '\n'.join(f'{row[0]:<{widths[0]}}  {row[1]:>{widths[1]}}  {row[2]:>{widths[2]}}  '
                     f'{row[3]:>{widths[3]}}  {row[4]}' for row in rows)


def _progress_bar(total: int, quiet: bool):
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit='bag', desc=PROG, leave=False, mininterval=0)   # per bag


def _jobs(args: argparse.Namespace, robot: tuple[tuple[str, object], ...],
          files: tuple[tuple[str, str], ...], options: dict) -> list[Job]:
    """Find the bags and describe their jobs (FleetError before any work)."""
    if args.jobs is not None and args.jobs < 1:
        raise FleetError(f'--jobs must be at least 1, not {args.jobs}')
    if args.topic.startswith(OUTPUT_NAMESPACE + '/'):
        raise FleetError(f'--topic {args.topic!r} is one of the output topics')
    if args.output_dir.exists() and not args.output_dir.is_dir():
        raise FleetError(f'--output-dir {str(args.output_dir)!r} is not a directory')
    sources = _check_names(find_bags(args.inputs, args.output_dir.resolve()), args.output_dir)
    processing = tuple((key, tuple(value) if isinstance(value, list) else value)
                       for key, value in sorted(options.items()))
    settings = _settings(args, robot, files, processing)
    directory = str(args.output_dir.resolve())
    return [Job(name, str(source.resolve()), directory, args.topic, args.storage, args.csv,
                args.parquet, robot, files, processing,
                {'source': str(source.resolve()), 'input': _input_identity(source),
                 'settings': settings})
            for name, source in sorted(sources.items())]


def _run(args: argparse.Namespace, jobs: list[Job], results: dict[str, dict]) -> None:
    """Run what is not complete yet, filling ``results`` (name -> summary) as bags finish."""
    client = _connect(args.scheduler) if args.scheduler else None
    try:
        args.output_dir.mkdir(parents=True, exist_ok=True)
        if args.parquet:
            (args.output_dir / PARQUET_DATASET).mkdir(exist_ok=True)
        todo = []
        for job in jobs:
            planned = _plan(job, args.overwrite)
            if planned is None:
                todo.append(job)
            else:
                results[job.name] = planned
        _run_todo(args, todo, len(jobs), client, results)
    finally:
        if client is not None:
            client.close()


def _run_todo(args: argparse.Namespace, todo: list[Job], total: int, client,
              results: dict[str, dict]) -> None:
    """Run the jobs of ``todo`` where the options say, with a progress bar over all bags."""
    bar = None
    samples = sum(r['samples'] for r in results.values())

    def start_bar() -> None:   # after the pool's workers: tqdm starts a thread
        nonlocal bar
        bar = _progress_bar(total, args.quiet)
        if bar is not None:
            bar.update(len(results))

    def report(result: dict) -> None:
        nonlocal samples
        results[result['bag']] = result
        samples += result['samples']
        if bar is not None:
            bar.set_postfix(samples=samples, refresh=False)
            bar.update()

    try:
        workers = min(args.jobs or os.cpu_count() or 1, len(todo))
        if client is not None and todo:
            start_bar()
            _run_dask(todo, client, report)
        elif workers > 1:
            _run_pool(todo, workers, report, start_bar)
        else:
            start_bar()
            _run_serial(todo, report)
    finally:
        if bar is not None:
            bar.close()


def main_many(argv: Sequence[str] | None = None) -> int:
    """Run the many-bags command line; return the exit code."""
    args = _parser().parse_args(argv)
    began = time.perf_counter()
    results: dict[str, dict] = {}
    jobs: list[Job] = []
    with stop_signals(_stop_once):
        try:
            robot = _robot_options(args)
            files = _robot_files(robot)
            options = bag_processing.processing_options(args, robot_model(robot, files).dof)
            jobs = _jobs(args, robot, files, options)
            _run(args, jobs, results)
        except ConfigError as error:
            print(f'{PROG}: error: {error}', file=sys.stderr)
            return 2
        except FleetError as error:
            print(f'{PROG}: error: {error}', file=sys.stderr)
            return error.code
        except OSError as error:
            print(f'{PROG}: error: {_describe(error)}', file=sys.stderr)
            return 1
        except KeyboardInterrupt as interrupt:
            done = sum(marker_path(Path(job.output_dir), job.name).exists() for job in jobs)
            return report_stop(PROG, interrupt, f'{done} of {len(jobs)} bags complete in '
                               f'{str(args.output_dir)!r}, nothing written for the others '
                               '(run again to finish)')
    ordered = [results[job.name] for job in jobs]
    failed = [r for r in ordered if r['status'] == 'failed']
    if not args.quiet:
        count = {s: sum(r['status'] == s for r in ordered) for s in ('done', 'skipped', 'failed')}
        print(_table(ordered))
        plural = 's' if len(ordered) != 1 else ''
        print(f'{PROG}: {len(ordered)} bag{plural}: {count["done"]} done, '
              f'{count["skipped"]} skipped, '
              f'{count["failed"]} failed; {sum(r["samples"] for r in ordered)} samples -> '
              f'{args.output_dir} in {time.perf_counter() - began:.2f} s')
    for r in ordered:
        if r['recovered']:
            print(f'{PROG}: warning: {r["bag"]}: {r["recovered"]}', file=sys.stderr)
    for r in failed:
        print(f'{PROG}: error: {r["bag"]}: {r["message"]}', file=sys.stderr)
    return 1 if failed else 0


if __name__ == '__main__':
    # The imported module's, so that the jobs sent to workers name their module, not __main__.
    from prr_dynamics_ros.entry import run_frozen
    from prr_dynamics_ros.tools import fleet
    sys.exit(run_frozen(fleet.main_many))
