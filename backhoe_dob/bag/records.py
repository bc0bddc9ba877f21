"""MCAP records as bytes: what :mod:`.writer` writes and :mod:`.reindex` appends.

Only the records a rosbag2 bag uses (MCAP specification, https://mcap.dev/spec): header,
schema, channel, chunk, message index, metadata, data end, and the summary section (schemas,
channels, statistics, chunk and metadata indexes, summary offsets) with its footer.  All
little endian; strings and maps length-prefixed.

Hand-written rather than ``mcap.writer.Writer``: the bag writer builds chunks from bytes
rclpy hands over, and this path measured about 1.5x faster than mcap's Writer
(``bench/bench_bag.py``); reindex reuses the same functions to append a summary to a
recovered file without rewriting its chunks.
"""
from __future__ import annotations

import struct
import sys
import zlib
from array import array
from collections.abc import Iterable, Mapping, Sequence

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F

MESSAGE_HEAD = struct.Struct('<BQHIQQ')    # opcode, length, channel, sequence, log, publish
RECORD_HEAD = struct.Struct('<BQ')
U32 = struct.Struct('<I')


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
