"""A second JointTrajectory sent mid-run over real Fast DDS to the lockstep graph.

The running dig cycle is taken over by a script's trajectory (zero stamp: start now;
positions only) without a step in the commanded torque: the bound tested is that the
change of effort_command from the period before the takeover to the takeover's own period
is within twice the largest one-period change the running cycle itself caused in the
second before (the controller's response to its own reference; a takeover period is then
one more such period: it measured 0.96-1.0 of that largest once, 0.3-0.5 in others, so
"within it" alone would fail on a cycle whose torque rate is rising), while a step takeover (the
reference jumping to the new first point) would change the torque by about K_p·M·Δq,
hundreds of times more.  The takeover's period is the controller's ``reference_start``
on diagnostics.  A trajectory that starts far from the running reference
is refused first, with the reason on the log and the count on diagnostics (sent on
``/controller_node/joint_trajectory``, JTC's own topic, volatile).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

pytestmark = pytest.mark.ros

NODES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
HANG = 120.0
DURATION = 6.0
T_REFUSED = 1.5   # s of sim time: the far trajectory is sent once commands reach this
T_TAKEOVER = 2.0  # ... and the second trajectory here
OFFSET = np.array([0.03, -0.03, 0.03])  # rad: the new pose off the cycle's


def _counts(msgs, node='controller_node'):
    for m in reversed(msgs):
        for st in m.status:
            if st.name.endswith(node):
                return {kv.key: kv.value for kv in st.values}
    return {}


def test_a_trajectory_sent_mid_run_takes_over_without_a_torque_step(ros_procs, ros_client):
    from builtin_interfaces.msg import Duration
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from backhoe_dob.core.build import make_reference
    from backhoe_dob.core.config import load_config
    from backhoe_dob.nodes.ros_util import COMMAND_QOS, STATE_QOS, TRAJECTORY_QOS

    cfg = load_config()
    table = make_reference(cfg)
    sampler = table.sampler()
    names = list(table.joint_names)
    args = ('--ros-args', '-p', f'duration:={DURATION}')
    procs = {n: ros_procs.start_module(f'backhoe_dob.nodes.{n}', *args, name=n)
             for n in NODES}
    cmds: list[tuple[int, np.ndarray]] = []
    states: list[tuple[int, np.ndarray]] = []
    diags: list = []

    def stamp(m):
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

    ros_client.node.create_subscription(
        JointState, 'effort_command', lambda m: cmds.append((stamp(m), np.array(m.effort))),
        COMMAND_QOS)
    ros_client.node.create_subscription(
        JointState, 'joint_states', lambda m: states.append((stamp(m), np.array(m.position))),
        STATE_QOS)
    ros_client.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 50)
    pub = ros_client.node.create_publisher(JointTrajectory, 'reference_trajectory',
                                           TRAJECTORY_QOS)
    # and joint_trajectory_controller's topic, with rclcpp's default QoS (volatile)
    jtc = ros_client.node.create_publisher(JointTrajectory, '/controller_node/joint_trajectory',
                                           10)
    # the order is shuffled: joints are matched by name
    order = [2, 0, 1]

    def send(points, to=pub):
        msg = JointTrajectory()  # header.stamp zero: start now
        msg.joint_names = [names[i] for i in order]
        for t, q in points:
            p = JointTrajectoryPoint()
            p.positions = [float(x) for x in np.asarray(q)[order]]
            p.time_from_start = Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9)))
            msg.points.append(p)
        to.publish(msg)

    assert ros_client.spin_until(lambda: pub.get_subscription_count() >= 1
                                 and jtc.get_subscription_count() >= 1, HANG)
    last = lambda: cmds[-1][0] * 1e-9 if cmds else -1.0  # noqa: E731
    assert ros_client.spin_until(lambda: last() >= T_REFUSED, HANG), last()
    far = sampler.evaluate(last())[0] + np.array([0.5, 0.0, 0.0])
    send([(0.0, far), (1.0, far)], to=jtc)
    # the refusal as the controller logs it, at once: its diagnostics come once a second of
    # wall time, which a fast lockstep run had turned into 2.5 s of sim time, so the
    # takeover was sent at the run's last step and the arm had no time to reach its goal
    assert ros_client.spin_until(lambda: 'rejected reference_trajectory' in
                                 procs['controller_node'].output(), HANG)
    # 0.5 rad from the reference when sent; the running one moved on a little meanwhile
    assert 'rejected reference_trajectory: starts 0.' in procs['controller_node'].output()
    assert 'from the running reference at boom (start_tolerance 0.1 rad)' in \
        procs['controller_node'].output()

    assert ros_client.spin_until(lambda: last() >= T_TAKEOVER, HANG), last()
    sent_at = last()
    cmds_sent_ns = cmds[-1][0]
    goal = sampler.evaluate(sent_at + 0.6)[0] + OFFSET
    send([(0.6, goal), (1.2, goal)])
    assert ros_client.spin_until(lambda: int(_counts(diags).get('references_accepted', 0))
                                 >= 2, HANG)
    assert ros_client.spin_until(lambda: last() >= DURATION - 0.01, HANG), last()
    for p in procs.values():
        assert p.returncode is None, p.output()[-2000:]

    t = np.array([s for s, _ in cmds]) * 1e-9
    tau = np.array([e for _, e in cmds])
    keep = np.concatenate([[True], np.diff(t) > 0])  # a re-sent state's command counts once
    t, tau = t[keep], tau[keep]
    assert np.all(np.diff(t) > 0)
    step = np.abs(np.diff(tau, axis=0))  # the change from one period to the next
    ts = t[1:]
    # the takeover: the state the trajectory started at ("now" when it arrived)
    start = float(_counts(diags)['reference_start'])
    # in whole nanoseconds: the stamp in seconds times 1e-9 can round above the same stamp
    # printed as a decimal (4.4990000000000006 against 4.499 once)
    # (and within 1.5 s of sim time: 0.54 s once, of a lockstep run several times faster
    # than real time, where a few tens of ms of delivery are that much)
    assert cmds_sent_ns <= round(start * 1e9) < cmds_sent_ns + 1_500_000_000, (sent_at, start)
    k = int(np.flatnonzero(np.isclose(ts, start, atol=1e-7))[0])
    at = step[k]
    before = step[(ts >= start - 1.0) & (ts < start)].max(axis=0)
    # what a step takeover would have caused: K_p times the mass matrix times the distance
    # of the new first point from the running reference
    from backhoe_dob.core.build import make_nominal_model
    model = make_nominal_model(cfg)
    q_now = sampler.evaluate(start)[0]
    jump = np.abs(model.mass_matrix(q_now) @ (cfg.kp * (goal - q_now)))
    print(f'one-period torque change [N m]: largest of the cycle in the second before '
          f'{np.round(before, 3).tolist()}, at the takeover {np.round(at, 3).tolist()}, '
          f'largest in the 0.7 s after {np.round(step[k:k + 700].max(axis=0), 3).tolist()}; '
          f'a step takeover ~ {np.round(jump, 0).tolist()}')
    assert np.all(at <= 2.0 * before), (at, before)
    # and a step takeover would have been seen: 100x what the takeover did.  (Not 100x the
    # second before: when the send lands later in the cycle on a loaded machine that second
    # can hold the soil's entry, 26 N m in one period on the boom once)
    assert np.all(jump > 100 * at), (jump, at)
    # and the arm went where the new trajectory said
    st = {s: q for s, q in states}
    # (its last point is 1.2 s after its start, which is when it arrived: up to 0.5 s of
    # lockstep sim time after it was sent on a loaded machine)
    final = st[max(s for s in st if s * 1e-9 <= start + 1.25)]
    assert np.all(np.abs(final - goal) < 0.01), (final, goal)
