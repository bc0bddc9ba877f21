"""Write rosbag2-compatible MCAP bags without ROS.

A bag is a directory ``<path>/`` holding ``metadata.yaml`` and one MCAP file
``<path>/<basename>_0.mcap``, laid out as rosbag2 (Jazzy, storage plugin ``mcap``) lays it out:

- MCAP profile ``ros2``; one Schema record per message type (name ``pkg/msg/Type``, encoding
  ``ros2msg``, the concatenated definition of :mod:`~backhoe_dob.bag.schemas`); one Channel
  per topic (message encoding ``cdr``, metadata ``offered_qos_profiles`` as a YAML string and
  ``topic_type_hash``); messages in chunks, each chunk followed by its Message Index records;
  a ``rosbag2`` Metadata record holding the bag metadata as YAML (``serialized_metadata``);
  a summary (schemas, channels, statistics, chunk and metadata indexes, summary offsets).
- ``metadata.yaml``: ``rosbag2_bagfile_information`` version 9 with ``storage_identifier``,
  ``duration``, ``starting_time``, ``message_count``, ``topics_with_message_count`` (each
  topic's name, type, ``serialization_format: cdr``, ``offered_qos_profiles`` as a YAML list,
  ``type_description_hash``), empty ``compression_format``/``compression_mode`` (chunk
  compression belongs to the MCAP file, as with rosbag2's storage presets),
  ``relative_file_paths``, ``files``, ``custom_data`` and ``ros_distro``.

References
----------
MCAP specification, https://mcap.dev/spec; rosbag2 (Jazzy) ``rosbag2_storage_mcap``,
``rosbag2_cpp`` ``SequentialWriter`` and ``rosbag2_storage`` ``yaml.hpp``/``qos.cpp``.
"""
from __future__ import annotations

import math
import os
import struct
import sys
import threading
import time
import zlib
from array import array
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml

from .cdr import Codec
from .schemas import BagError, message_definition, normalize_msgtype, type_description_hash

MCAP_MAGIC = b'\x89MCAP0\r\n'
METADATA_VERSION = 9
LIBRARY = 'backhoe_dob.bag (python, rosbag2-compatible)'
#: rmw's ``RMW_DURATION_INFINITE`` as rosbag2 writes it.
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL = 0x01, 0x02, 0x03, 0x04
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
_OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')    # opcode, length, channel, sequence, log, publish
_RECORD_HEAD = struct.Struct('<BQ')
_U32 = struct.Struct('<I')
_MAX_CHUNK_BYTES = 8 * 1024 * 1024

_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
               4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
               4: 'unknown', 5: 'best_available'}


def _string(value: str) -> bytes:
    raw = value.encode('utf-8')
    return _U32.pack(len(raw)) + raw


def _string_map(values: Mapping[str, str]) -> bytes:
    body = b''.join(_string(k) + _string(v) for k, v in values.items())
    return _U32.pack(len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD_HEAD.pack(opcode, len(body)) + body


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


class _Topic:
    __slots__ = ('name', 'msgtype', 'channel_id', 'schema_id', 'qos', 'type_hash', 'count',
                 'sequence', 'record')

    def __init__(self, name: str, msgtype: str, channel_id: int, schema_id: int,
                 qos: list[dict[str, Any]], type_hash: str) -> None:
        self.name, self.msgtype = name, msgtype
        self.channel_id, self.schema_id = channel_id, schema_id
        self.qos, self.type_hash = qos, type_hash
        self.count = 0
        self.sequence = 0
        metadata = {'offered_qos_profiles': _qos_yaml(qos), 'topic_type_hash': type_hash}
        self.record = _record(_OP_CHANNEL, struct.pack('<HH', channel_id, schema_id)
                              + _string(name) + _string('cdr') + _string_map(metadata))


def _qos_yaml(profiles: list[dict[str, Any]]) -> str:
    if not profiles:
        return ''
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).rstrip('\n')


