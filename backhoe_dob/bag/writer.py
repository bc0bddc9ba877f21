"""Write rosbag2-compatible MCAP bags without ROS.

A bag is a directory ``<path>/`` holding ``metadata.yaml`` and the MCAP files
``<path>/<basename>_0.mcap``, ``_1.mcap``, ... (one unless the bag is split), laid out as
rosbag2 (Jazzy, storage plugin ``mcap``) lays it out:

- MCAP profile ``ros2``; one Schema record per message type (name ``pkg/msg/Type``, encoding
  ``ros2msg``, the concatenated definition of :mod:`~backhoe_dob.bag.schemas`); one Channel
  per topic (message encoding ``cdr``, metadata ``offered_qos_profiles`` as a YAML string and
  ``topic_type_hash``); messages in chunks, each chunk followed by its Message Index records;
  a ``rosbag2`` Metadata record holding the bag metadata as YAML (``serialized_metadata``);
  a summary (schemas, channels, statistics, chunk and metadata indexes, summary offsets).
  Every file of a split bag repeats the schemas and channels, so each one opens alone.
- ``metadata.yaml``: ``rosbag2_bagfile_information`` version 9 with ``storage_identifier``,
  ``duration``, ``starting_time``, ``message_count``, ``topics_with_message_count`` (each
  topic's name, type, ``serialization_format: cdr``, ``offered_qos_profiles`` as a YAML list,
  ``type_description_hash``), empty ``compression_format``/``compression_mode`` (chunk
  compression belongs to the MCAP file, as with rosbag2's storage presets),
  ``relative_file_paths``, ``files``, ``custom_data`` and ``ros_distro``.  As rosbag2 does,
  it is written when the bag is closed, never before: a bag whose writer was killed has no
  ``metadata.yaml`` (nothing that contradicts its files) until ``backhoe-dob reindex``
  writes one from what the files hold.

References
----------
MCAP specification, https://mcap.dev/spec; rosbag2 (Jazzy) ``rosbag2_storage_mcap``,
``rosbag2_cpp`` ``SequentialWriter`` and ``rosbag2_storage`` ``yaml.hpp``/``qos.cpp``.
"""
from __future__ import annotations

import math
import os
import threading
import time
from array import array
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from . import records as rec
from .codec import encoder_for, plain
import yaml

from .metadata import bag_metadata, file_info, serialized_metadata, write_metadata_yaml
from .qos import qos_profile_dict, qos_yaml
from .schemas import (BagError, Closing, message_definition, normalize_msgtype,
                      type_description_hash)

MCAP_MAGIC = rec.MAGIC
LIBRARY = 'backhoe_dob.bag (python, rosbag2-compatible)'

_MESSAGE_HEAD = rec.MESSAGE_HEAD
_MAX_CHUNK_BYTES = 8 * 1024 * 1024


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
        metadata = {'offered_qos_profiles': qos_yaml(qos), 'topic_type_hash': type_hash}
        self.record = rec.channel(channel_id, schema_id, name, 'cdr', metadata)


