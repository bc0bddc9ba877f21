"""Lean executor for the 1 kHz nodes: rclpy's wait set, driven directly.

``rclpy.executors.SingleThreadedExecutor`` rebuilds its wait set, wraps every callback in a
``Task`` coroutine and walks a generator for each callback it runs, which at 1 kHz in Python
costs late cycles and CPU. `LeanExecutor` keeps one ``_rclpy.WaitSet`` per set of entities,
re-adds the handles before each wait (rcl clears the ones that were not ready) and calls the
callbacks directly: about 20 us of overhead per wait for a node with one subscription, its
parameter services and QoS event handlers. ``bench/bench_executor.py`` compares the two; on
the 2-CPU development machine, lockstep ping-pong between two processes ran 2,300 steps/s
lean vs 1,200 single-threaded, at about half the CPU. rclpy's C++
``rclpy.experimental.EventsExecutor`` is the third kind `make_executor` offers (`spin` must
drive it, see `EVENTS_SPIN_SLICE_S`); the three on the four-node graph: docs/realtime.md.

What it dispatches, in this order after each wait: deadline timers (`DeadlineTimer`, a
Python-side deadline on ``CLOCK_MONOTONIC``), rcl timers (``node.create_timer``, any clock;
`create_wall_timer` makes a steady-clock one), subscriptions (normal and ``raw=True``, with or
without ``MessageInfo``), guard conditions, service clients, services (so the node's
parameter services answer ``ros2 param set``), and waitables (QoS event handlers).
Services and QoS events are "cold": while anything else keeps the executor busy they are
waited on at most every `COLD_POLL_S` (10 ms), which cuts a busy wait's cost by half or more.

What it leaves out, on purpose: callback groups (one thread runs everything, so a
mutually-exclusive group changes nothing), ``async def`` callbacks (rejected with a
``TypeError``; use ``executor='single'``), and ``create_task``.

Entities may be created and destroyed from callbacks or while the executor is idle: the node
wakes the executor, which rebuilds its wait set before the next wait. Handles in the wait set
are held "in use", so an entity destroyed from another thread is freed only after the executor
lets it go, never under ``rcl_wait``.

Timer precision (1 kHz, idle development machine, timer alone; ``bench_executor.py`` (c)):
an rcl steady timer fires a median 70 us and p99 90 us after its due time with the kernel's
default 50 us timer slack; with the slack cut to 1 us (`set_timer_slack_ns`, done by default)
a median 20 us and p99 30 us late. A `DeadlineTimer` with ``busy_wait_sec=100e-6`` waits in
the wait set until 100 us before the deadline and spins the rest: p99 under 1 us, for about
8 % of a core more at 1 kHz. On a loaded machine scheduling delays dominate all of these.

Signals: ``rclpy.init`` installs handlers for SIGINT and SIGTERM that shut the context down
and trigger every registered "sigint" guard condition; the executor registers one, so a wait
returns at once, `LeanExecutor.spin_once` raises ``ExternalShutdownException`` and
`LeanExecutor.spin` returns.
"""
from __future__ import annotations

import inspect
import threading
import time
from collections import deque
from typing import Callable

from rclpy.context import Context
from rclpy.event_handler import EventHandler
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.utilities import get_default_context

from .deadline_timer import DeadlineTimer
from .realtime import DEFAULT_TIMER_SLACK_NS, set_timer_slack_ns

__all__ = ['COLD_POLL_S', 'DeadlineTimer', 'LOCAL_POLL_S', 'LeanExecutor',
           'PRIVATE_RCLPY_API']


_WITH_INFO = Subscription.CallbackType.WithMessageInfo

COLD_POLL_S = 0.01
"""While messages or timers keep a `LeanExecutor` busy, its services and QoS events (the
"cold" entities) are waited on at most this often (s); every other wait is on the
subscriptions, timers, guard conditions and clients alone.  Every entity in a wait costs
its attach and detach in ``rmw_wait``: a node's seven parameter and type-description
services and its publishers' and subscriptions' QoS event handlers are most of them, and
with them a wait took 35 us of CPU against 13 us without (one node; 107 against 20 us for
the four nodes of ``composed_node``; ``spin_once(0)``, 2-core development machine, load 8).
A request or an event waits at most this long; an idle executor, with nothing hot for a
whole period, waits on everything at once."""


