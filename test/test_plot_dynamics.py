"""plot_dynamics: the report's per-joint graphs, checked on the figure object."""

from __future__ import annotations

from bag_tools import (JOINT_STATE, read_bag, REPO, run_tool, trajectory, trajectory_messages,
                       write_bag)
import numpy as np
from prr_dynamics_ros import load_robot, schema
from prr_dynamics_ros.io.bags import BagError
from prr_dynamics_ros.tools.plot_dynamics import envelope, main, plot_bag, read_dynamics
from prr_dynamics_ros.tools.bag_processing import process
import pytest
from rosbags.highlevel import AnyReader

#: The legend, in the schema's publishing order.
LABELS = ['torque τ', 'inertia B(q)q̈', 'Coriolis/centrifugal C(q, q̇)q̇', 'gravity G(q)']
TOPIC = {'torque τ': 'torque', 'gravity G(q)': 'gravity',
         'Coriolis/centrifugal C(q, q̇)q̇': 'coriolis', 'inertia B(q)q̈': 'inertia'}


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    """Return the input bag (2 s of the report trajectory) and its process_bag output."""
    root = tmp_path_factory.mktemp('plot')
    source = write_bag(root / 'in', 'mcap', {
        '/joint_states': (JOINT_STATE, trajectory_messages(trajectory(2.0)))})
    process(source, root / 'out', load_robot())
    return source, root / 'out'


def test_figure_has_a_panel_per_joint(tmp_path, bags):
    output = tmp_path / 'figure.png'
    figure = plot_bag(bags[1], output)
    data = output.read_bytes()
    assert len(data) > 10_000 and data[:8] == b'\x89PNG\r\n\x1a\n'
    assert len(figure.axes) == 3
    topics = read_bag(bags[1])
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                       for _, _, m in topics['/inverse_dynamics/torque']])
    for j, ax in enumerate(figure.axes):
        lines = ax.get_lines()
        assert [line.get_label() for line in lines] == LABELS
        for line in lines:
            topic = f'/inverse_dynamics/{TOPIC[line.get_label()]}'
            term = [m.effort[j] for _, _, m in topics[topic]]
            np.testing.assert_array_equal(line.get_ydata(), term)
            np.testing.assert_allclose(line.get_xdata(), (stamps - stamps[0]) * 1e-9)
        assert ax.get_title(loc='left') == f'joint {j + 1}: joint{j + 1}'
    assert [ax.get_ylabel() for ax in figure.axes] == ['[N]', '[N·m]', '[N·m]']
    assert figure.axes[-1].get_xlabel() == 'time [s]'
    assert 'torque' in figure.get_suptitle()
    assert [t.get_text() for t in figure.legends[0].get_texts()] == LABELS


def test_one_joint(bags):
    figure = plot_bag(bags[1], joint=2)
    assert len(figure.axes) == 1
    assert figure.axes[0].get_title(loc='left') == 'joint 2: joint2'
    with pytest.raises(ValueError, match='between 1 and 3'):
        plot_bag(bags[1], joint=4)


def _friction_config(tmp_path):
    config = tmp_path / 'friction.yaml'
    config.write_text((REPO / 'config' / 'prr.yaml').read_text().replace(
        'viscous: [0.0, 0.0, 0.0]', 'viscous: [1.0, 1.0, 1.0]'))
    return config


def test_friction_is_drawn_when_recorded(tmp_path, bags):
    config = tmp_path / 'friction.yaml'
    config.write_text((REPO / 'config' / 'prr.yaml').read_text().replace(
        'viscous: [0.0, 0.0, 0.0]', 'viscous: [1.0, 1.0, 1.0]'))
    process(bags[0], tmp_path / 'out', load_robot(config))
    figure = plot_bag(tmp_path / 'out', model=load_robot(config))
    assert [line.get_label() for line in figure.axes[0].get_lines()] == [*LABELS, 'friction']


def test_read_dynamics_series(bags):
    series = read_dynamics(bags[1])
    assert series.joint_names == ['joint1', 'joint2', 'joint3']
    assert sorted(series.terms) == ['coriolis', 'gravity', 'inertia', 'torque']
    t, torque = series.terms['torque']
    assert torque.shape == (2000, 3) and t[0] == 0.0 and abs(t[-1] - 1.999) < 1e-12


def test_envelope_keeps_every_peak():
    t = np.linspace(0.0, 1.0, 100_001)
    y = np.sin(40 * t)
    y[12_345], y[77_777] = 5.0, -7.0
    thin_t, thin_y = envelope(t, y, 2000)
    assert len(thin_t) == len(thin_y) == 2000
    assert thin_y.max() == 5.0 and thin_y.min() == -7.0
    assert np.all(np.diff(thin_t) >= 0)
    short_t, short_y = envelope(t[:10], y[:10], 2000)   # short lines are drawn as they are
    assert np.array_equal(short_t, t[:10]) and np.array_equal(short_y, y[:10])


@pytest.mark.parametrize('suffix, magic', [('.pdf', b'%PDF'), ('.svg', b'<?xml')])
def test_cli_formats(tmp_path, bags, capsys, suffix, magic):
    output = tmp_path / f'figure{suffix}'
    assert main([str(bags[1]), '--output', str(output), '--joint', '3']) == 0
    assert output.read_bytes().startswith(magic)
    assert capsys.readouterr().out.strip() == f'plot_dynamics: wrote {output}'
    assert sorted(p.name for p in tmp_path.iterdir()) == [output.name]


