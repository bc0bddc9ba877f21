"""LeanExecutor over real rclpy and Fast DDS: ping-pong between processes, parameter services,
timers, guard conditions, and signals.

Run as a script, this file is the peer process: ``python test_runtime.py pong --executor lean``.
"""
from __future__ import annotations

import argparse
from pathlib import Path
import signal
import sys
import threading
import time

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
if __name__ == '__main__':
    sys.path.insert(0, str(REPO_ROOT))

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from backhoe_dob.nodes.ros_util import (  # noqa: E402
    arrays_to_joint_state, COMMAND_QOS, joint_state_to_arrays, run_node, STATE_QOS, stamp_to_ns)
from backhoe_dob.nodes.runtime import (create_wall_timer, ExternalShutdownException, make_executor)
from backhoe_dob.nodes.lean_executor import LeanExecutor

JOINTS = ['swing', 'boom', 'arm']
PEER = Path(__file__).resolve()

pytestmark = pytest.mark.ros


# -- peer process ------------------------------------------------------------------------

class PongNode(Node):
    """Answers each ``ping`` JointState with a ``pong`` of the same stamp, effort = gain * q."""

    def __init__(self) -> None:
        super().__init__('pong')
        self.gain = self.declare_parameter(
            'gain', 2.0, ParameterDescriptor(description='effort = gain * position')).value
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self._out = JointState()
        self._pub = self.create_publisher(JointState, 'pong', COMMAND_QOS)
        self.create_subscription(JointState, 'ping', self._on_ping, STATE_QOS)
        self._ticks = 0
        create_wall_timer(self, 0.001, self._on_tick)
        print('ready', flush=True)

    def _on_ping(self, msg: JointState) -> None:
        (q,) = joint_state_to_arrays(msg, JOINTS, ('position',))
        self._pub.publish(arrays_to_joint_state(
            JOINTS, stamp_to_ns(msg.header.stamp), position=q, effort=self.gain * q,
            msg=self._out))

    def _on_tick(self) -> None:
        self._ticks += 1
        if self._ticks == 100:
            print('ticks 100', flush=True)

    def _validate(self, params) -> SetParametersResult:
        for p in params:
            if p.name == 'gain' and not p.value > 0.0:
                return SetParametersResult(successful=False, reason='gain must be positive')
        return SetParametersResult(successful=True)

    def _apply(self, params) -> None:
        for p in params:
            if p.name == 'gain':
                self.gain = p.value
                print(f'gain={p.value}', flush=True)


def _peer_main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('role', choices=['pong'])
    parser.add_argument('--executor', choices=['lean', 'single', 'events'], default='lean')
    opts, ros_args = parser.parse_known_args(argv)
    run_node(PongNode, ros_args, executor=opts.executor)


# -- fixtures ----------------------------------------------------------------------------

@pytest.fixture
def context():
    """A private, initialised rclpy context on a fresh domain."""
    from rosproc import allocate_domain_id

    ctx = Context()
    rclpy.init(context=ctx, domain_id=allocate_domain_id())
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def node(context):
    n = Node('runtime_test', context=context)
    try:
        yield n
    finally:
        n.destroy_node()


def _start_pong(ros_procs, executor: str = 'lean'):
    proc = ros_procs.start_script(PEER, 'pong', '--executor', executor, name=f'pong-{executor}')
    proc.wait_for_line("^ready$", timeout=60.0)
    return proc


