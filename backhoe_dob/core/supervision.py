"""Fail-to-a-known-state rules of the realtime loop, free of ROS and clocks.

Times are integer nanoseconds of whatever monotonic clock the caller reads.
"""
from __future__ import annotations


class CompensationFader:
    """Weight in [0, 1] of the disturbance compensation as the estimate ages.

    While estimates are fresher than ``timeout_ns`` the weight ramps (back) up to 1; once
    they are older it ramps down to 0, each ramp linear over ``fade_ns`` (0 = at once), so the
    command never jumps when the observer dies or returns.
    """

    def __init__(self, timeout_ns: int, fade_ns: int) -> None:
        self.timeout_ns = int(timeout_ns)
        self.fade_ns = int(fade_ns)
        self.weight = 1.0
        self._last_ns: int | None = None

    def update(self, now_ns: int, last_estimate_ns: int | None) -> float:
        """Weight at ``now_ns`` given when the last estimate arrived (None: never)."""
        fresh = last_estimate_ns is not None and now_ns - last_estimate_ns <= self.timeout_ns
        if self._last_ns is None or self.fade_ns <= 0:
            step = 1.0
        else:
            step = max(0, now_ns - self._last_ns) / self.fade_ns
        self._last_ns = now_ns
        target = 1.0 if fresh else 0.0
        if self.weight < target:
            self.weight = min(target, self.weight + step)
        elif self.weight > target:
            self.weight = max(target, self.weight - step)
        return self.weight

    @property
    def active(self) -> bool:
        """Whether any compensation is applied."""
        return self.weight > 0.0


class Watchdog:
    """Is the last input younger than ``timeout_ns``?"""

    def __init__(self, timeout_ns: int) -> None:
        self.timeout_ns = int(timeout_ns)
        self.last_ns: int | None = None

    def feed(self, now_ns: int) -> None:
        self.last_ns = now_ns

    def fresh(self, now_ns: int) -> bool:
        return self.last_ns is not None and now_ns - self.last_ns <= self.timeout_ns
