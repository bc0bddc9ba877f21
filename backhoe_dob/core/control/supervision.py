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
    # On float lists: for 3-4 joints numpy's comparisons and reductions cost ~30 us a call
    # (measured), this ~3 us, and it runs for every state and estimate at 1 kHz; plain loops
    # rather than any() over generators: 2.7 against 4.0 us.
    ql = q.tolist()
    for x, lo, hi in zip(ql, lower.tolist(), upper.tolist()):
        if x < lo - margin or x > hi + margin:
            return f'position {[round(x, 3) for x in ql]} rad is far outside the joint limits'
    if v is not None:
        for x, lim in zip(v.tolist(), velocity_limit.tolist()):
            if abs(x) > margin * lim:
                return f'velocity {v.tolist()} rad/s is beyond {margin:g}x the velocity limits'
    if tau is not None:
        for x, lim in zip(tau.tolist(), effort_limit.tolist()):
            if abs(x) > margin * lim:
                return f'effort {tau.tolist()} N m is beyond {margin:g}x the actuator limits'
    return None


class WallClock:
    """Which fixed-``dt`` plant steps are due at a wall-clock instant (realtime mode).

    The world does not slow down because the computer did: once started, plant step ``k``
    (from sim time ``k dt`` to ``(k + 1) dt``) is due at wall time
    ``origin + (k + 1) dt``.  A tick that comes late runs every step that came due since the
    last one, each over ``dt`` (so sim time stays equal to the wall time elapsed, and every
    state is stamped with its true time); :attr:`caught_up` counts the extra steps.  Only
    after a stall longer than ``max_catchup_ns`` (the process itself was stopped) is the
    rest skipped, counted in :attr:`skipped_ns`, instead of integrated in one burst.

    Times are integer nanoseconds of one monotonic clock.
    """

    def __init__(self, dt_ns: int, max_catchup_ns: int = 2_000_000_000) -> None:
        self.dt_ns = int(dt_ns)
        self.max_steps = max(1, int(max_catchup_ns) // self.dt_ns)
        self.origin_ns: int | None = None
        self.caught_up = 0
        self.late_ticks = 0
        self.skipped_ns = 0

    @property
    def started(self) -> bool:
        return self.origin_ns is not None

    def start(self, now_ns: int, t_ns: int) -> None:
        """Put the plant's sim time ``t_ns`` one step before ``now_ns``: the first tick
        runs one step."""
        self.origin_ns = now_ns - t_ns - self.dt_ns

    def due(self, now_ns: int, t_ns: int) -> int:
        """Steps owed at ``now_ns`` by a plant at sim time ``t_ns`` (0 if it is ahead).

        Rounded to the nearest step: a timer's jitter about its grid (a tick a little less
        late than the first one) must not alternate 0 and 2 steps."""
        owed = (now_ns - self.origin_ns - t_ns + self.dt_ns // 2) // self.dt_ns
        if owed <= 0:
            return 0
        if owed > self.max_steps:
            skip = owed - self.max_steps
            self.origin_ns += skip * self.dt_ns
            self.skipped_ns += skip * self.dt_ns
            owed = self.max_steps
        if owed > 1:
            self.late_ticks += 1
            self.caught_up += owed - 1
        return int(owed)

    def step_end_ns(self, t_ns: int) -> int:
        """Wall time at which the step starting at sim time ``t_ns`` ends."""
        return self.origin_ns + t_ns + self.dt_ns


def holding_torque(plant):
    """Torque the hydraulic lock applies while it holds the joints still [N m].

    Locked at rest, ``M q̈ + N = tau - tau_dis`` with ``q̈ = v = 0`` gives
    ``tau = G(q) + tau_dis(q, 0)``: the lock carries gravity and whatever load acts on a
    bucket at rest.  This is what a held plant really applies and reports in place of zero
    (with zero, an observer reads the lock's reaction, -G, as soil).  The impulse that
    stops the joints when the lock engages is not in it: the plant marks held states
    instead (``HOLD_FRAME``) and the observer restarts from the momentum at rest.

    ``plant`` is a :class:`~backhoe_dob.core.sim.plant.Plant` or a MuJoCo plant (its ``q``,
    ``v_d``, ``model.gravity`` and ``load``).
    """
    import numpy as np

    q = np.asarray(plant.q, dtype=float)
    zero = np.zeros_like(q)
    tau_dis = plant.load(q, zero, plant.v_d)[0]
    tau = plant.model.gravity(q) + tau_dis
    if getattr(plant, 'payload', None) is not None:  # the soil in the bucket weighs on it too
        tau = tau + plant.payload_torque(q, zero, zero, plant.v_d)
    return tau


class PlanClock:
    """The reference's time: a state's stamp less the time the plant spent in hydraulic hold.

    A held plant locks the arm; a reference that ran on meanwhile would leave it behind by
    the whole hold (0.3-0.5 rad after a 0.5 s link cut) and the arm would catch up against
    the torque limits.  So the plan's time stops for the holds.  The plant holds once it
    has had no fresh command for `hold_delay_ns` (its ``command_timeout``), so of the time
    between two states the controller sees, what lies beyond the last state it commanded
    (:meth:`commanded`) plus `hold_delay_ns` is taken out, whether or not the state that
    ends it is still marked held (after a link cut, commands the link kept may reach the
    plant first and release the hold; a stalled controller may see a stall's states in
    several pieces); and a stretch within it, whole, when its state is marked held
    (:data:`HOLD_FRAME`: the commands are lost on their way while the states come).

    So the reference waits where it was and resumes when commands do.  A stamp that goes
    back (a restarted stream) pauses nothing, nor does anything before the first command
    (the plant's hold until then is where it starts).  ``enabled`` false: the plan's time
    is the stamp.
    """

    def __init__(self, enabled: bool = True, hold_delay_ns: int = 0) -> None:
        self.enabled = enabled
        self.hold_delay_ns = hold_delay_ns
        self.paused_ns = 0
        self._last: int | None = None
        self._commanded: int | None = None

    def commanded(self, stamp_ns: int) -> None:
        """A command for the state stamped `stamp_ns` went out."""
        self._commanded = stamp_ns

    def update(self, stamp_ns: int, held: bool) -> int:
        """The plan's time of the state stamped `stamp_ns` [ns]."""
        last, self._last = self._last, stamp_ns
        if self.enabled and self._commanded is not None and last is not None \
                and stamp_ns > last:
            hold_from = self._commanded + self.hold_delay_ns
            if stamp_ns > hold_from:
                self.paused_ns += stamp_ns - max(last, hold_from)
            elif held:
                self.paused_ns += stamp_ns - last
        return stamp_ns - self.paused_ns


HOLD_FRAME = 'hydraulic_hold'
"""``header.frame_id`` of a ``joint_states`` message taken while (or since the previous one
was published) the plant was in hydraulic hold; empty otherwise."""
