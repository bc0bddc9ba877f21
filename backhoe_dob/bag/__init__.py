"""ROS-free bag layer: rosbag2-compatible MCAP bags, written and read without rclpy.

The offline simulator writes bags with :class:`BagWriter` (the per-step types through the
encoders of :mod:`.cdr`, others with ``write_message``); the recorder node passes rclpy's
serialized bytes to :meth:`BagWriter.write`.  The analysis reads any of them, a bag whose
writer was killed, a split bag or a ``.db3`` one, with :func:`open_bag`;
:func:`~backhoe_dob.bag.reindex.reindex` repairs a killed one for every other reader.

Nothing here imports rclpy.
"""
from __future__ import annotations

from .cdr import (
    JointStateArrays,
    JointStateMessage,
    decode_joint_state,
    decode_joint_states,
    encode_clock,
    encode_joint_state,
    encode_wrench_stamped,
)
from .metadata import TopicInfo
from .qos import qos_profile_dict
from .reader import Bag, open_bag
from .recovery import RecoveryReport
from .schemas import SUITE_MSGTYPES, BagError, message_definition, type_description_hash
from .split import SplitBag
from .writer import BagWriter

__all__ = [
    'Bag',
    'BagError',
    'BagWriter',
    'JointStateArrays',
    'JointStateMessage',
    'RecoveryReport',
    'SplitBag',
    'SUITE_MSGTYPES',
    'TopicInfo',
    'decode_joint_state',
    'decode_joint_states',
    'encode_clock',
    'encode_joint_state',
    'encode_wrench_stamped',
    'message_definition',
    'open_bag',
    'qos_profile_dict',
    'type_description_hash',
]
