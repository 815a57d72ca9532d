"""
A tool's main, stopped by a signal while a library runs an ``exec`` of a string.

Run as ``python -m interrupt_in_exec TOOL ARGS...`` with the test directory and
the repository on ``PYTHONPATH``, and ``STOP_SIGNAL`` (``INT``, the default, or
``TERM``) in the environment.  The tool's work is replaced by what scipy's
``array_api_compat`` does while it is imported, ``exec('from numpy import *')``,
with the signal arriving during it: CPython marks a plain KeyboardInterrupt
that leaves such an ``exec`` as unhandled and, under ``python -m``, ends the
process by SIGINT at exit even though main handled it.  Where the work writes
an output (plot_dynamics' figure, repair_bag's bag), half of it is written
first, to its staged path.
"""

import os
import signal
import sys

from prr_dynamics_ros.tools import (compare_effort, excitation_trajectory, fleet,
                                    identify_dynamics, identify_friction, identify_payload,
                                    plot_dynamics, process_bag, repair_bag, symbolic)

SIGNAL = getattr(signal, 'SIG' + os.environ.get('STOP_SIGNAL', 'INT'))
LIBRARY = f'import os, time\nos.kill(os.getpid(), {int(SIGNAL)})\ntime.sleep(30)\n'


def interrupted_work(*args, **kwargs):
    exec(LIBRARY)


def half_written_figure(bag, output, *args, **kwargs):
    with open(output, 'wb') as stream:
        stream.write(b'\x89PNG half a figure')
    exec(LIBRARY)


def half_written_bag(source, output, *args, **kwargs):
    output.mkdir()
    (output / f'{output.name}.mcap').write_bytes(b'\x89MCAP0\r\n half a bag')
    exec(LIBRARY)


TOOLS = {
    'process_bag': (process_bag, [(process_bag, 'process'), (fleet, '_run')]),
    'plot_dynamics': (plot_dynamics, [(plot_dynamics, 'plot_bag')]),
    'compare_effort': (compare_effort, [(compare_effort, 'load_effort')]),
    'identify_friction': (identify_friction, [(identify_friction, 'identify')]),
    'identify_dynamics': (identify_dynamics, [(identify_dynamics, 'load_effort')]),
    'identify_payload': (identify_payload, [(identify_payload, 'identify')]),
    'symbolic': (symbolic, [(symbolic, 'derive')]),
    'excitation_trajectory': (excitation_trajectory, [(excitation_trajectory, 'plan')]),
    'repair_bag': (repair_bag, [(repair_bag, 'repair')]),
}
WRITERS = {'plot_bag': half_written_figure, 'repair': half_written_bag}

if __name__ == '__main__':
    tool, patches = TOOLS[sys.argv.pop(1)]
    for module, name in patches:
        setattr(module, name, WRITERS.get(name, interrupted_work))
    sys.exit(tool.main())