def _ping_pong(node: Node, exe, steps: int, *, timeout: float = 60.0) -> tuple[list, float]:
    """Lockstep: send state k, wait for the answer stamped k, repeat. Returns answers, steps/s."""
    answers: dict[int, JointState] = {}
    pub = node.create_publisher(JointState, 'ping', STATE_QOS)
    node.create_subscription(
        JointState, 'pong', lambda m: answers.setdefault(stamp_to_ns(m.header.stamp), m),
        COMMAND_QOS)
    end = time.monotonic() + timeout
    while pub.get_subscription_count() < 1:
        exe.spin_once(timeout_sec=0.05)
        assert time.monotonic() < end, 'pong never subscribed'
    out = JointState()
    start = None
    for k in range(1, steps + 1):
        stamp_ns = k * 1_000_000
        q = np.array([0.1, 0.2, 0.3]) * k
        sent = 0.0
        while stamp_ns not in answers:
            now = time.monotonic()
            assert now < end, f'no answer to step {k}'
            if now - sent > 0.1:  # first send, or resend while discovery completes
                pub.publish(arrays_to_joint_state(JOINTS, stamp_ns, position=q, msg=out))
                sent = now
            exe.spin_once(timeout_sec=0.1)
        if k == 1:
            start = time.perf_counter()
    rate = (steps - 1) / (time.perf_counter() - start)
    return [answers[k * 1_000_000] for k in range(1, steps + 1)], rate


# -- tests -------------------------------------------------------------------------------

@pytest.mark.parametrize('peer_executor', ['lean', 'single', 'events'])
def test_lean_executor_ping_pongs_with_another_process(ros_procs, ros_client, peer_executor):
    _start_pong(ros_procs, peer_executor)
    node = Node('ping', context=ros_client.context)
    exe = LeanExecutor(node)
    try:
        answers, rate = _ping_pong(node, exe, 300)
    finally:
        exe.shutdown()
        node.destroy_node()
    for k, msg in enumerate(answers, start=1):
        q, tau = joint_state_to_arrays(msg, JOINTS, ('position', 'effort'))
        np.testing.assert_allclose(q, np.array([0.1, 0.2, 0.3]) * k, rtol=0, atol=1e-12)
        np.testing.assert_allclose(tau, 2.0 * q, rtol=0, atol=1e-12)
    # (the rate is bench/bench_executor.py's figure, not an assertion)
    print(f'lockstep lean <-> {peer_executor}: {rate:.0f} steps/s')


def test_parameter_set_through_service_while_lean_executor_spins(ros_procs, ros_client):
    pong = _start_pong(ros_procs, 'lean')
    results = ros_client.set_parameters('/pong', {'gain': 3.5})
    assert [r.successful for r in results] == [True], ros_procs.output()
    pong.wait_for_line(r'^gain=3\.5$')
    assert ros_client.get_parameters('/pong', ['gain']) == [3.5]
    rejected = ros_client.set_parameters('/pong', {'gain': -1.0})
    assert not rejected[0].successful and 'positive' in rejected[0].reason
    assert ros_client.get_parameters('/pong', ['gain']) == [3.5]
    # the control path still answers after the service traffic
    node = Node('ping', context=ros_client.context)
    exe = LeanExecutor(node)
    try:
        answers, _ = _ping_pong(node, exe, 5)
    finally:
        exe.shutdown()
        node.destroy_node()
    (tau,) = joint_state_to_arrays(answers[-1], JOINTS, ('effort',))
    np.testing.assert_allclose(tau, 3.5 * np.array([0.5, 1.0, 1.5]), rtol=1e-12)


def test_wall_timer_fires_at_its_rate_in_lean_executor(node):
    ticks: list[int] = []
    create_wall_timer(node, 0.001, lambda: ticks.append(time.monotonic_ns()))
    exe = LeanExecutor(node)
    start = time.monotonic_ns()
    end = time.monotonic() + 60.0
    while len(ticks) < 100 and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.1)
    elapsed = time.monotonic_ns() - start
    exe.shutdown()
    # it fires, and never faster than its period (a loaded machine may skip slots)
    assert len(ticks) >= 100
    assert len(ticks) <= elapsed // 1_000_000 + 2
    assert np.all(np.diff(ticks) > 0)


