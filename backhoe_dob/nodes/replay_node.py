"""replay_node: republish a recorded bag with its timing, like ``ros2 bag play``.

Messages go out as the recorded CDR bytes (no re-encoding), on their recorded topics (or
remapped ones), paced by their log times divided by ``rate``; ``loop`` starts over at the
end.  With ``publish_clock`` the bag's own ``clock`` messages are replayed too (otherwise
``clock`` is left out, so a replay never fights a live plant for sim time).

Main uses: drive a haptic or teleop frontend from a recorded dig, and re-estimate offline:
replaying only ``joint_states`` into a live observer_node reproduces the recorded
``disturbance_estimate``.
"""
from __future__ import annotations

import time

from rclpy.node import Node
from rclpy.serialization import deserialize_message

from ..bag.reader import open_bag
from ..core.errors import BackhoeError, ConfigError
from ..topics import TOPIC_BY_NAME, bare
from .params import NodeParameters, check_params_files
from .recorder_node import get_message, subscription_qos
from .ros_util import run_node
from .runtime import create_wall_timer


def parse_remaps(items) -> dict[str, str]:
    """``['a:=b', ...]`` -> ``{'a': 'b'}`` (names as recorded, without leading slash too)."""
    out = {}
    for item in items:
        src, sep, dst = item.partition(':=')
        if not sep or not src or not dst:
            raise ConfigError(f'remap must be FROM:=TO, got {item!r}')
        out[src.lstrip('/')] = dst
    return out


def _message_class(bag: str, topic: str, msgtype: str, sample: bytes | None):
    """The installed class of a recorded topic's type, checked against its first message:
    a type not installed here, or messages that are not that type as installed (another
    schema under the same name), are refused rather than published undecodable."""
    try:
        cls = get_message(msgtype)
    except (ImportError, AttributeError, ValueError):
        raise ConfigError(f'{bag}: topic {topic!r} has type {msgtype!r}, which is not '
                          'installed here') from None
    if sample is not None:
        try:
            deserialize_message(bytes(sample), cls)
        except Exception:  # noqa: BLE001 - rclpy raises RMWError (or others) for bad bytes
            raise ConfigError(f'{bag}: the messages of topic {topic!r} do not decode as '
                              f'{msgtype} as installed here (recorded with another schema)'
                              ) from None
    return cls


class ReplayNode(Node):
    """Publishes the bag's messages on their topics."""

    def __init__(self) -> None:
        super().__init__('replay_node')
        self.params = NodeParameters(self, 'replay_node')
        v = self.params.config.values
        if not v['bag']:
            raise ConfigError('replay_node needs the parameter bag (a bag directory or .mcap)')
        self.rate = float(v['rate'])
        self.loop = bool(v['loop'])
        remaps = parse_remaps(v['remap'])
        bag = open_bag(v['bag'])
        try:
            wanted = list(v['replay_topics'])
            available = {bare(t): t for t in bag.topics()}
            unknown = [t for t in wanted if t.lstrip('/') not in available
                       and bare(t) not in available]
            if unknown:
                raise ConfigError(f'{v["bag"]} has no topic {unknown[0]!r}; it has '
                                  f'{", ".join(sorted(available))}')
            names = [available[bare(t)] for t in wanted] if wanted else [
                t for b, t in available.items() if b != 'clock' or v['publish_clock']]
            self.messages = [(topic, log, data) for topic, _type, log, data
                             in bag.messages(names)]
            types = {t: info.msgtype for t, info in bag.topics().items()}
            self.report = bag.report.message
        finally:
            bag.close()
        if not self.messages:
            raise ConfigError(f'{v["bag"]}: nothing to replay')
        first = {}
        for topic, _log, data in self.messages:
            first.setdefault(topic, data)
        self.pubs = {}
        for topic in names:
            cls = _message_class(v['bag'], topic, types[topic], first.get(topic))
            out = remaps.get(topic.lstrip('/'), remaps.get(bare(topic), bare(topic)))
            spec = TOPIC_BY_NAME.get(bare(topic))
            qos = subscription_qos(spec) if spec else 100
            self.pubs[topic] = self.create_publisher(cls, out, qos)
        self.log0 = self.messages[0][1]
        self.index = 0
        self.created = time.monotonic_ns()
        self.start_delay_ns = int(v['start_delay'] * 1e9)
        self.t0: int | None = None
        self.published = 0
        self.timer = create_wall_timer(self, 0.001, self.tick)
        self.get_logger().info(f'replaying {len(self.messages)} messages on {len(names)} '
                               f'topics at {self.rate:g}x ({self.report})')

    def tick(self) -> None:
        now = time.monotonic_ns()
        if self.t0 is None:
            # start once every topic has a reader (0.2 s more for the rest of the graph to
            # match), or after start_delay at the latest
            matched = all(p.get_subscription_count() > 0 for p in self.pubs.values())
            waited = now - self.created
            if not ((matched and waited > 200_000_000) or waited >= self.start_delay_ns):
                return
            self.t0 = now
        msgs = self.messages
        while self.index < len(msgs):
            topic, log, data = msgs[self.index]
            due = self.t0 + int((log - self.log0) / self.rate)
            if due > now:
                return
            self.pubs[topic].publish(data)
            self.index += 1
            self.published += 1
        if self.loop:
            self.index = 0
            self.t0 = now
            return
        self.get_logger().info(f'replay done: {self.published} messages')
        self.timer.cancel()
        if self.params.config.values['exit_when_done']:
            self.context.try_shutdown()


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(ReplayNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
