"""Intra-process delivery for the composed process: a publish hands its bytes to the
subscriptions of the same process directly, and goes over DDS only for readers elsewhere.

In ``composed_node`` the loop's topics (``joint_states``, ``disturbance_estimate``,
``effort_command``, and ``chamber_pressures`` / ``valve_command`` on valves) are written and
read in the one process.  Over DDS each message costs a publish, a wake-up of the wait set, a
wait and a take per reader: most of the ~230 us of CPU a lockstep step cost there (cProfile,
docs/speed.md).  `IntraProcess.link` routes every publisher whose topic has raw (``bytes``)
subscriptions in the same executor, of a compatible QoS, to them: its ``publish`` queues the
message object for each local subscription's callback on the `LeanExecutor`
(`LeanExecutor.post`), which runs the queue in order before it waits again, as rclcpp's
intra-process communication does.

The DDS subscriptions stay (the graph, ``ros2 topic info``, the plant's
``wait_for_subscribers`` and publishers outside the process see them as before).  A message
also goes over DDS whenever the writer is matched with readers other than the process's own
(``get_subscription_count``, read at every publish: the recorder, a frontend, ``ros2 topic
echo``), so they miss nothing.  Its copies then reach the local DDS readers too: each local
subscription keeps the bytes it was handed in-process until their DDS echo arrives and drops
that echo, so every message is handled once.  A message that is not ``bytes``, or a topic
with a local reader that is not raw, two local writers or an incompatible QoS, is not routed.

rclpy has no ``ignore_local_publications`` option and its ``MessageInfo`` no publisher id:
hence matching the echo by content (a message equal to one just delivered is the same
reading either way).
"""
from __future__ import annotations

import inspect
from collections import deque
from typing import Callable

from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSCompatibility, qos_check_compatible
from rclpy.subscription import Subscription

__all__ = ['ECHO_WINDOW', 'IntraProcess', 'Route']

ECHO_WINDOW = 256
"""Bytes kept per local subscription while their DDS echo is on its way (an echo the DDS
reader's history dropped ages out after this many more)."""


class Route:
    """One local writer and the callbacks of its local readers."""

    __slots__ = ('publisher', 'callbacks', 'echoes', 'n_local', 'post', 'dds_publish',
                 'handle', 'local', 'dds')

    def __init__(self, publisher: Publisher, subs: list[Subscription],
                 echoes: list[deque], post: Callable) -> None:
        self.publisher = publisher
        self.callbacks = [s.callback for s in subs]
        self.echoes = echoes
        self.n_local = len(subs)
        self.post = post
        self.dds_publish = publisher.publish  # rclpy's, bound before it is replaced
        self.handle = publisher.handle
        self.local = 0  # messages delivered in-process
        self.dds = 0  # of which also sent over DDS (readers outside the process)

    def publish(self, msg) -> None:
        """Deliver `msg` to the local readers; over DDS too if others are matched."""
        if type(msg) is not bytes:
            self.dds_publish(msg)
            return
        # anything but exactly the local readers (more: someone outside; fewer: a local
        # reader not matched yet, so none may be missed) also goes over DDS
        if self.handle.get_subscription_count() != self.n_local:
            self.dds_publish(msg)
            for echo in self.echoes:
                echo.append(msg)
            self.dds += 1
        post = self.post
        for callback in self.callbacks:
            post(callback, msg)
        self.local += 1


def _drop_echo(callback: Callable, echo: deque) -> Callable:
    """`callback` for messages taken from DDS: the echo of one delivered in-process is
    dropped (with any older echo the reader's history lost)."""
    def from_dds(data) -> None:
        if echo:
            if data == echo[0]:
                echo.popleft()
                return
            if data in echo:
                while echo.popleft() != data:
                    pass
                return
        callback(data)
    return from_dds


class IntraProcess:
    """The routes of one executor's nodes (`link`)."""

    def __init__(self, routes: list[Route], subscriptions: list[Subscription]) -> None:
        self.routes = routes
        self.subscriptions = subscriptions  # their DDS echoes are dropped

    @classmethod
    def link(cls, executor, nodes: list[Node]) -> IntraProcess:
        """Route the publishers of `nodes` to their raw subscriptions in the process.

        Call once every node is made and before spinning; `executor` must offer ``post``
        (`LeanExecutor`).
        """
        readers: dict[str, list[Subscription]] = {}
        for node in nodes:
            for sub in node.subscriptions:
                readers.setdefault(sub.topic_name, []).append(sub)
        writers: dict[str, list[Publisher]] = {}
        for node in nodes:
            for pub in node.publishers:
                writers.setdefault(pub.topic_name, []).append(pub)
        routes, routed_subs = [], []
        for topic, pubs in writers.items():
            subs = readers.get(topic, [])
            if len(pubs) != 1 or not subs:
                continue
            pub = pubs[0]
            if not all(_routable(pub, s) for s in subs):
                continue
            echoes = [deque(maxlen=ECHO_WINDOW) for _ in subs]
            routes.append(Route(pub, subs, echoes, executor.post))
            for sub, echo in zip(subs, echoes):
                sub.callback = _drop_echo(sub.callback, echo)
                routed_subs.append(sub)
            pub.publish = routes[-1].publish
        executor.drain_subscriptions(routed_subs)
        return cls(routes, routed_subs)


def _routable(pub: Publisher, sub: Subscription) -> bool:
    # what DDS would deliver: the same type, raw bytes to a plain callback, QoS that match
    return (sub.raw and sub.msg_type is pub.msg_type
            and len(inspect.signature(sub.callback).parameters) == 1
            and qos_check_compatible(pub.qos_profile, sub.qos_profile)[0]
            != QoSCompatibility.ERROR)
