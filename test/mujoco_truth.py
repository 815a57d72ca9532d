"""
MuJoCo as the ground truth for the estimators: URDF robots moved by known torques.

MuJoCo (test and benchmark only) parses the URDF itself and integrates the
forward dynamics (RK4, ``substeps`` steps per sample), so the motion shares
nothing with the package.  The robot tracks a smooth multi-sine with
computed-torque + PD control (MuJoCo's own inverse dynamics, held over each
sample period, or updated every RK4 step with ``continuous``); the truth is
the applied joint torque at each sample.  Visuals and collisions are
stripped (meshes are not loadable here); MuJoCo's joint damping, friction
loss, armature, limits and contacts are off.  Joint friction, when asked
for, is a known torque −(b·q̇ + c·sign(q̇)) applied (``qfrc_applied``) at
every RK4 step from the simulator's own q̇, which the controller ignores:
exactly the package's friction model, where MuJoCo's ``frictionloss`` is a
regularised constraint.

Sensor models (:func:`measure`) turn a run into what a JointState stream
carries: 17-bit positions per revolution (1 µm for prismatic joints), velocity
noise, stamp jitter and dropped messages, or the exact values.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from urdf_oracle import PANDA, PANDA_FINGERS, UR5
from prr_dynamics_ros.core.estimation.settings import encoder_resolution
from prr_dynamics_ros.core.model import RobotModel
from prr_dynamics_ros.core.robot.chain import Link
from prr_dynamics_ros.params.robot import load_urdf

REPO = Path(__file__).resolve().parent.parent
#: Robot name -> (URDF, gravity in its root frame, joints fixed at 0).
ROBOTS = {
    'ur5': (UR5, (0.0, 0.0, -9.81), ()),
    'panda': (PANDA, (0.0, 0.0, -9.81), PANDA_FINGERS),
    'prr': (REPO / 'urdf' / 'prr.urdf', (-9.81, 0.0, 0.0), ()),
}
#: Sensor cases of :func:`measure`.
CASES = ('clean', 'noisy', 'positions_only')
VELOCITY_NOISE = 0.01  # rad/s or m/s
STAMP_JITTER = 50e-6  # s
DROPPED = 0.005
T0_NS = 1_700_000_000_000_000_000
#: Multi-sine content: frequencies [Hz] and the velocity amplitude of each [rad/s or m/s].
FREQUENCIES = (0.2, 0.5, 1.1, 2.0)
SPEED = 0.4


@dataclass
class Run:
    """A simulated run sampled at ``rate``: exact q, q̇, q̈ and the applied τ, (N, n) each."""

    robot: str
    joint_names: list[str]
    joint_types: list[str]
    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    torque: np.ndarray
    friction: np.ndarray | None = None


def package_model(robot: str) -> RobotModel:
    """Return the package's model of ``robot`` (``load_urdf``, as the node would load it)."""
    urdf, gravity, fixed = ROBOTS[robot]
    return load_urdf(urdf, gravity=gravity, fixed_joints=fixed)


def mujoco_xml(robot: str, text: str | None = None, *, payload: Link | None = None) -> str:
    """
    Return the robot's URDF for MuJoCo: no visuals, collisions, dynamics; fixed fingers.

    ``text``: URDF text to use instead of the robot's file (the same joints).
    ``payload`` (mass, centre of mass and inertia about it in the tip link's
    frame) is added as a body of its own, ``payload``, fixed to the tip link
    (the package's ``tip_link``): MuJoCo keeps it a separate body welded to
    the link, and the package's model knows nothing of it.
    """
    urdf, _, fixed = ROBOTS[robot]
    root = ET.parse(urdf).getroot() if text is None else ET.fromstring(text)
    if payload is not None:
        _add_payload(root, package_model(robot).tip_link, payload)
    for link in root.iter('link'):
        for tag in ('visual', 'collision'):
            for element in link.findall(tag):
                link.remove(element)
    for joint in root.iter('joint'):
        for element in joint.findall('dynamics'):
            joint.remove(element)
        if joint.get('name') in fixed:
            joint.set('type', 'fixed')
    for element in root.findall('transmission') + root.findall('gazebo'):
        root.remove(element)
    extension = ET.SubElement(root, 'mujoco')
    ET.SubElement(extension, 'compiler', discardvisual='true', balanceinertia='false',
                  fusestatic='false')
    return ET.tostring(root, encoding='unicode')