class BagWriter:
    """Write a rosbag2-compatible MCAP bag directory, crash-safely.

    Parameters
    ----------
    path
        Bag directory to create (parents are created); it must not exist.
    flush_period_s
        A chunk is closed and handed to the OS once it spans this much *log* time, or this
        much wall-clock time has passed since the last hand-over, whichever comes first (and
        at 8 MiB).
    compression
        Chunk compression: ``'none'`` (rosbag2's default), ``'lz4'`` or ``'zstd'``.
    custom_data
        Strings stored under ``custom_data`` in the metadata.
    ros_distro
        Recorded as ``ros_distro``; default ``$ROS_DISTRO``, else ``'jazzy'``.

    Raises
    ------
    BagError
        If ``path`` exists (one clear message, nothing touched) or cannot be created, or an
        argument is invalid.

    Notes
    -----
    Crash safety.  Messages accumulate in the open chunk in memory; closing a chunk writes
    the chunk and its message indexes with one ``write`` call on an unbuffered file, so the
    bytes are in the kernel's page cache when :meth:`write` returns.  A process killed by
    SIGKILL (or crashing) therefore loses only the open chunk: messages whose log time is
    within ``flush_period_s`` of the last one written, or that arrived in the last
    ``flush_period_s`` of wall time.  Log time bounds the loss when the simulator writes
    faster than real time; wall time bounds it when log time stands still (a paused
    ``/clock``).  No ``fsync`` is made: the page cache survives the death of the process,
    only a kernel crash or power loss would need one.  A preliminary ``metadata.yaml`` is
    written at open and whenever a topic is added, so a killed bag is still a bag directory;
    :func:`~backhoe_dob.bag.reader.open_bag` recovers its complete chunks.

    Messages are written in call order; the MCAP indexes let readers return them in log-time
    order.  The writer is safe to call from several threads.

    Examples
    --------
    >>> with BagWriter('bags/run1') as bag:                        # doctest: +SKIP
    ...     bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    ...     bag.write('/joint_states', cdr_bytes, log_time_ns)
    """

    def __init__(self, path: str | os.PathLike[str], *, flush_period_s: float = 0.1,
                 compression: str = 'none', custom_data: Mapping[str, str] | None = None,
                 ros_distro: str | None = None) -> None:
        if not (isinstance(flush_period_s, (int, float)) and math.isfinite(flush_period_s)
                and flush_period_s > 0):
            raise BagError(f'flush_period_s must be a positive number of seconds, '
                           f'got {flush_period_s!r}')
        if compression not in ('none', 'lz4', 'zstd'):
            raise BagError(f"compression must be 'none', 'lz4' or 'zstd', got {compression!r}")
        self._compress = _compressor(compression)
        self._compression = '' if compression == 'none' else compression
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.ros_distro = ros_distro if ros_distro is not None else (
            os.environ.get('ROS_DISTRO') or 'jazzy')
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f'{self.path} already exists; refusing to overwrite a bag '
                           '(choose a new directory)')
        try:
            self.path.mkdir(parents=True)
        except FileExistsError:
            raise BagError(f'{self.path} already exists; refusing to overwrite a bag '
                           '(choose a new directory)') from None
        except OSError as exc:
            raise BagError(f'cannot create bag directory {self.path}: {exc.strerror}') from None
        self.mcap_path = self.path / f'{self.path.resolve().name}_0.mcap'
        try:
            self._fd = os.open(self.mcap_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError as exc:
            raise BagError(f'cannot create {self.mcap_path}: {exc.strerror}') from None
        self._period_ns = int(round(flush_period_s * 1e9))
        self._period_s = float(flush_period_s)
        self._lock = threading.Lock()
        self._closed = False
        self._offset = 0
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, tuple[int, bytes]] = {}
        self._codecs: dict[str, Codec] = {}
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._metadata_count = 0
        self._message_count = 0
        self._start_ns = 0
        self._end_ns = 0
        self._reset_chunk()
        self._last_flush = time.monotonic()
        header = _record(_OP_HEADER, _string('ros2') + _string(LIBRARY))
        self._write_out([MCAP_MAGIC, header])
        self._write_metadata_record()
        self._write_yaml()

    # -- public API -------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        """Messages written so far (including those still in the open chunk)."""
        return self._message_count

    def add_topic(self, name: str, msgtype: str, *, qos: Any = None,
                  type_hash: str | None = None) -> None:
        """Declare a topic before writing to it.

        Parameters
        ----------
        name
            Topic name as recorded (``/joint_states``; a relative name is kept as given).
        msgtype
            ``pkg/msg/Type``; its definition must be installed (see
            :func:`~backhoe_dob.bag.schemas.message_definition`).
        qos
            Offered QoS: one profile or a list of them (one per publisher), each as accepted
            by :func:`qos_profile_dict`; ``None`` records rclpy's default profile.
        type_hash
            ``RIHS01_...`` type description hash; default: the installed one.

        Raises
        ------
        BagError
            If the topic exists with another type, the type is unknown, or the QoS is invalid.
        """
        if not isinstance(name, str) or not name:
            raise BagError(f'topic name must be a non-empty string, got {name!r}')
        full = normalize_msgtype(msgtype)
        with self._lock:
            self._check_open()
            if name in self._topics:
                if self._topics[name].msgtype != full:
                    raise BagError(f'topic {name!r} was added as {self._topics[name].msgtype}, '
                                   f'not {full}')
                return
            profiles = qos if isinstance(qos, (list, tuple)) else [qos]
            offered = [qos_profile_dict(p) for p in profiles]
            records = []
            if full not in self._schemas:
                text = message_definition(full)
                schema_id = len(self._schemas) + 1
                record = _record(_OP_SCHEMA, struct.pack('<H', schema_id) + _string(full)
                                 + _string('ros2msg') + _U32.pack(len(text.encode('utf-8')))
                                 + text.encode('utf-8'))
                self._schemas[full] = (schema_id, record)
                records.append(record)
            channel_id = len(self._topics) + 1
            topic = _Topic(name, full, channel_id, self._schemas[full][0], offered,
                           type_description_hash(full) if type_hash is None else str(type_hash))
            self._topics[name] = topic
            records.append(topic.record)
            self._write_out(records)
            self._write_yaml()

    def write(self, topic: str, data: bytes | bytearray | memoryview, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one already-serialized message (CDR bytes, e.g. rclpy's raw message).

        Parameters
        ----------
        topic
            A topic declared with :meth:`add_topic`.
        data
            The serialized message, header included.
        log_time_ns
            Receive time in ns (the bag's time axis; >= 0).
        publish_time_ns
            Send time in ns; default ``log_time_ns``.

        Raises
        ------
        BagError
            If the topic is unknown, a time is not a non-negative integer, or the writer is
            closed.
        """
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f'topic {topic!r} was not added; call add_topic() before write()')
        if type(data) is not bytes and not isinstance(data, (bytes, bytearray, memoryview)):
            raise BagError(f'write() takes serialized bytes, got {type(data).__name__} '
                           '(use write_message() to encode a message)')
        log_time = log_time_ns if (type(log_time_ns) is int
                                   and 0 <= log_time_ns < 2**64) else _timestamp(
            log_time_ns, 'log_time_ns')
        pub_time = log_time if publish_time_ns is None else _timestamp(publish_time_ns,
                                                                        'publish_time_ns')
        with self._lock:
            if self._closed:
                self._check_open()
            chunk = self._chunk
            offset = len(chunk)
            chunk += _MESSAGE_HEAD.pack(0x05, 22 + len(data), entry.channel_id, entry.sequence,
                                        log_time, pub_time)
            chunk += data
            entry.sequence = (entry.sequence + 1) & 0xFFFFFFFF
            entry.count += 1
            index = self._chunk_index.get(entry.channel_id)
            if index is None:
                index = self._chunk_index[entry.channel_id] = array('Q')
            index.append(log_time)
            index.append(offset)
            self._message_count += 1
            if offset == 0:
                self._chunk_start = self._chunk_end = log_time
            elif log_time > self._chunk_end:
                self._chunk_end = log_time
            elif log_time < self._chunk_start:
                self._chunk_start = log_time
            if (self._chunk_end - self._chunk_start >= self._period_ns
                    or offset >= _MAX_CHUNK_BYTES
                    or time.monotonic() - self._last_flush >= self._period_s):
                self._flush_chunk()

    def write_message(self, topic: str, message: Any, log_time_ns: int,
                      publish_time_ns: int | None = None) -> None:
        """Encode ``message`` to CDR (no rclpy needed) and append it.

        Parameters
        ----------
        topic
            A topic declared with :meth:`add_topic`.
        message
            Nested dicts (``{'header': {'stamp': {'sec': 1, 'nanosec': 0}}, ...}``) or an
            object with the fields as attributes (an rclpy message); NumPy arrays are
            accepted for arrays; missing fields encode as zero/empty.
        log_time_ns, publish_time_ns
            As for :meth:`write`.

        Raises
        ------
        BagError
            If the topic is unknown or a value does not fit its field.
        """
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f'topic {topic!r} was not added; call add_topic() before '
                           'write_message()')
        if isinstance(message, (bytes, bytearray, memoryview)):
            raise BagError('write_message() takes a message, not bytes (use write() for '
                           'serialized data)')
        codec = self._codecs.get(entry.msgtype)
        if codec is None:
            codec = self._codecs[entry.msgtype] = Codec(entry.msgtype)
        self.write(topic, codec.encode(message), log_time_ns, publish_time_ns)

    def flush(self) -> None:
        """Hand the open chunk to the OS now (e.g. from a timer while messages are sparse)."""
        with self._lock:
            if not self._closed and self._chunk:
                self._flush_chunk()

    def close(self) -> None:
        """Write the last chunk, the summary and the final ``metadata.yaml``; idempotent."""
        with self._lock:
            if self._closed:
                return
            try:
                if self._chunk:
                    self._flush_chunk()
                self._write_metadata_record()
                self._write_out([_record(_OP_DATA_END, _U32.pack(0))])
                self._write_summary()
            finally:
                self._release()
            self._write_yaml()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'the bag writer of {self.path} is closed')

    def _reset_chunk(self) -> None:
        self._chunk = bytearray()
        self._chunk_index: dict[int, array[int]] = {}
        self._chunk_start = 0
        self._chunk_end = 0

    def _write_out(self, parts: Sequence[bytes | bytearray | memoryview]) -> None:
        data = memoryview(b''.join(parts))
        total = len(data)
        try:
            while data:
                written = os.write(self._fd, data)
                data = data[written:]
        except OSError as exc:
            # the file now ends in a partial record: stop here, readers recover what precedes
            self._release()
            raise BagError(f'cannot write {self.mcap_path}: {exc.strerror}; the bag was closed '
                           'without its summary') from None
        self._offset += total

    def _release(self) -> None:
        self._closed = True
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def _flush_chunk(self) -> None:
        records = self._chunk
        if self._chunk_indexes:
            self._start_ns = min(self._start_ns, self._chunk_start)
            self._end_ns = max(self._end_ns, self._chunk_end)
        else:
            self._start_ns, self._end_ns = self._chunk_start, self._chunk_end
        compressed = self._compress(records) if self._compress else records
        body_head = (struct.pack('<QQQI', self._chunk_start, self._chunk_end, len(records),
                                 zlib.crc32(records))
                     + _string(self._compression) + struct.pack('<Q', len(compressed)))
        chunk_head = _RECORD_HEAD.pack(_OP_CHUNK, len(body_head) + len(compressed)) + body_head
        chunk_offset = self._offset
        chunk_length = len(chunk_head) + len(compressed)
        position = chunk_offset + chunk_length
        parts: list[bytes | bytearray] = [chunk_head, compressed]
        offsets = []
        for channel_id, entries in self._chunk_index.items():
            if sys.byteorder != 'little':
                entries.byteswap()
            raw = entries.tobytes()
            record = (_RECORD_HEAD.pack(_OP_MESSAGE_INDEX, 6 + len(raw))
                      + struct.pack('<HI', channel_id, len(raw)) + raw)
            offsets.append(struct.pack('<HQ', channel_id, position))
            position += len(record)
            parts.append(record)
        index_length = position - chunk_offset - chunk_length
        self._write_out(parts)
        offsets_map = b''.join(offsets)
        self._chunk_indexes.append(_record(_OP_CHUNK_INDEX, struct.pack(
            '<QQQQ', self._chunk_start, self._chunk_end, chunk_offset, chunk_length)
            + _U32.pack(len(offsets_map)) + offsets_map + struct.pack('<Q', index_length)
            + _string(self._compression) + struct.pack('<QQ', len(compressed), len(records))))
        self._reset_chunk()
        self._last_flush = time.monotonic()

    def _write_metadata_record(self) -> None:
        text = yaml.safe_dump(self._metadata(), sort_keys=False, default_flow_style=False)
        record = _record(_OP_METADATA, _string('rosbag2')
                         + _string_map({'serialized_metadata': text}))
        offset = self._offset
        self._write_out([record])
        self._metadata_count += 1
        self._metadata_indexes.append(_record(_OP_METADATA_INDEX, struct.pack(
            '<QQ', offset, len(record)) + _string('rosbag2')))

    def _write_summary(self) -> None:
        summary_start = self._offset
        groups: list[tuple[int, list[bytes]]] = [
            (_OP_SCHEMA, [record for _, record in self._schemas.values()]),
            (_OP_CHANNEL, [topic.record for topic in self._topics.values()]),
            (_OP_STATISTICS, [self._statistics()]),
            (_OP_CHUNK_INDEX, self._chunk_indexes),
            (_OP_METADATA_INDEX, self._metadata_indexes),
        ]
        parts: list[bytes] = []
        offsets: list[bytes] = []
        position = summary_start
        for opcode, records in groups:
            if not records:
                continue
            length = sum(len(r) for r in records)
            offsets.append(_record(_OP_SUMMARY_OFFSET, struct.pack('<BQQ', opcode, position,
                                                                   length)))
            parts.extend(records)
            position += length
        summary_offset_start = position
        parts.extend(offsets)
        footer_head = struct.pack('<BQQQ', _OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(b''.join(parts)))
        self._write_out(parts + [footer_head, _U32.pack(crc), MCAP_MAGIC])

    def _statistics(self) -> bytes:
        counts = b''.join(struct.pack('<HQ', t.channel_id, t.count)
                          for t in self._topics.values() if t.count)
        return _record(_OP_STATISTICS, struct.pack(
            '<QHIIIIQQ', self._message_count, len(self._schemas), len(self._topics), 0,
            self._metadata_count, len(self._chunk_indexes), self._start_ns, self._end_ns)
            + _U32.pack(len(counts)) + counts)

    def _metadata(self) -> dict[str, Any]:
        count = self._message_count
        start = self._start_ns if count else 0
        duration = self._end_ns - self._start_ns if count else 0
        name = self.mcap_path.name
        return {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [{
                'topic_metadata': {
                    'name': t.name, 'type': t.msgtype, 'serialization_format': 'cdr',
                    'offered_qos_profiles': t.qos, 'type_description_hash': t.type_hash,
                },
                'message_count': t.count,
            } for t in self._topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [name],
            'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': count}],
            'custom_data': dict(self.custom_data),
            'ros_distro': self.ros_distro,
        }

    def _write_yaml(self) -> None:
        """Replace metadata.yaml atomically (a reader never sees half a file)."""
        text = yaml.safe_dump({'rosbag2_bagfile_information': self._metadata()},
                              sort_keys=False, default_flow_style=False)
        target = self.path / 'metadata.yaml'
        tmp = self.path / '.metadata.yaml.tmp'
        try:
            tmp.write_text(text, encoding='utf-8')
            os.replace(tmp, target)
        except OSError as exc:
            raise BagError(f'cannot write {target}: {exc.strerror}') from None


def _timestamp(value: Any, name: str) -> int:
    try:
        stamp = int(value)
    except (TypeError, ValueError):
        raise BagError(f'{name} must be an integer number of nanoseconds, got {value!r}') from None
    if stamp != value or not 0 <= stamp < 2**64:
        raise BagError(f'{name} must be an integer in [0, 2**64) ns, got {value!r}')
    return stamp


def _compressor(name: str) -> Any:
    if name == 'none':
        return None
    if name == 'lz4':
        try:
            import lz4.frame
        except ImportError:
            raise BagError("compression 'lz4' needs the lz4 package") from None
        return lz4.frame.compress
    try:
        import zstandard
    except ImportError:
        raise BagError("compression 'zstd' needs the zstandard package") from None
    return zstandard.ZstdCompressor(level=1).compress
