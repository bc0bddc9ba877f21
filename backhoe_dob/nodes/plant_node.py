"""plant_node: the simulated backhoe (core Plant) on joint_states / effort_command.

Lockstep: the plant publishes the state at t_k and steps once the command stamped t_k
arrives (re-publishing the state every 0.2 s until then, so a late-starting graph still
starts).  Realtime: it steps on a 1/dt wall timer with the latest command, and sim time
tracks wall time: a tick that comes late integrates every period that really elapsed in
fixed-dt steps (`WallClock`), publishes the state with its true stamp and the torque
applied on average since the state before, and counts the extra steps.  A step with no
fresh command (none for ``command_timeout``) is a hydraulic hold: the joints locked where
they are, the lock's holding torque reported as the applied effort, and the state marked
``header.frame_id = 'hydraulic_hold'`` (so an observer restarts from rest instead of
reading the lock's impact as soil); it says so on ``diagnostics``.  It never steps before
the first valid command.  In realtime it runs on after ``duration`` (a machine does not stop:
it keeps publishing, holding when nobody commands, so ``cycle_start: on_request`` can start
more cycles) unless ``exit_when_done`` ends it there, as ``backhoe-dob run`` does; lockstep
ends at ``duration``.  ``stamp_clock: wall`` stamps everything it publishes with sim time
plus the epoch's whole seconds at its start (a test robot with wall-clock stamps; commands
answer those stamps), and ``initial_pose`` starts it elsewhere than at the cycle's start.
On the dig-swing-dump cycle it also
publishes the true payload, ``payload_true`` (geometry_msgs/InertiaStamped, the soil in the
bucket), every ``payload.publish_period`` of sim time.

With ``actuation: hydraulic`` the plant is the one on valves (core HydraulicPlant): it
steps on ``valve_command`` (spool commands, JointState ``position`` per joint, −1..1) instead
of ``effort_command``, and publishes the pressure transducers' readings on
``chamber_pressures`` (JointState ``effort`` [Pa] per chamber) with each state, just before
it; the effort of ``joint_states`` is then the torque the cylinders really applied over the
step.  A valve command that is not finite or outside −1..1 is rejected and counted, as a bad
effort command is; a hold closes the valves.
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np
from geometry_msgs.msg import InertiaStamped, WrenchStamped
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ..core.errors import BackhoeError
from ..core.control.payload import payload_frame
from ..core.build import make_plant
from ..core.control.supervision import HOLD_FRAME, WallClock, Watchdog, holding_torque
from ..topics import chamber_names
from .conversions import JointStateWire, fill_payload, fill_wrench
from .diagnostics import OK, WARN, Diagnostics
from .params import NodeParameters, check_params_files
from .ros_util import (JointStateRejected, ThrottledLogger, ns_to_stamp, run_node, topic_qos)
from .runtime import create_wall_timer


LISTENERS_EVERY_NS = 250_000_000  # how often the readers of the optional topics are counted
SETTLE_S = 1.0  # lockstep start: wait this long once the gates are open (was 0.3 s)
ACK_TIMEOUT_S = 5.0  # longest wait at exit for the readers to acknowledge every state
# (a reader killed without goodbye stays matched until its lease ends and never acks)


class PlantNode(Node):
    """Publishes joint_states, disturbance_true, bucket_wrench_true, clock (and
    chamber_pressures on valves)."""

    def __init__(self) -> None:
        super().__init__('plant_node')
        self.params = NodeParameters(self, 'plant_node', on_change=self.reconfigure)
        cfg = self.cfg = self.params.config
        self.plant = make_plant(cfg)
        pose = cfg.values['initial_pose']
        if pose:
            model = self.plant.model
            q0 = np.zeros(model.nv)
            q0[list(model.planar_indices)] = model.planar_inverse(*pose)
            self.plant.reset(q0)
        #: added to every stamp published, subtracted from every command's [ns]
        self.offset_ns = (time.time_ns() // 1_000_000_000 * 1_000_000_000
                          if cfg.values['stamp_clock'] == 'wall' else 0)
        self.names = list(cfg.joint_names)
        self.limit = self.plant.model.effort_limit
        self._limit_list = self.limit.tolist()
        self.steps_total = cfg.run_steps
        self.steps = 0
        self.done = False
        self.log = ThrottledLogger(self.get_logger())
        self.diag = Diagnostics(self)
        self.diag.values['mode'] = cfg.mode
        self.diag.values['engine'] = cfg.engine
        self.hydraulic = cfg.actuation == 'hydraulic'
        self.diag.values['actuation'] = cfg.actuation
        self.command_topic = 'valve_command' if self.hydraulic else 'effort_command'
        out = dict(writer=True, mode=cfg.mode)
        self.pub_state = self.create_publisher(JointState, 'joint_states',
                                               topic_qos('joint_states', **out))
        self.pub_true = self.create_publisher(JointState, 'disturbance_true',
                                              topic_qos('disturbance_true', **out))
        self.pub_wrench = self.create_publisher(WrenchStamped, 'bucket_wrench_true',
                                                topic_qos('bucket_wrench_true', **out))
        self.pub_clock = self.create_publisher(Clock, 'clock', topic_qos('clock', **out))
        # raw CDR both ways on the 1 kHz topics (JointStateWire: ~50 us a message less)
        self.create_subscription(JointState, self.command_topic, self.on_command, topic_qos(
            self.command_topic, node='plant_node', mode=cfg.mode), raw=True)
        self.wire_state = JointStateWire(self.names, ('position', 'velocity', 'effort'),
                                         frame_ids=('', HOLD_FRAME))
        self.wire_effort = JointStateWire(self.names, ('effort',))
        # valve commands: the spools' positions asked for; the transducers' readings
        self.wire_command = (JointStateWire(self.names, ('position',)) if self.hydraulic
                             else self.wire_effort)
        self.pub_pressures = None
        if self.hydraulic:
            self.pub_pressures = self.create_publisher(
                JointState, 'chamber_pressures', topic_qos('chamber_pressures', **out))
            self.wire_pressures = JointStateWire(chamber_names(self.names), ('effort',))
        self._msg_wrench = WrenchStamped()
        self._msg_clock = Clock()
        # topics only logs and frontends read are not sent while nobody reads them (realtime:
        # counted every 0.25 s; lockstep: at every state, so a reader misses nothing)
        self.lockstep = cfg.mode == 'lockstep'
        self._optional = (self.pub_true, self.pub_wrench, self.pub_clock)
        self._heard: tuple[bool, ...] = (True, True, True)
        self._heard_at = -LISTENERS_EVERY_NS
        self.pub_payload = None
        if cfg.cycle == 'dig-swing-dump':
            self.pub_payload = self.create_publisher(InertiaStamped, 'payload_true',
                                                     topic_qos('payload_true', **out))
            self._msg_payload = InertiaStamped()
            self._payload_args = (payload_frame(self.plant.model), cfg.payload.com,
                                  cfg.payload.unit_inertia().tolist())
            self._payload_period = max(1, int(round(cfg.payload.publish_period * 1e9)))
        self.latest_tau: np.ndarray | None = None
        self.latest_stamp = -1
        self.watchdog = Watchdog(int(cfg.command_timeout * 1e9))
        self.published_at: dict[int, int] = {}
        self._pub_order: deque[int] = deque()
        self.latency_ns: deque[int] = deque(maxlen=5000)
        self.started = False
        self.clock = WallClock(self.plant.dt_ns)
        self.applied: np.ndarray | None = None  # realtime: mean torque since the last state
        self.hold_mark = False  # realtime: a hold since the last state
        self.hold_tau: np.ndarray | None = None
        self._last_meas = None
        self.ready = cfg.wait_for_subscribers == 0 and not cfg.start_gate
        self.ready_since: int | None = None
        if cfg.mode == 'lockstep':
            self.kick = create_wall_timer(self, 0.2, self.republish)
            self.gate = create_wall_timer(self, 0.05, self.check_ready)
            if self.ready:
                self.publish_state()
        else:
            self.tick_timer = create_wall_timer(self, cfg.dt, self.tick)
        self.get_logger().info(
            f'plant ready: {cfg.mode}, {cfg.engine}, {cfg.actuation} actuation, dt '
            f'{cfg.dt * 1e3:g} ms, {self.steps_total} steps, commands from '
            f'{self.command_topic}')

    # -- output --------------------------------------------------------------------------
    def publish_state(self) -> None:
        # A state re-sent while the plant waits (lockstep keep-alive) is the same reading:
        # measuring again would draw new sensor noise, and the run would no longer equal
        # the offline one (which measures each step once).
        meas = self._last_meas
        if meas is None or meas.t_ns != self.plant.t_ns:
            meas = self._last_meas = self.plant.measure()
        t = meas.t_ns
        stamp = t + self.offset_ns
        now = time.monotonic_ns()
        tau = meas.tau if self.applied is None else self.applied
        state = self.wire_state.encode(stamp, meas.q, meas.v, tau,
                                       frame_id=HOLD_FRAME if self.hold_mark else '')
        if t not in self.published_at:
            # a state re-sent while waiting keeps one entry: the window holds 256 stamps,
            # not 256 copies of t = 0 that would evict it and refuse every command
            self._pub_order.append(t)
            if len(self._pub_order) > 256:
                self.published_at.pop(self._pub_order.popleft(), None)
        self.published_at[t] = now
        # the state (and its pressures, just before it) first: it is what the loop waits
        # for; the logs' topics follow while the observer and the controller work on it
        if self.pub_pressures is not None:
            self.pub_pressures.publish(self.wire_pressures.encode(t, meas.pressure))
        self.pub_state.publish(state)
        if self.lockstep:
            # every state: a volatile topic's message reaches only the readers matched when
            # it is written, so one that nobody reads now is skipped and nothing is lost
            # (1 us a topic against 2-8 us to write one, and the bucket wrench's message)
            self._heard = tuple(p.get_subscription_count() > 0 for p in self._optional)
        elif now - self._heard_at > LISTENERS_EVERY_NS:
            self._heard = tuple(p.get_subscription_count() > 0 for p in self._optional)
            self._heard_at = now
        true, wrench, clock = self._heard
        if true:
            self.pub_true.publish(self.wire_effort.encode(stamp, meas.tau_dis))
        if wrench:
            self.pub_wrench.publish(fill_wrench(self._msg_wrench, stamp, meas.force))
        if clock:
            ns_to_stamp(stamp, self._msg_clock.clock)
            self.pub_clock.publish(self._msg_clock)
        if self.pub_payload is not None and t % self._payload_period == 0:
            self.pub_payload.publish(fill_payload(self._msg_payload, stamp, meas.payload,
                                                  *self._payload_args))
        self.diag.stamp_ns = stamp
        self.diag.count('states_published')

    def reconfigure(self, cfg) -> None:
        """Run-time changes: only the start gate and the command timeout act while running."""
        self.cfg = cfg
        self.watchdog.timeout_ns = int(cfg.command_timeout * 1e9)

    def gates_open(self) -> bool:
        # with hydraulics the pressures have the same readers as the states
        return (not self.cfg.start_gate and all(
            p.get_subscription_count() >= self.cfg.wait_for_subscribers
            for p in (self.pub_state, self.pub_pressures) if p is not None))

    def check_ready(self) -> None:
        """Start once ``wait_for_subscribers`` readers of joint_states are matched (and
        SETTLE_S more, for their other topics to match as well: a reader matched with a writer
        is not yet matched by it, and the first estimates went to no recorder under load)."""
        if self.ready:
            self.destroy_timer(self.gate)
            return
        now = time.monotonic_ns()
        if not self.gates_open():
            self.ready_since = None
            return
        if self.ready_since is None:
            self.ready_since = now
        elif now - self.ready_since > SETTLE_S * 1e9:
            self.ready = True
            self.publish_state()

    def republish(self) -> None:
        """Lockstep keep-alive: send the unanswered state again (a no-op for the others)."""
        if not self.done and self.ready:
            self.publish_state()

    # -- input ---------------------------------------------------------------------------
    def on_command(self, data: bytes) -> None:
        now = time.monotonic_ns()
        try:
            (tau,), stamp, _ = self.wire_command.decode(data)
        except JointStateRejected as exc:
            self.diag.count('commands_rejected')
            self.log.warning('reject', 'rejected %s: %s', self.command_topic, exc.reason)
            return
        stamp -= self.offset_ns
        sent = self.published_at.get(stamp)
        if sent is not None:
            self.latency_ns.append(now - sent)
        if self.hydraulic:
            # a spool command is a share of the full opening: beyond ±1 it is no command
            # a valve driver could take (the controller's force loop clips to ±1)
            if any(map((1.0).__lt__, map(abs, tau.tolist()))):
                self.diag.count('commands_rejected')
                self.log.warning('reject', 'rejected valve_command: a spool command '
                                 'outside -1..1')
                return
        # on float lists: numpy's abs, compare and any cost ~5 us for 3 joints, this ~1 us
        elif any(map(float.__lt__, self._limit_list, map(abs, tau.tolist()))):
            self.diag.count('commands_saturated')
            tau = np.clip(tau, -self.limit, self.limit)
        if self.cfg.mode == 'lockstep':
            if stamp != self.plant.t_ns or self.done:
                self.diag.count('commands_stale')
                return
            self.diag.count('commands_accepted')
            self.advance(tau)
        else:
            if sent is None or stamp < self.latest_stamp:
                # a command must answer one of the states we published lately
                self.diag.count('commands_stale')
                return
            self.diag.count('commands_accepted')
            self.latest_tau, self.latest_stamp = tau, stamp
            self.watchdog.feed(now)
            self.started = True

    def advance(self, tau: np.ndarray) -> None:
        self.plant.step(tau)
        self.steps += 1
        if self.steps >= self.steps_total:
            self.finish()
        else:
            self.publish_state()

    def tick(self) -> None:
        """Realtime: run every step due by now (`WallClock`), each with the latest command
        if it was fresh at that step's end, else in hydraulic hold; publish the last state."""
        if self.done:
            return
        if not self.started:
            if self.ready or self.gates_open():
                self.ready = True
                self.publish_state()  # wait at t = 0 for the first command
            return
        now = time.monotonic_ns()
        plant, clock, diag = self.plant, self.clock, self.diag
        if not clock.started:
            clock.start(now, plant.t_ns)
        due = clock.due(now, plant.t_ns)
        if due == 0:
            return  # the timer fired a little early: nothing is owed yet
        ends = self.cfg.exit_when_done  # else a machine: it runs on after duration
        if ends:
            due = min(due, self.steps_total - self.steps)
        # the steps whose end is within command_timeout of the latest command apply it (a
        # prefix of the due steps: their ends only grow), the rest are a hydraulic hold
        last_cmd, timeout = self.watchdog.last_ns, self.watchdog.timeout_ns
        t0 = plant.t_ns
        if last_cmd is None:
            fresh = 0
        else:
            fresh = min(due, max(0, (last_cmd + timeout - clock.step_end_ns(t0))
                                 // plant.dt_ns + 1))
        if fresh:
            diag.count('cycles_late_command', fresh - (self.latest_stamp == t0))
            if plant.held:
                diag.set(OK, 'commands resumed')
                self.get_logger().info('fresh commands again: leaving hydraulic hold')
            if fresh == 1 or not hasattr(plant, 'step_n'):  # (the MuJoCo plant has none)
                for _ in range(fresh):
                    plant.step(self.latest_tau)
            else:
                plant.step_n(self.latest_tau, fresh)  # a late tick's catch-up in one call
        held = due - fresh
        if held:
            if not plant.held:
                diag.set(WARN, f'hydraulic hold: no fresh {self.command_topic}')
                self.get_logger().warning(f'no fresh {self.command_topic}: hydraulic hold')
                # the joints stay where they are (on valves: closed, the plant measures
                # the torque its oil holds them with)
                self.hold_tau = None if self.hydraulic else holding_torque(plant)
            for _ in range(held):
                plant.hold()
            diag.count('cycles_held', held)
        self.steps += due
        if ends and self.steps >= self.steps_total:
            self.finish()
            return
        # the torque applied since the last published state: usually one step's, exactly
        # (on valves the plant's own measure of the last step: the command is no torque)
        if self.hydraulic:
            pass
        elif not held:
            self.applied = self.latest_tau
        elif not fresh:
            self.applied = self.hold_tau
        else:
            self.applied = (fresh * self.latest_tau + held * self.hold_tau) / due
        self.hold_mark = held > 0
        if due > 1:
            diag.counts['steps_caught_up'] = clock.caught_up
            diag.counts['ticks_late'] = clock.late_ticks
            if clock.skipped_ns:
                diag.counts['time_skipped_ms'] = clock.skipped_ns // 1_000_000
        self.publish_state()

    def finish(self) -> None:
        """Stop after the last step; the final state is not published, so a run has one
        state per command, exactly as the offline simulator records it."""
        self.done = True
        if self.latency_ns:
            lat = np.array(self.latency_ns) * 1e-6
            self.diag.values['latency_ms_p50'] = f'{np.percentile(lat, 50):.3f}'
            self.diag.values['latency_ms_p99'] = f'{np.percentile(lat, 99):.3f}'
        self.diag.set(OK, f'done: {self.steps} steps')
        self.diag.publish()
        self.get_logger().info(f'done: {self.steps} steps, t = {self.plant.t_ns * 1e-9:.3f} s')
        if self.cfg.exit_when_done:
            # A reliable writer's unacknowledged messages die with the process: a recorder
            # that lags by a few hundred states (a loaded machine) lost them all when the
            # plant exited at once (seen: 263 of 2500 states missing from a lockstep bag).
            end = time.monotonic() + ACK_TIMEOUT_S
            unacked = [p.topic_name for p in (self.pub_state, self.pub_true, self.pub_wrench,
                                              self.pub_pressures)
                       if p is not None and not p.wait_for_all_acked(Duration(
                           nanoseconds=int(max(0.0, end - time.monotonic()) * 1e9)))]
            if unacked:
                self.get_logger().warning(
                    f'exiting with messages not acknowledged after {ACK_TIMEOUT_S:g} s on '
                    f'{", ".join(unacked)}: a reader of them is gone or stalled')
            self.context.try_shutdown()


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(PlantNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
