"""
Payload identification against MuJoCo: offline, live in-process, and through the node's service.

MuJoCo simulates the UR5 and the Panda (example-robot-data) tracking the
multi-sine of :mod:`mujoco_truth` for 12 s at 1 kHz with a payload of 1, 2
or 3 kg as a body of its own fixed to the tip link (the controller, MuJoCo's
inverse dynamics, knows it; the package's model does not).  The JointState
stream carries the sensor noise of :func:`mujoco_truth.measure` (``noisy``:
17-bit positions, σ 0.01 rad/s velocities, 50 µs stamp jitter, 0.5 % of the
messages lost) and efforts = the motor torques with 1 % noise.  Per case:

* offline: the stream as a bag through ``identify_payload`` (offline
  estimator, :func:`tools.identify_payload.identify`);
* live: the node's pipeline in-process (:class:`LivePipeline`, Kalman,
  the node's defaults) sample by sample into the node's ring
  (:class:`RecentSamples`, 10 s), then the fit the service runs on it; its
  time over 5 repeats (median and worst), against one batch inverse
  dynamics of the same samples measured in the same run;
* service (one case, ``--service-case``; ``--no-service`` skips it): the
  node from the source tree, fed by a publisher process: the first 9 s
  paced by the node's outputs (nothing lost, whatever the load), the last
  3 s in real time at 1 kHz, during which ``~/estimate_payload`` is called
  (at 11 s: the ring's 10 s window is [1, 11] s); the payload read back with
  ``get_parameters``; the call's time and the longest gap between two
  ~/torque outputs while it ran, against the longest in the second before.

Errors: the mass [%], the centre of mass [mm, the distance] and the inertia
about the centre of mass (the largest entry error / the largest true moment,
when fitted).  The targets: mass within 3 %, centre of mass within 1 cm.

Run by hand: ``make bench-identification`` or
``python benchmarks/bench_payload_identification.py``.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / 'test')]

from bag_tools import joint_state, serialize, write_bag  # noqa: E402
import mujoco_truth as truth  # noqa: E402
from prr_dynamics_ros.core.effort.external import ExternalTorqueStage  # noqa: E402
from prr_dynamics_ros.core.identification.payload import identify_payload  # noqa: E402
from prr_dynamics_ros.core.live import LivePipeline, LiveSample, RecentSamples  # noqa: E402
from prr_dynamics_ros.core.robot.chain import Link  # noqa: E402
from prr_dynamics_ros.tools import identify_payload as tool  # noqa: E402

DURATION = 12.0
WINDOW = 10.0
PAYLOADS = {
    '1 kg': Link(1.0, [0.0, 0.05, 0.04], np.diag([0.002, 0.002, 0.001])),
    '2 kg': Link(2.0, [0.03, -0.02, 0.09], np.diag([0.006, 0.008, 0.004])),
    '3 kg': Link(3.0, [-0.04, 0.02, 0.12], np.diag([0.010, 0.012, 0.006])),
}
ROBOTS = ('ur5', 'panda')
NODE = 'bench_payload_id'
#: [s] the stream paced by the node's outputs; the rest is published in real time.
PACED = 9.0
INPUT = '/bench_payload_id/joint_states_in'


def errors(mass: float, com, inertia, fitted: str, load: Link) -> dict:
    """Return the errors of a fitted payload against ``load``."""
    result = {'mass_pct': 100 * (mass - load.mass) / load.mass,
              'com_mm': 1e3 * float(np.linalg.norm(np.subtract(com, load.com))),
              'fitted': fitted, 'inertia_rel': float('nan')}
    if fitted == 'full':
        result['inertia_rel'] = float(np.abs(np.subtract(inertia, load.inertia)).max()
                                      / np.linalg.eigvalsh(load.inertia).max())
    return result


def stream(robot: str, load: Link, seed: int = 3):
    """Simulate one case; return the run, its sensor stream and the efforts."""
    run = truth.simulate(robot, DURATION, continuous=True, payload=load)
    sensors = truth.measure(run, 'noisy', seed=seed)
    effort = run.torque[sensors.rows] * (
        1 + 0.01 * np.random.default_rng(seed + 8).standard_normal(sensors.q.shape))
    return run, sensors, effort


def offline(robot: str, run, sensors, effort, load: Link, work: Path) -> dict:
    """Identify the payload of the stream as a bag, as ``identify_payload`` does."""
    messages = [(int(s), serialize(joint_state(int(s), run.joint_names, a, b, e)))
                for s, a, b, e in zip(sensors.stamp_ns, sensors.q, sensors.qd, effort)]
    bag = write_bag(work / f'{robot}_{load.mass:g}', 'mcap', {
        '/joint_states': ('sensor_msgs/msg/JointState', messages)})
    model = truth.package_model(robot)
    start = time.perf_counter()
    fit = tool.identify(bag, '/joint_states', model, Link(0.0, np.zeros(3), np.zeros((3, 3))))
    seconds = time.perf_counter() - start
    return {**errors(fit.mass, fit.com, fit.inertia, fit.fitted, load),
            'seconds': seconds}


def live(robot: str, run, sensors, effort, load: Link) -> dict:
    """Run the node's pipeline and ring in-process; fit as the service does; time the fit."""
    model = truth.package_model(robot)
    pipeline = LivePipeline(model, estimator='kalman',
                            external=ExternalTorqueStage(model, 'total'))
    ring = RecentSamples(model.dof, WINDOW)
    names = run.joint_names
    for k in range(len(sensors.stamp_ns)):
        stamp = int(sensors.stamp_ns[k])
        result = pipeline.process(stamp, names, sensors.q[k].tolist(), sensors.qd[k].tolist(),
                                  effort[k].tolist())
        if result.__class__ is LiveSample:
            ring.append(stamp, result.q, result.qd, result.effort)
    model.kernels.library('identification')   # loaded before, as the service does
    times, fit = [], None
    for _ in range(5):
        start = time.perf_counter()
        t, q, qd, measured = ring.latest()
        fit = identify_payload(model, t, q, qd, measured)
        times.append(time.perf_counter() - start)
    start = time.perf_counter()
    model.inverse_dynamics(q, qd, np.zeros_like(q))
    batch = time.perf_counter() - start
    return {**errors(fit.mass, fit.com, fit.inertia, fit.fitted, load),
            'fit_ms': 1e3 * statistics.median(times), 'fit_worst_ms': 1e3 * max(times),
            'batch_ms': 1e3 * batch, 'samples': len(t), 'note': fit.note}


