"""
``process_bag``: inverse dynamics of a recorded JointState topic, into a new bag.

Reads INPUT (rosbag2 mcap/sqlite3, or a ROS 1 .bag) through :mod:`.bags`,
estimates q̇ and q̈ over the header stamps (``--estimator``: zero-phase local
polynomial fits of positions and velocities by default, or central differences;
:class:`..core.estimation.ChunkedDerivatives`, over the whole recording, streamed
in chunks, restarting after gaps of more than ``--max-gap``), computes τ and its
terms for all samples at once, and
writes OUTPUT: the input topic unchanged plus the live node's output topics
(``/inverse_dynamics/*``, or under ``--namespace``).  OUTPUT is built in a temporary directory
beside it and renamed into place only when complete.

Exit codes: 0 done, 1 bad or unreadable input / cannot write, 2 bad usage or
config, 130 interrupted.
"""

from __future__ import annotations

import argparse
import re
import sys
from contextlib import nullcontext
from pathlib import Path
from typing import Sequence

import numpy as np

from ..core.errors import ConfigError
from ..io import bags
from ..io.bags import BagError, JointStateBag
from ..io.parquet import ParquetSampleWriter
from ..schema import (JOINT_STATES_BAG, MASS_MATRIX, OFFLINE_EFFORT_OUTPUTS, OUTPUT_NAMESPACE,
                      output_topic, published_terms, TERM_NAMES)
from .bag_processing import add_processing_arguments, process, PROG, processing_options
from .cli import (add_robot_arguments, check_output_directory, report_error, report_stop,
                  robot_from_arguments, Staged, stop_signals, warner)

PLOT_FORMATS = ('.png', '.pdf', '.svg')
#: An absolute ROS namespace: '/', or '/'-separated names of letters, digits and '_'.
_NAME = re.compile(r'/|(/[A-Za-z_][A-Za-z0-9_]*)+/?')


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Compute the inverse dynamics of a recorded JointState topic: writes '
                    'OUTPUT, a rosbag2 bag with the input topic unchanged plus '
                    f'NS/{{torque,inertia,coriolis,gravity}} (JointState, '
                    f'term in effort; friction too when configured) and '
                    f'NS/mass_matrix (Float64MultiArray), the topics of the '
                    f'live node (NS: --namespace, default {OUTPUT_NAMESPACE}).')
    parser.add_argument('input', metavar='INPUT', type=Path,
                        help='rosbag2 bag (mcap or sqlite3) or ROS 1 .bag')
    parser.add_argument('output', metavar='OUTPUT', type=Path, help='new rosbag2 bag')
    parser.add_argument('--topic', default=JOINT_STATES_BAG,
                        help=f'JointState topic (default: {JOINT_STATES_BAG})')
    parser.add_argument('--namespace', default=OUTPUT_NAMESPACE, metavar='NS',
                        help=f'namespace of the output topics (default: {OUTPUT_NAMESPACE})')
    parser.add_argument('--storage', choices=sorted(bags.STORAGES), default='mcap',
                        help='storage of OUTPUT (default: mcap)')
    parser.add_argument('--csv', type=Path, metavar='FILE',
                        help='also write one row per sample: time, q, qd, qdd, every term')
    parser.add_argument('--parquet', type=Path, metavar='FILE',
                        help='also write that table as Parquet (columns <quantity>.<joint>, '
                             'units in the schema metadata)')
    parser.add_argument('--plot', type=Path, metavar='FILE',
                        help='also draw the terms per joint (.png, .pdf or .svg)')
    parser.add_argument('--quiet', action='store_true',
                        help='no progress bar and no summary line')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace OUTPUT (and the --csv/--plot files) if they exist')
    add_processing_arguments(parser)
    add_robot_arguments(parser)
    return parser


