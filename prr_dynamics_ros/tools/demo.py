"""
``make demo``: the package's main job end to end on this machine.

1. Prints τ and its terms per joint at a few instants of the report's test
   trajectory (``dynamics_table``).
2. The live pipeline: starts ``inverse_dynamics_node`` recording to a bag,
   runs ``trajectory_publisher`` for one period (2π s at 1 kHz), stops the
   node with SIGINT (the bag is closed properly), and prints where the bag
   is with a summary: messages per topic, peak |torque| per joint.
3. Estimation on noisy data: the report trajectory (one period, whatever
   ``--duration``) as a real PRR's sensors would give it (17-bit / 1 µm
   encoders, velocity noise, stamp jitter, dropped messages; simulated here
   from the exact trajectory, no physics engine needed), written to a bag,
   processed by ``process_bag`` with finite differences and with the default
   estimator; prints the RMS torque error of each against the true torque and
   draws them (``estimation.png``).
4. The report's pictures: ``plot_dynamics`` on the recorded bag.
5. Measured effort (:mod:`.demo_effort`): a pushed PRR with noisy efforts,
   processed offline; when the push was detected, its estimated force, and
   the model-vs-measured figure ``effort.png``.
6. Identification (:mod:`.demo_identification`): an excitation trajectory,
   the PRR's recordings with efforts and friction, ``identify_dynamics``
   from a URDF with CAD-like errors; the validation error of both models.

Everything goes into ``--output-dir`` (default
``./output/demo_<date>_<time>/`` under the current working directory):
``bag/``, ``noisy/`` (the noisy recording and its two outputs),
``estimation.png`` and ``dynamics.png``; step 5 adds ``pushed/``,
``pushed_processed/`` and ``effort.png``, step 6 ``identify/``.

Every ROS process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, on
its own ``ROS_DOMAIN_ID`` unless one is set, so the demo's ``joint_states``
never reach another ROS system.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from .. import schema
from ..core.estimation.settings import (encoder_resolution, OFFLINE_METHODS, STAMP_JITTER,
                                        VELOCITY_NOISE)
from ..params.robot import load_robot
from ..core.model import RobotModel
from ..core.robot.prr import report_trajectory
from ..io import codecs
from ..io.bag_writer import BagWriter

PROG = 'demo'
#: The directory that holds this package: put on the ROS processes' PYTHONPATH.
IMPORT_ROOT = Path(__file__).resolve().parents[2]
PERIOD = 2.0 * math.pi
#: Fraction of the noisy recording's messages dropped (as the accuracy benchmark's sensors).
DROPPED = 0.005
#: Header stamp of the noisy recording's first sample [ns].
T0_NS = 1_700_000_000_000_000_000


def ros_environment() -> dict[str, str]:
    """Environment for the ROS processes: discovery on loopback, this package importable."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    path = env.get('PYTHONPATH')
    env['PYTHONPATH'] = str(IMPORT_ROOT) + (os.pathsep + path if path else '')
    return env


def run_live_demo(output_dir: Path, duration: float = PERIOD, rate: float = 1000.0) -> Path:
    """
    Run node and trajectory publisher for ``duration`` s; return the recorded bag's path.

    The bag is ``output_dir/bag`` (mcap); ``output_dir`` is created and the
    bag must not exist yet.
    """
    output_dir.mkdir(parents=True, exist_ok=True)
    bag = output_dir / 'bag'
    env = ros_environment()
    node = subprocess.Popen([sys.executable, '-m', 'prr_dynamics_ros.ros.node', '--ros-args',
                             '-p', f'record_bag:={bag}'], env=env)
    try:
        publisher = subprocess.run(
            [sys.executable, '-m', 'prr_dynamics_ros.ros.trajectory_publisher', '--ros-args',
             '-p', f'duration:={duration!r}', '-p', f'rate:={rate!r}',
             '-p', 'wait_for_subscribers:=1'],
            env=env, timeout=duration + 60.0)
        if publisher.returncode != 0:
            raise RuntimeError(f'trajectory_publisher exited with {publisher.returncode}')
        time.sleep(0.5)  # let the node drain its input queue before it stops
        node.send_signal(signal.SIGINT)
        if node.wait(timeout=30.0) != 0:
            raise RuntimeError(f'inverse_dynamics_node exited with {node.returncode}')
    finally:
        if node.poll() is None:
            node.kill()
            node.wait()
    return bag


