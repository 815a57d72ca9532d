"""
Recordings for the identification: a MuJoCo arm, a URDF with CAD-like errors, real sensors.

The truth is the robot's URDF simulated by MuJoCo (:mod:`mujoco_truth`) with
joint friction the controller ignores; the tool is handed :func:`cad_urdf`,
the same URDF with every body's mass off by up to ±30 %, its centre of mass
by up to ±2 cm per axis and its principal moments of inertia by up to ±30 %
(and, with ``hand_twice``, the fixed links of the last body (a hand) counted
twice, as a URDF whose last link's identified inertial already holds the
hand).  :func:`recording` turns a run into what a real arm's JointState
topic carries: 17-bit encoders, velocity noise, stamp jitter and lost
messages (:func:`mujoco_truth.measure`), the motor torques with 1 % noise
plus torque-sensor offsets; optionally irregular stamps (runs of lost
messages: intervals of 0.7 to about 9 ms) and held samples (a message
repeating the values of the one before on its own stamp).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bag_tools import joint_state, serialize, write_bag
import mujoco_truth as truth
from prr_dynamics_ros.core.robot.inertial import chain_parameters
from prr_dynamics_ros.core.robot.urdf import urdf_chain
from prr_dynamics_ros.core.robot.urdf_writer import with_inertials
from prr_dynamics_ros.tools.demo_identification import perturbed


def cad_urdf(robot: str, seed: int, mass: float = 0.3, com: float = 0.02,
             inertia: float = 0.3, hand_twice: bool = False) -> str:
    """Return the URDF text of ``robot`` with CAD-like errors (module docstring)."""
    path, gravity, fixed = truth.ROBOTS[robot]
    text = Path(path).read_text()
    chain = urdf_chain(text, gravity=gravity, fixed_joints=fixed)
    rng = np.random.default_rng(seed)
    bodies = chain_parameters(chain.chain).reshape(-1, 10)
    wrong = np.array([perturbed(p, rng, mass, com, inertia) for p in bodies])
    if hand_twice and len(chain.links[-1]) > 1:
        bare = urdf_chain(text, gravity=gravity, fixed_joints=fixed,
                          tip_link=chain.links[-1][0])
        wrong[-1] += bodies[-1] - chain_parameters(bare.chain)[-10:]
    return with_inertials(text, chain.links, wrong.ravel())


def center(robot: str) -> np.ndarray:
    """Return the middle of each joint's limits (0 for a joint without)."""
    joints = truth.package_model(robot).chain.joints
    return np.array([0.5 * (j.lower + j.upper) if np.isfinite(j.lower + j.upper) else 0.0
                     for j in joints])


def recording(run: truth.Run, offsets: np.ndarray, seed: int, noise: float = 0.01,
              irregular: bool = False, held: float = 0.0):
    """
    Return the JointState stream of ``run``: stamps [ns], q, q̇, efforts (module docstring).

    ``offsets`` (n,) torque-sensor offsets added to every effort [N·m];
    ``noise`` the relative effort noise; ``irregular``: runs of lost
    messages; ``held``: the fraction of messages that repeat the values of
    the message before.
    """
    sensors = truth.measure(run, 'noisy', seed)
    rng = np.random.default_rng(seed + 1000)
    effort = run.torque[sensors.rows] * (1 + noise * rng.standard_normal(sensors.q.shape))
    effort += offsets
    stamps, q, qd = sensors.stamp_ns, sensors.q.copy(), sensors.qd.copy()
    keep = np.ones(len(stamps), bool)
    if irregular:
        starts = np.flatnonzero(rng.random(len(stamps)) < 0.02)
        for start, length in zip(starts, rng.integers(1, 9, len(starts))):
            keep[start:start + length] = False
        keep[0] = keep[-1] = True
    stamps, q, qd, effort = stamps[keep], q[keep], qd[keep], effort[keep]
    if held:
        repeat = np.flatnonzero(rng.random(len(stamps)) < held)
        repeat = repeat[repeat > 0]
        for k in repeat:      # in order: a run of held samples repeats one sample
            q[k], qd[k], effort[k] = q[k - 1], qd[k - 1], effort[k - 1]
    return stamps, q, qd, effort


def write_recording(path: Path, names, stamps, q, qd, effort) -> Path:
    """Write the stream as an MCAP rosbag2 bag of ``/joint_states``; return its path."""
    messages = [(int(s), serialize(joint_state(int(s), names, a, b, e)))
                for s, a, b, e in zip(stamps, q, qd, effort)]
    return write_bag(path, 'mcap', {'/joint_states': ('sensor_msgs/msg/JointState', messages)})
