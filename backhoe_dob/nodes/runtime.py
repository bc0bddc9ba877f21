"""How a node is spun: `spin` and `make_executor` over the three executors the suite can
run on — `~.lean_executor.LeanExecutor` (the default: rclpy's wait set driven directly),
rclpy's ``SingleThreadedExecutor`` and its ``rclpy.experimental.EventsExecutor`` (compared
on the four-node graph in docs/realtime.md) — and `create_wall_timer`, a steady-clock timer
for every kind.  The process's real-time settings are applied first (`.realtime`).
"""
from __future__ import annotations

from typing import Callable, Literal

from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.task import Future
from rclpy.timer import Timer

from .lean_executor import LeanExecutor
from .realtime import (DEFAULT_TIMER_SLACK_NS, apply_node_realtime, leave_start_idle,
                       set_timer_slack_ns)

__all__ = ['EVENTS_SPIN_SLICE_S', 'ExecutorKind', 'create_wall_timer', 'make_executor', 'spin']


ExecutorKind = Literal['lean', 'single', 'events']


def create_wall_timer(
    node: Node, period_sec: float, callback: Callable[[], None], *, autostart: bool = True
) -> Timer:
    """Create an rcl timer on the steady (wall) clock, ignoring ``use_sim_time``.

    Works with both executors. Missed periods are skipped, the grid stays fixed (rcl).

    Parameters
    ----------
    node : rclpy.node.Node
        Owner of the timer.
    period_sec : float
        Period in seconds.
    callback : callable
        Called with no argument.
    autostart : bool
        Start now; otherwise call ``timer.reset()``.
    """
    return node.create_timer(
        period_sec, callback, clock=Clock(clock_type=ClockType.STEADY_TIME),
        autostart=autostart)


EVENTS_SPIN_SLICE_S = 1.0
"""`spin` drives an ``EventsExecutor`` in waits of at most this long (s): never its ``spin()``
or ``spin_once()`` without a timeout.

The pinned rclpy wheel (manylinux_2_28, glibc 2.28: no ``pthread_cond_clockwait``) builds
its ``EventsQueue::Run()`` wait, ``condition_variable::wait_until(steady_clock::time_point
::max())``, as libstdc++'s fallback that converts the steady deadline to ``system_clock``:
the sum overflows to a negative ``timespec``, ``pthread_cond_timedwait`` returns ``EINVAL``
at once (before it unlocks the mutex), libstdc++ sees ``steady_clock::now() < max`` and
waits again. So ``spin()``, and ``spin_once()`` without a timeout, spin at 100 % CPU in
user space and never let go of the events queue's mutex: Fast DDS's listener threads block
on it when they queue a new message (and with them that port's receive thread, discovery
included), timers cannot queue their calls, and the SIGINT handler's ``Stop`` blocks too: a
deadlock, not just a busy wait. A finite deadline converts without overflow and sleeps."""


def make_executor(node: Node, executor: ExecutorKind = 'lean', *,
                  timer_slack_ns: int | None = DEFAULT_TIMER_SLACK_NS):
    """Make an executor serving `node`.

    Parameters
    ----------
    node : rclpy.node.Node
        Node to serve.
    executor : {'lean', 'single', 'events'}
        `LeanExecutor`, or for comparison rclpy's ``SingleThreadedExecutor`` or its
        ``rclpy.experimental.EventsExecutor`` (C++, callbacks from rmw's listener callbacks).
    timer_slack_ns : int or None
        Timer slack for the spinning thread, applied to every kind (`set_timer_slack_ns`;
        threads the executor starts later inherit it).

    Returns
    -------
    LeanExecutor, rclpy.executors.SingleThreadedExecutor or EventsExecutor
        All offer ``spin()``, ``spin_once(timeout_sec)`` and ``shutdown()``. Drive an
        ``EventsExecutor`` with `spin`, ``spin_once(timeout_sec)`` or
        ``spin_until_future_complete(future, timeout_sec)``: its own ``spin()`` and
        ``spin_once()`` without a timeout deadlock on the pinned rclpy (`EVENTS_SPIN_SLICE_S`).
    """
    if executor == 'lean':
        return LeanExecutor(node, timer_slack_ns=timer_slack_ns)
    if executor not in ('single', 'events'):
        raise ValueError(f"executor must be 'lean', 'single' or 'events', got {executor!r}")
    set_timer_slack_ns(timer_slack_ns)
    if executor == 'single':
        exe = SingleThreadedExecutor(context=node.context)
    else:
        from rclpy.experimental import EventsExecutor
        exe = EventsExecutor(context=node.context)
    exe.add_node(node)
    return exe


def spin(node: Node, *, executor: ExecutorKind = 'lean',
         timer_slack_ns: int | None = DEFAULT_TIMER_SLACK_NS) -> None:
    """Spin `node` until its context shuts down (SIGINT, SIGTERM, ``rclpy.shutdown``).

    Leaves a restarted node's start-up SCHED_IDLE (`leave_start_idle`) and applies the
    node's real-time parameters first (`apply_node_realtime`). Returns normally
    on shutdown, for every executor kind (see `make_executor`); an ``EventsExecutor`` is
    spun in slices of `EVENTS_SPIN_SLICE_S`, never without a timeout.
    """
    n = leave_start_idle()
    if n:
        node.get_logger().info(f'start-up in SCHED_IDLE over: normal scheduling on {n} '
                               'threads')
    apply_node_realtime(node)
    exe = make_executor(node, executor, timer_slack_ns=timer_slack_ns)
    try:
        if executor == 'events':
            # the pinned binding's spin() takes no timeout; spin_until_future_complete of a
            # future that never completes is its spin(timeout) (not stopped by callbacks) and
            # raises ExternalShutdownException once the context is down
            never = Future()
            while node.context.ok():
                exe.spin_until_future_complete(never, timeout_sec=EVENTS_SPIN_SLICE_S)
        else:
            exe.spin()
    except ExternalShutdownException:
        pass
    except _rclpy.RCLError:
        # SingleThreadedExecutor builds a wait set after its ok() check; a signal in between
        # makes rcl refuse the shut-down context
        if node.context.ok():
            raise
    finally:
        exe.shutdown()
