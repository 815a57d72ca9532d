"""
Accuracy of the q̇/q̈ estimators against MuJoCo, through the torque they give.

For each robot (UR5, Panda from example-robot-data, the PRR) MuJoCo simulates
``--seconds`` of multi-sine motion (content up to 2 Hz) under known torques
(test/mujoco_truth.py).  For each sensor case (clean; noisy: 17-bit
positions, σ = 0.01 velocity noise, 50 µs stamp jitter, 0.5 % dropped; and
positions only) it prints, per joint, the RMS error of τ = RNEA(q, q̇, q̈)
as a percentage of that joint's peak torque (of 5 % of the largest joint's
peak for a joint that carries almost nothing), for:

* offline: the default (``local_polynomial``) and today's central
  differences (``finite_difference``), over the whole run;
* live: :class:`LivePipeline` sample by sample, as the node runs it, default
  (``kalman``) and ``finite_difference`` (backward differences), after the
  first 0.3 s, with the lag of the estimated torque behind the true one
  (cross-correlation).

``--dds`` adds the installed node over real DDS: each robot's noisy case
replayed in real time (1 kHz, on the true sample times, with the noisy stamps)
as JointState to two ``prr_dynamics_ros.ros.node`` processes at once (URDF
robot through ``-p urdf_file:=...``; ``estimator`` default and
``finite_difference``), their ``~/torque`` recorded: RMS error and lag as
above, the messages lost, and the largest difference from LivePipeline run
in this process on the same samples.  The same noisy data is also written as
a bag and run through ``process_bag`` (default estimator), the CLI path.

Then the report's trajectory on the PRR with exact velocities (the clean live
target: maximum error after 0.3 s), and the cost per sample of each
estimator (CPU time of this process, so that other load on a shared machine
counts less; simulation times are CPU times too).  ``--figure FILE.png``
sweeps the Kalman filter's ``snap_noise`` and the local polynomial's
``half_window`` on the UR5 and draws doc/estimation.png (noise against lag).

Run by hand: ``make bench-accuracy`` or ``python benchmarks/bench_accuracy.py``.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / 'test')]

import mujoco_truth as truth  # noqa: E402
from prr_dynamics_ros.core.estimation.settings import encoder_resolution  # noqa: E402
from prr_dynamics_ros.core.estimation.offline import estimate_derivatives  # noqa: E402
from prr_dynamics_ros.core.live import LivePipeline  # noqa: E402
from prr_dynamics_ros.params.robot import load_robot  # noqa: E402
from prr_dynamics_ros.core.robot.prr import report_trajectory  # noqa: E402
from prr_dynamics_ros.tools.demo import read_torques, write_joint_states  # noqa: E402

WARM = 0.3  # s of live output left out


def offline(model, stream, types, method):
    """Return (τ̂ (N, n), seconds) of an offline method on a stream."""
    start = time.process_time()
    qd, qdd = estimate_derivatives(stream.stamp_ns, stream.q, stream.qd, method=method,
                                   position_resolution=encoder_resolution(types),
                                   max_gap=0.5 if method != 'finite_difference' else math.inf)
    seconds = time.process_time() - start
    return model.inverse_dynamics(stream.q, qd, qdd).torque, seconds


def live(model, stream, estimator):
    """Return (rows of the stream with output, τ̂, seconds) of LivePipeline sample by sample."""
    pipeline = LivePipeline(model, estimator=estimator)
    names = model.joint_names
    positions = stream.q.tolist()
    velocities = stream.qd.tolist() if stream.qd is not None else [()] * len(positions)
    stamps = stream.stamp_ns.tolist()
    rows, torques = [], []
    start = time.process_time()
    for k, (stamp, q, qd) in enumerate(zip(stamps, positions, velocities)):
        result = pipeline.process(stamp, names, q, qd)
        if result is not None and not isinstance(result, int):
            rows.append(k)
            torques.append(result.terms['torque'])
    seconds = time.process_time() - start
    return np.array(rows), np.array(torques), seconds


def percent(values) -> str:
    return ' '.join(f'{100 * v:6.2f}' for v in values)


def robot_cases(robot: str, seconds: float, figure_data: dict) -> None:
    began = time.process_time()
    run = truth.simulate(robot, duration=seconds)
    model = truth.package_model(robot)
    exact = model.inverse_dynamics(run.q, run.qd, run.qdd).torque
    print(f'\n{robot}: {model.dof} joints {run.joint_types.count("prismatic")} prismatic, '
          f'{seconds:g} s at 1 kHz simulated in {time.process_time() - began:.1f} s CPU; '
          f'peak |τ| {np.round(np.abs(run.torque).max(0), 2).tolist()}')
    worst = (np.abs(exact - run.torque).max(0) / truth.scale(run.torque)).max()
    print(f'  model check, exact q, q̇, q̈ from MuJoCo: RMS '
          f'{percent(truth.rms_error(exact, run.torque))} %, max {100 * worst:.3f} %')
    for case in truth.CASES:
        stream = truth.measure(run, case)
        tau = run.torque[stream.rows]
        print(f'  {case} ({len(stream.rows)} samples), RMS torque error, % of peak per joint:')
        for method in ('local_polynomial', 'finite_difference'):
            estimate, spent = offline(model, stream, run.joint_types, method)
            error = truth.rms_error(estimate, tau)
            print(f'    offline {method:18s} {percent(error)}   (max {100 * error.max():.2f} %; '
                  f'{1e6 * spent / len(tau):.2f} µs/sample)')
            if robot == 'ur5' and case == 'noisy':
                figure_data[f'offline {method}'] = (stream.rows, estimate)
        for estimator in ('kalman', 'finite_difference'):
            rows, estimate, spent = live(model, stream, estimator)
            body = stream.stamp_ns[rows] - stream.stamp_ns[0] >= WARM * 1e9
            error = truth.rms_error(estimate[body], tau[rows][body])
            delay = truth.lag(estimate[body], tau[rows][body], 1e-3)
            print(f'    live    {estimator:18s} {percent(error)}   '
                  f'(max {100 * error.max():.2f} %; lag {1e3 * delay:5.2f} ms; '
                  f'{1e6 * spent / len(rows):.1f} µs/sample with '
                  f'the dynamics)')
            if robot == 'ur5' and case == 'noisy':
                figure_data[f'live {estimator}'] = (stream.rows[rows], estimate)
        if robot == 'ur5' and case == 'noisy':
            figure_data['truth'] = (np.arange(len(run.time)), run.torque)


def _node_process(robot: str, estimator: str) -> subprocess.Popen:
    """Start the node on ``/acc/joint_states`` for a URDF robot, as ``acc_<estimator>``."""
    urdf, gravity, fixed = truth.ROBOTS[robot]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    args = ['--ros-args', '-r', f'__node:=acc_{estimator}',
            '-r', 'joint_states:=/acc/joint_states',
            '-p', f'urdf_file:={urdf}', '-p', f'urdf_gravity:=[{", ".join(map(str, gravity))}]',
            '-p', f'estimator:={estimator}', '--log-level', 'warn']
    if fixed:
        args += ['-p', f'fixed_joints:=[{", ".join(fixed)}]']
    return subprocess.Popen([sys.executable, '-m', 'prr_dynamics_ros.ros.node', *args], env=env)


def replay_over_dds(robot: str, model, stream, times: np.ndarray, estimators) -> dict:
    """
    Publish ``stream`` in real time to one node per estimator; return their torques by stamp.

    Message k goes out at ``times[k]`` s after the start (the true sample
    times), stamped with ``stream.stamp_ns[k]``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    nodes = [_node_process(robot, e) for e in estimators]
    context = rclpy.Context()
    rclpy.init(context=context)
    received = {e: [] for e in estimators}
    try:
        peer = rclpy.create_node('accuracy_replay', context=context)
        depth = QoSProfile(depth=10000)
        publisher = peer.create_publisher(JointState, '/acc/joint_states', depth)

        def receiver(store):
            return store.append  # raw CDR, decoded after the run: keeps up at 2 kHz
        subscriptions = [peer.create_subscription(JointState, f'/acc_{e}/torque',
                                                  receiver(received[e]), depth, raw=True)
                         for e in estimators]
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(peer)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        deadline = time.monotonic() + 60
        while (publisher.get_subscription_count() < len(estimators)
               or any(s.get_publisher_count() < 1 for s in subscriptions)):
            if time.monotonic() > deadline or any(n.poll() is not None for n in nodes):
                raise RuntimeError('the nodes did not come up')
            time.sleep(0.05)
        time.sleep(1.0)  # discovery settles: the first messages are not lost
        names = model.joint_names
        velocities = stream.qd.tolist() if stream.qd is not None else [[]] * len(stream.q)
        messages = []
        for stamp, q, qd in zip(stream.stamp_ns.tolist(), stream.q.tolist(), velocities):
            message = JointState(name=names, position=q, velocity=qd)
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 10**9)
            messages.append(message)
        start = time.monotonic()
        for when, message in zip(times.tolist(), messages):
            ahead = start + when - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            publisher.publish(message)
        late = time.monotonic() - start - times[-1]
        counts = None
        while counts != [len(r) for r in received.values()]:
            counts = [len(r) for r in received.values()]
            time.sleep(1.0)
        executor.shutdown()
        peer.destroy_node()
        for estimator, raws in received.items():
            messages = [deserialize_message(raw, JointState) for raw in raws]
            received[estimator] = {m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec:
                                   list(m.effort) for m in messages}
    finally:
        for node in nodes:
            if node.poll() is None:
                node.send_signal(signal.SIGINT)
        for node in nodes:
            try:
                node.wait(timeout=20)
            except subprocess.TimeoutExpired:
                node.kill()
        rclpy.try_shutdown(context=context)
    return {'received': received, 'late': late}


