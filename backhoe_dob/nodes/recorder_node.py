"""recorder_node: records the suite's topics into a rosbag2-style MCAP bag.

As rosbag2 records: messages are taken as serialized CDR bytes (``raw=True``
subscriptions); log time is the receive timestamp and publish time the source timestamp of
the message info (the middleware's, not when the Python callback ran); each topic's channel
is created when its first message arrives, with the QoS profiles its publishers offer then
(``get_publishers_info_by_topic``: the middleware reports history ``unknown`` and depth 0, as
in rosbag2's bags).  The bag closes chunks every ``flush_period`` (and a timer flushes on
quiet topics), so a SIGKILL loses at most that much; SIGINT/SIGTERM finalize the files with
their summary and index and write ``metadata.yaml``.  ``max_bag_size``/``max_bag_duration``
split the bag into several files like ``ros2 bag record``.

With ``use_sim_time:=true`` (rclpy's own parameter) the log time is the node's ROS time when
the message is taken, the latest ``/clock``, as ``ros2 bag record --use-sim-time`` logs it:
a bag of a simulation then plays back on its own time line.  Messages taken before the first
``/clock`` are logged at 0 (rosbag2 does not subscribe until then; here nothing is dropped);
our plant's first ``/clock`` is 0 too.
"""
from __future__ import annotations

import importlib
import time
from datetime import datetime
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.options import bag_options, hydraulic_labels
from ..bag.writer import BagWriter
from ..core.errors import BackhoeError, ConfigError
from ..topics import TOPIC_BY_NAME, TOPICS, bare
from .params import NodeParameters, check_params_files
from .ros_util import run_node
from .runtime import create_wall_timer

RECORD_DEPTH = 1000


