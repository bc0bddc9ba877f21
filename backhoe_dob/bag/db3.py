"""Read rosbag2 ``sqlite3`` bags (``.db3``) through ``rosbags``.

We write MCAP only; ``.db3`` is what ``ros2 bag record`` wrote before Iron (and still does
with ``-s sqlite3``).  Rather than read its tables by hand, :class:`Db3Bag` uses the
independent ``rosbags`` library (``rosbags.rosbag2.Reader``: metadata.yaml, every sqlite3
schema version, split files, zstd file compression) and offers the interface of
:class:`~backhoe_dob.bag.reader.Bag`, so ``analyze`` and ``replay`` take such bags unchanged.
JointStates go through the same vectorized decode as for MCAP, batch by batch.
"""
from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .batches import BATCH_BYTES, JOINT_STATE, check_joint_state_schema, concat_sorted
from .cdr import JointStateArrays, decode_joint_states
from .codec import decoder_for
from .metadata import TopicInfo, resolve_topic
from .recovery import RecoveryReport
from .schemas import BagError, Closing, message_definition

_QOS_NAMES = ('history', 'reliability', 'durability', 'liveliness')
_QOS_TIMES = ('deadline', 'lifespan', 'liveliness_lease_duration')


def _qos_dict(qos: Any) -> dict[str, Any]:
    """A rosbags ``Qos`` in rosbag2's metadata form."""
    out: dict[str, Any] = {}
    for key in _QOS_NAMES:
        value = getattr(qos, key, None)
        out[key] = value.name.lower() if hasattr(value, 'name') else str(value)
        if key == 'history':
            out['depth'] = int(getattr(qos, 'depth', 0))
    for key in _QOS_TIMES:
        value = getattr(qos, key, None)
        out[key] = {'sec': int(getattr(value, 'sec', 0)), 'nsec': int(getattr(value, 'nsec', 0))}
    out['avoid_ros_namespace_conventions'] = bool(
        getattr(qos, 'avoid_ros_namespace_conventions', False))
    return out


