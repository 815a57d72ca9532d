"""
The installed launch files: ``ros2 launch prr_dynamics_ros inverse_dynamics.launch.py`` / ``.xml``.

Both start the node with the installed params file by default, in a
namespace, recording, and with ``demo:=true`` the trajectory publisher, whose
samples come out of the node.  They run as ``ros2 launch`` subprocesses
(SIGINT to stop them, as a terminal's Ctrl-C) and are skipped where ros2cli
is absent; that they are installed is checked everywhere.
"""

from __future__ import annotations

import shutil
import signal
import sys
from pathlib import Path

from node_harness import Peer, Process
import pytest

from prr_dynamics_ros.params.files import PACKAGE

LAUNCH_FILES = ('inverse_dynamics.launch.py', 'inverse_dynamics.launch.xml')


def test_launch_files_installed(colcon_install):
    share = colcon_install.prefix / 'share' / PACKAGE / 'launch'
    assert sorted(p.name for p in share.iterdir()) == sorted(LAUNCH_FILES)


@pytest.mark.parametrize('launch_file', LAUNCH_FILES)
def test_ros2_launch_demo_in_namespace(colcon_install, context, processes, peers, tmp_path,
                                       launch_file):
    ros2 = Path(sys.executable).with_name('ros2')
    if not ros2.exists() and shutil.which('ros2') is None:
        pytest.skip('ros2 launch is not installed')
    pytest.importorskip('launch_ros')
    ros2 = ros2 if ros2.exists() else Path(shutil.which('ros2'))
    namespace = f'/launched_{launch_file.rsplit(".", 1)[1]}'
    env = {}
    if launch_file.endswith('.xml'):
        # The XML front end looks the 'launch' package up in the ament index.
        index = Path(sys.prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages'
        if not (index / 'launch').exists():
            pytest.skip('launch is not in an ament index here (the XML front end needs it)')
        env['AMENT_PREFIX_PATH'] = f'{colcon_install.env["AMENT_PREFIX_PATH"]}:{sys.prefix}'
    bag = tmp_path / 'bag'
    process = Process(colcon_install, str(ros2),
                      ['launch', PACKAGE, launch_file, 'demo:=true',
                       f'namespace:={namespace}', f'record_bag:={bag}'],
                      tmp_path / 'launch.log', group=True, env=env)
    processes.append(process)
    peer = Peer(context, f'{namespace}/joint_states_unused', f'{namespace}/inverse_dynamics')
    peers.append(peer)
    peer.spin_until(lambda: len(peer.received[peer.torque_topic]) >= 100
                    or process.popen.poll() is not None, 60, 'torques from the launched demo')
    assert process.popen.poll() is None, process.output()
    process.signal_group(signal.SIGINT)
    assert process.wait(30) == 0, process.output()
    output = process.output()
    assert 'Traceback' not in output and 'closed bag' in output, output
    assert (bag / 'metadata.yaml').is_file()
