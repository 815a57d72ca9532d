"""
identify_dynamics against MuJoCo: arms with CAD-like URDF errors, friction and real sensors.

Per robot (the Panda with its hand, the UR5, example-robot-data), MuJoCo
simulates the true URDF (:mod:`mujoco_truth`, RK4 at 8 kHz, 1 kHz samples)
tracking a sum of sines about the middle of the joint limits, with viscous
and Coulomb friction (Coulomb dominating the distal joints) applied at every
step; the torque loop compensates the friction from the simulator's own q̇
(``compensate``: no stick-slip, which no friction model here predicts).  The
tool gets a URDF with CAD-like errors (:func:`identification_data.cad_urdf`:
every body's mass ±30 %, centre of mass ±2 cm per axis, principal moments
±30 %; the Panda's hand counted twice) and a JointState stream with 17-bit
encoders, σ 0.01 rad/s velocity noise, 50 µs stamp jitter, lost messages,
efforts = the motor torques with 1 % noise plus torque-sensor offsets up to
3 N·m; the training recording (30 s) also has runs of lost messages
(intervals 0.7 to ~9 ms) and 3 % held samples.  Validation: another
trajectory (10 s, other phases and offsets).

Printed per robot: the validation NRMSE (RMS error over the measured
torque's standard deviation) of the nominal URDF and of the identified
model per joint, against the targets (identified ≤ 5 % on every joint;
the nominal at 20-100 %); each body's consistency; the identified
friction against the truth; identify_dynamics' wall time on the 30 s
recording, beside the time of reading it (the bag, the estimator and the
nominal dynamics, as compare_effort does: the baseline of the same run);
the live collision detector (the node's LivePipeline, Kalman estimator,
thresholds 3 N·m proximal, 1.5 and 1 N·m distal) fed the validation
trajectory as a driver sends it (runs of lost messages and 3 % held
samples, as the training recording): the fraction of its time flagged with
each model.

Run by hand: ``make bench-identification`` or ``python benchmarks/bench_identification.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / 'test'), str(ROOT / 'benchmarks')]

from common import machine  # noqa: E402
import identification_data as idata  # noqa: E402
import mujoco_truth as truth  # noqa: E402
from prr_dynamics_ros.core.effort.external import ExternalTorqueStage  # noqa: E402
from prr_dynamics_ros.core.live import LivePipeline, LiveSample  # noqa: E402
from prr_dynamics_ros.params.robot import load_robot, load_urdf  # noqa: E402
from prr_dynamics_ros.tools import identify_dynamics  # noqa: E402
from prr_dynamics_ros.tools.effort_data import load_effort  # noqa: E402

#: Robot -> viscous [N·m·s/rad], Coulomb [N·m], live collision thresholds [N·m].
ROBOTS = {
    'panda': (np.array([0.3, 0.3, 0.25, 0.25, 0.1, 0.1, 0.05]),
              np.array([0.8, 0.8, 0.6, 0.6, 0.5, 0.4, 0.3]),
              [3.0, 3.0, 3.0, 3.0, 1.5, 1.5, 1.0]),
    'ur5': (np.array([2.0, 3.0, 1.5, 0.4, 0.3, 0.2]),
            np.array([1.2, 2.5, 1.0, 0.5, 0.4, 0.3]),
            [3.0, 3.0, 3.0, 1.5, 1.5, 1.0]),
}
TARGET = 0.05


def live_flagged(model, stream, thresholds) -> float:
    """Return the fraction of the stream's samples the live collision detector flags."""
    stage = ExternalTorqueStage(model, 'total', 'direct', thresholds=thresholds)
    pipeline = LivePipeline(model, estimator='kalman', external=stage)
    stamps, q, qd, effort = stream
    flagged = total = 0
    names = model.joint_names
    for k in range(len(stamps)):
        result = pipeline.process(int(stamps[k]), names, q[k].tolist(), qd[k].tolist(),
                                  effort[k].tolist())
        if result.__class__ is LiveSample:
            total += 1
            flagged += stage.colliding
    return flagged / max(total, 1)