def test_deadline_timer_keeps_its_grid_and_counts_missed_slots(node):
    calls: list[int] = []
    exe = LeanExecutor(node)
    timer = exe.create_deadline_timer(0.002, lambda: calls.append(time.monotonic_ns()),
                                      busy_wait_sec=100e-6)
    first_due = timer.next_ns
    end = time.monotonic() + 60.0
    while len(calls) + timer.missed < 150 and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.1)
    # every slot is either served or counted missed, and none is served early or twice
    slots = (time.monotonic_ns() - first_due) // timer.period_ns + 1
    assert 150 <= len(calls) + timer.missed <= slots
    assert calls[0] >= first_due and np.all(np.diff(calls) > 0)
    # (how late the calls come is bench/bench_executor.py's figure: ~2 us with the busy
    # wait on an idle machine)
    calls_before, missed_before = len(calls), timer.missed
    time.sleep(0.011)  # five slots go by unserved
    exe.spin_once(timeout_sec=0.0)
    assert timer.missed - missed_before >= 4
    assert len(calls) == calls_before + 1
    timer.cancel()
    assert exe.spin_once(timeout_sec=0.01) == 0
    exe.shutdown()


def test_guard_condition_triggered_from_another_thread_wakes_lean_executor(node):
    fired = threading.Event()
    gc = node.create_guard_condition(fired.set)
    exe = LeanExecutor(node)
    threading.Timer(0.05, gc.trigger).start()
    start = time.monotonic()
    while not fired.is_set() and time.monotonic() - start < 60.0:
        exe.spin_once(timeout_sec=10.0)
    exe.shutdown()
    assert fired.is_set()


def test_spin_once_times_out_with_nothing_to_do(node):
    exe = LeanExecutor(node)
    start = time.monotonic()
    assert exe.spin_once(timeout_sec=0.05) == 0
    assert 0.04 < time.monotonic() - start < 30.0  # (the upper bound only catches a hang)
    exe.shutdown()


def test_lean_executor_serves_raw_and_message_info_subscriptions(node):
    got: dict[str, list] = {'plain': [], 'raw': [], 'info': []}
    node.create_subscription(String, 'chat', lambda m: got['plain'].append(m.data), 10)
    node.create_subscription(String, 'chat', lambda m: got['raw'].append(m), 10, raw=True)
    node.create_subscription(String, 'chat', lambda m, info: got['info'].append(info), 10)
    pub = node.create_publisher(String, 'chat', 10)
    exe = LeanExecutor(node)
    end = time.monotonic() + 60.0
    sent = 0
    while min(len(v) for v in got.values()) < 3 and time.monotonic() < end:
        if sent < 3 and pub.get_subscription_count() >= 3:
            pub.publish(String(data=f'hello {sent}'))
            sent += 1
        exe.spin_once(timeout_sec=0.05)
    exe.shutdown()
    assert got['plain'] == ['hello 0', 'hello 1', 'hello 2']
    assert all(isinstance(m, bytes) and b'hello' in m for m in got['raw'])
    assert all(info['source_timestamp'] > 0 for info in got['info'])


def test_entities_created_and_destroyed_in_callbacks_take_effect(node):
    got: list[str] = []
    subs = []
    pub = node.create_publisher(String, 'late', 10)

    def make_subscription():
        if not subs:
            subs.append(node.create_subscription(String, 'late', lambda m: got.append(m.data),
                                                 10))

    timer = node.create_timer(0.01, make_subscription)
    exe = LeanExecutor(node)
    end = time.monotonic() + 60.0
    while pub.get_subscription_count() < 1 and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
    node.destroy_timer(timer)
    pub.publish(String(data='one'))
    while not got and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
    assert got == ['one']
    node.destroy_subscription(subs[0])
    pub.publish(String(data='two'))
    for _ in range(5):
        exe.spin_once(timeout_sec=0.02)
    exe.shutdown()
    assert got == ['one']


