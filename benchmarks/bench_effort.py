"""
Measured effort against MuJoCo: τ_ext, collision detection, the tip wrench, friction.

MuJoCo simulates the UR5 (example-robot-data) tracking a multi-sine by
computed torque + PD (:mod:`mujoco_truth`), and pushes its tip link
(``xfrc_applied`` on ``wrist_3_link``, at its centre of mass) with a constant
force for 1 s, the controller unaware of it.  The truth τ_ext is Jᵀ·F at the
point of application (``mj_applyFT``).  The JointState stream carries the
sensor noise of the real-data issue (:func:`mujoco_truth.measure`, case
``noisy``: 17-bit positions, σ 0.01 rad/s velocities, 50 µs stamp jitter,
0.5 % messages lost) and ``effort`` = the motor torques with 1 % noise.

* offline: the smoothing estimator (local polynomial) + the model, then
  :class:`ExternalTorqueStream` (``direct``, ``observer``);
* live: :class:`LivePipeline` in-process, sample by sample as the node runs it
  (Kalman estimator), with each method.

Per method: the RMS error of τ_ext over the whole run as a fraction of the
push's peak joint torque (per joint), the tip force error during the push,
and the collision flag of :class:`CollisionDetector` (the node's and
process_bag's, default settings) with per-joint thresholds at 3× the RMS of
τ_ext in a second run without a push (the same trajectory, another noise
realisation), over the samples after the detector's settle time.  Per joint
and for the flag: its false flags (onsets outside the push, in the pushed and
in the noise-only run), the detection delay (onset − push start; negative:
before the push, which the zero-phase offline q̈ anticipates), and when the
flag clears after the push.  For contrast, the samples the bare per-sample
test |τ_ext| > threshold (:func:`collisions`) flags outside the push.  A
third run (:func:`mujoco_truth.simulate`) adds known viscous and Coulomb
friction −(b·q̇ + c·sign(q̇)) to the arm at every 125 µs RK4 step from
MuJoCo's own q̇ (the controller unaware, and its torque updated at every
step, as a torque loop faster than the 1 kHz sampling; the effort is the
motor torque), from which ``identify_friction`` must recover them; it
prints the errors in standard errors too, to check that the reported
uncertainty holds.  Two more runs hold the torque over each 1 ms period
(a controller's command reported at its rate), identified with and
without ``--held-effort``.

Run by hand: ``make bench-effort`` or ``python benchmarks/bench_effort.py``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / 'test')]

from bag_tools import joint_state, serialize, write_bag  # noqa: E402
import mujoco_truth as truth  # noqa: E402
from prr_dynamics_ros.core.live import LivePipeline, LiveSample  # noqa: E402
from prr_dynamics_ros.core.estimation.settings import encoder_resolution  # noqa
from prr_dynamics_ros.core.estimation.offline import estimate_derivatives  # noqa
from prr_dynamics_ros.core.effort.collision import (  # noqa: E402
    COLLISION_DURATION, COLLISION_SETTLE, CollisionDetector, collisions,
    OFFLINE_COLLISION_DURATION)
from prr_dynamics_ros.core.effort.external import (  # noqa: E402
    ExternalTorqueStage, ExternalTorqueStream)
from prr_dynamics_ros.core.dynamics.kinematics import joint_frames  # noqa: E402
from prr_dynamics_ros.params.robot import load_robot  # noqa: E402
from prr_dynamics_ros.tools import identify_friction  # noqa: E402

ROBOT = 'ur5'
TIP = 'wrist_3_link'
FORCE = np.array([30.0, -20.0, 40.0])     # N, world frame
DAMPING = np.array([2.0, 3.0, 1.5, 0.4, 0.3, 0.2])
COULOMB = np.array([1.2, 2.5, 1.0, 0.5, 0.4, 0.3])
METHODS = ('direct', 'observer')


def simulate(duration: float, push: tuple[float, float] | None, rate: float = 1000.0,
             substeps: int = 8):
    """Return time, q, q̇, motor torque and the true τ_ext (N, n) of one MuJoCo run."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(truth.mujoco_xml(ROBOT))
    _, gravity, _ = truth.ROBOTS[ROBOT]
    model.opt.gravity[:] = gravity
    model.opt.timestep = 1.0 / rate / substeps
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    model.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
                               | mujoco.mjtDisableBit.mjDSBL_CONTACT)
    for array in (model.dof_damping, model.dof_frictionloss, model.dof_armature,
                  model.jnt_stiffness):
        array[:] = 0.0
    names = truth.package_model(ROBOT).joint_names
    qpos = np.array([model.joint(name).qposadr[0] for name in names])
    dofs = np.array([model.joint(name).dofadr[0] for name in names])
    body = model.body(TIP).id
    count = int(round(duration * rate))
    t = np.arange(count) / rate
    q_ref, qd_ref, qdd_ref = truth.reference(t, len(names), 0)
    data = mujoco.MjData(model)
    data.qpos[qpos], data.qvel[dofs] = q_ref[0], qd_ref[0]
    kp, kd = (2 * np.pi * 5.0) ** 2, 2 * (2 * np.pi * 5.0)
    out = {key: np.zeros((count, len(names))) for key in ('q', 'qd', 'tau', 'ext')}
    for k in range(count):
        q, qd = data.qpos[qpos].copy(), data.qvel[dofs].copy()
        data.xfrc_applied[:] = 0.0
        data.qacc[dofs] = qdd_ref[k] + kd * (qd_ref[k] - qd) + kp * (q_ref[k] - q)
        mujoco.mj_inverse(model, data)
        tau = data.qfrc_inverse[dofs].copy()
        data.qfrc_applied[dofs] = tau
        if push is not None and push[0] <= t[k] < push[1]:
            data.xfrc_applied[body, :3] = FORCE
            mujoco.mj_forward(model, data)
            ext = np.zeros(model.nv)
            mujoco.mj_applyFT(model, data, FORCE, np.zeros(3), data.xipos[body], body, ext)
            out['ext'][k] = ext[dofs]
        out['q'][k], out['qd'][k], out['tau'][k] = q, qd, tau
        for _ in range(substeps):
            mujoco.mj_step(model, data)
    return t, out['q'], out['qd'], out['tau'], out['ext']


