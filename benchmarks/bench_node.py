"""
Live node benchmark: loss, end-to-end latency and CPU at 1 kHz, and the highest zero-loss rate.

Three processes per run, all with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``:
a publisher sending JointState at a fixed rate (stamped with the wall clock
at publish), the node under test, and a subscriber on all five outputs that
records, for each ``torque`` message, receipt time − input stamp.  The same
run measures the floor rclpy sets: a bare node that republishes each input on
the same five topics with no computation, with the default executor and with
the EventsExecutor the node uses.

    python benchmarks/bench_node.py                 # 60 s at 1 kHz + rate sweep
    python benchmarks/bench_node.py --duration 10   # shorter
    python benchmarks/bench_node.py --processing    # per-sample processing only, PRR and Panda
    python benchmarks/bench_node.py --kinds bare-events node-events node-params --rates

``node-panda`` is the node on a 7-joint arm (the Panda from example-robot-data, fingers
fixed) with efforts in its input: τ_ext and the tip wrench computed and published too.
``node-params`` is the node with a fourth process changing its parameters
every second (``set_parameters_atomically``: payload and gravity, alternating
between two models, each change rebuilding the model) while the input flows.

Prints one line per run and the node/bare ratios.  Run by hand, not in CI.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))   # run by hand too, not only by make (PYTHONPATH)
INPUT = '/bench/joint_states'
NODE = 'bench_node'
OUTPUTS = [f'/{NODE}/{t}' for t in ('torque', 'inertia', 'coriolis', 'gravity', 'mass_matrix')]
NAMES = ['joint1', 'joint2', 'joint3']
#: The 7-joint arm of ``node-panda``: example-robot-data's Panda, fingers fixed, efforts in.
PANDA_NAMES = [f'panda_joint{i}' for i in range(1, 8)]
WARMUP = 1.0  # s published before the measured window (frame_id 'w', not counted)


def _init_rclpy():
    import rclpy
    rclpy.init()
    return rclpy


def _executor(name: str):
    from rclpy.executors import SingleThreadedExecutor
    if name == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def _spin(rclpy, executor, until=lambda: False) -> None:
    from rclpy.executors import ExternalShutdownException
    try:
        while rclpy.ok() and not until():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def role_bare(executor_name: str) -> None:
    """Republish each input on the five output topics, no computation."""
    rclpy = _init_rclpy()
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    from prr_dynamics_ros.ros.node import NODE_SETTINGS
    node = rclpy.create_node(NODE)
    # The node's default depths, so that the floor is measured with the same QoS.
    qos = QoSProfile(depth=NODE_SETTINGS['output_qos_depth'])
    joint_pubs = [node.create_publisher(JointState, t, qos) for t in OUTPUTS[:4]]
    matrix_pub = node.create_publisher(Float64MultiArray, OUTPUTS[4], qos)
    matrix = Float64MultiArray(data=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    matrix.layout.dim = [MultiArrayDimension(label='rows', size=3, stride=9),
                         MultiArrayDimension(label='cols', size=3, stride=3)]

    def republish(message):
        for publisher in joint_pubs:
            publisher.publish(message)
        matrix_pub.publish(matrix)
    node.create_subscription(JointState, INPUT, republish,
                             QoSProfile(depth=NODE_SETTINGS['input_qos_depth']))
    executor = _executor(executor_name)
    executor.add_node(node)
    _spin(rclpy, executor)


def role_publisher(rate: float, duration: float, panda: bool = False) -> None:
    """
    Publish the report trajectory at ``rate`` Hz: WARMUP s, then ``duration`` s measured.

    ``panda``: sines on the Panda's 7 joints, with efforts.
    """
    rclpy = _init_rclpy()
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    node = rclpy.create_node('bench_publisher')
    publisher = node.create_publisher(JointState, INPUT, QoSProfile(depth=100))
    deadline = time.monotonic() + 30.0
    while publisher.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            raise SystemExit('bench publisher: the node did not subscribe')
        time.sleep(0.01)
    time.sleep(0.5)  # let the node's side of discovery finish too
    period = 1.0 / rate
    total = int(round((WARMUP + duration) * rate))
    warm = int(round(WARMUP * rate))
    start = time.perf_counter()
    measured = 0
    for k in range(total):
        target = start + k * period
        delay = target - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        t = k * period
        if panda:
            message = JointState(name=PANDA_NAMES,
                                 position=[0.3 * math.sin((j + 1) * t) for j in range(7)],
                                 velocity=[0.3 * (j + 1) * math.cos((j + 1) * t)
                                           for j in range(7)],
                                 effort=[5.0 * math.sin(t + j) for j in range(7)])
        else:
            message = JointState(name=NAMES,
                                 position=[math.sin(t), math.cos(2 * t), math.sin(3 * t)],
                                 velocity=[math.cos(t), -2 * math.sin(2 * t),
                                           3 * math.cos(3 * t)])
        message.header.frame_id = 'w' if k < warm else 'm'
        stamp = time.time_ns()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 10**9)
        publisher.publish(message)
        measured += k >= warm
    elapsed = time.perf_counter() - start
    from rclpy.duration import Duration
    publisher.wait_for_all_acked(Duration(seconds=10))  # do not drop the last ones at exit
    print(json.dumps({'published': measured, 'total': total, 'achieved_rate': total / elapsed}),
          flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def role_subscriber(out: str) -> None:
    """Record receipt − stamp of each measured torque message; count every output."""
    rclpy = _init_rclpy()
    import numpy as np
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    node = rclpy.create_node('bench_subscriber')
    qos = QoSProfile(depth=10000)
    latencies: list[int] = []
    counts = dict.fromkeys(OUTPUTS, 0)

    header = struct.Struct('<iIIc')  # CDR: stamp sec, nanosec, frame_id length, first char

    def on_torque(data):
        now = time.time_ns()
        counts[OUTPUTS[0]] += 1
        sec, nanosec, _, frame = header.unpack_from(data, 4)
        if frame == b'm':
            latencies.append(now - sec * 1_000_000_000 - nanosec)

    def counter(topic):
        def count(message):
            counts[topic] += 1
        return count
    # Raw (serialised) messages: the subscriber must not be the bottleneck.
    subscriptions = [node.create_subscription(JointState, OUTPUTS[0], on_torque, qos, raw=True)]
    subscriptions += [node.create_subscription(JointState, t, counter(t), qos, raw=True)
                      for t in OUTPUTS[1:4]]
    subscriptions.append(node.create_subscription(Float64MultiArray, OUTPUTS[4],
                                                  counter(OUTPUTS[4]), qos, raw=True))
    executor = _executor('events')
    executor.add_node(node)
    deadline = time.monotonic() + 30.0
    while not all(s.get_publisher_count() >= 1 for s in subscriptions):
        if time.monotonic() > deadline:
            raise SystemExit('bench subscriber: the node did not publish')
        executor.spin_once(timeout_sec=0.01)
    print('ready', flush=True)
    _spin(rclpy, executor)
    np.save(out, np.array(latencies, dtype=np.int64))
    Path(out).with_suffix('.json').write_text(json.dumps(counts))


def role_changer(period: float) -> None:
    """Change the node's payload and gravity every ``period`` s until SIGINT; print the count."""
    rclpy = _init_rclpy()
    from rcl_interfaces.srv import SetParametersAtomically
    from rclpy.parameter import Parameter
    node = rclpy.create_node('bench_changer')
    client = node.create_client(SetParametersAtomically, f'/{NODE}/set_parameters_atomically')
    sets = [{'payload.mass': 2.5, 'payload.com': [0.1, 0.0, 0.0], 'gravity': [0.0, -9.81, 0.0]},
            {'payload.mass': 0.0, 'payload.com': [0.0, 0.0, 0.0], 'gravity': [-9.81, 0.0, 0.0]}]
    done = {'ok': 0, 'refused': 0}
    print('ready', flush=True)
    try:
        while not client.wait_for_service(timeout_sec=0.1):
            pass
        while rclpy.ok():
            values = sets[(done['ok'] + done['refused']) % 2]
            future = client.call_async(SetParametersAtomically.Request(
                parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
            rclpy.spin_until_future_complete(node, future, timeout_sec=5.0)
            ok = future.done() and future.result().result.successful
            done['ok' if ok else 'refused'] += 1
            time.sleep(period)
    except KeyboardInterrupt:
        pass
    print(json.dumps(done), flush=True)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _child(args: list[str], **kwargs) -> subprocess.Popen:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    return subprocess.Popen([sys.executable, *args], env=env, **kwargs)


def measure(kind: str, rate: float, duration: float, workdir: Path) -> dict:
    """One run: node ``kind`` (node-events, node-single, node-params, node-panda, bare-*)."""
    if kind.startswith('node'):
        executor = 'single_threaded' if kind == 'node-single' else 'events'
        robot = []
        if kind == 'node-panda':
            sys.path.insert(0, str(REPO / 'test'))
            from urdf_oracle import PANDA, PANDA_FINGERS
            robot = ['-p', f'urdf_file:={PANDA}', '-p', 'urdf_gravity:=[0.0, 0.0, -9.81]',
                     '-p', f'fixed_joints:=[{", ".join(PANDA_FINGERS)}]']
        server = _child(['-m', 'prr_dynamics_ros.ros.node', '--ros-args', '-r', f'__node:={NODE}',
                         '-r', f'joint_states:={INPUT}', '-p', f'executor:={executor}', *robot,
                         '--log-level', 'warn'])
    else:
        server = _child([__file__, '--role', 'bare', '--executor', kind.split('-')[1]])
    out = workdir / f'{kind}_{rate:g}.npy'
    subscriber = _child([__file__, '--role', 'subscriber', '--out', str(out)],
                        stdout=subprocess.PIPE, text=True)
    try:
        if subscriber.stdout.readline().strip() != 'ready':
            raise RuntimeError('subscriber failed to start')
        changer = None
        if kind == 'node-params':
            changer = _child([__file__, '--role', 'changer'], stdout=subprocess.PIPE, text=True)
            if changer.stdout.readline().strip() != 'ready':
                raise RuntimeError('parameter changer failed to start')
        cpu_before, wall_before = _cpu_seconds(server.pid), time.monotonic()
        publisher = _child([__file__, '--role', 'publisher', '--rate', str(rate),
                            '--duration', str(duration),
                            *(['--panda'] if kind == 'node-panda' else [])],
                           stdout=subprocess.PIPE, text=True)
        result = json.loads(publisher.communicate(timeout=duration + 120)[0])
        cpu = (_cpu_seconds(server.pid) - cpu_before) / (time.monotonic() - wall_before)
        changes = {}
        if changer is not None:
            changer.send_signal(signal.SIGINT)
            changes = json.loads(changer.communicate(timeout=30)[0].splitlines()[-1])
        time.sleep(1.0)  # let the last outputs arrive
        subscriber.send_signal(signal.SIGINT)
        subscriber.wait(timeout=30)
    finally:
        for process in (server, subscriber):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
                try:
                    process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    process.kill()
    import numpy as np
    latencies = np.load(out) * 1e-6
    counts = json.loads(out.with_suffix('.json').read_text())
    received = latencies.size
    # The node publishes nothing for the first 2 inputs (estimator warm-up).
    expected = result['total'] - (2 if kind.startswith('node') else 0)
    return {'kind': kind, 'rate': rate, 'duration': duration,
            'achieved_rate': result['achieved_rate'], 'published': result['published'],
            'lost': result['published'] - received,
            'lost_any_topic': max(expected - c for c in counts.values()),
            'p50': float(np.percentile(latencies, 50)) if received else math.nan,
            'p99': float(np.percentile(latencies, 99)) if received else math.nan,
            'max': float(latencies.max()) if received else math.nan, 'cpu': cpu,
            'changes': changes}


def _line(r: dict) -> str:
    return (f"{r['kind']:<13} {r['rate']:>6g} Hz {r['duration']:>5g} s "
            f"(sent at {r['achieved_rate']:7.1f} Hz)  lost {r['lost']:>6} "
            f"(any topic {r['lost_any_topic']:>6})  latency p50 {r['p50']:7.3f} ms  "
            f"p99 {r['p99']:8.3f} ms  max {r['max']:9.3f} ms  node CPU {100 * r['cpu']:5.1f} %"
            + (f"  parameter changes {r['changes']['ok']} applied, "
               f"{r['changes']['refused']} refused" if r['changes'] else ''))


def processing(samples: int) -> None:
    """
    Print the node's per-sample processing time, without ROS: decode, estimate, dynamics, encode.

    What the node does with one JointState message between receiving its CDR
    bytes and publishing (``InverseDynamicsNode._on_joint_state``): the same
    decoder, ``LivePipeline`` (the node's default settings: the Kalman filter)
    and encoder, for the PRR and a 7-joint URDF arm (the Panda), with the
    compiled kernels and with the numpy kernels, without efforts and with them
    (the external-torque stage of the node's default settings, with collision
    thresholds: τ_ext by the momentum observer, the tip wrench and the collision
    detector).  Positions follow sines at 1 kHz, velocities given.
    """
    import statistics

    import numpy as np
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    sys.path.insert(0, str(REPO / 'test'))
    from urdf_oracle import PANDA, PANDA_FINGERS
    from prr_dynamics_ros import load_robot, schema
    from prr_dynamics_ros.core.live import LivePipeline, LiveSample
    from prr_dynamics_ros.params.robot import load_urdf
    from prr_dynamics_ros.io.messages import JointStateDecoder, OutputEncoder
    from prr_dynamics_ros.ros.effort_outputs import effort_stage
    from prr_dynamics_ros.ros.node import estimator_options, NODE_SETTINGS

    robots = {'PRR (3 joints)': lambda: load_robot(),
              'Panda (7 joints)': lambda: load_urdf(PANDA, fixed_joints=PANDA_FINGERS)}
    for name, load in robots.items():
        for setting, efforts in (('1', False), ('0', False), ('1', True), ('0', True)):
            os.environ['PRR_DYNAMICS_COMPILE'] = setting
            model = load()
            pipeline = LivePipeline(
                model, NODE_SETTINGS['max_gap'], NODE_SETTINGS['acceleration_cutoff'],
                external=effort_stage(dict(NODE_SETTINGS, collision_thresholds=[50.0] * model.dof),
                                      model) if efforts else None,
                **estimator_options(NODE_SETTINGS))
            encoder = OutputEncoder(model.joint_names, schema.published_terms(model))
            decoder = JointStateDecoder()
            t = np.arange(samples) * 1e-3
            phase = np.arange(model.dof)
            q, qd = np.sin(t[:, None] + phase), np.cos(t[:, None] + phase)
            effort = model.inverse_dynamics(q, qd, -q).torque + 0.1
            messages = []
            for k in range(samples):
                message = JointState(name=model.joint_names, position=q[k].tolist(),
                                     velocity=qd[k].tolist(),
                                     effort=effort[k].tolist() if efforts else [])
                message.header.stamp.sec, message.header.stamp.nanosec = divmod(k * 10**6, 10**9)
                messages.append(serialize_message(message))
            times = []
            for data in messages:
                start = time.perf_counter()
                m = decoder.decode(data)
                result = pipeline.process(m.sec * 1_000_000_000 + m.nanosec, m.name, m.position,
                                          m.velocity, m.effort)
                if result.__class__ is LiveSample:
                    encoder.encode(m.sec, m.nanosec, m.frame_id, result.q, result.qd,
                                   result.terms, result.mass_matrix)
                times.append(time.perf_counter() - start)
            kind = 'compiled' if model.compiled else 'numpy kernels'
            print(f'{name}, {kind}, {pipeline.estimator}'
                  f'{", efforts in (τ_ext, tip wrench, collision detector)" if efforts else ""}'
                  f'{"" if not efforts or pipeline.external.compiled else " (Python forms)"}: '
                  f'per-sample '
                  f'processing (decode, estimate, dynamics, encode; {pipeline.processed} of '
                  f'{samples} samples) median {statistics.median(times) * 1e6:.1f} µs, p99 '
                  f'{np.percentile(times, 99) * 1e6:.1f} µs  (target p99 <= 50 µs for the '
                  f'Panda); load {_load()}', flush=True)


def _load() -> str:
    return ' '.join(Path('/proc/loadavg').read_text().split()[:3])


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (or one of its roles) and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--duration', type=float, default=60.0,
                        help='measured seconds at 1 kHz (default 60)')
    parser.add_argument('--sweep-duration', type=float, default=10.0,
                        help='measured seconds per rate of the sweep (default 10)')
    parser.add_argument('--rates', type=float, nargs='*', default=[2000, 3000, 4000, 5000],
                        help='rates of the zero-loss sweep [Hz]')
    parser.add_argument('--kinds', nargs='*',
                        default=['bare-default', 'bare-events', 'node-events', 'node-single',
                                 'node-params'])
    parser.add_argument('--processing', action='store_true',
                        help='only the per-sample processing time, PRR and Panda, no ROS')
    parser.add_argument('--role', choices=['bare', 'publisher', 'subscriber', 'changer'],
                        help=argparse.SUPPRESS)
    parser.add_argument('--executor', default='default', help=argparse.SUPPRESS)
    parser.add_argument('--rate', type=float, default=1000.0, help=argparse.SUPPRESS)
    parser.add_argument('--out', help=argparse.SUPPRESS)
    parser.add_argument('--panda', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == 'bare':
        role_bare(args.executor)
        return 0
    if args.role == 'publisher':
        role_publisher(args.rate, args.duration, args.panda)
        return 0
    if args.role == 'subscriber':
        role_subscriber(args.out)
        return 0
    if args.role == 'changer':
        role_changer(1.0)
        return 0
    import tempfile
    print(f'{os.cpu_count()} CPUs, load average before: {_load()}', flush=True)
    if args.processing:
        processing(20_000)
        print(f'load average after: {_load()}')
        return 0
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        print(f'-- 1 kHz for {args.duration:g} s', flush=True)
        for kind in args.kinds:
            results[kind, 1000.0] = measure(kind, 1000.0, args.duration, Path(tmp))
            print(_line(results[kind, 1000.0]), flush=True)
        print(f'-- rate sweep, {args.sweep_duration:g} s each (stops at the first loss)',
              flush=True)
        best = {}
        for kind in args.kinds:
            best[kind] = 1000.0 if results[kind, 1000.0]['lost_any_topic'] == 0 else 0.0
            for rate in args.rates:
                result = measure(kind, rate, args.sweep_duration, Path(tmp))
                results[kind, rate] = result
                print(_line(result), flush=True)
                if result['lost_any_topic'] or result['achieved_rate'] < 0.95 * rate:
                    break
                best[kind] = rate
    print(f'load average after: {_load()}')
    print('-- highest zero-loss rate measured: '
          + ', '.join(f'{kind} {rate:g} Hz' for kind, rate in best.items()))
    for node in ('node-events', 'node-single', 'node-params'):
        for bare in ('bare-default', 'bare-events'):
            if node in args.kinds and bare in args.kinds:
                n, b = results[node, 1000.0], results[bare, 1000.0]
                print(f'{node} / {bare} at 1 kHz: p50 {n["p50"] / b["p50"]:.2f}x, '
                      f'p99 {n["p99"] / b["p99"]:.2f}x, CPU {n["cpu"] / b["cpu"]:.2f}x')
    return 0


if __name__ == '__main__':
    sys.exit(main())
