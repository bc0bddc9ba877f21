"""The JointStates of a bag as arrays, batch by batch: the vectorized read behind ``analyze``.

A JointState topic is read into :class:`~backhoe_dob.bag.cdr.JointStateArrays` batch by
batch, about :data:`BATCH_BYTES` of records at a time, so an hour at 1 kHz streams through
bounded memory.  For an MCAP file, :class:`ChunkBatches` reads a group of chunks at once:
the chunks with message indexes with a few NumPy operations for all of them (uncompressed
chunks straight from the mapped file, compressed ones decompressed on two threads into one
buffer), their index entries checked against the records in one vectorized pass, and chunks
without a usable index scanned; :func:`~backhoe_dob.bag.cdr.decode_joint_states` then
decodes every message of a batch together.  The ``.db3`` reader joins its messages into
batches of the same size for the same decoder, and both merge a topic's batches with
:func:`concat_sorted`.

The bulk decoder relies on the standard JointState layout, so a topic is read this way only
if its schema is the standard definition (:func:`check_joint_state_schema`).
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .cdr import JointStateArrays, decode_joint_states
from .mcap_index import McapIndex, scan_chunk
from .records import MAX_UNCOMPRESSED, Chunk
from .schemas import BagError, message_definition

JOINT_STATE = 'sensor_msgs/msg/JointState'
#: About this much of records per batch, by default (bounds the memory of a long read).
BATCH_BYTES = 64 << 20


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


def empty_joint_states() -> JointStateArrays:
    """No JointState messages (with an empty ``log_time_ns``)."""
    return replace(decode_joint_states(b'', [], []), log_time_ns=np.empty(0, np.int64))


def concat_sorted(parts: list[JointStateArrays]) -> JointStateArrays:
    """Batches of one topic as one JointStateArrays in log-time order."""
    parts = [p for p in parts if len(p)] or parts[:1]
    if not parts:
        return empty_joint_states()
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


class ChunkBatches:
    """Messages of some channels of one MCAP file, batch by batch (see the module).

    Owns the two decompression threads, started on first use; :meth:`close` stops them.
    """

    def __init__(self, index: McapIndex) -> None:
        self.index = index
        self._threads: Any = None

    def batches(self, channels: set[int], max_bytes: int = BATCH_BYTES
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
        self.index.open_mm()
        group: list[Chunk] = []
        size = 0
        for chunk in sorted(self.index.chunks, key=lambda c: c.offset):
            if chunk.index is not None and not any(cid in channels for cid in chunk.index):
                continue
            group.append(chunk)
            size += chunk.uncompressed_size
            if size >= max_bytes:
                yield from self._group_batches(group, channels)
                group, size = [], 0
        if group:
            yield from self._group_batches(group, channels)
        loose = [m for m in self.index.loose if m[0] in channels]
        if loose:
            rec = np.array([m[2] for m in loose], np.int64)
            stops = np.array([m[3] for m in loose], np.int64)
            yield (self.index.buf, rec + 31, stops - rec - 31,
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
                self.index.verify(chunk, None)
            yield self._rows(self.index.buf, plain, [c.records_start for c in plain], channels)
            self.index.release_pages(plain)
        if packed:
            sizes = [c.uncompressed_size for c in packed]
            bases = np.cumsum([0] + sizes[:-1]).tolist()
            joined = np.empty(sum(sizes), np.uint8)

            def unpack(part: range) -> None:
                for k in part:  # zstandard, lz4 and zlib.crc32 release the GIL
                    joined[bases[k]:bases[k] + sizes[k]] = np.frombuffer(
                        self.index.records(packed[k])[0], np.uint8)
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
            self.index.release_pages(packed)

    def _pool(self) -> Any:
        if self._threads is None:
            from concurrent.futures import ThreadPoolExecutor
            self._threads = ThreadPoolExecutor(2, thread_name_prefix='bag-decompress')
        return self._threads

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
                entries = self.index.index_entries(where, cid)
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
            ch, times_l, offsets, stops_l = scan_chunk(chunk, buf, bases[k])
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

    def close(self) -> None:
        """Stop the decompression threads; idempotent."""
        if self._threads is not None:
            self._threads.shutdown()
            self._threads = None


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