LOCAL_POLL_S = 0.001
"""While messages posted in-process (`LeanExecutor.post`, nodes/intra_process.py) keep a
`LeanExecutor` busy, it waits (without blocking) on its DDS entities at most this often (s):
a lockstep loop that never leaves the process would otherwise never see a timer or a
message from outside."""
LOCAL_POLL_NS = round(LOCAL_POLL_S * 1e9)


PRIVATE_RCLPY_API: dict[str, tuple[str, ...]] = {
    '_rclpy': ('WaitSet', 'GuardCondition', 'register_sigint_guard_condition',
               'unregister_sigint_guard_condition', 'RCLError'),
    '_rclpy.WaitSet': ('clear_entities', 'add_subscription', 'add_timer', 'add_guard_condition',
                       'add_client', 'add_service', 'add_event', 'wait', 'get_ready_entities',
                       'destroy_when_not_in_use'),
    '_rclpy.GuardCondition': ('trigger_guard_condition', 'pointer'),
    '_rclpy.Subscription': ('take_message', 'pointer'),
    '_rclpy.Timer': ('is_timer_ready', 'call_timer', 'pointer'),
    '_rclpy.Client': ('take_response', 'pointer'),
    '_rclpy.Service': ('service_take_request', 'pointer'),
    '_rclpy.Context': ('ok',),
    'rclpy.subscription.Subscription': ('_callback_type',),
    'rclpy.event_handler.EventHandler': ('_EventHandler__event', '_event_index'),
}
"""Everything `LeanExecutor` uses of rclpy beyond its public Python API, by owner: the
``_rclpy`` extension module (``rclpy.impl.implementation_singleton``), methods of the
extension's entity handles (``node.subscriptions[i].handle`` ...), and private attributes of
rclpy's Python objects (``_event_index``: it adds a QoS event's handle to the wait set itself
and tells the ``EventHandler`` its index, so ``EventHandler.is_ready`` reads the right slot).
``test/nodes/test_runtime.py`` checks that this module uses no more than this and that the
installed (pinned) rclpy has all of it."""


