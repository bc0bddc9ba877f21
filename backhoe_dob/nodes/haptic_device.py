"""The haptic bridge's device loop: a device's driver read and written at its own rate.

With ``haptic.device`` other than ``generic`` the bridge runs this loop in a thread of its
own at ``haptic.device_rate`` (1 kHz): every period it takes the newest device state the
driver published (the hand's velocity: a TwistStamped, or a JointState's velocities; the
pose), asks the bridge for the force of that instant (the shaped estimate held between
estimates, ramping once stale, through the passivity port with the *measured* velocity) and
writes it in the driver's own message (:mod:`backhoe_dob.core.operator.devices`, topics and
QoS in :data:`backhoe_dob.topics.DEVICE_TOPICS`).  The estimate arrives at 100-500 Hz on
the executor's thread; the loop never waits for it.

Timing: the thread sleeps to absolute deadlines on ``CLOCK_MONOTONIC`` (``clock_nanosleep``,
which releases the GIL), at SCHED_FIFO ``realtime_priority + 1`` when the node has a
priority (so it preempts the executor's own thread), and the interpreter's switch interval
is cut to 0.2 ms so a Python thread holding the GIL gives it up within a fifth of a period.
A period is *met* when its command was published before the next deadline; a thread that
wakes past whole periods counts them missed and keeps the grid (no burst of catch-up
commands).  The counts and percentiles of the lateness are on ``diagnostics``.

With ``haptic.bilateral`` on, the loop also reads the preset's clutch (``std_msgs/Bool``)
and every ``teleop_every`` periods, after the force, calls the bridge's ``teleop(now)``,
which maps the newest pose into a ``teleop/bucket_twist``
(:mod:`backhoe_dob.core.operator.bilateral`).
"""
from __future__ import annotations

from bisect import bisect_left
import ctypes
from itertools import accumulate
import math
import os
import sys
import threading
import time
from typing import Callable

from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray

from ..core.operator.devices import DevicePreset
from .realtime import DEFAULT_TIMER_SLACK_NS, set_timer_slack_ns
from .ros_util import ns_to_stamp, topic_qos

__all__ = ['DeviceLoop', 'PeriodStats', 'SWITCH_INTERVAL_S']

SWITCH_INTERVAL_S = 2e-4
"""The interpreter's GIL switch interval while a device loop runs (default 5 ms)."""

_CLOCK_MONOTONIC, _TIMER_ABSTIME = 1, 1


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


