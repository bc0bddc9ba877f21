"""trajectory_node: publishes the planned dig cycle on ``reference_trajectory``.

The cycle is sampled every ``sample_period`` into a JointTrajectory with positions,
velocities and accelerations, published once with transient-local durability so a
controller that starts later still receives it, and again after a run-time change of the
cycle parameters.
"""
from __future__ import annotations

from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory

from ..core.errors import BackhoeError
from ..core.simulator import make_nominal_model, make_reference
from .conversions import reference_to_msg
from .diagnostics import Diagnostics
from .params import NodeParameters, check_params_files
from .ros_util import TRAJECTORY_QOS, run_node


class TrajectoryNode(Node):
    """Publishes reference_trajectory."""

    def __init__(self) -> None:
        super().__init__('trajectory_node')
        self.params = NodeParameters(self, 'trajectory_node', on_change=self.publish_cycle,
                                     check=self.check_cycle)
        self.model = make_nominal_model(self.params.config)
        self.diag = Diagnostics(self)
        self.pub = self.create_publisher(JointTrajectory, 'reference_trajectory',
                                         TRAJECTORY_QOS)
        self.publish_cycle(self.params.config)

    def check_cycle(self, cfg) -> None:
        """Reject a cycle the arm cannot follow (out of reach or outside joint limits)."""
        make_reference(cfg)

    def publish_cycle(self, cfg) -> None:
        try:
            table = make_reference(cfg, self.model)
        except BackhoeError as exc:  # a run-time change that IK cannot follow
            self.get_logger().error(f'dig cycle not published: {exc}')
            self.diag.count('cycles_rejected')
            return
        self.pub.publish(reference_to_msg(table))
        self.diag.count('cycles_published')
        self.diag.values['duration_s'] = f'{table.duration:.3f}'
        self.get_logger().info(f'dig cycle published: {len(table.t_ns)} samples, '
                               f'{table.duration:.2f} s')


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(TrajectoryNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
