"""
The PRR robot: its parameters, their validation, and the model built from them.

Parameters come from a ROS 2 params file (``config/prr.yaml``) in the form
``inverse_dynamics: ros__parameters: {...}``; nested keys are flattened to
the dotted names ROS uses (``link2.mass``), so the node and the offline tools
read the same file and report the same names.  ``doc/model.md`` describes the
frames and the gravity direction.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Any, Collection, Mapping

import numpy as np
import yaml

from .chain import Joint, Link, SerialChain, Transform
from .node_settings import node_only_parameters
from .rnea import Dynamics, InverseDynamics

PACKAGE = 'prr_dynamics_ros'
NODE_NAME = 'inverse_dynamics'
LINKS = ('link1', 'link2', 'link3')
#: Orientation of frame 1 in frame 0: the prismatic axis z0 is y1.
R_1_0 = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

#: Robot parameters and what each must be.
ROBOT_PARAMETERS = (
    'joint_names', 'gravity', 'friction.viscous', 'friction.coulomb',
    *(f'{link}.{key}' for link in LINKS
      for key in ('length', 'com_distance', 'mass', 'inertia')),
)


class ConfigError(ValueError):
    """A robot parameter is missing, unknown or has an invalid value."""


@functools.cache
def source_checkout() -> Path | None:
    """
    Return the repository root if this module runs from a source checkout, else None.

    A source checkout has the package's ``package.xml`` two levels above the
    directory of this module (``<repository>/prr_dynamics_ros/core/``); an
    installed copy (site-packages) has not.
    """
    root = Path(__file__).resolve().parents[2]
    try:
        manifest = (root / 'package.xml').read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError):
        return None
    return root if f'<name>{PACKAGE}</name>' in manifest else None


def package_file(relative: str) -> Path:
    """
    Return a file of this package: the source checkout's copy, else the installed one.

    ``relative`` is the path under the package root (``config/prr.yaml``).
    Run from a source checkout (:func:`source_checkout`), the file is taken
    from there; otherwise from the package's share directory, found through
    the ament index (``AMENT_PREFIX_PATH``), so an installed package uses its
    installed files.  Raises :class:`ConfigError` when neither has it.
    """
    root = source_checkout()
    if root is None:
        try:
            from ament_index_python.packages import get_package_share_directory
            root = Path(get_package_share_directory(PACKAGE))
        except (ImportError, LookupError, OSError, ValueError) as error:
            reason = error.args[0] if error.args else error
            raise ConfigError(
                f'cannot find {relative}: {PACKAGE!r} is not in the ament index ({reason}; '
                f'is the install\'s setup.bash sourced?), and {Path(__file__).parents[1]} '
                f'is not in a source checkout') from None
    path = root / relative
    if not path.is_file():
        raise ConfigError(f'cannot find {relative}: there is no {path}')
    return path


def default_config_path() -> Path:
    """Return ``config/prr.yaml`` of this package (see :func:`package_file`)."""
    return package_file('config/prr.yaml')


def read_parameters(path: str | os.PathLike) -> dict[str, Any]:
    """
    Read the ``inverse_dynamics`` (or ``/**``) section of a ROS 2 params file.

    Returns the parameters flattened to dotted names.  Raises
    :class:`ConfigError` for an unreadable file or a file of another form.
    """
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ConfigError(f'cannot read config {os.fspath(path)!r}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ConfigError(f'config {os.fspath(path)!r} is not valid YAML: {error}') from None
    if not isinstance(document, dict):
        raise ConfigError(f'config {os.fspath(path)!r} must be a ROS 2 params file '
                          f'({NODE_NAME}: ros__parameters: ...)')
    for key in (NODE_NAME, f'/{NODE_NAME}', '/**'):
        section = document.get(key)
        if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
            return flatten(section['ros__parameters'])
    raise ConfigError(f'config {os.fspath(path)!r} has no "{NODE_NAME}: ros__parameters:" '
                      f'section (found: {", ".join(map(str, document)) or "nothing"})')


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Flatten nested mappings to ROS-style dotted parameter names."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, f'{name}.'))
        else:
            flat[name] = value
    return flat


def number(name: str, value: Any) -> float:
    """Check that parameter ``name`` is a finite number; return it as a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{name} must be a number, got {value!r}')
    if not math.isfinite(value):
        raise ConfigError(f'{name} must be finite, got {value!r}')
    return float(value)


def numbers(name: str, value: Any, count: int) -> np.ndarray:
    """Check that parameter ``name`` is a list of ``count`` finite numbers; return an array."""
    if not isinstance(value, (list, tuple)) or len(value) != count:
        raise ConfigError(f'{name} must be a list of {count} numbers, got {value!r}')
    return np.array([number(f'{name}[{i}]', v) for i, v in enumerate(value)])


def at_least(name: str, value: Any, low: float, strict: bool) -> float:
    """Check that parameter ``name`` is a finite number > ``low`` (``strict``) or >= ``low``."""
    checked = number(name, value)
    if checked < low or (strict and checked == low):
        raise ConfigError(f'{name} must be {">" if strict else ">="} {low:g}, got {value!r}')
    return checked


def inertia_tensor(name: str, value: Any) -> np.ndarray:
    """Read an inertia tensor from one number (isotropic), 6 (URDF order) or 9 values."""
    if isinstance(value, (list, tuple)) and len(value) == 6:
        xx, xy, xz, yy, yz, zz = numbers(name, value, 6)
        tensor = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    elif isinstance(value, (list, tuple)) and len(value) == 9:
        tensor = numbers(name, value, 9).reshape(3, 3)
        if not np.allclose(tensor, tensor.T, rtol=0.0, atol=1e-12 * np.abs(tensor).max()):
            raise ConfigError(f'{name} must be symmetric, got {value!r}')
    elif isinstance(value, (list, tuple)):
        raise ConfigError(f'{name} must be one number, 6 values [ixx, ixy, ixz, iyy, iyz, izz] '
                          f'or 9 values (row-major), got {value!r}')
    else:
        tensor = number(name, value) * np.eye(3)
    if np.linalg.eigvalsh(tensor).min() <= 0.0:
        raise ConfigError(f'{name} must be positive definite, got {value!r}')
    return tensor


def _joint_names(value: Any) -> list[str]:
    name = 'joint_names'
    if (not isinstance(value, (list, tuple)) or len(value) != len(LINKS)
            or not all(isinstance(v, str) and v.strip() for v in value)):
        raise ConfigError(f'{name} must be {len(LINKS)} non-empty strings, got {value!r}')
    if len(set(value)) != len(value):
        raise ConfigError(f'{name} must be distinct, got {value!r}')
    return list(value)


def validate_parameters(parameters: Mapping[str, Any],
                        ignored: Collection[str] = ()) -> dict[str, Any]:
    """
    Check every robot parameter; return them converted (arrays, floats).

    Raises :class:`ConfigError` naming the first bad parameter and its value.
    The names in ``ignored`` (the caller's own settings) are accepted and
    left out; any other name that is not a robot parameter is an error.
    """
    unknown = sorted(set(parameters) - set(ROBOT_PARAMETERS) - set(ignored))
    if unknown:
        raise ConfigError(f'unknown parameter {unknown[0]!r} '
                          f'(robot parameters: {", ".join(ROBOT_PARAMETERS)})')
    missing = [name for name in ROBOT_PARAMETERS if name not in parameters]
    if missing:
        raise ConfigError(f'missing parameter {missing[0]!r}')
    checked: dict[str, Any] = {'joint_names': _joint_names(parameters['joint_names'])}
    checked['gravity'] = numbers('gravity', parameters['gravity'], 3)
    for kind in ('viscous', 'coulomb'):
        name = f'friction.{kind}'
        values = numbers(name, parameters[name], len(LINKS))
        for i, v in enumerate(parameters[name]):
            at_least(f'{name}[{i}]', v, 0.0, strict=False)
        checked[name] = values
    for link in LINKS:
        for key in ('length', 'com_distance'):
            name = f'{link}.{key}'
            checked[name] = at_least(name, parameters[name], 0.0, strict=False)
        checked[f'{link}.mass'] = at_least(f'{link}.mass', parameters[f'{link}.mass'],
                                           0.0, strict=True)
        checked[f'{link}.inertia'] = inertia_tensor(f'{link}.inertia',
                                                    parameters[f'{link}.inertia'])
    return checked


def prr_chain(parameters: Mapping[str, Any]) -> SerialChain:
    """
    Build the PRR serial chain in Siciliano's frames from validated parameters.

    Frame i sits at the distal end of link i; each centre of mass lies
    ``com_distance`` from the link's proximal joint.  ``link1.length`` (a1)
    does not enter the dynamics: link 1 only translates.
    """
    p = parameters
    names = p['joint_names']
    viscous, coulomb = p['friction.viscous'], p['friction.coulomb']
    joints = [Joint(
        name=names[0], type='prismatic', axis=[0.0, 0.0, 1.0],
        tip=Transform(R_1_0, [0.0, 0.0, 0.0]),
        link=Link(p['link1.mass'], [0.0, -p['link1.com_distance'], 0.0], p['link1.inertia']),
        damping=viscous[0], friction=coulomb[0])]
    for i, link in enumerate(LINKS[1:], start=1):
        length = p[f'{link}.length']
        joints.append(Joint(
            name=names[i], type='revolute', axis=[0.0, 0.0, 1.0],
            tip=Transform(np.eye(3), [length, 0.0, 0.0]),
            link=Link(p[f'{link}.mass'], [p[f'{link}.com_distance'] - length, 0.0, 0.0],
                      p[f'{link}.inertia']),
            damping=viscous[i], friction=coulomb[i]))
    return SerialChain(joints, p['gravity'])


class RobotModel:
    """A robot ready for inverse dynamics: its chain and the compiled RNEA."""

    def __init__(self, chain: SerialChain, tip_link: str | None = None) -> None:
        self.chain = chain
        self._dynamics = InverseDynamics(chain)
        self._tip_jacobian = None  # kinematics.tip_jacobian_kernel, traced at its first use
        #: Name of the last link (the frame of the tip wrench): the URDF's tip link,
        #: ``link<n>`` for the PRR (as in urdf/prr.urdf).
        self.tip_link = tip_link or f'link{chain.dof}'

    @property
    def joint_names(self) -> list[str]:
        """Joint names in the order of q, q̇, q̈ and every output."""
        return self.chain.joint_names

    @property
    def dof(self) -> int:
        """Return the number of joints."""
        return self.chain.dof

    def inverse_dynamics(self, q, qd, qdd, *, out=None) -> Dynamics:
        """
        τ = B(q)q̈ + C(q, q̇)q̇ + G(q) + friction, and each term (see :class:`Dynamics`).

        ``q``, ``qd``, ``qdd``: shape (n,) for one sample or (N, n) for a batch,
        in joint order (for the PRR [d1, θ2, θ3]: m, rad; m/s, rad/s; m/s², rad/s²).
        ``out``: a reused output buffer for batches (``InverseDynamics.__call__``).
        """
        return self._dynamics(q, qd, qdd, out=out)

    def dynamics_values(self, q, qd, qdd) -> list[float]:
        """Return one sample's τ, its terms and B(q) as one list (``InverseDynamics.values``)."""
        return self._dynamics.values(q, qd, qdd)

    def jacobian(self, q, frame: str = 'world', link: int | None = None,
                 point=(0.0, 0.0, 0.0)):
        """
        Geometric Jacobian (6, n) or (N, 6, n) of a point of link ``link`` (default the tip).

        ``q`` (n,) or (N, n); ``point`` [m] in the link's frame (default its
        origin).  Rows: linear [m/s] then angular velocity [rad/s] of the
        point per unit joint velocity, with axes of the base (``frame='world'``,
        Pinocchio's LOCAL_WORLD_ALIGNED) or of the link frame (``'local'``,
        Pinocchio's LOCAL).  :func:`.kinematics.geometric_jacobian`.
        """
        from .kinematics import geometric_jacobian, joint_frames, tip_jacobian_kernel

        if (frame == 'local' and link in (None, self.dof) and np.shape(q) == (self.dof,)
                and not np.any(point)):  # one sample at the tip: the traced kernel
            if self._tip_jacobian is None:
                self._tip_jacobian = tip_jacobian_kernel(self.chain)
            values = self._tip_jacobian(*np.asarray(q, dtype=float).tolist())
            return np.array(values).reshape(6, self.dof)
        jacobian = geometric_jacobian(self.chain, q, link, point)
        if frame == 'world':
            return jacobian
        if frame != 'local':
            raise ValueError(f"frame must be 'world' or 'local', got {frame!r}")
        rotation = joint_frames(self.chain, q)[0][:, self.dof if link is None else link]
        turn = np.swapaxes(rotation[0] if np.ndim(q) == 1 else rotation, -1, -2)
        return np.concatenate([turn @ jacobian[..., :3, :], turn @ jacobian[..., 3:, :]],
                              axis=-2)


def load_robot(config: str | os.PathLike | Mapping[str, Any] | None = None) -> RobotModel:
    """
    Load the robot of a params file, a parameter mapping, or the defaults.

    ``config`` is a path to a ROS 2 params file, a mapping of (nested or
    dotted) parameters, or ``None`` for the package's ``config/prr.yaml``.
    It is the PRR, or the URDF robot that ``robot_description`` or
    ``urdf_file`` names (:mod:`.robot_source`).  The node's own settings
    (:mod:`.node_settings`) are accepted and ignored, so a params file
    written for the node loads.  Raises :class:`ConfigError` for any invalid
    parameter.
    """
    from .robot_source import from_parameters   # robot_source builds on this module

    if config is None:
        config = default_config_path()
    if isinstance(config, Mapping):
        parameters = flatten(config)
    else:
        parameters = read_parameters(config)
    return from_parameters(parameters, ignored=node_only_parameters()).model
