"""
The parameters of ``inverse_dynamics_node`` that do not describe the robot.

The node declares its settings (:data:`NODE_SETTINGS`, with their defaults)
and rclpy declares :data:`RCLPY_PARAMETERS` on every node.  A params file
written for the node holds them next to the robot parameters; the offline
tools, which read the same file, accept and ignore them
(:func:`node_only_parameters`).  Defined here, without ROS imports, so that
the offline tools know them without importing rclpy.
"""

from __future__ import annotations

from typing import Any

from ..core.effort.collision import COLLISION_DURATION, COLLISION_FILTER, COLLISION_HOLD
from ..core.effort.external import DEFAULT_METHOD, WRENCH_DAMPING
from ..core.effort.observer import OBSERVER_GAIN
from ..core.estimation.settings import DEFAULT_ESTIMATOR, SNAP_NOISE, STAMP_JITTER, VELOCITY_NOISE
from ..schema import INPUT_QOS_DEPTH, OUTPUT_QOS_DEPTH

#: Node settings and their defaults (the robot parameters come from the config).
#: The depths hold 0.5 s at 2 kHz: a stall of this node or of a subscriber (scheduling,
#: another process) of up to that long comes out as latency rather than loss, the reliable
#: protocol re-sending from the publishers' history (100 lost about 230 of 340 messages in
#: a 0.34 s stall at 1 kHz).
NODE_SETTINGS: dict[str, Any] = {
    'input_qos_depth': INPUT_QOS_DEPTH,    # history depth of the joint_states subscription
    'output_qos_depth': OUTPUT_QOS_DEPTH,  # history depth of each output publisher
    'max_gap': 0.5,               # s: a longer gap between stamps restarts the estimators
    'acceleration_cutoff': 0.0,   # Hz: low-pass on the estimated q̈ (0 = off)
    'record_bag': '',             # bag directory to record to ('' = off); must not exist
    'record_storage': 'mcap',     # mcap or sqlite3
    'warn_throttle_period': 5.0,  # s between two warnings of the same kind
    'executor': 'events',         # events (rclpy.experimental.EventsExecutor) or single_threaded
    # q̇, q̈ estimator (core/live.py, doc/estimation.md): kalman or finite_difference; the
    # noise settings below are the Kalman filter's (finite_difference ignores them).
    'estimator': DEFAULT_ESTIMATOR,
    'position_resolution': [],    # rad or m, one or one per joint; [] = 17 bits/rev, 1 µm
    'velocity_noise': VELOCITY_NOISE,  # σ of the measured velocities, rad/s or m/s (or per joint)
    'stamp_jitter': STAMP_JITTER,  # s: σ of the header stamps about the true sample times
    'snap_noise': SNAP_NOISE,     # spectral density of the model's white snap (or per joint)
    # measured effort (doc/effort.md)
    'effort_kind': 'total',       # JointState.effort: total | gravity_compensated | ignore
    'external_method': DEFAULT_METHOD,  # τ_ext estimator: direct | observer
    'observer_gain': OBSERVER_GAIN,     # 1/s: the momentum observer's bandwidth K_O
    'collision_thresholds': [],   # N·m or N per joint, |τ_ext| above flags a collision ([] = off)
    'collision_filter': COLLISION_FILTER,      # s: low-pass time constant on τ_ext (0 = off)
    'collision_duration': COLLISION_DURATION,  # s: a joint above this long raises the flag
    'collision_hold': COLLISION_HOLD,          # s: every joint below this long clears it
    'wrench_damping': WRENCH_DAMPING,   # λ of the tip wrench's damped least squares
    'robot_description_source': 'parameter',  # parameter, topic (robot_description) or file
    'tool_wrench_timeout': 0.5,   # s: an older ~/tool_wrench stops being applied
    'publish_coriolis_matrix': False,  # also publish (and record) ~/coriolis_matrix
    'payload_window': 10.0,       # s: ~/estimate_payload fits the samples of the last this long
}
#: [s] the longest payload_window (the node holds 1 + 3·n floats per sample of it).
MAX_PAYLOAD_WINDOW = 120.0
#: The settings of the effort outputs, read at start (they decide which topics exist).
EFFORT_SETTINGS = ('effort_kind', 'external_method', 'observer_gain', 'collision_thresholds',
                   'collision_filter', 'collision_duration', 'collision_hold', 'wrench_damping')
#: The collision detector's timing settings, by keyword of core.effort.collision.CollisionDetector.
COLLISION_TIMING = {'collision_filter': 'filter', 'collision_duration': 'duration',
                    'collision_hold': 'hold'}
#: Parameters rclpy declares on every node.
RCLPY_PARAMETERS: tuple[str, ...] = ('use_sim_time', 'start_type_description_service')


def node_only_parameters() -> set[str]:
    """Names of the node's settings and of rclpy's own parameters, as they are now."""
    return {*NODE_SETTINGS, *RCLPY_PARAMETERS}
