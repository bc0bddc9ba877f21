"""controller_node: computed-torque control (core ComputedTorqueController) + compensation.

Inputs ``joint_states``, ``disturbance_estimate``, ``reference_trajectory``; output
``effort_command`` (JointState effort, stamp = the state it answers).

With ``command_interface: forward_command`` it drives a ros2_control robot instead:
``joint_states`` as ``joint_state_broadcaster`` publishes it (every joint of the robot; the
others are ignored) and the command as ``std_msgs/Float64MultiArray`` on
``<command_controller>/commands`` in ``command_joints`` order, what an effort
``forward_command_controller`` takes (docs/ros2.md).  With ``command_interface:
topic_based`` it commands a robot (a simulator) as ``topic_based_ros2_control`` does:
``sensor_msgs/JointState`` on ``joint_commands_topic``, every joint named, efforts only,
QoS depth 1; its ``joint_states`` read best effort, as that plugin reads its robot's.

``reference_trajectory`` (and ``~/joint_trajectory``, volatile, where one sends a
``joint_trajectory_controller`` its trajectories) is taken from anyone as that controller takes a
trajectory (core :mod:`~backhoe_dob.core.control.joint_trajectory`: start, replacement,
interpolation, refusals); "now" is the stamp of the latest ``joint_states``, so one that
arrives before any state waits for the first.

Lockstep: the command for the state at t_k waits for the estimate stamped t_k (unless
``use_dob`` is false), exactly as the offline simulator orders them.  Realtime: each state
is answered at once with the latest estimate, whose weight fades to zero over
``estimate_fade_time`` once it is older than ``estimate_timeout`` (and back when estimates
return).  Without a reference or with a stale state nothing is commanded.  Every input is
checked; a command is published only if finite, and it is saturated to the limits.

With ``actuation: hydraulic`` the controller also runs the inner force loop (core
ForceLoop, docs/hydraulics.md "Control"): the computed torque τ_d of a state and the
pressures read with it (``chamber_pressures``, same stamp; the state waits for them as it
waits for its estimate) give the spool commands, published on ``valve_command``
(JointState ``position`` per joint, −1..1, stamped as the state) just before τ_d on
``effort_command``, which the plant then no longer reads (the logs and the analysis do).
With ``command_interface: forward_command`` the spool commands go to the forward command
controller instead (a valve driver's ``Float64MultiArray``).  Here rather than in a node of
its own: it needs the state, the pressures, τ_d and the reference, which are all here at
that moment, and a fifth node would add a hop each way to every cycle.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from ..core.errors import BackhoeError, InputError
from ..core.build import make_controller, make_force_loop, make_nominal_model
from ..core.control.joint_trajectory import JointTrajectoryTracker, TrajectoryInput
from ..core.control.supervision import (HOLD_FRAME, CompensationFader, PlanClock, StampGate,
                                        Watchdog, implausible_state)
from .conversions import (JointStateWire, accept_raw_joint_state, decode_pressures,
                          msg_to_input)
from .diagnostics import OK, WARN, Diagnostics
from .lifecycle import LoopNode
from .params import NodeParameters, check_params_files
from ..topics import (FORWARD_COMMANDS, JTC_TRAJECTORY, TOPIC_BASED_COMMANDS,
                      TOPIC_BASED_STATES_READ, chamber_names)
from .ros_util import ThrottledLogger, run_node, topic_qos
from .runtime import create_wall_timer


MAX_STAMP_JUMP_NS = 1_000_000_000
BACK_AFTER_NS = 500_000_000  # fresh estimates for this long before the log says 'back'


class StreamNews:
    """When to say that an input stream stopped or is back.

    "stopped" as soon as it is stale; "back" once it has been fresh for `back_after_ns`,
    so a stream that flickers around its timeout on a loaded machine is announced once,
    not at every flicker.
    """

    def __init__(self, back_after_ns: int = BACK_AFTER_NS) -> None:
        self.back_after_ns = back_after_ns
        self.said: str | None = None  # None: nothing yet; 'stopped' or 'back'
        self.fresh_since: int | None = None

    def update(self, fresh: bool, now_ns: int) -> str | None:
        """'stopped', 'back' or None (nothing new to say)."""
        if not fresh:
            self.fresh_since = None
            if self.said != 'stopped':
                self.said = 'stopped'
                return 'stopped'
            return None
        if self.fresh_since is None:
            self.fresh_since = now_ns
        if self.said == 'stopped' and now_ns - self.fresh_since >= self.back_after_ns:
            self.said = 'back'
            return 'back'
        return None


class ControllerNode(LoopNode):
    """Publishes effort_command while active (a lifecycle node: `LoopNode`)."""

    def __init__(self) -> None:
        super().__init__('controller_node')
        self.params = NodeParameters(self, 'controller_node',
                                     on_change=self.when_configured(self.reconfigure))
        self.start()

    def configure(self) -> None:
        """The lifecycle's configure: the model, its kernels, the topics."""
        cfg = self.cfg = self.params.config
        self.names = list(cfg.joint_names)
        self.model = make_nominal_model(cfg)
        self.controller = make_controller(cfg, self.model)
        self.lockstep = cfg.mode == 'lockstep'
        self.log = ThrottledLogger(self.get_logger())
        self.diag = Diagnostics(self)
        self.forward = cfg.values['command_interface'] == 'forward_command'
        self.topic_based = cfg.values['command_interface'] == 'topic_based'
        # actuation: hydraulic: the inner force loop turns each torque into spool commands
        self.inner = make_force_loop(cfg, self.model) if cfg.actuation == 'hydraulic' else None
        self.valve_pub = None
        if self.forward:
            # ros2_control: an effort forward_command_controller's topic, in its joint order
            order = list(cfg.values['command_joints']) or self.names
            self.command_order = np.array([self.names.index(n) for n in order])
            self.command_topic = f'{cfg.values["command_controller"]}/commands'
            self._cmd = Float64MultiArray()
            self.pub = self.create_publisher(Float64MultiArray, self.command_topic, topic_qos(
                FORWARD_COMMANDS.name, writer=True, mode=cfg.mode))
        elif self.topic_based:
            # topic_based_ros2_control's robot side: JointState efforts on its
            # joint_commands_topic, every joint named, position and velocity empty
            order = list(cfg.values['command_joints']) or self.names
            self.command_order = np.array([self.names.index(n) for n in order])
            self.command_topic = cfg.values['joint_commands_topic']
            self.wire_commands = JointStateWire(order, ('effort',))
            self.pub = self.create_publisher(JointState, self.command_topic, topic_qos(
                TOPIC_BASED_COMMANDS.name, writer=True, mode=cfg.mode))
        else:
            self.command_topic = 'effort_command'
            self.pub = self.create_publisher(JointState, 'effort_command', topic_qos(
                'effort_command', writer=True, mode=cfg.mode))
            if self.inner is not None:
                self.valve_pub = self.create_publisher(JointState, 'valve_command', topic_qos(
                    'valve_command', writer=True, mode=cfg.mode))
                self.wire_valve = JointStateWire(self.names, ('position',))
        # realtime answers the newest state only: after a stall, a backlog of old states
        # would be answered one by one, each command already stale when it is sent
        me = dict(node='controller_node', mode=cfg.mode)
        # topic_based: read as topic_based_ros2_control reads its robot (best effort)
        self.create_subscription(JointState, 'joint_states', self.on_state, topic_qos(
            'joint_states', **me, read_as=TOPIC_BASED_STATES_READ if self.topic_based
            else None), raw=True)
        self.create_subscription(JointState, 'disturbance_estimate', self.on_estimate,
                                 topic_qos('disturbance_estimate', **me), raw=True)
        # raw CDR both ways on the 1 kHz topics (JointStateWire: ~50 us a message less)
        self.wire_state = JointStateWire(self.names, ('position', 'velocity'),
                                         layout=('position', 'velocity', 'effort'),
                                         frame_ids=('', HOLD_FRAME),
                                         allow_extra=self.forward or self.topic_based)
        self.wire_effort = JointStateWire(self.names, ('effort',))
        self.create_subscription(JointTrajectory, 'reference_trajectory', self.on_reference,
                                 topic_qos('reference_trajectory', **me))
        # and where one sends a joint_trajectory_controller a trajectory (volatile)
        self.create_subscription(JointTrajectory, JTC_TRAJECTORY.name, self.on_reference,
                                 topic_qos(JTC_TRAJECTORY.name, **me))
        self.press_stamp: int | None = None
        self.press = None
        if self.inner is not None:
            self.wire_pressures = JointStateWire(chamber_names(self.names), ('effort',))
            self.create_subscription(JointState, 'chamber_pressures', self.on_pressures,
                                     topic_qos('chamber_pressures', **me), raw=True)
        # reference_trajectory from anyone, as joint_trajectory_controller takes it
        m = self.model
        self.tracker = JointTrajectoryTracker(self.names, m.lower, m.upper,
                                              self.reference_velocity_limit(cfg),
                                              cfg.values['start_tolerance'],
                                              kernels=cfg.kernels)
        self.queued: list[TrajectoryInput] = []  # arrived before any state: "now" unknown
        self.state_stamp: int | None = None
        self.state_q: np.ndarray | None = None
        # the state to answer: (stamp, q, v, its reference sample or None until sampled)
        self.pending: tuple[int, np.ndarray, np.ndarray, tuple | None] | None = None
        # the pending state's time in the plan: its stamp less the plant's holds so far
        self.plan_clock = PlanClock(self.pauses_plan(cfg),
                                    hold_delay_ns=int(cfg.command_timeout * 1e9))
        self.plan_ns = 0
        self.est_stamp: int | None = None
        self.est = np.zeros(len(self.names))
        self.est_arrival_ns: int | None = None
        self.fader = CompensationFader(int(cfg.estimate_timeout * 1e9),
                                       int(cfg.estimate_fade_time * 1e9))
        self.state_watch = Watchdog(int(cfg.state_timeout * 1e9))
        # stamps move forward by at most a second; a stale stream may restart anywhere
        self.state_gate = StampGate(MAX_STAMP_JUMP_NS, int(cfg.state_timeout * 1e9))
        self.est_gate = StampGate(MAX_STAMP_JUMP_NS, int(cfg.estimate_timeout * 1e9))
        self.health = create_wall_timer(self, 0.1, self.check_health)
        self.states_news = StreamNews()     # what log_streams says about the inputs
        self.estimates_news = StreamNews()
        self.get_logger().info(
            f'controller ready: {cfg.mode}, kp {cfg.kp.tolist()}, kd {cfg.kd.tolist()}, '
            f'use_dob {cfg.use_dob}, {cfg.actuation} actuation, commands on '
            f'{self.resolve_topic_name(self.command_topic)}'
            + (' (spools, valve_command)' if self.valve_pub is not None else ''))

    def pauses_plan(self, cfg) -> bool:
        """hold_pauses_plan acts on the suite's own plant in realtime (its states say when it
        held); a ros2_control robot's holds and joint_states rate are its own."""
        return cfg.hold_pauses_plan and not self.lockstep and not (self.forward
                                                                   or self.topic_based)

    def reconfigure(self, cfg) -> None:
        """New gains, limits or use_dob take effect from the next command."""
        self.cfg = cfg
        self.controller = make_controller(cfg, self.model)
        self.tracker.start_tolerance = float(cfg.values['start_tolerance'])
        self.tracker.velocity_limit = self.reference_velocity_limit(cfg)
        self.fader.timeout_ns = int(cfg.estimate_timeout * 1e9)
        self.fader.fade_ns = int(cfg.estimate_fade_time * 1e9)
        self.state_watch.timeout_ns = int(cfg.state_timeout * 1e9)
        self.state_gate.stale_ns = int(cfg.state_timeout * 1e9)
        self.plan_clock.enabled = self.pauses_plan(cfg)
        self.plan_clock.hold_delay_ns = int(cfg.command_timeout * 1e9)
        self.est_gate.stale_ns = int(cfg.estimate_timeout * 1e9)
        self.get_logger().info(f'gains now kp {cfg.kp.tolist()} kd {cfg.kd.tolist()} '
                               f'use_dob {cfg.use_dob}')

    def reference_velocity_limit(self, cfg) -> np.ndarray:
        """What a reference_trajectory's rates are checked against."""
        lim = self.model.velocity_limit
        return lim if cfg.values['check_velocity_limits'] else np.full_like(lim, np.inf)

    # -- inputs --------------------------------------------------------------------------
    def implausible(self, arrays) -> str | None:
        m = self.model
        return implausible_state(arrays[0], arrays[1], lower=m.lower, upper=m.upper,
                                 velocity_limit=m.velocity_limit, effort_limit=m.effort_limit)

    def beyond_limits(self, arrays) -> str | None:
        """An estimate the actuators could not even cancel is not a plausible one."""
        # on float lists: numpy's abs, compare and any cost ~10 us for 3 joints, this ~1 us
        if any(map(float.__lt__, self.controller.torque_limit.tolist(),
                   map(abs, arrays[0].tolist()))):
            return 'estimate beyond the actuator limits'
        return None

    def on_reference(self, msg: JointTrajectory) -> None:
        traj = msg_to_input(msg)
        if self.state_stamp is None:  # its start ("now" for a zero stamp) needs a state
            if not self.queued:
                self.get_logger().info('reference received before any joint_states: taken '
                                       'with the first')
            self.queued.append(traj)
            return
        self.take_reference(traj)

    def take_reference(self, traj: TrajectoryInput) -> None:
        """The trajectory as the reference from its start, or refused with the reason."""
        check = None if self.inner is None else (  # no dead centre of a cylinder on the way
            lambda q: self.inner.hyd.check_travel(q.min(axis=0), q.max(axis=0)))
        # the tracker keeps the plan's time (the states' stamps less the holds so far,
        # hold_pauses_plan): "now" is the newest state's, a given start moves with the holds
        paused = self.plan_clock.paused_ns
        if paused and traj.stamp_ns != 0:
            traj = dataclasses.replace(traj, stamp_ns=traj.stamp_ns - paused)
        try:
            got = self.tracker.receive(traj, self.plan_ns, self.state_q, check=check)
        except BackhoeError as exc:
            self.diag.count('references_rejected')
            self.get_logger().error(f'rejected reference_trajectory: {exc}')
            return
        first = self.diag.counts.get('references_accepted', 0) == 0
        self.diag.count('references_accepted')
        # when the running trajectory took over (its start, in the states' clock)
        self.diag.values['reference_start'] = f'{(got["start_ns"] + paused) * 1e-9:.9f}'
        text = (f'reference received: {got["points"]} points ({got["interpolation"]}'
                f'{", from the running reference" if got["lead_in"] else ""}), '
                f'{got["duration"]:.2f} s from {got["start_ns"] * 1e-9:.3f} s')
        # the first at INFO, and one sent to start now (someone else's: the trajectory node
        # stamps its plans); then DEBUG: in teleop a segment arrives every 20 ms (wall), and
        # the trajectory node says at INFO what it publishes and when its mode changes
        if first or traj.stamp_ns == 0:
            self.get_logger().info(text)
        else:
            self.get_logger().debug(text)
        if self.pending is not None:
            self.pending = (*self.pending[:3], None)  # sampled from the new plan
            self.try_command()

    def on_estimate(self, data: bytes) -> None:
        now = time.monotonic_ns()
        got = accept_raw_joint_state(data, self.wire_effort, self.est_gate, now, self.diag,
                                     self.log, 'estimates', check=self.beyond_limits)
        if got is None:
            return
        (est,), stamp, _ = got
        self.est, self.est_stamp = est, stamp
        self.est_arrival_ns = now
        self.diag.count('estimates_accepted')
        if self.lockstep and self.pending is not None and self.pending[0] == self.est_stamp:
            self.try_command()

    def on_pressures(self, data: bytes) -> None:
        """The transducers' reading of a state (the force loop's feedback)."""
        got = decode_pressures(data, self.wire_pressures, self.diag, self.log)
        if got is None:
            return
        stamp, p = got
        self.press, self.press_stamp = p, stamp
        if self.pending is not None and self.pending[0] == stamp:
            self.try_command()

    def on_state(self, data: bytes) -> None:
        now = time.monotonic_ns()
        got = accept_raw_joint_state(data, self.wire_state, self.state_gate, now, self.diag,
                                     self.log, 'states', check=self.implausible)
        if got is None:
            return
        (q, v), stamp, frame_id = got
        self.state_stamp, self.state_q = stamp, q
        self.plan_ns = self.plan_clock.update(stamp, frame_id == HOLD_FRAME)
        self.state_watch.feed(now)
        self.diag.count('states_accepted')
        while self.queued:  # only before the first state: nothing pending yet
            self.take_reference(self.queued.pop(0))
        self.pending = (stamp, q, v, None)
        self.try_command()

    # -- output --------------------------------------------------------------------------
    def try_command(self) -> None:
        if not self.active:  # unconfigured or inactive: never a command
            self.diag.count('states_unanswered_inactive')
            return
        stamp, q, v, ref = self.pending
        if self.tracker.plan is None:
            self.log.warning('noref', 'no reference_trajectory yet: not commanding')
            return
        use_dob = self.cfg.use_dob
        if self.inner is not None and self.press_stamp != stamp:
            return  # its pressures are on their way (published with it)
        if self.lockstep:
            if use_dob and self.est_stamp != stamp:
                return  # the estimate for this state is on its way
            hat = self.est if use_dob else None
        else:
            weight = self.fader.update(time.monotonic_ns(), self.est_arrival_ns)
            hat = self.est * weight if (use_dob and weight > 0.0) else None
        if ref is None:
            ref = self.tracker.sample(self.plan_ns)
        try:
            tau = self.controller.update(q, v, ref[0], ref[1], ref[2], hat)
            u = None if self.inner is None else self.inner.update(q, v, self.press, tau,
                                                                  ref[1], ref[2])
        except InputError as exc:
            self.diag.count('commands_withheld')
            self.log.error('nan', 'no command: %s', exc)
            return
        self.pending = None
        if True in self.controller.saturated.tolist():  # (numpy's any(): ~3 us)
            self.diag.count('commands_saturated')
        if u is not None and True in self.inner.saturated.tolist():
            self.diag.count('valves_saturated')
        if self.forward:
            self._cmd.data = (tau if u is None else u)[self.command_order].tolist()
            self.pub.publish(self._cmd)
        elif self.topic_based:
            self.pub.publish(self.wire_commands.encode(stamp, tau[self.command_order]))
        else:
            if u is not None:  # the spools first: the plant waits for them
                self.valve_pub.publish(self.wire_valve.encode(stamp, u))
            self.pub.publish(self.wire_effort.encode(stamp, tau))
        self.diag.stamp_ns = stamp
        self.diag.count('commands_published')
        self.plan_clock.commanded(stamp)

    def log_streams(self, now: int) -> None:
        """Say once when joint_states or disturbance_estimate stops, and once when it
        returns (diagnostics says it continuously)."""
        states = self.state_stamp is None or self.lockstep or self.state_watch.fresh(now)
        change = self.states_news.update(states, now)
        if change == 'stopped':
            self.get_logger().warning('joint_states stopped: not commanding')
        elif change == 'back':
            self.get_logger().info('joint_states back: commanding again')
        if not self.cfg.use_dob or self.est_arrival_ns is None or not states:
            return
        age = now - self.est_arrival_ns
        if self.lockstep:  # a state waits for its estimate; stopped = waiting for over 1 s
            fresh = self.pending is None or age <= 1_000_000_000
        else:
            fresh = age <= self.fader.timeout_ns
        change = self.estimates_news.update(fresh, now)
        if change == 'stopped':
            what = ('not commanding: lockstep waits for the estimate of each state'
                    if self.lockstep else
                    f'fading the compensation out over {self.cfg.estimate_fade_time:g} s')
            self.get_logger().warning(f'disturbance_estimate stopped {age * 1e-9:.2f} s ago: '
                                      f'{what}')
        elif change == 'back':
            self.get_logger().info('disturbance_estimate back: compensating again')

    def check_health(self) -> None:
        if not self.active:
            self.diag.set(OK, 'inactive: not commanding')
            return
        now = time.monotonic_ns()
        self.log_streams(now)
        if self.lockstep:
            return
        if self.state_stamp is not None and not self.state_watch.fresh(now):
            self.diag.set(WARN, 'joint_states stale: not commanding')
        elif self.cfg.use_dob and self.fader.weight < 1.0:
            self.diag.set(WARN, f'disturbance_estimate stale: compensation at '
                                f'{self.fader.weight:.0%}')
        else:
            self.diag.set(OK, 'ok')
        if self.cfg.use_dob and self.est_arrival_ns is not None:
            self.fader.update(now, self.est_arrival_ns)


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(ControllerNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
