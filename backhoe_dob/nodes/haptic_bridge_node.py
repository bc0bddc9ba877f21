"""haptic_bridge_node: the estimated bucket load as a force a haptic device can render.

Inputs ``bucket_wrench_estimate`` (WrenchStamped, base frame, force of the bucket on the
soil), ``disturbance_estimate`` (JointState effort = tau_dis_hat) and ``teleop/bucket_twist``
(the commanded motion); outputs ``haptic/force_feedback`` (WrenchStamped in
``haptic.frame_id``: the force the device applies to the hand [N], torque zero) and
``haptic/joint_feedback`` (JointState effort in [-1, 1] per joint, for one lever per joint).
Both carry the soil's *reaction*, so they resist the motion that digs (sign convention and
passivity: :mod:`backhoe_dob.core.operator.haptic`); while a teleop command is fresh (within
``haptic.stale_timeout``) the force is guarded by it, so it never points along the commanded
motion.  Both are shaped by :mod:`backhoe_dob.core.operator.haptic` (axis map, scale, deadband,
low-pass, saturation, rate limit; ramp to zero once the estimate is stale) on the steady
clock, published at once for every accepted estimate and at least ``haptic.output_rate``
times a second otherwise, so a ramp reaches the device even when estimates stop.  An input
is subscribed only while its output has a reader (checked ten times a second).  Stamps
are the estimate's (sim time), advanced by the wall time since it arrived.  Non-finite,
wrongly sized, implausible or wrongly framed inputs are rejected and counted on
``diagnostics``; the outputs are always finite.

``haptic.passivity`` says what keeps the force passive: ``guard`` (the default, above),
``tdpa`` (time-domain passivity at the device's port,
:mod:`backhoe_dob.core.operator.passivity`: a series damping that dissipates exactly what
the port gave the hand beyond what it took), ``guard+tdpa`` or ``off``.  The port's
velocity is the hand's as the teleop driver commands it, ``A twist / haptic.teleop_gain``
(the inverse of :func:`~backhoe_dob.core.operator.haptic.bucket_velocity_from_hand`; zero
while no fresh twist), and its force the one published, each force sample stamped by the
steady clock when it is published.  The passivity observer runs in every mode; its state
(energy in, out, the credit ``W``, the damping added, the energy dissipated) is on
``diagnostics``.

``haptic.device`` other than ``generic`` (a driver's preset,
:mod:`backhoe_dob.core.operator.devices`) adds a device loop in a thread of its own
(:mod:`.haptic_device`, ``haptic.device_rate``, 1 kHz): it reads the driver's state and
writes the driver's force command every period, the estimate held in between; the
passivity port then runs in that loop with the velocity the device measured, and
``haptic/force_feedback`` carries what the device was last told.

``haptic.bilateral`` (``rate`` or ``position``, with a device preset) closes the loop the
other way: every ``round(haptic.device_rate / haptic.bilateral_rate)`` device periods, while
the preset's clutch (``std_msgs/Bool``: ``/fd/fd_clutch``, ``haptic/clutch``) is engaged and
the pose fresh (``haptic.bilateral_timeout``), the loop maps the pose into a
``teleop/bucket_twist`` (base frame, stamped with the node's clock) for the trajectory node
(:mod:`backhoe_dob.core.operator.bilateral`); on release one zero twist, then nothing, so the
bucket brakes at once and another frontend may command.  docs/frontends.md, "Bilateral
teleoperation".
"""
from __future__ import annotations

import math
import threading
import time

from geometry_msgs.msg import TwistStamped, WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ..core.errors import BackhoeError, InputError
from ..core.operator.bilateral import BilateralConfig, BilateralMapping
from ..core.operator.haptic import ForceShaper, HapticConfig, JointFeedbackShaper
from ..core.operator.passivity import PassivityPort
from ..core.operator.commands import check_twist_frame
from ..core.operator.devices import device_preset
from .conversions import BASE_FRAME, fill_twist
from .diagnostics import OK, WARN, Diagnostics
from .haptic_device import DeviceLoop
from .realtime import RealtimeSettings
from .params import NodeParameters, check_params_files
from .ros_util import (JointStateRejected, ThrottledLogger, arrays_to_joint_state,
                       joint_state_to_arrays, ns_to_stamp, run_node, stamp_to_ns, topic_qos)