def role_publisher(data: str) -> None:
    """
    Publish the stream of ``data`` (.npz): paced by the node's outputs, then in real time.

    The samples up to :data:`PACED` s go in blocks of 50, each once the
    node's ~/torque outputs of the one before came (its input never
    overflows, whatever the machine's load); the rest at their stamps' pace,
    at 1 kHz, after a line ``realtime``.  Prints ``done SECONDS LATE`` at the end.
    """
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    arrays = np.load(data)
    names = [str(n) for n in arrays['names']]
    rclpy.init()
    node = rclpy.create_node('bench_payload_id_publisher')
    publisher = node.create_publisher(JointState, INPUT, QoSProfile(depth=1000))
    outputs = [0]
    subscription = node.create_subscription(
        JointState, f'/{NODE}/torque', lambda _: outputs.__setitem__(0, outputs[0] + 1),
        QoSProfile(depth=10000), raw=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stamps = arrays['stamp_ns']
    messages = []
    for k, stamp in enumerate(stamps):
        message = JointState(name=names, position=arrays['q'][k].tolist(),
                             velocity=arrays['qd'][k].tolist(),
                             effort=arrays['effort'][k].tolist())
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(int(stamp), 10**9)
        messages.append(message)
    while publisher.get_subscription_count() < 1 or subscription.get_publisher_count() < 1:
        executor.spin_once(timeout_sec=0.01)
    time.sleep(0.5)
    print('ready', flush=True)
    paced = int(np.searchsorted(stamps, stamps[0] + PACED * 1e9))
    for first in range(0, paced, 50):
        for message in messages[first:min(first + 50, paced)]:
            publisher.publish(message)
        deadline = time.monotonic() + 10.0
        # the estimator's first samples give no output
        while outputs[0] < min(first + 50, paced) - 5 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.005)
    print('realtime', flush=True)
    late = 0.0
    start = time.perf_counter()
    for stamp, message in zip(stamps[paced:], messages[paced:]):
        delay = start + (stamp - stamps[paced]) * 1e-9 - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        late = max(late, -delay)
        publisher.publish(message)
    publisher.wait_for_all_acked(Duration(seconds=10))
    print(f'done {time.perf_counter() - start:.1f} {late:.4f}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def service(robot: str, run, sensors, effort, load: Link, work: Path) -> dict:
    """Feed the node from source in real time, call ~/estimate_payload, read the payload."""
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import parameter_value_to_python
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    data = work / 'stream.npz'
    np.savez(data, names=np.array(run.joint_names), stamp_ns=sensors.stamp_ns, q=sensors.q,
             qd=sensors.qd, effort=effort)
    urdf, gravity, fixed = truth.ROBOTS[robot]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    args = ['-m', 'prr_dynamics_ros.ros.node', '--ros-args', '-r', f'__node:={NODE}',
            '-r', f'joint_states:={INPUT}', '-p', f'urdf_file:={urdf}',
            '-p', f'urdf_gravity:={list(gravity)}', '-p', f'payload_window:={WINDOW}']
    if fixed:
        args += ['-p', f'fixed_joints:={list(fixed)}']
    log = open(work / 'node.log', 'w', encoding='utf-8')
    node_process = subprocess.Popen([sys.executable, *args], env=env, stdout=log,
                                    stderr=subprocess.STDOUT)
    publisher = None
    rclpy.init()
    peer = rclpy.create_node('bench_payload_id_peer')
    received: list[int] = []
    peer.create_subscription(JointState, f'/{NODE}/torque',
                             lambda _: received.append(time.monotonic_ns()),
                             QoSProfile(depth=10000), raw=True)
    trigger = peer.create_client(Trigger, f'/{NODE}/estimate_payload')
    getter = peer.create_client(GetParameters, f'/{NODE}/get_parameters')
    executor = SingleThreadedExecutor()
    executor.add_node(peer)

    def wait(future, timeout: float = 60.0):
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError('no answer from the node')
            executor.spin_once(timeout_sec=0.01)
        return future.result()

    try:
        deadline = time.monotonic() + 120
        while not (trigger.service_is_ready() and getter.service_is_ready()):
            if time.monotonic() > deadline:
                raise RuntimeError('the node did not start')
            executor.spin_once(timeout_sec=0.05)
        publisher = subprocess.Popen([sys.executable, __file__, '--role', 'publisher',
                                      '--data', str(data)], env=env, stdout=subprocess.PIPE,
                                     text=True)
        if publisher.stdout.readline().strip() != 'ready':
            raise RuntimeError('the publisher did not start')
        if publisher.stdout.readline().strip() != 'realtime':
            raise RuntimeError('the publisher stopped')
        start = time.monotonic()
        while time.monotonic() - start < DURATION - PACED - 1.0:
            executor.spin_once(timeout_sec=0.01)
        while True:   # until the kernels are compiled (a fresh cache)
            called = time.monotonic_ns()
            response = wait(trigger.call_async(Trigger.Request()))
            answered = time.monotonic_ns()
            if 'being compiled' not in response.message:
                break
            time.sleep(0.5)
        while publisher.poll() is None:     # the rest of the stream, received
            executor.spin_once(timeout_sec=0.01)
        published = publisher.communicate(timeout=10 * DURATION)[0].split()
        values = wait(getter.call_async(GetParameters.Request(
            names=['payload.mass', 'payload.com', 'payload.inertia']))).values
    finally:
        for process in (publisher, node_process):
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGINT)
                try:
                    process.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    process.kill()
        peer.destroy_node()
        rclpy.try_shutdown()
        log.close()
    if not received:
        print((work / 'node.log').read_text(encoding='utf-8')[-3000:])
    mass, com, inertia = (parameter_value_to_python(v) for v in values)
    xx, xy, xz, yy, yz, zz = inertia
    tensor = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    times = np.array(received)
    during = times[(times >= called) & (times <= answered + 50_000_000)]
    before = times[(times >= called - 1_000_000_000) & (times < called)]
    gap = float(np.diff(during).max()) * 1e-6 if len(during) > 1 else float('nan')
    gap_before = float(np.diff(before).max()) * 1e-6 if len(before) > 1 else float('nan')
    fitted = 'full' if np.any(tensor) else 'point mass'
    return {**errors(mass, com, tensor, fitted, load), 'success': response.success,
            'message': response.message, 'call_ms': (answered - called) * 1e-6,
            'gap_ms': gap, 'gap_before_ms': gap_before, 'outputs': len(times),
            'published_s': float(published[1]), 'late_ms': 1e3 * float(published[2])}


