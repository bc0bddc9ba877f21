"""composed: plant, trajectory, controller and observer in one process, one executor.

The same node classes as the four executables, served by one lean executor, so the loop's
messages never leave the process and the 2-core scheduler has one process to run instead of
four: a publish hands its bytes to the process's own subscriptions directly and goes over DDS
only while readers outside the process are matched (nodes/intra_process.py).  Parameters work as for the separate
nodes (each node reads its own block of the same parameter file).  ``backhoe-dob run
--composed`` uses it; ``bench/bench_graph.py`` compares it with the four processes.
"""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException

from ..core.errors import BackhoeError
from .controller_node import ControllerNode
from .intra_process import IntraProcess
from .observer_node import ObserverNode
from .params import check_params_files
from .plant_node import PlantNode
from .ros_util import prepare_process
from .realtime import RealtimeSettings, apply_node_realtime
from .lean_executor import LeanExecutor
from .trajectory_node import TrajectoryNode

NODE_CLASSES = (TrajectoryNode, ControllerNode, ObserverNode, PlantNode)


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    signals = prepare_process('composed')  # one clean stop; ends with backhoe-dob run
    rclpy.init(args=args)
    nodes = []
    error = None
    executor = None
    try:
        try:
            for cls in NODE_CLASSES:
                nodes.append(cls())
        except BackhoeError as exc:
            error = '\n'.join(f'{cls.__name__}: configuration error: {line}'
                              for line in exc.lines())
        else:
            # one process: the strongest scheduling any of its nodes asks for
            apply_node_realtime(nodes[-1], RealtimeSettings.strongest(
                RealtimeSettings.of_node(n) for n in nodes))
            executor = LeanExecutor()
            for node in nodes:
                executor.add_node(node)
            IntraProcess.link(executor, nodes)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if not nodes or nodes[0].context.ok():
            raise
        # a callback that ran as a signal shut the context down (a publish refused): the
        # shutdown, not an error
    finally:
        if executor is not None:
            executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
        signals.done()
    if error:
        print(error, file=sys.stderr, flush=True)
        raise SystemExit(2)


if __name__ == '__main__':
    main()
