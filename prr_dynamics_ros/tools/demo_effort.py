"""
The last step of ``make demo``: a pushed PRR with measured efforts, processed offline.

The PRR follows the report trajectory; during 1 s a force acts on its tip
link, the controller unaware, so the motors deliver
τ_measured = τ_model − Jᵀ·[F; 0].  The JointState stream carries the sensor
noise of the real-data case (17-bit positions per revolution, 1 µm for the
prismatic joint, σ 0.01 velocity noise, 50 µs stamp jitter) and the
efforts 1 % noise.  ``process_bag`` writes the outputs with
``external_torque``, ``external_wrench`` and ``collision``; τ_ext is taken
as the effort tools compute it (zero-phase local polynomial q̈, then the
``direct`` residual, :class:`~..core.effort.external.ExternalTorqueStream`); the
push is found by the collision detector of the node and process_bag
(:class:`~..core.effort.collision.CollisionDetector`, thresholds 3× the τ_ext RMS
before the push); the step prints when it was detected and its estimated
force, and draws the model-vs-measured figure of ``compare_effort``.  No simulator is needed:
for the PRR the model is the truth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .compare_effort import collision_events, plot
from .effort_data import load_effort
from .bag_processing import process
from ..core.estimation.settings import encoder_resolution
from ..core.effort.collision import CollisionDetector, OFFLINE_COLLISION_DURATION
from ..core.effort.external import ExternalTorqueStream
from ..core.dynamics.kinematics import wrench_torque
from ..core.model import RobotModel
from ..params.robot import load_robot
from ..core.robot.prr import report_trajectory
from ..io import codecs
from ..io.bag_writer import BagWriter
from ..schema import JOINT_STATE_TYPE, JOINT_STATES_BAG

PUSH = (2.0, 3.0)                        # s
FORCE = np.array([300.0, -400.0, 0.0])     # N, at the tip link origin, in its frame (the
#                                          arm's plane is its x-y plane)
DURATION, RATE = 2.0 * np.pi, 1000.0
T0_NS = 1_700_000_000_000_000_000
#: Collision thresholds: this many times the RMS of τ_ext before the push (bench_effort's rule).
THRESHOLD_RMS = 3.0


def write_pushed_bag(path: Path, seed: int = 1) -> np.ndarray:
    """Write the pushed PRR's JointState stream with efforts to bag ``path``; return t [s]."""
    model = load_robot()
    t = np.arange(int(DURATION * RATE)) / RATE
    q, qd, qdd = report_trajectory(t)
    tau = model.inverse_dynamics(q, qd, qdd).torque
    pushed = (t >= PUSH[0]) & (t < PUSH[1])
    tau[pushed] -= wrench_torque(model.chain, q[pushed], FORCE, np.zeros(3))
    write_sensor_bag(path, model, t, q, qd, tau, seed)
    return t


def write_sensor_bag(path: Path, model: RobotModel, t: np.ndarray, q: np.ndarray,
                     qd: np.ndarray, effort: np.ndarray, seed: int = 1) -> None:
    """
    Write the JointState stream a real arm's sensors give of (q, q̇, effort) at ``t`` [s].

    To bag ``path`` (mcap): 17-bit positions per revolution and 1 µm for
    prismatic joints, σ 0.01 velocity noise, 50 µs stamp jitter, 1 % effort
    noise, seeded.
    """
    rng = np.random.default_rng(seed)
    resolution = np.array(encoder_resolution([j.type for j in model.chain.joints]))
    stamps = T0_NS + np.round((t + 50e-6 * rng.standard_normal(len(t))) * 1e9).astype(np.int64)
    n = model.dof
    layout = codecs.joint_state_layout('base', model.joint_names, n, n, n)
    block = layout.encode(len(t), {
        'header.stamp.sec': stamps // 10**9, 'header.stamp.nanosec': stamps % 10**9,
        'position': np.round(q / resolution) * resolution,
        'velocity': qd + 0.01 * rng.standard_normal(qd.shape),
        'effort': effort * (1 + 0.01 * rng.standard_normal(effort.shape))})
    with BagWriter(path, 'mcap') as bag:
        connection = bag.add_topic(JOINT_STATES_BAG, JOINT_STATE_TYPE)
        bag.write_rows([connection], T0_NS + np.round(t * 1e9).astype(np.int64), [block])


def run_effort_demo(output_dir: Path) -> str:
    """Simulate, process and report the pushed PRR into ``output_dir``; return the report."""
    model = load_robot()
    source, output = output_dir / 'pushed', output_dir / 'pushed_processed'
    write_pushed_bag(source)
    data = load_effort(source, JOINT_STATES_BAG, model)
    stamps = np.round(data.time * 1e9).astype(np.int64)
    _, tau_ext, _ = ExternalTorqueStream(model, 'total', 'direct').push(
        stamps, data.q, data.qd, data.dynamics, data.measured)
    t, q = data.time, data.q
    quiet = (t > 0.2) & (t < PUSH[0] - 0.1)
    thresholds = THRESHOLD_RMS * np.sqrt(np.mean(tau_ext[quiet] ** 2, axis=0))
    # the bag gets NS/collision from the same detector and settings
    process(source, output, model, collision_thresholds=thresholds.tolist())
    detector = CollisionDetector(thresholds, model.dof, duration=OFFLINE_COLLISION_DURATION)
    events = collision_events(t, tau_ext, detector, model.joint_names)
    lines = [f'bag with efforts: {source} (push of {FORCE.tolist()} N on the tip link, in its '
             f'frame, {PUSH[0]:g}-{PUSH[1]:g} s); processed: {output}']
    if not events:
        return '\n'.join(lines + ['no push detected'])
    start, end = events[0]['start_s'], events[0]['end_s'] or t[-1]
    during = (t > start + 0.05) & (t < end - 0.05)
    # a pure force at the tip, in the arm's plane: τ_ext = J_vᵀ f with J_v the x, y rows of
    # the tip-frame Jacobian (2 × 3), by least squares
    planar = np.swapaxes(model.jacobian(q[during], frame='local')[:, :2, :], 1, 2)
    force = (np.linalg.pinv(planar) @ tau_ext[during][..., None])[..., 0]
    estimate = np.append(np.median(force, axis=0), 0.0)
    lines += [f'push detected at t = {start:.3f} s until {end:.3f} s by the collision '
              f'detector (thresholds {THRESHOLD_RMS:g}× the τ_ext RMS before the push, '
              f'{np.round(thresholds, 2).tolist()}; collisions flagged: {len(events)})',
              f'estimated force {np.round(estimate, 1).tolist()} N (applied {FORCE.tolist()} N;'
              f' error {np.linalg.norm(estimate - FORCE) / np.linalg.norm(FORCE):.1%})']
    figure = output_dir / 'effort.png'
    plot(data, model, figure)
    lines.append(f'model vs measured torque per joint: {figure}')
    return '\n'.join(lines)