def stream(t, q, qd, tau, seed: int = 1):
    """The JointState stream: noisy q, q̇, stamps, lost messages; efforts with 1 % noise."""
    run = truth.Run(ROBOT, truth.package_model(ROBOT).joint_names, ['revolute'] * 6, t, q, qd,
                    np.zeros_like(q), tau)
    sensors = truth.measure(run, 'noisy', seed)
    rng = np.random.default_rng(seed + 100)
    effort = tau[sensors.rows] * (1 + 0.01 * rng.standard_normal((len(sensors.rows), 6)))
    return sensors, effort


def offline(model, sensors, effort, method):
    """τ_ext (N, n) and the tip force in the base frame (N, 3) of the offline path."""
    resolution = encoder_resolution([j.type for j in model.chain.joints])
    qd, qdd = estimate_derivatives(sensors.stamp_ns, sensors.q, sensors.qd,
                                   position_resolution=resolution)
    dynamics = model.inverse_dynamics(sensors.q, qd, qdd)
    _, tau, wrench = ExternalTorqueStream(model, 'total', method).push(
        sensors.stamp_ns, sensors.q, qd, dynamics, effort)
    rotation = joint_frames(model.chain, sensors.q)[0][:, -1]
    return tau, np.einsum('kij,kj->ki', rotation, wrench[:, :3])


def online(model, sensors, effort, method, thresholds=()):
    """τ_ext, collision flags, tip force (base frame) and µs per sample of the live path."""
    stage = ExternalTorqueStage(model, 'total', method, thresholds=thresholds)
    pipeline = LivePipeline(model, estimator='kalman', external=stage)
    count = len(sensors.stamp_ns)
    tau = np.full((count, model.dof), np.nan)
    force = np.full((count, 3), np.nan)
    flags = np.zeros(count, bool)
    names = model.joint_names
    began = time.process_time()
    for k in range(count):
        result = pipeline.process(int(sensors.stamp_ns[k]), names, sensors.q[k].tolist(),
                                  sensors.qd[k].tolist(), effort[k].tolist())
        if result.__class__ is LiveSample:
            tau[k] = result.external
            flags[k] = stage.colliding
            w = np.array(stage.wrench)
            force[k] = joint_frames(model.chain, np.array(result.q))[0][0, -1] @ w[:3]
    cost = (time.process_time() - began) / count * 1e6
    return tau, flags, force, cost


