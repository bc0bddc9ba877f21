"""What a bag says about itself: its topics, and ``metadata.yaml`` read and written.

``metadata.yaml`` holds ``rosbag2_bagfile_information`` version 9 (:func:`bag_metadata`):
``storage_identifier``, ``duration``, ``starting_time``, ``message_count``,
``topics_with_message_count`` (each topic's name, type, ``serialization_format: cdr``,
``offered_qos_profiles`` as a YAML list, ``type_description_hash``), empty
``compression_format``/``compression_mode``, ``relative_file_paths``, ``files``,
``custom_data`` and ``ros_distro``.  The same mapping, as YAML text
(:func:`serialized_metadata`), is what the ``rosbag2`` Metadata record of each MCAP file
holds.  The writer writes it when a bag is closed; reindex writes it from what the files hold.

Reading a bag, ``metadata.yaml`` is optional (a killed recorder leaves none) and never
trusted over the files: :func:`read_metadata` ignores an unreadable one with a note, and
:func:`unlisted_note` and :func:`count_note` say where it contradicts the files.

References
----------
rosbag2 (Jazzy) ``rosbag2_storage`` ``yaml.hpp`` and ``rosbag2_cpp`` ``SequentialWriter``.
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .schemas import BagError

METADATA_VERSION = 9


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag.

    Attributes
    ----------
    name
        Topic name as recorded.
    msgtype
        ``pkg/msg/Type`` (the MCAP schema name).
    message_count
        Messages readable on the topic.
    serialization_format
        ``cdr``.
    offered_qos_profiles
        QoS profiles in rosbag2's form (list of dicts), from the channel metadata.
    type_description_hash
        ``RIHS01_...`` or ``''``.
    """

    name: str
    msgtype: str
    message_count: int
    serialization_format: str = 'cdr'
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ''


def resolve_topic(name: str, available: Sequence[str], where: Any) -> str:
    """The topic of ``available`` that ``name`` means: itself, else (a relative name) with a
    leading slash, else the one topic ending in ``/name``; BagError naming ``where`` if none
    or several."""
    if name in available:
        return name
    if not name.startswith('/'):
        if '/' + name in available:
            return '/' + name
        tails = [t for t in available if t.endswith('/' + name)]
        if len(tails) == 1:
            return tails[0]
    shown = ', '.join(available) if available else 'none'
    raise BagError(f'topic {name!r} is not in {where} (topics: {shown})')


# -- reading ---------------------------------------------------------------------------------

def read_metadata(directory: Path, notes: list[str]) -> dict[str, Any] | None:
    """``rosbag2_bagfile_information`` of ``directory/metadata.yaml``; ``None`` if there is
    none, or it is unreadable (then with a note)."""
    path = directory / 'metadata.yaml'
    if not path.is_file():
        return None
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
        info = data['rosbag2_bagfile_information']
        if not isinstance(info, dict):
            raise TypeError('not a mapping')
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
        notes.append(f'metadata.yaml is unreadable and was ignored: {type(exc).__name__}')
        return None
    return info


def check_listed_files(directory: Path, metadata: dict[str, Any] | None) -> None:
    """Raise :class:`BagError` if metadata.yaml lists a file the directory does not hold."""
    listed = metadata.get('relative_file_paths') if metadata else None
    if isinstance(listed, list):
        for name in listed:
            if not (directory / str(name)).is_file():
                raise BagError(f'{directory}/metadata.yaml lists {name!r}, which is missing')


def unlisted_note(metadata: dict[str, Any] | None, files: list[Path]) -> str:
    """A note if metadata.yaml lists other files than the directory holds, else ``''``."""
    listed = metadata.get('relative_file_paths') if metadata else None
    if not isinstance(listed, list):
        return ''
    extra = [p.name for p in files if p.name not in {str(f) for f in listed}]
    if not extra:
        return ''
    return (f'metadata.yaml does not list {", ".join(extra)}, read as part of the bag; '
            'backhoe-dob reindex rewrites it')


