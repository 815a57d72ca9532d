"""
The node under a flood: RSS over time, throughput, drops; against the node before the bound.

One publisher (``test/flood.py``: as fast as rclpy publishes, one message in
ten bad) floods ``joint_states`` for ``--seconds``; the node runs as its own
process, recording by default.  Each run prints the node's RSS (``VmRSS``)
every ``--every`` s, its growth after the first third of the flood, the
samples published per second of flood (throughput, from the node's own
summary at SIGINT), the drops by reason, its exit code, and the bag read back
(messages per topic, NaN in ``~/torque``).  Three runs by default, in one
process so that they share the machine's load:

* ``events``: this tree, the default executor;
* ``single_threaded``: this tree, ``executor:=single_threaded``;
* ``events-before``: the package at ``--baseline`` (a git revision; by default
  the parent of the commit that added the bound, ``ros/callbacks.py``: the node
  whose memory grows), the default executor.

* ``take-only``: no node, the ceiling of any callback: a process with rclpy's
  EventsExecutor and a raw subscription of the node's input QoS whose callback
  only counts; it prints how many messages per second the executor hands it
  under the same flood.

and the ratios of the throughputs (and, with ``take-only``, the messages the
bounded node took per second, processed or dropped as overload, against that
ceiling).  ``python benchmarks/bench_overload.py --seconds 60`` is the
issue's measurement; run by hand, not in CI.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))   # run by hand too, not only by make (PYTHONPATH)
FLOOD = REPO / 'test' / 'flood.py'
SUMMARY = re.compile(r'(\d+) samples published, (\d+) warming up, dropped: (.*), restarts')
TAKEN = re.compile(r'taken (\d+) in')


def rss_mib(pid: int) -> float:
    """Return the resident set size of process ``pid`` [MiB]."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    return math.nan


