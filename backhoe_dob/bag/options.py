"""The recorder's parameters as :class:`~backhoe_dob.bag.writer.BagWriter` arguments: one
reading for ``recorder_node``, ``backhoe-dob run``'s recorder and ``simulate --bag``."""
from __future__ import annotations

from typing import Any, Mapping


def bag_options(values: Mapping[str, Any]) -> dict[str, Any]:
    """``compression``, ``flush_period``, ``max_bag_size``, ``max_bag_duration`` of a
    checked parameter mapping, as BagWriter keyword arguments."""
    return {'flush_period_s': float(values['flush_period']),
            'compression': values['compression'],
            'max_bag_size': int(values['max_bag_size']),
            'max_bag_duration': float(values['max_bag_duration'])}
