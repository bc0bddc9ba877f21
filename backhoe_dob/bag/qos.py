"""Offered QoS profiles in rosbag2's form: built from rclpy profiles, and in channel metadata.

rosbag2 records each topic's offered QoS profiles (one per publisher) as a list of dicts
(``history``, ``depth``, ``reliability``, ``durability``, ``deadline``, ``lifespan``,
``liveliness``, ``liveliness_lease_duration``, ``avoid_ros_namespace_conventions``; durations
as ``sec``/``nsec``).  The list is stored twice: as YAML text in the MCAP channel's metadata
(``offered_qos_profiles``, :func:`qos_yaml` writes it and :func:`parse_qos` reads it back)
and as a YAML list in ``metadata.yaml``.  :func:`qos_profile_dict` turns what a caller has
(``None``, a dict, an ``rclpy.qos.QoSProfile``) into one such dict.

References
----------
rosbag2 (Jazzy) ``rosbag2_storage`` ``qos.cpp`` and ``yaml.hpp``.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import yaml

from .schemas import BagError

#: rmw's ``RMW_DURATION_INFINITE`` as rosbag2 writes it.
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}

_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
               4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
               4: 'unknown', 5: 'best_available'}


def default_qos() -> dict[str, Any]:
    """The default publisher profile of rclpy (keep last 10, reliable, volatile), rosbag2 form."""
    return {
        'history': 'keep_last', 'depth': 10, 'reliability': 'reliable',
        'durability': 'volatile', 'deadline': dict(INFINITE_DURATION),
        'lifespan': dict(INFINITE_DURATION), 'liveliness': 'automatic',
        'liveliness_lease_duration': dict(INFINITE_DURATION),
        'avoid_ros_namespace_conventions': False,
    }


def _policy(value: Any, table: dict[int, str], key: str) -> str:
    if isinstance(value, str):
        name = value.lower()
    elif hasattr(value, 'name') and isinstance(value.name, str):  # an rclpy policy enum
        name = value.name.lower()
    elif isinstance(value, int):
        name = table.get(int(value), '')
    else:
        name = ''
    if name not in table.values():
        raise BagError(f'QoS {key} {value!r} is not one of {sorted(table.values())}')
    return name


def _duration(value: Any, key: str) -> dict[str, int]:
    if isinstance(value, Mapping):
        try:
            return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
        except (KeyError, TypeError, ValueError):
            raise BagError(f'QoS {key} {value!r} needs integer sec and nsec') from None
    ns = getattr(value, 'nanoseconds', value)  # an rclpy Duration, or nanoseconds
    if not isinstance(ns, int) or ns < 0:
        raise BagError(f'QoS {key} {value!r} is not a duration')
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile_dict(profile: Any = None) -> dict[str, Any]:
    """One offered QoS profile in rosbag2's metadata (version 9) form.

    Parameters
    ----------
    profile
        ``None`` (:func:`default_qos`), a dict in that form (missing keys from the default),
        or an object with the attributes of ``rclpy.qos.QoSProfile`` (policies as rclpy enums,
        names or rmw integers; durations as ``rclpy.duration.Duration`` or nanoseconds).

    Raises
    ------
    BagError
        If a policy or duration is not understood.
    """
    result = default_qos()
    if profile is None:
        return result

    def get(key: str) -> Any:
        if isinstance(profile, Mapping):
            return profile.get(key)
        return getattr(profile, key, None)

    for key, table in (('history', _HISTORY), ('reliability', _RELIABILITY),
                       ('durability', _DURABILITY), ('liveliness', _LIVELINESS)):
        if (value := get(key)) is not None:
            result[key] = _policy(value, table, key)
    if (depth := get('depth')) is not None:
        if not isinstance(depth, int) or depth < 0:
            raise BagError(f'QoS depth {depth!r} is not a non-negative integer')
        result['depth'] = int(depth)
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        if (value := get(key)) is not None:
            result[key] = _duration(value, key)
    if (avoid := get('avoid_ros_namespace_conventions')) is not None:
        result['avoid_ros_namespace_conventions'] = bool(avoid)
    return result


def qos_yaml(profiles: list[dict[str, Any]]) -> str:
    """Offered QoS profiles as the YAML string of a rosbag2 MCAP channel's metadata."""
    if not profiles:
        return ''
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).rstrip('\n')


def parse_qos(text: str) -> list[dict[str, Any]]:
    """The profiles of a channel's ``offered_qos_profiles`` YAML (``[]`` if none or unreadable)."""
    if not text:
        return []
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []
