"""Read a bag with the independent readers (rosbags, mcap) and check it against ours; copy
one into a .db3 bag (rosbags' writer) or a split one.

Shared by the bag tests and the node tests (which import it as ``bag.independent``).
"""
from __future__ import annotations

from pathlib import Path

import yaml

from backhoe_dob.bag.reader import open_bag
from backhoe_dob.bag.split import bag_files
from backhoe_dob.bag.writer import BagWriter


def ours(path) -> list[tuple[str, int, bytes]]:
    with open_bag(path) as bag:
        return [(topic, log, data) for topic, _, log, data in bag.messages()]


def with_rosbags(path: Path) -> tuple[list[tuple[str, int, bytes]], dict[str, int], int]:
    """Messages in log-time order, per-topic counts from the metadata, total count."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        rows = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
        counts = {c.topic: c.msgcount for c in reader.connections}
        total = reader.message_count
    return rows, counts, total


def with_mcap(files: list[Path]) -> list[tuple[str, int, int, int, bytes]]:
    """(topic, log, publish, sequence, data) of every file through mcap's indexed reader,
    after a full CRC-checked stream over each file."""
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader

    rows = []
    for file in files:
        with open(file, 'rb') as f:
            kinds = [type(r).__name__ for r in StreamReader(f, validate_crcs=True).records]
        assert kinds[-1] == 'Footer' and 'DataEnd' in kinds, file
        with open(file, 'rb') as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            got = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                   for _, ch, m in reader.iter_messages(log_time_order=True)]
        assert summary.statistics.message_count == len(got)
        assert sum(summary.statistics.channel_message_counts.values()) == len(got)
        rows.extend(got)
    return rows


def metadata(path: Path) -> dict:
    return yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def check_whole(path: Path, expected: list[tuple[str, int, bytes]]) -> None:
    """Every reader returns exactly ``expected`` and metadata.yaml counts it."""
    expected = sorted(expected, key=lambda m: m[1])
    rows, counts, total = with_rosbags(path)
    assert [(t, log) for t, log, _ in rows] == [(t, log) for t, log, _ in expected]
    assert rows == expected
    mrows = with_mcap(bag_files(path))
    assert sorted((t, log, d) for t, log, _, _, d in mrows) == sorted(expected)
    info = metadata(path)
    per_topic = {}
    for topic, _, _ in expected:
        per_topic[topic] = per_topic.get(topic, 0) + 1
    assert info['message_count'] == total == len(expected)
    assert {t['topic_metadata']['name']: t['message_count']
            for t in info['topics_with_message_count'] if t['message_count']} == per_topic
    assert {k: v for k, v in counts.items() if v} == per_topic
    assert sum(f['message_count'] for f in info['files']) == len(expected)
    assert info['relative_file_paths'] == [p.name for p in bag_files(path)]
    if expected:
        assert info['starting_time']['nanoseconds_since_epoch'] == expected[0][1]
        assert info['duration']['nanoseconds'] == expected[-1][1] - expected[0][1]
    with open_bag(path) as bag:
        assert not bag.report.truncated


def to_db3(src: Path, dst: Path) -> Path:
    """Copy a bag into a rosbag2 sqlite3 bag with rosbags' writer."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with open_bag(src) as bag, Writer(dst, version=9,
                                      storage_plugin=StoragePlugin.SQLITE3) as writer:
        connections = {name: writer.add_connection(name, info.msgtype, typestore=store)
                       for name, info in bag.topics().items()}
        for topic, _type, log, data in bag.messages():
            writer.write(connections[topic], log, data)
    return dst


def to_split(src: Path, dst: Path, seconds: float) -> Path:
    """Copy a bag into a bag split every ``seconds`` of log time, with our writer."""
    with open_bag(src) as bag, BagWriter(dst, max_bag_duration=seconds) as writer:
        for name, info in bag.topics().items():
            writer.add_topic(name, info.msgtype, qos=info.offered_qos_profiles)
        for topic, _type, log, data in bag.messages():
            writer.write(topic, data, log)
    return dst