class LeanExecutor:
    """Run the callbacks of rclpy nodes from one thread over a reused ``_rclpy.WaitSet``.

    Parameters
    ----------
    node : rclpy.node.Node, optional
        Node to add (made for one node; more may be added with `add_node`).
    context : rclpy.context.Context, optional
        Defaults to the node's context, else the default context.
    timer_slack_ns : int or None
        Linux timer slack asked for in the spinning thread (`set_timer_slack_ns`); ``None``
        keeps the kernel's.
    cold_poll_sec : float
        Longest time services and QoS events wait while hot entities keep the executor busy
        (`COLD_POLL_S`); 0 waits on every entity every time.

    Notes
    -----
    `spin_once` runs every callback that is ready after one wait (rclpy runs one); a
    subscription gives one message per wait, so a backlog drains in consecutive waits.
    Exceptions raised by callbacks propagate out of `spin_once`, as with rclpy.
    """

    def __init__(self, node: Node | None = None, *, context: Context | None = None,
                 timer_slack_ns: int | None = DEFAULT_TIMER_SLACK_NS,
                 cold_poll_sec: float = COLD_POLL_S) -> None:
        if context is None:
            context = node.context if node is not None else get_default_context()
        self._context = context
        self._ctx_handle = context.handle
        self._nodes: list[Node] = []
        self._lock = threading.Lock()
        self._dirty = True
        self._is_shutdown = False
        self._timer_slack_ns = timer_slack_ns
        self._slack_thread: int | None = None
        if cold_poll_sec < 0:
            raise ValueError(f'cold_poll_sec must be >= 0, got {cold_poll_sec}')
        self._cold_period_ns = round(cold_poll_sec * 1e9)
        self._cold_due_ns = 0  # the first wait is on everything
        with context.handle:
            self._wake_gc = _rclpy.GuardCondition(context.handle)
            self._sigint_gc = _rclpy.GuardCondition(context.handle)
        _rclpy.register_sigint_guard_condition(self._sigint_gc)
        self._sigint_registered = True
        context.on_shutdown(self.wake)
        self._deadlines: list[DeadlineTimer] = []
        self._pending: list = []  # waitable coroutines that awaited something
        self._held: list = []  # handles entered (in use) for the current wait set
        self._ws = None
        self._subs: list = []
        self._timers: list = []
        self._gcs: list = []
        self._clients: list = []
        self._services: list = []
        self._waitables: list = []
        self._events: list = []  # QoS EventHandler waitables, served natively
        self._event_handles: list = []
        self._sub_by_ptr: dict = {}
        self._timer_by_ptr: dict = {}
        self._gc_by_ptr: dict = {}
        self._client_by_ptr: dict = {}
        self._service_by_ptr: dict = {}
        self._local: deque = deque()  # (callback, message) posted in-process
        self._local_due_ns = 0  # when the DDS entities are next polled while it is busy
        self._drain: frozenset = frozenset()  # subscriptions whose every message is taken
        if node is not None:
            self.add_node(node)

    # -- the rclpy executor protocol used by Node -----------------------------------------

    @property
    def context(self) -> Context:
        """Context whose shutdown stops the executor."""
        return self._context

    def add_node(self, node: Node) -> bool:
        """Add `node`; ``False`` if it was already there."""
        if node in self._nodes:
            return False
        self._nodes.append(node)
        node.executor = self  # Node's setter calls add_node again, which returns False
        self.wake()
        return True

    def remove_node(self, node: Node) -> None:
        """Stop serving `node`."""
        if node in self._nodes:
            self._nodes.remove(node)
            self.wake()

    def get_nodes(self) -> list[Node]:
        """Nodes served."""
        return list(self._nodes)

    def wake(self) -> None:
        """Rebuild the wait set before the next wait (the node calls this on entity changes).

        Safe from any thread and from callbacks. When the executor is idle the held handles
        are let go at once, so destroyed entities are freed now.
        """
        self._dirty = True
        if self._lock.acquire(blocking=False):
            try:
                self._release()
            finally:
                self._lock.release()
        else:
            try:
                self._wake_gc.trigger_guard_condition()
            except InvalidHandle:
                pass

    def create_deadline_timer(self, period_sec: float, callback: Callable[[], None], *,
                              busy_wait_sec: float = 0.0) -> DeadlineTimer:
        """Add a `DeadlineTimer` (lean executor only).

        Parameters
        ----------
        period_sec : float
            Period (s).
        callback : callable
            Called with no argument at each deadline.
        busy_wait_sec : float
            Spin this long before each deadline instead of waiting (s); 0 waits all the way.
        """
        timer = DeadlineTimer(round(period_sec * 1e9), callback,
                              busy_wait_ns=round(busy_wait_sec * 1e9))
        self._deadlines.append(timer)
        self.wake()
        return timer

    def destroy_deadline_timer(self, timer: DeadlineTimer) -> None:
        """Remove a timer made by `create_deadline_timer`."""
        if timer in self._deadlines:
            self._deadlines.remove(timer)

    def post(self, callback: Callable, msg) -> None:
        """Call ``callback(msg)`` from the spinning thread, before the next wait; posts run in
        order (the in-process delivery of nodes/intra_process.py)."""
        self._local.append((callback, msg))
        if self._slack_thread != threading.get_ident():
            self.wake()  # posted from outside the spinning thread: end its wait

    def drain_subscriptions(self, subscriptions) -> None:
        """Take every message waiting on these subscriptions after a wait, not one (their
        DDS copies of in-process messages, mostly dropped, must not pile up)."""
        self._drain = frozenset(sub.handle.pointer for sub in subscriptions)

    # -- spinning -------------------------------------------------------------------------

    def spin(self) -> None:
        """Run callbacks until the context shuts down or `shutdown` is called."""
        try:
            while not self._is_shutdown:
                self.spin_once()
        except ExternalShutdownException:
            pass

    def spin_once(self, timeout_sec: float | None = None) -> int:
        """Wait once for work, then run every ready callback.

        Parameters
        ----------
        timeout_sec : float or None
            Longest wait (s); ``None`` or negative waits until something is ready, 0 polls.
            A deadline timer shortens the wait, and the call may return early with nothing done.

        Returns
        -------
        int
            Number of callbacks run.

        Raises
        ------
        rclpy.executors.ExternalShutdownException
            The context was shut down (SIGINT, SIGTERM, ``rclpy.shutdown``).
        """
        if self._slack_thread != threading.get_ident():
            self._slack_thread = threading.get_ident()
            set_timer_slack_ns(self._timer_slack_ns)
        if not self._ok():
            raise ExternalShutdownException()
        with self._lock:
            if self._is_shutdown:
                self._release()
                return 0
            if self._dirty:
                self._rebuild()
            if timeout_sec is None or timeout_sec < 0:
                timeout_ns = -1
            else:
                timeout_ns = int(timeout_sec * 1e9)
            if self._local:
                if time.monotonic_ns() < self._local_due_ns:
                    return self._run_local()
                # busy in-process: a look at DDS, then on with the queue
                count = self._wait_and_dispatch(0)
                return count if self._is_shutdown else count + self._run_local()
            return self._wait_and_dispatch(timeout_ns)

    def _wait_and_dispatch(self, timeout_ns: int) -> int:
        """The wait of `spin_once` (its lock held) and the callbacks it made ready."""
        deadlines = self._deadlines
        if deadlines:
            now = time.monotonic_ns()
            for tmr in deadlines:
                if not tmr.canceled:
                    left = tmr.next_ns - tmr.busy_wait_ns - now
                    if left < 0:
                        left = 0
                    if timeout_ns < 0 or left < timeout_ns:
                        timeout_ns = left
        ws = self._ws
        if self._cold_period_ns:
            start = time.monotonic_ns()
            left = self._cold_due_ns - start
            if left > 0:
                # the hot wait: subscriptions, timers, guard conditions, clients
                hot_ns = left if timeout_ns < 0 or left < timeout_ns else timeout_ns
                self._wait(ws, hot_ns, cold=False)
                if self._is_shutdown:
                    self._release()
                    return 0
                count = self._dispatch(ws, cold=False)
                now = time.monotonic_ns()
                if count or hot_ns == timeout_ns or self._dirty or now < self._cold_due_ns:
                    return count  # work done, the caller's wait over, or woken early
                # nothing came before the services and events were due: wait for
                # everything for the rest of the caller's time
                if timeout_ns >= 0:
                    timeout_ns = max(0, timeout_ns - (now - start))
        self._wait(ws, timeout_ns, cold=True)
        if self._is_shutdown:
            self._release()
            return 0
        self._cold_due_ns = time.monotonic_ns() + self._cold_period_ns
        return self._dispatch(ws, cold=True)

    def _wait(self, ws, timeout_ns: int, cold: bool) -> None:
        """One ``rcl_wait`` on the hot entities, and on the cold ones if `cold`."""
        ws.clear_entities()
        for handle in self._subs:
            ws.add_subscription(handle)
        for handle in self._timers:
            ws.add_timer(handle)
        for handle in self._gcs:
            ws.add_guard_condition(handle)
        for handle in self._clients:
            ws.add_client(handle)
        for waitable in self._waitables:
            waitable.add_to_wait_set(ws)
        if cold:
            for handle in self._services:
                ws.add_service(handle)
            for handle in self._event_handles:
                ws.add_event(handle)
        try:
            ws.wait(timeout_ns)
            self._local_due_ns = time.monotonic_ns() + LOCAL_POLL_NS
        except _rclpy.RCLError:
            if not self._ok():  # shut down between the check in spin_once and the wait
                raise ExternalShutdownException() from None
            raise
        if not self._ok():
            raise ExternalShutdownException()

    def _dispatch(self, ws, cold: bool = True) -> int:
        # A callback may shut the context down (a plant with exit_when_done ends a composed
        # run); the callbacks after it must not run, or they publish into a dead context.
        ctx_ok = self._ctx_handle.ok
        count = 0
        if self._deadlines:
            now = time.monotonic_ns()
            for tmr in self._deadlines:
                if tmr.canceled or now < tmr.next_ns - tmr.busy_wait_ns:
                    continue
                due = tmr.next_ns
                while now < due:
                    now = time.monotonic_ns()
                tmr.lateness_ns = now - due
                due += tmr.period_ns
                if due <= now:
                    skipped = (now - due) // tmr.period_ns + 1
                    tmr.missed += skipped
                    due += skipped * tmr.period_ns
                tmr.next_ns = due
                tmr.calls += 1
                tmr.callback()
                count += 1
                if not ctx_ok():
                    raise ExternalShutdownException()
                now = time.monotonic_ns()
        if self._timers:
            for ptr in ws.get_ready_entities('timer'):
                entry = self._timer_by_ptr.get(ptr)
                if entry is None or (self._dirty and not _usable(entry[0])):
                    continue
                handle = entry[0]
                # rcl reports a timer cancelled during the wait as ready; re-check
                if handle.is_timer_ready():
                    handle.call_timer()
                    entry[1].callback()
                    count += 1
                    if not ctx_ok():
                        raise ExternalShutdownException()
        if self._subs:
            for ptr in ws.get_ready_entities('subscription'):
                entry = self._sub_by_ptr.get(ptr)
                if entry is None or (self._dirty and not _usable(entry[0])):
                    continue
                handle, sub = entry
                taken = handle.take_message(sub.msg_type, sub.raw)
                while taken is not None:
                    if sub._callback_type is _WITH_INFO:
                        sub.callback(taken[0], taken[1])
                    else:
                        sub.callback(taken[0])
                    count += 1
                    if not ctx_ok():
                        raise ExternalShutdownException()
                    taken = (handle.take_message(sub.msg_type, sub.raw)
                             if ptr in self._drain else None)
        if len(self._gcs) > 2:
            for ptr in ws.get_ready_entities('guard_condition'):
                entry = self._gc_by_ptr.get(ptr)
                if entry is None or entry[1] is None or (self._dirty and not _usable(entry[0])):
                    continue  # unknown, or the executor's own wake-up guard
                if entry[1].callback is not None:
                    entry[1].callback()
                    count += 1
        if self._clients:
            for handle, client in self._ready(ws, 'client', self._client_by_ptr):
                header, response = handle.take_response(client.srv_type.Response)
                if header is None:
                    continue
                try:
                    future = client.get_pending_request(header.request_id.sequence_number)
                except KeyError:
                    continue  # cancelled
                future.set_result(response)
                count += 1
        if cold and self._services:
            for handle, srv in self._ready(ws, 'service', self._service_by_ptr):
                request, header = handle.service_take_request(srv.srv_type.Request)
                if header is None:
                    continue
                response = srv.callback(request, srv.srv_type.Response())
                srv.send_response(response, header)
                count += 1
        # QoS events are rare: they are looked at in the waits for the cold entities (or,
        # with every wait a cold one, when a wait brought nothing else: a ready event keeps
        # every wait returning at once; saves ~1 us per event per cycle)
        if cold and self._events and (count == 0 or self._cold_period_ns):
            for waitable in self._events:
                if waitable.is_ready(ws):
                    self._run_coroutine(waitable.execute(waitable.take_data()))
                    count += 1
        if self._waitables:
            for waitable in self._waitables:
                if waitable.is_ready(ws):
                    self._run_coroutine(waitable.execute(waitable.take_data()))
                    count += 1
        if self._pending:
            pending, self._pending = self._pending, []
            for coro in pending:
                self._run_coroutine(coro)
        return count

    def _ready(self, ws, kind: str, by_ptr: dict):
        """The (handle, entity) of each `kind` the wait set reports ready that is known and,
        after a change of entities, still usable (the cold clients and services; the hot
        kinds do the same inline)."""
        for ptr in ws.get_ready_entities(kind):
            entry = by_ptr.get(ptr)
            if entry is not None and not (self._dirty and not _usable(entry[0])):
                yield entry

    def _run_local(self) -> int:
        """Run the posts queued so far (those they post run at the next call)."""
        ctx_ok = self._ctx_handle.ok
        local = self._local
        n = len(local)
        for _ in range(n):
            callback, msg = local.popleft()
            callback(msg)
            if not ctx_ok():
                raise ExternalShutdownException()
        return n

    def _ok(self) -> bool:
        # Context.ok() takes a lock and enters the handle; the handle's own ok() is enough
        try:
            return self._ctx_handle.ok()
        except InvalidHandle:
            return False

    def _run_coroutine(self, coro) -> None:
        try:
            coro.send(None)
        except StopIteration:
            return
        self._pending.append(coro)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop spinning and let go of every handle; the executor cannot spin again.

        ``timeout_sec`` is accepted for rclpy compatibility and ignored. Returns ``True``.
        """
        self._is_shutdown = True
        for node in list(self._nodes):
            self._nodes.remove(node)
            if node.executor is self:
                node.executor = None
        self._deadlines = []
        self._local.clear()
        self.wake()  # the handles let go now, or by the spinning thread once it wakes
        self._unregister_sigint()
        return True

    def __enter__(self) -> LeanExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    def __del__(self) -> None:
        try:
            self._unregister_sigint()
        except Exception:  # interpreter teardown: nothing sensible left to do
            pass

    # -- wait set bookkeeping (called with the lock held) --------------------------------

    def _unregister_sigint(self) -> None:
        if self._sigint_registered:
            self._sigint_registered = False
            try:
                _rclpy.unregister_sigint_guard_condition(self._sigint_gc)
            except (ValueError, InvalidHandle):
                pass

    def _hold(self, handle) -> bool:
        try:
            handle.__enter__()
        except InvalidHandle:
            return False
        self._held.append(handle)
        return True

    def _release(self) -> None:
        held, self._held = self._held, []
        for handle in held:
            handle.__exit__(None, None, None)
        if self._ws is not None:
            self._ws.destroy_when_not_in_use()
            self._ws = None
        self._subs = []
        self._timers = []
        self._gcs = []
        self._clients = []
        self._services = []
        self._waitables = []
        self._events = []
        self._event_handles = []
        self._dirty = True

    def _rebuild(self) -> None:
        self._release()
        self._dirty = False
        subs, timers, clients, services, waitables, events = {}, {}, {}, {}, [], []
        gcs = {self._wake_gc.pointer: (self._wake_gc, None),
               self._sigint_gc.pointer: (self._sigint_gc, None)}
        n_events = 0
        for node in self._nodes:
            for sub in node.subscriptions:
                _check_plain(sub.callback, sub.topic_name)
                if self._hold(sub.handle):
                    subs[sub.handle.pointer] = (sub.handle, sub)
            for tmr in node.timers:
                _check_plain(tmr.callback, 'a timer')
                if self._hold(tmr.handle):
                    timers[tmr.handle.pointer] = (tmr.handle, tmr)
            for gc in node.guards:
                if self._hold(gc.handle):
                    gcs[gc.handle.pointer] = (gc.handle, gc)
            for cli in node.clients:
                if self._hold(cli.handle):
                    clients[cli.handle.pointer] = (cli.handle, cli)
            for srv in node.services:
                _check_plain(srv.callback, srv.srv_name)
                if self._hold(srv.handle):
                    services[srv.handle.pointer] = (srv.handle, srv)
            for waitable in node.waitables:
                try:
                    waitable.__enter__()
                except InvalidHandle:
                    continue
                self._held.append(waitable)
                counts = waitable.get_num_entities()
                event = getattr(waitable, '_EventHandler__event', None)
                if isinstance(waitable, EventHandler) and event is not None:
                    waitable._event_index = len(events)  # rcl numbers events in add order
                    events.append((waitable, event))
                else:
                    waitables.append(waitable)
                if (counts.num_subscriptions or counts.num_guard_conditions
                        or counts.num_timers or counts.num_clients or counts.num_services):
                    raise TypeError(f'{type(waitable).__name__}: the lean executor serves '
                                    "waitables of events only; use executor='single'")
                n_events += counts.num_events
        if not self._hold(self._context.handle):
            raise ExternalShutdownException()
        try:
            self._ws = _rclpy.WaitSet(len(subs), len(gcs), len(timers), len(clients),
                                      len(services), n_events, self._context.handle)
        except _rclpy.RCLError:
            if not self._context.ok():  # shut down by a signal since spin_once checked
                raise ExternalShutdownException() from None
            raise
        self._sub_by_ptr, self._timer_by_ptr, self._gc_by_ptr = subs, timers, gcs
        self._client_by_ptr, self._service_by_ptr = clients, services
        self._subs = [e[0] for e in subs.values()]
        self._timers = [e[0] for e in timers.values()]
        self._gcs = [e[0] for e in gcs.values()]
        self._clients = [e[0] for e in clients.values()]
        self._services = [e[0] for e in services.values()]
        self._waitables = waitables
        self._events = [e[0] for e in events]
        self._event_handles = [e[1] for e in events]


def _usable(handle) -> bool:
    """``False`` if the entity was destroyed (only checked after a wake during dispatch)."""
    try:
        handle.__enter__()
    except InvalidHandle:
        return False
    handle.__exit__(None, None, None)
    return True


def _check_plain(callback, what: str) -> None:
    if inspect.iscoroutinefunction(callback):
        raise TypeError(f'the lean executor runs plain callbacks only; {what} has an async '
                        "callback (use executor='single')")
