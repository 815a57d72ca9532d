"""
Payload changes at runtime: what the node loses while its parameters change.

UR5 from URDF, the default compiled kernels, recording to a bag, fed at 1 kHz
with a moving JointState for ``--duration`` s; ``payload.mass`` is changed
``--changes`` times through the node's ``set_parameters`` service, as a
gripper driver would at each grasp.  The same run without changes is the
baseline.  Four processes per run (node, publisher, subscriber, changer), all
with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.

    python benchmarks/bench_payload.py                 # 10 s, 3 changes
    python benchmarks/bench_payload.py --duration 20 --changes 6

Prints, per run: samples lost beyond the warm-up, the longest gap between two
outputs, each set_parameters call's duration, and the libraries the kernel
cache holds after the node's first start and at the end.  Run by hand.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))   # run by hand too, not only by make (PYTHONPATH)
sys.path.insert(0, str(REPO / 'test'))
INPUT = '/bench/joint_states'
NODE = 'bench_payload'
TORQUE = f'/{NODE}/torque'
RATE = 1000.0
WARMUP = 1.0  # s published before the measured window


def _init_rclpy():
    import rclpy
    rclpy.init()
    return rclpy


def _names() -> list[str]:
    from urdf_oracle import UR5
    from prr_dynamics_ros import load_urdf
    return load_urdf(UR5).joint_names


def role_publisher(duration: float) -> None:
    """Publish a moving UR5 JointState at 1 kHz, WARMUP s then ``duration`` s; print counts."""
    rclpy = _init_rclpy()
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    names = _names()
    node = rclpy.create_node('bench_payload_publisher')
    publisher = node.create_publisher(JointState, INPUT, QoSProfile(depth=100))
    deadline = time.monotonic() + 60.0
    while publisher.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            raise SystemExit('publisher: the node did not subscribe')
        time.sleep(0.01)
    time.sleep(0.5)
    print('ready', flush=True)
    total = int(round((WARMUP + duration) * RATE))
    start = time.perf_counter()
    for k in range(total):
        delay = start + k / RATE - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        t = k / RATE
        message = JointState(name=names,
                             position=[0.5 * math.sin(t + i) for i in range(len(names))],
                             velocity=[0.5 * math.cos(t + i) for i in range(len(names))])
        message.header.frame_id = 'w' if k < WARMUP * RATE else 'm'
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        publisher.publish(message)
    publisher.wait_for_all_acked(Duration(seconds=10))
    print(json.dumps({'measured': total - int(WARMUP * RATE)}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def role_subscriber(out: str) -> None:
    """Record the receipt time of each measured torque output, until SIGINT."""
    rclpy = _init_rclpy()
    import struct
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    node = rclpy.create_node('bench_payload_subscriber')
    header = struct.Struct('<iIIc')
    times: list[int] = []

    def on_torque(data):
        if header.unpack_from(data, 4)[3] == b'm':
            times.append(time.monotonic_ns())
    subscription = node.create_subscription(JointState, TORQUE, on_torque,
                                            QoSProfile(depth=10000), raw=True)
    executor = EventsExecutor()
    executor.add_node(node)
    while subscription.get_publisher_count() < 1:
        executor.spin_once(timeout_sec=0.01)
    print('ready', flush=True)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    Path(out).write_text(json.dumps(times))


def role_changer(changes: int, duration: float) -> None:
    """Change payload.mass ``changes`` times over ``duration`` s; print each call's seconds."""
    rclpy = _init_rclpy()
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    node = rclpy.create_node('bench_payload_changer')
    client = node.create_client(SetParameters, f'/{NODE}/set_parameters')
    while not client.wait_for_service(timeout_sec=0.1):
        pass
    print('ready', flush=True)
    time.sleep(WARMUP)
    calls = []
    for i in range(changes):
        time.sleep(duration / (changes + 1))
        request = SetParameters.Request(parameters=[
            Parameter('payload.mass', value=[1.0, 2.5, 0.0][i % 3]).to_parameter_msg()])
        start = time.perf_counter()
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=30.0)
        calls.append({'seconds': time.perf_counter() - start,
                      'ok': future.done() and future.result().results[0].successful})
    print(json.dumps(calls), flush=True)