class Db3Bag(Closing):
    """An opened sqlite3 bag directory; create it with :func:`~backhoe_dob.bag.reader.open_bag`.

    Raises
    ------
    BagError
        If ``rosbags`` cannot open it (one line, its reason).
    """

    def __init__(self, path: Path, metadata: dict[str, Any] | None) -> None:
        from rosbags.rosbag2 import Reader

        self.path = path
        self.metadata = metadata
        try:
            self._reader = Reader(path)
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises its own error types
            raise BagError(f'{path} (sqlite3) cannot be read with rosbags: '
                           f'{" ".join(str(exc).split())}') from None
        self._connections = list(self._reader.connections)
        for c in self._connections:
            if c.ext.serialization_format != 'cdr':
                self.close()
                raise BagError(f'{path} is not a ROS 2 bag: topic {c.topic!r} is serialized as '
                               f'{c.ext.serialization_format!r}, not cdr')
        files = (metadata or {}).get('relative_file_paths') or []
        self.mcap_path = path / str(files[0]) if files else path
        self._decoders: dict[str, Any] = {}
        count = self.message_count
        self.report = RecoveryReport(count, False, f'{path.name} (sqlite3, read with rosbags): '
                                     f'{count} messages on {len(self.topics())} topics.')

    @property
    def message_count(self) -> int:
        return sum(c.msgcount for c in self._connections)

    @property
    def start_time_ns(self) -> int:
        return int(self._reader.start_time) if self.message_count else 0

    @property
    def end_time_ns(self) -> int:
        return int(self._reader.end_time) if self.message_count else 0

    def topics(self) -> dict[str, TopicInfo]:
        result: dict[str, TopicInfo] = {}
        for c in self._connections:
            if c.topic in result:
                result[c.topic] = replace(result[c.topic], message_count=result[c.topic]
                                          .message_count + c.msgcount)
                continue
            result[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount,
                                        c.ext.serialization_format,
                                        [_qos_dict(q) for q in c.ext.offered_qos_profiles],
                                        c.digest if str(c.digest).startswith('RIHS') else '')
        return result

    def _resolve(self, name: str) -> str:
        return resolve_topic(name, sorted({c.topic for c in self._connections}), self.path)

    def _select(self, topics: str | Iterable[str] | None) -> list[Any]:
        if topics is None:
            return list(self._connections)
        names = {self._resolve(t) for t in ([topics] if isinstance(topics, str) else topics)}
        return [c for c in self._connections if c.topic in names]

    def messages(self, topics: str | Iterable[str] | None = None
                 ) -> Iterator[tuple[str, str, int, bytes]]:
        """Yield ``(topic, msgtype, log_time_ns, cdr_bytes)`` in log-time order."""
        connections = self._select(topics)
        if not connections:
            return iter(())
        return ((c.topic, c.msgtype, int(t), bytes(raw))
                for c, t, raw in self._reader.messages(connections=connections))

    def _definition(self, msgtype: str) -> str:
        for c in self._connections:
            if c.msgtype == msgtype and c.msgdef.data and c.msgdef.format.name == 'MSG':
                return c.msgdef.data
        return message_definition(msgtype)  # an older bag without definitions

    def decode(self, msgtype: str, data: bytes | memoryview) -> Any:
        """Decode CDR ``data`` of ``msgtype`` (the bag's definition, else the installed one)."""
        decoder = self._decoders.get(msgtype)
        if decoder is None:
            decoder = self._decoders[msgtype] = decoder_for(msgtype, self._definition(msgtype))
        return decoder(data)

    def joint_state_batches(self, topics: Sequence[str], max_bytes: int = BATCH_BYTES
                            ) -> Iterator[dict[str, JointStateArrays]]:
        """As :meth:`Bag.joint_state_batches`: the messages of about ``max_bytes`` at a time
        joined into one buffer and decoded together."""
        names = [self._resolve(t) for t in topics]
        for name in names:
            msgtype = next(c.msgtype for c in self._connections if c.topic == name)
            if msgtype != JOINT_STATE:
                raise BagError(f'topic {name!r} has type {msgtype}, not {JOINT_STATE}')
            check_joint_state_schema(name, self._definition(msgtype))
        columns: dict[str, tuple[str, ...] | None] = {n: None for n in names}
        parts: list[bytes] = []
        rows: list[tuple[int, int]] = []   # (topic index, log time)
        size = 0
        index = {n: k for k, n in enumerate(names)}
        for topic, _type, log, data in self.messages(names):
            parts.append(data)
            rows.append((index[topic], log))
            size += len(data)
            if size >= max_bytes:
                yield self._batch(names, columns, parts, rows)
                parts, rows, size = [], [], 0
        if rows or not names:
            yield self._batch(names, columns, parts, rows)

    @staticmethod
    def _batch(names: list[str], columns: dict[str, tuple[str, ...] | None],
               parts: list[bytes], rows: list[tuple[int, int]]
               ) -> dict[str, JointStateArrays]:
        lengths = np.array([len(p) for p in parts], np.int64)
        offsets = np.concatenate(([0], np.cumsum(lengths)[:-1])) if parts else lengths
        buf = np.frombuffer(b''.join(parts), np.uint8)
        owner = np.array([r[0] for r in rows], np.int64)
        times = np.array([r[1] for r in rows], np.int64)
        out = {}
        for k, name in enumerate(names):
            pick = np.flatnonzero(owner == k)
            part = decode_joint_states(buf, offsets[pick], lengths[pick], names=columns[name])
            if columns[name] is None and len(part):
                columns[name] = part.names
            out[name] = replace(part, log_time_ns=times[pick])
        return out

    def joint_states(self, topic: str = 'joint_states') -> JointStateArrays:
        name = self._resolve(topic)
        return concat_sorted([b[name] for b in self.joint_state_batches([name])])

    def close(self) -> None:
        reader = getattr(self, '_reader', None)
        if reader is not None:
            try:
                reader.close()
            except Exception:  # noqa: BLE001 - closing twice, or a half-opened reader
                pass
            self._reader = None

    def __repr__(self) -> str:
        return f'<Db3Bag {str(self.path)!r}: {self.message_count} messages>'
