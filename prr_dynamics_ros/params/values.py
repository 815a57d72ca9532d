"""
Checks of parameter values: one function per kind of value, each raising :class:`ConfigError`.

Every message names the parameter and the value it got, so that the node's
refusal and the tools' one-line error say what to fix.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.errors import ConfigError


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


def at_most(name: str, value: float, high: float) -> float:
    """Check that the number ``value`` of parameter ``name`` is <= ``high``; return it."""
    if value > high:
        raise ConfigError(f'{name} must be <= {high:g}, got {value!r}')
    return value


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
