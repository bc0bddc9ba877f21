"""Repair a bag whose writer died: the job of ``ros2 bag reindex`` and ``mcap recover``.

A writer killed by SIGKILL (or a full disk, or a power cut after the page cache reached the
disk) leaves MCAP files that end in their last complete chunks: no summary, no footer, maybe
half a chunk, and no ``metadata.yaml``.  Our reader recovers such files, but ``rosbags``
stops at "File end magic is invalid", ``mcap``'s indexed reader at a record length it cannot
trust, and ``ros2 bag info`` needs ``metadata.yaml``.  :func:`reindex` makes the bag whole:

1. Every MCAP file of the bag is scanned (see :mod:`.recovery`); a file that was closed cleanly
   is left as it is.
2. A file without a valid summary is cut after its last readable record (half a chunk, or a
   summary that fails its CRC, is dropped) and completed *in place*: Message Index records
   for a last chunk whose index was cut, a ``rosbag2`` Metadata record with the bag's final
   metadata, Data End, and a summary (schemas, channels, statistics, chunk and metadata
   indexes, summary offsets) with its footer.  Complete chunks are not rewritten, so a
   one-hour file is repaired in the time it takes to read it once.  The chunks' CRCs and
   message indexes are checked first; a chunk whose index does not match its records is
   indexed without Message Index records (readers then scan it).
3. ``metadata.yaml`` is regenerated from what the files hold: per-topic counts, offered QoS
   and type hashes from the channels, ``custom_data`` and ``ros_distro`` from the files'
   ``rosbag2`` Metadata records (else from the old ``metadata.yaml``).

If damage stops the scan *inside* a file (a complete record that is corrupt, with more data
after it) the original file is first kept as ``<file>.orig``, since bytes after the damage
may hold data another tool could still salvage.  A cut tail (a record that runs past the end
of the file) is simply dropped: nothing can be read from it.

Every step that changes a file is fsynced before ``metadata.yaml`` is replaced, so a reindex
that is itself interrupted leaves files that a second reindex repairs.
"""
from __future__ import annotations

import os
import shutil
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import records as rec
from .metadata import (bag_metadata, file_info, read_metadata, recorded_metadata,
                       serialized_metadata, write_metadata_yaml)
from .qos import parse_qos
from .reader import Bag
from .schemas import BagError
from .split import bag_files

@dataclass
class FileResult:
    """What reindex did to one file."""

    path: Path
    messages: int
    action: str                      # 'intact' or 'repaired'
    dropped_bytes: int = 0
    backup: Path | None = None
    note: str = ''


@dataclass
class ReindexResult:
    """What reindex did to a bag."""

    path: Path
    files: list[FileResult] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        return int(self.metadata.get('message_count', 0))

    def lines(self) -> list[str]:
        out = []
        for f in self.files:
            if f.action == 'intact':
                out.append(f'{f.path.name}: closed cleanly, {f.messages} messages, left as is')
                continue
            text = (f'{f.path.name}: repaired, {f.messages} messages indexed; summary and '
                    f'footer written')
            if f.dropped_bytes:
                text += (f', the last {f.dropped_bytes} bytes (an incomplete chunk or its '
                         'index) dropped')
            if f.backup is not None:
                text += f' (the original is kept as {f.backup.name})'
            if f.note:
                text += f' ({f.note})'
            out.append(text)
        topics = len(self.metadata.get('topics_with_message_count', []))
        out.append(f'metadata.yaml: {self.message_count} messages on {topics} topics in '
                   f'{len(self.files)} file{"s" if len(self.files) != 1 else ""}')
        return out


@dataclass
class _Plan:
    """The repair of one damaged file, computed before anything is written."""

    bag: Bag
    cut: int                                  # truncate the file here
    tail: bytes                               # message indexes to append after the cut
    patches: list[tuple[int, bytes]]          # message indexes rewritten in place
    chunk_indexes: list[bytes]
    counts: dict[int, int]
    start: int
    end: int
    backup: bool
    note: str = ''


def _record_fits(bag: Bag, offset: int) -> bool:
    """Whether a complete record (by its length field) starts at ``offset``."""
    mm, size = bag.index.mm, bag.index.size
    if offset + 9 > size:
        return False
    length = int.from_bytes(mm[offset + 1:offset + 9], 'little')
    return length <= size - offset - 9