def friction(model, duration: float) -> None:
    """Run identify_friction on MuJoCo runs with known friction; print the errors."""
    urdf = truth.ROBOTS[ROBOT][0]
    cases = (('torque updated every step (a fast torque loop)', True, False),
             ('torque held over each 1 ms period, --held-effort', False, True),
             ('torque held over each 1 ms period, effort taken as instantaneous', False, False))
    for number, (label, continuous, held) in enumerate(cases):
        run = truth.simulate(ROBOT, duration, continuous=continuous, damping=DAMPING,
                             coulomb=COULOMB)
        sensors, effort = stream(run.time, run.q, run.qd, run.torque, seed=7)
        with tempfile.TemporaryDirectory() as directory:
            messages = [(int(s), serialize(joint_state(int(s), model.joint_names, a, b, e)))
                        for s, a, b, e in zip(sensors.stamp_ns, sensors.q, sensors.qd, effort)]
            bag = write_bag(Path(directory) / 'rubbing', 'mcap', {
                '/joint_states': ('sensor_msgs/msg/JointState', messages)})
            fits = identify_friction.identify(bag, '/joint_states', model, held=held)
            output = Path(directory) / 'friction.yaml'
            output.write_text(identify_friction.params_file({'urdf_file': str(urdf)}, fits))
            fitted = load_robot(output).chain.joints   # the params file the node accepts
        print(f'\nidentify_friction on a {duration:g} s run with friction, {label}:')
        if number == 0:
            print(identify_friction.table(model.joint_names, ['N·m'] * model.dof, fits, False))
        viscous = np.array([j.damping for j in fitted])
        coulomb = np.array([j.friction for j in fitted])
        for name, got, want, sigma in (
                ('viscous', viscous, DAMPING, [f.viscous_error for f in fits]),
                ('Coulomb', coulomb, COULOMB, [f.coulomb_error for f in fits])):
            within = np.abs(got - want) <= np.maximum(0.05 * want, 0.02)
            print(f'  {name:<8} true {want.tolist()}  fitted {got.round(3).tolist()}  error '
                  f'{(100 * (got / want - 1)).round(1).tolist()} %  error / standard error '
                  f'{((got - want) / np.array(sigma)).round(1).tolist()}  within target: '
                  f'{within.all()}')


def onsets(flags: np.ndarray) -> np.ndarray:
    """Indices where ``flags`` (N,) bool rises (the first sample too, if set)."""
    return np.flatnonzero(flags & ~np.concatenate([[False], flags[:-1]]))


def collision_figures(ts, stamps, estimate, flags, thresholds, push, quiet, duration,
                      offline):
    """
    The flag's and each joint's false flags, delay and clearing, as a dict of rows.

    ``ts`` [s] and ``stamps`` [ns] of the pushed run's samples, ``estimate``
    its τ_ext, ``flags`` its collision flag; ``quiet`` = (stamps, τ_ext) of
    the noise-only run; ``duration`` the detector's persistence [s];
    ``offline``: the path that knows the recording's end.  An
    onset in [push start − 0.1 s, push end) is the detection (the first
    one), any other a false flag.
    """
    def summary(flags, quiet_flags):
        rises = onsets(flags)
        near = (ts[rises] >= push[0] - 0.1) & (ts[rises] < push[1])
        delay = (ts[rises[near][0]] - push[0]) * 1e3 if near.any() else float('nan')
        after = np.flatnonzero(~flags & (ts >= push[1]))
        clear = (ts[after[0]] - push[1]) * 1e3 if len(after) else float('nan')
        return {'false': int(np.count_nonzero(~near)), 'quiet_false': len(onsets(quiet_flags)),
                'delay': delay, 'clear': clear}

    ok = np.isfinite(estimate).all(1)
    quiet_ok = np.isfinite(quiet[1]).all(1)
    # offline, the recording's end is known: its last samples are not armed (as process_bag)
    end, quiet_end = (stamps[-1], quiet[0][-1]) if offline else (None, None)
    rows = {}
    for j in range(estimate.shape[1]):
        alone = np.where(np.arange(len(thresholds)) == j, thresholds, 0.0)
        mine = np.zeros(len(ts), bool)
        mine[ok] = CollisionDetector(alone, len(alone), duration=duration).push(
            stamps[ok], estimate[ok], end)
        theirs = CollisionDetector(alone, len(alone), duration=duration).push(
            quiet[0][quiet_ok], quiet[1][quiet_ok], quiet_end)
        rows[j] = summary(mine, theirs)
    theirs = CollisionDetector(thresholds, len(thresholds), duration=duration).push(
        quiet[0][quiet_ok], quiet[1][quiet_ok], quiet_end)
    rows['flag'] = summary(flags, theirs)
    outside = (ts > COLLISION_SETTLE) & ((ts < push[0]) | (ts > push[1] + 0.1))
    bare = collisions(np.nan_to_num(estimate), thresholds) & outside
    rows['flag']['bare'] = int(np.count_nonzero(bare))
    return rows


