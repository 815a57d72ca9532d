# Copyright 2026 prr_dynamics_ros maintainers. Licensed under the Apache License 2.0.
"""ament_pep257 docstring checks over the package (as the ament_python template)."""

from pathlib import Path

from ament_pep257.main import main
import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=[str(REPO / 'prr_dynamics_ros'), str(REPO / 'test')])
    assert rc == 0, 'Found code style errors / warnings'