from .runtime import create_wall_timer


class _Channel:
    """One shaped output: its shaper, when it last published, the stamp of its input."""

    def __init__(self, shaper) -> None:
        self.shaper = shaper
        self.published_ns = 0
        self.stamp_ns = 0
        self.arrival_ns = 0
        self.last_ns = 0

    def stamp(self, now_ns: int) -> int:
        """The sim time of the estimate the output was rendered from, never earlier than the
        last one published.  Not extrapolated by wall time: in lockstep sim time runs slower
        than the wall, so an extrapolated tick overtook the next estimate's stamp and the
        stamps went back (524 of 3,457 in a lockstep bag, up to 11.5 ms)."""
        self.last_ns = max(self.last_ns, self.stamp_ns)
        return self.last_ns


class HapticBridgeNode(Node):
    """Publishes haptic/force_feedback and haptic/joint_feedback."""

    def __init__(self) -> None:
        super().__init__('haptic_bridge_node')
        self.params = NodeParameters(self, 'haptic_bridge_node', on_change=self.reconfigure,
                                     check=self.check_config)
        cfg = self.params.config
        self.names = list(cfg.joint_names)
        hc = HapticConfig.from_values(cfg.values, n_joints=len(self.names))
        self.frame_id = cfg.values['haptic.frame_id']
        self.hc = hc
        self.port = PassivityPort(hc.tdpa, control=hc.tdpa_on)
        self.force = _Channel(ForceShaper(hc))
        self.joints = _Channel(JointFeedbackShaper(hc, len(self.names)))
        self.period_ns = int(1e9 / cfg.values['haptic.output_rate'])
        self.last_tick_ns = 0
        self.log = ThrottledLogger(self.get_logger())
        self.diag = Diagnostics(self)
        self.pub_force = self.create_publisher(WrenchStamped, 'haptic/force_feedback',
                                               topic_qos('haptic/force_feedback', writer=True))
        self.pub_joints = self.create_publisher(JointState, 'haptic/joint_feedback',
                                                topic_qos('haptic/joint_feedback', writer=True))
        self.sub_wrench = None
        self.sub_estimate = None
        self.sub_twist = None
        self.stale_ns = int(hc.stale_timeout * 1e9)
        self.twist_motion: tuple[float, float, float] | None = None  # commanded tip velocity
        self.twist_ns = 0                                            # its arrival
        self._msg_force = WrenchStamped()
        self._msg_joints = JointState()
        # the device loop (haptic.device other than generic): its own thread, started once
        # the executor spins; the shaper and the port are shared with it under the lock
        self.lock = threading.Lock()
        self.device = None
        self.device_force = (0.0, 0.0, 0.0)
        preset = device_preset(cfg.values['haptic.device'])
        self.bc = BilateralConfig.from_values(cfg.values, hc.axis_map)
        self.bilateral = None  # the device's pose -> teleop/bucket_twist (haptic.bilateral)
        if preset.loop:
            rate = cfg.values['haptic.device_rate']
            if self.bc.on:
                self.bilateral = BilateralMapping(self.bc)
                self.pub_twist = self.create_publisher(
                    TwistStamped, 'teleop/bucket_twist',
                    topic_qos('teleop/bucket_twist', writer=True))
                self._msg_twist = TwistStamped()
            self.device = DeviceLoop(self, preset, rate, self.render_device, self.stale_ns,
                                     priority=RealtimeSettings.of_node(self).priority,
                                     teleop=self.teleop_tick if self.bc.on else None,
                                     teleop_every=round(rate / self.bc.rate),
                                     measure=self.measure_device)
        self.timer = create_wall_timer(self, self.period_ns * 1e-9, self.tick)
        self.health = create_wall_timer(self, 0.1, self.check_health)
        self.check_readers()
        self.get_logger().info(f'haptic bridge ready: max {hc.max_force:g} N, scale '
                               f'{hc.scale:g} N/N, {cfg.values["haptic.output_rate"]:g} Hz, '
                               f'passivity {hc.passivity}, device {preset.name}'
                               + (f' at {cfg.values["haptic.device_rate"]:g} Hz on '
                                  f'{preset.command}' if preset.loop else '')
                               + (f', bilateral {self.bc.mode} (clutch {preset.clutch})'
                                  if self.bilateral is not None else ''))

    def destroy_node(self) -> None:
        if self.device is not None:
            self.device.stop()
        super().destroy_node()

    def check_config(self, cfg) -> None:
        hc = HapticConfig.from_values(cfg.values, n_joints=len(cfg.joint_names))
        BilateralConfig.from_values(cfg.values, hc.axis_map)

    def reconfigure(self, cfg) -> None:
        """New shaping from the next update on; the outputs carry on from their values."""
        hc = HapticConfig.from_values(cfg.values, n_joints=len(self.names))
        with self.lock:
            self.force.shaper.configure(hc)
            self.joints.shaper.configure(hc)
            self.frame_id = cfg.values['haptic.frame_id']
            self.stale_ns = int(hc.stale_timeout * 1e9)
            self.hc = hc
            self.port.configure(hc.tdpa)  # the energies carry on
            self.port.control = hc.tdpa_on
            self.bc = BilateralConfig.from_values(cfg.values, hc.axis_map)
            if self.bilateral is not None:
                self.bilateral.configure(self.bc)
        self.get_logger().info(f'haptic shaping now max {hc.max_force:g} N, scale '
                               f'{hc.scale:g} N/N, cut-off {hc.cutoff_hz:g} Hz, passivity '
                               f'{hc.passivity}')

    # -- inputs --------------------------------------------------------------------------
    def on_wrench(self, msg: WrenchStamped) -> None:
        now = time.monotonic_ns()
        frame = msg.header.frame_id
        f = msg.wrench.force
        try:
            if frame and frame != BASE_FRAME:
                raise InputError(f'frame {frame!r} is not {BASE_FRAME!r}')
            with self.lock:
                out = self.force.shaper.update(now, (f.x, f.y, f.z), motion=self.guard(now))
        except InputError as exc:
            self.diag.count('wrenches_rejected')
            self.log.warning('wrench', 'rejected bucket_wrench_estimate: %s', exc)
            return
        self.diag.count('wrenches_accepted')
        self.force.stamp_ns, self.force.arrival_ns = stamp_to_ns(msg.header.stamp), now
        self.publish_force(now, out)

    def on_estimate(self, msg: JointState) -> None:
        now = time.monotonic_ns()
        try:
            (tau,) = joint_state_to_arrays(msg, self.names, ('effort',))
            out = self.joints.shaper.update(now, tau)
        except (JointStateRejected, InputError) as exc:
            self.diag.count('estimates_rejected')
            self.log.warning('estimate', 'rejected disturbance_estimate: %s', exc)
            return
        self.diag.count('estimates_accepted')
        self.joints.stamp_ns, self.joints.arrival_ns = stamp_to_ns(msg.header.stamp), now
        self.publish_joints(now, out)

    def on_twist(self, msg: TwistStamped) -> None:
        """The commanded motion that the force must not push along (the passivity guard)."""
        t = msg.twist
        try:
            check_twist_frame(msg.header.frame_id)
            motion = (float(t.linear.x), 0.0, float(t.linear.z))
            if not all(math.isfinite(v) for v in motion):
                raise InputError(f'non-finite twist {motion}')
        except InputError as exc:
            self.diag.count('twists_rejected')
            self.log.warning('twist', 'teleop/bucket_twist not used as the motion: %s', exc)
            return
        self.diag.count('twists_accepted')
        self.twist_motion, self.twist_ns = motion, time.monotonic_ns()

    def motion(self, now: int) -> tuple[float, float, float] | None:
        """The latest commanded tip velocity while fresh, else None."""
        if self.twist_motion is None or now - self.twist_ns > self.stale_ns:
            return None
        return self.twist_motion

    def guard(self, now: int) -> tuple[float, float, float] | None:
        """The motion that guards the force (``haptic.passivity`` guard, guard+tdpa)."""
        return self.motion(now) if self.hc.guard else None

    def hand_velocity(self, now: int):
        """The hand's velocity the commanded motion implies (device frame, the inverse of
        :func:`~backhoe_dob.core.operator.haptic.bucket_velocity_from_hand`), zero without."""
        motion = self.motion(now)
        if motion is None:
            return (0.0, 0.0, 0.0)
        return self.hc.hand_map @ motion

    # -- outputs -------------------------------------------------------------------------
    def render_device(self, now: int, v_hand):
        """The device loop's force at `now` (its thread): the shaped estimate held (the
        low-pass and the rate limit run on; the stale ramp as on haptic/force_feedback),
        through the passivity port with the hand velocity the device measured."""
        with self.lock:
            out = self.force.shaper.update(now, motion=self.guard(now))
            out, _ = self.port.step(now, out, v_hand)
        self.device_force = tuple(float(x) for x in out)
        return self.device_force

    def measure_device(self, position, force) -> None:
        """A state report of a driver that reports its force (executor thread): the
        passivity port's meter (``haptic.tdpa_observer``)."""
        with self.lock:
            self.port.measure(position, force)

    def teleop_tick(self, now: int) -> None:
        """Bilateral teleop (the device loop's thread): the newest fresh pose, while the
        clutch is engaged, as a teleop/bucket_twist; one zero twist on release."""
        dev, timeout = self.device, int(self.bc.timeout * 1e9)
        position, engaged = dev.fresh_position(now, timeout), dev.clutch_engaged(now, timeout)
        with self.lock:
            try:
                twist = self.bilateral.update(now, position, engaged)
            except InputError as exc:  # on_pose refuses such poses already; kept as a guard
                self.diag.count('bilateral_rejected')
                self.log.warning('bilateral', 'device pose not used: %s', exc)
                twist = self.bilateral.release()
        if twist is not None:
            fill_twist(self._msg_twist, self.get_clock().now().nanoseconds, *twist)
            self.pub_twist.publish(self._msg_twist)
            self.diag.count('bilateral_twists')

    def publish_force(self, now: int, out) -> None:
        if self.device is None:
            # the passivity port: observed always, corrected with haptic.passivity tdpa
            with self.lock:
                out, _ = self.port.step(now, out, self.hand_velocity(now))
        else:
            out = self.device_force  # what the device renders (its loop owns the port)
        m = self._msg_force
        ns_to_stamp(self.force.stamp(now), m.header.stamp)
        m.header.frame_id = self.frame_id
        m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = (float(x) for x in out)
        self.pub_force.publish(m)
        self.force.published_ns = now
        self.diag.count('forces_published')

    def publish_joints(self, now: int, out) -> None:
        arrays_to_joint_state(self.names, self.joints.stamp(now), effort=out,
                              msg=self._msg_joints)
        self.pub_joints.publish(self._msg_joints)
        self.joints.published_ns = now
        self.diag.count('joint_feedback_published')

    def tick(self) -> None:
        """Keep both outputs flowing (and ramping) when no estimate comes: publish what was
        not published since the previous tick.

        Not "nothing for a period": the timer's grid is fixed and each call is late by a
        varying amount, so the time since the last publication is a little short of a
        period about every other tick, and that test skipped those ticks — the output ran
        at 300-330/s instead of 500/s (``bench/bench_frontend.py --part rate``).
        """
        now = time.monotonic_ns()
        last, self.last_tick_ns = self.last_tick_ns, now
        self.diag.count('ticks')
        if self.force.published_ns <= last:
            if self.device is None:
                with self.lock:
                    out = self.force.shaper.update(now, motion=self.guard(now))
            else:
                out = self.device_force
            self.publish_force(now, out)
        if self.joints.published_ns <= last:
            self.publish_joints(now, self.joints.shaper.update(now))

    def check_readers(self) -> None:
        """Read an estimate only while its feedback topic has a reader: an idle bridge (no
        device connected) costs the 1 kHz loop's machine nothing."""
        if self.device is not None or self.pub_force.get_subscription_count() > 0:
            if self.sub_wrench is None:
                self.sub_wrench = self.create_subscription(
                    WrenchStamped, 'bucket_wrench_estimate', self.on_wrench,
                    topic_qos('bucket_wrench_estimate', frontend=True))
            if self.sub_twist is None:
                self.sub_twist = self.create_subscription(
                    TwistStamped, 'teleop/bucket_twist', self.on_twist,
                    topic_qos('teleop/bucket_twist', frontend=True))
        elif self.sub_wrench is not None:
            self.destroy_subscription(self.sub_wrench)
            self.destroy_subscription(self.sub_twist)
            self.sub_wrench = self.sub_twist = None
        if self.pub_joints.get_subscription_count() > 0:
            if self.sub_estimate is None:
                self.sub_estimate = self.create_subscription(
                    JointState, 'disturbance_estimate', self.on_estimate,
                    topic_qos('disturbance_estimate', frontend=True))
        elif self.sub_estimate is not None:
            self.destroy_subscription(self.sub_estimate)
            self.sub_estimate = None

    def check_health(self) -> None:
        self.check_readers()
        if self.device is not None:
            self.device.start()  # once: the executor spins, real-time settings applied
            self.diag.values.update(self.device.diagnostics())
        if self.bilateral is not None:
            b = self.bilateral
            self.diag.values.update(
                bilateral=self.bc.mode, bilateral_engaged=str(b.engaged),
                bilateral_engagements=str(b.engagements),
                bilateral_twist=', '.join(f'{x:.4f}' for x in b.last),
                bilateral_offset_m=', '.join(f'{x:.4f}' for x in b.displacement))
        if self.force.shaper.stale:
            self.diag.set(WARN, 'bucket_wrench_estimate stale: force feedback at zero or '
                                'ramping to it')
        elif self.joints.shaper.stale:
            self.diag.set(WARN, 'disturbance_estimate stale: joint feedback ramped to zero')
        elif self.device is not None and self.device.state_stale:
            self.diag.set(WARN, f'no fresh state from the {self.device.preset.name} driver: '
                                'the passivity observer sees no motion')
        elif (self.hc.tdpa.observe == 'device' and self.port.reports == 0
              and self.device is not None
              and self.device.counts['device_states_accepted'] > 100):
            self.diag.set(WARN, f'the {self.device.preset.name} driver reports no force '
                                '(joint_states effort): the device observer is credited with '
                                'nothing; set haptic.tdpa_observer: sample')
        else:
            self.diag.set(OK, 'ok')
        self.diag.values['force_n'] = ', '.join(f'{x:.3f}' for x in self.force.shaper.output)
        port, obs = self.port, self.port.source
        self.diag.values.update(
            passivity=self.hc.passivity, tdpa_observer=self.hc.tdpa.observe,
            tdpa_device_reports=str(port.reports),
            tdpa_sampled_mj=f'{(port.observer.e_in - port.observer.e_out) * 1e3:.4f}',
            tdpa_energy_mj=f'{port.energy * 1e3:.4f}',
            tdpa_in_mj=f'{obs.e_in * 1e3:.4f}', tdpa_out_mj=f'{obs.e_out * 1e3:.4f}',
            tdpa_damping=f'{port.damping:.3f}', tdpa_dissipated_mj=f'{port.dissipated * 1e3:.4f}',
            tdpa_active_samples=str(port.active))


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(HapticBridgeNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