def _check_paths(args: argparse.Namespace) -> None:
    """Refuse outputs that exist, clash with the input or cannot be created (BagError)."""
    source = args.input
    if not source.exists():
        raise BagError(f'input bag {str(source)!r} does not exist')
    namespace = args.namespace
    outputs = {output_topic(name, namespace)
               for name in (*TERM_NAMES, MASS_MATRIX, *OFFLINE_EFFORT_OUTPUTS)}
    if args.topic in outputs or (namespace != '/' and args.topic.startswith(namespace + '/')):
        raise BagError(f'--topic {args.topic!r} lies under the output namespace {namespace!r}')
    if args.output.suffix == '.bag':
        raise BagError(f'OUTPUT {str(args.output)!r}: a name ending in .bag means a ROS 1 '
                       'bag; OUTPUT is a rosbag2 bag')
    if args.plot is not None and args.plot.suffix.lower() not in PLOT_FORMATS:
        raise BagError(f'--plot {str(args.plot)!r} must end in {", ".join(PLOT_FORMATS)}')
    resolved = source.resolve()
    targets = [('OUTPUT', args.output), ('--csv', args.csv), ('--parquet', args.parquet),
               ('--plot', args.plot)]
    for label, target in targets:
        if target is None:
            continue
        where = target.resolve()
        if where == resolved or resolved in where.parents or where in resolved.parents:
            raise BagError(f'{label} {str(target)!r} would overwrite the input bag')
        if (target.exists() or target.is_symlink()) and not args.overwrite:
            raise BagError(f'{label} {str(target)!r} exists (use --overwrite to replace it)')
        check_output_directory(label, target, BagError)
    names = [t.resolve() for _, t in targets if t is not None]
    if len(set(names)) != len(names):
        raise BagError('OUTPUT, --csv, --parquet and --plot must be different paths')


def _progress_bar(source: Path, topic: str, quiet: bool):
    """Return a tqdm bar over the topic's messages on a terminal (else None; tqdm unloaded)."""
    if quiet or not sys.stderr.isatty():
        return None
    with JointStateBag(source, topic) as bag:
        total = bag.message_count
    from tqdm import tqdm
    return tqdm(total=total, unit='msg', unit_scale=True, desc=PROG, leave=False)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool; return the exit code (many bags: :mod:`.fleet`)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(arg == '--output-dir' or arg.startswith('--output-dir=') for arg in argv):
        from .fleet import main_many   # multiprocessing and the rest: only for many bags
        return main_many(argv)
    parser = _parser()
    args = parser.parse_args(argv)
    if not _NAME.fullmatch(args.namespace):
        parser.error(f'--namespace {args.namespace!r} is not an absolute ROS namespace '
                     '(e.g. /inverse_dynamics or /robot/dynamics)')
    args.namespace = args.namespace.rstrip('/') or '/'
    if not (args.observer_gain > 0 and np.isfinite(args.observer_gain)):
        parser.error(f'--observer-gain must be finite and > 0, got {args.observer_gain:g}')
    try:
        model = robot_from_arguments(args)
        options = processing_options(args, model.dof)
    except ConfigError as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    staged = Staged()
    bar = None
    with stop_signals():
        try:
            _check_paths(args)
            output = staged.directory(args.output)
            bar = _progress_bar(args.input, args.topic, args.quiet)
            csv_path = staged.file(args.csv) if args.csv else None
            parquet_path = staged.file(args.parquet) if args.parquet else None
            with (open(csv_path, 'w', encoding='utf-8', newline='') if csv_path
                  else nullcontext()) as csv, \
                    (ParquetSampleWriter(parquet_path, model.joint_names,
                                         published_terms(model),
                                         [joint.type for joint in model.chain.joints])
                     if parquet_path else nullcontext()) as parquet:
                summary = process(args.input, output, model, topic=args.topic,
                                  storage=args.storage, csv=csv,
                                  progress=bar.update if bar is not None else None,
                                  namespace=args.namespace, sinks=[parquet] if parquet else (),
                                  report=warner(PROG), **options)
            if bar is not None:
                bar.close()
                bar = None
            if args.plot is not None:
                from .plot_dynamics import plot_bag
                plot_bag(output, staged.file(args.plot), model=model,
                         namespace=args.namespace)
            staged.commit()
        except (BagError, ConfigError, OSError) as error:
            return report_error(PROG, error)
        except KeyboardInterrupt as interrupt:
            if bar is not None:
                bar.close()
            return report_stop(PROG, interrupt,
                               staged.outcome(f'nothing written to {str(args.output)!r}'))
        finally:
            if bar is not None:
                bar.close()
            staged.discard()
    if not args.quiet:
        print(summary.line(args.output, args.storage))
    return 0


if __name__ == '__main__':
    from prr_dynamics_ros.entry import run_frozen
    sys.exit(run_frozen(main))