def _add_payload(root: ET.Element, tip: str, payload: Link) -> None:
    """Append a link ``payload`` with ``payload``'s inertial and a fixed joint to ``tip``."""
    link = ET.SubElement(root, 'link', name='payload')
    inertial = ET.SubElement(link, 'inertial')
    ET.SubElement(inertial, 'origin', xyz=' '.join(repr(float(c)) for c in payload.com),
                  rpy='0 0 0')
    ET.SubElement(inertial, 'mass', value=repr(float(payload.mass)))
    i = payload.inertia.tolist()
    ET.SubElement(inertial, 'inertia', ixx=repr(i[0][0]), ixy=repr(i[0][1]), ixz=repr(i[0][2]),
                  iyy=repr(i[1][1]), iyz=repr(i[1][2]), izz=repr(i[2][2]))
    joint = ET.SubElement(root, 'joint', name='payload_joint', type='fixed')
    ET.SubElement(joint, 'parent', link=tip)
    ET.SubElement(joint, 'child', link='payload')
    ET.SubElement(joint, 'origin', xyz='0 0 0', rpy='0 0 0')


def reference(time: np.ndarray, dof: int, seed: int = 0, speed: float = SPEED,
              center: np.ndarray | None = None):
    """
    Multi-sine q, q̇, q̈ (N, dof) with content up to 2 Hz, starting from random phases.

    Each frequency's velocity amplitude is ``speed``; the sines are about
    ``center`` (dof,) + a random offset within ±0.5 (about the offset alone
    without ``center``).
    """
    rng = np.random.default_rng(seed)
    omega = 2 * np.pi * np.asarray(FREQUENCIES)
    amplitude = speed / omega
    phase = rng.uniform(0, 2 * np.pi, (dof, len(omega)))
    offset = rng.uniform(-0.5, 0.5, dof) + (0.0 if center is None else np.asarray(center))
    angle = omega * time[:, None, None] + phase
    q = offset + (amplitude * np.sin(angle)).sum(-1)
    qd = (amplitude * omega * np.cos(angle)).sum(-1)
    qdd = -(amplitude * omega ** 2 * np.sin(angle)).sum(-1)
    return q, qd, qdd


def simulate(robot: str, duration: float = 20.0, rate: float = 1000.0, substeps: int = 8,
             seed: int = 0, bandwidth: float = 5.0, continuous: bool = False,
             damping: np.ndarray | None = None, coulomb: np.ndarray | None = None,
             speed: float = SPEED, center: np.ndarray | None = None,
             urdf: str | None = None, compensate: bool = False,
             payload: Link | None = None) -> Run:
    """
    Simulate ``robot`` tracking :func:`reference` for ``duration`` s.

    Each sample period the torque τ = M(q)(q̈_ref + Kd ė + Kp e) + h(q, q̇)
    (MuJoCo's inverse dynamics; PD critically damped at ``bandwidth`` Hz) is
    applied and held for ``substeps`` RK4 steps; with ``continuous`` it is
    computed anew at every step (a torque loop faster than the sampling, as
    on a real arm: a torque held over the whole sample period acts, on
    average, half a period after the stamp it is reported with).
    ``damping`` b and ``coulomb`` c (n,) add the friction torque
    −(b·q̇ + c·sign(q̇)) at every step (``Run.friction``: its value at each
    sample, ``Run.torque`` the motor torque).  q̈ at a sample is the
    acceleration under the torques applied from it.  ``speed`` and
    ``center`` shape the reference (:func:`reference`); ``urdf`` (text)
    replaces the robot's URDF (the same joints, other inertials).  With
    ``compensate`` the controller adds the friction of the simulator's own q̇
    to its torque (a torque loop that knows its friction; the joints then
    never stick at a reversal, where an uncompensated light joint sticks
    until the PD torque overcomes its Coulomb friction).  ``payload``: a body
    fixed to the tip link (:func:`mujoco_xml`), which the controller (MuJoCo's
    inverse dynamics) knows.
    """
    import mujoco

    model = mujoco.MjModel.from_xml_string(mujoco_xml(robot, urdf, payload=payload))
    _, gravity, _ = ROBOTS[robot]
    model.opt.gravity[:] = gravity
    model.opt.timestep = 1.0 / rate / substeps
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    model.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
                               | mujoco.mjtDisableBit.mjDSBL_CONTACT)
    model.dof_damping[:] = 0.0
    model.dof_frictionloss[:] = 0.0
    model.dof_armature[:] = 0.0
    model.jnt_stiffness[:] = 0.0
    names = package_model(robot).joint_names
    qpos = np.array([model.joint(name).qposadr[0] for name in names])
    dofs = np.array([model.joint(name).dofadr[0] for name in names])
    if model.nv != len(names):
        raise RuntimeError(f'MuJoCo has {model.nv} dofs, the package {len(names)}')
    types = ['prismatic' if model.joint(name).type == mujoco.mjtJoint.mjJNT_SLIDE
             else 'revolute' for name in names]
    count = int(round(duration * rate))
    time = np.arange(count) / rate
    q_ref, qd_ref, qdd_ref = reference(np.arange(count * substeps) / (rate * substeps),
                                       len(names), seed, speed, center)
    b = np.zeros(len(names)) if damping is None else np.asarray(damping, dtype=float)
    c = np.zeros(len(names)) if coulomb is None else np.asarray(coulomb, dtype=float)
    data = mujoco.MjData(model)
    data.qpos[qpos], data.qvel[dofs] = q_ref[0], qd_ref[0]
    kp, kd = (2 * np.pi * bandwidth) ** 2, 2 * (2 * np.pi * bandwidth)
    keys = ('q', 'qd', 'qdd', 'torque', 'friction')
    out = {key: np.empty((count, len(names))) for key in keys}
    torque = np.zeros(len(names))
    for step in range(count * substeps):
        k, i = divmod(step, substeps)
        q, qd = data.qpos[qpos].copy(), data.qvel[dofs].copy()
        if continuous or i == 0:
            data.qacc[dofs] = (qdd_ref[step] + kd * (qd_ref[step] - qd)
                               + kp * (q_ref[step] - q))
            mujoco.mj_inverse(model, data)
            torque = data.qfrc_inverse[dofs].copy()
        friction = b * qd + c * np.sign(qd)
        motor = torque + friction if compensate else torque
        data.qfrc_applied[dofs] = motor - friction
        if i == 0:
            mujoco.mj_forward(model, data)
            out['q'][k], out['qd'][k], out['qdd'][k] = q, qd, data.qacc[dofs]
            out['torque'][k], out['friction'][k] = motor, friction
        mujoco.mj_step(model, data)
    return Run(robot, names, types, time, **out)


