"""ROS-free bag layer: rosbag2-compatible MCAP bags, written and read without rclpy.

The offline simulator writes bags with :class:`BagWriter` (``write_message`` encodes dicts to
CDR); the recorder node passes rclpy's serialized bytes to :meth:`BagWriter.write`.  The
analysis reads any of them, or a bag whose writer was killed, with :func:`open_bag`.

Nothing here imports rclpy.
"""
from __future__ import annotations

from .cdr import (
    Codec,
    JointStateArrays,
    JointStateMessage,
    decode_joint_state,
    decode_joint_states,
    encode_joint_state,
)
from .reader import Bag, RecoveryReport, TopicInfo, open_bag
from .schemas import SUITE_MSGTYPES, BagError, message_definition, type_description_hash
from .writer import BagWriter, qos_profile_dict

__all__ = [
    'Bag',
    'BagError',
    'BagWriter',
    'Codec',
    'JointStateArrays',
    'JointStateMessage',
    'RecoveryReport',
    'SUITE_MSGTYPES',
    'TopicInfo',
    'decode_joint_state',
    'decode_joint_states',
    'encode_joint_state',
    'message_definition',
    'open_bag',
    'qos_profile_dict',
    'type_description_hash',
]