def test_lean_executor_serves_clients_and_services_of_its_node(node):
    from rcl_interfaces.srv import GetParameters

    node.declare_parameter('answer', 42)
    client = node.create_client(GetParameters, 'runtime_test/get_parameters')
    exe = LeanExecutor(node)
    end = time.monotonic() + 60.0
    while not client.service_is_ready() and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
    future = client.call_async(GetParameters.Request(names=['answer']))
    while not future.done() and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
    exe.shutdown()
    assert future.done()
    assert future.result().values[0].integer_value == 42


def test_a_busy_lean_executor_waits_on_services_and_events_only_every_cold_period(node):
    """While a 1 kHz timer keeps it busy, most waits leave out the node's services and QoS
    events (each costs its attach and detach in rmw_wait); those are waited on at least every
    COLD_POLL_S, so a parameter request is still answered, and every timer call is made."""
    from rcl_interfaces.srv import GetParameters

    from backhoe_dob.nodes.lean_executor import COLD_POLL_S

    node.declare_parameter('answer', 42)
    ticks: list[int] = []
    create_wall_timer(node, 0.001, lambda: ticks.append(1))
    client = node.create_client(GetParameters, 'runtime_test/get_parameters')
    exe = LeanExecutor(node)
    waits = {True: 0, False: 0}
    wait = exe._wait

    def counted(ws, timeout_ns, cold):
        waits[cold] += 1
        wait(ws, timeout_ns, cold)
    exe._wait = counted
    end = time.monotonic() + 60.0
    while not client.service_is_ready() and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
    ticks.clear()
    waits.update({True: 0, False: 0})
    start = time.monotonic()
    future = client.call_async(GetParameters.Request(names=['answer']))
    while time.monotonic() - start < 0.5:
        exe.spin_once(timeout_sec=0.05)
    elapsed = time.monotonic() - start
    exe.shutdown()
    assert future.done() and future.result().values[0].integer_value == 42
    assert len(ticks) >= 100  # the timer ran (a loaded machine skips some of its slots)
    # one wait on everything per period at most (and the first), the rest on the hot set
    assert 1 <= waits[True] <= elapsed / COLD_POLL_S + 2, waits
    assert waits[False] > 2 * waits[True], waits


def test_an_idle_lean_executor_waits_on_everything_at_once(node):
    """Nothing hot for a whole cold period: the next wait is on every entity, so a service
    request reaches an idle node without a poll."""
    from backhoe_dob.nodes.lean_executor import COLD_POLL_S

    exe = LeanExecutor(node)
    waits: list[tuple[int, bool]] = []
    wait = exe._wait

    def counted(ws, timeout_ns, cold):
        waits.append((timeout_ns, cold))
        wait(ws, timeout_ns, cold)
    exe._wait = counted
    assert exe.spin_once(timeout_sec=0.0) == 0  # the first wait: everything
    assert exe.spin_once(timeout_sec=1.0) == 0  # hot until the period ends, then everything
    exe.shutdown()
    assert waits[0] == (0, True)
    assert waits[1][1] is False and waits[1][0] <= COLD_POLL_S * 1e9
    assert waits[2][1] is True and waits[2][0] > 0.9e9 - COLD_POLL_S * 1e9


