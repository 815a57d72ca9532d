"""
``plot_dynamics``: the report's graphs from a bag with the inverse dynamics outputs.

One panel per joint, time on the x axis: the torque and each of its terms
that the bag holds (the terms of :data:`schema.TERMS`, with their labels),
from a bag written by the live node's recording or by ``process_bag``.  The
outputs are read under one namespace (``/inverse_dynamics`` with the default
node name), given or detected from the bag.  Drawn with matplotlib's object
API (no pyplot, no display): works headless.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from matplotlib.colors import TABLEAU_COLORS
from matplotlib.figure import Figure

from .. import schema
from ..io.bags import BagError, JointStateDecoder, check_topic, open_reader, read_chunks
from .cli import (add_robot_arguments, report_stop, robot_from_arguments, Staged,
                  stop_signals, warner)
from ..core.errors import ConfigError
from ..params.robot import load_robot
from ..core.model import RobotModel
from ..schema import force_unit, namespace_of, OUTPUT_NAMESPACE, output_topic

PROG = 'plot_dynamics'
#: Line styles of some terms, by name; the others get the next colour left in the
#: Tableau palette.  The terms, their order and labels come from :data:`schema.TERMS`.
STYLES: dict[str, dict] = {
    'torque': {'color': 'black', 'linewidth': 1.8},
    'inertia': {'color': 'tab:blue'},
    'coriolis': {'color': 'tab:orange'},
    'gravity': {'color': 'tab:green'},
    'friction': {'color': 'tab:red', 'linestyle': '--'},
}
FORMATS = ('.png', '.pdf', '.svg')
#: Above this many samples a line is drawn as its min/max envelope over buckets.
MAX_POINTS = 20000
_CHUNK = 16384


@dataclass
class DynamicsSeries:
    """
    The per-joint terms of a bag, read under ``namespace``.

    Per term name: times [s since ``start_ns``] and (N, n) values [N or N·m].
    """

    joint_names: list[str]
    start_ns: int
    terms: dict[str, tuple[np.ndarray, np.ndarray]]
    namespace: str = OUTPUT_NAMESPACE


def normalize_namespace(namespace: str) -> str:
    """Return ``namespace`` as an absolute ROS namespace: ``arm/`` → ``/arm``, ``''`` → ``/``."""
    return '/' + namespace.strip('/')


def detect_namespace(topics: Sequence[str], bag: str | Path) -> str:
    """
    Return the namespace of the one set of outputs among ``topics`` (a bag's topic names).

    With no complete set (torque and mass matrix), the default namespace,
    so that reading it reports what is missing.  Raises :class:`BagError`
    listing them when there are several.
    """
    found = namespace_of(topics)
    if len(found) > 1:
        raise BagError(f'bag {str(bag)!r} holds outputs under several namespaces: '
                       f'{", ".join(found)}; choose one with --namespace')
    return found[0] if found else OUTPUT_NAMESPACE


def read_dynamics(bag: str | Path, namespace: str | None = None,
                  report: Callable[[str], None] | None = None) -> DynamicsSeries:
    """
    Read the JointState term topics of ``bag`` (term in ``effort``, header stamps).

    The topics are ``<namespace>/<term>``; with ``namespace`` None, it is
    detected (:func:`detect_namespace`).  ``<namespace>/torque`` must be
    present; the other terms are read when there.  Joint names come from the
    first torque message.  A recording that was not closed is read up to
    its last complete record; ``report`` gets the line saying so.
    """
    path = Path(bag)
    reader, recovery = open_reader(path)
    if recovery is not None and report is not None:
        report(recovery.line())
    try:
        if namespace is None:
            namespace = detect_namespace(list(reader.topics), path)
        namespace = normalize_namespace(namespace)
        check_topic(reader, path, output_topic('torque', namespace))
        topics = {output_topic(term.name, namespace): term.name for term in schema.TERMS}
        present = {name: check_topic(reader, path, name)
                   for name in topics if name in reader.topics}
        connections = [c for info in present.values() for c in info.connections]
        decoders: dict[str, JointStateDecoder] = {}
        parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {t: [] for t in present}
        for batch in read_chunks(reader, path, connections, _CHUNK):
            raws: dict[str, list[bytes]] = {t: [] for t in present}
            for connection, _, raw in batch:
                raws[connection.topic].append(raw)
            for topic, messages in raws.items():
                if not messages:
                    continue
                if topic not in decoders:
                    names = _names(reader, messages[0], topic, path)
                    decoders[topic] = JointStateDecoder(names, reader.typestore,
                                                        ros1=not reader.is2)
                states = decoders[topic].decode(messages)
                parts[topic].append((states.stamp_ns, states.effort))
    finally:
        reader.close()
    torque = output_topic('torque', namespace)
    if not parts[torque]:
        raise BagError(f'topic {torque!r} in bag {str(path)!r} has no messages')
    series = {topics[t]: (np.concatenate([s for s, _ in p]), np.concatenate([e for _, e in p]))
              for t, p in parts.items() if p}
    start = min(int(stamps[0]) for stamps, _ in series.values())
    return DynamicsSeries(
        joint_names=decoders[torque].joint_names, start_ns=start,
        terms={term: ((stamps - start) * 1e-9, values)
               for term, (stamps, values) in series.items()},
        namespace=namespace)


def _names(reader, raw: bytes, topic: str, path: Path) -> list[str]:
    decoder = JointStateDecoder([], reader.typestore, ros1=not reader.is2)
    try:
        return list(decoder.deserialize(raw).name)
    except Exception as error:   # any failure of rosbags on a corrupt message
        raise BagError(f'cannot decode the first message of {topic!r} in bag '
                       f'{str(path)!r}: {error}') from None


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
             ) -> tuple[np.ndarray, np.ndarray]:
    """Thin a long line for drawing: min and max of each bucket, so no peak is lost."""
    if len(t) <= max_points:
        return t, y
    buckets = max_points // 2
    edges = np.linspace(0, len(t), buckets + 1).astype(int)
    low = np.minimum.reduceat(y, edges[:-1])
    high = np.maximum.reduceat(y, edges[:-1])
    times = np.repeat(0.5 * (t[edges[:-1]] + t[edges[1:] - 1]), 2)
    values = np.empty(2 * buckets)
    values[0::2], values[1::2] = low, high
    return times, values


def line_styles(names: Sequence[str]) -> dict[str, dict]:
    """Return the line style of each term: from :data:`STYLES`, else a colour not used there."""
    used = {style.get('color') for style in STYLES.values()}
    spare = iter([color for color in TABLEAU_COLORS if color not in used])
    return {name: STYLES[name] if name in STYLES else {'color': next(spare, None)}
            for name in names}


def joint_units(model: RobotModel | None, joint_names: Sequence[str]) -> list[str]:
    """Return the unit of each joint's efforts: N (prismatic), N·m (revolute), by name."""
    types = {j.name: j.type for j in model.chain.joints} if model is not None else {}
    return [force_unit(types.get(name, '')) for name in joint_names]


def plot_series(series: DynamicsSeries, joint: int | None = None,
                units: Sequence[str] | None = None, title: str | None = None) -> Figure:
    """Draw one panel per joint (or only joint number ``joint``, from 1) and return the Figure."""
    n = len(series.joint_names)
    if joint is not None and not 1 <= joint <= n:
        raise ValueError(f'--joint must be between 1 and {n}, got {joint}')
    joints = [joint - 1] if joint is not None else list(range(n))
    units = list(units) if units is not None else [force_unit('')] * n
    drawn = [term for term in schema.TERMS if term.name in series.terms]
    styles = line_styles([term.name for term in drawn])
    figure = Figure(figsize=(9.0, 1.0 + 2.6 * len(joints)), layout='constrained')
    axes = figure.subplots(len(joints), 1, sharex=True, squeeze=False)[:, 0]
    for ax, j in zip(axes, joints):
        for term in drawn:
            t, values = series.terms[term.name]
            ax.plot(*envelope(t, values[:, j]), label=term.label, **styles[term.name])
        ax.set_title(f'joint {j + 1}: {series.joint_names[j]}', loc='left', fontsize='medium')
        ax.set_ylabel(f'[{units[j]}]')
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time [s]')
    handles, labels = axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc='outside lower center', ncols=len(labels),
                  fontsize='small')
    figure.suptitle(title or 'Inverse dynamics: the torque and its terms')
    return figure