def test_cli_default_output(tmp_path, bags):
    import shutil
    bag = tmp_path / 'run1'
    shutil.copytree(bags[1], bag)
    result = run_tool('plot_dynamics', bag)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / 'run1_dynamics.png').stat().st_size > 10_000


@pytest.mark.parametrize('case, code, message', [
    ('missing', 1, 'does not exist'),
    ('no dynamics topics', 1, "topics there: /joint_states (sensor_msgs/msg/JointState)"),
    ('joint out of range', 2, 'between 1 and 3'),
    ('bad format', 2, 'must end in .png, .pdf, .svg'),
])
def test_cli_errors(tmp_path, bags, case, code, message):
    bag = {'missing': tmp_path / 'nowhere', 'no dynamics topics': bags[0]}.get(case, bags[1])
    output = tmp_path / ('figure.jpg' if case == 'bad format' else 'figure.png')
    args = ['--joint', '4'] if case == 'joint out of range' else []
    result = run_tool('plot_dynamics', bag, '--output', output, *args)
    assert result.returncode == code
    assert message in result.stderr and 'Traceback' not in result.stderr
    assert list(tmp_path.iterdir()) == []


def _copy_outputs(sources, destination, namespaces, extra=None):
    """
    Write a bag holding the topics of ``sources`` (paths) with ``/inverse_dynamics`` renamed.

    ``namespaces[i]`` replaces ``/inverse_dynamics`` in the topics of
    ``sources[i]``; ``extra`` maps a new topic to an existing one whose
    messages it repeats.  Raw bytes copied with rosbags.
    """
    topics = {}
    for source, namespace in zip(sources, namespaces):
        with AnyReader([source]) as reader:
            for connection, time, raw in reader.messages():
                name = connection.topic.replace('/inverse_dynamics', namespace, 1)
                topics.setdefault(name, (connection.msgtype, []))[1].append((time, bytes(raw)))
    for new, old in (extra or {}).items():
        topics[new] = topics[old]
    return write_bag(destination, 'mcap', topics)


def _efforts(bag, topic, joint):
    return [m.effort[joint] for _, _, m in read_bag(bag)[topic]]


def test_namespace_detected_when_the_bag_has_one_set_of_outputs(tmp_path, bags):
    """A recording of a node renamed with ``-r __node:=arm``: topics /arm/torque, ..."""
    bag = _copy_outputs([bags[1]], tmp_path / 'arm', ['/arm'])
    figure = plot_bag(bag)
    for j, ax in enumerate(figure.axes):
        assert [line.get_label() for line in ax.get_lines()] == LABELS
        torque = ax.get_lines()[0]
        np.testing.assert_array_equal(torque.get_ydata(), _efforts(bag, '/arm/torque', j))
    result = run_tool('plot_dynamics', bag, '--output', tmp_path / 'arm.png')
    assert result.returncode == 0, result.stderr
    assert (tmp_path / 'arm.png').stat().st_size > 10_000


def test_several_namespaces_need_the_option(tmp_path, bags):
    with_friction = tmp_path / 'friction_out'
    process(bags[0], with_friction, load_robot(_friction_config(tmp_path)))
    bag = _copy_outputs([bags[1], with_friction], tmp_path / 'two',
                        ['/inverse_dynamics', '/robot/arm'])
    with pytest.raises(BagError, match=r'/inverse_dynamics, /robot/arm.*--namespace'):
        plot_bag(bag)
    result = run_tool('plot_dynamics', bag, '--output', tmp_path / 'x.png')
    assert result.returncode == 1 and 'Traceback' not in result.stderr
    assert 'outputs under several namespaces: /inverse_dynamics, /robot/arm' in result.stderr
    assert not (tmp_path / 'x.png').exists()
    arm = plot_bag(bag, namespace='/robot/arm')
    assert [line.get_label() for line in arm.axes[0].get_lines()] == [*LABELS, 'friction']
    np.testing.assert_array_equal(arm.axes[1].get_lines()[-1].get_ydata(),
                                  _efforts(bag, '/robot/arm/friction', 1))
    default = plot_bag(bag, namespace='/inverse_dynamics')
    assert [line.get_label() for line in default.axes[0].get_lines()] == LABELS
    for namespace in ('/robot/arm', 'robot/arm/'):
        output = tmp_path / f'{len(namespace)}.svg'
        result = run_tool('plot_dynamics', bag, '--namespace', namespace, '--output', output)
        assert result.returncode == 0, result.stderr
        assert output.read_text().count('friction') >= 1
    result = run_tool('plot_dynamics', bag, '--namespace', '/nowhere', '--output', output)
    assert result.returncode == 1
    assert "topic '/nowhere/torque' is not in bag" in result.stderr


def test_terms_and_labels_come_from_the_schema(tmp_path, bags, monkeypatch):
    """A new output term needs only its schema entry (and the computation) to be drawn."""
    extra = schema.Term(name='jerk_term', label='jerk J(q)', description='a new term')
    monkeypatch.setattr(schema, 'TERMS', (*schema.TERMS, extra))
    bag = _copy_outputs([bags[1]], tmp_path / 'extra', ['/inverse_dynamics'],
                        {'/inverse_dynamics/jerk_term': '/inverse_dynamics/gravity'})
    figure = plot_bag(bag)
    lines = figure.axes[2].get_lines()
    assert [line.get_label() for line in lines] == [*LABELS, 'jerk J(q)']
    np.testing.assert_array_equal(lines[-1].get_ydata(),
                                  _efforts(bag, '/inverse_dynamics/jerk_term', 2))
    assert len({line.get_color() for line in lines}) == len(lines)
    assert [term.label for term in schema.TERMS[:4]] == LABELS
