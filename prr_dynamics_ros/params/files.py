"""
ROS 2 params files, and the files of this package: the source checkout's or the installed ones.

Parameters come from a ROS 2 params file (``config/prr.yaml``) in the form
``inverse_dynamics: ros__parameters: {...}``; nested keys are flattened to
the dotted names ROS uses (``link2.mass``), so the node and the offline tools
read the same file and report the same names.  An installed package finds
its files through the ament index (``ament_index_python``).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, Mapping

import yaml

from ..core.errors import ConfigError

PACKAGE = 'prr_dynamics_ros'
NODE_NAME = 'inverse_dynamics'


@functools.cache
def source_checkout() -> Path | None:
    """
    Return the repository root if this module runs from a source checkout, else None.

    A source checkout has the package's ``package.xml`` two levels above the
    directory of this module (``<repository>/prr_dynamics_ros/params/``); an
    installed copy (site-packages) has not.
    """
    root = Path(__file__).resolve().parents[2]
    try:
        manifest = (root / 'package.xml').read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError):
        return None
    return root if f'<name>{PACKAGE}</name>' in manifest else None


def share_directory(package: str) -> Path:
    """
    Return the share directory of the installed ROS package ``package`` (the ament index).

    Raises :class:`LookupError` naming what is missing when the package is not
    in the index (``AMENT_PREFIX_PATH``), or ament_index_python is not installed.
    """
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        raise LookupError('ament_index_python is not installed') from None
    try:
        return Path(get_package_share_directory(package))
    except (LookupError, OSError, ValueError) as error:
        reason = error.args[0] if error.args else error
        raise LookupError(str(reason)) from None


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
            root = share_directory(PACKAGE)
        except LookupError as error:
            raise ConfigError(
                f'cannot find {relative}: {PACKAGE!r} is not in the ament index ({error}; '
                f'is the install\'s setup.bash sourced?), and {Path(__file__).parents[1]} '
                f'is not in a source checkout') from None
    path = root / relative
    if not path.is_file():
        raise ConfigError(f'cannot find {relative}: there is no {path}')
    return path


def default_config_path() -> Path:
    """Return ``config/prr.yaml`` of this package (see :func:`package_file`)."""
    return package_file('config/prr.yaml')


def package_defaults() -> dict[str, Any]:
    """Return the parameters of ``config/prr.yaml`` (read once per process; a new dict)."""
    return dict(_package_defaults(default_config_path()))


@functools.lru_cache(maxsize=4)
def _package_defaults(path: Path) -> dict[str, Any]:
    return read_parameters(path)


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
