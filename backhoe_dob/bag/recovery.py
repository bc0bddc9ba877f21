"""How much of an MCAP file can be read, including one whose writer was killed.

:func:`read_index` indexes a cleanly closed file from its summary
(:meth:`~backhoe_dob.bag.mcap_index.McapIndex.read_summary`).  A file without a valid
footer or summary -- the writer was SIGKILLed, or the file was cut at any byte -- is read by
:func:`stream`: its records from the start until the first damaged or missing one; every
complete chunk before it is recovered (CRC-checked, counted from its message indexes or by
scanning it), and the :class:`RecoveryReport` says how many messages were recovered and where
the damage is.  What the scan found (where the readable data ends, a last chunk whose index
group may be cut, the Metadata records) stays in the index for reindex.
"""
from __future__ import annotations

from dataclasses import dataclass

from .mcap_index import McapIndex
from .records import MAGIC, MESSAGE_FIELDS, Chunk, Cursor, DamageError, record_at, scan_messages
from .schemas import BagError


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


def read_index(index: McapIndex, notes: list[str]) -> RecoveryReport:
    """Fill ``index`` from the file's summary, or by scanning the file when the summary is
    missing or damaged; what could be read.

    Raises
    ------
    BagError
        If the file is not MCAP, or its topics are not ROS 2 (``cdr``/``ros2msg``).
    """
    mm, size = index.mm, index.size
    head = bytes(mm[:8])
    if head != MAGIC[:len(head)]:
        raise BagError(f'{index.mcap_path} is not an MCAP file (it does not start with the '
                       'MCAP magic bytes)')
    if size < 8:
        return stream_report(index, notes, size, 'the file ends inside the MCAP magic')
    summary_problem = ''
    try:
        if index.read_summary():
            return summary_report(index, notes)
        summary_problem = 'no summary section'
    except DamageError as damage:
        summary_problem = damage.reason
    index.clear()
    return stream(index, notes, summary_problem)


def summary_report(index: McapIndex, notes: list[str]) -> RecoveryReport:
    """Complete what the summary left out (counts, time span) and say the file is whole."""
    if not index.counts and index.chunks:
        index.count_from_chunks()
    if index.chunks and not index.start_time and not index.end_time:
        index.start_time = min(c.start_time for c in index.chunks)
        index.end_time = max(c.end_time for c in index.chunks)
    index.chunks.sort(key=lambda c: (c.start_time, c.offset))
    index.check_encodings()
    count = index.message_count
    note = ''.join(f' ({n})' for n in notes)
    return RecoveryReport(count, False, f'{index.mcap_path.name} was closed cleanly: '
                          f'{count} messages on {len(index.topic_names())} topics{note}.')


def stream(index: McapIndex, notes: list[str], summary_problem: str) -> RecoveryReport:
    """Fill ``index`` by reading the file's records from the start up to the first damaged
    or missing one (or the data end); chunks are CRC-checked, and counted from their message
    indexes, or by scanning them when the index is unusable or cut."""
    mm, size = index.mm, index.size
    pos = 8
    try:
        opcode, _, stop = record_at(mm, pos, size)
        if opcode != 0x01:
            raise BagError(f'{index.mcap_path} is not an MCAP file (no header record)')
        pos = stop
    except DamageError:
        return stream_report(index, notes, pos, 'the file ends inside the MCAP header')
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
                settle_chunk(index, last)  # its index group is complete
                last = None
            if opcode == 0x03:
                index.add_schema(cursor)
            elif opcode == 0x04:
                index.add_channel(cursor)
            elif opcode == 0x05:
                if stop - body < 22:
                    raise DamageError(pos, 'a message record is too short')
                channel, _, log_time, _ = MESSAGE_FIELDS.unpack_from(mm, body)
                if channel not in index.channels:
                    raise DamageError(pos, f'a message refers to unknown channel {channel}')
                index.loose.append((channel, log_time, pos, stop))
            elif opcode == 0x06:
                chunk = Chunk(pos, cursor)
                check_chunk(index, chunk)
                index.chunks.append(chunk)
                last = chunk
            elif opcode == 0x0C:
                name = cursor.string()
                index.metadata_records.append((pos, stop - pos, name, cursor.string_map()))
            elif opcode in (0x0F, 0x02):
                ended = True
                index.scan_end = pos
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
        index.open_chunk = last
        try:
            settle_chunk(index, last)
        except DamageError as damage:
            pos, reason = damage.offset, damage.reason
            ended = False
            index.open_chunk = None
    if not ended:
        index.scan_end = pos
    index.data_end_seen = ended
    # a chunk that failed to settle (and anything after the damage) is dropped
    index.chunks = [c for c in index.chunks if c.offset < pos]
    index.loose = [m for m in index.loose if m[2] < pos]
    index.metadata_records = [m for m in index.metadata_records if m[0] < pos]
    for channel, _, _, _ in index.loose:
        index.counts[channel] = index.counts.get(channel, 0) + 1
    index.chunks.sort(key=lambda c: (c.start_time, c.offset))
    times = [(c.start_time, c.end_time) for c in index.chunks if any(c.counts.values())]
    times += [(t, t) for _, t, _, _ in index.loose]
    if times:
        index.start_time = min(t[0] for t in times)
        index.end_time = max(t[1] for t in times)
    if ended:
        truncated = index.footer() is None
        return stream_report(index, notes, pos if truncated else None,
                             summary_problem or 'no summary section', complete=True)
    return stream_report(index, notes, pos, reason or 'the file ends after a complete record')


