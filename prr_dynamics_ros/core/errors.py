"""
The errors of the core, in one place.

Each says what is wrong with a caller's input in words a user can act on;
the tools print them as one line and exit non-zero, the node refuses the
parameter or logs one line.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A robot parameter is missing, unknown or has an invalid value."""


class UrdfError(ConfigError):
    """A URDF cannot be read, or does not describe a usable serial chain."""


class TrajectoryError(ValueError):
    """A trajectory that cannot be turned into feedforward torques: the reason in words."""


class CompileError(RuntimeError):
    """The C compiler failed, or ran out of time, on generated kernels."""


class UntrustedCacheError(RuntimeError):
    """The kernel cache, or a library in it, is not the current user's alone to write."""


class ExcitationError(ValueError):
    """No excitation trajectory within the given bounds determines every base parameter."""


class IdentificationError(ValueError):
    """A recording that cannot identify what was asked of it: the reason in words."""
