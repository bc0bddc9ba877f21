"""Intra-process delivery (nodes/intra_process.py) over real rclpy and Fast DDS: the nodes of
one executor hand each other their messages, DDS carries them only to readers elsewhere (a
second context: another DDS participant, as another process is), and no message is handled
twice or lost either way."""
from __future__ import annotations

import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from std_msgs.msg import String

from backhoe_dob.nodes.intra_process import IntraProcess
from backhoe_dob.nodes.lean_executor import LeanExecutor
from backhoe_dob.nodes.runtime import create_wall_timer

pytestmark = pytest.mark.ros

HANG = 60.0  # only a hung graph takes this long


def _bytes(text: str) -> bytes:
    """CDR of std_msgs/String `text` (what a raw subscription is handed)."""
    from rclpy.serialization import serialize_message
    return serialize_message(String(data=text))


def _text(data: bytes) -> str:
    from rclpy.serialization import deserialize_message
    return deserialize_message(data, String).data


@pytest.fixture
def domain():
    from rosproc import allocate_domain_id
    return allocate_domain_id()


@pytest.fixture
def contexts(domain):
    """Two contexts on one domain: "this process" and one "outside" it."""
    made = []
    for _ in range(2):
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        made.append(ctx)
    try:
        yield made
    finally:
        for ctx in made:
            rclpy.try_shutdown(context=ctx)


class Pair:
    """A writer node and a reader node (raw) in one executor, linked."""

    def __init__(self, ctx: Context, topic: str = 'loop') -> None:
        self.writer = Node('writer', context=ctx)
        self.reader = Node('reader', context=ctx)
        self.got: list[str] = []
        self.pub = self.writer.create_publisher(String, topic, 10)
        self.reader.create_subscription(String, topic, lambda d: self.got.append(_text(d)),
                                        100, raw=True)
        self.exe = LeanExecutor(context=ctx)
        for n in (self.writer, self.reader):
            self.exe.add_node(n)
        self.link = IntraProcess.link(self.exe, [self.writer, self.reader])

    def close(self) -> None:
        self.exe.shutdown()
        self.writer.destroy_node()
        self.reader.destroy_node()


def _spin_until(executors, cond, timeout: float = HANG) -> bool:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        for exe in executors:
            exe.spin_once(timeout_sec=0.01)
    return True


def test_with_no_reader_outside_messages_stay_in_the_process(contexts):
    pair = Pair(contexts[0])
    try:
        (route,) = pair.link.routes
        assert _spin_until([pair.exe], lambda: pair.pub.get_subscription_count() == 1)
        for k in range(50):
            pair.pub.publish(_bytes(f'm{k}'))
        assert _spin_until([pair.exe], lambda: len(pair.got) >= 50)
        for _ in range(20):  # anything more (a DDS copy) would come now
            pair.exe.spin_once(timeout_sec=0.01)
        assert pair.got == [f'm{k}' for k in range(50)]
        assert (route.local, route.dds) == (50, 0)
    finally:
        pair.close()


def test_a_reader_outside_gets_every_message_and_the_local_one_each_once(contexts):
    pair = Pair(contexts[0])
    outside = Node('outside', context=contexts[1])
    seen: list[str] = []
    outside.create_subscription(String, 'loop', lambda m: seen.append(m.data), 1000)
    out_exe = LeanExecutor(outside)
    try:
        (route,) = pair.link.routes
        exes = [pair.exe, out_exe]
        assert _spin_until(exes, lambda: pair.pub.get_subscription_count() == 2)
        warm = 0
        while not seen:  # until the outside reader has matched the writer too
            pair.pub.publish(_bytes('warm-up'))
            warm += 1
            _spin_until(exes, lambda: bool(seen), timeout=0.1)
        for k in range(200):  # paced as a lockstep loop is: each read before the next
            pair.pub.publish(_bytes(f'm{k}'))
            assert _spin_until(exes, lambda: f'm{k}' in seen[-3:] and len(pair.got) > warm + k)
        for _ in range(50):  # the local reader's DDS echoes: all in by now, all dropped
            for exe in exes:
                exe.spin_once(timeout_sec=0.01)
        expected = [f'm{k}' for k in range(200)]
        assert [m for m in seen if m != 'warm-up'] == expected
        assert pair.got == ['warm-up'] * warm + expected  # in-process: none lost
        assert (route.local, route.dds) == (warm + 200, warm + 200)
    finally:
        out_exe.shutdown()
        outside.destroy_node()
        pair.close()