def main() -> int:
    """Run the benchmark and print its tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--duration', type=float, default=6.0, help='s per run (default 6)')
    args = parser.parse_args()
    push = (args.duration / 2 - 0.5, args.duration / 2 + 0.5)
    model = truth.package_model(ROBOT)
    began = time.perf_counter()
    t, q, qd, tau, ext = simulate(args.duration, push)
    quiet_run = simulate(args.duration, None)
    print(f'simulated 2 runs of {args.duration:g} s in {time.perf_counter() - began:.1f} s; '
          f'push {FORCE.tolist()} N on {TIP} during {push[0]:g}-{push[1]:g} s')
    sensors, effort = stream(t, q, qd, tau)
    quiet_sensors, quiet_effort = stream(*quiet_run[:4], seed=2)
    truth_ext = ext[sensors.rows]
    ts = t[sensors.rows]
    quiet_ts = quiet_run[0][quiet_sensors.rows]
    peak = np.abs(truth_ext).max()
    during = (ts > push[0] + 0.05) & (ts < push[1] - 0.05)
    print(f'peak |τ_ext| of the push: {peak:.2f} N·m (per joint '
          f'{np.abs(truth_ext).max(0).round(2).tolist()})')
    detector = CollisionDetector([], model.dof)
    print(f'collision detector: low-pass {detector.filter * 1e3:g} ms, raised after '
          f'{detector.duration * 1e3:g} ms (live; offline {OFFLINE_COLLISION_DURATION * 1e3:g}'
          ' ms) over a threshold, cleared after '
          f'{detector.hold * 1e3:g} ms under all, armed {COLLISION_SETTLE:g} s after the start; '
          'thresholds 3x the noise-only run\'s τ_ext RMS per joint')
    summary = []
    for path in ('offline', 'live'):
        for method in METHODS:
            if path == 'offline':
                duration = OFFLINE_COLLISION_DURATION
                estimate, force = offline(model, sensors, effort, method)
                noise, _ = offline(model, quiet_sensors, quiet_effort, method)
                thresholds = 3 * np.sqrt(np.mean(noise[quiet_ts > COLLISION_SETTLE] ** 2, 0))
                flags = CollisionDetector(thresholds, model.dof, duration=duration).push(
                    sensors.stamp_ns, estimate, end_ns=sensors.stamp_ns[-1])
                cost = float('nan')
            else:
                duration = COLLISION_DURATION
                noise = online(model, quiet_sensors, quiet_effort, method)[0]
                settled = np.isfinite(noise).all(1) & (quiet_ts > COLLISION_SETTLE)
                thresholds = 3 * np.sqrt(np.mean(noise[settled] ** 2, 0))
                estimate, flags, force, cost = online(model, sensors, effort, method,
                                                      thresholds.tolist())
            ok = np.isfinite(estimate).all(1)
            error = np.sqrt(np.mean((estimate[ok] - truth_ext[ok]) ** 2, 0)) / peak
            miss = np.linalg.norm(force[during] - FORCE, axis=1) / np.linalg.norm(FORCE)
            rows = collision_figures(ts, sensors.stamp_ns, estimate, flags, thresholds, push,
                                     (quiet_sensors.stamp_ns, noise), duration,
                                     path == 'offline')
            print(f'\n{path} {method}: per joint, then the flag (any joint)')
            print(f'  {"joint":<22}{"threshold":>10}{"RMS err/peak":>14}{"false":>7}'
                  f'{"false (no push)":>17}{"delay ms":>10}{"clear ms":>10}')
            for j, name in enumerate(model.joint_names):
                r = rows[j]
                print(f'  {name:<22}{thresholds[j]:>10.3g}{error[j]:>14.3f}{r["false"]:>7d}'
                      f'{r["quiet_false"]:>17d}{r["delay"]:>10.1f}{r["clear"]:>10.1f}')
            r = rows['flag']
            print(f'  {"flag":<22}{"":>10}{error.max():>14.3f}{r["false"]:>7d}'
                  f'{r["quiet_false"]:>17d}{r["delay"]:>10.1f}{r["clear"]:>10.1f}'
                  f'   (bare per-sample test: {r["bare"]} samples flagged outside the push)')
            summary.append((path, method, error.max(), r, np.nanmean(miss), cost))
    print(f'\n{"path":<8}{"method":<10}{"max RMS err/peak":>17}{"delay ms":>10}{"false":>7}'
          f'{"false (no push)":>17}{"clear ms":>10}{"force err":>11}{"µs/sample":>11}')
    for path, method, worst, r, miss, cost in summary:
        print(f'{path:<8}{method:<10}{worst:>17.3f}{r["delay"]:>10.1f}{r["false"]:>7d}'
              f'{r["quiet_false"]:>17d}{r["clear"]:>10.1f}{miss:>10.1%}{cost:>11.0f}')
    print('targets: offline ≤ 0.10, live ≤ 0.20 of the peak; |delay| ≤ 30 ms; no false flag '
          '(an onset outside the push); force within 10 % (offline)')
    friction(model, args.duration)
    return 0


if __name__ == '__main__':
    sys.exit(main())
