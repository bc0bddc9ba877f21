"""The hand-written CDR paths (bulk JointState decode, per-step encoders) and the library
path (mcap_ros2 through the bag's schema), checked against rclpy."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backhoe_dob.bag.cdr import (
    decode_joint_state,
    decode_joint_states,
    encode_clock,
    encode_joint_state,
    encode_wrench_stamped,
)
from backhoe_dob.bag.reader import open_bag
from backhoe_dob.bag.schemas import SUITE_MSGTYPES, BagError
from backhoe_dob.bag.writer import BagWriter

rclpy_serialization = pytest.importorskip('rclpy.serialization')
NAMES = ['swing', 'boom', 'arm', 'bucket']
TEXT = st.characters(blacklist_characters='\x00',  # C strings end at NUL
                     blacklist_categories=('Cs',))  # lone surrogates are not UTF-8


def rclpy_messages() -> dict[str, object]:
    """One filled-in rclpy message of every suite type."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import InertiaStamped, TwistStamped, WrenchStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    js = JointState()
    js.header.stamp.sec, js.header.stamp.nanosec, js.header.frame_id = 5, 7, 'base_link'
    js.name = NAMES
    js.position, js.velocity = [0.1, -0.2, 0.3, 1e-9], [1.0, 2.0, 3.0, 4.0]
    jt = JointTrajectory()
    jt.header.frame_id, jt.joint_names = 'b', ['a', 'bcd']
    p = JointTrajectoryPoint(positions=[1.0, 2.0], velocities=[0.5, 0.25])
    p.time_from_start.sec, p.time_from_start.nanosec = 3, 500
    jt.points = [p, JointTrajectoryPoint()]
    ws = WrenchStamped()
    ws.header.frame_id, ws.wrench.force.x, ws.wrench.torque.z = 'bucket', 3.5, -1.0
    ts = TwistStamped()
    ts.header.stamp.sec, ts.twist.linear.y = -3, 2.0
    ck = Clock()
    ck.clock.sec, ck.clock.nanosec = 12, 999_999_999
    status = DiagnosticStatus(level=b'\x02', name='observer', message='ok', hardware_id='x1')
    status.values = [KeyValue(key='k', value='v'), KeyValue(key='', value='é')]
    da = DiagnosticArray(status=[status, DiagnosticStatus()])
    ia = InertiaStamped()
    ia.header.frame_id, ia.inertia.m, ia.inertia.com.z, ia.inertia.iyy = 'bucket_link', 130.0, \
        0.12, 2.2
    return {
        'sensor_msgs/msg/JointState': js, 'trajectory_msgs/msg/JointTrajectory': jt,
        'geometry_msgs/msg/WrenchStamped': ws, 'geometry_msgs/msg/TwistStamped': ts,
        'rosgraph_msgs/msg/Clock': ck, 'diagnostic_msgs/msg/DiagnosticArray': da,
        'std_msgs/msg/String': String(data='hé'), 'geometry_msgs/msg/InertiaStamped': ia,
    }


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_write_message_and_decode_agree_with_rclpy_both_ways(msgtype, tmp_path):
    # the library path (mcap_ros2's encoder and decoder from the recorded schema) for every
    # suite type: rclpy reads what write_message encodes from an rclpy message, and what
    # rclpy serializes decodes back to it
    msg = rclpy_messages()[msgtype]
    raw = rclpy_serialization.serialize_message(msg)
    with BagWriter(tmp_path / 'b') as bag:
        bag.add_topic('/t', msgtype)
        bag.write_message('/t', msg, 1)
        bag.write('/t', raw, 2)
    with open_bag(tmp_path / 'b') as bag:
        (_, _, _, mine), (_, _, _, theirs) = bag.messages()
        assert rclpy_serialization.deserialize_message(mine, type(msg)) == msg
        decoded = bag.decode(msgtype, theirs)
    assert from_decoded(decoded) == from_rclpy(msg)


