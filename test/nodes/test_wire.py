"""JointStateWire: the nodes' raw CDR path reads and writes what rclpy does, and refuses
what ``joint_state_to_arrays`` refuses, with the same reasons."""
from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from backhoe_dob.nodes.conversions import JointStateWire
from backhoe_dob.nodes.ros_util import (JointStateRejected, arrays_to_joint_state,
                                        joint_state_to_arrays)

NAMES = ['boom', 'stick', 'bucket']
ALL = ('position', 'velocity', 'effort')
finite = st.floats(-1e6, 1e6, allow_nan=False)
vec = st.lists(finite, min_size=3, max_size=3).map(np.array)


@settings(max_examples=200, deadline=None)
@given(vec, vec, vec, st.integers(0, 2**31 * 10**9 - 1), st.sampled_from(['', 'hydraulic_hold']))
def test_encoded_state_is_the_message_rclpy_reads_and_decodes_back(q, v, tau, stamp, frame):
    wire = JointStateWire(NAMES, ALL, frame_ids=('', 'hydraulic_hold'))
    data = wire.encode(stamp, q, v, tau, frame_id=frame)
    msg = deserialize_message(data, JointState)
    assert list(msg.name) == NAMES and msg.header.frame_id == frame
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
    np.testing.assert_array_equal(msg.position, q)
    np.testing.assert_array_equal(msg.velocity, v)
    np.testing.assert_array_equal(msg.effort, tau)
    arrays, got_stamp, got_frame = wire.decode(data)
    assert got_stamp == stamp and got_frame == frame
    for a, b in zip(arrays, (q, v, tau)):
        np.testing.assert_array_equal(a, b)


@settings(max_examples=100, deadline=None)
@given(vec, vec, st.permutations(NAMES))
def test_messages_rclpy_serialized_in_any_joint_order_decode_by_name(q, tau, order):
    wire = JointStateWire(NAMES, ('position', 'effort'), layout=ALL)
    perm = [NAMES.index(n) for n in order]
    msg = arrays_to_joint_state(order, 42, position=q[perm], effort=tau[perm])
    (got_q, got_tau), stamp, _ = wire.decode(bytes(serialize_message(msg)))
    assert stamp == 42
    np.testing.assert_array_equal(got_q, q)
    np.testing.assert_array_equal(got_tau, tau)


BAD = [
    dict(names=NAMES, effort=[1.0, math.nan, 2.0]),
    dict(names=NAMES, effort=[1.0, math.inf, 2.0]),
    dict(names=NAMES, effort=[1.0, 2.0]),
    dict(names=['boom', 'boom', 'bucket'], effort=[1.0, 2.0, 3.0]),
    dict(names=['boom', 'stick'], effort=[1.0, 2.0]),
    dict(names=['boom', 'stick', 'shovel'], effort=[1.0, 2.0, 3.0]),
    dict(names=[], effort=[]),
]


@pytest.mark.parametrize('bad', BAD, ids=range(len(BAD)))
def test_bad_messages_are_refused_as_joint_state_to_arrays_refuses_them(bad):
    wire = JointStateWire(NAMES, ('effort',))
    msg = JointState()
    msg.name = bad['names']
    msg.effort = bad['effort']
    with pytest.raises(JointStateRejected) as expected:
        joint_state_to_arrays(msg, NAMES, ('effort',))
    for data in (bytes(serialize_message(msg)),
                 # the same values in our own layout, where it is one (the fast path)
                 *([wire.encode(0, np.array(bad['effort']))] if bad['names'] == NAMES
                   and len(bad['effort']) == 3 else [])):
        with pytest.raises(JointStateRejected) as got:
            wire.decode(data)
        assert got.value.reason == expected.value.reason


def test_bytes_that_are_no_joint_state_are_refused_in_one_line():
    wire = JointStateWire(NAMES, ('effort',))
    for data in (b'', b'\x00\x01\x00\x00', bytes(range(40))):
        with pytest.raises(JointStateRejected) as got:
            wire.decode(data)
        assert '\n' not in got.value.reason
