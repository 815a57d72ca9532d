"""
The PRR's parameters in a params file (``link2.mass``, ``friction.viscous``): names and checks.

:func:`validate_parameters` checks every one and :func:`chain_of` builds the
chain of :mod:`prr_dynamics_ros.core.robot.prr` from them.
"""

from __future__ import annotations

from typing import Any, Collection, Mapping

import numpy as np

from ..core.errors import ConfigError
from ..core.robot.chain import SerialChain
from ..core.robot.prr import LINKS, prr_chain
from .values import at_least, inertia_tensor, numbers

#: The kinds of friction per joint, as ``friction.<kind>`` (N·s/m or N·m·s/rad; N or N·m).
FRICTION_KINDS = ('viscous', 'coulomb', 'offset')
#: Friction kinds that may be left out of a params file (zero then): the offset came later.
OPTIONAL_FRICTION = ('offset',)
#: Robot parameters and what each must be.
ROBOT_PARAMETERS = (
    'joint_names', 'gravity', *(f'friction.{kind}' for kind in FRICTION_KINDS),
    *(f'{link}.{key}' for link in LINKS
      for key in ('length', 'com_distance', 'mass', 'inertia')),
)


def _joint_names(value: Any) -> list[str]:
    name = 'joint_names'
    if (not isinstance(value, (list, tuple)) or len(value) != len(LINKS)
            or not all(isinstance(v, str) and v.strip() for v in value)):
        raise ConfigError(f'{name} must be {len(LINKS)} non-empty strings, got {value!r}')
    if len(set(value)) != len(value):
        raise ConfigError(f'{name} must be distinct, got {value!r}')
    return list(value)


def friction_values(name: str, value: Any, count: int) -> np.ndarray:
    """
    Check ``friction.<kind>`` (``name``): ``count`` finite numbers; return an array.

    Viscous and Coulomb coefficients must be >= 0; an offset has either sign.
    """
    values = numbers(name, value, count)
    if not name.endswith('.offset'):
        for i, v in enumerate(value):
            at_least(f'{name}[{i}]', v, 0.0, strict=False)
    return values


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
    optional = {f'friction.{kind}' for kind in OPTIONAL_FRICTION}
    missing = [name for name in ROBOT_PARAMETERS
               if name not in parameters and name not in optional]
    if missing:
        raise ConfigError(f'missing parameter {missing[0]!r}')
    checked: dict[str, Any] = {'joint_names': _joint_names(parameters['joint_names'])}
    checked['gravity'] = numbers('gravity', parameters['gravity'], 3)
    for kind in FRICTION_KINDS:
        name = f'friction.{kind}'
        value = parameters.get(name, [0.0] * len(LINKS))
        checked[name] = friction_values(name, value, len(LINKS))
    for link in LINKS:
        for key in ('length', 'com_distance'):
            name = f'{link}.{key}'
            checked[name] = at_least(name, parameters[name], 0.0, strict=False)
        checked[f'{link}.mass'] = at_least(f'{link}.mass', parameters[f'{link}.mass'],
                                           0.0, strict=True)
        checked[f'{link}.inertia'] = inertia_tensor(f'{link}.inertia',
                                                    parameters[f'{link}.inertia'])
    return checked


def chain_of(parameters: Mapping[str, Any]) -> SerialChain:
    """Build the PRR chain from parameters checked by :func:`validate_parameters`."""
    p = parameters
    return prr_chain(
        p['joint_names'], [p[f'{link}.length'] for link in LINKS],
        [p[f'{link}.com_distance'] for link in LINKS], [p[f'{link}.mass'] for link in LINKS],
        [p[f'{link}.inertia'] for link in LINKS], p['gravity'],
        *(p[f'friction.{kind}'] for kind in FRICTION_KINDS))
