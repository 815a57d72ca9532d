"""``make demo``: the package's main job, end to end, on this machine."""

from __future__ import annotations

import sys

from .dynamics_table import main as table


def main() -> int:
    """Print the inverse-dynamics table along the report's test trajectory."""
    return table([])


if __name__ == '__main__':
    sys.exit(main())
