"""An MCAP file mapped for reading, and the index of what it holds.

:class:`McapIndex` maps the file and keeps what was found in it: its schemas, channels,
chunks (:class:`~backhoe_dob.bag.records.Chunk`: where the records are, how their messages
are indexed), the messages outside chunks, per-channel counts and the time span.
:meth:`McapIndex.read_summary` fills it from the summary section of a cleanly closed file
(footer -> summary -> chunk indexes and statistics); :mod:`.recovery` fills it by scanning a
file without a usable one.  Either way the chunks' records are then read through
:meth:`McapIndex.records` (decompressed, CRC-checked once) and
:meth:`McapIndex.chunk_tables` (where each message is, from the message indexes when they
check out, else by scanning).
"""
from __future__ import annotations

import mmap
import zlib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .records import (CHANNEL_OFFSET, CHUNK_INDEX_HEAD, FOOTER, INDEX_HEAD, MAGIC,
                      MAX_UNCOMPRESSED, Chunk, Cursor, DamageError, record_at, scan_messages)
from .schemas import BagError


def scan_chunk(chunk: Chunk, buf: Any, start: int
               ) -> tuple[list[int], list[int], list[int], list[int]]:
    """:func:`~backhoe_dob.bag.records.scan_messages` over a chunk's records, which start at
    ``start`` in ``buf``.

    Raises
    ------
    BagError
        If the records are malformed (the chunk is corrupt).
    """
    try:
        return scan_messages(buf, start, start + chunk.uncompressed_size)
    except DamageError as damage:
        raise BagError(f'the chunk at byte {chunk.offset} is corrupt ({damage.reason})'
                       ) from None


