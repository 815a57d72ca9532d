"""
The node's parameters: what each means (``ros2 param describe``) and their change at runtime.

:func:`descriptor` gives every parameter its description, unit and range
(a :class:`FloatingPointRange` or :class:`IntegerRange` where one applies;
rclpy refuses a value outside it, at start and at runtime).  Every parameter
stays ``dynamic_typing``: an empty list from a params file has no type.

:class:`RuntimeParameters` is the set-parameters callback of
``ros2 param set`` / ``ros2 param load``: it refuses the parameters read at
start (:data:`READ_AT_START`) and validates the others by building the robot
and the node settings they give, with the same code as at start; a bad value
is refused with the reason and the running model is untouched.  The built
model is handed to the node in the post-set callback, which runs in the
executor's thread like the JointState callback: the swap happens between
two samples, and no sample mixes two models.  rclpy applies the parameters
of one ``set_parameters`` request (``ros2 param load``) one after the other,
each checked against those before, all within one executor callback; a
``set_parameters_atomically`` request is checked and applied as one.
"""

from __future__ import annotations

import array
import math
from dataclasses import dataclass
from typing import Any, Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.parameter import Parameter

from ..core.errors import ConfigError
from ..core.robot.prr import LINKS
from ..params.files import default_config_path, read_parameters
from ..params.node import EFFORT_SETTINGS, MAX_PAYLOAD_WINDOW, NODE_SETTINGS
from ..params.prr import ROBOT_PARAMETERS
from ..params.robot import PAYLOAD_PARAMETERS, URDF_PARAMETERS