def plot_bag(bag: str | Path, output: str | Path | None = None, joint: int | None = None,
             model: RobotModel | None = None, namespace: str | None = None,
             report: Callable[[str], None] | None = None) -> Figure:
    """
    Read ``bag``, draw its terms (see :func:`plot_series`) and save to ``output`` if given.

    ``model`` gives each joint's type, hence its unit (default: the PRR of
    config/prr.yaml).  ``namespace`` holds the outputs (``/inverse_dynamics``
    with the default node name); None detects it from the bag, which must
    then hold one set of outputs.  The format follows the suffix (.png, .pdf,
    .svg).  ``report``: as for :func:`read_dynamics`.
    """
    series = read_dynamics(bag, namespace, report)
    model = load_robot() if model is None else model
    figure = plot_series(series, joint, joint_units(model, series.joint_names),
                         f'Inverse dynamics of {Path(bag).name} ({series.namespace}): '
                         f'torque and its terms')
    if output is not None:
        figure.savefig(output, dpi=120)
    return figure


def _default_output(bag: Path) -> Path:
    return bag.parent / f'{bag.name.rstrip("/") or "bag"}_dynamics.png'


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool; return the exit code."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Plot, per joint over time, the torque and its terms '
                    f'({", ".join(schema.TERM_NAMES[1:])}) from a bag with the outputs of '
                    'inverse_dynamics_node (its recording, or process_bag).')
    parser.add_argument('bag', metavar='BAG', type=Path, help='rosbag2 bag (or ROS 1 .bag)')
    parser.add_argument('--output', '-o', type=Path, metavar='FILE',
                        help='figure file, .png, .pdf or .svg (default: BAG_dynamics.png '
                             'beside BAG)')
    parser.add_argument('--joint', type=int, metavar='N',
                        help='plot only joint N (1 = first joint)')
    parser.add_argument('--namespace', metavar='NS',
                        help=f'namespace of the outputs, e.g. /arm for a node run with '
                             f'-r __node:=arm (default: the one set of outputs in BAG, '
                             f'{OUTPUT_NAMESPACE} with the default node name)')
    add_robot_arguments(parser)
    args = parser.parse_args(argv)
    output = args.output or _default_output(args.bag)
    if output.suffix.lower() not in FORMATS:
        parser.exit(2, f'{PROG}: error: --output must end in {", ".join(FORMATS)}\n')
    if args.joint is not None and args.joint < 1:
        parser.exit(2, f'{PROG}: error: --joint must be 1 or more\n')
    if not output.parent.is_dir():
        print(f'{PROG}: error: directory {str(output.parent)!r} does not exist', file=sys.stderr)
        return 1
    staged = Staged()
    with stop_signals():
        try:
            plot_bag(args.bag, staged.file(output), args.joint, robot_from_arguments(args),
                     args.namespace, warner(PROG))
            staged.commit()
        except BagError as error:
            print(f'{PROG}: error: {error}', file=sys.stderr)
            return 1
        except (ConfigError, ValueError) as error:
            print(f'{PROG}: error: {error}', file=sys.stderr)
            return 2
        except OSError as error:
            print(f'{PROG}: error: {error}', file=sys.stderr)
            return 1
        except KeyboardInterrupt as interrupt:
            return report_stop(PROG, interrupt,
                               staged.outcome(f'nothing written to {str(output)!r}'))
        finally:
            staged.discard()
    print(f'{PROG}: wrote {output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
