"""
The executables' entry points: a stop signal during start-up ends the process cleanly.

Importing a tool or node (numpy, rclpy, scipy, the model) takes a few tenths
of a second, during which Python's default handlers would turn Ctrl-C into a
KeyboardInterrupt traceback and SIGTERM into an abrupt kill.  Each entry point
therefore records SIGINT/SIGTERM while it imports its module (this module
and the package's ``__init__`` import only the standard library), and if one
came, exits without starting: nodes with 0, as on a stop signal later, tools
with 130 (SIGINT) or 143 (SIGTERM) and one line saying that nothing was done.
Otherwise the handlers in place before are restored and the module's ``main``
runs, installing its own handling (:func:`run_frozen`).
"""

from __future__ import annotations

import gc
import importlib
import signal
import sys
from typing import Callable

#: Signals recorded during start-up.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def run_main(module: str, program: str, node: bool = False) -> int:
    """Import ``module`` with stop signals recorded, then return its ``main()``'s exit code."""
    received: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: received.append(signum))
                for sig in STOP_SIGNALS}
    try:
        main = importlib.import_module(module).main
    finally:
        if received:
            for sig in STOP_SIGNALS:  # the process is ending: later signals change nothing
                signal.signal(sig, signal.SIG_IGN)
        else:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if received:
        if node:
            return 0
        name = 'terminated' if received[0] == signal.SIGTERM else 'interrupted'
        print(f'{program}: {name} while starting; nothing done', file=sys.stderr)
        return 143 if received[0] == signal.SIGTERM else 130
    return run_frozen(main)


def run_frozen(main: Callable[[], int]) -> int:
    """
    Return ``main()``, with the collector's objects frozen before it and after it.

    ``gc.freeze()`` moves every object tracked so far to the collector's
    permanent generation, which no collection looks through again.  Before
    ``main``, those are the imports' (tens of thousands of functions, classes
    and dicts that live as long as the process): the full collections of the
    run skip them.  After ``main`` (returning or raising, e.g. ``--help``'s
    SystemExit), the interpreter's exit, which collects several times while it
    tears the modules down, has nothing to look through; about 0.1 s of a
    tool's start-to-exit.  Objects are still freed by their reference counts.
    The ``python -m`` forms of the tools call it too.
    """
    gc.freeze()
    try:
        return main()
    finally:
        gc.freeze()


def _entry(module: str, program: str, node: bool = False) -> Callable[[], int]:
    """Return the console-script function that runs ``module``'s main as ``program``."""
    def run() -> int:
        return run_main(module, program, node)
    run.__name__ = run.__qualname__ = program
    run.__doc__ = f'Run ``{program}`` (:mod:`{module}`).'
    return run


inverse_dynamics_node = _entry('prr_dynamics_ros.ros.node', 'inverse_dynamics_node', node=True)
trajectory_publisher = _entry('prr_dynamics_ros.ros.trajectory_publisher',
                              'trajectory_publisher', node=True)
process_bag = _entry('prr_dynamics_ros.tools.process_bag', 'process_bag')
plot_dynamics = _entry('prr_dynamics_ros.tools.plot_dynamics', 'plot_dynamics')
compare_effort = _entry('prr_dynamics_ros.tools.compare_effort', 'compare_effort')
identify_friction = _entry('prr_dynamics_ros.tools.identify_friction', 'identify_friction')
identify_dynamics = _entry('prr_dynamics_ros.tools.identify_dynamics', 'identify_dynamics')
identify_payload = _entry('prr_dynamics_ros.tools.identify_payload', 'identify_payload')
repair_bag = _entry('prr_dynamics_ros.tools.repair_bag', 'repair_bag')
dynamics_table = _entry('prr_dynamics_ros.tools.dynamics_table', 'dynamics_table')
symbolic = _entry('prr_dynamics_ros.tools.symbolic', 'symbolic')
excitation_trajectory = _entry('prr_dynamics_ros.tools.excitation_trajectory',
                               'excitation_trajectory')