_INF = math.inf
_LINK = {
    'length': ('length a_i of the link, from its proximal joint to the next', 'm', 0.0, _INF),
    'com_distance': ('distance lc_i of the centre of mass from the proximal joint', 'm',
                     0.0, _INF),
    'mass': ('mass m_i of the link (> 0)', 'kg', 0.0, _INF),
    'inertia': ('inertia about the centre of mass, in the link frame: one number (isotropic), '
                '[ixx, ixy, ixz, iyy, iyz, izz] or 9 values; positive definite', 'kg·m²',
                None, None),
}
#: name: (what it is, unit, lowest, highest); None: no range (lists, strings).
DESCRIPTIONS: dict[str, tuple[str, str, Any, Any]] = {
    'joint_names': ('PRR joint names, [d1 (prismatic), theta2, theta3], as in joint_states',
                    '', None, None),
    'gravity': ('PRR gravity vector in frame 0 (doc/model.md)', 'm/s²', None, None),
    'friction.viscous': ('viscous friction per joint (>= 0), the friction term',
                         'N·s/m or N·m·s/rad', None, None),
    'friction.coulomb': ('Coulomb friction per joint (>= 0), the friction term',
                         'N or N·m', None, None),
    'friction.offset': ('constant offset per joint (either sign; a sensor or motor bias), '
                        'in the friction term', 'N or N·m', None, None),
    **{f'{link}.{key}': (f'PRR {link}: {text}', unit, low, high)
       for link in LINKS for key, (text, unit, low, high) in _LINK.items()},
    'payload.mass': ('mass of a payload rigidly attached to the tip link (0 = none), added '
                     'to the link with the parallel-axis theorem', 'kg', 0.0, _INF),
    'payload.com': ("payload centre of mass in the tip link's frame", 'm', None, None),
    'payload.inertia': ('payload inertia about its centre of mass, in the tip link frame, '
                        '[ixx, ixy, ixz, iyy, iyz, izz]; all 0 (a point mass) or positive '
                        'definite', 'kg·m²', None, None),
    'robot_description': ('URDF XML text of the robot (replaces the PRR parameters)', '',
                          None, None),
    'urdf_file': ('URDF file path, package:// or file:// URI (replaces the PRR parameters)',
                  '', None, None),
    'root_link': ("URDF chain start ('' = the tree's root)", '', None, None),
    'tip_link': ("URDF chain end ('' = the end of the only moving branch)", '', None, None),
    'fixed_joints': ('URDF joints locked at 0 (e.g. gripper fingers)', '', None, None),
    'urdf_gravity': ("gravity in the URDF root link's frame", 'm/s²', None, None),
    'input_qos_depth': ('history depth of the joint_states subscription (read at start)',
                        'messages', 1, 2**31 - 1),
    'output_qos_depth': ('history depth of each output publisher (read at start)',
                         'messages', 1, 2**31 - 1),
    'max_gap': ('a longer gap between input stamps restarts the estimators (> 0)', 's',
                0.0, _INF),
    'acceleration_cutoff': ('first-order low-pass on the estimated acceleration (0 = off)',
                            'Hz', 0.0, _INF),
    'record_bag': ("bag directory to record input and outputs to ('' = off; must not exist; "
                   "read at start)", '', None, None),
    'record_storage': ('bag storage, mcap or sqlite3 (read at start)', '', None, None),
    'warn_throttle_period': ('time between two warnings of the same kind', 's', 0.0, _INF),
    'executor': ('events (rclpy EventsExecutor) or single_threaded (read at start)', '',
                 None, None),
    'robot_description_source': ('where the URDF robot comes from: parameter (the parameters, '
                                 'the default), topic (robot_description, transient local) or '
                                 'file (urdf_file) (read at start)', '', None, None),
    'tool_wrench_timeout': ('a ~/tool_wrench older than this stops being applied (> 0)', 's',
                            0.0, _INF),
    'publish_coriolis_matrix': ('also publish ~/coriolis_matrix, C(q, q̇) of the Christoffel '
                                'symbols (Float64MultiArray, row-major, as ~/mass_matrix; '
                                'read at start)', '', None, None),
    'estimator': ('q̇, q̈ estimator: kalman (steady-state Kalman filter, the default) or '
                  'finite_difference (doc/estimation.md)', '', None, None),
    'position_resolution': ('Kalman filter: encoder resolution, one or one per joint '
                            '([] = 17 bits per revolution, 1 µm prismatic)', 'rad or m',
                            None, None),
    'velocity_noise': ('Kalman filter: standard deviation of the measured velocities, one or '
                       'one per joint', 'rad/s or m/s', None, None),
    'stamp_jitter': ('Kalman filter: standard deviation of the header stamps about the true '
                     'sample times', 's', 0.0, _INF),
    'snap_noise': ("Kalman filter: spectral density of the model's white snap, one or one "
                   'per joint', 'rad²/s⁷ or m²/s⁷', None, None),
    'effort_kind': ('what JointState.effort holds: total, gravity_compensated or ignore '
                    '(read at start)', '', None, None),
    'external_method': ('external-torque estimator: direct or observer (read at start)', '',
                        None, None),
    'observer_gain': ('momentum observer gain K_O (read at start)', '1/s', 0.0, _INF),
    'collision_thresholds': ('|τ_ext| per joint above which ~/collision is set ([] = off; '
                             'read at start)', 'N or N·m', None, None),
    'collision_filter': ('time constant of the first-order low-pass on τ_ext before the '
                         'collision thresholds (0 = off; read at start)', 's', 0.0, _INF),
    'collision_duration': ('a joint above its threshold this long raises ~/collision (read at '
                           'start)', 's', 0.0, _INF),
    'collision_hold': ('every joint at or below its threshold this long clears ~/collision '
                       '(read at start)', 's', 0.0, _INF),
    'wrench_damping': ("damping λ of the tip wrench's least squares (read at start)", '',
                       0.0, _INF),
    'payload_window': ('~/estimate_payload fits the samples with efforts of the last this long '
                       f'(> 0, at most {MAX_PAYLOAD_WINDOW:g})', 's', 0.0, MAX_PAYLOAD_WINDOW),
}
#: Parameters that only take effect at start: a change is refused with this reason.
READ_AT_START = ('input_qos_depth', 'output_qos_depth', 'record_bag', 'record_storage',
                 'executor', 'robot_description_source', 'publish_coriolis_matrix',
                 *EFFORT_SETTINGS)
#: Parameters whose change rebuilds the robot model.
MODEL_PARAMETERS = frozenset((*ROBOT_PARAMETERS, *URDF_PARAMETERS, *PAYLOAD_PARAMETERS))


