"""MCAP records as bytes, both ways: what :mod:`.writer` writes and :mod:`.reindex` appends,
and the bounds-checked field reading the readers parse them with.

Only the records a rosbag2 bag uses (MCAP specification, https://mcap.dev/spec): header,
schema, channel, chunk, message index, metadata, data end, and the summary section (schemas,
channels, statistics, chunk and metadata indexes, summary offsets) with its footer.  All
little endian; strings and maps length-prefixed.

Hand-written rather than ``mcap.writer.Writer``: the bag writer builds chunks from bytes
rclpy hands over, and this path measured about 1.5x faster than mcap's Writer
(``bench/bench_bag.py``); reindex reuses the same functions to append a summary to a
recovered file without rewriting its chunks.

Reading: :class:`Cursor` reads a record's fields and raises :class:`DamageError` (offset and
reason) at the first one that runs past its record; :func:`record_at` finds one record,
:class:`Chunk` parses a chunk record's header, and :func:`scan_messages` walks the records of
a region (a chunk's, or a file's data section).
"""
from __future__ import annotations

import struct
import sys
import zlib
from array import array
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F

MESSAGE_HEAD = struct.Struct('<BQHIQQ')    # opcode, length, channel, sequence, log, publish
RECORD_HEAD = struct.Struct('<BQ')          # opcode, length
MESSAGE_FIELDS = struct.Struct('<HIQQ')     # a message's channel, sequence, log, publish
CHUNK_HEAD = struct.Struct('<QQQII')        # start, end, records size, CRC, compression length
CHUNK_INDEX_HEAD = struct.Struct('<QQQQI')  # start, end, offset, length, offset map length
INDEX_HEAD = struct.Struct('<BQHI')         # a message index: opcode, length, channel, size
FOOTER = struct.Struct('<BQQQI')            # opcode, length, summary, summary offsets, CRC
U16, U32, U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
CHANNEL_OFFSET = struct.Struct('<HQ')       # an entry of a chunk index's offset map
#: Largest records size of a chunk a reader accepts (a larger one is damage).
MAX_UNCOMPRESSED = 1 << 32


def string(value: str) -> bytes:
    raw = value.encode('utf-8')
    return U32.pack(len(raw)) + raw


def string_map(values: Mapping[str, str]) -> bytes:
    body = b''.join(string(k) + string(v) for k, v in values.items())
    return U32.pack(len(body)) + body


def record(opcode: int, body: bytes) -> bytes:
    return RECORD_HEAD.pack(opcode, len(body)) + body


def header(profile: str, library: str) -> bytes:
    return record(OP_HEADER, string(profile) + string(library))


def schema(schema_id: int, name: str, encoding: str, data: bytes) -> bytes:
    return record(OP_SCHEMA, struct.pack('<H', schema_id) + string(name) + string(encoding)
                  + U32.pack(len(data)) + data)


def channel(channel_id: int, schema_id: int, topic: str, encoding: str,
            metadata: Mapping[str, str]) -> bytes:
    return record(OP_CHANNEL, struct.pack('<HH', channel_id, schema_id) + string(topic)
                  + string(encoding) + string_map(metadata))


def metadata(name: str, values: Mapping[str, str]) -> bytes:
    return record(OP_METADATA, string(name) + string_map(values))


def metadata_index(offset: int, length: int, name: str) -> bytes:
    return record(OP_METADATA_INDEX, struct.pack('<QQ', offset, length) + string(name))


def data_end() -> bytes:
    return record(OP_DATA_END, U32.pack(0))


def chunk_head(start: int, end: int, records: bytes | bytearray, compression: str,
               compressed_size: int) -> bytes:
    """Everything of a chunk record before its (compressed) records."""
    body = (struct.pack('<QQQI', start, end, len(records), zlib.crc32(records))
            + string(compression) + struct.pack('<Q', compressed_size))
    return RECORD_HEAD.pack(OP_CHUNK, len(body) + compressed_size) + body


def message_index(channel_id: int, entries: array) -> bytes:
    """A Message Index record from ``array('Q')`` of interleaved (log time, offset)."""
    if sys.byteorder != 'little':
        entries = array('Q', entries)
        entries.byteswap()
    raw = entries.tobytes()
    return (RECORD_HEAD.pack(OP_MESSAGE_INDEX, 6 + len(raw))
            + struct.pack('<HI', channel_id, len(raw)) + raw)


def message_indexes(position: int, entries: Mapping[int, array]
                    ) -> tuple[dict[int, int], list[bytes]]:
    """The Message Index records of a chunk, one per channel of ``entries`` (channel ->
    ``array('Q')`` as for :func:`message_index`), written from file offset ``position`` on
    (right after the chunk): (channel -> offset of its record, the records)."""
    offsets = {}
    records = []
    for channel_id, channel_entries in entries.items():
        index = message_index(channel_id, channel_entries)
        offsets[channel_id] = position
        position += len(index)
        records.append(index)
    return offsets, records


def chunk_index(start: int, end: int, offset: int, length: int,
                index_offsets: Mapping[int, int], index_length: int, compression: str,
                compressed_size: int, uncompressed_size: int) -> bytes:
    offsets = b''.join(struct.pack('<HQ', cid, where) for cid, where in index_offsets.items())
    return record(OP_CHUNK_INDEX, struct.pack('<QQQQ', start, end, offset, length)
                  + U32.pack(len(offsets)) + offsets + struct.pack('<Q', index_length)
                  + string(compression) + struct.pack('<QQ', compressed_size,
                                                      uncompressed_size))


