"""The bilateral loop over real DDS, with a virtual operator and a virtual contact: the two
ends that issue 25's bench and tests need around the real haptic bridge.

Run as a script, one role per process::

    python test/haptic_loop.py operator --seconds 4 --out op.npz [--aim 0.03]
    python test/haptic_loop.py contact  --seconds 9 --out ct.npz [--delay-ms 10]

**operator** plays the forcedimension_ros2 driver with a hand on it: the
:class:`~backhoe_dob.core.operator.virtual_hand.VirtualHand` (0.5 kg hand, 200 N/m grip,
holding a 0.05 kg device) integrated every 1 ms; it publishes what the driver publishes
(``/fd/joint_states``, ``/fd/ee_pose`` and the clutch ``/fd/fd_clutch``, engaged) in the
driver's frame and QoS, and renders the newest ``/fd/fd_controller/commands`` onto the hand.
It waits until the bridge's commands arrive, then the operator aims along the device axis of
the base's x (the bucket's forward), ``--aim`` m from the start, reached in ``--approach`` s,
and holds.  Physics time is the tick count (1 ms a tick), whatever the scheduler does.

**contact** stands for the machine: it integrates the newest ``teleop/bucket_twist`` (x, in
the base frame) into the bucket tip's position ``x_b`` every 1 ms and publishes
``bucket_wrench_estimate`` at 500 Hz, the force of the bucket on a stiff soil face at
``--wall`` m: ``F = K (x_b - wall)+`` along +x.  ``--delay-ms`` holds every twist it receives
and every wrench it sends that long (±``--jitter`` of it, seeded; a packet overtaken by a
newer one is dropped, as the offline channel does), so a delay can be injected without
network namespaces; across ``test/net``'s wire it is 0 and the link delays.

Both write their series (``CLOCK_MONOTONIC`` seconds, which every namespace shares) to
``--out`` on exit; :func:`figures` joins them into the offline bench's
:class:`~backhoe_dob.core.sim.delayed_teleop.TeleopRun`, so the DDS loop is judged by the
same definitions (excursion, settling, transparency) as ``bench/bench_passivity.py``.
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
import random
import signal
import sys
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

DT_NS = 1_000_000
WRENCH_EVERY = 2            # ticks: 500 Hz
TWIST_STALE_S = 0.25        # the contact brakes the bucket after this long without a twist


def _ros(name: str, priority: int):
    """rclpy, a node and the suite's LeanExecutor, polled by the loop itself (one thread:
    no GIL contention with an executor thread); SCHED_FIFO `priority` if > 0."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from backhoe_dob.nodes.lean_executor import LeanExecutor
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # _Stop ends the loops
    if priority > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    node = rclpy.create_node(name)
    return rclpy, node, LeanExecutor(node)


class _Stop:
    def __init__(self) -> None:
        self.flag = False
        signal.signal(signal.SIGTERM, self)
        signal.signal(signal.SIGINT, self)

    def __call__(self, *_):
        self.flag = True