def count_note(metadata: dict[str, Any] | None, message_count: int) -> str:
    """A note if metadata.yaml counts other messages than the files hold, else ``''``."""
    said = metadata.get('message_count') if metadata else None
    if not isinstance(said, int) or said == message_count:
        return ''
    return (f'metadata.yaml says {said} messages, the files hold {message_count}: '
            'backhoe-dob reindex rewrites it')


def recorded_metadata(records: Sequence[tuple[int, int, str, Mapping[str, str]]]
                      ) -> dict[str, Any]:
    """The bag metadata of the last readable ``rosbag2`` Metadata record with the bag
    metadata (``serialized_metadata``), else ``ros_distro`` and ``custom_data`` of the one a
    file opens with, or ``{}``.

    ``records``: (offset, length, name, values) of a file's Metadata records, in file order.
    """
    opening: dict[str, Any] = {}
    for _, _, name, values in reversed(records):
        if name != 'rosbag2':
            continue
        if 'serialized_metadata' not in values:
            # the record a file opens with (as rosbag2's, ROS_DISTRO; ours has custom_data
            # beside it): all a killed file holds
            if not opening:
                try:
                    custom = yaml.safe_load(values.get('custom_data', '')) or {}
                except yaml.YAMLError:
                    custom = {}
                opening = {'ros_distro': values.get('ROS_DISTRO', ''),
                           'custom_data': custom if isinstance(custom, dict) else {}}
            continue
        try:
            info = yaml.safe_load(values.get('serialized_metadata', ''))
        except yaml.YAMLError:
            continue
        if isinstance(info, dict):
            return info
    return opening


# -- writing ---------------------------------------------------------------------------------

def file_info(path: str, count: int, start: int, end: int) -> dict[str, Any]:
    """One entry of ``files``: the file's name, first log time, duration and message count."""
    return {'path': path, 'starting_time': {'nanoseconds_since_epoch': start if count else 0},
            'duration': {'nanoseconds': end - start if count else 0}, 'message_count': count}


def bag_metadata(topics: Sequence[tuple[str, str, list[dict[str, Any]], str, int]],
                 files: Sequence[Mapping[str, Any]], count: int,
                 custom_data: Mapping[str, str], ros_distro: str) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` (version 9) of a bag.

    ``topics``: (name, type, offered QoS profiles, type hash, message count) each;
    ``files``: each file's :func:`file_info`; the bag's time span is that of the files that
    hold messages.
    """
    present = [f for f in files if f['message_count']]
    start = min((f['starting_time']['nanoseconds_since_epoch'] for f in present), default=0)
    end = max((f['starting_time']['nanoseconds_since_epoch'] + f['duration']['nanoseconds']
               for f in present), default=0)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': end - start if count else 0},
        'starting_time': {'nanoseconds_since_epoch': start if count else 0},
        'message_count': count,
        'topics_with_message_count': [{
            'topic_metadata': {
                'name': name, 'type': msgtype, 'serialization_format': 'cdr',
                'offered_qos_profiles': list(qos), 'type_description_hash': type_hash,
            },
            'message_count': n,
        } for name, msgtype, qos, type_hash, n in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f['path'] for f in files],
        'files': [dict(f) for f in files],
        'custom_data': dict(custom_data),
        'ros_distro': ros_distro,
    }


def serialized_metadata(info: Mapping[str, Any]) -> str:
    """The bag metadata as the YAML text of a ``rosbag2`` Metadata record."""
    return yaml.safe_dump(info, sort_keys=False, default_flow_style=False)


def write_metadata_yaml(directory: Path, info: Mapping[str, Any]) -> None:
    """Replace ``directory/metadata.yaml`` atomically (a reader never sees half a file)."""
    text = yaml.safe_dump({'rosbag2_bagfile_information': dict(info)}, sort_keys=False,
                          default_flow_style=False)
    target = directory / 'metadata.yaml'
    tmp = directory / '.metadata.yaml.tmp'
    try:
        tmp.write_text(text, encoding='utf-8')
        os.replace(tmp, target)
    except OSError as exc:
        raise BagError(f'cannot write {target}: {exc.strerror}') from None