def dds_cases(robot: str, seconds: float) -> None:
    """The installed node over DDS and process_bag, on the robot's noisy case."""
    estimators = ('kalman', 'finite_difference')
    run = truth.simulate(robot, duration=seconds)
    model = truth.package_model(robot)
    stream = truth.measure(run, 'noisy')
    tau = run.torque[stream.rows]
    began = time.monotonic()
    replay = replay_over_dds(robot, model, stream, run.time[stream.rows], estimators)
    print(f'\n{robot}, noisy, {len(stream.rows)} JointState messages replayed over DDS at '
          f'1 kHz in {time.monotonic() - began:.1f} s (publishing ended '
          f'{1e3 * replay["late"]:.1f} ms late); load {os.getloadavg()[0]:.2f}:')
    index = {stamp: k for k, stamp in enumerate(stream.stamp_ns.tolist())}
    for estimator in estimators:
        got = replay['received'][estimator]
        rows = np.array(sorted(index[s] for s in got))
        estimate = np.array([got[s] for s in stream.stamp_ns[rows].tolist()])
        body = stream.stamp_ns[rows] - stream.stamp_ns[0] >= WARM * 1e9
        error = truth.rms_error(estimate[body], tau[rows][body])
        delay = truth.lag(estimate[body], tau[rows][body], 1e-3)
        local_rows, local, _ = live(model, stream, estimator)
        lost = len(local_rows) - len(rows)
        # 0 when the node saw every input (a loss on the way back changes nothing else)
        differs = np.abs(local[np.isin(local_rows, rows)] - estimate).max()
        print(f'  node {estimator:18s} {percent(error)}   (max {100 * error.max():.2f} %; lag '
              f'{1e3 * delay:5.2f} ms; {len(rows)} torques, {lost} lost; max |node - '
              f'LivePipeline| {differs:.1e})', flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        from prr_dynamics_ros.tools.bag_processing import process
        source, output = Path(tmp) / 'noisy', Path(tmp) / 'out'
        write_joint_states(source, stream.stamp_ns, model.joint_names, stream.q, stream.qd)
        summary = process(source, output, model,
                          position_resolution=encoder_resolution(run.joint_types))
        error = truth.rms_error(read_torques(output), tau)
        print(f'  process_bag (bag, local_polynomial) {percent(error)}   (max '
              f'{100 * error.max():.2f} %; {summary.samples} samples)', flush=True)


def report_trajectory_live() -> None:
    model = load_robot()
    t = np.arange(0, 2 * math.pi, 1e-3)
    q, qd, qdd = report_trajectory(t)
    tau = model.inverse_dynamics(q, qd, qdd).torque
    stamps = truth.T0_NS + np.round(t * 1e9).astype(np.int64)
    stream = truth.Stream(stamps, q, qd, np.arange(len(t)))
    print('\nPRR, the report trajectory, exact q and q̇ (clean live target: max error after '
          f'{WARM} s):')
    for estimator in ('kalman', 'finite_difference'):
        rows, estimate, spent = live(model, stream, estimator)
        body = t[rows] >= WARM
        worst = np.abs(estimate[body] - tau[rows][body]).max(0) / np.abs(tau).max(0)
        print(f'  live {estimator:18s} max error % of peak: {percent(worst)}')


def estimator_cost() -> None:
    """Per-sample cost of the estimators alone, 7 joints (Panda), noisy stream."""
    from prr_dynamics_ros.core.estimation.live import FloatKalman, FloatBackwardDifference
    from prr_dynamics_ros.core.estimation.settings import SNAP_NOISE

    run = truth.simulate('panda', duration=10.0)
    stream = truth.measure(run, 'noisy')
    stamps, q, qd = stream.stamp_ns.tolist(), stream.q.tolist(), stream.qd.tolist()
    print('\nestimator cost alone, 7 joints (Panda, noisy, best of 3):')
    res = encoder_resolution(run.joint_types)
    for label, make, call in (
            ('live kalman', lambda: FloatKalman(res, [0.01] * 7, [SNAP_NOISE] * 7),
             lambda e, s, a, b: e.update(s, a, b)),
            ('live finite_difference', FloatBackwardDifference,
             lambda e, s, a, b: e.update(s, b))):
        best = math.inf
        for _ in range(3):
            estimator = make()
            start = time.process_time()
            for s, a, b in zip(stamps, q, qd):
                call(estimator, s, a, b)
            best = min(best, time.process_time() - start)
        print(f'  {label:24s} {1e6 * best / len(stamps):6.2f} µs/sample')
    big = np.tile(np.arange(len(stamps)), 10)
    jitter = np.random.default_rng(0).normal(0.0, truth.STAMP_JITTER * 1e9, len(big))
    stamp = truth.T0_NS + np.arange(len(big)) * 1_000_000 + np.round(jitter).astype(np.int64)
    for method in ('local_polynomial', 'finite_difference'):
        for label, velocity in (('q and q̇', stream.qd[big]), ('q only', None)):
            best = math.inf
            for _ in range(3):
                start = time.process_time()
                estimate_derivatives(stamp, stream.q[big], velocity, method=method,
                                     max_gap=math.inf if method == 'finite_difference'
                                     else 0.5)
                best = min(best, time.process_time() - start)
            print(f'  offline {method:16s} {label:8s} {1e6 * best / len(big):6.2f} µs/sample '
                  f'({len(big)} samples in one pass)')


def tradeoff(figure_data: dict) -> None:
    """Noise against lag: the Kalman filter's snap_noise, the local polynomial's window (UR5)."""
    from prr_dynamics_ros.core.estimation.live import FloatKalman
    from prr_dynamics_ros.core.estimation.settings import SNAP_NOISE, STAMP_JITTER

    run = truth.simulate('ur5', duration=10.0)
    model = truth.package_model('ur5')
    resolution = encoder_resolution(run.joint_types)
    print('\nnoise against lag, UR5, max over joints of the RMS torque error (% of peak):')
    sweep = []
    for snap in (1e2, 1e3, SNAP_NOISE, 1e5, 1e6):
        stream = truth.measure(run, 'noisy')
        kalman = FloatKalman(resolution, [0.01] * 6, [snap] * 6, STAMP_JITTER)
        rows, qd, qdd = [], [], []
        for k, (stamp, q, v) in enumerate(zip(stream.stamp_ns.tolist(), stream.q.tolist(),
                                              stream.qd.tolist())):
            result = kalman.update(stamp, q, v)
            if result is not None and stamp - stream.stamp_ns[0] >= WARM * 1e9:
                rows.append(k)
                qd.append(result[0])
                qdd.append(result[1])
        estimate = model.inverse_dynamics(stream.q[rows], np.array(qd), np.array(qdd)).torque
        tau = run.torque[stream.rows[rows]]
        error, delay = truth.rms_error(estimate, tau).max(), truth.lag(estimate, tau, 1e-3)
        sweep.append((snap, error, delay))
        print(f'  live kalman snap_noise {snap:8.0e}: {100 * error:6.2f} %, lag '
              f'{1e3 * delay:5.2f} ms')
    windows = []
    for half in (0.02, 0.04, 0.08, 0.16, 0.32):
        errors = []
        for case in ('clean', 'noisy'):
            stream = truth.measure(run, case)
            qd, qdd = estimate_derivatives(stream.stamp_ns, stream.q, stream.qd,
                                           half_window=half, position_resolution=resolution)
            estimate = model.inverse_dynamics(stream.q, qd, qdd).torque
            errors.append(truth.rms_error(estimate, run.torque[stream.rows]).max())
        windows.append((half, *errors))
        print(f'  offline local_polynomial half_window {half:4.2f} s: clean {100 * errors[0]:6.2f}'
              f' %, noisy {100 * errors[1]:6.2f} % (zero lag)')
    figure_data['sweep'], figure_data['windows'] = sweep, windows


def draw(figure_data: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    joint = 3  # wrist 1: mostly inertia, the hard case
    window = (10.0, 11.0)
    fig, grid = plt.subplots(2, 2, figsize=(13, 7), gridspec_kw={'width_ratios': [2, 1]})
    axes = grid[:, 0]
    rows, tau = figure_data['truth']
    t = rows * 1e-3
    shown = (t >= window[0]) & (t <= window[1])
    for ax, names in zip(axes, (('live finite_difference', 'live kalman'),
                                ('offline finite_difference', 'offline local_polynomial'))):
        for name in names:
            r, est = figure_data[name]
            keep = (r * 1e-3 >= window[0]) & (r * 1e-3 <= window[1])
            ax.plot(r[keep] * 1e-3, est[keep, joint], lw=0.8, label=name,
                    alpha=0.6 if 'finite' in name else 1.0)
        ax.plot(t[shown], tau[shown, joint], 'k', lw=1.2, label='MuJoCo (applied torque)')
        ax.set_ylabel('τ wrist 1 [N·m]')
        ax.legend(loc='upper right', fontsize=8)
        ax.grid(alpha=0.3)
    spread = np.abs(tau[shown, joint]).max() * 1.6
    for ax in axes:
        ax.set_ylim(-spread, spread)
    axes[0].set_title('UR5, 17-bit positions, σ = 0.01 rad/s, 50 µs stamp jitter, 0.5 % dropped')
    axes[1].set_xlabel('time [s]')
    axes[0].sharex(axes[1])
    snap, error, delay = np.array(figure_data['sweep']).T
    ax = grid[0, 1]
    ax.plot(1e3 * delay, 100 * error, 'o-')
    for x, y, label in zip(1e3 * delay, 100 * error, snap):
        ax.annotate(f'{label:.0e}', (x, y), textcoords='offset points', xytext=(4, 4),
                    fontsize=8)
    ax.set_xlabel('lag of τ [ms]')
    ax.set_ylabel('RMS τ error, worst joint [% of peak]')
    ax.set_title('live kalman: snap_noise (default 1e+04)', fontsize=10)
    ax.grid(alpha=0.3)
    half, clean, noisy = np.array(figure_data['windows']).T
    ax = grid[1, 1]
    ax.loglog(half, 100 * clean, 'o-', label='clean (bias)')
    ax.loglog(half, 100 * noisy, 's-', label='noisy (bias + noise)')
    ax.set_xticks(half, [f'{h:g}' for h in half])
    ax.minorticks_off()
    ax.set_xlabel('half_window [s] (default 0.08)')
    ax.set_ylabel('RMS τ error, worst joint [% of peak]')
    ax.set_title('offline local_polynomial: zero lag', fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which='both')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f'\nfigure: {path}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--seconds', type=float, default=20.0, help='motion per robot [s]')
    parser.add_argument('--robots', nargs='+', default=list(truth.ROBOTS))
    parser.add_argument('--figure', type=Path, help='draw the noise/lag figure (PNG)')
    parser.add_argument('--dds', nargs='*', metavar='ROBOT',
                        help='replay the noisy case of these robots (default: prr ur5) to the '
                             'node over DDS, then stop')
    parser.add_argument('--dds-seconds', type=float, default=20.0,
                        help='motion per robot replayed over DDS [s]')
    args = parser.parse_args()
    print(f'bench_accuracy: load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores')
    if args.dds is not None:
        os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(101, 200)))
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        for robot in args.dds or ('prr', 'ur5'):
            dds_cases(robot, args.dds_seconds)
        return
    figure_data: dict = {}
    for robot in args.robots:
        robot_cases(robot, args.seconds, figure_data)
    report_trajectory_live()
    estimator_cost()
    if args.figure and 'truth' in figure_data:
        tradeoff(figure_data)
        draw(figure_data, args.figure)


if __name__ == '__main__':
    main()