def before_the_bound() -> str:
    """Return the revision before the commit that added the input backlog (ros/callbacks.py)."""
    added = subprocess.run(['git', 'log', '--format=%H', '--diff-filter=A', '-1', '--',
                            'prr_dynamics_ros/ros/callbacks.py'], cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.strip()
    return f'{added}^'


def baseline_tree(revision: str, into: Path) -> Path:
    """Extract the package at git ``revision`` into ``into``; return the directory."""
    archive = subprocess.run(['git', 'archive', revision, 'prr_dynamics_ros', 'config',
                              'urdf', 'package.xml'], cwd=REPO, check=True,
                             capture_output=True).stdout
    into.mkdir(parents=True)
    subprocess.run(['tar', '-x', '-C', str(into)], input=archive, check=True)
    return into


def _env(code: Path) -> dict[str, str]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env['PYTHONPATH'] = str(code) + os.pathsep + env.get('PYTHONPATH', '')
    return env


def role_take_only(topic: str) -> None:
    """Count the messages rclpy's EventsExecutor hands a callback on ``topic``; print at SIGINT."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from prr_dynamics_ros.params.node import INPUT_QOS_DEPTH

    rclpy.init()
    node = rclpy.create_node('bench_overload_take_only')
    taken = [0, 0]   # before and during the flood
    matched = [False]

    def count(data: bytes) -> None:
        taken[matched[0]] += 1
    subscription = node.create_subscription(JointState, topic, count,
                                            QoSProfile(depth=INPUT_QOS_DEPTH), raw=True)
    executor = EventsExecutor()
    executor.add_node(node)
    began = time.monotonic()
    try:
        while True:
            matched[0] = matched[0] or subscription.get_publisher_count() > 0
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    print(f'taken {taken[1]} in {time.monotonic() - began:.3f} s', flush=True)


def run(label: str, code: Path, executor: str, seconds: float, every: float,
        workdir: Path, record: bool, parameters: tuple[str, ...] = (), rate: float = 0.0
        ) -> dict:
    """One flood of ``seconds`` on the node of ``code`` (``-p`` ``parameters``); its figures."""
    topic = f'/overload_{os.getpid()}/joint_states'
    bag = workdir / f'{label}_bag'
    if executor == 'take':
        args, record = [sys.executable, __file__, '--role', 'take-only', '--topic', topic], False
    else:
        args = [sys.executable, '-m', 'prr_dynamics_ros.ros.node', '--ros-args',
                '-r', f'joint_states:={topic}', '-p', f'executor:={executor}']
    if record:
        args += ['-p', f'record_bag:={bag}']
    for parameter in parameters:
        args += ['-p', parameter]
    log = open(workdir / f'{label}.log', 'w+', encoding='utf-8')
    # cwd: python -m puts it first on sys.path, before PYTHONPATH
    node = subprocess.Popen(args, env=_env(code), cwd=code, stdout=log,
                            stderr=subprocess.STDOUT)
    flood = subprocess.Popen([sys.executable, str(FLOOD), '--topic', topic,
                              '--seconds', str(seconds), '--rate', str(rate)], env=_env(REPO),
                             stdout=subprocess.PIPE, text=True)
    samples = []
    try:
        if flood.stdout.readline().strip() != 'ready':
            raise RuntimeError('the flood did not start')
        start = time.monotonic()
        while flood.poll() is None:
            samples.append((time.monotonic() - start, rss_mib(node.pid)))
            time.sleep(every)
        sent = json.loads(flood.stdout.read().splitlines()[-1])
        after = rss_mib(node.pid)
        node.send_signal(signal.SIGINT)
        code_ = node.wait(timeout=300)
    finally:
        for process in (flood, node):
            if process.poll() is None:
                process.kill()
                process.wait()
    log.seek(0)
    text = log.read()
    log.close()
    found = SUMMARY.search(text)
    published = int(found.group(1)) if found else -1
    if executor == 'take':
        taken = TAKEN.search(text)
        published = int(taken.group(1)) if taken else -1
    third = [rss for t, rss in samples if t >= seconds / 3]
    result = {'label': label, 'exit': code_, 'sent': sent['sent'], 'seconds': sent['seconds'],
              'warming': int(found.group(2)) if found else 0,
              'send_rate': sent['sent'] / sent['seconds'], 'published': published,
              'throughput': published / sent['seconds'],
              'dropped': found.group(3) if found else '?',
              'rss_start': samples[0][1], 'rss_third': third[0] if third else math.nan,
              'rss_end': samples[-1][1], 'rss_after': after, 'rss': samples,
              'traceback': 'Traceback' in text}
    if record:
        result['bag'] = read_back(bag)
    return result


def read_back(bag: Path) -> dict:
    """Count the bag's messages per topic; count the non-finite ``~/torque`` values."""
    import numpy as np
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores

    counts: dict[str, int] = {}
    nan = 0
    try:
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            for connection in reader.connections:
                counts[connection.topic] = counts.get(connection.topic, 0) + connection.msgcount
            torque = [c for c in reader.connections if c.topic.endswith('/torque')]
            for connection, _, data in reader.messages(connections=torque):
                message = reader.deserialize(data, connection.msgtype)
                nan += int(np.count_nonzero(~np.isfinite(message.effort)))
    except Exception as error:  # reported: the bag must be readable
        return {'error': f'{type(error).__name__}: {error}'}
    return {'counts': counts, 'torque_not_finite': nan}


def report(label: str, r: dict, seconds: float, every: float) -> None:
    """Print one run's figures."""
    print(f'{label:<16} sent {r["sent"]:>8} ({r["send_rate"]:8.0f}/s)  published '
          f'{r["published"]:>8} ({r["throughput"]:7.0f}/s)  RSS {r["rss_start"]:.0f} '
          f'-> {r["rss_third"]:.0f} (at {seconds / 3:.0f} s) -> {r["rss_end"]:.0f} MiB, '
          f'growth after the first third {r["rss_end"] - r["rss_third"]:+.1f} MiB; '
          f'exit {r["exit"]}{", TRACEBACK" if r["traceback"] else ""}', flush=True)
    print(f'{"":<16} RSS [MiB] every {every:g} s: '
          + ' '.join(f'{rss:.0f}' for _, rss in r['rss']), flush=True)
    print(f'{"":<16} dropped: {r["dropped"]}', flush=True)
    if 'bag' in r:
        print(f'{"":<16} bag: {r["bag"]}', flush=True)


def _taken(r: dict) -> int:
    """Return the messages a node run took from its subscription: published, warming, dropped."""
    dropped = {} if r['dropped'] in ('none', '?') else ast.literal_eval(r['dropped'])
    return r['published'] + r['warming'] + sum(dropped.values())


def _load() -> str:
    return ' '.join(Path('/proc/loadavg').read_text().split()[:3])


def main(argv: list[str] | None = None) -> int:
    """Run the floods and print their figures and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--seconds', type=float, default=60.0, help='flood duration (60)')
    parser.add_argument('--every', type=float, default=5.0, help='RSS sampling period [s]')
    parser.add_argument('--no-record', action='store_true', help='without record_bag')
    parser.add_argument('--baseline', help='git revision of the node before the bound '
                                           '(default: the parent of the commit adding it)')
    parser.add_argument('--runs', nargs='*', default=['events', 'single_threaded',
                                                      'events-before'],
                        help='executor[-before] of each run, in order')
    parser.add_argument('--parameter', '-p', action='append', default=[], metavar='NAME:=VALUE',
                        help='a parameter of this tree\'s node (repeatable)')
    parser.add_argument('--rate', type=float, default=0.0,
                        help='flood rate [msg/s] (default: as fast as the flood can publish)')
    parser.add_argument('--rounds', type=int, default=1,
                        help='repeat the runs, interleaved, this many times')
    parser.add_argument('--role', choices=['take-only'], help=argparse.SUPPRESS)
    parser.add_argument('--topic', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == 'take-only':
        role_take_only(args.topic)
        return 0
    print(f'{os.cpu_count()} CPUs, load average before: {_load()}; flood {args.seconds:g} s'
          f' at {f"{args.rate:g} msg/s" if args.rate else "the rate it can"}, '
          f'recording {"off" if args.no_record else "on"}', flush=True)
    results: dict[str, list[dict]] = {label: [] for label in args.runs}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        revision = args.baseline or before_the_bound()
        print(f'before the bound: {revision}', flush=True)
        before = baseline_tree(revision, work / 'baseline')
        for round_ in range(args.rounds):
            for label in args.runs:
                code = before if label.endswith('-before') else REPO
                r = run(f'{label}_{round_}', code, label.split('-')[0], args.seconds,
                        args.every, work, not args.no_record,
                        () if label.endswith('-before') else tuple(args.parameter),
                        args.rate)
                results[label].append(r)
                report(label, r, args.seconds, args.every)
    print(f'load average after: {_load()}')
    if 'events' in results and 'take-only' in results:
        taken = [_taken(r) / r['seconds'] for r in results['events']]
        ceiling = [r['throughput'] for r in results['take-only']]
        print('messages taken per second: the bounded node (processed or dropped) '
              + ', '.join(f'{t:.0f}' for t in taken) + '; a callback that only counts '
              + ', '.join(f'{c:.0f}' for c in ceiling))
    if 'events' in results:
        for other in ('single_threaded', 'events-before'):
            if other not in results:
                continue
            ratios = [a['throughput'] / b['throughput']
                      for a, b in zip(results['events'], results[other]) if b['throughput'] > 0]
            if ratios:
                print(f'throughput events / {other}: '
                      + ', '.join(f'{r:.2f}' for r in ratios)
                      + f' (median {statistics.median(ratios):.2f})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
