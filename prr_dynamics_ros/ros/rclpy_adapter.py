"""
The nodes' two uses of rclpy beyond its public API, each probed, each with a public fallback.

- **Overrides of undeclared parameters** (so that the node refuses unknown
  names): rclpy keeps the overrides rcl parsed from ``--ros-args`` in the
  private ``Node._parameter_overrides``.  Fallback: the ``-p``/``--param``
  and ``--params-file`` arguments read with rclpy's public
  :func:`rclpy.parameter.get_parameter_value` and
  :func:`rclpy.parameter.parameter_dict_from_yaml_file`.
- **The events executor**, ``rclpy.experimental.EventsExecutor`` (experimental,
  outside rclpy's API guarantees; the node uses its ``create_task`` and tells it
  from the wait-set executors with :func:`queues_events`).  Fallback:
  ``SingleThreadedExecutor``.

The probes run at import (the names exist) and at first use (the overrides
are a dict of Parameters keyed by their names; the events executor can be
made and takes the node).  Environment variable ``PRR_DYNAMICS_ROS_RCLPY=public`` (or
``public=True``) forces the fallbacks.  Nothing else in the package refers to
a private or experimental rclpy name.
"""

from __future__ import annotations

import os
import re
from typing import Any, Sequence

import yaml
from rcl_interfaces.msg import ParameterValue
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import (get_parameter_value, Parameter, parameter_dict_from_yaml_file,
                             parameter_value_to_python)

#: Set to ``public`` to run the public fallbacks only.
FORCE_PUBLIC = 'PRR_DYNAMICS_ROS_RCLPY'
_OVERRIDES = '_parameter_overrides'

try:
    from rclpy.experimental import EventsExecutor
except ImportError:  # an rclpy without it: the fallback runs
    EventsExecutor = None

#: Whether the private names exist in this rclpy (probed once, at import).
HAS_PRIVATE_OVERRIDES = _OVERRIDES in Node.__init__.__code__.co_names
HAS_EVENTS_EXECUTOR = callable(EventsExecutor)  # a factory of a C++ executor
#: The ``--ros-args`` flags that take an argument (the others stand alone).
_WITH_ARGUMENT = {'-p', '--param', '-r', '--remap', '--params-file', '--log-level',
                  '--log-config-file', '-e', '--enclave', '--log-file-name'}


def forced_public() -> bool:
    """Whether the environment forces the public fallbacks."""
    return os.environ.get(FORCE_PUBLIC, '') == 'public'


def undeclared_overrides(node: Node, arguments: Sequence[str], public: bool = False
                         ) -> tuple[dict[str, Any], str]:
    """
    Return the overrides given to ``node`` for names it has not declared, and how they were read.

    ``arguments`` are the process's arguments (as given to ``rclpy.init``),
    read by the fallback.  Values are plain Python (None for an empty list
    from rcl, which carries no type).
    """
    overrides = getattr(node, _OVERRIDES, None) if HAS_PRIVATE_OVERRIDES else None
    if not (public or forced_public()) and isinstance(overrides, dict) and all(
            isinstance(p, Parameter) and p.name == name for name, p in overrides.items()):
        values = {name: p.value for name, p in overrides.items()}
        path = 'parameter overrides from rclpy Node._parameter_overrides'
    else:
        values = overrides_from_arguments(arguments, node.get_fully_qualified_name())
        path = 'parameter overrides parsed from --ros-args (public fallback)'
    return {name: value for name, value in values.items() if not node.has_parameter(name)}, path


def overrides_from_arguments(arguments: Sequence[str], node: str) -> dict[str, Any]:
    """
    Read the overrides for the node of fully qualified name ``node`` from ``arguments``.

    ``-p [node:]name:=value`` and ``--params-file FILE`` of every
    ``--ros-args`` section, later ones winning, as rcl applies them.
    """
    values: dict[str, Any] = {}
    for flag, argument in _ros_arguments(arguments):
        if flag in ('-p', '--param'):
            name, _, text = argument.partition(':=')
            owner, colon, name = name.rpartition(':')
            if not colon or _node_pattern(owner).fullmatch(node):
                values[name] = _as_rcl(get_parameter_value(text))
        elif flag == '--params-file':
            values.update(_params_file(argument, node))
    return values


def _ros_arguments(arguments: Sequence[str]) -> list[tuple[str, str]]:
    """Return the (flag, argument) pairs of the ``--ros-args`` sections (up to ``--``)."""
    pairs, inside, tokens = [], False, iter(arguments)
    for token in tokens:
        if token == '--ros-args':
            inside = True
        elif token == '--':
            inside = False
        elif inside and token in _WITH_ARGUMENT:
            pairs.append((token, next(tokens, '')))
    return pairs


def _node_pattern(key: str) -> re.Pattern:
    """Compile an rcl node name pattern (``*``: one token, ``**``: any number of them)."""
    parts = []
    for token in key.strip('/').split('/'):
        if token == '**':
            parts.append('(?:/[^/]+)*')
        else:
            parts.append('/' + re.escape(token).replace(r'\*', '[^/]*'))
    return re.compile(''.join(parts))


def _params_file(path: str, node: str) -> dict[str, Any]:
    """Read the overrides of ``node`` from a ROS parameters file (matching sections, in order)."""
    with open(path, encoding='utf-8') as stream:
        sections = yaml.safe_load(stream) or {}
    values: dict[str, Any] = {}
    for key in sections:
        if _node_pattern(key).fullmatch(node):
            for name, message in parameter_dict_from_yaml_file(path, target_nodes=[key]).items():
                values[name] = _as_rcl(message.value)
    return values


def _as_rcl(value: ParameterValue) -> Any:
    """Return the value as Python, an empty list as None (rcl gives it no type)."""
    python = parameter_value_to_python(value)
    return None if python == [] else python


def queues_events(executor: Any) -> bool:
    """
    Whether ``executor`` queues an event per arriving message, without bound (the EventsExecutor).

    rclpy's wait-set executors (subclasses of :class:`rclpy.executors.Executor`)
    take a message only when they run its callback; the EventsExecutor, a C++
    object that only looks like one, does not.
    """
    return not isinstance(executor, Executor)


def make_executor(node: Node, name: str, public: bool = False) -> tuple[Executor, str]:
    """
    Return executor ``name`` (``events`` or ``single_threaded``) holding ``node``, and which runs.

    ``events`` is rclpy's EventsExecutor if it can be made and take the
    node; SingleThreadedExecutor otherwise.
    """
    if name == 'events' and HAS_EVENTS_EXECUTOR and not (public or forced_public()):
        try:
            executor = EventsExecutor(context=node.context)
            executor.add_node(node)
        except (RuntimeError, TypeError, AttributeError) as error:
            failure = f' (public fallback for events: {error})'
        else:
            return executor, 'executor rclpy.experimental.EventsExecutor'
    else:
        failure = ' (public fallback for events)' if name == 'events' else ''
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    return executor, f'executor SingleThreadedExecutor{failure}'