def summarize_bag(bag: Path) -> str:
    """Messages per topic and peak |torque| per joint of a bag the node recorded."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    model = load_robot()
    torque_topic = schema.output_topic('torque')
    torques = []
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for connection, _, data in reader.messages(
                [c for c in reader.connections if c.topic == torque_topic]):
            torques.append(typestore.deserialize_cdr(data, connection.msgtype).effort)
    lines = [f'bag: {bag}', 'messages per topic:']
    lines += [f'  {topic:<32} {count:>7}' for topic, count in counts.items()]
    if torques:
        peak = np.abs(np.array(torques)).max(axis=0)
        lines.append('peak |torque| per joint:')
        lines += [f'  {joint.name:<8} {value:10.3f} {schema.force_unit(joint.type)}'
                  for joint, value in zip(model.chain.joints, peak)]
    return '\n'.join(lines)


def noisy_recording(model: RobotModel, duration: float, seed: int = 1
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the report trajectory at 1 kHz as sensors would report it, and the true torque.

    Positions quantised to the default encoder resolution (17 bits per
    revolution, 1 µm), velocities + N(0, :data:`VELOCITY_NOISE`²), stamps +
    N(0, :data:`STAMP_JITTER`²) off the true sample times, :data:`DROPPED` of
    the samples left out.  Returns stamps [ns], q, q̇ (as measured) and the
    true time [s] and torque (N or N·m) at the samples kept, (N, 3) each.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1e-3)
    q, qd, qdd = report_trajectory(t)
    torque = model.inverse_dynamics(q, qd, qdd).torque
    resolution = np.array(encoder_resolution([joint.type for joint in model.chain.joints]))
    q = np.round(q / resolution) * resolution
    qd = qd + VELOCITY_NOISE * rng.standard_normal(qd.shape)
    stamps = T0_NS + np.round((t + STAMP_JITTER * rng.standard_normal(len(t))) * 1e9)
    kept = rng.random(len(t)) >= DROPPED
    return stamps.astype(np.int64)[kept], q[kept], qd[kept], t[kept], torque[kept]


def write_joint_states(path: Path, stamp_ns: np.ndarray, names: Sequence[str], q: np.ndarray,
                       qd: np.ndarray) -> None:
    """Write JointState messages (q, q̇; no effort) on ``/joint_states`` to a new mcap bag."""
    count, n = q.shape
    sec, nanosec = np.divmod(stamp_ns, 1_000_000_000)
    layout = codecs.joint_state_layout('', names, n, n, 0)
    payload = layout.encode(count, {'header.stamp.sec': sec, 'header.stamp.nanosec': nanosec,
                                    'position': q, 'velocity': qd})
    with BagWriter(path, 'mcap') as writer:
        connection = writer.add_topic(schema.JOINT_STATES_BAG, schema.JOINT_STATE_TYPE)
        writer.write_rows([connection], stamp_ns, [payload])


def read_torques(bag: Path) -> np.ndarray:
    """Return the ``torque`` efforts of a bag of the node's outputs, (N, n)."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        return np.array([typestore.deserialize_cdr(data, connection.msgtype).effort
                         for connection, _, data in reader.messages(
                             [c for c in reader.connections
                              if c.topic == schema.output_topic('torque')])])


