"""recorder_node: records the suite's topics into a rosbag2-style MCAP bag.

Messages are taken as serialized CDR bytes (``raw=True`` subscriptions), as rosbag2 does,
and written with their receive time as log time.  The bag closes chunks every
``flush_period`` (and a timer flushes on quiet topics), so a SIGKILL loses at most that much;
SIGINT/SIGTERM finalize the file with its summary and index.
"""
from __future__ import annotations

import time
from datetime import datetime
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
import importlib

from ..bag.writer import BagWriter
from ..core.errors import BackhoeError, ConfigError
from ..topics import TOPIC_BY_NAME, TOPICS
from .params import NodeParameters, check_params_files
from .ros_util import run_node
from .runtime import create_wall_timer

RECORD_DEPTH = 1000


def get_message(msgtype: str):
    """The rclpy message class of ``pkg/msg/Type``."""
    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def subscription_qos(topic) -> QoSProfile:
    """A subscription that matches the topic's publishers and absorbs bursts."""
    reliability, durability, depth = topic.qos
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, RECORD_DEPTH) if durability == 'volatile' else depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if durability == 'transient_local'
                    else DurabilityPolicy.VOLATILE))


def offered_qos(topic) -> dict:
    reliability, durability, depth = topic.qos
    return {'history': 'keep_last', 'depth': depth, 'reliability': reliability,
            'durability': durability}


def default_bag_path() -> Path:
    return Path('bags') / datetime.now().strftime('backhoe_%Y%m%d_%H%M%S')


class Recorder:
    """Raw subscriptions of ``node`` feeding a BagWriter (used by the node and by ``run``).

    Parameters
    ----------
    node : rclpy.node.Node
    path : path
        New bag directory.
    topics : list of str
        Topic names of :data:`backhoe_dob.topics.TOPICS` (relative to the node's namespace).
    flush_period : float
        Chunk period [s].
    custom_data : dict, optional
        Strings stored in the bag's metadata (``backhoe-dob run`` stores the preset, mode
        and use_dob, so ``analyze`` can label the run).
    """

    def __init__(self, node: Node, path: str | Path, topics, flush_period: float = 0.1,
                 custom_data: dict[str, str] | None = None, compression: str = 'none'
                 ) -> None:
        unknown = [t for t in topics if t not in TOPIC_BY_NAME]
        if unknown:
            raise ConfigError(f'recorder: unknown topic {unknown[0]!r}; known: '
                              f'{", ".join(TOPIC_BY_NAME)}')
        self.node = node
        self.bag = BagWriter(path, flush_period_s=flush_period, custom_data=custom_data,
                             compression=compression)
        self.counts: dict[str, int] = {}
        self._subs = []
        for name in topics:
            topic = TOPIC_BY_NAME[name]
            resolved = node.resolve_topic_name(name)
            self.bag.add_topic(resolved, topic.msgtype, qos=offered_qos(topic))
            self.counts[resolved] = 0
            self._subs.append(node.create_subscription(
                get_message(topic.msgtype), name, self._callback(resolved),
                subscription_qos(topic), raw=True))
        self.timer = create_wall_timer(node, flush_period, self.bag.flush)

    def unmatched(self) -> list[str]:
        """Recorded topics that have no matched publisher yet."""
        return [sub.topic_name for sub in self._subs if sub.get_publisher_count() == 0]

    def _callback(self, resolved: str):
        write = self.bag.write
        counts = self.counts

        def on_message(data: bytes) -> None:
            write(resolved, data, time.time_ns())
            counts[resolved] += 1
        return on_message

    def close(self) -> None:
        self.bag.close()


class RecorderNode(Node):
    """Records ``topics`` into ``bag_path``."""

    def __init__(self) -> None:
        super().__init__('recorder_node')
        self.params = NodeParameters(self, 'recorder_node')
        cfg = self.params.config.values
        path = Path(cfg['bag_path']) if cfg['bag_path'] else default_bag_path()
        topics = list(cfg['record_topics']) or [t.name for t in TOPICS]
        self.recorder = Recorder(self, path, topics, float(cfg['flush_period']),
                                 compression=cfg['compression'])
        self.get_logger().info(f'recording {len(topics)} topics into {path}')

    def destroy_node(self) -> None:
        self.recorder.close()
        logger = self.get_logger()
        super().destroy_node()
        # after the node is gone: with the context already shut down (SIGINT), a line
        # logged before would fail to reach rosout and say so on stderr
        logger.info(f'bag closed: {self.recorder.bag.message_count} messages')


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(RecorderNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
