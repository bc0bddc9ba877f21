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


class StampGate:
    """Accept header stamps that move forward by a plausible step; resync when stale.

    A stamp is accepted when it is not older than the last accepted one and at most
    ``max_jump_ns`` ahead of it.  A stamp that fails this is still accepted, as a new start
    (``resynced``), when the last acceptance is older than ``stale_ns`` of wall time: the
    sender restarted, or a forged stamp got in, and the gate re-synchronizes instead of
    locking the loop out for good.

    Returns of :meth:`check`: ``None`` to accept, else the reason to reject.
    """

    def __init__(self, max_jump_ns: int, stale_ns: int) -> None:
        self.max_jump_ns = int(max_jump_ns)
        self.stale_ns = int(stale_ns)
        self.last_stamp: int | None = None
        self.last_wall: int | None = None
        self.resynced = False

    def check(self, stamp_ns: int, wall_ns: int) -> str | None:
        self.resynced = False
        if self.last_stamp is None:
            return None
        reason = None
        if stamp_ns < self.last_stamp:
            reason = (f'stamp {stamp_ns * 1e-9:.9f} s is older than the last one '
                      f'({self.last_stamp * 1e-9:.9f} s)')
        elif stamp_ns - self.last_stamp > self.max_jump_ns:
            reason = (f'stamp {stamp_ns * 1e-9:.3f} s jumps more than '
                      f'{self.max_jump_ns * 1e-9:g} s ahead of the last one '
                      f'({self.last_stamp * 1e-9:.3f} s)')
        if reason and wall_ns - self.last_wall > self.stale_ns:
            # only a stamp that would be rejected resynchronizes a stale stream, so a
            # plausible stream is never re-based (lockstep stays deterministic after a stall)
            self.resynced = True
            return None
        return reason

    def accept(self, stamp_ns: int, wall_ns: int) -> None:
        self.last_stamp, self.last_wall = stamp_ns, wall_ns


def implausible_state(q, v=None, tau=None, *, lower, upper, velocity_limit, effort_limit,
                      margin: float = 10.0) -> str | None:
    """Why a measured state cannot be real, or None.

    Finite is not enough: a velocity of 1e200 rad/s passes every finiteness check yet
    poisons an observer's momentum for seconds.  Positions more than ``margin`` rad outside
    the joint limits, and rates or torques beyond ``margin`` times the actuator limits, are
    refused.
    """
    import numpy as np

    if np.any(q < lower - margin) or np.any(q > upper + margin):
        return f'position {np.round(q, 3).tolist()} rad is far outside the joint limits'
    if v is not None and np.any(np.abs(v) > margin * velocity_limit):
        return f'velocity {v.tolist()} rad/s is beyond {margin:g}x the velocity limits'
    if tau is not None and np.any(np.abs(tau) > margin * effort_limit):
        return f'effort {tau.tolist()} N m is beyond {margin:g}x the actuator limits'
    return None