def _row(name: str, r: dict) -> str:
    inertia = '-' if np.isnan(r['inertia_rel']) else f"{100 * r['inertia_rel']:.0f} %"
    return (f"{name:<20}{r['mass_pct']:>+9.2f} %{r['com_mm']:>9.2f} mm   "
            f"{r['fitted']:<11}{inertia:>9}")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (or its publisher role); print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--no-service', action='store_true',
                        help='skip the run through the node\'s service')
    parser.add_argument('--service-case', default='panda 2 kg',
                        help='the case run through the service (default: panda 2 kg)')
    parser.add_argument('--cases', nargs='+', metavar='CASE',
                        help='run these cases only (e.g. "ur5 1 kg")')
    parser.add_argument('--role', choices=['publisher'], help=argparse.SUPPRESS)
    parser.add_argument('--data', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == 'publisher':
        role_publisher(args.data)
        return 0
    print(f'load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)')
    header = f"{'case':<20}{'mass':>11}{'COM':>12}   {'fitted':<11}{'inertia':>9}"
    rows: dict[str, list[str]] = {'offline': [], 'live': [], 'service': []}
    timings = []
    with tempfile.TemporaryDirectory(prefix='bench_payload_id.') as tmp:
        work = Path(tmp)
        for robot in ROBOTS:
            for label, load in PAYLOADS.items():
                name = f'{robot} {label}'
                if args.cases and name not in args.cases:
                    continue
                run, sensors, effort = stream(robot, load)
                rows['offline'].append(_row(name, offline(robot, run, sensors, effort, load,
                                                          work)))
                result = live(robot, run, sensors, effort, load)
                rows['live'].append(_row(name, result))
                timings.append((name, result))
                if name == args.service_case and not args.no_service:
                    got = service(robot, run, sensors, effort, load, work)
                    rows['service'].append(_row(name, got) + (
                        f"  call {got['call_ms']:.0f} ms, longest output gap during it "
                        f"{got['gap_ms']:.0f} ms (before: {got['gap_before_ms']:.0f} ms); "
                        f"{got['outputs']} outputs of {len(sensors.stamp_ns)} messages "
                        f"published in {got['published_s']:.1f} s (at worst "
                        f"{got['late_ms']:.0f} ms late)"
                        + (f"; the node: {got['message'].rsplit('; ', 1)[-1]}"
                           if got['success'] else f"; REFUSED: {got['message']}")))
    for kind, lines in rows.items():
        if lines:
            print(f'\n{kind}: error of the fitted payload (targets: mass 3 %, COM 10 mm)')
            print(header)
            print('\n'.join(lines))
    print(f'\nthe service\'s fit of a {WINDOW:g} s window at 1 kHz (ring copy + equations + '
          'fit; median and worst of 5), against one batch inverse dynamics of its samples:')
    for name, r in timings:
        print(f"{name:<20}{r['samples']:>6} samples  fit {r['fit_ms']:6.1f} ms (worst "
              f"{r['fit_worst_ms']:.1f})  batch dynamics {r['batch_ms']:5.1f} ms  ratio "
              f"{r['fit_ms'] / r['batch_ms']:.1f}")
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
