"""Adversarial JointState messages against a live observer_node and a live realtime plant.

``test/nodes/test_bad_input.py`` does this for the controller; here the other two nodes that
read JointState.  Hypothesis draws batches of bad messages (NaN, ±Inf, huge values, empty or
mismatched arrays, duplicated, missing, reordered or unknown names, stamps in the past, the
future, zero, bursts) that are sent between good ones; after each batch the node must be
alive and everything it published finite (and, for the plant, within the actuator limits:
it clips and counts ``commands_saturated``).  Afterwards good input alone must be served as
before, and the rejections must show on ``diagnostics``.
"""
from __future__ import annotations

import math
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from . import NAMES, decode_states, fault_client, ros_procs  # noqa: F401

pytestmark = [pytest.mark.ros,
              pytest.mark.filterwarnings('ignore::RuntimeWarning')]

Q0 = np.array([0.5, -1.25, -0.8])
HANG = 60.0  # s: deadline of every wait on a condition; it only bounds a hang
NAN, INF = float('nan'), float('inf')
VALUES = st.one_of(
    st.floats(-1e3, 1e3),
    st.sampled_from([NAN, INF, -INF, 1e308, -1e308, 1e200, -1e200, 5e-324, 0.0]),
    st.floats(allow_nan=True, allow_infinity=True))
NAME_KINDS = ('ok', 'reordered', 'duplicated', 'missing', 'unknown', 'extra', 'empty')


@st.composite
def bad_message(draw, stamps: tuple[str, ...]):
    """A recipe for one bad JointState (made concrete when sent)."""
    kind = draw(st.sampled_from(NAME_KINDS))
    names = {'ok': NAMES, 'reordered': draw(st.permutations(NAMES)),
             'duplicated': ['boom', 'boom', 'bucket'], 'missing': ['boom', 'stick'],
             'unknown': ['boom', 'stick', 'shovel'], 'extra': NAMES + ['swing'],
             'empty': []}[kind]
    fields = {}
    for field in ('position', 'velocity', 'effort'):
        size = draw(st.one_of(st.just(len(names)), st.integers(0, 5)))
        fields[field] = draw(st.lists(VALUES, min_size=size, max_size=size))
    return {'names': list(names), 'fields': fields, 'stamp': draw(st.sampled_from(stamps)),
            'burst': draw(st.sampled_from([1, 1, 1, 30])), 'after': draw(st.booleans())}


def joint_state(names, stamp_ns, **fields):
    from sensor_msgs.msg import JointState

    m = JointState()
    m.name = list(names)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    for k, v in fields.items():
        setattr(m, k, [float(x) for x in v])
    return m


def _wait_quiet(client, rows, quiet: float) -> None:
    """Serve callbacks until `rows` has not grown for `quiet` seconds (the node under test
    has worked through its input)."""
    state = {'n': -1, 'since': 0.0}

    def settled() -> bool:
        now = time.monotonic()
        if len(rows) != state['n']:
            state['n'], state['since'] = len(rows), now
        return now - state['since'] >= quiet
    assert client.spin_until(settled, HANG), 'never quiet'


def _counts(client, node):
    st_ = client.latest(node)
    return {k: int(v) for k, v in st_.values.items() if v.isdigit()} if st_ else {}


