"""
The package's layering, read from its sources: which module may import which.

Every import is found, at module level and inside functions alike, with the
standard library's parser; nothing is imported to check.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = 'prr_dynamics_ros'
#: Third-party packages of ROS, and the layers that may import them.
ROS_ONLY = ('rclpy', 'rcl_interfaces', 'sensor_msgs', 'std_msgs', 'geometry_msgs',
            'trajectory_msgs', 'std_srvs', 'diagnostic_msgs', 'builtin_interfaces')


def _modules() -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its own name)."""
    found = {}
    for path in sorted((REPO / PACKAGE).rglob('*.py')):
        parts = list(path.relative_to(REPO).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        found['.'.join(parts)] = path
    return found


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, str | None, int]]:
    """Return (module, imported name or None, line) of every import in a module."""
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, None, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - node.level + 1]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            found += [(module, alias.name, node.lineno) for alias in node.names]
    return found


def _edges() -> dict[str, set[str]]:
    """Return the package modules each module imports (an imported module counts as itself)."""
    edges = {}
    for name, path in MODULES.items():
        targets = set()
        for module, imported, _ in _imports(name, path):
            if not module.startswith(PACKAGE):
                continue
            full = f'{module}.{imported}' if imported else module
            targets.add(full if full in MODULES else module)
        edges[name] = targets - {name}
    return edges


def test_no_module_imports_one_that_imports_it_back():
    # Tarjan's strongly connected components: any of more than one module is a cycle.
    edges = _edges()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in edges.get(node, ()):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    assert not cycles, f'import cycles: {cycles}'


def test_no_module_imports_another_modules_private_names():
    private = [f'{MODULES[name].relative_to(REPO)}:{line}: {module}.{imported}'
               for name, path in MODULES.items()
               for module, imported, line in _imports(name, path)
               if imported and imported.startswith('_') and module.startswith(PACKAGE)]
    assert not private, private


@pytest.mark.parametrize('layer, forbidden', [
    ('core', (*ROS_ONLY, 'ament_index_python', 'yaml', 'rosbags', 'matplotlib',
              f'{PACKAGE}.io', f'{PACKAGE}.ros', f'{PACKAGE}.tools', f'{PACKAGE}.params')),
    ('params', (*ROS_ONLY, f'{PACKAGE}.io', f'{PACKAGE}.ros', f'{PACKAGE}.tools')),
    ('io', (*ROS_ONLY, f'{PACKAGE}.ros', f'{PACKAGE}.tools')),
    ('tools', ROS_ONLY),
])
def test_layers_import_only_what_is_below_them(layer, forbidden):
    wrong = [f'{MODULES[name].relative_to(REPO)}:{line}: {module}'
             for name, path in MODULES.items() if name.startswith(f'{PACKAGE}.{layer}')
             for module, _, line in _imports(name, path)
             if any(module == f or module.startswith(f + '.') for f in forbidden)]
    assert not wrong, wrong


def test_each_subpackage_says_what_it_offers():
    for name, path in MODULES.items():
        if path.name == '__init__.py':
            docstring = ast.get_docstring(ast.parse(path.read_text()))
            assert docstring and len(docstring.splitlines()) >= 3, name


def test_one_errors_module_in_the_core():
    defined = [f'{name}.{node.name}' for name, path in MODULES.items()
               if name.startswith(f'{PACKAGE}.core')
               for node in ast.walk(ast.parse(path.read_text()))
               if isinstance(node, ast.ClassDef) and node.name.endswith('Error')]
    assert defined and all(d.startswith(f'{PACKAGE}.core.errors.') for d in defined), defined
