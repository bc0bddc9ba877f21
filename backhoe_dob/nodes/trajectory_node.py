"""trajectory_node: publishes the reference on ``reference_trajectory``: the dig cycle, or
short segments integrated from teleop commands.

``trajectory_mode: cycle`` (default): the cycle is sampled every ``sample_period`` into a
JointTrajectory with positions, velocities and accelerations, published once with
transient-local durability so a controller that starts later still receives it, and again
after a run-time change of the cycle parameters.

``trajectory_mode: teleop`` (settable at run time, e.g. ``ros2 param set /trajectory_node
trajectory_mode teleop``): ``teleop/bucket_twist`` (TwistStamped: linear.x, linear.z = tip
velocity in the dig plane [m/s], angular.y = bucket curl rate [rad/s], angular.z = swing
rate [rad/s] on a chain with a swing joint) is integrated by
:class:`backhoe_dob.core.operator.teleop.TeleopIntegrator` into a reference that stays inside
``teleop.workspace``, ``teleop.phi_range``, the reach and the joint limits, with the speed
and acceleration limits ``teleop.*``.  Sim time comes from ``clock``.  Every
``teleop.publish_period`` of wall time the integrator advances to the latest sim time and,
when its prediction changed (a new command, the hold of the current one to be extended, the
start, the deadman), publishes it as a JointTrajectory stamped with that sim time: the next
fraction of a second assuming no further command, i.e. the current command until its
deadline and then the braking to rest.  So the controller always has a reference that ends
at rest, even if this node or the operator's link dies.  The integrator only runs with a
deadline a published segment carries (:mod:`backhoe_dob.core.operator.teleop_stream`), so
the controller's reference never parts from it.  Teleop starts from the current
reference (or the cycle's start pose, where the plant starts, held by a segment at rest
until ``clock`` arrives).

The deadman runs on the wall clock (a safety function must not slow down with the
simulation): ``teleop.deadman_timeout`` of wall time after the last accepted twist the
command is dropped and a braking segment published at the next tick, however fast or slow
sim time runs.  A command's deadline in sim time is the wall time left, times the sim/wall
pace measured over the last half second, so the prediction holds it for the same wall time
too.  Twists in a frame other than ``base_link`` (or none) are refused and counted
(``twists_rejected``): no transform is known.

When a workspace bound or a joint's margin holds the command back, ``diagnostics`` say so at
once (WARN "teleop held at stick upper", value ``limits``; counted as ``limit_holds``), and
again when the command is free; the gateway shows it on the page.

``cycle_start: on_request`` publishes nothing at the start: ``~/start_cycle`` plans a
transit from the measured state to the cycle's start and the cycle, timed from the request in
the clock of ``joint_states`` (a machine's wall clock too), ``~/stop`` brings it to rest, and
``cycle_status`` says what runs (:mod:`.cycle_requests`).

Switching back to ``cycle`` publishes a rest-to-rest move from the current teleop pose to
the cycle's first waypoint followed by the cycle, stamped with the current sim time (with
``cycle_start: on_request``: nothing; the teleop reference ends at rest and a start plans
from there).
"""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from ..core.errors import BackhoeError, InputError
from ..core.build import cycle_start_pose, make_nominal_model, make_reference
from ..core.operator.teleop import (TeleopConfig, TeleopIntegrator, swing_state_of,
                                    task_state_of)
from ..core.operator.commands import check_twist_frame, clamp_twist
from ..core.operator.teleop_stream import PaceMeter, SegmentStream
from ..core.control.trajectory import DigCycle, ReferenceTable, joined, with_rest_to_rest
from .conversions import reference_to_msg
from .cycle_requests import CycleRequests
from .diagnostics import OK, WARN, Diagnostics
from .params import NodeParameters, check_params_files
from .ros_util import (ThrottledLogger, run_node, stamp_to_ns, topic_qos)
from .runtime import create_wall_timer

CYCLE_PARAMS = ('cycle_times', 'cycle_waypoints', 'sample_period')

