"""The node's ROS-free pieces: float estimator, per-sample pipeline, CDR codecs, recorder."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from prr_dynamics_ros.core.dynamics.kinematics import wrench_torque
from prr_dynamics_ros.core.effort.external import ExternalTorqueStage
from prr_dynamics_ros.core.estimation.live import FloatBackwardDifference
from prr_dynamics_ros.core.live import LivePipeline, LiveSample
from prr_dynamics_ros.schema import Drop
from prr_dynamics_ros.core.estimation.offline import BackwardDifference
from prr_dynamics_ros.io.bag_writer import BagWriter, RecordingError
from prr_dynamics_ros.io.messages import JointStateDecoder, OutputEncoder
from prr_dynamics_ros.params.robot import load_robot

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
NAMES = ['joint1', 'joint2', 'joint3']


def uneven_stamps(count: int, seed: int = 1) -> list[int]:
    steps = np.random.default_rng(seed).integers(500_000, 1_500_000, count)
    return (1_700_000_000_000_000_000 + np.cumsum(steps)).tolist()


def test_backward_difference_exact_on_quadratics_with_uneven_steps():
    estimator = FloatBackwardDifference()
    stamps = uneven_stamps(20)
    t0 = stamps[0]
    a, b, c = np.array([1.0, -2.0, 0.5]), np.array([3.0, 0.1, -4.0]), np.array([-7.0, 2.0, 9.0])
    for i, stamp in enumerate(stamps):
        t = (stamp - t0) * 1e-9
        result = estimator.update(stamp, (a + b * t + c * t * t).tolist())
        if i < 2:
            assert result is None
        else:
            assert np.allclose(result, b + 2 * c * t, rtol=0, atol=1e-6)
    estimator.reset()
    assert estimator.update(stamps[-1] + 1000, [0.0, 0.0, 0.0]) is None


def test_float_estimator_matches_numpy_estimator_with_filter():
    stamps = uneven_stamps(200, seed=2)
    signal = np.random.default_rng(3).normal(size=(200, 4))
    fast = FloatBackwardDifference(cutoff=30.0)
    reference = BackwardDifference(cutoff=30.0)
    for stamp, x in zip(stamps, signal):
        got = fast.update(stamp, x.tolist())
        want = reference.update((stamp - stamps[0]) * 1e-9, x)  # float seconds, so relative
        assert (got is None) == (want is None)
        if got is not None:
            assert np.allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


def test_pipeline_warm_up_drops_and_restarts():
    model = load_robot()
    pipeline = LivePipeline(model, max_gap=0.01)
    step = 1_000_000
    q, qd = (0.1, 0.2, 0.3), (1.0, 2.0, 3.0)
    results = [pipeline.process(k * step, NAMES, q, qd) for k in range(1, 4)]
    assert results[:2] == [None, None] and isinstance(results[2], LiveSample)
    assert pipeline.process(4 * step, ['joint1', 'joint2'], q[:2], qd[:2]) == Drop.MISSING_JOINT
    assert pipeline.process(4 * step, NAMES, q[:2], qd) == Drop.MISMATCHED_LENGTHS
    assert pipeline.process(4 * step, NAMES, q, qd[:1]) == Drop.MISMATCHED_LENGTHS
    assert pipeline.process(4 * step, NAMES, (0.1, math.nan, 0.3), qd) == Drop.NOT_FINITE
    assert pipeline.process(4 * step, NAMES, q, (1.0, math.inf, 3.0)) == Drop.NOT_FINITE
    assert pipeline.process(3 * step, NAMES, q, qd) == Drop.NON_INCREASING_STAMP
    assert pipeline.process(2 * step, NAMES, q, qd) == Drop.NON_INCREASING_STAMP
    assert pipeline.process(4 * step, ['joint1', 'joint1', 'joint3'], q, qd) == \
        Drop.DUPLICATE_JOINT
    assert pipeline.process(4 * step, NAMES, q, (0.0, 1e200, 0.0)) == Drop.NOT_FINITE_RESULT
    assert {k: v for k, v in pipeline.dropped.items() if v} == {
        Drop.MISSING_JOINT: 1, Drop.DUPLICATE_JOINT: 1, Drop.MISMATCHED_LENGTHS: 2,
        Drop.NOT_FINITE: 2, Drop.NON_INCREASING_STAMP: 2, Drop.NOT_FINITE_RESULT: 1}
    # a gap longer than max_gap restarts: 2 more warm-up samples
    assert isinstance(pipeline.process(5 * step, NAMES, q, qd), LiveSample)
    stamps = [100 * step, 101 * step, 102 * step]
    assert [pipeline.process(s, NAMES, q, qd) is None for s in stamps] == [True, True, False]
    assert pipeline.restarts == 1
    # without velocities: 4 warm-up samples (q̇ from q, then q̈ from q̇); a switch restarts
    outputs = [pipeline.process((103 + k) * step, NAMES, q, ()) for k in range(5)]
    assert [o is None for o in outputs] == [True, True, True, True, False]
    assert pipeline.restarts == 2 and pipeline.warming == 2 + 2 + 4


def test_pipeline_permuted_and_extra_joints_leave_inputs_untouched():
    model = load_robot()
    pipeline = LivePipeline(model)
    names = ['extra', 'joint3', 'joint1', 'joint2']
    position, velocity = [math.nan, 0.3, 0.1, 0.2], [math.inf, 3.0, 1.0, 2.0]
    copies = (list(names), list(position), list(velocity))
    for k in range(3):
        result = pipeline.process((k + 1) * 1_000_000, names, position, velocity)
    assert (names, position, velocity) == copies  # same objects: NaN compares equal
    assert result.q == [0.1, 0.2, 0.3] and result.qd == [1.0, 2.0, 3.0]
    exact = model.inverse_dynamics(result.q, result.qd, result.qdd)
    assert np.allclose(result.terms['torque'], exact.torque, rtol=0, atol=1e-12)
    assert np.allclose(result.mass_matrix, exact.mass_matrix.ravel(), rtol=0, atol=1e-12)


@pytest.mark.parametrize('method', ['direct', 'observer'])
def test_pipeline_known_wrench_is_in_the_model_torque_before_the_external_torque(method):
    """
    Efforts that hold a known tool force F: with F given, τ_ext ≈ 0 and no collision.

    The report trajectory, exact; the efforts are τ_rnea − Jᵀ·[F; 0] (F on the
    tip link, in its frame).  Given the wrench, τ includes −Jᵀw (= the efforts)
    and τ_ext is zero; without it, τ_ext is Jᵀw (and the flag rises).
    """
    from bag_tools import trajectory

    model = load_robot()
    samples = trajectory(1.0)
    force = np.array([0.0, 80.0, -60.0])
    load = wrench_torque(model.chain, samples.q, force, np.zeros(3))
    effort = model.inverse_dynamics(samples.q, samples.qd, samples.qdd).torque - load
    got = {}
    for given in (True, False):
        stage = ExternalTorqueStage(model, 'total', method, thresholds=[5.0, 5.0, 5.0])
        pipeline = LivePipeline(model, external=stage)
        rows, flags = [], []
        for k, stamp in enumerate(samples.stamp_ns.tolist()):
            result = pipeline.process(stamp, NAMES, samples.q[k].tolist(),
                                      samples.qd[k].tolist(), effort[k].tolist(),
                                      (3, force, np.zeros(3)) if given else None)
            if result.__class__ is LiveSample:
                rows.append((k, result))
                flags.append(stage.colliding)
        got[given] = rows, flags
    rows, flags = got[True]
    scale = np.abs(load).max()
    tau = np.array([r.external for _, r in rows])
    assert np.abs(tau).max() <= 0.01 * scale, np.abs(tau).max(axis=0)
    assert not any(flags)
    for k, result in rows[::100]:
        np.testing.assert_allclose(result.wrench_torque, -load[k], rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(result.terms['torque'], effort[k], rtol=0,
                                   atol=1e-3 * scale)
    rows, flags = got[False]
    assert all(r.wrench_torque is None for _, r in rows)
    tau = np.array([r.external for _, r in rows])
    np.testing.assert_allclose(tau[-100:], load[[k for k, _ in rows[-100:]]], rtol=0,
                               atol=0.01 * scale)
    assert any(flags)


@pytest.mark.parametrize('n', [1, 3, 7])
@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'base', 'world_01'])
def test_output_encoder_bytes_equal_rosbags_serialiser(n, frame_id):
    names = [f'j{i}' + 'x' * i for i in range(n)]
    encoder = OutputEncoder(names, ['torque', 'gravity'])
    rng = np.random.default_rng(n)
    q, qd, torque, gravity = (rng.normal(size=n).tolist() for _ in range(4))
    mass = rng.normal(size=n * n).tolist()
    encoded = encoder.encode(-3, 999_999_999, frame_id, q, qd,
                             {'torque': torque, 'gravity': gravity}, mass)
    Header = TYPESTORE.types['std_msgs/msg/Header']
    Time = TYPESTORE.types['builtin_interfaces/msg/Time']
    for data, effort in zip(encoded[:2], (torque, gravity)):
        expected = TYPESTORE.types['sensor_msgs/msg/JointState'](
            header=Header(stamp=Time(sec=-3, nanosec=999_999_999), frame_id=frame_id),
            name=names, position=np.array(q), velocity=np.array(qd), effort=np.array(effort))
        assert data == bytes(TYPESTORE.serialize_cdr(expected, 'sensor_msgs/msg/JointState'))
        message = deserialize_message(data, JointState)
        assert list(message.effort) == effort and message.header.frame_id == frame_id
    matrix = deserialize_message(encoded[2], Float64MultiArray)
    assert [(d.label, d.size, d.stride) for d in matrix.layout.dim] == [('rows', n, n * n),
                                                                        ('cols', n, n)]
    assert matrix.layout.data_offset == 0 and list(matrix.data) == mass
    Float64MultiArray_ = TYPESTORE.types['std_msgs/msg/Float64MultiArray']
    Layout = TYPESTORE.types['std_msgs/msg/MultiArrayLayout']
    Dimension = TYPESTORE.types['std_msgs/msg/MultiArrayDimension']
    expected = Float64MultiArray_(layout=Layout(dim=[Dimension('rows', n, n * n),
                                                     Dimension('cols', n, n)], data_offset=0),
                                  data=np.array(mass))
    assert encoded[2] == bytes(TYPESTORE.serialize_cdr(expected,
                                                       'std_msgs/msg/Float64MultiArray'))


def test_joint_state_decoder_reads_rclpy_and_rosbags_bytes():
    """Both byte orders, trailing bytes (rclpy), layouts alternating through the cache."""
    decoder = JointStateDecoder()
    cases = [([], [], []), (['a'], [1.0], []), (['a'], [], [2.0, 3.0]),
             (NAMES, [0.1, 0.2, 0.3], [1.0, 2.0, 3.0]),
             ([f'joint_{i}' * i for i in range(1, 8)], list(range(7)), list(range(7, 14)))]
    for frame_id in ('', 'xyz', 'base'):
        for names, position, velocity in cases:
            message = JointState(name=names, position=[float(x) for x in position],
                                 velocity=[float(x) for x in velocity], effort=[5.0])
            message.header.frame_id = frame_id
            message.header.stamp.sec, message.header.stamp.nanosec = 17, 42
            types = TYPESTORE.types
            rosbags_message = types['sensor_msgs/msg/JointState'](
                header=types['std_msgs/msg/Header'](
                    stamp=types['builtin_interfaces/msg/Time'](sec=17, nanosec=42),
                    frame_id=frame_id),
                name=names, position=np.array(position, float),
                velocity=np.array(velocity, float), effort=np.array([5.0]))
            for data in (serialize_message(message),
                         bytes(TYPESTORE.serialize_cdr(rosbags_message,
                                                       'sensor_msgs/msg/JointState')),
                         bytes(TYPESTORE.serialize_cdr(rosbags_message,
                                                       'sensor_msgs/msg/JointState',
                                                       little_endian=False))):
                for _ in range(2):   # parsed, then from the cached layout
                    got = decoder.decode(data)
                    assert (got.sec, got.nanosec, got.frame_id, got.name) == (
                        17, 42, frame_id, names)
                    assert list(got.position) == position and list(got.velocity) == velocity


def test_joint_state_decoder_refuses_what_is_not_a_joint_state():
    """Every truncation of a message, bad encapsulations, bad strings: ValueError only."""
    types = TYPESTORE.types
    message = types['sensor_msgs/msg/JointState'](
        header=types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=1, nanosec=2), frame_id='base'),
        name=['joint1', 'joint2'], position=np.array([1.0, 2.0]),
        velocity=np.array([3.0, 4.0]), effort=np.array([5.0]))
    data = TYPESTORE.serialize_cdr(message, 'sensor_msgs/msg/JointState').tobytes()
    decoder = JointStateDecoder()
    assert decoder.decode(data).name == ['joint1', 'joint2']
    bad = [data[:size] for size in range(len(data))]
    bad += [b'\x00\x02' + data[2:], b'\x01\x01' + data[2:], b'']
    nul = data.index(b'base') + 4
    bad.append(data[:nul] + b'x' + data[nul + 1:])   # frame_id without its NUL
    bad.append(data[:nul - 4] + b'\xff\xfe\x00\x00' + data[nul:])   # not UTF-8
    for raw in bad:
        with pytest.raises(ValueError):
            decoder.decode(raw)
    assert decoder.decode(data).frame_id == 'base'


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_recorder_writes_decodable_bags_and_refuses_existing(tmp_path, storage):
    """The node's use of the bag writer: serialised messages one by one."""
    bag = tmp_path / 'bag'
    messages = []
    with BagWriter(bag, storage) as recorder:
        states = recorder.add_topic('/joint_states', 'sensor_msgs/msg/JointState', 10)
        matrices = recorder.add_topic('/mass_matrix', 'std_msgs/msg/Float64MultiArray', 10)
        for k, names in enumerate([[], ['a'], ['ab', 'c'], NAMES, [f'j{i}' for i in range(7)]]):
            message = JointState(name=names, position=[float(k)] * len(names))
            message.header.frame_id = 'f' * k
            recorder.write_serialized(states, serialize_message(message), 1000 + k)
            messages.append(message)
        encoded = OutputEncoder(NAMES, []).encode(0, 0, '', [0.0] * 3, [0.0] * 3, {},
                                                  np.eye(3).ravel().tolist())
        recorder.write_serialized(matrices, encoded[0], 2000)
        assert recorder.counts == {'/joint_states': 5, '/mass_matrix': 1}
    assert recorder.closed
    with Reader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {'/joint_states': 5,
                                                                     '/mass_matrix': 1}
        assert all(c.ext.offered_qos_profiles[0].depth == 10 for c in reader.connections)
        raws = [(data, c.msgtype, t) for c, t, data in reader.messages()]
    for (data, msgtype, timestamp), (message, k) in zip(raws, zip(messages, range(5))):
        got = deserialize_message(data, JointState)
        assert list(got.name) == list(message.name) and timestamp == 1000 + k
        assert got.header.frame_id == message.header.frame_id
    matrix = deserialize_message(raws[-1][0], Float64MultiArray)
    assert np.array_equal(np.reshape(matrix.data, (3, 3)), np.eye(3))
    with pytest.raises(RecordingError, match='exists'):
        BagWriter(bag, storage)
    with pytest.raises(RecordingError, match='storage'):
        BagWriter(tmp_path / 'other', 'zip')
    with pytest.raises(RecordingError, match='closed'):
        recorder.write_serialized(states, b'', 3000)