@dataclass
class Stream:
    """What a JointState topic carries: stamps [ns], q, q̇ (or ``None``), rows of the run."""

    stamp_ns: np.ndarray
    q: np.ndarray
    qd: np.ndarray | None
    rows: np.ndarray


def measure(run: Run, case: str, seed: int = 1) -> Stream:
    """
    Return the run as a sensor stream: ``case`` is one of :data:`CASES`.

    ``clean``: exact q, q̇, stamps.  ``noisy``: q quantised to 17 bits per
    revolution (1 µm), q̇ + N(0, 0.01²), stamps + N(0, 50 µs²) (the values are
    sampled on time, the stamps are late or early), 0.5 % of the messages
    dropped.  ``positions_only``: as noisy, without velocities.
    """
    if case not in CASES:
        raise ValueError(f'case must be one of {CASES}, got {case!r}')
    count = len(run.time)
    stamps = T0_NS + np.round(run.time * 1e9).astype(np.int64)
    if case == 'clean':
        return Stream(stamps, run.q.copy(), run.qd.copy(), np.arange(count))
    rng = np.random.default_rng(seed)
    resolution = np.array(encoder_resolution(run.joint_types))
    q = np.round(run.q / resolution) * resolution
    qd = run.qd + VELOCITY_NOISE * rng.standard_normal(run.qd.shape)
    stamps = stamps + np.round(STAMP_JITTER * 1e9 * rng.standard_normal(count)).astype(np.int64)
    rows = np.flatnonzero(rng.random(count) >= DROPPED)
    return Stream(stamps[rows], q[rows], None if case == 'positions_only' else qd[rows], rows)


def scale(torque: np.ndarray) -> np.ndarray:
    """Per-joint peak |τ|, at least 5 % of the largest joint's peak (for near-idle joints)."""
    peak = np.abs(torque).max(axis=0)
    return np.maximum(peak, 0.05 * peak.max())


def rms_error(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-joint RMS of ``estimated - truth`` as a fraction of :func:`scale` of ``truth``."""
    return np.sqrt(np.mean((estimated - truth) ** 2, axis=0)) / scale(truth)


def lag(estimated: np.ndarray, truth: np.ndarray, period: float, reach: int = 100) -> float:
    """
    Delay [s] of ``estimated`` behind ``truth`` (N, n), from their cross-correlation.

    The lag (in samples, up to ±``reach``) that maximises the correlation of
    the mean-free signals summed over joints (each normalised), refined by a
    parabola through the peak.
    """
    e = (estimated - estimated.mean(0)) / estimated.std(0).clip(1e-300)
    x = (truth - truth.mean(0)) / truth.std(0).clip(1e-300)
    body = slice(reach, len(x) - reach)
    lags = np.arange(-reach, reach + 1)
    correlation = np.array([np.sum(e[reach + k:len(e) - reach + k] * x[body]) for k in lags])
    i = int(np.argmax(correlation))
    shift = 0.0
    if 0 < i < len(lags) - 1:
        a, b, c = correlation[i - 1:i + 2]
        shift = 0.5 * (a - c) / (a - 2 * b + c)
    return float((lags[i] + shift) * period)


def angle_wraps(run: Run) -> bool:
    """Whether any revolute joint leaves (-π, π) (not a problem; said for the record)."""
    return bool(np.any(np.abs(run.q) > math.pi))
