"""
process_bag's main, interrupted while a library runs an ``exec`` of a string.

Run as ``python -m interrupt_in_exec BAG OUT [options]`` (the test directory and
the repository on ``PYTHONPATH``).  The work inside main is replaced by what
scipy's ``array_api_compat`` does while it is imported, ``exec('from numpy import
*')``, with a SIGINT arriving during it: CPython marks a KeyboardInterrupt that
leaves such an ``exec`` as unhandled and, under ``python -m``, ends the process
by SIGINT at exit even though main handled it.  Both forms of the command are
covered: one bag (``process``) and many (``--output-dir``, the fleet's runner).
"""

import sys

from prr_dynamics_ros.tools import fleet, process_bag

LIBRARY = 'import os, signal, time\nos.kill(os.getpid(), signal.SIGINT)\ntime.sleep(30)\n'


def interrupted_work(*args, **kwargs):
    exec(LIBRARY)


process_bag.process = interrupted_work
fleet._run = interrupted_work

if __name__ == '__main__':
    sys.exit(process_bag.main())