class BagWriter(Closing):
    """Write a rosbag2-compatible MCAP bag directory, crash-safely, optionally split.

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
    max_bag_size
        Split: start the next file ``<name>_<k>.mcap`` before a message once the current
        file holds this many bytes (0 = never), as ``ros2 bag record --max-bag-size``.
        Chunks are handed over whole, so a file may exceed it by one chunk.
    max_bag_duration
        Split: start the next file before a message whose log time is more than this many
        seconds after the current file's first (0 = never), as ``--max-bag-duration``.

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
    only a kernel crash or power loss would need one.  A killed bag has its files but no
    summary and no ``metadata.yaml``; :func:`~backhoe_dob.bag.reader.open_bag` recovers its
    complete chunks and ``backhoe-dob reindex`` makes it whole again for every reader.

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
                 ros_distro: str | None = None, max_bag_size: int = 0,
                 max_bag_duration: float = 0.0) -> None:
        if not (isinstance(flush_period_s, (int, float)) and math.isfinite(flush_period_s)
                and flush_period_s > 0):
            raise BagError(f'flush_period_s must be a positive number of seconds, '
                           f'got {flush_period_s!r}')
        if compression not in ('none', 'lz4', 'zstd'):
            raise BagError(f"compression must be 'none', 'lz4' or 'zstd', got {compression!r}")
        if not (isinstance(max_bag_size, int) and max_bag_size >= 0):
            raise BagError(f'max_bag_size must be a non-negative number of bytes, got '
                           f'{max_bag_size!r}')
        if not (isinstance(max_bag_duration, (int, float)) and math.isfinite(max_bag_duration)
                and max_bag_duration >= 0):
            raise BagError(f'max_bag_duration must be a non-negative number of seconds, got '
                           f'{max_bag_duration!r}')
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
        self._basename = self.path.resolve().name
        self._period_ns = int(round(flush_period_s * 1e9))
        self._period_s = float(flush_period_s)
        self._max_size = max_bag_size
        self._max_duration_ns = int(round(max_bag_duration * 1e9))
        self._splits = bool(max_bag_size or self._max_duration_ns)
        self._lock = threading.Lock()
        self._closed = False
        self._fd = -1
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, tuple[int, bytes]] = {}
        self._encoders: dict[str, Any] = {}
        self._files: list[dict[str, Any]] = []   # closed files, as metadata lists them
        self._message_count = 0
        self._open_file()

    # -- public API -------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        """Messages written so far (including those still in the open chunk)."""
        return self._message_count

    @property
    def mcap_path(self) -> Path:
        """The MCAP file being written (the last one once closed)."""
        return self.path / self._file_name

    @property
    def files(self) -> list[Path]:
        """Every MCAP file of the bag so far, in order."""
        return [self.path / f['path'] for f in self._files] + (
            [] if self._closed else [self.mcap_path])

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
            Offered QoS: one profile or a list of them (one per publisher, ``[]`` for none),
            each as accepted by :func:`~backhoe_dob.bag.qos.qos_profile_dict`; ``None``
            records rclpy's default profile.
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
                text = message_definition(full).encode('utf-8')
                schema_id = len(self._schemas) + 1
                record = rec.schema(schema_id, full, 'ros2msg', text)
                self._schemas[full] = (schema_id, record)
                records.append(record)
                self._file_schemas.append(record)
            channel_id = len(self._topics) + 1
            topic = _Topic(name, full, channel_id, self._schemas[full][0], offered,
                           type_description_hash(full) if type_hash is None else str(type_hash))
            self._topics[name] = topic
            records.append(topic.record)
            self._file_channels.append(topic.record)
            self._write_out(records)
            if self._max_size:
                self._estimate_metadata()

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
        pub_time = log_time if publish_time_ns is None else (
            publish_time_ns if (type(publish_time_ns) is int and 0 <= publish_time_ns < 2**64)
            else _timestamp(publish_time_ns, 'publish_time_ns'))
        with self._lock:
            if self._closed:
                self._check_open()
            if self._splits and self._file_messages and (
                    (self._max_size and self._would_overflow(len(data)))
                    or (self._max_duration_ns
                        and log_time - self._file_start > self._max_duration_ns)):
                self._split()
            chunk = self._chunk
            offset = len(chunk)
            chunk += _MESSAGE_HEAD.pack(0x05, 22 + len(data), entry.channel_id, entry.sequence,
                                        log_time, pub_time)
            chunk += data
            entry.sequence = (entry.sequence + 1) & 0xFFFFFFFF
            entry.count += 1
            cid = entry.channel_id
            index = self._chunk_index.get(cid)
            if index is None:
                index = self._chunk_index[cid] = array('Q')
            index.append(log_time)
            index.append(offset)
            self._chunk_n += 1
            self._file_counts[cid] = self._file_counts.get(cid, 0) + 1
            self._message_count += 1
            if self._file_messages == 0:
                self._file_start = self._file_end = log_time
            elif log_time > self._file_end:
                self._file_end = log_time
            elif log_time < self._file_start:
                self._file_start = log_time
            self._file_messages += 1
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

        The encoder is ``mcap_ros2``'s, built from the definition recorded in the bag's
        schema; for many messages of a fixed type, :mod:`~backhoe_dob.bag.cdr`'s encoders
        and :meth:`write` are an order of magnitude faster.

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
        encode = self._encoders.get(entry.msgtype)
        if encode is None:
            encode = self._encoders[entry.msgtype] = encoder_for(entry.msgtype)
        try:
            data = encode(plain(message))
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - mcap_ros2 raises ValueError, TypeError, ...
            raise BagError(f'cannot encode {entry.msgtype}: {exc}') from None
        self.write(topic, data, log_time_ns, publish_time_ns)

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
                self._close_file()
            finally:
                self._release()
            self._write_yaml()

    # -- internals ----------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'the bag writer of {self.path} is closed')

    def _open_file(self) -> None:
        """Start file ``<name>_<k>.mcap``: header, metadata, every schema and channel so far."""
        self._file_name = f'{self._basename}_{len(self._files)}.mcap'
        path = self.path / self._file_name
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError as exc:
            raise BagError(f'cannot create {path}: {exc.strerror}') from None
        self._offset = 0
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._file_counts: dict[int, int] = {}
        self._file_messages = 0
        self._file_start = self._file_end = 0
        self._file_schemas = [record for _, record in self._schemas.values()]
        self._file_channels = [topic.record for topic in self._topics.values()]
        self._reset_chunk()
        self._last_flush = time.monotonic()
        self._write_out([MCAP_MAGIC, rec.header('ros2', LIBRARY)])
        self._write_metadata_record()
        self._write_out(self._file_schemas + self._file_channels)
        self._estimate_metadata()

    def _close_file(self) -> None:
        """Last chunk, final metadata record, data end, summary and footer of this file."""
        if self._chunk:
            self._flush_chunk()
        self._files.append(self._file_info())
        self._write_metadata_record(final=True)
        self._write_out([rec.data_end()])
        self._write_summary()

    def _closed_size(self, data_len: int) -> int:
        """The file's size if it were closed right after a message of `data_len` bytes went
        into the pending chunk: what is written, that chunk (uncompressed: an upper bound of
        its compressed size) with its message indexes, and the tail (:meth:`_tail_bytes`)."""
        per_channel = len(self._chunk_index) + 1
        entries = self._chunk_n + 1
        return (self._offset + _CHUNK_HEAD + len(self._chunk) + 31 + data_len
                + 15 * per_channel + 16 * entries + self._tail)

    def _would_overflow(self, data_len: int) -> bool:
        """Whether the next message would take the file past ``max_bag_size``.  A compressed
        pending chunk is flushed first (it shrinks), so the limit is only split at when even
        the written chunks and this message would not fit."""
        if self._closed_size(data_len) <= self._max_size:
            return False
        if self._chunk and self._compress:
            self._flush_chunk()
            return self._closed_size(data_len) > self._max_size
        return True

    def _estimate_metadata(self) -> None:
        """Size the closing metadata record as it would be now (the files list and counts
        grow a little more: 25 % and 256 bytes of room), then :meth:`_update_tail`."""
        if not self._max_size:
            return
        text = serialized_metadata(self._metadata())
        self._meta_estimate = int(len(text) * 1.25) + 256 + 40
        self._update_tail()

    def _update_tail(self) -> None:
        """:attr:`_tail`: the bytes a close adds after the chunks: the final metadata record,
        data end, the summary (schemas, channels, statistics, chunk and metadata indexes, one
        more chunk index for the pending chunk), summary offsets, footer and magic."""
        channels = len(self._file_channels) + 1
        self._tail = (self._meta_estimate + 13
                      + sum(len(r) for r in self._file_schemas)
                      + sum(len(r) for r in self._file_channels)
                      + 57 + 10 * channels
                      + sum(len(r) for r in self._chunk_indexes)
                      + 86 + len(self._compression) + 10 * channels
                      + sum(len(r) for r in self._metadata_indexes) + 40
                      + 5 * 26 + 29 + 8)

    def _split(self) -> None:
        try:
            self._close_file()
        finally:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1
        self._open_file()

    def _file_info(self) -> dict[str, Any]:
        return file_info(self._file_name, self._file_messages, self._file_start,
                         self._file_end)

    def _reset_chunk(self) -> None:
        self._chunk = bytearray()
        self._chunk_index: dict[int, array[int]] = {}
        self._chunk_n = 0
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
        compressed = self._compress(records) if self._compress else records
        head = rec.chunk_head(self._chunk_start, self._chunk_end, records, self._compression,
                              len(compressed))
        chunk_offset = self._offset
        chunk_length = len(head) + len(compressed)
        offsets, indexes = rec.message_indexes(chunk_offset + chunk_length, self._chunk_index)
        self._write_out([head, compressed, *indexes])
        self._chunk_indexes.append(rec.chunk_index(
            self._chunk_start, self._chunk_end, chunk_offset, chunk_length, offsets,
            sum(len(index) for index in indexes), self._compression, len(compressed),
            len(records)))
        if self._max_size:
            self._tail += len(self._chunk_indexes[-1])
        self._reset_chunk()
        self._last_flush = time.monotonic()

    def _write_metadata_record(self, final: bool = False) -> None:
        """A ``rosbag2`` Metadata record.  rosbag2's MCAP storage writes one when a file opens
        and one when it closes (``update_metadata``), each ``{ROS_DISTRO: ...}``; so do we,
        the opening one with ``custom_data`` beside it (what a recovery of a killed file needs)
        and the closing one with the bag metadata as YAML (``serialized_metadata``): no record
        claims counts before they are known."""
        values = {'ROS_DISTRO': self.ros_distro}
        if final:
            values['serialized_metadata'] = serialized_metadata(self._metadata())
        elif self.custom_data:
            values['custom_data'] = yaml.safe_dump(self.custom_data, sort_keys=True)
        record = rec.metadata('rosbag2', values)
        offset = self._offset
        self._write_out([record])
        self._metadata_indexes.append(rec.metadata_index(offset, len(record), 'rosbag2'))

    def _write_summary(self) -> None:
        statistics = rec.statistics(
            self._file_messages, len(self._file_schemas), len(self._file_channels),
            len(self._metadata_indexes), len(self._chunk_indexes),
            self._file_start if self._file_messages else 0,
            self._file_end if self._file_messages else 0, self._file_counts)
        self._write_out([rec.summary(self._offset, [
            (rec.OP_SCHEMA, self._file_schemas), (rec.OP_CHANNEL, self._file_channels),
            (rec.OP_STATISTICS, [statistics]), (rec.OP_CHUNK_INDEX, self._chunk_indexes),
            (rec.OP_METADATA_INDEX, self._metadata_indexes)])])

    def _metadata(self) -> dict[str, Any]:
        files = list(self._files)
        if not self._closed and (not files or files[-1]['path'] != self._file_name):
            files.append(self._file_info())
        return bag_metadata(
            [(t.name, t.msgtype, t.qos, t.type_hash, t.count) for t in self._topics.values()],
            files, self._message_count, self.custom_data, self.ros_distro)

    def _write_yaml(self) -> None:
        write_metadata_yaml(self.path, self._metadata())


#: Bytes of a Chunk record besides its records (opcode, length, times, sizes, CRC,
#: compression name up to 4 characters).
_CHUNK_HEAD = 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8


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
