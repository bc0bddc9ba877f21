"""Bags of several MCAP files (split by size or duration), read as one.

``ros2 bag record --max-bag-size``/``--max-bag-duration`` (and :class:`BagWriter
<backhoe_dob.bag.writer.BagWriter>` with ``max_bag_size``/``max_bag_duration``) write a bag
as ``<name>_0.mcap``, ``<name>_1.mcap``, ...; :func:`bag_files` lists them in that order and
:class:`SplitBag` reads them as one bag, each file a :class:`~backhoe_dob.bag.reader.Bag` of
its own (so a cut last file is recovered like a single one).
"""
from __future__ import annotations

import heapq
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from .batches import BATCH_BYTES, concat_sorted, empty_joint_states
from .cdr import JointStateArrays
from .metadata import TopicInfo, resolve_topic
from .recovery import RecoveryReport
from .schemas import Closing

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

    Same interface as :class:`~backhoe_dob.bag.reader.Bag`; ``files`` are the opened
    :class:`~backhoe_dob.bag.reader.Bag` of each file, in order (so a cut last file is
    recovered like a single one).  Topics are matched by name across files.
    """

    def __init__(self, path: Path, files: list[Any], metadata: dict[str, Any] | None,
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
        return [resolve_topic(n, available, self.files[0].path) for n in names]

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
            if any(s[0] == msgtype for s in b.index.schemas.values()):
                return b.decode(msgtype, data)
        return self.files[0].decode(msgtype, data)

    def joint_states(self, topic: str = 'joint_states') -> JointStateArrays:
        (name,) = self._names(topic)
        return concat_sorted([b.joint_states(name) for b in self.files if name in b.topics()])

    def joint_state_batches(self, topics: Sequence[str], max_bytes: int = BATCH_BYTES
                            ) -> Iterator[dict[str, JointStateArrays]]:
        """As :meth:`Bag.joint_state_batches`, file after file (a file without one of the
        topics contributes empty arrays for it)."""
        names = self._names(list(topics))
        empty = empty_joint_states()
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