def from_decoded(obj):
    """An mcap_ros2 message as nested dicts and lists."""
    if hasattr(obj, '__slots__'):
        return {k: from_decoded(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, (list, tuple)) or type(obj).__name__ == 'array':
        return [from_decoded(v) for v in obj]
    return obj


def from_rclpy(msg):
    if hasattr(msg, 'get_fields_and_field_types'):
        return {k: from_rclpy(getattr(msg, k)) for k in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or type(msg).__name__ in ('array', 'ndarray'):
        return [from_rclpy(v) for v in msg]
    if isinstance(msg, bytes) and len(msg) == 1:
        return msg[0]  # a byte field: rclpy gives b'\x02', the decoder 2
    return msg


@pytest.mark.parametrize('encode, msgtype, fill', [
    (lambda: encode_wrench_stamped(3_000_000_007, (1.5, -2.0, 3.25), (0.5, 0.0, -1.0),
                                   frame_id='base_link'),
     'geometry_msgs/msg/WrenchStamped',
     lambda m: (setattr(m.header.stamp, 'sec', 3), setattr(m.header.stamp, 'nanosec', 7),
                setattr(m.header, 'frame_id', 'base_link'),
                setattr(m.wrench.force, 'x', 1.5), setattr(m.wrench.force, 'y', -2.0),
                setattr(m.wrench.force, 'z', 3.25), setattr(m.wrench.torque, 'x', 0.5),
                setattr(m.wrench.torque, 'z', -1.0))),
    (lambda: encode_wrench_stamped(12, (1.0, 2.0, 3.0)), 'geometry_msgs/msg/WrenchStamped',
     lambda m: (setattr(m.header.stamp, 'nanosec', 12), setattr(m.wrench.force, 'x', 1.0),
                setattr(m.wrench.force, 'y', 2.0), setattr(m.wrench.force, 'z', 3.0))),
    (lambda: encode_clock(12_999_999_999), 'rosgraph_msgs/msg/Clock',
     lambda m: (setattr(m.clock, 'sec', 12), setattr(m.clock, 'nanosec', 999_999_999))),
])
def test_the_per_step_encoders_read_back_equal_in_rclpy(encode, msgtype, fill):
    # (not byte for byte: rmw_fastrtps leaves padding uninitialised, ours is zero)
    cls = type(rclpy_messages()[msgtype])
    msg = cls()
    fill(msg)
    assert rclpy_serialization.deserialize_message(encode(), cls) == msg


def test_write_message_fills_missing_fields_and_takes_numpy_arrays(tmp_path):
    from sensor_msgs.msg import JointState

    with BagWriter(tmp_path / 'b') as bag:
        bag.add_topic('/j', 'sensor_msgs/msg/JointState')
        bag.write_message('/j', {'name': ['a'], 'effort': np.array([2.5])}, 1)
    with open_bag(tmp_path / 'b') as bag:
        (_, _, _, data), = bag.messages()
    msg = rclpy_serialization.deserialize_message(data, JointState)
    assert msg.header.frame_id == '' and list(msg.position) == [] and list(msg.effort) == [2.5]


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_decoding_cut_cdr_raises_bag_error_below_the_message_length(msgtype, tmp_path):
    # Fast DDS may append spare bytes after the last field: a prefix that still holds the
    # whole message decodes the same; every shorter one is a BagError, nothing else
    data = rclpy_serialization.serialize_message(rclpy_messages()[msgtype])
    with BagWriter(tmp_path / 'b') as bag:
        bag.add_topic('/t', msgtype)
    with open_bag(tmp_path / 'b') as bag:
        full = from_decoded(bag.decode(msgtype, data))
        outcomes = []
        for cut in range(len(data)):
            try:
                outcomes.append(from_decoded(bag.decode(msgtype, data[:cut])) == full)
            except BagError:
                outcomes.append(False)
    first = outcomes.index(True) if True in outcomes else len(data)
    assert all(outcomes[first:]) and not any(outcomes[:first])
    assert first >= len(data) - 32  # what rmw_fastrtps appends is a few words at most


def test_strings_that_are_not_unicode_raise_bag_error(tmp_path):
    with pytest.raises(BagError, match='cannot be encoded as UTF-8'):
        encode_joint_state(0, ['\ud800'])
    with BagWriter(tmp_path / 'b') as bag, pytest.raises(BagError, match='cannot encode'):
        bag.add_topic('/s', 'std_msgs/msg/String')
        bag.write_message('/s', {'data': '\udcff'}, 0)


def test_non_little_endian_cdr_is_rejected(tmp_path):
    data = bytearray(encode_joint_state(0, ['a'], [1.0]))
    data[1] = 0x00  # CDR big endian
    with pytest.raises(BagError, match='encapsulation 0x0000'):
        decode_joint_state(bytes(data))
    with BagWriter(tmp_path / 'b') as bag:
        bag.add_topic('/j', 'sensor_msgs/msg/JointState')
    with open_bag(tmp_path / 'b') as bag, pytest.raises(BagError, match='encapsulation'):
        bag.decode('sensor_msgs/msg/JointState', bytes(data))


def test_joint_state_decoder_matches_rclpy_on_rclpy_bytes():
    msg = rclpy_messages()['sensor_msgs/msg/JointState']
    got = decode_joint_state(rclpy_serialization.serialize_message(msg))
    assert got.stamp_ns == 5_000_000_007 and got.frame_id == 'base_link'
    assert got.names == tuple(NAMES)
    np.testing.assert_array_equal(got.position, msg.position)
    np.testing.assert_array_equal(got.velocity, msg.velocity)
    assert got.effort.shape == (0,)


def test_encode_joint_state_reads_back_equal_in_rclpy_and_its_bytes_decode_alike():
    from sensor_msgs.msg import JointState

    for frame in ('', 'b', 'base_link', 'wxyz'):
        for names in ([], ['a'], ['ab', 'c', 'défg']):
            q = np.arange(len(names), dtype=float) + 0.5
            for effort in (q, ()):
                data = encode_joint_state(1_234_000_000_987, names, q, q * 2, effort,
                                          frame_id=frame)
                msg = JointState(name=names, position=q.tolist(), velocity=(q * 2).tolist(),
                                 effort=list(effort))
                msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 987
                msg.header.frame_id = frame
                assert rclpy_serialization.deserialize_message(data, JointState) == msg
                theirs = decode_joint_state(rclpy_serialization.serialize_message(msg))
                mine = decode_joint_state(data)
                assert (theirs.stamp_ns, theirs.frame_id, theirs.names) == (
                    mine.stamp_ns, mine.frame_id, mine.names)
                for a, b in zip(theirs[3:], mine[3:], strict=True):
                    np.testing.assert_array_equal(a, b)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(names=st.lists(st.text(TEXT, max_size=6), max_size=5, unique=True),
       frame=st.text(TEXT, max_size=5), stamp=st.integers(0, 2**31 * 10**9 - 1),
       data=st.data())
def test_joint_state_round_trips_through_rclpy_for_any_names_and_values(names, frame, stamp,
                                                                          data):
    from sensor_msgs.msg import JointState

    n = len(names)
    values = [np.array(data.draw(st.lists(st.floats(allow_nan=False), min_size=k, max_size=k)))
              for k in (n, data.draw(st.sampled_from([0, n])), n)]
    raw = encode_joint_state(stamp, names, *values, frame_id=frame)
    msg = rclpy_serialization.deserialize_message(raw, JointState)
    assert list(msg.name) == names and msg.header.frame_id == frame
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
    got = decode_joint_state(rclpy_serialization.serialize_message(msg))
    for mine, theirs in zip(values, (got.position, got.velocity, got.effort), strict=True):
        np.testing.assert_array_equal(mine, theirs)


def bulk_input(payloads: list[bytes]) -> tuple[bytes, np.ndarray, np.ndarray]:
    """Payloads concatenated with a few bytes of junk between them."""
    buf, offsets = bytearray(), []
    for i, payload in enumerate(payloads):
        buf += bytes([0xAB]) * (i % 5)
        offsets.append(len(buf))
        buf += payload
    return bytes(buf), np.array(offsets), np.array([len(p) for p in payloads])


def test_bulk_decode_equals_the_scalar_decoder_on_mixed_layouts():
    from sensor_msgs.msg import JointState

    rng = np.random.default_rng(3)
    payloads = []
    for i in range(300):
        q, v, e = rng.normal(size=(3, 4))
        names = NAMES if i % 7 else NAMES[::-1]
        if i % 7 == 0:
            q, v, e = q[::-1], v[::-1], e[::-1]
        frame = 'base_link' if i % 11 else 'other'
        if i % 5 == 0:  # through rclpy: uninitialised padding and spare trailing bytes
            msg = JointState(name=names, position=list(q), velocity=[] if i % 2 else list(v),
                             effort=list(e))
            msg.header.frame_id, msg.header.stamp.nanosec = frame, i
            payloads.append(rclpy_serialization.serialize_message(msg))
        else:
            payloads.append(encode_joint_state(i, names, q, () if i % 3 == 0 else v, e,
                                               frame_id=frame))
    buf, offsets, lengths = bulk_input(payloads)
    bulk = decode_joint_states(buf, offsets, lengths, names=NAMES, block=64)
    assert bulk.names == tuple(NAMES) and len(bulk) == 300
    for i, payload in enumerate(payloads):
        one = decode_joint_state(payload)
        order = [one.names.index(n) for n in NAMES]
        assert bulk.stamp_ns[i] == one.stamp_ns
        for arr, single in ((bulk.position, one.position), (bulk.velocity, one.velocity),
                            (bulk.effort, one.effort)):
            if single.shape[0]:
                np.testing.assert_array_equal(arr[i], single[order])
            else:
                assert np.isnan(arr[i]).all()


def test_bulk_decode_of_rclpy_messages_matches_rclpy():
    from sensor_msgs.msg import JointState

    msgs = []
    for i in range(50):
        msg = JointState(name=NAMES, position=[i + 0.5] * 4, velocity=[float(-i)] * 4)
        msg.header.stamp.sec, msg.header.frame_id = i, 'x'
        msgs.append(msg)
    buf, offsets, lengths = bulk_input([rclpy_serialization.serialize_message(m) for m in msgs])
    bulk = decode_joint_states(buf, offsets, lengths)
    np.testing.assert_array_equal(bulk.stamp_ns, np.arange(50) * 10**9)
    np.testing.assert_array_equal(bulk.position, [m.position for m in msgs])
    np.testing.assert_array_equal(bulk.velocity, [m.velocity for m in msgs])
    assert np.isnan(bulk.effort).all() and bulk.log_time_ns is None


def test_bulk_decode_rejects_messages_naming_other_joints():
    payloads = [encode_joint_state(0, NAMES, np.zeros(4)),
                encode_joint_state(1, ['swing', 'boom', 'arm', 'stick'], np.zeros(4))]
    with pytest.raises(BagError, match=r'message 1 names joints'):
        decode_joint_states(*bulk_input(payloads))


def test_bulk_decode_rejects_arrays_of_the_wrong_length():
    payloads = [encode_joint_state(0, NAMES, np.zeros(4)),
                encode_joint_state(1, NAMES, np.zeros(3))]
    with pytest.raises(BagError, match='3 values for 4 joints'):
        decode_joint_states(*bulk_input(payloads))


def test_bulk_decode_reports_a_truncated_message_with_its_index():
    payloads = [encode_joint_state(0, NAMES, np.zeros(4)) for _ in range(3)]
    buf, offsets, lengths = bulk_input(payloads)
    lengths[2] -= 9
    with pytest.raises(BagError, match='message 2'):
        decode_joint_states(buf, offsets, lengths)


def test_bulk_decode_checks_offsets_against_the_buffer():
    with pytest.raises(BagError, match='outside the buffer'):
        decode_joint_states(b'\x00' * 10, [4], [20])


def test_bulk_decode_of_nothing_is_empty_arrays_with_the_given_names():
    empty = decode_joint_states(b'', [], [], names=NAMES)
    assert empty.names == tuple(NAMES) and empty.position.shape == (0, 4)


@pytest.mark.parametrize('frame', ['', 'base_link'])
def test_bulk_decode_of_messages_filling_their_buffer_to_the_last_byte(frame):
    # one message alone, or the last one of a buffer: no room for the fast path's padded row
    one = encode_joint_state(7, NAMES, [1.0, 2.0, 3.0, 4.0], frame_id=frame)
    got = decode_joint_states(one, [0], [len(one)])
    assert got.stamp_ns.tolist() == [7] and got.position.tolist() == [[1.0, 2.0, 3.0, 4.0]]
    two = one + encode_joint_state(8, NAMES, [5.0, 6.0, 7.0, 8.0], frame_id=frame)
    got = decode_joint_states(two, [0, len(one)], [len(one), len(two) - len(one)])
    assert got.stamp_ns.tolist() == [7, 8] and got.position[1].tolist() == [5.0, 6.0, 7.0, 8.0]
