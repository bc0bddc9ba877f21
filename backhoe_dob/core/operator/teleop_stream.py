"""When the teleop reference is published, and the rule that keeps the integrator on it.

The trajectory node ticks every ``teleop.publish_period`` of wall time; each tick
:meth:`SegmentStream.tick` advances the :class:`~.teleop.TeleopIntegrator` to the latest sim
time and says whether to publish a new segment (its rollout: the command until its
deadline, then the braking to rest).  The controller follows the segments it got, not the
integrator, so the two must never part: **the integrator only runs with a deadline that a
published segment carries.**  A command renewed by a twist takes a later deadline only on a
tick that publishes it; on the ticks between, the integrator keeps the published one and
brakes where the published segment brakes.

Why it matters (``test/core/test_teleop_stream.py``, offline): an integrator that took
every twist's renewed deadline while the renewal went out only every half deadman of wall
time ran ahead of the published segment whenever that segment braked at its older
deadline, and the next segment's reference raced to it:

- at the deadman stop, at any pace: the last published deadline is up to half a deadman
  older than the integrator's (0.92 m/s for a commanded 0.2 at a steady pace of 0.7);
- while cruising, when the pace rises (a loaded lockstep run catching up): a deadline in
  sim time is the wall time the deadman leaves times the pace of the last half second, so
  the published hold ran out before the next renewal (0.44 m/s for a pace going from 0.2
  to 1.0; a reference refused as too fast or too far at 0.3 to 1.5 and in bursts).

An extension is also published when half of the published hold is used up in sim time,
so a rising pace does not brake a held command either.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from .commands import ZERO_TWIST, BucketTwist
from .teleop import TeleopIntegrator

__all__ = ['PACE_WINDOW', 'PaceMeter', 'SegmentStream', 'Tick']

#: Wall time over which the sim/wall pace is measured [s].
PACE_WINDOW = 0.5


@dataclass(frozen=True)
class Tick:
    """What one tick did.

    ``publish``: publish ``integrator.segment()`` now, stamped ``integrator.t_ns``;
    ``deadman_stop``: a moving command lapsed with no successor (the deadman).
    """

    publish: bool
    deadman_stop: bool


class SegmentStream:
    """The publishing side of a teleop session (one integrator, ticks in sim and wall time).

    Parameters
    ----------
    integrator : TeleopIntegrator
        Reset by the caller before the first :meth:`tick`.
    """

    def __init__(self, integrator: TeleopIntegrator) -> None:
        self.integrator = integrator
        self.restart()

    def restart(self) -> None:
        """Nothing published yet (a new session: the next tick publishes)."""
        self.published_cmd: BucketTwist | None = None
        self.published_rest = False
        self.published_deadline_ns: int | None = None
        self.last_publish_wall_ns: int | None = None
        self.moving = False  # a non-zero command is in force

    def tick(self, now_ns: int, wall_ns: int, deadman_left_ns: int, pace: float) -> Tick:
        """Advance to sim time ``now_ns``.

        ``deadman_left_ns``: wall time left before the deadman drops the last twist
        (negative: dropped, or none came); ``pace``: sim seconds per wall second.  Call
        :meth:`published` after publishing the segment a tick asked for.
        """
        it = self.integrator
        deadman_s = it.cfg.deadman_timeout
        if deadman_left_ns < 0 and (it.pending or not it.deadman_expired(now_ns)):
            it.release()
        pending = it.pending
        nxt = it.pending_command if pending else it.cmd
        changed = self.published_cmd is None or nxt != self.published_cmd
        renew = False
        if pending:
            deadline = now_ns + int(max(0, deadman_left_ns) * pace)
            held = self.published_deadline_ns
            renew = (changed or held is None or self.last_publish_wall_ns is None
                     or wall_ns - self.last_publish_wall_ns >= 0.5 * deadman_s * 1e9
                     or held - now_ns < (deadline - now_ns) // 2)
            it.step(now_ns, deadline_ns=deadline if renew else held)
        else:
            it.step(now_ns)
        stop = self.moving and it.deadman_expired()
        self.moving = not it.deadman_expired() and it.cmd != ZERO_TWIST
        resting = it.at_rest and it.deadman_expired()
        if resting and self.published_rest:
            return Tick(False, stop)  # the last segment already ends here, at rest
        changed = self.published_cmd is None or it.cmd != self.published_cmd
        return Tick(changed or renew or (resting and not self.published_rest), stop)

    def published(self, wall_ns: int) -> None:
        """The segment of this tick went out at wall time ``wall_ns``."""
        it = self.integrator
        self.last_publish_wall_ns = int(wall_ns)
        self.published_cmd = it.cmd
        self.published_rest = it.at_rest and it.deadman_expired()
        self.published_deadline_ns = it.deadline_ns


class PaceMeter:
    """Sim seconds per wall second over the last :data:`PACE_WINDOW` of wall time."""

    def __init__(self) -> None:
        self.samples: deque[tuple[int, int]] = deque()  # (wall ns, sim ns)

    def update(self, wall_ns: int, sim_ns: int) -> float:
        """Add a tick; the pace over the window (1 until a tenth of it is measured, and
        when sim time went back)."""
        pace = self.samples
        pace.append((wall_ns, sim_ns))
        while len(pace) > 2 and wall_ns - pace[1][0] >= PACE_WINDOW * 1e9:
            pace.popleft()
        (w0, s0), (w1, s1) = pace[0], pace[-1]
        if w1 - w0 < 0.1 * PACE_WINDOW * 1e9 or s1 < s0:
            return 1.0
        return (s1 - s0) / (w1 - w0)
