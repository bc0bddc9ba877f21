"""CDR codec and JointState decoders, checked against rclpy and mcap_ros2."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backhoe_dob.bag.cdr import (
    Codec,
    decode_joint_state,
    decode_joint_states,
    encode_joint_state,
)
from backhoe_dob.bag.schemas import SUITE_MSGTYPES, BagError, message_definition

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


def plain(value):
    """Decoded dicts with arrays as lists, for comparing with mcap_ros2 objects."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def from_mcap_ros2(obj):
    if hasattr(obj, '__slots__'):
        return {k: from_mcap_ros2(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, (list, tuple)):
        return [from_mcap_ros2(v) for v in obj]
    return obj


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_codec_decodes_rclpy_bytes_and_rclpy_reads_its_encoding_back_equal(msgtype):
    msg = rclpy_messages()[msgtype]
    codec = Codec(msgtype)
    decoded = codec.decode(rclpy_serialization.serialize_message(msg))
    back = rclpy_serialization.deserialize_message(codec.encode(decoded), type(msg))
    assert back == msg


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_codec_encodes_rclpy_message_objects_directly(msgtype):
    msg = rclpy_messages()[msgtype]
    data = Codec(msgtype).encode(msg)
    assert rclpy_serialization.deserialize_message(data, type(msg)) == msg


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_codec_agrees_with_mcap_ros2_both_ways(msgtype):
    from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

    codec = Codec(msgtype)
    value = codec.decode(rclpy_serialization.serialize_message(rclpy_messages()[msgtype]))
    text = message_definition(msgtype)
    theirs = serialize_dynamic(msgtype, text)[msgtype](plain(value))
    assert codec.encode(value) == theirs  # both zero the padding
    if msgtype != 'geometry_msgs/msg/TwistStamped':  # mcap_ros2 reads Time.sec as uint32
        decoded = generate_dynamic(msgtype, text)[msgtype](codec.encode(value))
        assert from_mcap_ros2(decoded) == plain(value)


def test_codec_fills_missing_fields_with_zeros_and_accepts_numpy_arrays():
    codec = Codec('sensor_msgs/msg/JointState')
    value = codec.decode(codec.encode({'name': ['a'], 'effort': np.array([2.5])}))
    assert value['header'] == {'stamp': {'sec': 0, 'nanosec': 0}, 'frame_id': ''}
    assert value['position'].shape == (0,) and value['effort'].tolist() == [2.5]


CUSTOM = ('float64[3] v\nint32[<=2] b\nstring<=5 s\nuint8[] raw\nbool flag\nint16[2] pair\n'
          'Inner[] inner\nInner[2] two\n'
          f'\n{"=" * 80}\nMSG: pkg/Inner\nuint8 u\nfloat64 d\n')


def test_codec_handles_fixed_bounded_and_nested_arrays_like_mcap_ros2():
    from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

    value = {'v': [1.0, 2.0, 3.0], 'b': [7], 's': 'abc', 'raw': [1, 2, 3], 'flag': True,
             'pair': [-1, 1], 'inner': [{'u': 1, 'd': 0.5}], 'two': [{'u': 2, 'd': 1.5},
                                                                     {'u': 3, 'd': 2.5}]}
    codec = Codec('pkg/msg/Custom', CUSTOM)
    data = codec.encode(value)
    assert data == serialize_dynamic('pkg/msg/Custom', CUSTOM)['pkg/msg/Custom'](value)
    assert plain(codec.decode(data)) == value
    theirs = generate_dynamic('pkg/msg/Custom', CUSTOM)['pkg/msg/Custom'](data)
    assert theirs.s == 'abc' and list(theirs.v) == [1.0, 2.0, 3.0] and theirs.two[1].d == 2.5


@pytest.mark.parametrize('value, match', [
    ({'v': [1.0, 2.0]}, 'exactly 3'),
    ({'b': [1, 2, 3]}, 'at most 2'),
    ({'pair': [1.5, 2]}, 'cannot encode'),
    ({'flag': True, 'raw': ['x']}, 'cannot encode'),
])
def test_codec_rejects_values_that_do_not_fit_with_bag_error(value, match):
    with pytest.raises(BagError, match=match):
        Codec('pkg/msg/Custom', CUSTOM).encode(value)


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_truncated_cdr_raises_bag_error_at_every_length(msgtype):
    codec = Codec(msgtype)
    data = codec.encode(codec.decode(rclpy_serialization.serialize_message(
        rclpy_messages()[msgtype])))
    for cut in range(len(data)):
        try:
            codec.decode(data[:cut])
        except BagError:
            continue
        # a prefix may hold a whole message only if the rest was trailing fields' padding
        assert cut >= len(data) - 7


def test_strings_that_are_not_unicode_raise_bag_error():
    with pytest.raises(BagError, match='cannot be encoded as UTF-8'):
        encode_joint_state(0, ['\ud800'])
    with pytest.raises(BagError, match='cannot be encoded as UTF-8'):
        Codec('std_msgs/msg/String').encode({'data': '\udcff'})


def test_non_little_endian_cdr_is_rejected():
    data = bytearray(encode_joint_state(0, ['a'], [1.0]))
    data[1] = 0x00  # CDR big endian
    with pytest.raises(BagError, match='encapsulation 0x0000'):
        decode_joint_state(bytes(data))
    with pytest.raises(BagError, match='encapsulation'):
        Codec('sensor_msgs/msg/JointState').decode(bytes(data))


def test_joint_state_decoder_matches_rclpy_on_rclpy_bytes():
    msg = rclpy_messages()['sensor_msgs/msg/JointState']
    got = decode_joint_state(rclpy_serialization.serialize_message(msg))
    assert got.stamp_ns == 5_000_000_007 and got.frame_id == 'base_link'
    assert got.names == tuple(NAMES)
    np.testing.assert_array_equal(got.position, msg.position)
    np.testing.assert_array_equal(got.velocity, msg.velocity)
    assert got.effort.shape == (0,)


def test_encode_joint_state_is_byte_identical_to_the_codec():
    codec = Codec('sensor_msgs/msg/JointState')
    for frame in ('', 'b', 'base_link', 'wxyz'):
        for names in ([], ['a'], ['ab', 'c', 'défg']):
            q = np.arange(len(names), dtype=float) + 0.5
            for effort in (q, ()):
                data = encode_joint_state(1_234_000_000_987, names, q, q * 2, effort,
                                          frame_id=frame)
                assert data == codec.encode({
                    'header': {'stamp': {'sec': 1234, 'nanosec': 987}, 'frame_id': frame},
                    'name': names, 'position': q, 'velocity': q * 2, 'effort': effort})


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