def _child(args: list[str], env: dict, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], env=env, **kwargs)


def _ready(process: subprocess.Popen, what: str) -> None:
    if process.stdout.readline().strip() != 'ready':
        raise RuntimeError(f'{what} failed to start')


def measure(changes: int, duration: float, work: Path, cache: Path) -> dict:
    """One run: the node recording, fed at 1 kHz, with ``changes`` payload changes."""
    from urdf_oracle import UR5
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PRR_DYNAMICS_CACHE_DIR=str(cache))
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    env.pop('PRR_DYNAMICS_COMPILE', None)  # the default: compiled
    bag = work / f'bag_{changes}'
    node = _child(['-m', 'prr_dynamics_ros.ros.node', '--ros-args', '-r', f'__node:={NODE}',
                   '-r', f'joint_states:={INPUT}', '-p', f'urdf_file:={UR5}',
                   '-p', f'record_bag:={bag}', '--log-level', 'warn'], env)
    out = work / f'times_{changes}.json'
    subscriber = _child([__file__, '--role', 'subscriber', '--out', str(out)], env,
                        stdout=subprocess.PIPE, text=True)
    processes = [node, subscriber]
    try:
        _ready(subscriber, 'subscriber')
        after_start = sorted(p.name for p in cache.glob('kernels_*.so'))
        changer = None
        if changes:
            changer = _child([__file__, '--role', 'changer', '--changes', str(changes),
                              '--duration', str(duration)], env, stdout=subprocess.PIPE,
                             text=True)
            processes.append(changer)
            _ready(changer, 'changer')
        publisher = _child([__file__, '--role', 'publisher', '--duration', str(duration)], env,
                           stdout=subprocess.PIPE, text=True)
        processes.append(publisher)
        _ready(publisher, 'publisher')
        published = json.loads(publisher.communicate(timeout=duration + 120)[0].splitlines()[-1])
        calls = (json.loads(changer.communicate(timeout=60)[0].splitlines()[-1])
                 if changer else [])
        time.sleep(1.0)
        subscriber.send_signal(signal.SIGINT)
        subscriber.wait(timeout=30)
    finally:
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
                try:
                    process.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    process.kill()
    times = json.loads(out.read_text())
    gaps = [(b - a) * 1e-6 for a, b in zip(times, times[1:])]
    return {'changes': changes, 'lost': published['measured'] - len(times),
            'max_gap_ms': max(gaps) if gaps else math.nan, 'calls': calls,
            'libraries_after_start': after_start,
            'libraries_at_end': sorted(p.name for p in cache.glob('kernels_*.so'))}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (or one of its roles); print one line per run."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--duration', type=float, default=10.0, help='measured seconds per run')
    parser.add_argument('--changes', type=int, default=3, help='payload changes in the run')
    parser.add_argument('--role', choices=['publisher', 'subscriber', 'changer'],
                        help=argparse.SUPPRESS)
    parser.add_argument('--out', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == 'publisher':
        role_publisher(args.duration)
        return 0
    if args.role == 'subscriber':
        role_subscriber(args.out)
        return 0
    if args.role == 'changer':
        role_changer(args.changes, args.duration)
        return 0
    print(f'load average before: {os.getloadavg()[0]:.2f}')
    with tempfile.TemporaryDirectory(prefix='bench_payload.') as tmp:
        work, cache = Path(tmp), Path(tmp) / 'cache'
        results = [measure(n, args.duration, work, cache) for n in (0, args.changes)]
    for r in results:
        calls = ', '.join(f"{1e3 * c['seconds']:.1f} ms{'' if c['ok'] else ' REFUSED'}"
                          for c in r['calls']) or '-'
        print(f"{r['changes']} payload changes: lost {r['lost']} samples, longest gap between "
              f"outputs {r['max_gap_ms']:.1f} ms; set_parameters calls: {calls}; kernel "
              f"libraries after the first start {len(r['libraries_after_start'])}, at the end "
              f"{len(r['libraries_at_end'])}")
    base, changed = results
    print(f"against the run without changes: {changed['lost'] - base['lost']:+d} samples lost, "
          f"longest gap {changed['max_gap_ms'] / base['max_gap_ms']:.2f}x")
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
