"""Read rosbag2 MCAP bags without ROS, including bags whose writer was killed.

:func:`open_bag` accepts a bag directory (with or without ``metadata.yaml``) or a bare
``.mcap`` file.  A cleanly closed file is indexed from its summary (footer → summary section →
chunk indexes and statistics).  A file without a valid footer — the writer was SIGKILLed, or
the file was cut at any byte — is read by streaming its records from the start until the
first damaged or missing one; every complete chunk before it is recovered, and
:attr:`Bag.report` says how many messages were recovered and where the damage is.

All failures raise :class:`~backhoe_dob.bag.schemas.BagError` with a one-line message.
"""
from __future__ import annotations

import heapq
import mmap
import os
import re
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .cdr import JointStateArrays, decode_joint_states
from .codec import decoder_for
from .metadata import (TopicInfo, check_listed_files, count_note, read_metadata,
                       resolve_topic, unlisted_note)
from .qos import parse_qos
from .records import (CHANNEL_OFFSET, CHUNK_INDEX_HEAD, FOOTER, INDEX_HEAD, MAGIC,
                      MAX_UNCOMPRESSED, MESSAGE_FIELDS, Chunk, Cursor, DamageError, record_at,
                      scan_messages)
from .schemas import BagError, Closing, message_definition

JOINT_STATE = 'sensor_msgs/msg/JointState'
_BATCH_BYTES = 64 << 20

@dataclass(frozen=True)
class RecoveryReport:
    """What could be read from a bag file.

    Attributes
    ----------
    recovered_messages
        Messages that can be read.
    truncated
        True if the file does not end as a closed MCAP file (cut, or the writer was killed),
        or a damaged record stopped the scan.
    message
        One sentence for a human.
    damage_offset
        Byte offset of the first unreadable record, if any.
    """

    recovered_messages: int
    truncated: bool
    message: str
    damage_offset: int | None = None


