"""Inverse dynamics of the PRR arm (and other serial chains) for ROS 2."""

from __future__ import annotations

import importlib
from typing import Any

#: The public names and the modules that define them, imported on first use so that
#: the executables' entry points (:mod:`.entry`) start with the standard library only.
_EXPORTS = {'ConfigError': '.core.model', 'RobotModel': '.core.model',
            'load_robot': '.core.model', 'Dynamics': '.core.rnea'}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(_EXPORTS[name], __name__), name)