def test_a_message_published_outside_reaches_the_local_reader(contexts):
    pair = Pair(contexts[0])
    outside = Node('outside', context=contexts[1])
    ext = outside.create_publisher(String, 'loop', 10)
    out_exe = LeanExecutor(outside)
    try:
        exes = [pair.exe, out_exe]
        assert _spin_until(exes, lambda: ext.get_subscription_count() == 1)
        pair.pub.publish(_bytes('inside'))
        sent = []
        end = time.monotonic() + HANG
        while 'outside' not in pair.got:  # resent until the reader matched the writer too
            assert time.monotonic() < end, 'the outside message never came'
            ext.publish(String(data='outside'))
            sent.append('outside')
            assert _spin_until(exes, lambda: False, timeout=0.1) is False
        for _ in range(20):
            for exe in exes:
                exe.spin_once(timeout_sec=0.01)
        # each writer's messages in order, the two streams in any (as DDS does)
        assert pair.got.count('inside') == 1
        assert 1 <= pair.got.count('outside') <= len(sent) == len(pair.got) - 1 + (
            len(sent) - pair.got.count('outside'))
    finally:
        out_exe.shutdown()
        outside.destroy_node()
        pair.close()


def test_a_loop_that_never_leaves_the_process_still_lets_timers_fire(contexts):
    """Two nodes answering each other forever in-process: the executor still waits on DDS
    (LOCAL_POLL_S), so a wall timer and a shutdown get through."""
    ctx = contexts[0]
    a, b = Node('a', context=ctx), Node('b', context=ctx)
    pub_a = a.create_publisher(String, 'ping', 10)
    pub_b = b.create_publisher(String, 'pong', 10)
    count = [0]

    def pong(data):
        count[0] += 1
        pub_b.publish(data)
    b.create_subscription(String, 'ping', pong, 10, raw=True)
    a.create_subscription(String, 'pong', lambda d: pub_a.publish(d), 10, raw=True)
    ticks = []
    create_wall_timer(a, 0.01, lambda: ticks.append(count[0]))
    exe = LeanExecutor(context=ctx)
    try:
        for n in (a, b):
            exe.add_node(n)
        link = IntraProcess.link(exe, [a, b])
        assert len(link.routes) == 2
        assert _spin_until([exe], lambda: pub_a.get_subscription_count() == 1)
        pub_a.publish(_bytes('ball'))
        assert _spin_until([exe], lambda: count[0] > 0)
        before = len(ticks)
        assert _spin_until([exe], lambda: len(ticks) >= before + 3)
        assert ticks[-1] > ticks[before] > 0  # the ball kept flying between the ticks
    finally:
        exe.shutdown()
        a.destroy_node()
        b.destroy_node()


def test_a_topic_with_a_reader_that_is_not_raw_goes_over_dds_as_before(contexts):
    ctx = contexts[0]
    writer, reader = Node('writer', context=ctx), Node('reader', context=ctx)
    pub = writer.create_publisher(String, 'plain', 10)
    got = []
    reader.create_subscription(String, 'plain', lambda m: got.append(m.data), 10)
    exe = LeanExecutor(context=ctx)
    try:
        for n in (writer, reader):
            exe.add_node(n)
        assert IntraProcess.link(exe, [writer, reader]).routes == []
        assert _spin_until([exe], lambda: pub.get_subscription_count() == 1)
        pub.publish(String(data='over dds'))
        assert _spin_until([exe], lambda: got == ['over dds'])
    finally:
        exe.shutdown()
        writer.destroy_node()
        reader.destroy_node()
