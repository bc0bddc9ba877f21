"""replay_node: republish a recorded bag with its timing, like ``ros2 bag play``.

Messages go out as the recorded CDR bytes (no re-encoding), on their recorded topics (or
remapped ones), paced by their log times divided by ``rate``; ``loop`` starts over at the
end.  With ``publish_clock`` the bag's own ``clock`` messages are replayed too (otherwise
``clock`` is left out, so a replay never fights a live plant for sim time).

Main uses: drive a haptic or teleop frontend from a recorded dig, and re-estimate offline:
replaying only ``joint_states`` into a live observer_node reproduces the recorded
``disturbance_estimate``.

Messages are streamed from the bag (any length, split or ``.db3``), not loaded first.  At
the end the node waits until every reliable reader has acknowledged what it published and
logs what it planned and published per topic and how late messages went out, so a receiver
that drops (a shallow history behind a slow callback) shows as received < published.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message

from ..bag.reader import open_bag
from ..bag.schemas import BagError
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


class Lateness:
    """How late messages went out after their due time: a log-spaced histogram (1 us to
    100 s, 10 bins a decade), so a long replay is summarised in constant memory."""

    EDGES_NS = np.logspace(3, 11, 81)

    def __init__(self) -> None:
        self.counts = np.zeros(self.EDGES_NS.shape[0] + 1, np.int64)
        self.max_ns = 0

    def add(self, late_ns: int) -> None:
        self.counts[int(np.searchsorted(self.EDGES_NS, late_ns))] += 1
        if late_ns > self.max_ns:
            self.max_ns = late_ns

    def percentile(self, q: float) -> float:
        """Upper edge [ns] of the bin holding the q-th percentile (0 if nothing went out;
        the top edge, 100 s, for anything beyond)."""
        total = int(self.counts.sum())
        if not total:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.counts), q / 100.0 * total))
        return float(self.EDGES_NS[min(k, self.EDGES_NS.shape[0] - 1)])


class ReplayNode(Node):
    """Publishes the bag's messages on their topics, streamed from the bag.

    Attributes
    ----------
    planned : dict
        Messages to publish per topic (per pass, for ``loop``).
    published : dict
        Messages handed to each publisher so far.
    lateness : Lateness
        How late after their due time they went out.
    """

    def __init__(self) -> None:
        super().__init__('replay_node')
        self.params = NodeParameters(self, 'replay_node')
        v = self.params.config.values
        if not v['bag']:
            raise ConfigError('replay_node needs the parameter bag (a bag directory or .mcap)')
        self.rate = float(v['rate'])
        self.loop = bool(v['loop'])
        remaps = parse_remaps(v['remap'])
        self.bag = open_bag(v['bag'])
        try:
            topics = self.bag.topics()
            wanted = list(v['replay_topics'])
            available = {bare(t): t for t in topics}
            unknown = [t for t in wanted if t.lstrip('/') not in available
                       and bare(t) not in available]
            if unknown:
                raise ConfigError(f'{v["bag"]} has no topic {unknown[0]!r}; it has '
                                  f'{", ".join(sorted(available))}')
            names = [available[bare(t)] for t in wanted] if wanted else [
                t for b, t in available.items() if b != 'clock' or v['publish_clock']]
            self.names = [t for t in names if topics[t].message_count]
            self.planned = {t: topics[t].message_count for t in self.names}
            if not self.names:
                raise ConfigError(f'{v["bag"]}: nothing to replay')
            self.report = self.bag.report.message
            self.pubs = {}
            for topic in self.names:
                first = next(iter(self.bag.messages(topic)))[3]
                cls = _message_class(v['bag'], topic, topics[topic].msgtype, first)
                out = remaps.get(topic.lstrip('/'), remaps.get(bare(topic), bare(topic)))
                spec = TOPIC_BY_NAME.get(bare(topic))
                qos = subscription_qos(spec) if spec else 100
                self.pubs[topic] = self.create_publisher(cls, out, qos)
            self._start_pass()
        except BaseException:
            self.bag.close()
            raise
        self.log0 = self.next[2]
        self.created = time.monotonic_ns()
        self.start_delay_ns = int(v['start_delay'] * 1e9)
        self.t0: int | None = None
        self.published = {t: 0 for t in self.names}
        self.passes = 0
        self.done = False
        self.lateness = Lateness()
        self.timer = create_wall_timer(self, 0.001, self.tick)
        self.get_logger().info(f'replaying {sum(self.planned.values())} messages on '
                               f'{len(self.names)} topics at {self.rate:g}x ({self.report})')

    def _start_pass(self) -> None:
        self.stream = self.bag.messages(self.names)
        self.next = next(self.stream, None)

    def tick(self) -> None:
        now = time.monotonic_ns()
        if self.t0 is None:
            # start once every topic has its readers (0.2 s more for the rest of the graph
            # to match), or after start_delay at the latest
            need = self.params.config.values['wait_for_readers']
            matched = all(p.get_subscription_count() >= need for p in self.pubs.values())
            waited = now - self.created
            if not ((matched and waited > 200_000_000) or waited >= self.start_delay_ns):
                return
            self.t0 = now
        while self.next is not None:
            topic, _type, log, data = self.next
            due = self.t0 + int((log - self.log0) / self.rate)
            if due > now:
                return
            self.pubs[topic].publish(data)
            self.published[topic] += 1
            self.lateness.add(now - due)
            try:
                self.next = next(self.stream, None)
            except BagError as exc:  # damage found only now, deep in a long bag
                _FAILURES.append(f'{exc} (after {sum(self.published.values())} messages)')
                self.timer.cancel()
                self.done = True
                self.get_logger().info(self.summary().replace('replay done', 'replay failed'))
                self.context.try_shutdown()
                return
            now = time.monotonic_ns()
        self.passes += 1
        if self.loop:
            self._start_pass()
            self.t0 = time.monotonic_ns()
            return
        self.timer.cancel()
        self.done = True
        self.finish()
        if self.params.config.values['exit_when_done']:
            self.context.try_shutdown()

    def finish(self, timeout: float = 5.0) -> bool:
        """Wait until every reliable reader acknowledged what was published, then log the
        summary: published vs planned per topic, lateness, acknowledgement."""
        from rclpy.duration import Duration

        acked = True
        for pub in self.pubs.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                acked &= bool(pub.wait_for_all_acked(Duration(seconds=timeout)))
        self.get_logger().info(self.summary(acked))
        return acked

    def summary(self, acked: bool | None = None) -> str:
        """One line: what was planned and published, per topic, and how late."""
        planned = sum(self.planned.values()) * max(1, self.passes)
        published = sum(self.published.values())
        topics = ', '.join(f'{bare(t)} {self.published[t]}/{self.planned[t] * max(1, self.passes)}'
                           for t in self.names)
        late = self.lateness
        text = (f'replay done: published {published} of {planned} planned messages ({topics}); '
                f'late p50 {late.percentile(50) * 1e-6:.2g} ms, p99 '
                f'{late.percentile(99) * 1e-6:.2g} ms, max {late.max_ns * 1e-6:.3g} ms')
        if acked is not None:
            text += ('; every reliable reader acknowledged all' if acked else
                     '; NOT every reliable reader acknowledged all within 5 s')
        return text

    def destroy_node(self) -> None:
        text = None if self.done else self.summary().replace('replay done', 'replay stopped')
        logger = self.get_logger()
        self.bag.close()
        super().destroy_node()
        # interrupted: say how far it got, after the node is gone (as the recorder does:
        # with the context shut down by SIGINT, a line logged before fails to reach rosout
        # and says so on stderr)
        if text is not None:
            logger.info(text)


_FAILURES: list[str] = []


def replay(args: list[str] | None = None) -> str | None:
    """Run the node until the bag is replayed; the error that stopped it mid-stream, if
    any (a bad configuration exits with status 2 before it starts)."""
    _FAILURES.clear()
    run_node(ReplayNode, args, config_errors=(BackhoeError,))
    return _FAILURES[0] if _FAILURES else None


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    failure = replay(args)
    if failure:
        print(f'replay_node: error: {failure}', file=sys.stderr, flush=True)
        raise SystemExit(2)


if __name__ == '__main__':
    main()