# -- observer ----------------------------------------------------------------------------
def test_observer_survives_bad_states_publishes_only_finite_estimates_and_recovers(
        ros_procs, fault_client):
    from sensor_msgs.msg import JointState

    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.build import make_nominal_model
    from backhoe_dob.nodes.ros_util import STATE_QOS, publisher_qos

    gravity = make_nominal_model(load_config()).gravity(Q0)
    proc = ros_procs.start_module('backhoe_dob.nodes.observer_node', name='observer')
    fault_client.watch_diagnostics()
    # a deep reader history: a busy test process must not drop estimates it then misses
    est = fault_client.record(JointState, 'disturbance_estimate', publisher_qos(STATE_QOS))
    pub = fault_client.node.create_publisher(JointState, 'joint_states', STATE_QOS)
    assert fault_client.spin_until(lambda: pub.get_subscription_count() > 0, HANG), \
        ros_procs.output()
    fault_client.wait_matched(HANG)  # our reader matched with the observer's writer too
    clock = {'t': 1_000_000_000}

    def good(count=1, pause=0.0):
        # at rest at Q0 with the gravity torque applied: no disturbance, estimate -> 0
        for _ in range(count):
            clock['t'] += 1_000_000
            pub.publish(joint_state(NAMES, clock['t'], position=Q0, velocity=[0.0] * 3,
                                    effort=gravity))
            if pause:
                fault_client.spin_for(pause)

    # the very first state a fresh observer sees is absurd: it must not lock it out
    pub.publish(joint_state(NAMES, clock['t'], position=Q0, velocity=[1e200, 0.0, 0.0],
                            effort=gravity))
    # (good states until 40 estimates came back: our reader may match the observer's
    # writer a little after the observer matched ours)
    assert fault_client.spin_until(lambda: good(1) or len(est) >= 40, HANG), \
        'locked out by one bad state'

    stamp_of = {'next': lambda t: t + 1_000_000, 'same': lambda t: t,
                'past': lambda t: t - 500_000_000, 'zero': lambda t: 0,
                'near_future': lambda t: t + 900_000_000,
                'far_future': lambda t: t + 10**12, 'max': lambda t: (2**31 - 1) * 10**9}
    checked = [0]

    def check_output():
        assert proc.returncode is None, proc.output()
        if len(est) > checked[0]:
            _, arr = decode_states(est[checked[0]:])
            checked[0] = len(est)
            assert np.all(np.isfinite(arr.effort)), arr.effort

    @settings(max_examples=80, deadline=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(st.lists(bad_message(tuple(stamp_of)), min_size=1, max_size=5))
    def batch(msgs):
        good(2)
        for m in msgs:
            msg = joint_state(m['names'], stamp_of[m['stamp']](clock['t']), **m['fields'])
            for _ in range(m['burst']):
                pub.publish(msg)
            if m['after']:
                good(1)
        good(2)
        fault_client.spin_for(0.01)
        check_output()
    batch()

    # good input alone: after a pause (a future stamp that got in goes stale: 0.1 s without
    # an accepted state) every state is answered with its own stamp again, and the estimate
    # is the true disturbance: zero.  The pause starts once the observer is quiet, i.e. has
    # worked through everything sent.
    _wait_quiet(fault_client, est, 0.3)
    n0 = len(est)
    first = clock['t'] + 1_000_000
    good(300, pause=0.001)
    last = clock['t']

    def last_answered() -> bool:
        return len(est) > n0 and last in decode_states(est[n0:])[1].stamp_ns
    assert fault_client.spin_until(last_answered, HANG), 'the last good state is unanswered'
    check_output()
    _, arr = decode_states(est[n0:])
    answered = set(arr.stamp_ns[arr.stamp_ns >= first].tolist())
    assert len(answered) >= 0.95 * 300, len(answered)
    np.testing.assert_allclose(arr.effort[-1], 0.0, atol=1.0)
    # counters that include every estimate we received
    n_est = len(est)
    fault_client.wait_status('observer_node',
                             lambda s: s.count('estimates_published') >= n_est * 0.99,
                             timeout=HANG, after=time.monotonic())
    counts = _counts(fault_client, 'observer_node')
    print(f'observer: {len(est)} estimates, all finite; {len(answered)}/300 good states '
          f'answered after the fuzz; final estimate {np.round(arr.effort[-1], 4).tolist()} N m;'
          f' diagnostics {counts}')
    assert counts['states_rejected'] > 50, counts
    assert counts['estimates_published'] >= len(est) * 0.99, (counts, len(est))
    assert proc.returncode is None


# -- plant -------------------------------------------------------------------------------
def test_realtime_plant_survives_bad_commands_clips_to_its_limits_and_recovers(
        ros_procs, fault_client):
    """The test is the plant's controller: it answers every state with a CTC hold at Q0 and
    mixes bad effort_command messages in; the plant's joint_states must stay finite and its
    applied torque (joint_states.effort) within the limits."""
    from sensor_msgs.msg import JointState

    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.build import make_controller, make_true_model
    from backhoe_dob.nodes.ros_util import (COMMAND_QOS, STATE_QOS, joint_state_to_arrays,
                                            stamp_to_ns)

    cfg = load_config()
    limit = make_true_model(cfg).effort_limit
    ctl = make_controller(cfg)
    # a long command timeout: this test process is the plant's controller, and a busy
    # machine delaying it must not put the plant into hydraulic hold (holds are tested
    # elsewhere)
    proc = ros_procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', '-p',
                                  'mode:=realtime', '-p', 'dt:=0.002', '-p', 'duration:=600.0',
                                  '-p', 'command_timeout:=1.0', name='plant')
    fault_client.watch_diagnostics()
    states = fault_client.record(JointState, 'joint_states', STATE_QOS)
    pub = fault_client.node.create_publisher(JointState, 'effort_command', COMMAND_QOS)
    pending: list = []
    seen = {'stamps': [], 'answered': 0, 'mute': False}
    zero = np.zeros(3)

    stamp_of = {'current': lambda s: s[-1], 'previous': lambda s: s[max(0, len(s) - 5)],
                'next': lambda s: s[-1] + 2_000_000, 'zero': lambda s: 0,
                'far_future': lambda s: s[-1] + 10**12, 'max': lambda s: (2**31 - 1) * 10**9}

    def on_state(msg):
        q, v = joint_state_to_arrays(msg, NAMES, ('position', 'velocity'))
        stamp = stamp_to_ns(msg.header.stamp)
        seen['stamps'].append(stamp)
        if seen['mute']:
            return
        tau = ctl.update(q, v, Q0, zero, zero, None)
        good = joint_state(NAMES, stamp, effort=tau)
        bad = pending[:]
        pending.clear()
        for m in bad:
            if not m['after']:
                _send(m, stamp)
        pub.publish(good)
        seen['answered'] += 1
        for m in bad:
            if m['after']:
                _send(m, stamp)

    def _send(m, stamp):
        msg = joint_state(m['names'], stamp_of[m['stamp']](seen['stamps']), **m['fields'])
        for _ in range(m['burst']):
            pub.publish(msg)

    fault_client.node.create_subscription(JointState, 'joint_states', on_state, STATE_QOS)
    fault_client.wait_matched(HANG)
    assert fault_client.spin_until(lambda: seen['answered'] > 500, HANG), ros_procs.output()
    checked = [0]

    def check_output():
        assert proc.returncode is None, proc.output()
        _, arr = decode_states(states[checked[0]:])
        checked[0] = len(states)
        assert np.all(np.isfinite(arr.position)) and np.all(np.isfinite(arr.velocity))
        assert np.all(np.abs(arr.effort) <= limit), np.abs(arr.effort).max(axis=0)
        return arr

    @settings(max_examples=60, deadline=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(st.lists(bad_message(tuple(stamp_of)), min_size=1, max_size=4),
           st.lists(st.sampled_from([1e4, -1e4, 1e308, -1e308, 5e3]), min_size=3,
                    max_size=3))
    def batch(msgs, huge):
        # plus, every time, one finite command far beyond the limits, for the current state
        msgs = msgs + [{'names': NAMES, 'fields': {'effort': huge}, 'stamp': 'current',
                        'burst': 1, 'after': True}]
        pending.extend(msgs)
        fault_client.spin_until(lambda: not pending, HANG)
        fault_client.spin_for(0.01)
        check_output()
    batch()
    # a clipped command is applied: one far beyond the limits for the current state, with
    # nothing else sent until the next state (a good command for the same or a later state
    # sent before the plant's next tick would replace it), tried until one state carries
    # exactly the limits as its applied torque; each try drives the arm at its limits for
    # only a tick or two
    huge = limit * np.array([10.0, -10.0, 10.0])

    def clipped(since: int) -> bool:
        if len(states) <= since:
            return False
        _, arr = decode_states(states[since:])
        return bool(np.any(np.all(np.abs(arr.effort) == limit, axis=1)))

    end = time.monotonic() + HANG
    while True:
        n_states, n_seen = len(states), len(seen['stamps'])
        seen['mute'] = True
        pub.publish(joint_state(NAMES, seen['stamps'][-1], effort=huge))
        # mute until the plant published a state after it, then answer as usual again
        assert fault_client.spin_until(lambda: len(seen['stamps']) > n_seen, HANG)
        seen['mute'] = False
        fault_client.spin_for(0.02)
        if clipped(n_states):
            break
        assert time.monotonic() < end, 'no clipped command reached the plant'
    # stale commands are refused: one for a stamp the plant never published, and one for a
    # state older than the one the plant last got a command for
    stale0 = fault_client.wait_status('plant_node', lambda s: True, after=time.monotonic(),
                                      timeout=HANG).count('commands_stale')
    pub.publish(joint_state(NAMES, seen['stamps'][-1] + 1, effort=zero))
    pub.publish(joint_state(NAMES, seen['stamps'][-1] - 2_000_000, effort=zero))
    fault_client.wait_status('plant_node', lambda s: s.count('commands_stale') >= stale0 + 2,
                             timeout=HANG)

    # good commands alone: the plant takes every one (none refused, clipped or stale),
    # steps on them without a hold, and settles at Q0.  `before` is the second status
    # after the last bad command was sent: published when the plant had taken them all.
    now = time.monotonic()
    first = fault_client.wait_status('plant_node', lambda s: True, after=now, timeout=HANG)
    before = fault_client.wait_status('plant_node', lambda s: True, after=first.wall,
                                      timeout=HANG)
    after = fault_client.wait_status(
        'plant_node', lambda s: s.count('commands_accepted') - before.count(
            'commands_accepted') >= 1000, after=before.wall, timeout=HANG)
    arr = check_output()
    counts = {k: int(v) for k, v in after.values.items() if v.isdigit()}
    cycles = (after.stamp_ns - before.stamp_ns) / 2_000_000
    print(f'plant: {len(states)} states, all finite, |tau| <= limits {limit.tolist()}; '
          f'diagnostics {counts}; settled at {np.round(arr.position[-1], 4).tolist()}')
    assert counts['commands_rejected'] > 20, counts
    assert counts['commands_saturated'] >= 30, counts  # one per example, unless a burst
    # overflowed the plant's queue (keep last 10)
    assert counts['commands_stale'] >= 2, counts
    for key in ('commands_rejected', 'commands_saturated', 'commands_stale'):
        assert after.count(key) == before.count(key), (key, before.values, after.values)
    # stepping on the good commands, never holding (the timeout is a second)
    assert after.count('cycles_held') == before.count('cycles_held'), counts
    assert cycles >= 1000, cycles
    assert 'hold' not in after.message
    np.testing.assert_allclose(arr.position[-1], Q0, atol=0.02)
    assert math.isfinite(float(np.abs(arr.velocity[-1]).max()))
