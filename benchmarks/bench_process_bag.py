"""
Benchmark ``process_bag`` end to end against a naive rosbags loop, in the same run.

Generates a 1 kHz JointState bag of the report trajectory (10 minutes =
600,000 messages by default) in a temporary directory, then measures:

* ``process_bag INPUT OUTPUT`` as a subprocess (interpreter start-up and
  imports included): wall time, samples/s and peak resident memory
  (``ru_maxrss`` of that child, from ``os.wait4``), the median of ``--runs``
  runs (default 3);
* the same with ``PRR_DYNAMICS_FAST_BAGS=0`` (rosbags' public API only, no
  private storage access), on a bag of its own of ``--fallback-messages``
  messages with its rate extrapolated (start-up included, so a little
  pessimistic), or on the whole bag (``--fallback-messages 0``), and the ratio;
* the naive baseline: rosbags deserialising each message, ``inverse_dynamics``
  per sample, rosbags serialising each output message and writing it with the
  rosbags writer.  It is slow, so by default it runs on the first
  ``--baseline-messages`` messages and its rate is extrapolated (said so in
  the output); ``--baseline-messages 0`` runs it on the whole bag.

Run by hand: ``python benchmarks/bench_process_bag.py [--minutes 10 | --samples N] [--runs 3]``
(the start-up target's bag: ``--samples 100000``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from prr_dynamics_ros.io.bag_writer import jazzy_typestore  # noqa: E402
from prr_dynamics_ros.io.codecs import joint_state_layout  # noqa: E402
from prr_dynamics_ros.core.estimation.offline import central_difference  # noqa: E402
from prr_dynamics_ros.params.robot import load_robot  # noqa: E402
from prr_dynamics_ros.core.robot.prr import report_trajectory  # noqa: E402

TOPIC = '/joint_states'
T0_NS = 1_700_000_000_000_000_000
#: Joint order in the generated messages (permuted against the model's).
ORDER = [2, 0, 1]


def generate(path: Path, count: int, rate: float, storage: str) -> None:
    """Write ``count`` JointState messages of the report trajectory at ``rate`` Hz."""
    model_names = load_robot().joint_names
    layout = joint_state_layout('', [model_names[i] for i in ORDER], 3, 3, 3)
    typestore = jazzy_typestore()
    step = round(1e9 / rate)
    with Writer(path, version=9, storage_plugin=StoragePlugin[storage.upper()]) as writer:
        connection = writer.add_connection(TOPIC, 'sensor_msgs/msg/JointState',
                                           typestore=typestore)
        for start in range(0, count, 50_000):
            index = np.arange(start, min(count, start + 50_000))
            stamps = T0_NS + index * step
            q, qd, _ = report_trajectory(index * step * 1e-9)
            block = layout.encode(len(index), {
                'header.stamp.sec': stamps // 10**9, 'header.stamp.nanosec': stamps % 10**9,
                'position': q[:, ORDER], 'velocity': qd[:, ORDER], 'effort': np.zeros_like(q)})
            for stamp, message in zip(stamps.tolist(), block):
                writer.write(connection, stamp, message.tobytes())


def run_process_bag(source: Path, output: Path, storage: str, fast: bool = True
                    ) -> tuple[float, int, str]:
    """Run process_bag as a child; return wall time [s], its peak RSS [bytes], its output."""
    env = dict(os.environ, PYTHONPATH=str(REPO), PRR_DYNAMICS_FAST_BAGS='1' if fast else '0')
    command = [sys.executable, '-m', 'prr_dynamics_ros.tools.process_bag', str(source),
               str(output), '--storage', storage]
    with tempfile.TemporaryFile('w+') as out, tempfile.TemporaryFile('w+') as err:
        began = time.perf_counter()
        child = subprocess.Popen(command, env=env, stdout=out, stderr=err)
        _, status, usage = os.wait4(child.pid, 0)
        elapsed = time.perf_counter() - began
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if child.returncode:
            raise SystemExit(f'process_bag failed ({child.returncode}):\n{err.read()}')
        return elapsed, usage.ru_maxrss * 1024, out.read().strip()


def naive(source: Path, output: Path, limit: int | None) -> tuple[float, int]:
    """Process the first ``limit`` messages the naive way; return wall time [s], samples."""
    model = load_robot()
    names = model.joint_names
    typestore = jazzy_typestore()
    js_type, ma_type = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray'
    JointState = typestore.types[js_type]
    Array = typestore.types[ma_type]
    Layout = typestore.types['std_msgs/msg/MultiArrayLayout']
    Dimension = typestore.types['std_msgs/msg/MultiArrayDimension']
    n = model.dof
    began = time.perf_counter()
    raws, times, messages = [], [], []
    with AnyReader([source]) as reader:
        connections = [c for c in reader.connections if c.topic == TOPIC]
        for _, timestamp, raw in reader.messages(connections=connections):
            message = reader.deserialize(raw, js_type)
            raws.append(raw)
            times.append(timestamp)
            messages.append(message)
            if limit and len(messages) >= limit:
                break
    columns = [list(messages[0].name).index(name) for name in names]
    q = np.array([m.position[columns] for m in messages])
    qd = np.array([m.velocity[columns] for m in messages])
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in messages])
    qdd = central_difference((stamps - stamps[0]) * 1e-9, qd)
    with Writer(output, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        copy = writer.add_connection(TOPIC, js_type, typestore=typestore)
        terms = {term: writer.add_connection(f'/inverse_dynamics/{term}', js_type,
                                             typestore=typestore)
                 for term in ('torque', 'inertia', 'coriolis', 'gravity')}
        mass = writer.add_connection('/inverse_dynamics/mass_matrix', ma_type,
                                     typestore=typestore)
        layout = Layout(dim=[Dimension(label='rows', size=n, stride=n * n),
                             Dimension(label='cols', size=n, stride=n)], data_offset=0)
        for k, message in enumerate(messages):
            dynamics = model.inverse_dynamics(q[k], qd[k], qdd[k])
            writer.write(copy, times[k], raws[k])
            for term, connection in terms.items():
                out = JointState(header=message.header, name=names, position=q[k],
                                 velocity=qd[k], effort=getattr(dynamics, term))
                writer.write(connection, times[k], typestore.serialize_cdr(out, js_type))
            out = Array(layout=layout, data=dynamics.mass_matrix.ravel())
            writer.write(mass, times[k], typestore.serialize_cdr(out, ma_type))
    return time.perf_counter() - began, len(messages)


def main() -> int:
    """Generate the bag, run both, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--minutes', type=float, default=10.0, help='bag length (default 10)')
    parser.add_argument('--samples', type=int, help='bag length in messages (instead of minutes)')
    parser.add_argument('--runs', type=int, default=3,
                        help='runs of process_bag on the bag, the median counts (default 3)')
    parser.add_argument('--rate', type=float, default=1000.0, help='message rate [Hz]')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='storage of input and output (default mcap)')
    parser.add_argument('--fallback-messages', type=int, default=120_000,
                        help='run process_bag on rosbags\' public API only on this many '
                             'messages and extrapolate (0 = the whole bag; default 120000)')
    parser.add_argument('--baseline-messages', type=int, default=60_000,
                        help='run the naive baseline on this many messages and extrapolate '
                             '(0 = the whole bag; default 60000)')
    args = parser.parse_args()
    count = args.samples or round(args.minutes * 60 * args.rate)
    with tempfile.TemporaryDirectory(prefix='bench_process_bag.') as tmp:
        tmp_path = Path(tmp)
        source = tmp_path / 'input'
        began = time.perf_counter()
        generate(source, count, args.rate, args.storage)
        size = sum(f.stat().st_size for f in source.iterdir())
        print(f'input: {count:,} JointState messages ({count / args.rate / 60:g} min at '
              f'{args.rate:g} Hz, {args.storage}, {size / 1e6:.0f} MB), generated in '
              f'{time.perf_counter() - began:.1f} s')

        runs = []
        for run in range(args.runs):
            shutil.rmtree(tmp_path / 'output', ignore_errors=True)
            os.sync()
            runs.append(run_process_bag(source, tmp_path / 'output', args.storage))
        elapsed, peak, summary = sorted(runs)[len(runs) // 2]
        out_size = sum(f.stat().st_size for f in (tmp_path / 'output').iterdir())
        rate = count / elapsed
        print(f'process_bag end to end: {elapsed:.2f} s (median of {args.runs}: '
              f'{", ".join(f"{t:.2f}" for t, _, _ in runs)} s), {rate:,.0f} samples/s, '
              f'peak RSS {peak / 2**20:.0f} MiB, output {out_size / 1e6:.0f} MB')
        print(f'  its summary: {summary}')

        fallback_count = count if args.fallback_messages <= 0 else min(
            count, args.fallback_messages)
        fallback_source = source
        if fallback_count < count:
            fallback_source = tmp_path / 'fallback_input'
            generate(fallback_source, fallback_count, args.rate, args.storage)
        fallback_time, fallback_peak, fallback_summary = run_process_bag(
            fallback_source, tmp_path / 'fallback_output', args.storage, fast=False)
        fallback_rate = fallback_count / fallback_time
        how = ('whole bag' if fallback_count == count else
               f'a bag of its own of {fallback_count:,} messages, extrapolated to {count:,}: '
               f'{count / fallback_rate:.1f} s')
        print(f'process_bag, public rosbags API only ({"PRR_DYNAMICS_FAST_BAGS=0"}): '
              f'{fallback_time:.2f} s for {fallback_count:,} samples, {fallback_rate:,.0f} '
              f'samples/s ({how}), peak RSS {fallback_peak / 2**20:.0f} MiB')
        print(f'  its summary: {fallback_summary}')
        print(f'  fast path / public API: {rate / fallback_rate:.2f}x')

        limit = None if args.baseline_messages <= 0 else min(count, args.baseline_messages)
        base_time, base_count = naive(source, tmp_path / 'naive', limit)
        base_rate = base_count / base_time
        how = ('whole bag' if base_count == count else
               f'first {base_count:,} messages, extrapolated to {count:,}: '
               f'{count / base_rate:.0f} s')
        print(f'naive baseline: {base_count / base_rate:.2f} s for {base_count:,} samples, '
              f'{base_rate:,.0f} samples/s ({how})')
        print(f'speed-up: {rate / base_rate:.1f}x   targets: >= 50,000 samples/s '
              f'[{"met" if rate >= 50_000 else "NOT met"}], >= 5x baseline '
              f'[{"met" if rate >= 5 * base_rate else "NOT met"}], peak < 1 GB '
              f'[{"met" if peak < 1e9 else "NOT met"}]')
        load = os.getloadavg()
        print(f'machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} '
              f'{load[2]:.2f} (1/5/15 min) at the end')
    return 0


if __name__ == '__main__':
    sys.exit(main())
