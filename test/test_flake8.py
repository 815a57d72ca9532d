# Copyright 2026 prr_dynamics_ros maintainers. Licensed under the Apache License 2.0.
"""ament_flake8 over the package, tests and benchmarks (as the ament_python template)."""

from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

REPO = Path(__file__).resolve().parent.parent
PATHS = [str(REPO / p) for p in ('prr_dynamics_ros', 'test', 'benchmarks', 'setup.py')]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=PATHS)
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)
