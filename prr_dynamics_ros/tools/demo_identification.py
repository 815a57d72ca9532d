"""
The last step of ``make demo``: identify the PRR's dynamics from its own recordings.

The robot's truth is the PRR of ``urdf/prr.urdf`` with friction (viscous,
Coulomb and a torque-sensor offset per joint); the URDF handed to the tool
has CAD-like errors instead (every body's mass off by up to 30 %, its centre
of mass by up to 2 cm, its principal moments by up to 30 %).  The steps are
a user's, with the package's tools:

1. ``excitation_trajectory`` plans a periodic trajectory of 10 s within the
   URDF's limits (``excitation.csv``; one start of 30 iterations, the same on
   any machine), which the robot plays twice;
2. the robot plays it: its JointState stream with measured efforts, the
   sensors of the real-data case (17-bit positions per revolution, 1 µm for
   the prismatic joint, σ 0.01 velocity noise, 50 µs stamp jitter, 1 % effort
   noise), is recorded (``train/``), and so is the report trajectory, for
   validation (``valid/``); no simulator is needed: for the PRR the model
   with its friction is the truth;
3. ``identify_dynamics train --urdf cad.urdf --validate valid`` writes
   ``identified.yaml`` and ``identified.urdf`` and prints its report; this
   step prints the validation error of the CAD URDF and of the identified
   model per joint.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import excitation_trajectory, identify_dynamics
from .demo_effort import write_sensor_bag
from ..core.robot.chain import Link
from ..core.robot.inertial import chain_parameters, link_of, link_parameters
from ..core.robot.prr import report_trajectory
from ..core.robot.urdf import urdf_chain
from ..core.robot.urdf_writer import with_inertials
from ..params.files import package_file
from ..params.robot import load_robot

#: The PRR's gravity in the URDF's base_link frame [m/s²] (config/prr_urdf.yaml).
GRAVITY = (-9.81, 0.0, 0.0)
#: The truth's friction per joint: viscous [N·s/m, N·m·s/rad], Coulomb and offset [N, N·m].
VISCOUS, COULOMB, OFFSET = (40.0, 25.0, 8.0), (30.0, 15.0, 5.0), (12.0, -6.0, 3.0)
TRAIN_SECONDS, RATE = 20.0, 1000.0


def perturbed(parameters: np.ndarray, rng: np.random.Generator, mass: float = 0.3,
              com: float = 0.02, inertia: float = 0.3) -> np.ndarray:
    """
    Return one body's π (10,) with CAD-like errors, still physically consistent.

    Its mass scaled by up to ±``mass``, its centre of mass moved by up to
    ±``com`` m per axis, its principal moments scaled by up to ±``inertia``.
    """
    link = link_of(parameters)
    moments, axes = np.linalg.eigh(link.inertia)
    while True:
        scaled = moments * rng.uniform(1 - inertia, 1 + inertia, 3)
        if all(2 * scaled[k] <= scaled.sum() for k in range(3)):   # triangle inequality
            break
    return link_parameters(Link(link.mass * rng.uniform(1 - mass, 1 + mass),
                                link.com + rng.uniform(-com, com, 3), (axes * scaled) @ axes.T))


def cad_urdf(text: str, seed: int = 3) -> str:
    """Return URDF ``text`` with CAD-like errors in its inertials (module docstring)."""
    chain = urdf_chain(text, gravity=GRAVITY)
    rng = np.random.default_rng(seed)
    wrong = [perturbed(p, rng) for p in chain_parameters(chain.chain).reshape(-1, 10)]
    return with_inertials(text, chain.links, np.concatenate(wrong))


def run_identification_demo(output_dir: Path) -> str:
    """Plan, record and identify into ``output_dir / 'identify'``; return the report."""
    work = output_dir / 'identify'
    work.mkdir(parents=True)
    config = package_file('config/prr_urdf.yaml')
    truth = load_robot(config).with_parameters(friction=[*VISCOUS, *COULOMB, *OFFSET])
    text = package_file('urdf/prr.urdf').read_text()
    (work / 'cad.urdf').write_text(cad_urdf(text))
    csv = work / 'excitation.csv'
    code = excitation_trajectory.main(['--config', str(config), '--duration', '10',
                                       '--starts', '1', '--iterations', '30',
                                       '--max-time', '120', '--output', str(csv)])
    if code != 0:
        return f'excitation_trajectory exited {code}'
    table = np.loadtxt(csv, delimiter=',', skiprows=1)
    n = truth.dof
    period = table[-1, 0]
    t = np.arange(int(TRAIN_SECONDS * RATE)) / RATE
    rows = [np.interp(t % period, table[:, 0], table[:, 1 + k]) for k in range(3 * n)]
    q, qd, qdd = (np.stack(rows[i * n:(i + 1) * n], axis=1) for i in range(3))
    write_sensor_bag(work / 'train', truth, t, q, qd,
                     truth.inverse_dynamics(q, qd, qdd).torque, seed=2)
    tv = np.arange(int(2 * np.pi * RATE)) / RATE
    qv, qdv, qddv = report_trajectory(tv)
    write_sensor_bag(work / 'valid', truth, tv, qv, qdv,
                     truth.inverse_dynamics(qv, qdv, qddv).torque, seed=3)
    arguments = [str(work / 'train'), '--urdf', str(work / 'cad.urdf'), '--gravity',
                 *map(str, GRAVITY), '--validate', str(work / 'valid'), '--output',
                 str(work / 'identified.yaml'), '--json', str(work / 'report.json')]
    code = identify_dynamics.main(arguments)
    if code != 0:
        return f'identify_dynamics exited {code}'
    errors = json.loads((work / 'report.json').read_text())['errors']['validation']
    lines = [f'recordings: {work / "train"} (the excitation, {TRAIN_SECONDS:g} s), '
             f'{work / "valid"} (the report trajectory); the CAD URDF: {work / "cad.urdf"}',
             'validation NRMSE per joint, CAD URDF → identified:']
    lines += [f'  {name:<8} {100 * a:7.1f} % → {100 * b:5.1f} %' for name, a, b in zip(
        truth.joint_names, errors['nominal']['nrmse'], errors['identified']['nrmse'])]
    lines.append(f'identified params file: {work / "identified.yaml"} (for --params-file '
                 f'and --config)')
    return '\n'.join(lines)