def test_lean_executor_delivers_qos_events(node):
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    events = []
    node.create_subscription(
        String, 'mismatch', lambda m: None,
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
        event_callbacks=SubscriptionEventCallbacks(incompatible_qos=events.append))
    node.create_publisher(String, 'mismatch',
                          QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    exe = LeanExecutor(node)
    end = time.monotonic() + 60.0
    while not events and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
    exe.shutdown()
    assert events and events[0].total_count >= 1


def test_lean_executor_rejects_async_callbacks(node):
    async def callback(msg):
        pass

    node.create_subscription(String, 'chat', callback, 10)
    exe = LeanExecutor(node)
    with pytest.raises(TypeError, match='async'):
        exe.spin_once(timeout_sec=0.0)
    exe.shutdown()


def test_make_executor_offers_lean_single_threaded_and_events(node):
    from rclpy.executors import SingleThreadedExecutor

    lean = make_executor(node, 'lean')
    assert isinstance(lean, LeanExecutor) and node.executor is lean
    lean.shutdown()
    single = make_executor(node, 'single')
    assert isinstance(single, SingleThreadedExecutor)
    single.shutdown()
    events = make_executor(node, 'events')
    assert type(events).__name__ == 'EventsExecutor' and node in events.get_nodes()
    events.shutdown()
    with pytest.raises(ValueError, match='events'):
        make_executor(node, 'multi')


def test_spin_under_the_events_executor_sleeps_and_stops_at_shutdown(context, node):
    """The pinned rclpy's ``EventsExecutor.spin()`` (no timeout) busy-waits for ever and
    ignores shutdown (runtime.EVENTS_SPIN_SLICE_S says why); `spin` drives it in finite
    waits: an idle node costs no CPU, a timer fires, and rclpy.shutdown ends it."""
    from backhoe_dob.nodes.runtime import spin

    ticks = []
    create_wall_timer(node, 0.01, lambda: ticks.append(1))
    thread = threading.Thread(target=spin, args=(node,), kwargs={'executor': 'events'},
                              daemon=True)  # a regression must fail, not hang pytest
    thread.start()
    try:
        time.sleep(0.3)  # started, entities registered
        clock = time.pthread_getcpuclockid(thread.ident)
        cpu0, ticks0, wall0 = time.clock_gettime(clock), len(ticks), time.monotonic()
        time.sleep(1.0)
        cpu = time.clock_gettime(clock) - cpu0
        rate = (len(ticks) - ticks0) / (time.monotonic() - wall0)
    finally:
        rclpy.shutdown(context=context)
        thread.join(10.0)
    assert not thread.is_alive(), 'spin did not return at shutdown'
    # a 100 Hz timer costs a few ms a second; the busy wait took the whole core it got
    assert cpu < 0.1, f'{cpu:.3f} s CPU in 1 s'
    assert rate > 50, f'{rate:.0f} timer calls/s'


def test_lean_executor_uses_no_private_rclpy_api_beyond_its_list():
    """lean_executor.PRIVATE_RCLPY_API is the whole private surface of the lean executor's module: a
    new use must be listed (and so checked by the next test), a listed one no longer used must
    go."""
    import inspect
    import re

    from backhoe_dob.nodes.lean_executor import PRIVATE_RCLPY_API as api

    src = inspect.getsource(inspect.getmodule(LeanExecutor))
    # the code, without the list and its docstring
    src = re.sub(r'PRIVATE_RCLPY_API: .*?\n}\n""".*?"""\n', '', src, count=1, flags=re.S)
    assert 'PRIVATE_RCLPY_API: ' not in src
    assert set(re.findall(r'\b_rclpy\.(\w+)', src)) == set(api['_rclpy'])
    private = {a for _, a in re.findall(r'\b(?!self\b)([a-z_]\w*)\.(_[a-z]\w*)', src)}
    private |= set(re.findall(r"'(_[A-Z]\w*__\w+)'", src))  # getattr of a mangled name
    assert private == {name for owner, names in api.items() if owner.startswith('rclpy.')
                       for name in names}
    for owner, names in api.items():
        for name in names:
            assert re.search(rf'\b{name}\b', src), f'{owner}.{name} is listed but not used'


def test_the_private_rclpy_api_lean_executor_uses_exists_on_the_installed_rclpy(node):
    """Each piece of lean_executor.PRIVATE_RCLPY_API on the pinned rclpy, called as LeanExecutor
    calls it (an rclpy upgrade that drops or changes one fails here by name)."""
    from importlib.metadata import version
    from rcl_interfaces.srv import GetParameters
    from rclpy.event_handler import EventHandler, SubscriptionEventCallbacks
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.subscription import Subscription

    from backhoe_dob.nodes.lean_executor import PRIVATE_RCLPY_API as api

    pinned = f'rclpy {version("ros-rclpy")}'
    for owner, names in api.items():
        if owner == '_rclpy':
            holder = _rclpy
        elif owner.startswith('_rclpy.'):
            holder = getattr(_rclpy, owner.split('.', 1)[1])
        else:
            continue  # attributes of instances: below
        for name in names:
            assert hasattr(holder, name), f'{owner}.{name} is gone in {pinned}'
    ctx = node.context.handle
    plain = node.create_subscription(
        String, 'surface', lambda m: None, 10,
        event_callbacks=SubscriptionEventCallbacks(incompatible_qos=lambda e: None))
    with_info = node.create_subscription(String, 'surface', lambda m, info: None, 10)
    timer = node.create_timer(3600.0, lambda: None)
    client = node.create_client(GetParameters, 'surface/get_parameters')
    service = node.create_service(GetParameters, 'surface/get_parameters', lambda q, r: r)
    assert plain._callback_type is Subscription.CallbackType.MessageOnly
    assert with_info._callback_type is Subscription.CallbackType.WithMessageInfo
    # nothing is pending: each take returns what LeanExecutor tests for "nothing"
    assert plain.handle.take_message(String, False) is None
    assert with_info.handle.take_message(String, True) is None
    assert timer.handle.is_timer_ready() is False
    assert client.handle.take_response(GetParameters.Response)[0] is None
    assert service.handle.service_take_request(GetParameters.Request)[1] is None
    assert ctx.ok() is True
    handlers = [w for w in node.waitables if isinstance(w, EventHandler)]
    assert handlers, 'no QoS event handler on the subscription'
    wake = _rclpy.GuardCondition(ctx)
    _rclpy.register_sigint_guard_condition(wake)
    _rclpy.unregister_sigint_guard_condition(wake)
    ws = _rclpy.WaitSet(2, 1, 1, 1, 1, len(handlers), ctx)
    ws.clear_entities()
    ws.add_subscription(plain.handle)
    ws.add_subscription(with_info.handle)
    ws.add_timer(timer.handle)
    ws.add_guard_condition(wake)
    ws.add_client(client.handle)
    ws.add_service(service.handle)
    for index, handler in enumerate(handlers):
        # rcl numbers events in add order: the index LeanExecutor gives the handler
        assert ws.add_event(handler._EventHandler__event) == index
        handler._event_index = index
    wake.trigger_guard_condition()
    ws.wait(1_000_000_000)
    assert ws.get_ready_entities('guard_condition') == [wake.pointer]
    for kind in ('subscription', 'timer', 'client', 'service'):
        assert ws.get_ready_entities(kind) == [], kind
    assert not any(handler.is_ready(ws) for handler in handlers)
    assert isinstance(plain.handle.pointer, int) and isinstance(timer.handle.pointer, int)
    ws.destroy_when_not_in_use()
    wake.destroy_when_not_in_use()


def test_shutdown_of_context_stops_spin_in_another_thread(context, node):
    exe = LeanExecutor(node)
    thread = threading.Thread(target=exe.spin)
    thread.start()
    time.sleep(0.1)
    rclpy.shutdown(context=context)
    thread.join(60.0)
    assert not thread.is_alive()
    with pytest.raises(ExternalShutdownException):
        exe.spin_once(timeout_sec=0.0)


@pytest.mark.parametrize('executor', ['lean', 'single', 'events'])
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT], ids=['SIGTERM', 'SIGINT'])
def test_signal_stops_a_spinning_node_with_exit_0(ros_procs, executor, sig):
    pong = _start_pong(ros_procs, executor)
    pong.wait_for_line('^ticks 100$')  # spinning, timers firing
    pong.send_signal(sig)
    assert pong.wait(timeout=60.0) == 0, pong.output()
    assert 'Traceback' not in pong.stderr(), pong.output()


if __name__ == '__main__':
    _peer_main(sys.argv[1:])