def get_message(msgtype: str):
    """The rclpy message class of ``pkg/msg/Type``."""
    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def subscription_qos(topic) -> QoSProfile:
    """A subscription that matches the topic's publishers and absorbs bursts.

    Reliable volatile topics are read KEEP_ALL: a recorder that stalled (4 s, SIGSTOP) then
    took the writers' backlog slower than DDS delivered it, and a KEEP_LAST 1,000 reader
    overwrote 2,690 of 8,000 states of a lockstep bag; KEEP_ALL keeps every sample it got
    until it is written (the writers' own depth bounds what a stall can cost, see
    ``backhoe_dob.nodes.ros_util.log_depth``).
    """
    reliability, durability, depth = topic.qos
    if reliability == 'reliable' and durability == 'volatile':
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=RECORD_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, RECORD_DEPTH) if durability == 'volatile' else depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if durability == 'transient_local'
                    else DurabilityPolicy.VOLATILE))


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
    compression : str
        ``none``, ``lz4`` or ``zstd`` chunks.
    max_bag_size, max_bag_duration
        Split the bag (bytes, seconds; 0 = never).
    sim_time : bool
        Log times from the node's ROS clock (``use_sim_time``: the latest ``/clock``)
        instead of the middleware's receive timestamps.
    """

    def __init__(self, node: Node, path: str | Path, topics, *,
                 custom_data: dict[str, str] | None = None, sim_time: bool = False,
                 **bag_options) -> None:
        unknown = [t for t in topics if t not in TOPIC_BY_NAME]
        if unknown:
            raise ConfigError(f'recorder: unknown topic {unknown[0]!r}; known: '
                              f'{", ".join(TOPIC_BY_NAME)}')
        self.node = node
        self.sim_time = bool(sim_time)
        # bag_options: BagWriter's, from the parameters (backhoe_dob.bag.options)
        self.bag = BagWriter(path, custom_data=custom_data, **bag_options)
        self.counts: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self._declared: set[str] = set()
        self._subs = []
        for name in topics:
            topic = TOPIC_BY_NAME[name]
            resolved = node.resolve_topic_name(name)
            self.types[resolved] = topic.msgtype
            self.counts[resolved] = 0
            self._subs.append(node.create_subscription(
                get_message(topic.msgtype), name, self._callback(resolved),
                subscription_qos(topic), raw=True))
        period = bag_options.get('flush_period_s', 0.1)
        self.timer = create_wall_timer(node, period, self.bag.flush)

    def unmatched(self) -> list[str]:
        """Recorded topics that have no matched publisher yet."""
        return [sub.topic_name for sub in self._subs if sub.get_publisher_count() == 0]

    def offered_qos(self, resolved: str) -> list:
        """The QoS profiles the topic's publishers offer now (rclpy ``QoSProfile`` each);
        none once a signal has shut the context down (the graph cannot be asked then, and
        the bag must still close)."""
        try:
            infos = self.node.get_publishers_info_by_topic(resolved)
        except Exception:  # noqa: BLE001 - rclpy's RCLError on a shut-down context
            if self.node.context.ok():
                raise
            return []
        return [info.qos_profile for info in infos]

    def _declare(self, resolved: str) -> None:
        """Create the topic's channel with what its publishers offer, as rosbag2 does when
        it subscribes to a discovered topic."""
        self.bag.add_topic(resolved, self.types[resolved], qos=self.offered_qos(resolved))
        self._declared.add(resolved)

    def _callback(self, resolved: str):
        write = self.bag.write
        counts = self.counts
        declared = self._declared
        now = time.time_ns
        clock = self.node.get_clock()

        def on_message(data: bytes, info: dict) -> None:
            # the middleware's receive and source timestamps (rmw_message_info_t), as
            # rosbag2 records them; the wall clock only if the rmw gives none; with sim
            # time the ROS clock's now, as rosbag2 with --use-sim-time
            if self.sim_time:  # the source timestamp is wall time: publish time = log time
                log = pub = clock.now().nanoseconds
            else:
                log = info['received_timestamp'] or now()
                pub = info['source_timestamp'] or log
            if resolved not in declared:
                self._declare(resolved)
            write(resolved, data, log, pub)
            counts[resolved] += 1
        return on_message

    def drain(self, executor, *, quiet: float, limit: float, ignore=(),
              expect: dict[str, int] | None = None, patience: float = 5.0) -> None:
        """Spin ``executor`` until no message arrived for ``quiet`` seconds on the recorded
        topics (but those named in ``ignore``), or for ``limit`` seconds at most.

        ``expect`` (bare topic name: count) waits longer for topics still short of their
        count: quiet must then last ``patience`` seconds.  A writer's backlog after a
        stalled recorder comes back in bursts of repairs with pauses longer than ``quiet``,
        and stopping its node then loses the rest (`backhoe-dob run` lost nearly all of one
        writer's messages in about 1 run in 4 after a 4 s stall)."""
        watched = [t for t in self.counts if bare(t) not in ignore]
        short = {self.node.resolve_topic_name(t): n for t, n in (expect or {}).items()}
        start = last_change = time.monotonic()
        seen = sum(self.counts[t] for t in watched)
        while True:
            now = time.monotonic()
            behind = any(self.counts.get(t, 0) < n for t, n in short.items())
            if now - last_change >= (patience if behind else quiet) or now - start >= limit:
                return
            executor.spin_once(0.02)
            total = sum(self.counts[t] for t in watched)
            if total != seen:
                seen, last_change = total, time.monotonic()

    def close(self) -> None:
        """Declare the topics that never received a message (with whatever publishers are
        known now), then close the bag (summary, index, metadata.yaml)."""
        try:
            for resolved in self.types:
                if resolved not in self._declared:
                    self._declare(resolved)
        finally:
            self.bag.close()


class RecorderNode(Node):
    """Records ``topics`` into ``bag_path``."""

    def __init__(self) -> None:
        super().__init__('recorder_node')
        self.params = NodeParameters(self, 'recorder_node')
        cfg = self.params.config.values
        path = Path(cfg['bag_path']) if cfg['bag_path'] else default_bag_path()
        topics = list(cfg['record_topics']) or [t.name for t in TOPICS]
        # a hydraulic run's configuration, for the energy analyze reports
        sim_time = bool(self.get_parameter('use_sim_time').value)
        self.recorder = Recorder(self, path, topics, custom_data=hydraulic_labels(cfg) or None,
                                 sim_time=sim_time, **bag_options(cfg))
        self.get_logger().info(f'recording {len(topics)} topics into {path}'
                               + (' (log times: /clock, use_sim_time)' if sim_time else ''))

    def destroy_node(self) -> None:
        self.recorder.close()
        logger = self.get_logger()
        super().destroy_node()
        # after the node is gone: with the context already shut down (SIGINT), a line
        # logged before would fail to reach rosout and say so on stderr
        files = self.recorder.bag.files
        logger.info(f'bag closed: {self.recorder.bag.message_count} messages in {len(files)} '
                    f'file{"s" if len(files) != 1 else ""}')


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(RecorderNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
