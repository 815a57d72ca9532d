"""The offline tools on a URDF robot (--urdf): a UR5 bag through process_bag and plot_dynamics."""

import numpy as np
import pytest

from bag_tools import JOINT_STATE, joint_state, read_bag, run_tool, serialize, stamp_ns, write_bag
from prr_dynamics_ros.params.robot import load_urdf
from urdf_oracle import UR5

RATE = 1000.0


@pytest.fixture(scope='module')
def ur5_bag(tmp_path_factory):
    """Return a 1 s, 1 kHz bag of a smooth UR5 motion (joints reversed) and its samples."""
    model = load_urdf(UR5)
    t = np.arange(int(RATE)) / RATE
    phase = np.arange(model.dof)
    q = 0.5 * np.sin(t[:, None] * (1 + phase) + phase)
    qd = 0.5 * (1 + phase) * np.cos(t[:, None] * (1 + phase) + phase)
    names = model.joint_names[::-1]
    stamps = (10**9 + np.round(t * 1e9)).astype(np.int64)
    messages = [(int(s), serialize(joint_state(int(s), names, qi[::-1], qdi[::-1])))
                for s, qi, qdi in zip(stamps, q, qd)]
    path = write_bag(tmp_path_factory.mktemp('ur5') / 'in', 'mcap',
                     {'/joint_states': (JOINT_STATE, messages)})
    return path, model, q, stamps


def test_process_bag_with_urdf(tmp_path, ur5_bag):
    source, model, q, stamps = ur5_bag
    output = tmp_path / 'out'
    result = run_tool('process_bag', source, output, '--urdf', UR5, '--quiet',
                      '--plot', tmp_path / 'ur5.png')
    assert result.returncode == 0, result.stderr
    topics = read_bag(output)
    gravity = topics['/inverse_dynamics/gravity']
    mass = topics['/inverse_dynamics/mass_matrix']
    assert len(gravity) == len(mass) == len(q)
    assert [stamp_ns(m) for _, _, m in gravity] == stamps.tolist()
    assert list(gravity[0][2].name) == model.joint_names
    expected = model.inverse_dynamics(q, np.zeros_like(q), np.zeros_like(q))
    np.testing.assert_allclose([m.effort for _, _, m in gravity], expected.gravity,
                               rtol=0, atol=1e-9)
    dims = mass[0][2].layout.dim
    assert [(d.label, d.size, d.stride) for d in dims] == [('rows', 6, 36), ('cols', 6, 6)]
    np.testing.assert_allclose([m.data.reshape(6, 6) for _, _, m in mass], expected.mass_matrix,
                               rtol=0, atol=1e-9)
    assert (tmp_path / 'ur5.png').stat().st_size > 0


def test_plot_dynamics_with_urdf_has_one_panel_per_joint(tmp_path, ur5_bag):
    from prr_dynamics_ros.tools.plot_dynamics import plot_bag

    source, model, _, _ = ur5_bag
    run_tool('process_bag', source, tmp_path / 'out', '--urdf', UR5, '--quiet')
    figure = plot_bag(tmp_path / 'out', model=model)
    assert len(figure.axes) == 6
    assert all('N·m' in axis.get_ylabel() for axis in figure.axes)
    result = run_tool('plot_dynamics', tmp_path / 'out', '--urdf', UR5, '--output',
                      tmp_path / 'ur5.svg')
    assert result.returncode == 0, result.stderr
    assert (tmp_path / 'ur5.svg').read_bytes().lstrip().startswith(b'<?xml')


@pytest.mark.parametrize('args, message', [
    (['--gravity', '0', '0', '-9.81'], '--gravity applies to --urdf robots only'),
    (['--tip-link', 'tool0'], '--tip-link applies to --urdf robots only'),
    (['--urdf', 'missing.urdf'], 'missing.urdf'),
    (['--urdf', str(UR5), '--tip-link', 'nowhere'], 'nowhere'),
])
def test_bad_robot_options(tmp_path, ur5_bag, args, message):
    source = ur5_bag[0]
    result = run_tool('process_bag', source, tmp_path / 'out', *args)
    assert result.returncode == 2
    assert message in result.stderr and 'Traceback' not in result.stderr
    assert not (tmp_path / 'out').exists()


def test_config_and_urdf_are_exclusive(tmp_path, ur5_bag):
    result = run_tool('process_bag', ur5_bag[0], tmp_path / 'out', '--urdf', UR5,
                      '--config', 'config/prr.yaml')
    assert result.returncode == 2 and 'not allowed with argument' in result.stderr