def _sleeper() -> Callable[[int], None]:
    """``sleep_until(t_ns)`` on CLOCK_MONOTONIC (time.monotonic_ns's clock)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        nanosleep = libc.clock_nanosleep
    except (OSError, AttributeError):
        nanosleep = None
    if nanosleep is None or not sys.platform.startswith('linux'):
        return lambda t_ns: time.sleep(max(0.0, (t_ns - time.monotonic_ns()) * 1e-9))
    ts = _Timespec()

    def sleep_until(t_ns: int) -> None:
        ts.tv_sec, ts.tv_nsec = divmod(t_ns, 1_000_000_000)
        while nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(ts), None) == 4:
            pass  # EINTR: sleep on to the same deadline
    return sleep_until


class PeriodStats:
    """Lateness of each period's command after its deadline, in 1 us bins up to 20 ms."""

    BINS = 20_000

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.hist = [0] * (self.BINS + 1)
        self.periods = 0
        self.missed = 0
        self.stalls = 0           # wake-ups past at least one whole period
        self.longest_stall = 0    # the most periods skipped at once
        self.max_ns = 0

    def add(self, late_ns: int, skipped: int = 0) -> None:
        """One period whose command went out `late_ns` after its deadline, after
        `skipped` whole periods without one."""
        self.periods += 1 + skipped
        self.missed += skipped + (late_ns >= self.period_ns)
        if skipped > 0:
            self.stalls += 1
            self.longest_stall = max(self.longest_stall, skipped)
        self.hist[min(max(late_ns, 0) // 1000, self.BINS)] += 1
        if late_ns > self.max_ns:
            self.max_ns = late_ns

    @property
    def met(self) -> float:
        """Fraction of periods whose command went out within the period."""
        return 1.0 - self.missed / self.periods if self.periods else math.nan

    def percentile_us(self, q: float) -> float:
        """The `q`-th percentile (0-100) of the lateness [us], to the bin."""
        cum = list(accumulate(self.hist))
        if not cum[-1]:
            return math.nan
        return float(min(bisect_left(cum, q / 100.0 * cum[-1]), self.BINS))

    def summary(self) -> dict[str, str]:
        return {'device_periods': str(self.periods), 'device_missed': str(self.missed),
                'device_met_pct': f'{100.0 * self.met:.3f}',
                'device_stalls': str(self.stalls),
                'device_longest_stall_periods': str(self.longest_stall),
                'device_late_p50_us': f'{self.percentile_us(50):.0f}',
                'device_late_p99_us': f'{self.percentile_us(99):.0f}',
                'device_late_p999_us': f'{self.percentile_us(99.9):.0f}',
                'device_late_max_us': f'{self.max_ns / 1000:.0f}'}


class DeviceLoop:
    """Reads a driver's state and writes its force every period, in its own thread.

    Parameters
    ----------
    node : Node
        The bridge (owns the publisher and the subscriptions; its executor delivers state).
    preset : DevicePreset
        The driver's conventions (``preset.loop`` must be true).
    rate : float
        Periods a second.
    render : callable
        ``render(t_ns, v_hand) -> (fx, fy, fz)``: the force at `t_ns` in the device frame,
        given the measured hand velocity (device frame, zero while the state is stale).
    stale_ns : int
        Device state older than this gives no velocity.
    priority : int
        The node's ``realtime_priority``; the thread asks for one more (0: leave it).
    teleop : callable or None
        ``teleop(now_ns)``, called every ``teleop_every`` periods after the force (bilateral
        teleop); with it the loop reads the preset's clutch.
    measure : callable or None
        ``measure(position, force)`` for every joint state of a driver that reports its
        force (``preset.reports_force``), on the executor's thread: the device's own
        position and applied force, for the passivity port's meter.
    """

    def __init__(self, node: Node, preset: DevicePreset, rate: float, render,
                 stale_ns: int, priority: int = 0, teleop: Callable[[int], None] | None = None,
                 teleop_every: int = 1, measure: Callable | None = None) -> None:
        assert preset.loop
        self.node, self.preset, self.render = node, preset, render
        self.period_ns = int(round(1e9 / rate))
        self.stale_ns = stale_ns
        self.priority = priority
        self.stats = PeriodStats(self.period_ns)
        self.velocity = (0.0, 0.0, 0.0)
        self.velocity_ns = 0
        self.position: tuple[float, float, float] | None = None
        self.position_ns = 0
        self.clutch = False
        self.clutch_ns = 0
        self.teleop, self.teleop_every = teleop, max(1, int(teleop_every))
        self.measure = measure if preset.reports_force else None
        self.counts = {'device_states_accepted': 0, 'device_states_rejected': 0,
                       'device_commands': 0}
        self.last_rejection = ''
        self.scheduling = 'normal'
        if preset.command_kind == 'array':
            self._msg = Float64MultiArray()
            self._msg.data = preset.command_values((0.0, 0.0, 0.0))
            msgtype = Float64MultiArray
        else:
            self._msg = WrenchStamped()
            self._msg.header.frame_id = preset.frame_id
            msgtype = WrenchStamped
        self.pub = node.create_publisher(msgtype, preset.command,
                                         topic_qos(preset.command, writer=True))
        self.subs = []
        if preset.pose:
            self.subs.append(node.create_subscription(
                PoseStamped, preset.pose, self.on_pose, topic_qos(preset.pose, frontend=True)))
        if preset.twist:
            self.subs.append(node.create_subscription(
                TwistStamped, preset.twist, self.on_twist,
                topic_qos(preset.twist, frontend=True)))
        elif preset.joints and preset.velocity_joints:
            self.subs.append(node.create_subscription(
                JointState, preset.joints, self.on_joints,
                topic_qos(preset.joints, frontend=True)))
        if teleop is not None and preset.clutch:
            self.subs.append(node.create_subscription(
                Bool, preset.clutch, self.on_clutch, topic_qos(preset.clutch, frontend=True)))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- the driver's state (executor thread) ---------------------------------------------
    def _reject(self, what: str) -> None:
        self.counts['device_states_rejected'] += 1
        self.last_rejection = what

    def _frame_ok(self, frame: str, topic: str) -> bool:
        if frame and frame != self.preset.frame_id:
            self._reject(f'{topic}: frame {frame!r} is not {self.preset.frame_id!r}')
            return False
        return True

    def _set_velocity(self, v, topic: str) -> None:
        v = tuple(float(x) for x in v)
        if not all(math.isfinite(x) for x in v):
            self._reject(f'{topic}: non-finite velocity {v}')
            return
        self.velocity, self.velocity_ns = v, time.monotonic_ns()
        self.counts['device_states_accepted'] += 1

    def on_pose(self, msg: PoseStamped) -> None:
        if not self._frame_ok(msg.header.frame_id, self.preset.pose):
            return
        p = msg.pose.position
        pos = (float(p.x), float(p.y), float(p.z))
        if not all(math.isfinite(x) for x in pos):
            self._reject(f'{self.preset.pose}: non-finite position {pos}')
            return
        self.position, self.position_ns = pos, time.monotonic_ns()
        self.counts['device_states_accepted'] += 1

    def on_clutch(self, msg: Bool) -> None:
        self.clutch, self.clutch_ns = bool(msg.data), time.monotonic_ns()

    def fresh_position(self, now_ns: int, timeout_ns: int) -> tuple[float, float, float] | None:
        """The newest position, None once older than `timeout_ns` (or none yet)."""
        if self.position is None or now_ns - self.position_ns > timeout_ns:
            return None
        return self.position

    def clutch_engaged(self, now_ns: int, timeout_ns: int) -> bool:
        """The clutch says engaged, and said so within `timeout_ns` (a deadman)."""
        return self.clutch and now_ns - self.clutch_ns <= timeout_ns

    def on_twist(self, msg: TwistStamped) -> None:
        if self._frame_ok(msg.header.frame_id, self.preset.twist):
            t = msg.twist.linear
            self._set_velocity((t.x, t.y, t.z), self.preset.twist)

    def on_joints(self, msg: JointState) -> None:
        names = list(msg.name)
        try:
            idx = [names.index(j) for j in self.preset.velocity_joints]
            v = [msg.velocity[i] for i in idx]
        except (ValueError, IndexError):
            self._reject(f'{self.preset.joints}: no velocity of '
                         f'{list(self.preset.velocity_joints)} in {names}')
            return
        self._set_velocity(v, self.preset.joints)
        if self.measure is not None:
            try:
                x = [msg.position[i] for i in idx]
                f = [msg.effort[i] for i in idx]
            except IndexError:
                self.counts['device_force_reports_missing'] = \
                    self.counts.get('device_force_reports_missing', 0) + 1
                return
            self.measure(x, f)  # the port skips a non-finite report

    def hand_velocity(self, now_ns: int) -> tuple[float, float, float]:
        """The newest measured velocity, zero once older than the stale time."""
        if now_ns - self.velocity_ns > self.stale_ns:
            return (0.0, 0.0, 0.0)
        return self.velocity

    @property
    def state_stale(self) -> bool:
        return time.monotonic_ns() - self.velocity_ns > self.stale_ns

    # -- the loop (its own thread) --------------------------------------------------------
    def start(self) -> None:
        """Start the thread (call it once the executor spins: the process's real-time
        settings are applied by then, and the thread inherits them)."""
        if self._thread is None:
            sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
            self._thread = threading.Thread(target=self._run, name='haptic_device',
                                            daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    def _schedule(self) -> None:
        set_timer_slack_ns(DEFAULT_TIMER_SLACK_NS)
        if self.priority <= 0:
            return
        prio = min(99, self.priority + 1)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            self.scheduling = f'SCHED_FIFO {prio}'
        except (OSError, AttributeError) as exc:
            self.scheduling = f'normal (SCHED_FIFO {prio} refused: {exc})'

    def publish(self, force, now_ns: int) -> None:
        m = self._msg
        if self.preset.command_kind == 'array':
            m.data = self.preset.command_values(force)
        else:
            ns_to_stamp(now_ns, m.header.stamp)
            m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = (float(x) for x in force)
        self.pub.publish(m)
        self.counts['device_commands'] += 1

    def _run(self) -> None:
        self._schedule()
        sleep_until = _sleeper()
        period = self.period_ns
        deadline = time.monotonic_ns() + period
        k = 0
        while not self._stop.is_set():
            sleep_until(deadline)
            woke = time.monotonic_ns()
            skipped = (woke - deadline) // period
            if skipped > 0:
                deadline += skipped * period
            try:
                self.publish(self.render(woke, self.hand_velocity(woke)), woke)
                late = time.monotonic_ns() - deadline
            except Exception as exc:  # one line on diagnostics, the loop carries on
                self._reject(f'render: {exc}')
                late = period  # no command: a missed period
            self.stats.add(late, max(0, skipped))
            deadline += period
            k += 1
            if self.teleop is not None and k % self.teleop_every == 0:
                try:
                    self.teleop(woke)
                except Exception as exc:  # one line on diagnostics, the loop carries on
                    self._reject(f'teleop: {exc}')

    def diagnostics(self) -> dict[str, str]:
        """The loop's counters and timing for ``diagnostics``."""
        out = {k: str(v) for k, v in self.counts.items()}
        out.update(self.stats.summary())
        out['device'] = self.preset.name
        out['device_scheduling'] = self.scheduling
        out['device_velocity'] = ', '.join(f'{x:.4f}' for x in self.velocity)
        if self.position is not None:
            out['device_position'] = ', '.join(f'{x:.4f}' for x in self.position)
        if self.teleop is not None:
            out['device_clutch'] = str(self.clutch)
        if self.last_rejection:
            out['device_last_rejection'] = self.last_rejection
        return out
