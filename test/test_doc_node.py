"""
doc/node.md against the node: its parameter table, and what a running node advertises.

The table between the markers must be the one generated from the node's
declarations (:mod:`prr_dynamics_ros.ros.parameter_table`).  The installed
node, started once for the module with its defaults, is asked over DDS for
its parameters (rclpy's ListParameters service), its topics and its
services (the ROS graph, from a client node): each must be documented, and
each documented parameter must exist.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

from node_harness import call, Process
import pytest
import rclpy
from rcl_interfaces.srv import ListParameters
from rclpy.executors import SingleThreadedExecutor

from prr_dynamics_ros import schema
from prr_dynamics_ros.ros import parameter_table

PAGE = Path(__file__).resolve().parent.parent / 'doc' / 'node.md'
NODE = 'inverse_dynamics'
#: Where the node's private names live with the default node name and namespace.
PRIVATE = f'/{NODE}/'


def _page() -> str:
    return PAGE.read_text(encoding='utf-8')


def _documented_parameters() -> list[str]:
    """Return the parameter names of the table in doc/node.md (its rows' first cells)."""
    return re.findall(r'^\| `([^`]+)` \|', parameter_table.embedded(_page()), re.MULTILINE)


def test_parameter_table_is_the_generated_one():
    assert parameter_table.embedded(_page()) == parameter_table.block(), (
        f'the parameter table of {PAGE} is not the one the node declares: regenerate it '
        f'with {parameter_table.COMMAND}')


def test_table_check_fails_on_a_changed_page(tmp_path):
    page = tmp_path / 'node.md'
    page.write_text(_page().replace('| `max_gap` |', '| `max_gaps` |'), encoding='utf-8')
    assert parameter_table.main(['--check', str(page)]) == 1
    assert parameter_table.main(['--write', str(page)]) == 0
    assert page.read_text(encoding='utf-8') == _page()
    assert parameter_table.main(['--check', str(page)]) == 0


def test_every_drop_reason_is_documented():
    page = _page()
    missing = [d.reason for d in schema.DROP_REASONS if f'| `{d.reason}` |' not in page]
    assert not missing, f'drop reasons of schema.Drop not in the table of {PAGE}: {missing}'


@dataclass(frozen=True)
class Advertised:
    """What the running node offers: parameter names, and (name, types) of topics, services."""

    parameters: list[str]
    topics: list[tuple[str, list[str]]]
    services: list[tuple[str, list[str]]]


def _graph(client, condition, timeout: float, executor) -> tuple[list, list]:
    """Return the node's topics and services once ``condition`` holds and they stay 1 s."""
    deadline = time.monotonic() + timeout
    last, since = None, time.monotonic()
    while True:
        executor.spin_once(timeout_sec=0.05)
        try:
            topics = sorted(
                client.get_publisher_names_and_types_by_node(NODE, '/')
                + client.get_subscriber_names_and_types_by_node(NODE, '/'))
            services = sorted(client.get_service_names_and_types_by_node(NODE, '/'))
        except Exception:  # noqa: BLE001 - the node is not discovered yet
            topics, services = [], []
        now = time.monotonic()
        if (topics, services) != last:
            last, since = (topics, services), now
        elif condition(topics, services) and now - since > 1.0:
            return topics, services
        if now > deadline:
            raise AssertionError(f'the node\'s graph did not settle: {last}')


@pytest.fixture(scope='module')
def advertised(colcon_install, context, tmp_path_factory) -> Advertised:
    """Start the installed node with its defaults; ask it what it offers; stop it."""
    log = tmp_path_factory.mktemp('doc_node') / 'node.log'
    node = Process(colcon_install, 'inverse_dynamics_node', [], log)
    client = rclpy.create_node(f'doc_node_client_{os.getpid()}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(client)
    try:
        service = client.create_client(ListParameters, f'/{NODE}/list_parameters')
        deadline = time.monotonic() + 60
        while not service.service_is_ready():
            assert node.popen.poll() is None, node.output()
            assert time.monotonic() < deadline, 'no list_parameters service: ' + node.output()
            executor.spin_once(timeout_sec=0.05)
        names = sorted(call(service, executor, ListParameters.Request()).result.names)

        def complete(topics, services) -> bool:   # the input is subscribed last
            return (f'/{NODE}/estimate_payload' in dict(services)
                    and '/joint_states' in dict(topics))

        topics, services = _graph(client, complete, 30, executor)
    finally:
        executor.shutdown()
        client.destroy_node()
        code = node.stop()
    assert code == 0, node.output()
    return Advertised(names, topics, services)


def _named(name: str, page: str) -> bool:
    """Tell whether ``name`` is in the page as itself, relative, or under ``~/``."""
    forms = [name, name.lstrip('/')]
    if name.startswith(PRIVATE):
        forms.append('~/' + name[len(PRIVATE):])
    return any(f'`{form}`' in page for form in forms)


def test_every_parameter_of_the_running_node_is_documented(advertised):
    documented = _documented_parameters()
    undocumented = sorted(set(advertised.parameters) - set(documented))
    assert not undocumented, f'parameters of the running node not in the table of {PAGE}: ' \
        f'{undocumented}'
    absent = sorted(set(documented) - set(advertised.parameters))
    assert not absent, f'parameters in the table of {PAGE} that the running node lacks: {absent}'
    assert len(documented) == len(set(documented)), 'a parameter documented twice'


def test_every_topic_and_service_of_the_running_node_is_documented(advertised):
    page = _page()
    missing = [f'{name} ({", ".join(types)})'
               for name, types in (*advertised.topics, *advertised.services)
               if not _named(name, page) or not all(f'`{t}`' in page for t in types)]
    assert not missing, f'not in {PAGE}: {missing}'
    names = dict(advertised.topics)
    for topic in ('/inverse_dynamics/torque', '/inverse_dynamics/mass_matrix', '/diagnostics',
                  '/inverse_dynamics/external_torque', '/inverse_dynamics/tool_wrench'):
        assert topic in names, f'{topic} not advertised: the test looks at the wrong graph'