def run_noisy_demo(output_dir: Path, duration: float) -> tuple[dict[str, np.ndarray], Path]:
    """
    Step 3: the noisy recording through ``process_bag``, both estimators; draw them.

    Returns the RMS torque error per joint of each method, as a fraction of
    the joint's peak true torque, and the figure's path.
    """
    from matplotlib.figure import Figure

    from .bag_processing import process

    model = load_robot()
    stamps, q, qd, t, truth = noisy_recording(model, duration)
    directory = output_dir / 'noisy'
    directory.mkdir()
    write_joint_states(directory / 'recording', stamps, model.joint_names, q, qd)
    estimated, errors = {}, {}
    peak = np.abs(truth).max(axis=0)
    for method in ('finite_difference', OFFLINE_METHODS[0]):
        process(directory / 'recording', directory / method, model, estimator=method)
        estimated[method] = read_torques(directory / method)
        errors[method] = np.sqrt(np.mean((estimated[method] - truth) ** 2, axis=0)) / peak
    fig = Figure(figsize=(11, 2.6 * model.dof))
    axes = fig.subplots(model.dof, 1, sharex=True)
    for j, (ax, joint) in enumerate(zip(axes, model.chain.joints)):
        for method, style in (('finite_difference', dict(lw=0.5, alpha=0.5)),
                              (OFFLINE_METHODS[0], dict(lw=1.2))):
            ax.plot(t, estimated[method][:, j], label=f'{method} (RMS error '
                    f'{100 * errors[method][j]:.2f} % of peak)', **style)
        ax.plot(t, truth[:, j], 'k--', lw=1.0, label='true torque')
        ax.set_ylim(-1.6 * peak[j], 1.6 * peak[j])
        ax.set_ylabel(f'τ {joint.name} [{schema.force_unit(joint.type)}]')
        ax.legend(loc='upper right', fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title('PRR, report trajectory; 17-bit / 1 µm encoders, σ 0.01 velocity noise, '
                      '50 µs stamp jitter, 0.5 % dropped: process_bag --estimator')
    axes[-1].set_xlabel('time [s]')
    fig.tight_layout()
    figure = output_dir / 'estimation.png'
    fig.savefig(figure, dpi=100)
    return errors, figure


def default_output_dir() -> Path:
    """Return ``./output/demo_<date>_<time>`` under the current working directory."""
    return Path.cwd() / 'output' / time.strftime('demo_%Y%m%d_%H%M%S')


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo into ``--output-dir``: table, live bag, figure; return the exit code."""
    from .dynamics_table import main as table
    from .plot_dynamics import plot_bag

    parser = argparse.ArgumentParser(
        prog=PROG, description='The package end to end: a table of the dynamics, the live '
                               'node recording a bag of the report trajectory, its figure.')
    parser.add_argument('--output-dir', type=Path, metavar='DIR',
                        help='where the bag and the figure go (default: '
                             './output/demo_<date>_<time>, under the working directory)')
    parser.add_argument('--duration', type=float, default=PERIOD, metavar='SECONDS',
                        help='how long the trajectory is published (default: one period, 2π)')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration > 0.0):
        parser.exit(2, f'{PROG}: error: --duration must be a number of seconds > 0, '
                       f'got {args.duration!r}\n')
    output_dir = (args.output_dir or default_output_dir()).absolute()
    if (output_dir / 'bag').exists():
        print(f'{PROG}: error: {output_dir / "bag"} exists already; choose another '
              f'--output-dir', file=sys.stderr)
        return 1
    print('== 1. Inverse dynamics along the report trajectory', flush=True)
    table([])
    print(f'\n== 2. Live pipeline: inverse_dynamics_node recording, trajectory_publisher for '
          f'{args.duration:.3f} s at 1 kHz, then SIGINT', flush=True)
    try:
        bag = run_live_demo(output_dir, args.duration)
    except (OSError, RuntimeError, subprocess.TimeoutExpired) as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 1
    print(summarize_bag(bag))
    print('\n== 3. Estimation on noisy data: the report trajectory with 17-bit / 1 µm '
          'encoders, velocity noise, stamp jitter and drops, through process_bag', flush=True)
    errors, estimation = run_noisy_demo(output_dir, PERIOD)
    print('RMS torque error per joint, % of its peak:')
    for method, error in errors.items():
        print(f'  {method:<18} ' + '  '.join(f'{joint} {100 * e:7.2f} %' for joint, e
                                             in zip(load_robot().joint_names, error)))
    print(f'figure: {estimation}')
    figure = output_dir / 'dynamics.png'
    plot_bag(bag, figure)
    print(f'\n== 4. The report\'s graphs (the torque and its terms, per joint): {figure}')
    from .demo_effort import run_effort_demo
    print('\n== 5. Measured effort: a pushed PRR with noisy efforts, processed offline',
          flush=True)
    print(run_effort_demo(output_dir))
    from .demo_identification import run_identification_demo
    print('\n== 6. Identification: the PRR\'s dynamics from its own recordings, starting '
          'from a URDF with CAD-like errors', flush=True)
    print(run_identification_demo(output_dir))
    print(f'\nEverything is in {output_dir}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
