"""
Inverse dynamics of serial robot arms for ROS 2: live, offline, and their identification.

The public names below are imported on first use; the layers are ``core``
(ROS-free algorithms), ``params`` (params files and the robot they
describe), ``io`` (bags, messages), ``ros`` (the nodes) and ``tools`` (the
command-line programs).  doc/architecture.md describes them.
"""

from __future__ import annotations

import importlib
from typing import Any

#: The public names and the modules that define them, imported on first use so that
#: the executables' entry points (:mod:`.entry`) start with the standard library only.
_EXPORTS = {'ConfigError': '.core.errors', 'UrdfError': '.core.errors',
            'RobotModel': '.core.model', 'Dynamics': '.core.dynamics.kernels',
            'load_robot': '.params.robot', 'load_urdf': '.params.robot'}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(_EXPORTS[name], __name__), name)
