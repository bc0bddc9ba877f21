"""The recorder's parameters as :class:`~backhoe_dob.bag.writer.BagWriter` arguments: one
reading for ``recorder_node``, ``backhoe-dob run``'s recorder and ``simulate --bag``; and
what each of them records of a hydraulic run's configuration."""
from __future__ import annotations

import json
from typing import Any, Mapping


def bag_options(values: Mapping[str, Any]) -> dict[str, Any]:
    """``compression``, ``flush_period``, ``max_bag_size``, ``max_bag_duration`` of a
    checked parameter mapping, as BagWriter keyword arguments."""
    return {'flush_period_s': float(values['flush_period']),
            'compression': values['compression'],
            'max_bag_size': int(values['max_bag_size']),
            'max_bag_duration': float(values['max_bag_duration'])}


def hydraulic_labels(values: Mapping[str, Any]) -> dict[str, str]:
    """What a hydraulic run's bag records beyond the others' labels (bag custom_data): its
    actuation and every value it ran with (``config``, JSON; the recorder's own: the shared
    values, which hold everything the actuators' energy needs), from which
    ``analysis.energy_cycles`` rebuilds its actuators; {} for any other run."""
    if values.get('actuation') != 'hydraulic':
        return {}
    return {'actuation': 'hydraulic', 'config': json.dumps(dict(values))}