class McapIndex:
    """One MCAP file, memory-mapped, and what is known of its contents.

    Parameters
    ----------
    path
        What the user opened (named when the bag is closed).
    mcap_path
        The MCAP file.

    Attributes
    ----------
    schemas
        Schema id -> (name, encoding, data).
    channels
        Channel id -> (topic, message encoding, schema id, metadata).
    chunks
        The readable chunks, by start time once indexed.
    loose
        (channel, log time, record offset, record end) of messages outside chunks.
    counts
        Channel id -> readable messages.
    start_time, end_time
        Earliest and latest log time (0 if empty).
    metadata_records
        (offset, length, name, map) of the Metadata records found.
    scan_end
        Where a scan stopped: the readable data section ends there (``None``: not scanned).
    data_end_seen
        The scan reached a Data End (or footer) record.
    open_chunk
        A last chunk whose Message Index group may be cut (counted by scanning it).
    mm, buf, size
        The mapping (``None`` once closed), the same bytes as a NumPy array, and its size.

    Raises
    ------
    BagError
        If the file cannot be read or is empty.
    """

    def __init__(self, path: Path, mcap_path: Path) -> None:
        self.path = path
        self.mcap_path = mcap_path
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, tuple[str, str, int, dict[str, str]]] = {}
        self.chunks: list[Chunk] = []
        self.loose: list[tuple[int, int, int, int]] = []  # channel, log time, offset, stop
        # what a scan found (for reindex): metadata records (offset, length, name, map), the
        # offset where the readable data section ends, and a last chunk whose index group
        # may be cut
        self.metadata_records: list[tuple[int, int, str, dict[str, str]]] = []
        self.scan_end: int | None = None
        self.data_end_seen = False
        self.open_chunk: Chunk | None = None
        self.counts: dict[int, int] = {}
        self.start_time = 0
        self.end_time = 0
        self.mm: mmap.mmap | None = None
        self.buf: NDArray[np.uint8] | None = None
        try:
            size = mcap_path.stat().st_size
        except OSError as exc:
            raise BagError(f'cannot read {mcap_path}: {exc.strerror}') from None
        if size == 0:
            raise BagError(f'{mcap_path} is empty (0 bytes): no MCAP data was ever written')
        try:
            with open(mcap_path, 'rb') as f:
                self.mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError) as exc:
            raise BagError(f'cannot read {mcap_path}: {exc}') from None
        self.size = len(self.mm)
        self.buf = np.frombuffer(self.mm, dtype=np.uint8)

    @property
    def message_count(self) -> int:
        """Messages readable in the file."""
        return sum(self.counts.values())

    def topic_names(self) -> list[str]:
        """The topics of the channels, sorted."""
        return sorted({t for t, _, _, _ in self.channels.values()})

    def msgtype(self, schema_id: int) -> str:
        """The type a schema names (``''`` for none or an unknown one)."""
        return self.schemas[schema_id][0] if schema_id in self.schemas else ''

    def open_mm(self) -> mmap.mmap:
        """The mapping; BagError once closed."""
        if self.mm is None:
            raise BagError(f'the bag {self.path} is closed')
        return self.mm

    def footer(self) -> tuple[int, int, int, int] | None:
        """(footer offset, summary start, summary offsets start, CRC), or ``None`` if the
        file does not end in a footer and the closing magic."""
        size = self.size
        if size < 8 + 9 + 29 or bytes(self.mm[size - 8:]) != MAGIC:
            return None
        footer_pos = size - 8 - 29
        opcode, length, summary_start, offsets_start, crc = FOOTER.unpack_from(
            self.mm, footer_pos)
        if opcode != 0x02 or length != 20:
            return None
        return footer_pos, summary_start, offsets_start, crc

    def read_summary(self) -> bool:
        """Index the file from its summary section; ``False`` if it has none that indexes
        every message (then only a scan finds them).

        Raises
        ------
        DamageError
            If the footer or the summary is damaged or points outside the file.
        """
        footer = self.footer()
        if footer is None:
            raise DamageError(self.size, 'the file does not end with an MCAP footer')
        footer_pos, summary_start, offsets_start, crc = footer
        if summary_start == 0:
            return False
        if not 8 < summary_start <= footer_pos:
            raise DamageError(footer_pos, 'the footer points outside the file')
        summary_end = offsets_start if offsets_start else footer_pos
        if not summary_start <= summary_end <= footer_pos:
            raise DamageError(footer_pos, 'the footer points outside the file')
        if crc and zlib.crc32(self.mm[summary_start:footer_pos + 25]) != crc:
            raise DamageError(summary_start, 'the summary fails its CRC')
        statistics = None
        pos = summary_start
        chunk_count = 0
        while pos < summary_end:
            opcode, body, stop = record_at(self.mm, pos, summary_end)
            cursor = Cursor(self.mm, body, stop)
            if opcode == 0x03:
                self.add_schema(cursor)
            elif opcode == 0x04:
                self.add_channel(cursor)
            elif opcode == 0x08:
                self.add_chunk_index(cursor)
                chunk_count += 1
                if chunk_count % 4096 == 0 and hasattr(mmap, 'MADV_DONTNEED'):
                    # each chunk header read maps the pages around it: let them go
                    self.mm.madvise(mmap.MADV_DONTNEED)
            elif opcode == 0x0B:
                statistics = self._statistics(cursor)
            elif opcode == 0x0D:
                self.add_metadata_index(cursor)
            pos = stop
        for chunk in self.chunks:
            for cid in (chunk.index or {}):
                if cid not in self.channels:
                    raise DamageError(chunk.offset, f'a chunk index names unknown channel {cid}')
        if statistics is None:
            if chunk_count == 0:
                return False
            self.count_from_chunks()
        else:
            total, counts, start, end = statistics
            indexed = chunk_count > 0 or total == 0
            if not indexed:
                return False  # messages outside chunks: only a scan finds them
            self.counts = {cid: n for cid, n in counts.items() if n}
            if not counts and total:
                self.count_from_chunks()
            self.start_time, self.end_time = start, end
        return True

    def add_schema(self, cursor: Cursor) -> None:
        """Keep the Schema record at ``cursor``."""
        sid = cursor.u16()
        name = cursor.string()
        encoding = cursor.string()
        data = cursor.raw(cursor.u32())
        if sid:
            self.schemas[sid] = (name, encoding, data)

    def add_channel(self, cursor: Cursor) -> None:
        """Keep the Channel record at ``cursor`` (its schema must be known)."""
        cid = cursor.u16()
        sid = cursor.u16()
        topic = cursor.string()
        encoding = cursor.string()
        meta = cursor.string_map()
        if sid and sid not in self.schemas:
            raise DamageError(cursor.pos, f'channel {topic!r} refers to unknown schema {sid}')
        self.channels[cid] = (topic, encoding, sid, meta)

    def add_chunk_index(self, cursor: Cursor) -> None:
        """Keep the chunk a Chunk Index record at ``cursor`` points at, with its offsets."""
        _, _, offset, length, nbytes = CHUNK_INDEX_HEAD.unpack_from(cursor.data,
                                                                    cursor.take(36))
        start = cursor.take(nbytes)
        if nbytes % 10:
            raise DamageError(start, 'a chunk index has a malformed offset map')
        offsets = dict(CHANNEL_OFFSET.iter_unpack(cursor.data[start:start + nbytes]))
        if offset + length > self.size:
            raise DamageError(offset, 'a chunk index points outside the file')
        opcode, body, end = record_at(self.mm, offset, offset + length)
        if opcode != 0x06:
            raise DamageError(offset, 'a chunk index does not point at a chunk')
        chunk = Chunk(offset, Cursor(self.mm, body, end))
        chunk.index = offsets if offsets else None
        for where in offsets.values():
            if not 0 < where < self.size - 15:
                raise DamageError(offset, 'a message index offset points outside the file')
        self.chunks.append(chunk)

    def add_metadata_index(self, cursor: Cursor) -> None:
        """Keep the Metadata record a Metadata Index record at ``cursor`` points at."""
        offset, length = cursor.u64(), cursor.u64()
        if offset + length > self.size:
            raise DamageError(cursor.pos, 'a metadata index points outside the file')
        opcode, body, stop = record_at(self.mm, offset, offset + length)
        if opcode != 0x0C:
            raise DamageError(offset, 'a metadata index does not point at a metadata record')
        record = Cursor(self.mm, body, stop)
        name = record.string()
        self.metadata_records.append((offset, length, name, record.string_map()))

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

    def count_from_chunks(self) -> None:
        """Count every channel's messages chunk by chunk (a summary without statistics)."""
        self.counts = {}
        for chunk in self.chunks:
            self.chunk_tables(chunk, None)  # fills chunk.counts
            for cid, n in chunk.counts.items():
                self.counts[cid] = self.counts.get(cid, 0) + n

    def check_encodings(self) -> None:
        """Raise :class:`BagError` unless every channel is ``cdr`` with a ROS 2 schema."""
        for topic, encoding, sid, _ in self.channels.values():
            if encoding != 'cdr':
                raise BagError(f'{self.mcap_path} is not a ROS 2 bag: topic {topic!r} has '
                               f'message encoding {encoding!r}, not cdr')
            if sid and self.schemas[sid][1] not in ('ros2msg', 'ros2idl'):
                raise BagError(f'{self.mcap_path} is not a ROS 2 bag: the schema of topic '
                               f'{topic!r} is {self.schemas[sid][1]!r}, not ros2msg')

    def records(self, chunk: Chunk) -> tuple[Any, int]:
        """The chunk's uncompressed records as (buffer, start offset in it)."""
        mm = self.open_mm()
        start, size = chunk.records_start, chunk.compressed_size
        if chunk.compression == '':
            self.verify(chunk, None)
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
        self.verify(chunk, data)
        return data, 0

    def verify(self, chunk: Chunk, data: bytes | None) -> None:
        """Check the chunk's CRC (of ``data``, or of its bytes in the file) once."""
        if chunk.verified or not chunk.crc:
            return
        if data is None:
            with memoryview(self.open_mm()) as view:
                crc = zlib.crc32(view[chunk.records_start:chunk.records_start
                                      + chunk.compressed_size])
        else:
            crc = zlib.crc32(data)
        if crc != chunk.crc:
            raise BagError(f'the chunk at byte {chunk.offset} fails its CRC (the file is '
                           'corrupt)')
        chunk.verified = True

    def chunk_tables(self, chunk: Chunk, wanted: set[int] | None
                     ) -> dict[int, tuple[Any, NDArray[np.int64], NDArray[np.int64],
                                          NDArray[np.int64]]]:
        """Per channel: (buffer, record offsets, record ends, log times) of a chunk's messages,
        from the message indexes when they check out, else by scanning the records.
        """
        buf, base = self.records(chunk)
        end = base + chunk.uncompressed_size
        tables = {}
        if chunk.index is not None:
            try:
                mm = self.open_mm()
                for cid, where in chunk.index.items():
                    if wanted is not None and cid not in wanted:
                        continue
                    cursor = Cursor(mm, where, self.size)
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
                        array = self.buf if buf is mm else np.frombuffer(buf, np.uint8)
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
        channels, times_l, offsets, stops_l = scan_chunk(chunk, buf, base)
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

    def index_entries(self, where: int, cid: int) -> NDArray[np.uint64] | None:
        """The (log time, offset) pairs of a Message Index record, or None if it is not one."""
        if where + 15 > self.size:
            return None
        opcode, length, channel, nbytes = INDEX_HEAD.unpack_from(self.mm, where)
        if (opcode != 0x07 or channel != cid or nbytes % 16 or length < 6 + nbytes
                or where + 15 + nbytes > self.size):
            return None
        return np.frombuffer(self.mm, '<u8', nbytes // 8, where + 15)

    def release_pages(self, chunks: list[Chunk]) -> None:
        """Drop the chunks' pages from this process's mapping once read (they stay in the
        page cache): a long bag then streams through a bounded resident set."""
        if self.mm is None or not hasattr(mmap, 'MADV_DONTNEED'):
            return
        lo = min(c.offset for c in chunks) // mmap.PAGESIZE * mmap.PAGESIZE
        hi = max(c.index_end for c in chunks)
        try:
            self.mm.madvise(mmap.MADV_DONTNEED, lo, hi - lo)
        except (OSError, ValueError):
            pass

    def release_all(self) -> None:
        """Drop every page from this process's mapping (they stay in the page cache)."""
        if hasattr(mmap, 'MADV_DONTNEED'):
            self.mm.madvise(mmap.MADV_DONTNEED)

    def clear(self) -> None:
        """Forget the schemas, channels, chunks and loose messages (a summary that failed)."""
        self.schemas.clear()
        self.channels.clear()
        self.chunks.clear()
        self.loose.clear()

    def close(self) -> None:
        """Release the mapping; idempotent."""
        self.buf = None
        if self.mm is not None:
            try:
                self.mm.close()
            except BufferError:  # a NumPy view is still alive; the GC will release it
                pass
            self.mm = None