def run_operator(args) -> None:
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64MultiArray

    from backhoe_dob.core.operator.devices import device_preset
    from backhoe_dob.core.operator.virtual_hand import HandParams, VirtualHand
    from backhoe_dob.nodes.haptic_device import _sleeper
    from backhoe_dob.nodes.ros_util import ns_to_stamp

    rclpy, node, executor = _ros('virtual_operator', args.priority)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)  # the driver's
    preset = device_preset('forcedimension')
    A = np.reshape(preset.axis_map, (3, 3))
    u = tuple(float(a) for a in A[:, 0])      # device direction of the bucket's forward
    newest = {'f': (0.0, 0.0, 0.0), 'n': 0}

    def on_command(msg):
        newest['f'] = tuple(msg.data[:3])
        newest['n'] += 1
    node.create_subscription(Float64MultiArray, preset.command, on_command, qos)
    pub_pose = node.create_publisher(PoseStamped, preset.pose, qos)
    pub_js = node.create_publisher(JointState, preset.joints, qos)
    pub_clutch = node.create_publisher(Bool, preset.clutch, qos)
    stop = _Stop()
    hand = VirtualHand(HandParams())
    sleep_until = _sleeper()
    sys.setswitchinterval(2e-4)

    # the messages, made once (at 1 kHz their construction is a fair share of a core)
    pose = PoseStamped()
    pose.header.frame_id = preset.frame_id
    pose.pose.orientation.w = 1.0
    js = JointState()
    js.name = list(preset.velocity_joints)
    clutch = Bool(data=True)
    tick = [0]

    def publish(x, v):
        """The joint states every tick (the port's velocity and the device's reports);
        the pose every other tick (500 Hz: the bilateral mapping reads it at
        haptic.bilateral_rate) and the clutch every tenth (100 Hz, within the bridge's
        0.1 s deadman): the driver publishes all three at its update rate, this harness
        spares the 2-core machine the CPU."""
        now = time.time_ns()
        ns_to_stamp(now, js.header.stamp)
        js.position = [float(a) for a in x]
        js.velocity = [float(a) for a in v]
        js.effort = [float(a) for a in newest['f']]  # the force it renders, read back
        pub_js.publish(js)
        if tick[0] % 2 == 0:
            pose.header.stamp = js.header.stamp
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, x)
            pub_pose.publish(pose)
        if tick[0] % 10 == 0:
            pub_clutch.publish(clutch)
        tick[0] += 1

    # at rest at the origin until the bridge answers (its commands are zero without an
    # estimate), then the run
    t_ns = time.monotonic_ns()
    give_up = t_ns + int(30e9)
    while newest['n'] < 20 and not stop.flag and t_ns < give_up:
        executor.spin_once(timeout_sec=0)
        publish((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        t_ns += DT_NS
        sleep_until(t_ns)
    if newest['n'] < 20:
        print('virtual operator: no command from the bridge', file=sys.stderr, flush=True)
        sys.exit(2)
    print('virtual operator running', flush=True)
    n = int(round(args.seconds * 1e3))
    rec = {k: np.zeros(n) for k in ('t', 'x', 'aim', 'v', 'f', 'f_off')}
    t0 = time.monotonic_ns()
    speed = args.aim / args.approach
    for k in range(n):
        if stop.flag:
            n = k
            break
        deadline = t0 + k * DT_NS
        sleep_until(deadline)
        executor.spin_once(timeout_sec=0)
        f = newest['f']
        ts = k * 1e-3
        a = min(1.0, ts / args.approach) * args.aim
        s = speed if ts < args.approach else 0.0
        x, v = hand.step(f, [a * c for c in u], [s * c for c in u])
        publish(x, v)
        fu = sum(p * c for p, c in zip(f, u))
        rec['t'][k] = time.monotonic_ns() * 1e-9
        rec['x'][k], rec['aim'][k], rec['v'][k] = x @ u, a, v @ u
        rec['f'][k] = fu
        rec['f_off'][k] = math.sqrt(max(0.0, sum(p * p for p in f) - fu * fu))
    np.savez(args.out, **{k: a[:n] for k, a in rec.items()}, commands=newest['n'])
    print(f'virtual operator done: {n} ticks, {newest["n"]} commands', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


class _Delay:
    """The offline bench's channel (``DelayedChannel``: newest by send time, held) read as
    "the newest item due by `now` that was not taken yet, or None"."""

    def __init__(self, delay: float, jitter: float, rng: random.Random) -> None:
        from backhoe_dob.core.sim.delayed_teleop import DelayedChannel
        self.channel = DelayedChannel(delay, jitter, 0.0, rng)
        self.sent = 0
        self.taken = -1

    def put(self, now: float, item) -> None:
        self.channel.send(now, (self.sent, item))
        self.sent += 1

    def take(self, now: float):
        """The newest item due by `now`, or None."""
        got = self.channel.receive(now)
        if got is None or got[0] == self.taken:
            return None
        self.taken = got[0]
        return got[1]


def run_contact(args) -> None:
    from geometry_msgs.msg import TwistStamped, WrenchStamped

    from backhoe_dob.nodes.conversions import BASE_FRAME
    from backhoe_dob.nodes.haptic_device import _sleeper
    from backhoe_dob.nodes.ros_util import ns_to_stamp, topic_qos

    rclpy, node, executor = _ros('virtual_contact', args.priority)
    rng = random.Random(args.seed)
    d = args.delay_ms * 1e-3
    inbound, outbound = _Delay(d, args.jitter, rng), _Delay(d, args.jitter, rng)

    def on_twist(msg):
        inbound.put(time.monotonic(), msg.twist.linear.x)
    node.create_subscription(TwistStamped, 'teleop/bucket_twist', on_twist,
                             topic_qos('teleop/bucket_twist', frontend=True))
    pub = node.create_publisher(WrenchStamped, 'bucket_wrench_estimate',
                                topic_qos('bucket_wrench_estimate', writer=True))
    stop = _Stop()
    sleep_until = _sleeper()
    sys.setswitchinterval(2e-4)
    msg = WrenchStamped()
    msg.header.frame_id = BASE_FRAME
    n = int(round(args.seconds * 1e3))
    rec = {k: np.zeros(n) for k in ('t', 'x_b', 'force')}
    x_b, v_b, v_at = 0.0, 0.0, -math.inf
    t0 = time.monotonic_ns()
    print('virtual contact running', flush=True)
    for k in range(n):
        if stop.flag:
            n = k
            break
        sleep_until(t0 + k * DT_NS)
        executor.spin_once(timeout_sec=0)
        now = time.monotonic()
        got = inbound.take(now)
        if got is not None:
            v_b, v_at = got, now
        if now - v_at > TWIST_STALE_S:
            v_b = 0.0
        x_b += v_b * DT_NS * 1e-9
        force = args.stiffness * max(0.0, x_b - args.wall)
        rec['t'][k], rec['x_b'][k], rec['force'][k] = now, x_b, force
        if k % WRENCH_EVERY == 0:
            outbound.put(now, force)
        out = outbound.take(now)
        if out is not None:
            ns_to_stamp(time.time_ns(), msg.header.stamp)
            msg.wrench.force.x = float(out)
            pub.publish(msg)
    np.savez(args.out, **{k: a[:n] for k, a in rec.items()})
    print(f'virtual contact done: {n} ticks', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


#: The bridge as the loop runs it: the forcedimension preset, position-position bilateral
#: teleop (10 bucket m per device m, a 10 ms servo, twists at 500 Hz) and the Touch-like
#: 3 N limit of the offline bench; with the contact's 4,560 N/m at the bucket and
#: ``haptic.scale`` 0.02 the hand feels 912 N/m, the offline bench's contact.
BRIDGE_PARAMS = ('haptic.device:=forcedimension', 'haptic.bilateral:=position',
                 'haptic.bilateral_scale:=10.0', 'haptic.bilateral_position_gain:=100.0',
                 'haptic.bilateral_rate:=500.0', 'haptic.bilateral_max_speed:=2.0',
                 'haptic.max_force:=3.0')
SCALE, BILATERAL_SCALE = 0.02, 10.0
BRIDGE_MODULE = 'backhoe_dob.nodes.haptic_bridge_node'


def priority_allowed() -> int:
    """The SCHED_FIFO priority the loop's processes ask for: 40 where this user may (root,
    as CI runs), else 0 (normal scheduling)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (PermissionError, OSError, AttributeError):
        return 0
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return 40


def run_loop(procs, out_dir: Path, *bridge_params: str, delay_ms: float = 0.0,
             seconds: float = 6.0, priority: int = 0, timeout: float = 60.0):
    """One run on one host: the bridge (``BRIDGE_PARAMS`` + `bridge_params`), the contact
    (`delay_ms` each way), the operator for `seconds`; every process ended; returns
    :func:`figures` of it.  `procs` is a ``test/rosproc.py`` ProcessSet."""
    out_dir.mkdir(parents=True, exist_ok=True)
    args = ['--ros-args', '-p', f'realtime_priority:={priority}']
    for p in (*BRIDGE_PARAMS, *bridge_params):
        args += ['-p', p]
    bridge = procs.start_module(BRIDGE_MODULE, *args)
    contact = operator = None
    try:
        bridge.wait_for_line('haptic bridge ready', stream='any', timeout=timeout)
        contact = procs.start_script(__file__, 'contact', '--seconds', str(seconds + 30),
                                     '--out', str(out_dir / 'contact.npz'),
                                     '--delay-ms', str(delay_ms), '--priority', str(priority))
        contact.wait_for_line('virtual contact running', timeout=timeout)
        operator = procs.start_script(__file__, 'operator', '--seconds', str(seconds),
                                      '--out', str(out_dir / 'operator.npz'),
                                      '--priority', str(priority))
        if operator.wait(timeout=timeout + seconds) != 0:
            raise RuntimeError(f'the virtual operator failed:\n{operator.output()}')
        contact.send_signal(signal.SIGINT)
        contact.wait(timeout=timeout)
    finally:
        for p in (operator, contact, bridge):
            if p is not None:
                p.stop()
    return figures(out_dir / 'operator.npz', out_dir / 'contact.npz', SCALE, BILATERAL_SCALE)


def figures(op_file, contact_file, scale: float = SCALE,
            bilateral_scale: float = BILATERAL_SCALE):
    """The operator's and the contact's series as a ``TeleopRun`` in device units along the
    contact's normal: the remote reaction ``-s F`` at the operator's instants, the bucket at
    ``x_b / c``.  ``observed`` is ``ΔT Σ f_k v_k`` of what the hand was rendered and did,
    ``energy`` the exact ``-Σ f_k Δx_k`` of the held force."""
    from backhoe_dob.core.sim.delayed_teleop import TeleopRun
    op, ct = np.load(op_file), np.load(contact_file)
    t, x, f, v = op['t'], op['x'], op['f'], op['v']
    f_e = -scale * np.interp(t, ct['t'], ct['force'])
    x_s = np.interp(t, ct['t'], ct['x_b']) / bilateral_scale
    dx = np.diff(x, prepend=0.0)
    energy = -np.cumsum(f * dx)
    observed = -np.cumsum(f * v * 1e-3)
    touching = np.nonzero(f_e < 0.0)[0]
    contact_at = float(t[touching[0]] - t[0]) if touching.size else float(t[-1] - t[0])
    return TeleopRun(t=t - t[0], x_m=x, x_ref=op['aim'], v_m=v, f_m=f, f_e=f_e,
                     energy=energy, damping=np.zeros_like(t), x_s=x_s, observed=observed,
                     dissipated=0.0, contact_at=contact_at)


def tail_swing(run, seconds: float = 1.0) -> float:
    """Peak-to-peak of the device's position over the run's last `seconds` [m]: what is
    left of an oscillation (``TeleopRun.decay_time`` asks for 0.5 mm, which a passivity
    controller's ripple over DDS may not meet while the bounce is long gone)."""
    return float(np.ptp(run.x_m[run.t >= run.t[-1] - seconds]))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('role', choices=('operator', 'contact'))
    ap.add_argument('--seconds', type=float, default=4.0)
    ap.add_argument('--out', required=True)
    ap.add_argument('--aim', type=float, default=0.03,
                    help='operator: how far it aims along the bucket forward [device m]')
    ap.add_argument('--approach', type=float, default=0.5)
    ap.add_argument('--stiffness', type=float, default=4560.0,
                    help='contact: soil stiffness at the bucket [N/m]')
    ap.add_argument('--wall', type=float, default=0.2, help='contact: soil face [bucket m]')
    ap.add_argument('--delay-ms', type=float, default=0.0, help='contact: one-way delay')
    ap.add_argument('--jitter', type=float, default=0.1)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--priority', type=int, default=0, help='SCHED_FIFO priority (0: none)')
    args = ap.parse_args(argv)
    (run_operator if args.role == 'operator' else run_contact)(args)


if __name__ == '__main__':
    main()