def statistics(message_count: int, schema_count: int, channel_count: int, metadata_count: int,
               chunk_count: int, start: int, end: int, counts: Mapping[int, int]) -> bytes:
    per_channel = b''.join(struct.pack('<HQ', cid, n) for cid, n in counts.items() if n)
    return record(OP_STATISTICS, struct.pack(
        '<QHIIIIQQ', message_count, schema_count, channel_count, 0, metadata_count,
        chunk_count, start, end) + U32.pack(len(per_channel)) + per_channel)


def summary(start: int, groups: Iterable[tuple[int, Sequence[bytes]]]) -> bytes:
    """The summary section starting at file offset ``start``, its summary offsets, the footer
    (with the CRC over summary and footer) and the closing magic.

    ``groups``: (opcode, records) for each kind of summary record, in file order.
    """
    parts: list[bytes] = []
    offsets: list[bytes] = []
    position = start
    for opcode, records in groups:
        if not records:
            continue
        length = sum(len(r) for r in records)
        offsets.append(record(OP_SUMMARY_OFFSET, struct.pack('<BQQ', opcode, position, length)))
        parts.extend(records)
        position += length
    parts.extend(offsets)
    footer_head = struct.pack('<BQQQ', OP_FOOTER, 20, start, position)
    body = b''.join(parts)
    crc = zlib.crc32(footer_head, zlib.crc32(body))
    return body + footer_head + U32.pack(crc) + MAGIC


# -- reading -----------------------------------------------------------------------------------

class DamageError(Exception):
    """A record that cannot be read: where it starts (``offset``) and why (``reason``)."""

    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(reason)
        self.offset = offset
        self.reason = reason


class Cursor:
    """Bounds-checked little-endian field reader over ``data[pos:end]``."""

    __slots__ = ('data', 'pos', 'end')

    def __init__(self, data: Any, pos: int, end: int) -> None:
        self.data, self.pos, self.end = data, pos, end

    def take(self, n: int) -> int:
        start = self.pos
        if n < 0 or start + n > self.end:
            raise DamageError(start, 'a field runs past the end of its record')
        self.pos = start + n
        return start

    def u8(self) -> int:
        return int(self.data[self.take(1)])

    def u16(self) -> int:
        return int(U16.unpack_from(self.data, self.take(2))[0])

    def u32(self) -> int:
        return int(U32.unpack_from(self.data, self.take(4))[0])

    def u64(self) -> int:
        return int(U64.unpack_from(self.data, self.take(8))[0])

    def raw(self, n: int) -> bytes:
        start = self.take(n)
        return bytes(self.data[start:start + n])

    def string(self) -> str:
        try:
            return self.raw(self.u32()).decode('utf-8')
        except UnicodeDecodeError:
            raise DamageError(self.pos, 'a string is not UTF-8') from None

    def string_map(self) -> dict[str, str]:
        stop = self.pos + self.u32()
        if stop > self.end:
            raise DamageError(self.pos, 'a map runs past the end of its record')
        result = {}
        while self.pos < stop:
            key = self.string()
            result[key] = self.string()
        return result


class Chunk:
    """Where one chunk's records are, and how its messages are indexed."""

    __slots__ = ('offset', 'end', 'records_start', 'compressed_size', 'uncompressed_size',
                 'compression', 'crc', 'start_time', 'end_time', 'index', 'index_end',
                 'index_checked', 'counts', 'verified')

    def __init__(self, offset: int, cursor: Cursor) -> None:
        self.offset = offset
        body = cursor.take(32)
        self.start_time, self.end_time, self.uncompressed_size, self.crc, name_length = (
            CHUNK_HEAD.unpack_from(cursor.data, body))
        self.compression = cursor.raw(name_length).decode('ascii', 'replace')
        self.compressed_size = cursor.u64()
        self.records_start = cursor.take(self.compressed_size)
        self.end = cursor.end  # end of the chunk record
        if self.compression not in ('', 'lz4', 'zstd'):
            raise DamageError(offset, f'chunk compression {self.compression!r} is not supported')
        if self.compression == '' and self.uncompressed_size != self.compressed_size:
            raise DamageError(offset, 'an uncompressed chunk has two sizes')
        if self.uncompressed_size > MAX_UNCOMPRESSED:
            raise DamageError(offset, 'a chunk claims more than 4 GiB of records')
        # channel id -> file offset of its Message Index record (None: not usable)
        self.index: dict[int, int] | None = {}
        self.index_end = self.end  # end of the Message Index records that follow it
        self.index_checked = False  # the index was checked against the records and holds
        self.counts: dict[int, int] = {}
        self.verified = False


def record_at(data: Any, pos: int, end: int) -> tuple[int, int, int]:
    """(opcode, start of the body, end) of the record at ``pos``, which must end by ``end``."""
    if pos + 9 > end:
        raise DamageError(pos, 'the file ends inside a record header')
    opcode, length = RECORD_HEAD.unpack_from(data, pos)
    if length > end - pos - 9:
        raise DamageError(pos, 'the file ends inside a record')
    return opcode, pos + 9, pos + 9 + length


def scan_messages(data: Any, start: int, end: int,
                  on_other: Any = None) -> tuple[list[int], list[int], list[int], list[int]]:
    """Channel ids, log times, record offsets and record ends of the messages in a region;
    ``on_other(opcode, body, stop)`` is called for every other record."""
    channels, times, offsets, stops = [], [], [], []
    pos = start
    while pos < end:
        opcode, body, stop = record_at(data, pos, end)
        if opcode == 0x05:
            if stop - body < 22:
                raise DamageError(pos, 'a message record is too short')
            channel, _, log_time, _ = MESSAGE_FIELDS.unpack_from(data, body)
            channels.append(channel)
            times.append(log_time)
            offsets.append(pos)
            stops.append(stop)
        elif on_other is not None:
            on_other(opcode, body, stop)
        pos = stop
    return channels, times, offsets, stops
