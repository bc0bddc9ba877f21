"""`DeadlineTimer`: a periodic deadline on ``CLOCK_MONOTONIC`` that a `LeanExecutor` serves
(``LeanExecutor.create_deadline_timer``; its wait is shortened to the deadline, the rest spun).
"""
from __future__ import annotations

import time
from typing import Callable

__all__ = ['DeadlineTimer']


class DeadlineTimer:
    """Periodic deadline on ``CLOCK_MONOTONIC`` served by a `LeanExecutor`.

    The executor shortens its wait to the next deadline (minus `busy_wait_ns`), spins the
    rest and calls `callback`. Deadlines sit on a fixed grid ``t0 + k * period_ns``; when a
    callback runs more than a period late the missed slots are skipped and counted in
    `missed`, as rcl timers do.

    Attributes
    ----------
    period_ns : int
        Period (ns).
    next_ns : int
        Next deadline, ``time.monotonic_ns()`` time base (ns).
    lateness_ns : int
        How late the last call started after its deadline (ns).
    missed : int
        Slots skipped because a call came more than a period late.
    calls : int
        Callbacks made.
    """

    __slots__ = ('period_ns', 'next_ns', 'busy_wait_ns', 'callback', 'lateness_ns', 'missed',
                 'calls', 'canceled')

    def __init__(self, period_ns: int, callback: Callable[[], None], *, busy_wait_ns: int = 0,
                 start_ns: int | None = None) -> None:
        if period_ns <= 0:
            raise ValueError(f'period must be positive, got {period_ns} ns')
        if not 0 <= busy_wait_ns < period_ns:
            raise ValueError(f'busy wait must be in [0, period), got {busy_wait_ns} ns')
        self.period_ns = int(period_ns)
        self.busy_wait_ns = int(busy_wait_ns)
        self.callback = callback
        start = time.monotonic_ns() if start_ns is None else int(start_ns)
        self.next_ns = start + self.period_ns
        self.lateness_ns = 0
        self.missed = 0
        self.calls = 0
        self.canceled = False

    def cancel(self) -> None:
        """Stop calling back until `reset`."""
        self.canceled = True

    def reset(self) -> None:
        """Restart the grid one period from now."""
        self.next_ns = time.monotonic_ns() + self.period_ns
        self.canceled = False
