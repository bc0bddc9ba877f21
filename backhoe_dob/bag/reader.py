"""Read rosbag2 MCAP bags without ROS, including bags whose writer was killed.

:func:`open_bag` accepts a bag directory (with or without ``metadata.yaml``) or a bare
``.mcap`` file.  A cleanly closed file is indexed from its summary (footer → summary section →
chunk indexes and statistics).  A file without a valid footer — the writer was SIGKILLed, or
the file was cut at any byte — is read by streaming its records from the start until the
first damaged or missing one; every complete chunk before it is recovered, and
:attr:`Bag.report` says how many messages were recovered and where the damage is.

Where the parts are: the record format in :mod:`.records`, the mapped file and its index in
:mod:`.mcap_index`, the scan of a damaged file in :mod:`.recovery`, the vectorized JointState
batches in :mod:`.batches`, split bags in :mod:`.split`, ``metadata.yaml`` in
:mod:`.metadata` and ``.db3`` bags in :mod:`.db3`; :class:`Bag` and :func:`open_bag` tie them
together.

All failures raise :class:`~backhoe_dob.bag.schemas.BagError` with a one-line message.
"""
from __future__ import annotations

import heapq
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .batches import (BATCH_BYTES, JOINT_STATE, ChunkBatches, check_joint_state_schema,
                      concat_sorted)
from .cdr import JointStateArrays, decode_joint_states
from .codec import decoder_for
from .mcap_index import McapIndex
from .metadata import (TopicInfo, check_listed_files, count_note, read_metadata,
                       resolve_topic, unlisted_note)
from .qos import parse_qos
from .records import Chunk
from .recovery import read_index
from .schemas import BagError, Closing
from .split import SplitBag, bag_files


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
        :class:`~backhoe_dob.bag.recovery.RecoveryReport` of the file.
    index
        The :class:`~backhoe_dob.bag.mcap_index.McapIndex` of the file: what it holds and
        where (reindex repairs a file from it).
    """

    def __init__(self, path: Path, mcap_path: Path, metadata: dict[str, Any] | None,
                 notes: list[str]) -> None:
        self.path = path
        self.mcap_path = mcap_path
        self.metadata = metadata
        self._decoders: dict[str, Any] = {}
        self.index = McapIndex(path, mcap_path)
        self._chunk_batches = ChunkBatches(self.index)
        try:
            self.report = read_index(self.index, notes)
            self.index.release_all()  # the index touched every chunk's page(s)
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
        return self.index.message_count

    @property
    def start_time_ns(self) -> int:
        """Earliest log time (0 if empty)."""
        return self.index.start_time

    @property
    def end_time_ns(self) -> int:
        """Latest log time (0 if empty)."""
        return self.index.end_time

    def topics(self) -> dict[str, TopicInfo]:
        """Topics with their types, readable message counts and offered QoS."""
        result: dict[str, TopicInfo] = {}
        for channel_id, (topic, encoding, schema_id, meta) in self.index.channels.items():
            count = self.index.counts.get(channel_id, 0)
            if topic in result:  # several channels on one topic: add them up
                result[topic] = replace(result[topic],
                                        message_count=result[topic].message_count + count)
                continue
            result[topic] = TopicInfo(topic, self.index.msgtype(schema_id), count, encoding,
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
        channels = self.index.channels
        names = {cid: (channels[cid][0], self.index.msgtype(channels[cid][2])) for cid in wanted}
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
        name = self._resolve(topic, self.index.topic_names())
        return concat_sorted([batch[name] for batch in self.joint_state_batches([name])])

    def joint_state_batches(self, topics: Sequence[str], max_bytes: int = BATCH_BYTES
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
        available = self.index.topic_names()
        names = [self._resolve(t, available) for t in topics]
        by_channel: dict[int, str] = {}
        for name in names:
            for cid in self._select(name):
                self._check_joint_state(cid)
                by_channel[cid] = name
        columns: dict[str, tuple[str, ...] | None] = {name: None for name in names}
        batches = self._chunk_batches.batches(set(by_channel), max_bytes)
        for buf, offsets, lengths, times, cids in batches:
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

    def close(self) -> None:
        """Release the file; idempotent."""
        self._chunk_batches.close()
        self.index.close()

    def __repr__(self) -> str:
        return (f'<Bag {str(self.path)!r}: {self.message_count} messages on '
                f'{len(self.topics())} topics{", truncated" if self.report.truncated else ""}>')

    # -- reading ----------------------------------------------------------------------------

    def _select(self, topics: str | Iterable[str] | None) -> set[int]:
        self.index.open_mm()
        if topics is None:
            return set(self.index.channels)
        names = [topics] if isinstance(topics, str) else list(topics)
        wanted: set[int] = set()
        available = sorted({t for t, _, _, _ in self.index.channels.values()})
        for name in names:
            match = self._resolve(name, available)
            wanted |= {cid for cid, c in self.index.channels.items() if c[0] == match}
        return wanted

    def _resolve(self, name: str, available: list[str]) -> str:
        return resolve_topic(name, available, self.path)

    def _merge(self, wanted: set[int], names: dict[int, tuple[str, str]]
               ) -> Iterator[tuple[str, str, int, bytes]]:
        sources: list[tuple[int, int, Any]] = []  # start time, file offset, chunk or None
        for chunk in self.index.chunks:
            if chunk.index is None or any(cid in wanted for cid in chunk.index):
                sources.append((chunk.start_time, chunk.offset, chunk))
        loose = [m for m in self.index.loose if m[0] in wanted]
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
        mm = self.index.open_mm()
        rows = []
        if chunk is None:
            for cid, t, pos, stop in loose:
                rows.append((t, 0, pos, cid, bytes(mm[pos + 31:stop])))
        else:
            for cid, (buf, rec, stops, times) in self.index.chunk_tables(chunk, wanted).items():
                for t, pos, stop in zip(times.tolist(), rec.tolist(), stops.tolist(),
                                        strict=True):
                    rows.append((t, chunk.offset, pos, cid, bytes(buf[pos + 31:stop])))
        rows.sort(key=lambda r: (r[0], r[1], r[2]))
        return rows

    def _schema_text(self, msgtype: str) -> str:
        schema = next((s for s in self.index.schemas.values() if s[0] == msgtype), None)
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
        topic, _, sid, _ = self.index.channels[cid]
        msgtype = self.index.msgtype(sid)
        if msgtype != JOINT_STATE:
            raise BagError(f'topic {topic!r} has type {msgtype or "unknown"}, not {JOINT_STATE}')
        name, encoding, data = self.index.schemas[sid]
        try:
            text = data.decode('utf-8')
        except UnicodeDecodeError:
            raise BagError(f'the schema of {topic!r} is not UTF-8 text') from None
        check_joint_state_schema(topic, text)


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