def stream_report(index: McapIndex, notes: list[str], damage: int | None, reason: str,
                  complete: bool = False) -> RecoveryReport:
    """What a scan recovered: all of the file (``complete``), or up to byte ``damage``."""
    index.check_encodings()
    count = index.message_count
    name = index.mcap_path.name
    note = ''.join(f' ({n})' for n in notes)
    if complete and damage is None:
        return RecoveryReport(count, False, f'{name} has no usable summary ({reason}); '
                              f'scanning it found all {count} messages{note}.')
    if complete:
        return RecoveryReport(count, True, f'{name} was cut after its data section '
                              f'({reason}); all {count} messages were recovered{note}.',
                              damage)
    last = (f', the last at log time {index.end_time} ns' if count else '')
    return RecoveryReport(
        count, True, f'{name} is truncated (writer killed or file cut): {reason} at byte '
        f'{damage} of {index.size}; recovered {count} messages from the complete chunks '
        f'before it{last}{note}.', damage)


def check_chunk(index: McapIndex, chunk: Chunk) -> None:
    """Decompress and CRC-check a chunk found by streaming (damage stops the scan)."""
    try:
        records = index.records(chunk)
    except BagError as exc:
        raise DamageError(chunk.offset, str(exc)) from None
    del records


def settle_chunk(index: McapIndex, chunk: Chunk) -> None:
    """Fix a streamed chunk's per-channel counts, scanning it when its index is unusable
    or names channels not yet seen (defined inside the chunk).
    """
    if chunk.index and all(cid in index.channels for cid in chunk.index):
        for cid, n in chunk.counts.items():
            index.counts[cid] = index.counts.get(cid, 0) + n
        return
    chunk.index = None
    chunk.counts = {}
    try:
        buf, base = index.records(chunk)
    except BagError as exc:
        raise DamageError(chunk.offset, str(exc)) from None

    def other(opcode: int, body: int, stop: int) -> None:
        if opcode == 0x03:
            index.add_schema(Cursor(buf, body, stop))
        elif opcode == 0x04:
            index.add_channel(Cursor(buf, body, stop))

    try:
        channels, _, _, _ = scan_messages(buf, base, base + chunk.uncompressed_size, other)
    except DamageError as damage:
        raise DamageError(chunk.offset,
                          f'chunk records are malformed ({damage.reason})') from None
    counts: dict[int, int] = {}
    for cid in channels:
        counts[cid] = counts.get(cid, 0) + 1
    for cid in counts:
        if cid not in index.channels:
            raise DamageError(chunk.offset, f'a message refers to unknown channel {cid}')
    chunk.counts = counts
    for cid, n in counts.items():
        index.counts[cid] = index.counts.get(cid, 0) + n
