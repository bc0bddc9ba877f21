"""Real-time settings of a node's process, as ros2_control's controller manager applies
them: SCHED_FIFO priority, CPU affinity and locked memory for every thread (the parameters
``realtime_priority``, ``cpu_affinity`` and ``lock_memory``, docs/realtime.md), and the
Linux timer slack of the spinning thread.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass
import os
import sys

from rclpy.node import Node

__all__ = ['DEFAULT_TIMER_SLACK_NS', 'RealtimeSettings', 'apply_node_realtime',
           'apply_realtime', 'leave_start_idle', 'set_timer_slack_ns']


DEFAULT_TIMER_SLACK_NS = 1_000
"""Timer slack the executors ask for (ns): 1 us instead of Linux's default 50 us."""


_PR_SET_TIMERSLACK = 29


def set_timer_slack_ns(slack_ns: int | None) -> bool:
    """Set the Linux timer slack of the calling thread.

    The kernel may delay the end of any timed wait by up to the slack (50 us by default) to
    merge wake-ups; at 1 kHz that is 5 % of a period. Only the calling thread changes.

    Parameters
    ----------
    slack_ns : int or None
        Slack in nanoseconds (>= 1); ``None`` leaves it alone.

    Returns
    -------
    bool
        ``True`` if the slack was set.
    """
    if slack_ns is None or not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(max(1, int(slack_ns))), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


@dataclass(frozen=True)
class RealtimeSettings:
    """Real-time scheduling of a node's process (the parameters ``realtime_priority``,
    ``cpu_affinity`` and ``lock_memory``), as ros2_control's controller manager applies them.

    Attributes
    ----------
    priority : int
        SCHED_FIFO priority 1-99 of every thread of the process; 0 leaves the scheduler alone.
    cpus : tuple of int
        CPUs the threads may run on; empty = all.
    lock_memory : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault in a cycle.
    """

    priority: int = 0
    cpus: tuple[int, ...] = ()
    lock_memory: bool = False

    @classmethod
    def of_node(cls, node: Node) -> RealtimeSettings:
        """The settings a node declares (defaults for a node that declares none)."""
        def get(name, default):
            return (node.get_parameter(name).value if node.has_parameter(name) else None
                    ) or default
        return cls(int(get('realtime_priority', 0)), tuple(int(c) for c in
                   get('cpu_affinity', ())), bool(get('lock_memory', False)))

    @classmethod
    def strongest(cls, settings) -> RealtimeSettings:
        """One process for several nodes (composed): the highest priority, the union of the
        CPU sets (empty, i.e. all, if any node asks for all), memory locked if any asks."""
        settings = list(settings) or [cls()]
        cpus = () if any(not s.cpus for s in settings) else tuple(sorted(
            {c for s in settings for c in s.cpus}))
        return cls(max(s.priority for s in settings), cpus,
                   any(s.lock_memory for s in settings))

    @property
    def requested(self) -> bool:
        return bool(self.priority or self.cpus or self.lock_memory)


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        return [0]


def _per_thread(call, tid: int, *args) -> None:
    try:
        call(tid, *args)
    except ProcessLookupError:
        pass  # the thread ended since we listed it


_MCL_CURRENT, _MCL_FUTURE = 1, 2


def apply_realtime(settings: RealtimeSettings) -> tuple[list[str], list[str]]:
    """Apply `settings` to every thread of this process (the executor's and the DDS
    middleware's: rclpy's messages arrive through Fast DDS's own threads, which would
    otherwise wait behind any busy process); threads started later inherit them.

    Returns
    -------
    (done, problems) : two lists of str
        What was applied, and one line for each thing that was not (not permitted, no such
        CPU): the caller warns once and carries on, as ros2_control does.
    """
    done: list[str] = []
    problems: list[str] = []
    threads = _threads()
    if settings.cpus:
        try:
            for tid in threads:
                _per_thread(os.sched_setaffinity, tid, settings.cpus)
            done.append(f'CPUs {list(settings.cpus)}')
        except (OSError, ValueError) as exc:
            problems.append(f'cannot pin to CPUs {list(settings.cpus)}: '
                            f'{getattr(exc, "strerror", None) or exc}')
    if settings.priority:
        try:
            param = os.sched_param(settings.priority)
            for tid in threads:
                _per_thread(os.sched_setscheduler, tid, os.SCHED_FIFO, param)
            done.append(f'SCHED_FIFO priority {settings.priority} on {len(threads)} threads')
        except (OSError, AttributeError) as exc:
            problems.append(f'cannot use SCHED_FIFO priority {settings.priority} '
                            f'({getattr(exc, "strerror", None) or exc}; needs CAP_SYS_NICE '
                            'or an rtprio limit, see docs/realtime.md): normal scheduling')
    if settings.lock_memory:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            done.append('memory locked')
        except (OSError, AttributeError) as exc:
            problems.append(f'cannot lock memory ({getattr(exc, "strerror", None) or exc}; '
                            'needs CAP_IPC_LOCK or a memlock limit)')
    return done, problems


def leave_start_idle() -> int:
    """Back to normal scheduling (SCHED_OTHER) for every thread of a process that started
    in SCHED_IDLE (`backhoe_dob.nodes.entry.start_idle`: a node ``backhoe-dob run``
    restarted), before it spins; the DDS threads made meanwhile inherited SCHED_IDLE.
    Returns how many threads were switched (0 for a process that did not start idle)."""
    from . import entry
    if not entry.STARTED_IDLE:
        return 0
    n = 0
    for tid in _threads():
        try:
            if os.sched_getscheduler(tid) == os.SCHED_IDLE:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                n += 1
        except ProcessLookupError:
            pass  # the thread ended since we listed it
    entry.STARTED_IDLE = False
    return n


def apply_node_realtime(node: Node, settings: RealtimeSettings | None = None) -> None:
    """`apply_realtime` with the node's parameters, logged in one line (a warning if
    anything was refused)."""
    settings = RealtimeSettings.of_node(node) if settings is None else settings
    if not settings.requested:
        return
    done, problems = apply_realtime(settings)
    if problems:
        node.get_logger().warning('real-time scheduling: ' + '; '.join(problems)
                                  + (f' (applied: {", ".join(done)})' if done else ''))
    else:
        node.get_logger().info('real-time scheduling: ' + ', '.join(done))