def bench(robot: str, train_seconds: float, valid_seconds: float, directory: Path) -> bool:
    """Run one robot's case; print its figures; return whether it met the targets."""
    damping, coulomb, thresholds = ROBOTS[robot]
    names = truth.package_model(robot).joint_names
    n = len(names)
    offsets = np.random.default_rng(5).uniform(-3.0, 3.0, n)
    center = idata.center(robot)
    began = time.perf_counter()
    streams = {}
    for label, seconds, seed in (('train', train_seconds, 0), ('valid', valid_seconds, 1)):
        run = truth.simulate(robot, seconds, continuous=True, damping=damping, coulomb=coulomb,
                             seed=seed, center=center, speed=0.5, compensate=True)
        training = label == 'train'
        streams[label] = idata.recording(run, offsets, seed + 7, irregular=training,
                                         held=0.03 if training else 0.0)
        if not training:   # the live check sees what a real driver sends
            streams['live'] = idata.recording(run, offsets, seed + 7, irregular=True,
                                              held=0.03)
        idata.write_recording(directory / label, names, *streams[label])
    nominal = directory / 'nominal.urdf'
    nominal.write_text(idata.cad_urdf(robot, 3, hand_twice=True))
    fixed = list(truth.ROBOTS[robot][2])
    print(f'\n{robot}: simulated {train_seconds:g} s + {valid_seconds:g} s in '
          f'{time.perf_counter() - began:.0f} s; training stream {len(streams["train"][0])} '
          f'samples, intervals {np.diff(streams["train"][0]).min() * 1e-6:.2f}-'
          f'{np.diff(streams["train"][0]).max() * 1e-6:.1f} ms')
    model = load_urdf(nominal, fixed_joints=fixed)
    began = time.perf_counter()
    load_effort(directory / 'train', '/joint_states', model, drop_repeated=True)
    reading = time.perf_counter() - began
    output = directory / 'identified.yaml'
    arguments = [str(directory / 'train'), '--urdf', str(nominal), '--output', str(output),
                 '--validate', str(directory / 'valid'), '--json', str(directory / 'r.json')]
    arguments += ['--fixed-joints', *fixed] if fixed else []
    began = time.perf_counter()
    code = identify_dynamics.main(arguments)
    seconds = time.perf_counter() - began
    if code != 0:
        print(f'{robot}: identify_dynamics exited {code}')
        return False
    result = json.loads((directory / 'r.json').read_text())
    before = np.array(result['errors']['validation']['nominal']['nrmse'])
    after = np.array(result['errors']['validation']['identified']['nrmse'])
    identified = load_robot(output)
    print(f'\n{robot} summary: validation NRMSE per joint, nominal URDF → identified')
    print(f'  {"joint":<22}{"nominal":>9}{"identified":>12}{"viscous true/fit":>20}'
          f'{"Coulomb true/fit":>20}{"offset true/fit":>20}{"body consistent":>17}')
    for j, name in enumerate(names):
        joint = identified.chain.joints[j]
        print(f'  {name:<22}{100 * before[j]:>8.1f}%{100 * after[j]:>11.1f}%'
              f'{damping[j]:>11.3g} /{joint.damping:<7.3g}{coulomb[j]:>11.3g} /'
              f'{joint.friction:<7.3g}{offsets[j]:>11.3g} /{joint.offset:<7.3g}'
              f'{"yes" if result["bodies"][j]["consistent"] else "NO":>17}')
    consistent = all(body['consistent'] for body in result['bodies'])
    met = bool(np.all(after <= TARGET)) and consistent
    flags = {label: live_flagged(robot_model, streams['live'], thresholds)
             for label, robot_model in (('nominal', model), ('identified', identified))}
    print(f'  targets: identified ≤ {100 * TARGET:g} % on every joint: '
          f'{bool(np.all(after <= TARGET))} (worst {100 * after.max():.1f} %); nominal '
          f'{100 * before.min():.0f}-{100 * before.max():.0f} %; every body consistent: '
          f'{consistent}')
    print(f'  live collision detector (thresholds {thresholds} N·m) on the validation '
          f'recording (runs of lost messages, 3 % held samples): flagged '
          f'{100 * flags["nominal"]:.1f} % of the time with the nominal URDF, '
          f'{100 * flags["identified"]:.1f} % with the identified params file')
    print(f'  identify_dynamics on {train_seconds:g} s at 1 kHz: {seconds:.1f} s wall '
          f'(reading the bag, estimating q̇ and the nominal dynamics alone: {reading:.1f} s, '
          f'ratio {seconds / reading:.1f}); {result["equations_per_joint"]} window '
          f'equations per joint, condition number {result["condition_number"]:.3g}, '
          f'{sum(b["source"] == "data" for b in result["base_parameters"])} of '
          f'{len(result["base_parameters"])} base parameters identified')
    return met and flags['identified'] == 0.0


def main() -> int:
    """Run the benchmark and print its tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--robots', nargs='+', default=list(ROBOTS), choices=list(ROBOTS))
    parser.add_argument('--train', type=float, default=30.0, help='training s (default 30)')
    parser.add_argument('--validate', type=float, default=10.0,
                        help='validation s (default 10)')
    args = parser.parse_args()
    print(machine())
    results = {}
    for robot in args.robots:
        with tempfile.TemporaryDirectory() as directory:
            results[robot] = bench(robot, args.train, args.validate, Path(directory))
    print(f'\nall targets met: {results}; {machine()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
