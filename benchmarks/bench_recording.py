"""
What a SIGKILL loses of the node's recording: seconds of input, flushed every second or not.

Each round starts the node recording (``record_bag``, mcap) and the
trajectory publisher (1 kHz, ``--rate``), kills the node with SIGKILL after
a random 3 to 6 s (seeded; ``--after``), and reads the bag back as ``process_bag`` does
(:func:`prr_dynamics_ros.io.bags.open_reader`, up to the last complete
record).  The loss is the kill's wall-clock time minus the log time of the
last JointState recovered (the node logs its receipt time on the same
clock).  The baseline, alternating round by round in the same run, is the
node on rosbags' public writer (``PRR_DYNAMICS_FAST_BAGS=0``): no flush,
rosbags writes a chunk once it holds 1 MiB, as the node did before.

    python benchmarks/bench_recording.py              # 5 rounds of each, 1 kHz
    python benchmarks/bench_recording.py --rate 100 --after 10 20 --rounds 3

Prints one line per round, the mean and worst loss of each and their ratio,
and the machine's load.  Run by hand, not in CI.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import machine

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))   # run by hand too, not only by make (PYTHONPATH)
TOPIC = '/bench_recording/joint_states'
KINDS = {'flushed every 1 s': {}, 'baseline: public rosbags writer':
         {'PRR_DYNAMICS_FAST_BAGS': '0'}}


def _child(args: list[str], log: Path, extra: dict[str, str]) -> subprocess.Popen:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', **extra)
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    return subprocess.Popen([sys.executable, '-m', *args], env=env, stdout=log.open('w'),
                            stderr=subprocess.STDOUT)


def _round(directory: Path, extra: dict[str, str], seconds: float, rate: float
           ) -> tuple[float, int, bool]:
    """Record, kill after ``seconds``; return (seconds lost, messages recovered, metadata)."""
    from prr_dynamics_ros.io.bags import open_reader
    bag = directory / 'bag'
    node = _child(['prr_dynamics_ros.ros.node', '--ros-args', '-p', f'record_bag:={bag}',
                   '-r', '__node:=bench_recording', '-r', f'joint_states:={TOPIC}'],
                  directory / 'node.log', extra)
    publisher = _child(['prr_dynamics_ros.ros.trajectory_publisher', '--ros-args',
                        '-p', 'wait_for_subscribers:=1', '-p', f'rate:={rate}',
                        '-r', f'joint_states:={TOPIC}'],
                       directory / 'publisher.log', {})
    try:
        deadline = time.monotonic() + 60
        while 'publishing' not in (directory / 'publisher.log').read_text():
            if time.monotonic() > deadline:
                raise RuntimeError('the publisher did not start')
            time.sleep(0.05)
        time.sleep(seconds)
        killed_ns = time.time_ns()
        node.send_signal(signal.SIGKILL)
        node.wait()
    finally:
        for process in (node, publisher):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
                process.wait(timeout=30)
    reader, _ = open_reader(bag)
    try:
        connections = [c for c in reader.connections if c.topic == TOPIC]
        last, count = 0, 0
        for _, log_time, _ in reader.messages(connections=connections):
            last, count = max(last, log_time), count + 1
    finally:
        reader.close()
    return (killed_ns - last) * 1e-9, count, (bag / 'metadata.yaml').is_file()


def main() -> None:
    """Run the rounds, alternating the two kinds; print the losses and their ratio."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--rounds', type=int, default=5)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--rate', type=float, default=1000.0, help='JointState rate, Hz')
    parser.add_argument('--after', type=float, nargs=2, default=(3.0, 6.0),
                        metavar=('MIN', 'MAX'), help='kill after MIN to MAX s of publishing')
    args = parser.parse_args()
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    rng = random.Random(args.seed)
    losses: dict[str, list[float]] = {kind: [] for kind in KINDS}
    print(f'{machine()}; JointState at {args.rate:g} Hz')
    with tempfile.TemporaryDirectory(prefix='bench_recording.') as root:
        for k in range(args.rounds):
            seconds = rng.uniform(*args.after)
            for kind, extra in KINDS.items():
                directory = Path(root) / f'{k}_{len(losses[kind])}_{extra and "base" or "new"}'
                directory.mkdir()
                lost, count, metadata = _round(directory, extra, seconds, args.rate)
                losses[kind].append(lost)
                print(f'round {k + 1}: {kind:32s} killed after {seconds:.2f} s: '
                      f'{count} JointState recovered, {lost:.3f} s lost'
                      f'{"" if metadata else ", no metadata.yaml"}', flush=True)
    mean = {kind: sum(values) / len(values) for kind, values in losses.items()}
    for kind, values in losses.items():
        print(f'{kind:32s} lost: mean {mean[kind]:.3f} s, worst {max(values):.3f} s '
              f'over {len(values)} kills')
    new, base = mean.values()
    print(f'ratio of mean losses, baseline / flushed: {base / new:.1f}x')
    print(machine())


if __name__ == '__main__':
    main()