def declared_defaults() -> dict[str, Any]:
    """
    Every parameter the node declares, in the order it declares them, with its default.

    The robot parameters (defaults from this package's ``config/prr.yaml``,
    the installed copy for an installed node), the node settings, the URDF
    and the payload parameters.  rclpy declares its own
    (:data:`..params.node.RCLPY_PARAMETERS`) besides.
    """
    defaults = {**read_parameters(default_config_path()), **NODE_SETTINGS,
                **URDF_PARAMETERS, **PAYLOAD_PARAMETERS}
    return {name: defaults.get(name) for name in (*ROBOT_PARAMETERS, *NODE_SETTINGS,
                                                  *URDF_PARAMETERS, *PAYLOAD_PARAMETERS)}


def descriptor(name: str) -> ParameterDescriptor:
    """
    Describe parameter ``name`` for ``ros2 param describe``: what, unit, range.

    A parameter without an entry in :data:`DESCRIPTIONS` (another module's)
    gets a description that says so.
    """
    text, unit, low, high = DESCRIPTIONS.get(name, ('node setting', '', None, None))
    described = ParameterDescriptor(
        name=name, dynamic_typing=True,
        description=f'{text} [{unit}]' if unit else text,
        additional_constraints='read at start: restart the node to change it'
        if name in READ_AT_START else 'can be changed at runtime (ros2 param set)')
    if isinstance(low, int) and isinstance(high, int):
        described.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    elif low is not None:
        described.floating_point_range = [FloatingPointRange(
            from_value=float(low), to_value=float(high), step=0.0)]
    return described


def out_of_range(name: str, value: Any) -> str:
    """Say that ``value`` of ``name`` is outside its declared range."""
    text, unit, low, high = DESCRIPTIONS[name]
    return f'{name} must be within [{low:g}, {high:g}] {unit}, got {value!r}'


@dataclass
class Change:
    """A validated change: the new values, and what the node built from them."""

    names: tuple[str, ...]
    values: dict[str, Any]
    built: Any
    model_changed: bool


class RuntimeParameters:
    """
    Validate parameter changes, build what they give, and hand it to the node.

    ``values`` are the node's parameter values at start (plain Python, by
    name), ``defaults`` the declared defaults (to read an untyped empty list).
    ``build(values, model_changed)`` returns what the node needs from a
    parameter set or raises :class:`model.ConfigError`; ``apply(change)``
    installs it (called between two samples).
    """

    def __init__(self, node: Any, values: dict[str, Any], defaults: dict[str, Any],
                 build: Callable[[dict[str, Any], bool], Any],
                 apply: Callable[[Change], None]) -> None:
        self.values = dict(values)
        self._defaults = defaults
        self._build = build
        self._apply = apply
        self._pending: Change | None = None
        node.add_on_set_parameters_callback(self.validate)
        node.add_post_set_parameters_callback(self.install)

    def _plain(self, parameter: Parameter) -> Any:
        value = parameter.value
        if value is None and isinstance(self._defaults.get(parameter.name), list):
            return []
        return list(value) if isinstance(value, (array.array, tuple)) else value

    def validate(self, parameters: list[Parameter]) -> SetParametersResult:
        """Set-parameters callback: build the new set, refuse it with the reason if bad."""
        self._pending = None
        changed = {p.name: self._plain(p) for p in parameters if p.name != 'use_sim_time'}
        if not changed:
            return SetParametersResult(successful=True)
        fixed = [name for name in changed if name in READ_AT_START]
        if fixed:
            return SetParametersResult(
                successful=False,
                reason=f'{fixed[0]} is read at start: restart the node to change it')
        values = {**self.values, **changed}
        model_changed = any(name in MODEL_PARAMETERS for name in changed)
        try:
            built = self._build(values, model_changed)
        except (ConfigError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._pending = Change(tuple(changed), values, built, model_changed)
        return SetParametersResult(successful=True)

    def install(self, parameters: list[Parameter]) -> None:
        """Post-set callback: hand the validated change to the node (between two samples)."""
        change, self._pending = self._pending, None
        if change is None:
            return
        self.values = change.values
        self._apply(change)