class Bag(Closing):
    """An opened bag; create it with :func:`open_bag`.

    Attributes
    ----------
    path
        What was opened (directory or file).
    mcap_path
        The MCAP file read.
    metadata
        ``rosbag2_bagfile_information`` from metadata.yaml, or ``None``.
    report
        :class:`RecoveryReport` of the file.
    """

    def __init__(self, path: Path, mcap_path: Path, metadata: dict[str, Any] | None,
                 notes: list[str]) -> None:
        self.path = path
        self.mcap_path = mcap_path
        self.metadata = metadata
        self._schemas: dict[int, tuple[str, str, bytes]] = {}
        self._channels: dict[int, tuple[str, str, int, dict[str, str]]] = {}
        self._chunks: list[Chunk] = []
        self._loose: list[tuple[int, int, int, int]] = []  # channel, log time, offset, stop
        # what a scan found (for reindex): metadata records (offset, length, name, map), the
        # offset where the readable data section ends, and a last chunk whose index group
        # may be cut
        self._metadata_records: list[tuple[int, int, str, dict[str, str]]] = []
        self._scan_end: int | None = None
        self._data_end_seen = False
        self._open_chunk: Chunk | None = None
        self._counts: dict[int, int] = {}
        self._decoders: dict[str, Any] = {}
        self._start_time = 0
        self._end_time = 0
        self._mm: mmap.mmap | None = None
        self._threads: Any = None
        self._buf: NDArray[np.uint8] | None = None
        try:
            size = mcap_path.stat().st_size
        except OSError as exc:
            raise BagError(f'cannot read {mcap_path}: {exc.strerror}') from None
        if size == 0:
            raise BagError(f'{mcap_path} is empty (0 bytes): no MCAP data was ever written')
        try:
            with open(mcap_path, 'rb') as f:
                self._mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError) as exc:
            raise BagError(f'cannot read {mcap_path}: {exc}') from None
        self._size = len(self._mm)
        self._buf = np.frombuffer(self._mm, dtype=np.uint8)
        try:
            self.report = self._index(notes)
            if hasattr(mmap, 'MADV_DONTNEED'):  # the index touched every chunk's page(s)
                self._mm.madvise(mmap.MADV_DONTNEED)
        except BagError:
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001 - a corrupt file must end as one BagError
            self.close()
            raise BagError(f'{mcap_path} cannot be read: {type(exc).__name__}: {exc}') from None

    # -- public API -------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        """Messages readable in the bag."""
        return sum(self._counts.values())

    @property
    def start_time_ns(self) -> int:
        """Earliest log time (0 if empty)."""
        return self._start_time

    @property
    def end_time_ns(self) -> int:
        """Latest log time (0 if empty)."""
        return self._end_time

    def topics(self) -> dict[str, TopicInfo]:
        """Topics with their types, readable message counts and offered QoS."""
        result: dict[str, TopicInfo] = {}
        for channel_id, (topic, encoding, schema_id, meta) in self._channels.items():
            count = self._counts.get(channel_id, 0)
            if topic in result:  # several channels on one topic: add them up
                result[topic] = replace(result[topic],
                                        message_count=result[topic].message_count + count)
                continue
            result[topic] = TopicInfo(topic, self._msgtype(schema_id), count, encoding,
                                      parse_qos(meta.get('offered_qos_profiles', '')),
                                      meta.get('topic_type_hash', ''))
        return result

    def messages(self, topics: str | Iterable[str] | None = None
                 ) -> Iterator[tuple[str, str, int, bytes]]:
        """Yield ``(topic, msgtype, log_time_ns, cdr_bytes)`` in log-time order.

        Parameters
        ----------
        topics
            A topic name, several, or ``None`` for all.  A relative name (``joint_states``)
            also matches ``/joint_states`` or a unique ``/<ns>/joint_states``.

        Raises
        ------
        BagError
            If a topic is not in the bag, the bag is closed, or a chunk is corrupt.
        """
        wanted = self._select(topics)
        names = {cid: (self._channels[cid][0], self._msgtype(self._channels[cid][2]))
                 for cid in wanted}
        return self._merge(wanted, names)

    def decode(self, msgtype: str, data: bytes | memoryview) -> Any:
        """Decode CDR ``data`` of type ``msgtype`` with the bag's own schema.

        Returns
        -------
        object
            The message, fields as attributes (``mcap_ros2``'s decoded message: nested
            messages as objects, arrays as lists).

        Raises
        ------
        BagError
            If the bag has no schema for ``msgtype`` or the data does not match it.
        """
        decoder = self._decoders.get(msgtype)
        if decoder is None:
            decoder = self._decoders[msgtype] = decoder_for(msgtype, self._schema_text(msgtype))
        return decoder(data)

    def joint_states(self, topic: str = 'joint_states') -> JointStateArrays:
        """All ``sensor_msgs/msg/JointState`` messages of ``topic`` as arrays, in log-time order.

        Vectorized (see :func:`~backhoe_dob.bag.cdr.decode_joint_states`): a one-hour 1 kHz
        topic decodes in seconds.

        Raises
        ------
        BagError
            If the topic is missing, is not a standard JointState, or names other joints.
        """
        name = self._resolve(topic, self._topic_names())
        return _concat_sorted([batch[name] for batch in self.joint_state_batches([name])])

    def joint_state_batches(self, topics: Sequence[str], max_bytes: int = _BATCH_BYTES
                            ) -> Iterator[dict[str, JointStateArrays]]:
        """The JointState messages of several topics, read together batch by batch.

        Parameters
        ----------
        topics
            Topic names (relative names resolve as in :meth:`messages`).
        max_bytes
            About this much of records per batch (bounds the memory).

        Yields
        ------
        dict
            Resolved topic name -> :class:`~backhoe_dob.bag.cdr.JointStateArrays` of the
            batch (with ``log_time_ns``), each in log-time order; every topic in every batch
            (possibly empty).  Columns keep the order of the topic's first message.

        Raises
        ------
        BagError
            If a topic is missing, is not a standard JointState, or names other joints.
        """
        available = self._topic_names()
        names = [self._resolve(t, available) for t in topics]
        by_channel: dict[int, str] = {}
        for name in names:
            for cid in self._select(name):
                self._check_joint_state(cid)
                by_channel[cid] = name
        columns: dict[str, tuple[str, ...] | None] = {name: None for name in names}
        for buf, offsets, lengths, times, cids in self._batches(set(by_channel), max_bytes):
            out = {}
            for name in names:
                mine = [cid for cid, owner in by_channel.items() if owner == name]
                order = np.flatnonzero(np.isin(cids, mine))
                order = order[np.argsort(times[order], kind='stable')]
                part = decode_joint_states(buf, offsets[order], lengths[order],
                                           names=columns[name])
                if columns[name] is None and len(part):
                    columns[name] = part.names
                out[name] = replace(part, log_time_ns=times[order])
            yield out

    def _topic_names(self) -> list[str]:
        return sorted({t for t, _, _, _ in self._channels.values()})

    def close(self) -> None:
        """Release the file; idempotent."""
        if self._threads is not None:
            self._threads.shutdown()
            self._threads = None
        self._buf = None
        if self._mm is not None:
            try:
                self._mm.close()
            except BufferError:  # a NumPy view is still alive; the GC will release it
                pass
            self._mm = None

    def __repr__(self) -> str:
        return (f'<Bag {str(self.path)!r}: {self.message_count} messages on '
                f'{len(self.topics())} topics{", truncated" if self.report.truncated else ""}>')

    # -- indexing -----------------------------------------------------------------------------

    def _index(self, notes: list[str]) -> RecoveryReport:
        mm, size = self._mm, self._size
        head = bytes(mm[:8])
        if head != MAGIC[:len(head)]:
            raise BagError(f'{self.mcap_path} is not an MCAP file (it does not start with the '
                           'MCAP magic bytes)')
        if size < 8:
            return self._finish_stream(notes, size, 'the file ends inside the MCAP magic')
        summary_problem = ''
        try:
            if self._read_summary():
                return self._finish_summary(notes)
            summary_problem = 'no summary section'
        except DamageError as damage:
            summary_problem = damage.reason
        self._schemas.clear()
        self._channels.clear()
        self._chunks.clear()
        self._loose.clear()
        return self._stream(notes, summary_problem)

    def _footer(self) -> tuple[int, int, int, int] | None:
        size = self._size
        if size < 8 + 9 + 29 or bytes(self._mm[size - 8:]) != MAGIC:
            return None
        footer_pos = size - 8 - 29
        opcode, length, summary_start, offsets_start, crc = FOOTER.unpack_from(
            self._mm, footer_pos)
        if opcode != 0x02 or length != 20:
            return None
        return footer_pos, summary_start, offsets_start, crc

    def _read_summary(self) -> bool:
        footer = self._footer()
        if footer is None:
            raise DamageError(self._size, 'the file does not end with an MCAP footer')
        footer_pos, summary_start, offsets_start, crc = footer
        if summary_start == 0:
            return False
        if not 8 < summary_start <= footer_pos:
            raise DamageError(footer_pos, 'the footer points outside the file')
        summary_end = offsets_start if offsets_start else footer_pos
        if not summary_start <= summary_end <= footer_pos:
            raise DamageError(footer_pos, 'the footer points outside the file')
        if crc and zlib.crc32(self._mm[summary_start:footer_pos + 25]) != crc:
            raise DamageError(summary_start, 'the summary fails its CRC')
        statistics = None
        pos = summary_start
        chunk_count = 0
        while pos < summary_end:
            opcode, body, stop = record_at(self._mm, pos, summary_end)
            cursor = Cursor(self._mm, body, stop)
            if opcode == 0x03:
                self._add_schema(cursor)
            elif opcode == 0x04:
                self._add_channel(cursor)
            elif opcode == 0x08:
                self._add_chunk_index(cursor)
                chunk_count += 1
                if chunk_count % 4096 == 0 and hasattr(mmap, 'MADV_DONTNEED'):
                    # each chunk header read maps the pages around it: let them go
                    self._mm.madvise(mmap.MADV_DONTNEED)
            elif opcode == 0x0B:
                statistics = self._statistics(cursor)
            elif opcode == 0x0D:
                self._add_metadata_index(cursor)
            pos = stop
        for chunk in self._chunks:
            for cid in (chunk.index or {}):
                if cid not in self._channels:
                    raise DamageError(chunk.offset, f'a chunk index names unknown channel {cid}')
        if statistics is None:
            if chunk_count == 0:
                return False
            self._count_from_chunks()
        else:
            total, counts, start, end = statistics
            indexed = chunk_count > 0 or total == 0
            if not indexed:
                return False  # messages outside chunks: only a scan finds them
            self._counts = {cid: n for cid, n in counts.items() if n}
            if not counts and total:
                self._count_from_chunks()
            self._start_time, self._end_time = start, end
        return True

    def _finish_summary(self, notes: list[str]) -> RecoveryReport:
        if not self._counts and self._chunks:
            self._count_from_chunks()
        if self._chunks and not self._start_time and not self._end_time:
            self._start_time = min(c.start_time for c in self._chunks)
            self._end_time = max(c.end_time for c in self._chunks)
        self._chunks.sort(key=lambda c: (c.start_time, c.offset))
        self._check_encodings()
        count = self.message_count
        note = ''.join(f' ({n})' for n in notes)
        return RecoveryReport(count, False, f'{self.mcap_path.name} was closed cleanly: '
                              f'{count} messages on {len(self.topics())} topics{note}.')

    def _stream(self, notes: list[str], summary_problem: str) -> RecoveryReport:
        mm, size = self._mm, self._size
        pos = 8
        try:
            opcode, _, stop = record_at(mm, pos, size)
            if opcode != 0x01:
                raise BagError(f'{self.mcap_path} is not an MCAP file (no header record)')
            pos = stop
        except DamageError:
            return self._finish_stream(notes, pos, 'the file ends inside the MCAP header')
        last: Chunk | None = None
        ended = False
        reason = ''
        try:
            while pos < size:
                opcode, body, stop = record_at(mm, pos, size)
                cursor = Cursor(mm, body, stop)
                if opcode == 0x07:
                    if last is None or last.index is None:
                        pass  # an index of a chunk we could not use
                    else:
                        cid = cursor.u16()
                        nbytes = cursor.u32()
                        if nbytes % 16 or body + 6 + nbytes > stop:
                            raise DamageError(pos, 'a message index record is malformed')
                        last.index[cid] = pos
                        last.counts[cid] = last.counts.get(cid, 0) + nbytes // 16
                        last.index_end = stop
                    pos = stop
                    continue
                if last is not None:
                    self._settle_chunk(last)  # its index group is complete
                    last = None
                if opcode == 0x03:
                    self._add_schema(cursor)
                elif opcode == 0x04:
                    self._add_channel(cursor)
                elif opcode == 0x05:
                    if stop - body < 22:
                        raise DamageError(pos, 'a message record is too short')
                    channel, _, log_time, _ = MESSAGE_FIELDS.unpack_from(mm, body)
                    if channel not in self._channels:
                        raise DamageError(pos, f'a message refers to unknown channel {channel}')
                    self._loose.append((channel, log_time, pos, stop))
                elif opcode == 0x06:
                    chunk = Chunk(pos, cursor)
                    self._check_chunk(chunk)
                    self._chunks.append(chunk)
                    last = chunk
                elif opcode == 0x0C:
                    name = cursor.string()
                    self._metadata_records.append((pos, stop - pos, name, cursor.string_map()))
                elif opcode in (0x0F, 0x02):
                    ended = True
                    self._scan_end = pos
                    pos = stop
                    break
                elif opcode in (0x00, 0x01):
                    raise DamageError(pos, f'a record has the invalid opcode 0x{opcode:02x}')
                pos = stop
        except DamageError as damage:
            pos = damage.offset
            reason = damage.reason
        if last is not None:
            last.index = None  # its index group may be cut: count by scanning
            self._open_chunk = last
            try:
                self._settle_chunk(last)
            except DamageError as damage:
                pos, reason = damage.offset, damage.reason
                ended = False
                self._open_chunk = None
        if not ended:
            self._scan_end = pos
        self._data_end_seen = ended
        # a chunk that failed to settle (and anything after the damage) is dropped
        self._chunks = [c for c in self._chunks if c.offset < pos]
        self._loose = [m for m in self._loose if m[2] < pos]
        self._metadata_records = [m for m in self._metadata_records if m[0] < pos]
        for channel, _, _, _ in self._loose:
            self._counts[channel] = self._counts.get(channel, 0) + 1
        self._chunks.sort(key=lambda c: (c.start_time, c.offset))
        times = [(c.start_time, c.end_time) for c in self._chunks if any(c.counts.values())]
        times += [(t, t) for _, t, _, _ in self._loose]
        if times:
            self._start_time = min(t[0] for t in times)
            self._end_time = max(t[1] for t in times)
        if ended:
            truncated = self._footer() is None
            return self._finish_stream(notes, pos if truncated else None,
                                       summary_problem or 'no summary section', complete=True)
        return self._finish_stream(notes, pos, reason or 'the file ends after a complete record')

    def _finish_stream(self, notes: list[str], damage: int | None, reason: str,
                       complete: bool = False) -> RecoveryReport:
        self._check_encodings()
        count = self.message_count
        name = self.mcap_path.name
        note = ''.join(f' ({n})' for n in notes)
        if complete and damage is None:
            return RecoveryReport(count, False, f'{name} has no usable summary ({reason}); '
                                  f'scanning it found all {count} messages{note}.')
        if complete:
            return RecoveryReport(count, True, f'{name} was cut after its data section '
                                  f'({reason}); all {count} messages were recovered{note}.',
                                  damage)
        last = (f', the last at log time {self._end_time} ns' if count else '')
        return RecoveryReport(
            count, True, f'{name} is truncated (writer killed or file cut): {reason} at byte '
            f'{damage} of {self._size}; recovered {count} messages from the complete chunks '
            f'before it{last}{note}.', damage)

    def _add_schema(self, cursor: Cursor) -> None:
        sid = cursor.u16()
        name = cursor.string()
        encoding = cursor.string()
        data = cursor.raw(cursor.u32())
        if sid:
            self._schemas[sid] = (name, encoding, data)

    def _add_channel(self, cursor: Cursor) -> None:
        cid = cursor.u16()
        sid = cursor.u16()
        topic = cursor.string()
        encoding = cursor.string()
        meta = cursor.string_map()
        if sid and sid not in self._schemas:
            raise DamageError(cursor.pos, f'channel {topic!r} refers to unknown schema {sid}')
        self._channels[cid] = (topic, encoding, sid, meta)

    def _add_chunk_index(self, cursor: Cursor) -> None:
        _, _, offset, length, nbytes = CHUNK_INDEX_HEAD.unpack_from(cursor.data,
                                                                     cursor.take(36))
        start = cursor.take(nbytes)
        if nbytes % 10:
            raise DamageError(start, 'a chunk index has a malformed offset map')
        offsets = dict(CHANNEL_OFFSET.iter_unpack(cursor.data[start:start + nbytes]))
        if offset + length > self._size:
            raise DamageError(offset, 'a chunk index points outside the file')
        opcode, body, end = record_at(self._mm, offset, offset + length)
        if opcode != 0x06:
            raise DamageError(offset, 'a chunk index does not point at a chunk')
        chunk = Chunk(offset, Cursor(self._mm, body, end))
        chunk.index = offsets if offsets else None
        for where in offsets.values():
            if not 0 < where < self._size - 15:
                raise DamageError(offset, 'a message index offset points outside the file')
        self._chunks.append(chunk)

    def _add_metadata_index(self, cursor: Cursor) -> None:
        offset, length = cursor.u64(), cursor.u64()
        if offset + length > self._size:
            raise DamageError(cursor.pos, 'a metadata index points outside the file')
        opcode, body, stop = record_at(self._mm, offset, offset + length)
        if opcode != 0x0C:
            raise DamageError(offset, 'a metadata index does not point at a metadata record')
        record = Cursor(self._mm, body, stop)
        name = record.string()
        self._metadata_records.append((offset, length, name, record.string_map()))

    def _statistics(self, cursor: Cursor) -> tuple[int, dict[int, int], int, int]:
        total = cursor.u64()
        cursor.u16()
        cursor.u32()
        cursor.u32()
        cursor.u32()
        cursor.u32()
        start, end = cursor.u64(), cursor.u64()
        stop = cursor.pos + cursor.u32()
        counts: dict[int, int] = {}
        while cursor.pos < stop:
            cid = cursor.u16()
            counts[cid] = cursor.u64()
        return total, counts, start, end

    def _check_chunk(self, chunk: Chunk) -> None:
        """Decompress and CRC-check a chunk found by streaming (damage stops the scan)."""
        try:
            records = self._records(chunk)
        except BagError as exc:
            raise DamageError(chunk.offset, str(exc)) from None
        del records

    def _settle_chunk(self, chunk: Chunk) -> None:
        """Fix a streamed chunk's per-channel counts, scanning it when its index is unusable
        or names channels not yet seen (defined inside the chunk).
        """
        if chunk.index and all(cid in self._channels for cid in chunk.index):
            for cid, n in chunk.counts.items():
                self._counts[cid] = self._counts.get(cid, 0) + n
            return
        chunk.index = None
        chunk.counts = {}
        try:
            buf, base = self._records(chunk)
        except BagError as exc:
            raise DamageError(chunk.offset, str(exc)) from None

        def other(opcode: int, body: int, stop: int) -> None:
            if opcode == 0x03:
                self._add_schema(Cursor(buf, body, stop))
            elif opcode == 0x04:
                self._add_channel(Cursor(buf, body, stop))

        try:
            channels, _, _, _ = scan_messages(buf, base, base + chunk.uncompressed_size, other)
        except DamageError as damage:
            raise DamageError(chunk.offset,
                               f'chunk records are malformed ({damage.reason})') from None
        counts: dict[int, int] = {}
        for cid in channels:
            counts[cid] = counts.get(cid, 0) + 1
        for cid in counts:
            if cid not in self._channels:
                raise DamageError(chunk.offset, f'a message refers to unknown channel {cid}')
        chunk.counts = counts
        for cid, n in counts.items():
            self._counts[cid] = self._counts.get(cid, 0) + n

    def _count_from_chunks(self) -> None:
        self._counts = {}
        for chunk in self._chunks:
            self._chunk_tables(chunk, None)  # fills chunk.counts
            for cid, n in chunk.counts.items():
                self._counts[cid] = self._counts.get(cid, 0) + n

    def _check_encodings(self) -> None:
        for topic, encoding, sid, _ in self._channels.values():
            if encoding != 'cdr':
                raise BagError(f'{self.mcap_path} is not a ROS 2 bag: topic {topic!r} has '
                               f'message encoding {encoding!r}, not cdr')
            if sid and self._schemas[sid][1] not in ('ros2msg', 'ros2idl'):
                raise BagError(f'{self.mcap_path} is not a ROS 2 bag: the schema of topic '
                               f'{topic!r} is {self._schemas[sid][1]!r}, not ros2msg')

    # -- reading ------------------------------------------------------------------------------

    def _open_mm(self) -> mmap.mmap:
        if self._mm is None:
            raise BagError(f'the bag {self.path} is closed')
        return self._mm

    def _msgtype(self, schema_id: int) -> str:
        return self._schemas[schema_id][0] if schema_id in self._schemas else ''

    def _records(self, chunk: Chunk) -> tuple[Any, int]:
        """The chunk's uncompressed records as (buffer, start offset in it)."""
        mm = self._open_mm()
        start, size = chunk.records_start, chunk.compressed_size
        if chunk.compression == '':
            self._verify(chunk, None)
            return mm, start
        view = memoryview(mm)
        raw = view[start:start + size]
        try:
            if chunk.compression == 'lz4':
                import lz4.frame
                data = lz4.frame.decompress(raw)
            else:
                import zstandard
                data = zstandard.ZstdDecompressor().decompress(
                    raw, max_output_size=chunk.uncompressed_size)
        except ImportError as exc:
            raise BagError(f'reading {chunk.compression} chunks needs {exc.name}') from None
        except Exception as exc:  # noqa: BLE001 - lz4 and zstandard raise their own types
            raise BagError(f'the {chunk.compression} chunk at byte {chunk.offset} does not '
                           f'decompress: {exc}') from None
        finally:
            raw.release()
            view.release()
        if len(data) != chunk.uncompressed_size:
            raise BagError(f'the chunk at byte {chunk.offset} decompresses to {len(data)} '
                           f'bytes, not {chunk.uncompressed_size}')
        self._verify(chunk, data)
        return data, 0

    def _verify(self, chunk: Chunk, data: bytes | None) -> None:
        """Check the chunk's CRC (of ``data``, or of its bytes in the file) once."""
        if chunk.verified or not chunk.crc:
            return
        if data is None:
            with memoryview(self._open_mm()) as view:
                crc = zlib.crc32(view[chunk.records_start:chunk.records_start
                                      + chunk.compressed_size])
        else:
            crc = zlib.crc32(data)
        if crc != chunk.crc:
            raise BagError(f'the chunk at byte {chunk.offset} fails its CRC (the file is '
                           'corrupt)')
        chunk.verified = True

    def _chunk_tables(self, chunk: Chunk, wanted: set[int] | None
                      ) -> dict[int, tuple[Any, NDArray[np.int64], NDArray[np.int64],
                                           NDArray[np.int64]]]:
        """Per channel: (buffer, record offsets, record ends, log times) of a chunk's messages,
        from the message indexes when they check out, else by scanning the records.
        """
        buf, base = self._records(chunk)
        end = base + chunk.uncompressed_size
        tables = {}
        if chunk.index is not None:
            try:
                mm = self._open_mm()
                for cid, where in chunk.index.items():
                    if wanted is not None and cid not in wanted:
                        continue
                    cursor = Cursor(mm, where, self._size)
                    if cursor.u8() != 0x07:
                        raise DamageError(where, 'no message index')
                    cursor.u64()
                    if cursor.u16() != cid:
                        raise DamageError(where, 'wrong channel')
                    nbytes = cursor.u32()
                    start = cursor.take(nbytes)
                    if nbytes % 16:
                        raise DamageError(where, 'bad length')
                    entries = np.frombuffer(mm, '<u8', nbytes // 8, start).reshape(-1, 2)
                    rec = entries[:, 1].astype(np.int64) + base
                    times = entries[:, 0].astype(np.int64)
                    if rec.size and (rec.min() < base or rec.max() > end - 31):
                        raise DamageError(where, 'offsets outside the chunk')
                    if rec.size:
                        array = self._buf if buf is mm else np.frombuffer(buf, np.uint8)
                        head = np.lib.stride_tricks.sliding_window_view(array, 31)[rec]
                    else:
                        head = np.zeros((0, 31), np.uint8)
                    lengths = np.ascontiguousarray(head[:, 1:9]).view('<u8')[:, 0]
                    channel = np.ascontiguousarray(head[:, 9:11]).view('<u2')[:, 0]
                    if (lengths > MAX_UNCOMPRESSED).any():
                        raise DamageError(where, 'index does not match the records')
                    stops = rec + 9 + lengths.astype(np.int64)
                    if ((head[:, 0] != 0x05).any() or (channel != cid).any()
                            or (lengths < 22).any() or (stops > end).any()):
                        raise DamageError(where, 'index does not match the records')
                    tables[cid] = (buf, rec, stops, times)
                    chunk.counts[cid] = rec.shape[0]
                if wanted is None:
                    chunk.index_checked = True
                return tables
            except DamageError:
                tables = {}
        try:
            channels, times_l, offsets, stops_l = scan_messages(buf, base, end)
        except DamageError as damage:
            raise BagError(f'the chunk at byte {chunk.offset} is corrupt ({damage.reason})'
                           ) from None
        ch = np.asarray(channels, np.int64)
        all_times = np.asarray(times_l, np.uint64).astype(np.int64)
        all_offsets = np.asarray(offsets, np.int64)
        all_stops = np.asarray(stops_l, np.int64)
        chunk.counts = {}
        for cid in np.unique(ch).tolist():
            mask = ch == cid
            chunk.counts[cid] = int(mask.sum())
            if wanted is None or cid in wanted:
                tables[cid] = (buf, all_offsets[mask], all_stops[mask], all_times[mask])
        return tables

    def _select(self, topics: str | Iterable[str] | None) -> set[int]:
        self._open_mm()
        if topics is None:
            return set(self._channels)
        names = [topics] if isinstance(topics, str) else list(topics)
        wanted: set[int] = set()
        available = sorted({t for t, _, _, _ in self._channels.values()})
        for name in names:
            match = self._resolve(name, available)
            wanted |= {cid for cid, c in self._channels.items() if c[0] == match}
        return wanted

    def _resolve(self, name: str, available: list[str]) -> str:
        return resolve_topic(name, available, self.path)

    def _merge(self, wanted: set[int], names: dict[int, tuple[str, str]]
               ) -> Iterator[tuple[str, str, int, bytes]]:
        sources: list[tuple[int, int, Any]] = []  # start time, file offset, chunk or None
        for chunk in self._chunks:
            if chunk.index is None or any(cid in wanted for cid in chunk.index):
                sources.append((chunk.start_time, chunk.offset, chunk))
        loose = [m for m in self._loose if m[0] in wanted]
        if loose:
            sources.append((min(m[1] for m in loose), loose[0][2], None))
        sources.sort(key=lambda s: (s[0], s[1]))
        pending: list[tuple[int, int, int, int, bytes]] = []
        for i, (start, _, chunk) in enumerate(sources):
            while pending and pending[0][0] <= start:
                t, _, _, cid, data = heapq.heappop(pending)
                yield names[cid][0], names[cid][1], t, data
            rows = self._source_rows(chunk, loose, wanted)
            if not rows:
                continue
            nxt = sources[i + 1][0] if i + 1 < len(sources) else None
            last_time = rows[-1][0]
            if not pending and (nxt is None or last_time <= nxt):
                for t, _, _, cid, data in rows:
                    yield names[cid][0], names[cid][1], t, data
            else:
                for row in rows:
                    heapq.heappush(pending, row)
        while pending:
            t, _, _, cid, data = heapq.heappop(pending)
            yield names[cid][0], names[cid][1], t, data

    def _source_rows(self, chunk: Chunk | None, loose: list[tuple[int, int, int, int]],
                     wanted: set[int]) -> list[tuple[int, int, int, int, bytes]]:
        """Sorted (log time, chunk offset, record offset, channel, data) of one source."""
        mm = self._open_mm()
        rows = []
        if chunk is None:
            for cid, t, pos, stop in loose:
                rows.append((t, 0, pos, cid, bytes(mm[pos + 31:stop])))
        else:
            for cid, (buf, rec, stops, times) in self._chunk_tables(chunk, wanted).items():
                for t, pos, stop in zip(times.tolist(), rec.tolist(), stops.tolist(),
                                        strict=True):
                    rows.append((t, chunk.offset, pos, cid, bytes(buf[pos + 31:stop])))
        rows.sort(key=lambda r: (r[0], r[1], r[2]))
        return rows

    def _batches(self, channels: set[int], max_bytes: int = _BATCH_BYTES
                 ) -> Iterator[tuple[NDArray[np.uint8], NDArray[np.int64], NDArray[np.int64],
                                     NDArray[np.int64], NDArray[np.int64]]]:
        """(buffer, data offsets, data lengths, log times, channel ids) of the channels'
        messages, group of chunks by group of chunks (in file order, about ``max_bytes`` of
        records each), so a long bag streams through bounded memory.

        Within a group, chunks with message indexes are read with a few NumPy operations
        for all of them at once (uncompressed chunks straight from the mapped file,
        compressed ones decompressed into one buffer); chunks without a usable index are
        scanned.  Rows are in index order within a chunk, not sorted by log time.
        """
        self._open_mm()
        group: list[Chunk] = []
        size = 0
        for chunk in sorted(self._chunks, key=lambda c: c.offset):
            if chunk.index is not None and not any(cid in channels for cid in chunk.index):
                continue
            group.append(chunk)
            size += chunk.uncompressed_size
            if size >= max_bytes:
                yield from self._group_batches(group, channels)
                group, size = [], 0
        if group:
            yield from self._group_batches(group, channels)
        loose = [m for m in self._loose if m[0] in channels]
        if loose:
            rec = np.array([m[2] for m in loose], np.int64)
            stops = np.array([m[3] for m in loose], np.int64)
            yield (self._buf, rec + 31, stops - rec - 31,
                   np.array([m[1] for m in loose], np.int64),
                   np.array([m[0] for m in loose], np.int64))

    def _group_batches(self, group: list[Chunk], channels: set[int]
                       ) -> Iterator[tuple[NDArray[np.uint8], NDArray[np.int64],
                                           NDArray[np.int64], NDArray[np.int64],
                                           NDArray[np.int64]]]:
        plain = [c for c in group if not c.compression]
        packed = [c for c in group if c.compression]
        if plain:
            for chunk in plain:
                self._verify(chunk, None)
            yield self._rows(self._buf, plain, [c.records_start for c in plain], channels)
            self._release_pages(plain)
        if packed:
            sizes = [c.uncompressed_size for c in packed]
            bases = np.cumsum([0] + sizes[:-1]).tolist()
            joined = np.empty(sum(sizes), np.uint8)

            def unpack(part: range) -> None:
                for k in part:  # zstandard, lz4 and zlib.crc32 release the GIL
                    joined[bases[k]:bases[k] + sizes[k]] = np.frombuffer(
                        self._records(packed[k])[0], np.uint8)
            half = len(packed) // 2
            if half >= 4:  # two threads: the machine has two cores
                pool = self._pool()
                futures = [pool.submit(unpack, range(0, half)),
                           pool.submit(unpack, range(half, len(packed)))]
                for future in futures:
                    future.result()
            else:
                unpack(range(len(packed)))
            yield self._rows(joined, packed, bases, channels)
            self._release_pages(packed)

    def _pool(self) -> Any:
        if self._threads is None:
            from concurrent.futures import ThreadPoolExecutor
            self._threads = ThreadPoolExecutor(2, thread_name_prefix='bag-decompress')
        return self._threads

    def _release_pages(self, chunks: list[Chunk]) -> None:
        """Drop the chunks' pages from this process's mapping once read (they stay in the
        page cache): a long bag then streams through a bounded resident set."""
        if self._mm is None or not hasattr(mmap, 'MADV_DONTNEED'):
            return
        lo = min(c.offset for c in chunks) // mmap.PAGESIZE * mmap.PAGESIZE
        hi = max(c.index_end for c in chunks)
        try:
            self._mm.madvise(mmap.MADV_DONTNEED, lo, hi - lo)
        except (OSError, ValueError):
            pass

    def _rows(self, buf: NDArray[np.uint8], chunks: list[Chunk], bases: list[int],
              channels: set[int]) -> tuple[NDArray[np.uint8], NDArray[np.int64],
                                           NDArray[np.int64], NDArray[np.int64],
                                           NDArray[np.int64]]:
        """The channels' messages of ``chunks``, whose records start at ``bases`` in
        ``buf``: from their message indexes, checked against the records all at once, or by
        scanning the chunks whose index is missing or does not check out."""
        items: list[tuple[int, int, int, NDArray[np.uint64]]] = []
        owners: list[int] = []
        scan: set[int] = set()
        for k, chunk in enumerate(chunks):
            if chunk.index is None:
                scan.add(k)
                continue
            mine: list[tuple[int, int, int, NDArray[np.uint64]]] | None = []
            for cid in channels:
                where = chunk.index.get(cid)
                if where is None:
                    continue
                entries = self._index_entries(where, cid)
                if entries is None:
                    mine = None
                    break
                mine.append((bases[k], bases[k] + chunk.uncompressed_size, cid, entries))
            if mine is None:
                scan.add(k)
            else:
                items.extend(mine)
                owners.extend([k] * len(mine))
        parts = []
        if items:
            rec, stops, times, cids, bad = _check_entries(buf, items)
            parts.append((rec, stops, times, cids))
            scan.update(owners[i] for i in bad)
        wanted = np.array(sorted(channels), np.int64)
        for k in sorted(scan):
            chunk = chunks[k]
            try:
                ch, times_l, offsets, stops_l = scan_messages(
                    buf, bases[k], bases[k] + chunk.uncompressed_size)
            except DamageError as damage:
                raise BagError(f'the chunk at byte {chunk.offset} is corrupt ({damage.reason})'
                               ) from None
            ch_a = np.asarray(ch, np.int64)
            keep = np.isin(ch_a, wanted)
            parts.append((np.asarray(offsets, np.int64)[keep],
                          np.asarray(stops_l, np.int64)[keep],
                          np.asarray(times_l, np.uint64).astype(np.int64)[keep], ch_a[keep]))
        if not parts:
            empty = np.empty(0, np.int64)
            return buf, empty, empty, empty, empty
        rec = np.concatenate([p[0] for p in parts])
        stops = np.concatenate([p[1] for p in parts])
        return (buf, rec + 31, stops - rec - 31, np.concatenate([p[2] for p in parts]),
                np.concatenate([p[3] for p in parts]))

    def _index_entries(self, where: int, cid: int) -> NDArray[np.uint64] | None:
        """The (log time, offset) pairs of a Message Index record, or None if it is not one."""
        if where + 15 > self._size:
            return None
        opcode, length, channel, nbytes = INDEX_HEAD.unpack_from(self._mm, where)
        if (opcode != 0x07 or channel != cid or nbytes % 16 or length < 6 + nbytes
                or where + 15 + nbytes > self._size):
            return None
        return np.frombuffer(self._mm, '<u8', nbytes // 8, where + 15)

    def _schema_text(self, msgtype: str) -> str:
        schema = next((s for s in self._schemas.values() if s[0] == msgtype), None)
        if schema is None:
            raise BagError(f'{self.path} has no schema for {msgtype!r}')
        if schema[1] != 'ros2msg':
            raise BagError(f'the schema of {msgtype} is {schema[1]!r}; only ros2msg can be '
                           'decoded')
        try:
            return schema[2].decode('utf-8')
        except UnicodeDecodeError:
            raise BagError(f'the schema of {msgtype} is not UTF-8 text') from None

    def _check_joint_state(self, cid: int) -> None:
        topic, _, sid, _ = self._channels[cid]
        msgtype = self._msgtype(sid)
        if msgtype != JOINT_STATE:
            raise BagError(f'topic {topic!r} has type {msgtype or "unknown"}, not {JOINT_STATE}')
        name, encoding, data = self._schemas[sid]
        try:
            text = data.decode('utf-8')
        except UnicodeDecodeError:
            raise BagError(f'the schema of {topic!r} is not UTF-8 text') from None
        check_joint_state_schema(topic, text)


def _fields(text: str, msgtype: str) -> dict[str, Any]:
    """Field lists of a concatenated ros2msg definition (the independent ``rosbags`` parser)."""
    from rosbags.typesys import get_types_from_msg

    try:
        return {name: fields for name, (_consts, fields) in
                get_types_from_msg(text, msgtype).items()}
    except Exception as exc:  # noqa: BLE001 - rosbags raises its own parse errors
        raise BagError(f'cannot parse the definition of {msgtype}: '
                       f'{" ".join(str(exc).split())}') from None


def check_joint_state_schema(topic: str, text: str) -> None:
    """Raise :class:`BagError` unless ``text`` defines the standard JointState (its Header and
    Time too) as the installed definition does, so the bulk decoder's layout holds."""
    try:
        fields = _fields(text, JOINT_STATE)
    except BagError as exc:
        raise BagError(f'the schema of {topic!r} is not a readable JointState: {exc}') from None
    expected = _fields(message_definition(JOINT_STATE), JOINT_STATE)
    for key in (JOINT_STATE, 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time'):
        if fields.get(key) != expected[key]:
            raise BagError(f'the schema of {topic!r} is not the standard {JOINT_STATE} '
                           f'(its {key} differs)')


def _check_entries(buf: NDArray[np.uint8],
                   items: list[tuple[int, int, int, NDArray[np.uint64]]]
                   ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                              NDArray[np.int64], list[int]]:
    """Check message index entries against the records they point at, all at once.

    ``items``: (records start in ``buf``, records end, channel id, (log time, offset) pairs)
    per message index.  Returns record offsets, record ends, log times and channel ids of
    the entries that check out (a Message record of that channel, inside its chunk), and the
    items with an entry that does not (their chunks are to be scanned instead).
    """
    counts = np.array([e.shape[0] // 2 for _, _, _, e in items], np.int64)
    entries = np.concatenate([e for _, _, _, e in items]).reshape(-1, 2)
    base = np.repeat(np.array([b for b, _, _, _ in items], np.int64), counts)
    end = np.repeat(np.array([e for _, e, _, _ in items], np.int64), counts)
    cids = np.repeat(np.array([c for _, _, c, _ in items], np.int64), counts)
    owner = np.repeat(np.arange(len(items)), counts)
    offset = entries[:, 1]
    ok = offset <= np.uint64(MAX_UNCOMPRESSED)
    rec = np.where(ok, offset.astype(np.int64), 0) + base
    ok &= rec + 31 <= end
    rec = np.where(ok, rec, base)
    stops = np.zeros_like(rec)
    size = buf.shape[0]
    if size >= 31:
        windows = np.lib.stride_tricks.sliding_window_view(buf, 11)
        for lo in range(0, rec.shape[0], 1 << 20):
            part = slice(lo, lo + (1 << 20))
            head = windows[np.minimum(rec[part], size - 11)]
            length = np.ascontiguousarray(head[:, 1:9]).view('<u8')[:, 0]
            channel = np.ascontiguousarray(head[:, 9:11]).view('<u2')[:, 0]
            length = np.minimum(length, np.uint64(MAX_UNCOMPRESSED)).astype(np.int64)
            stops[part] = rec[part] + 9 + length
            ok[part] &= ((head[:, 0] == 0x05) & (channel == cids[part]) & (length >= 22)
                         & (stops[part] <= end[part]))
    else:
        ok[:] = False
    bad = np.unique(owner[~ok]).tolist()
    if bad:
        ok &= ~np.isin(owner, bad)
    return rec[ok], stops[ok], entries[ok, 0].astype(np.int64), cids[ok], bad


def _concat_sorted(parts: list[JointStateArrays]) -> JointStateArrays:
    """Batches of one topic as one JointStateArrays in log-time order."""
    parts = [p for p in parts if len(p)] or parts[:1]
    if not parts:
        empty = decode_joint_states(b'', [], [])
        return replace(empty, log_time_ns=np.empty(0, np.int64))
    names = parts[0].names
    for p in parts[1:]:
        if p.names != names:
            raise BagError(f'JointState messages name joints {list(p.names)} in one part of '
                           f'the bag and {list(names)} in another')
    if len(parts) == 1:
        return parts[0]
    log = np.concatenate([p.log_time_ns for p in parts])
    order = np.argsort(log, kind='stable')
    return JointStateArrays(names, np.concatenate([p.stamp_ns for p in parts])[order],
                            np.concatenate([p.position for p in parts])[order],
                            np.concatenate([p.velocity for p in parts])[order],
                            np.concatenate([p.effort for p in parts])[order], log[order])


_FILE_INDEX = re.compile(r'_(\d+)\.mcap$')


def bag_files(directory: Path) -> list[Path]:
    """The MCAP files of a bag directory in rosbag2's order (``<name>_<k>.mcap`` by ``k``)."""
    found = [p for p in directory.glob('*.mcap') if p.is_file()]

    def key(p: Path) -> tuple[int, str]:
        match = _FILE_INDEX.search(p.name)
        return (int(match.group(1)) if match else -1, p.name)
    return sorted(found, key=key)


class SplitBag(Closing):
    """A bag of several MCAP files (split by size or duration), read as one.

    Same interface as :class:`Bag`; each file is a :class:`Bag` (so a cut last file is
    recovered like a single one).  Topics are matched by name across files.
    """

    def __init__(self, path: Path, files: list[Bag], metadata: dict[str, Any] | None,
                 notes: list[str]) -> None:
        self.path = path
        self.files = files
        self.metadata = metadata
        self.mcap_path = files[0].mcap_path
        truncated = [b for b in files if b.report.truncated]
        count = sum(b.report.recovered_messages for b in files)
        note = ''.join(f' ({n})' for n in notes)
        if truncated:
            detail = '; '.join(b.report.message.rstrip('.') for b in truncated)
            message = (f'{len(files)} files, {count} messages recovered: {detail}{note}.')
        else:
            message = (f'{len(files)} files ({files[0].mcap_path.name} ... '
                       f'{files[-1].mcap_path.name}) were closed cleanly: {count} messages on '
                       f'{len(self.topics())} topics{note}.')
        self.report = RecoveryReport(count, bool(truncated), message,
                                     truncated[0].report.damage_offset if truncated else None)

    @property
    def message_count(self) -> int:
        return sum(b.message_count for b in self.files)

    @property
    def start_time_ns(self) -> int:
        return min((b.start_time_ns for b in self.files if b.message_count), default=0)

    @property
    def end_time_ns(self) -> int:
        return max((b.end_time_ns for b in self.files if b.message_count), default=0)

    def topics(self) -> dict[str, TopicInfo]:
        result: dict[str, TopicInfo] = {}
        for b in self.files:
            for name, info in b.topics().items():
                if name in result:
                    result[name] = replace(result[name], message_count=result[name]
                                           .message_count + info.message_count)
                else:
                    result[name] = info
        return result

    def _names(self, topics: str | Iterable[str] | None) -> list[str] | None:
        if topics is None:
            return None
        names = [topics] if isinstance(topics, str) else list(topics)
        available = sorted(self.topics())
        return [self.files[0]._resolve(n, available) for n in names]

    def messages(self, topics: str | Iterable[str] | None = None
                 ) -> Iterator[tuple[str, str, int, bytes]]:
        names = self._names(topics)
        parts = []
        for b in self.files:
            mine = None if names is None else [n for n in names if n in b.topics()]
            if mine is None or mine:
                parts.append(b.messages(mine))
        return heapq.merge(*parts, key=lambda m: m[2])

    def decode(self, msgtype: str, data: bytes | memoryview) -> Any:
        for b in self.files:
            if any(s[0] == msgtype for s in b._schemas.values()):
                return b.decode(msgtype, data)
        return self.files[0].decode(msgtype, data)

    def joint_states(self, topic: str = 'joint_states') -> JointStateArrays:
        (name,) = self._names(topic)
        return _concat_sorted([b.joint_states(name) for b in self.files if name in b.topics()])

    def joint_state_batches(self, topics: Sequence[str], max_bytes: int = _BATCH_BYTES
                            ) -> Iterator[dict[str, JointStateArrays]]:
        """As :meth:`Bag.joint_state_batches`, file after file (a file without one of the
        topics contributes empty arrays for it)."""
        names = self._names(list(topics))
        empty = replace(decode_joint_states(b'', [], []), log_time_ns=np.empty(0, np.int64))
        for b in self.files:
            mine = [n for n in names if n in b.topics()]
            for batch in b.joint_state_batches(mine, max_bytes):
                yield {n: batch.get(n, empty) for n in names}

    def close(self) -> None:
        for b in self.files:
            b.close()

    def __repr__(self) -> str:
        return (f'<SplitBag {str(self.path)!r}: {len(self.files)} files, {self.message_count} '
                f'messages{", truncated" if self.report.truncated else ""}>')


def open_bag(path: str | os.PathLike[str]) -> Bag | SplitBag:
    """Open a bag directory or a ``.mcap`` file for reading.

    Parameters
    ----------
    path
        A rosbag2 directory (``metadata.yaml`` optional: a killed recorder leaves only the
        MCAP files) or an MCAP file.  A directory with several files (a split bag) is read
        as one, its files in rosbag2's order.

    Returns
    -------
    Bag or SplitBag
        Use as a context manager, or call ``close()``.

    Raises
    ------
    BagError
        If the path is missing, is a directory that holds no bag, a file is empty or is not
        MCAP, or its topics are not ROS 2 (``cdr``/``ros2msg``).  A truncated file is *not* an
        error: see :attr:`Bag.report`.
    """
    target = Path(path)
    notes: list[str] = []
    if not target.exists():
        raise BagError(f'{target} does not exist')
    if target.name == 'metadata.yaml' and target.is_file():
        target = target.parent
    if target.is_file():
        if target.suffix == '.db3':
            if not (target.parent / 'metadata.yaml').is_file():
                raise BagError(f'{target} is a sqlite3 bag file without its metadata.yaml '
                               '(ros2 bag reindex writes one); open its directory')
            return open_bag(target.parent)
        return Bag(target, target, None, notes)
    if not target.is_dir():
        raise BagError(f'{target} is neither a file nor a directory')
    metadata = read_metadata(target, notes)
    storage = metadata.get('storage_identifier') if metadata else None
    check_listed_files(target, metadata)
    if storage == 'sqlite3':
        from .db3 import Db3Bag  # read with rosbags: we do not write .db3
        return Db3Bag(target, metadata)
    if storage not in (None, 'mcap'):
        raise BagError(f'{target} is a {storage!r} bag; only mcap and sqlite3 storage can be '
                       'read')
    files = bag_files(target)
    if not files:
        raise BagError(f'{target} is not a bag: it holds no metadata.yaml and no .mcap file')
    if note := unlisted_note(metadata, files):
        notes.append(note)
    if len(files) == 1:
        bag = Bag(target, files[0], metadata, notes)
    else:
        opened: list[Bag] = []
        try:
            for file in files:
                opened.append(Bag(file, file, None, []))
        except BagError:
            for b in opened:
                b.close()
            raise
        bag = SplitBag(target, opened, metadata, notes)
    if note := count_note(metadata, bag.message_count):
        bag.report = replace(bag.report, message=bag.report.message.rstrip('.') + f' ({note}).')
    return bag

