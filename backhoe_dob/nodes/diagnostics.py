"""Health of a node on ``diagnostics``: counters and states, published once a second."""
from __future__ import annotations

from collections import Counter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from .ros_util import (ns_to_stamp, topic_qos)

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


class Diagnostics:
    """Counters and a level/message that a node updates; :meth:`publish` sends them.

    Parameters
    ----------
    node : rclpy.node.Node
    period : float
        Publishing period on the steady clock [s].
    """

    def __init__(self, node: Node, period: float = 1.0) -> None:
        from .runtime import create_wall_timer
        self.node = node
        self.name = f'backhoe_dob/{node.get_name()}'
        self.counts: Counter[str] = Counter()
        self.values: dict[str, str] = {}
        self.level = OK
        self.message = 'ok'
        self.pub = node.create_publisher(DiagnosticArray, 'diagnostics',
                                         topic_qos('diagnostics', writer=True))
        self.timer = create_wall_timer(node, period, self.publish)
        self.stamp_ns = 0

    def count(self, key: str, n: int = 1) -> None:
        self.counts[key] += n

    def set(self, level: int, message: str) -> None:
        self.level, self.message = level, message

    def publish(self) -> None:
        msg = DiagnosticArray()
        ns_to_stamp(self.stamp_ns, msg.header.stamp)
        st = DiagnosticStatus(level=self.level, name=self.name, message=self.message,
                              hardware_id='backhoe_dob')
        st.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counts.items())]
        st.values += [KeyValue(key=k, value=v) for k, v in sorted(self.values.items())]
        msg.status = [st]
        self.pub.publish(msg)