def _plan(bag: Bag) -> _Plan:
    size = bag.index.size
    if bag.index.loose:
        raise BagError(f'{bag.mcap_path} holds messages outside chunks; reindex completes '
                       'chunked files in place and cannot index those (mcap recover can '
                       'rewrite the file)')
    scan_end = bag.index.scan_end if bag.index.scan_end is not None else size
    backup = not bag.index.data_end_seen and scan_end < size and _record_fits(bag, scan_end)
    chunks = sorted(bag.index.chunks, key=lambda c: c.offset)
    open_chunk = bag.index.open_chunk if bag.index.open_chunk in chunks else None
    cut = open_chunk.end if open_chunk is not None else scan_end
    tail = b''
    indexes = []
    counts: dict[int, int] = {}
    unindexed = repatched = 0
    patches: list[tuple[int, bytes]] = []
    for chunk in chunks:
        tables = bag.index.chunk_tables(chunk, None)
        for cid, n in chunk.counts.items():
            counts[cid] = counts.get(cid, 0) + n
        if chunk is open_chunk:
            offsets, tail = _message_indexes(chunk, tables)
            index_length = len(tail)
        elif chunk.index_checked and chunk.index is not None:
            offsets = dict(chunk.index)
            index_length = chunk.index_end - chunk.end
        else:
            # the index that follows the chunk does not match its records: rewrite it in
            # place when the right one has the same size (a flipped entry), else leave the
            # chunk without message indexes (mcap and our reader scan it; rosbags skips it)
            offsets, fixed = _message_indexes(chunk, tables)
            index_length = chunk.index_end - chunk.end
            if len(fixed) == index_length and fixed:
                patches.append((chunk.end, fixed))
                repatched += 1
            else:
                offsets = {}
                unindexed += 1
        indexes.append(rec.chunk_index(
            chunk.start_time, chunk.end_time, chunk.offset, chunk.end - chunk.offset, offsets,
            index_length, chunk.compression, chunk.compressed_size, chunk.uncompressed_size))
    present = [c for c in chunks if any(c.counts.values())]
    start = min((c.start_time for c in present), default=0)
    end = max((c.end_time for c in present), default=0)
    notes = []
    if repatched:
        notes.append(f'{repatched} message index group{"s" if repatched != 1 else ""} that did '
                     'not match their chunk rewritten')
    if unindexed:
        notes.append(f'{unindexed} chunk{"s" if unindexed != 1 else ""} indexed without message '
                     'indexes, which did not match their records (rosbags will skip them)')
    return _Plan(bag, cut, tail, patches, indexes, counts, start, end, backup, '; '.join(notes))


def _message_indexes(chunk: rec.Chunk, tables: dict[int, Any]) -> tuple[dict[int, int], bytes]:
    """Message Index records of a chunk, from its scanned records, as they would follow it:
    (channel -> file offset, the records)."""
    base = chunk.records_start if not chunk.compression else 0
    entries = {}
    for cid in sorted(tables):
        _, rec_offsets, _, times = tables[cid]
        order = np.argsort(rec_offsets, kind='stable')
        pairs = np.empty((len(order), 2), np.uint64)
        pairs[:, 0] = times[order].astype(np.uint64)
        pairs[:, 1] = (rec_offsets[order] - base).astype(np.uint64)
        entries[cid] = array('Q', pairs.ravel().tobytes())
    offsets, records = rec.message_indexes(chunk.end, entries)
    return offsets, b''.join(records)