class TrajectoryNode(Node):
    """Publishes reference_trajectory."""

    def __init__(self) -> None:
        super().__init__('trajectory_node')
        self.params = NodeParameters(self, 'trajectory_node', on_change=self.reconfigure,
                                     check=self.check_config)
        cfg = self.cfg = self.params.config
        self.model = make_nominal_model(cfg)
        self.names = list(cfg.joint_names)
        self.diag = Diagnostics(self)
        self.log = ThrottledLogger(self.get_logger())
        self.pub = self.create_publisher(JointTrajectory, 'reference_trajectory',
                                         topic_qos('reference_trajectory', writer=True))
        self.create_subscription(TwistStamped, 'teleop/bucket_twist', self.on_twist,
                                 topic_qos('teleop/bucket_twist', node='trajectory_node'))
        self.mode = cfg.values['trajectory_mode']
        self.teleop_cfg = TeleopConfig.from_values(cfg.values)
        self.integrator = TeleopIntegrator(self.model, self.teleop_cfg)
        self.teleop_ready = False
        self.sim_ns: int | None = None
        self.clock_sub = None
        self.teleop_timer = None
        self.table: ReferenceTable | None = None  # last published reference ...
        self.table_start_ns = 0                  # ... and its header.stamp
        self.sampler = None
        self.stream = SegmentStream(self.integrator)  # when a segment goes out
        self.twist_wall_ns: int | None = None    # wall time of the last accepted twist
        self.limits_shown: tuple[str, ...] = ()  # limits last said on diagnostics
        self.pace = PaceMeter()                  # sim/wall pace at the ticks
        self.diag.values['trajectory_mode'] = self.mode
        self.requests = (CycleRequests(self, cfg, self.model, self._publish)
                         if cfg.values['cycle_start'] == 'on_request' else None)
        # Outside teleop the diagnostics carry the plant's sim time from the plant's own
        # diagnostics (about 1 Hz), not from clock: clock comes with every lockstep step and
        # reading it cost this node 2 -> 107 us of CPU a step (bench/bench_lockstep.py)
        self.create_subscription(DiagnosticArray, 'diagnostics', self.on_plant_diagnostics,
                                 topic_qos('diagnostics', node='trajectory_node'))
        if self.mode == 'cycle':
            if self.requests is None:
                self.publish_cycle(cfg)
        else:
            self.enter_teleop()

    # -- parameters ----------------------------------------------------------------------
    def check_config(self, cfg) -> None:
        """Reject a cycle the arm cannot follow, or invalid teleop limits."""
        make_reference(cfg)
        TeleopConfig.from_values(cfg.values)

    def reconfigure(self, cfg) -> None:
        old, self.cfg = self.cfg, cfg
        self.teleop_cfg = TeleopConfig.from_values(cfg.values)
        self.integrator.configure(self.teleop_cfg)
        mode = cfg.values['trajectory_mode']
        cycle_changed = any(old.values[k] != cfg.values[k] for k in CYCLE_PARAMS)
        if mode != self.mode:
            self.get_logger().info(f'trajectory_mode: {self.mode} -> {mode}')
            self.mode = mode
            self.diag.values['trajectory_mode'] = mode
            if mode == 'teleop':
                self.enter_teleop()
            else:
                self.leave_teleop()
        elif mode == 'cycle' and cycle_changed and self.requests is None:
            self.publish_cycle(cfg)
        if self.requests is not None:
            self.requests.configure(cfg)  # the next start plans the new cycle
        if mode == 'teleop' and self.teleop_timer is not None and \
                abs(self.teleop_timer.timer_period_ns - self.teleop_cfg.publish_period * 1e9) > 1:
            self.teleop_timer.cancel()
            self.destroy_timer(self.teleop_timer)
            self.teleop_timer = create_wall_timer(self, self.teleop_cfg.publish_period,
                                                  self.teleop_tick)

    # -- cycle ---------------------------------------------------------------------------
    def publish_cycle(self, cfg, start_ns: int = 0, lead_in: ReferenceTable | None = None
                      ) -> bool:
        try:
            table = make_reference(cfg, self.model)
        except BackhoeError as exc:  # a run-time change that IK cannot follow
            self.get_logger().error(f'dig cycle not published: {exc}')
            self.diag.count('cycles_rejected')
            return False
        if lead_in is not None:
            table = joined(lead_in, table)
        self._publish(table, start_ns)
        self.diag.count('cycles_published')
        self.diag.values['duration_s'] = f'{table.duration:.3f}'
        self.get_logger().info(f'dig cycle published: {len(table.t_ns)} samples, '
                               f'{table.duration:.2f} s')
        return True

    def _publish(self, table: ReferenceTable, start_ns: int) -> None:
        self.pub.publish(reference_to_msg(table, start_ns))
        self.table, self.table_start_ns, self.sampler = table, int(start_ns), None

    def reference_pose(self, t_ns: int
                       ) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
        """Task pose and rate, and the swing's angle and rate, of the last published
        reference at sim time ``t_ns`` (the cycle's first waypoint before any)."""
        if self.table is None:
            return np.array(cycle_start_pose(self.cfg)), np.zeros(3), (0.0, 0.0)
        if self.sampler is None:
            self.sampler = self.table.sampler(kernels=self.cfg.kernels)
        q, v, _ = self.sampler.evaluate((t_ns - self.table_start_ns) * 1e-9)
        return (*task_state_of(self.model, q, v), swing_state_of(self.model, q, v))

    # -- teleop --------------------------------------------------------------------------
    def enter_teleop(self) -> None:
        self.teleop_ready = False
        self.stream.restart()
        if self.clock_sub is None:
            self.clock_sub = self.create_subscription(Clock, 'clock', self.on_clock,
                                                      topic_qos('clock'))
        if self.teleop_timer is None:
            self.teleop_timer = create_wall_timer(self, self.teleop_cfg.publish_period,
                                                  self.teleop_tick)
        if self.sim_ns is None and self.table is None:
            self.publish_rest(0)
        self.diag.set(OK, 'teleop: waiting for clock' if self.sim_ns is None else 'teleop')

    def publish_rest(self, start_ns: int) -> None:
        """Hold the reference pose: a two-sample segment at rest, until teleop runs (so the
        controller has a reference from the start, as in cycle mode)."""
        s, _, (psi, _) = self.reference_pose(start_ns)
        it = TeleopIntegrator(self.model, self.teleop_cfg)
        try:
            it.reset(start_ns, s, swing=(psi, 0.0))
        except BackhoeError as exc:
            self.get_logger().error(f'teleop start pose not usable: {exc}')
            return
        t_ns, q, v, a = it.segment(horizon=self.teleop_cfg.sample_period)
        self._publish(ReferenceTable(t_ns=t_ns, q=q, v=v, a=a,
                                     joint_names=self.model.joint_names), start_ns)

    def leave_teleop(self) -> None:
        self.limits_shown = ()
        self.diag.values.pop('limits', None)
        if self.teleop_timer is not None:
            self.teleop_timer.cancel()
            self.destroy_timer(self.teleop_timer)
            self.teleop_timer = None
        if self.requests is not None:
            self.requests.plan = None  # idle: the teleop reference ends at rest
            return
        if self.sim_ns is None or not self.teleop_ready:
            self.publish_cycle(self.cfg)
            return
        self.integrator.step(self.sim_ns)
        s0 = self.integrator.pose
        w0 = np.array(cycle_start_pose(self.cfg))
        tc = self.teleop_cfg
        psi0 = self.integrator.swing  # the cycle starts at swing zero
        dist = max(math.hypot(*(w0[:2] - s0[:2])) / tc.max_tip_speed,
                   abs(w0[2] - s0[2]) / tc.max_curl_rate, abs(psi0) / tc.max_swing_rate)
        duration = max(1.0, 1.875 * dist)  # peak rate of a rest-to-rest quintic: 1.875 L/T
        try:
            lead_in = DigCycle(self.model, [0.0, duration], [s0, w0]).table(
                self.cfg.sample_period)
            if self.model.swing_index is not None:
                lead_in = with_rest_to_rest(lead_in, self.model.swing_index, psi0, 0.0)
        except BackhoeError as exc:
            self.get_logger().error(f'cannot move from the teleop pose to the cycle start: '
                                    f'{exc}; holding still (teleop closer to '
                                    f'{np.round(w0[:2], 2).tolist()} m)')
            self.diag.count('cycle_lead_in_failed')
            self.diag.set(WARN, 'cycle: cannot reach its start from the teleop pose')
            self.teleop_ready = False
            return
        self.publish_cycle(self.cfg, self.sim_ns, lead_in)
        self.teleop_ready = False
        self.diag.set(OK, 'cycle')

    def on_plant_diagnostics(self, msg: DiagnosticArray) -> None:
        """Outside teleop: the plant's diagnostics stamp (its sim time) stamps ours."""
        if self.clock_sub is None and any(st.name.endswith('/plant_node')
                                          for st in msg.status):
            self.diag.stamp_ns = max(self.diag.stamp_ns, stamp_to_ns(msg.header.stamp))

    def on_clock(self, msg: Clock) -> None:
        t = stamp_to_ns(msg.clock)
        if self.sim_ns is not None and t < self.sim_ns - 1_000_000_000 and self.teleop_ready:
            self.get_logger().warning('sim time went back: restarting teleop at the reference')
            self.teleop_ready = False
        self.sim_ns = t
        self.diag.stamp_ns = t  # in teleop; outside it, on_plant_diagnostics

    def on_twist(self, msg: TwistStamped) -> None:
        tc = self.teleop_cfg
        try:
            check_twist_frame(msg.header.frame_id)
            tw = clamp_twist(msg.twist.linear.x, msg.twist.linear.z, msg.twist.angular.y,
                             msg.twist.angular.z, max_tip_speed=tc.max_tip_speed,
                             max_curl_rate=tc.max_curl_rate, max_swing_rate=tc.max_swing_rate)
        except InputError as exc:
            self.diag.count('twists_rejected')
            self.log.warning('twist', 'rejected teleop/bucket_twist: %s', exc)
            return
        if self.mode != 'teleop':
            self.diag.count('twists_ignored')
            self.log.info('cycle', 'teleop/bucket_twist ignored: trajectory_mode is %s',
                          self.mode)
            return
        self.diag.count('twists_accepted')
        self.twist_wall_ns = time.monotonic_ns()
        self.integrator.command(tw)

    def show_limits(self, limits: tuple[str, ...]) -> None:
        """Say on diagnostics, at once, which limits hold the operator's command back."""
        self.limits_shown = limits
        self.diag.values['limits'] = ', '.join(limits) if limits else 'none'
        if limits:
            self.diag.count('limit_holds')
            self.diag.set(WARN, f'teleop held at {", ".join(limits)}')
            self.log.info('limits', 'teleop held at %s', ', '.join(limits))
        else:
            self.diag.set(OK, 'teleop')
        self.diag.publish()

    def teleop_tick(self) -> None:
        if self.sim_ns is None:
            return
        now = self.sim_ns
        wall_ns = time.monotonic_ns()
        pace = self.pace.update(wall_ns, now)
        if not self.teleop_ready:
            s, sd, swing = self.reference_pose(now)
            try:
                self.integrator.reset(now, s, sd, swing)
            except BackhoeError as exc:
                self.log.error('start', 'teleop cannot start: %s', exc)
                self.diag.set(WARN, 'teleop: reference pose outside the teleop limits')
                return
            self.teleop_ready = True
            self.stream.restart()
            self.diag.set(OK, 'teleop')
            self.get_logger().info('teleop: reference starts at '
                                   f'{np.round(self.integrator.pose, 3).tolist()}')
        it = self.integrator
        # the deadman, on the wall clock
        left_ns = (-1 if self.twist_wall_ns is None else
                   int(self.teleop_cfg.deadman_timeout * 1e9) - (wall_ns - self.twist_wall_ns))
        tick = self.stream.tick(now, wall_ns, left_ns, pace)
        if tick.deadman_stop:
            self.diag.count('deadman_stops')  # a moving command lapsed: no successor came
        if it.limits != self.limits_shown:
            self.show_limits(it.limits)
        if not tick.publish:
            return
        t_ns, q, v, a = it.segment()
        self._publish(ReferenceTable(t_ns=t_ns, q=q, v=v, a=a,
                                     joint_names=self.model.joint_names), it.t_ns)
        self.stream.published(wall_ns)
        self.diag.count('segments_published')
        self.diag.values['tip'] = ', '.join(f'{x:.3f}' for x in it.pose)
        if it.arm.swing is not None:
            self.diag.values['swing'] = f'{it.swing:.3f}'
        if it.blocked:
            self.diag.values['steps_blocked'] = str(it.blocked)


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(TrajectoryNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
