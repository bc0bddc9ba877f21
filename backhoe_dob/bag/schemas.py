"""ROS 2 message definitions as rosbag2 stores them, read from the installed ``.msg`` files.

An MCAP file written by rosbag2 (``rosbag2_storage_mcap``) carries, for every message type, a
Schema record whose ``name`` is the type (``sensor_msgs/msg/JointState``), whose ``encoding``
is ``ros2msg`` and whose ``data`` is the *concatenated* definition: the type's own ``.msg`` text
exactly as installed, then, for every nested type in depth-first order and each type once,

.. code-block:: text

    <newline>
    ================================================================================
    MSG: std_msgs/Header
    <text of std_msgs/msg/Header.msg>

Dependencies are the field types found by rosbag2's regular expression on the raw text
(primitive types skipped, a bare ``Type`` qualified with the referring package), visited in
sorted order; the ``MSG:`` line names them as they are written in the referring file
(``std_msgs/Header``, without ``/msg/``).  :func:`message_definition` rebuilds that text from
``<prefix>/share/<pkg>/msg/<Type>.msg`` for every prefix in ``AMENT_PREFIX_PATH`` and then
``sys.prefix``, without ROS.  (Parsing such a text is left to ``mcap_ros2`` and ``rosbags``.)

This module also defines :class:`BagError`, the one exception the bag layer raises.

References
----------
rosbag2 (Jazzy), ``rosbag2_cpp/src/rosbag2_cpp/message_definitions/
local_message_definition_source.cpp`` and ``docs/message_definition_encoding.md``;
the MCAP ``ros2`` profile, https://mcap.dev/spec/registry.
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path
from types import TracebackType
from typing import Self

from ..core.errors import BackhoeError

#: The message types of the backhoe_dob suite (full ``pkg/msg/Type`` names).
SUITE_MSGTYPES: tuple[str, ...] = (
    'sensor_msgs/msg/JointState',
    'trajectory_msgs/msg/JointTrajectory',
    'geometry_msgs/msg/WrenchStamped',
    'geometry_msgs/msg/TwistStamped',
    'geometry_msgs/msg/InertiaStamped',
    'rosgraph_msgs/msg/Clock',
    'diagnostic_msgs/msg/DiagnosticArray',
    'std_msgs/msg/String',
)

#: Primitive types of the ``.msg`` language, as rosbag2's dependency scan knows them.
PRIMITIVE_TYPES: frozenset[str] = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string',
})

_SEPARATOR = '=' * 80
_TYPENAME = re.compile(r'^([A-Za-z0-9_]+)/(?:msg/)?([A-Za-z0-9_]+)$')
# rosbag2's MSG_FIELD_TYPE_REGEX: the first word of a line (and an optional array suffix).
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')


class BagError(BackhoeError):
    """A bag cannot be written, opened, read or decoded; the message says why, in one line."""


class Closing:
    """``with`` for the bag layer's readers and writers: ``close()`` when the block ends."""

    def close(self) -> None:  # pragma: no cover - every subclass has its own
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def normalize_msgtype(msgtype: str) -> str:
    """Return the full ROS 2 name ``pkg/msg/Type`` of ``pkg/Type`` or ``pkg/msg/Type``.

    Raises
    ------
    BagError
        If ``msgtype`` is not of either form.
    """
    match = _TYPENAME.match(msgtype) if isinstance(msgtype, str) else None
    if match is None:
        raise BagError(f'message type {msgtype!r} is not of the form pkg/msg/Type')
    return f'{match.group(1)}/msg/{match.group(2)}'


def short_msgtype(msgtype: str) -> str:
    """Return ``pkg/Type`` for ``pkg/msg/Type`` (the key used inside concatenated schemas)."""
    full = normalize_msgtype(msgtype)
    pkg, _, name = full.split('/')
    return f'{pkg}/{name}'


def interface_prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>/msg/*.msg``: ``AMENT_PREFIX_PATH``, then
    ``sys.prefix`` (where the ROS 2 wheels of the venv put them).
    """
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    unique: list[Path] = []
    for prefix in prefixes:
        if prefix not in unique:
            unique.append(prefix)
    return unique


def _interface_file(msgtype: str, suffix: str) -> Path | None:
    pkg, _, name = normalize_msgtype(msgtype).split('/')
    for prefix in interface_prefixes():
        candidate = prefix / 'share' / pkg / 'msg' / f'{name}{suffix}'
        if candidate.is_file():
            return candidate
    return None


def _dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for match in _FIELD_TYPE.finditer(text):
        word = match.group(1)
        if word in PRIMITIVE_TYPES:
            continue
        deps.add(word if '/' in word else f'{package}/{word}')
    return sorted(deps)


@functools.cache
def _read_msg_file(msgtype: str) -> str:
    path = _interface_file(msgtype, '.msg')
    if path is None:
        searched = ', '.join(str(p) for p in interface_prefixes())
        raise BagError(f'no .msg file for {normalize_msgtype(msgtype)} under share/ of '
                       f'{searched} (is the ROS 2 interface package installed?)')
    try:
        # Bytes as installed: rosbag2 copies the file verbatim (no newline translation).
        return path.read_bytes().decode('utf-8')
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f'cannot read {path}: {exc}') from None


@functools.cache
def message_definition(msgtype: str) -> str:
    """Concatenated ``ros2msg`` definition of ``msgtype``, byte for byte as rosbag2 writes it.

    Parameters
    ----------
    msgtype
        ``pkg/msg/Type`` (or ``pkg/Type``).

    Returns
    -------
    str
        The type's ``.msg`` text followed by one ``=`` * 80 / ``MSG: pkg/Type`` section per
        nested type (depth first, dependencies sorted, each type once).

    Raises
    ------
    BagError
        If a ``.msg`` file of the type or of a nested type is not installed.
    """
    root = normalize_msgtype(msgtype)
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f'nesting too deep while resolving the definition of {root}')
        text = _read_msg_file(name)
        package = normalize_msgtype(name).split('/')[0]
        out = text
        for dep in _dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                out += f'\n{_SEPARATOR}\nMSG: {dep}\n' + append(dep, depth - 1)
        return out

    return append(root, 50)


@functools.cache
def type_description_hash(msgtype: str) -> str:
    """The type's ``RIHS01_...`` hash from the installed ``<Type>.json``, or ``''`` if absent.

    rosbag2 records it as ``type_description_hash`` in metadata.yaml and as the channel's
    ``topic_type_hash`` metadata.
    """
    full = normalize_msgtype(msgtype)
    path = _interface_file(full, '.json')
    if path is None:
        return ''
    try:
        data = json.loads(path.read_text(encoding='utf-8'))
        for entry in data.get('type_hashes', []):
            if entry.get('type_name') == full:
                return str(entry.get('hash_string', ''))
    except (OSError, ValueError, AttributeError):
        return ''
    return ''