def _complete(plan: _Plan, metadata_text: str) -> None:
    """Cut the file and append indexes, metadata, data end, summary and footer; fsync."""
    bag = plan.bag
    path = bag.mcap_path
    schemas = [rec.schema(sid, name, encoding, data)
               for sid, (name, encoding, data) in sorted(bag.index.schemas.items())]
    channels = [rec.channel(cid, sid, topic, encoding, meta)
                for cid, (topic, encoding, sid, meta) in sorted(bag.index.channels.items())]
    metadata_records = [m for m in bag.index.metadata_records if m[0] < plan.cut]
    bag.close()
    meta_offset = plan.cut + len(plan.tail)
    meta_record = rec.metadata('rosbag2', {'serialized_metadata': metadata_text})
    metadata_indexes = [rec.metadata_index(offset, length, name)
                        for offset, length, name, _ in metadata_records]
    metadata_indexes.append(rec.metadata_index(meta_offset, len(meta_record), 'rosbag2'))
    data_end = rec.data_end()
    summary_start = meta_offset + len(meta_record) + len(data_end)
    statistics = rec.statistics(sum(plan.counts.values()), len(schemas), len(channels),
                                len(metadata_indexes), len(plan.chunk_indexes), plan.start,
                                plan.end, dict(sorted(plan.counts.items())))
    summary = rec.summary(summary_start, [
        (rec.OP_SCHEMA, schemas), (rec.OP_CHANNEL, channels), (rec.OP_STATISTICS, [statistics]),
        (rec.OP_CHUNK_INDEX, plan.chunk_indexes), (rec.OP_METADATA_INDEX, metadata_indexes)])
    try:
        fd = os.open(path, os.O_WRONLY)
        try:
            for offset, data in plan.patches:
                os.pwrite(fd, data, offset)
            os.ftruncate(fd, plan.cut)
            os.lseek(fd, plan.cut, os.SEEK_SET)
            data = memoryview(plan.tail + meta_record + data_end + summary)
            while data:
                data = data[os.write(fd, data):]
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as exc:
        raise BagError(f'cannot repair {path}: {exc.strerror}') from None


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def reindex(path: str | os.PathLike[str]) -> ReindexResult:
    """Repair every MCAP file of a bag and (re)write its ``metadata.yaml``.

    Parameters
    ----------
    path
        A bag directory, its ``metadata.yaml``, or one ``.mcap`` file (then that file alone
        is repaired and no ``metadata.yaml`` is written).

    Returns
    -------
    ReindexResult
        Per file what was done, and the metadata written.

    Raises
    ------
    BagError
        If the path holds no MCAP file, a file is not MCAP or not ROS 2, or cannot be written.
    """
    target = Path(path)
    if target.name == 'metadata.yaml' and target.is_file():
        target = target.parent
    if not target.exists():
        raise BagError(f'{target} does not exist')
    if target.is_dir():
        directory = target
        files = bag_files(directory)
        if not files:
            raise BagError(f'{directory} holds no .mcap file to reindex')
    elif target.is_file():
        directory, files = target.parent, [target]
    else:
        raise BagError(f'{target} is neither a file nor a directory')
    old = (read_metadata(directory, []) or {}) if target.is_dir() else {}
    bags: list[Bag] = []
    try:
        for file in files:
            bags.append(Bag(file, file, None, []))
        plans: list[_Plan | None] = [None if not b.report.truncated and b.index.scan_end is None
                                     else _plan(b) for b in bags]
        # the bag's metadata from what the files hold
        topics: dict[str, list[Any]] = {}
        infos = []
        recorded: dict[str, Any] = {}
        for b, plan in zip(bags, plans, strict=True):
            counts = plan.counts if plan is not None else dict(b.index.counts)
            start, end = ((plan.start, plan.end) if plan is not None
                          else (b.start_time_ns, b.end_time_ns))
            n = sum(counts.values())
            infos.append(file_info(b.mcap_path.name, n, start, end))
            for cid, (topic, _enc, sid, meta) in sorted(b.index.channels.items()):
                entry = topics.setdefault(topic, [topic, b.index.msgtype(sid),
                                                  parse_qos(meta.get('offered_qos_profiles', '')),
                                                  meta.get('topic_type_hash', ''), 0])
                entry[4] += counts.get(cid, 0)
            recorded = recorded_metadata(b.index.metadata_records) or recorded
        source = recorded or old
        custom = source.get('custom_data') if isinstance(source.get('custom_data'), dict) else {}
        distro = str(source.get('ros_distro') or os.environ.get('ROS_DISTRO') or 'jazzy')
        info = bag_metadata([tuple(t) for t in topics.values()], infos,
                            sum(f['message_count'] for f in infos),
                            {str(k): str(v) for k, v in custom.items()}, distro)
        text = serialized_metadata(info)
        result = ReindexResult(target, metadata=info)
        for b, plan, file_entry in zip(bags, plans, infos, strict=True):
            if plan is None:
                result.files.append(FileResult(b.mcap_path, file_entry['message_count'], 'intact'))
                continue
            backup = None
            if plan.backup:
                backup = b.mcap_path.with_name(b.mcap_path.name + '.orig')
                try:
                    shutil.copyfile(b.mcap_path, backup)
                except OSError as exc:
                    raise BagError(f'cannot keep the original as {backup}: {exc.strerror}'
                                   ) from None
            dropped = b.index.size - plan.cut
            _complete(plan, text)
            result.files.append(FileResult(b.mcap_path, file_entry['message_count'], 'repaired',
                                           dropped, backup, plan.note))
    finally:
        for b in bags:
            b.close()
    if target.is_dir():
        _fsync_dir(directory)
        write_metadata_yaml(directory, info)
        _fsync_dir(directory)
    return result
