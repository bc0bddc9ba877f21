"""Bilateral teleoperation across a delayed, jittery, lossy channel, offline and ROS-free:
the virtual operator and device against a stiff contact at the remote side, with or without
time-domain passivity (``bench/bench_passivity.py`` and ``test/core/test_passivity.py`` run
it).

**The loop** (one 1 ms period; position forward, force back)::

    hand + device (VirtualHand) ──x_m──▶ channel (delay, jitter, loss) ──▶ remote side
        ▲  f_m = -F_e, delayed, through the passivity controller           │
        └──────────────── channel ◀──F_e── x_s follows x_m, F_e = K (x_s - w)⁺ ◀┘

The remote side is a position-controlled slave that follows the forwarded device position
(within ``servo_time``) and pushes into a spring at ``w``: the soil at the bucket.  All of it
is in *device-equivalent* units: a bucket that moves ``k`` m per m of the hand, into soil of
stiffness ``K_soil`` [N/m of depth], rendered at ``s`` device N per bucket N
(``haptic.scale``), is the spring ``K = s k K_soil`` at the device.

**Passivity at the operator's port** (Hannaford & Ryu's one-port form, which is what the
haptic bridge can run: it sees only its own port).  Seen from the hand, the channel, the
remote side and the soil are one network; the device's port has impedance causality (it
measures the hand's velocity and renders a force), so a *series* controller,
``f_m' = f_m - α v_m``, keeps the observed energy ``W = E_in - E_out >= 0``: the network
never gives the hand more than the hand gave it, however long the delay.  Without TDPA the
same observer runs and nothing is corrected.  (The two-port form — each side credited with
the other side's input energy as it arrives — is in :class:`..operator.passivity.PassivityPort`
as ``credit``; with a position-forwarding slave it starves the slave at first contact, when
the hand has not yet put any energy in, and that slave drifts: not run here.)

**Measured** (:class:`TeleopRun`): the observer's energy ``ΔT Σ f_k v_k`` (the one TDPA keeps
non-negative) and the exact energy of the held force, ``Σ f_k (x_{k+1} - x_k)``; the two
differ by what the hold does within a period (a force that reverses the hand inside one
period is counted as input and is output), which only the device's own damping or a faster
loop absorbs; the hand's excursion from where the operator aims it; the oscillation after
contact; transparency.

**The hop inside the port** (``hop``): a driver in its own process reaches the bridge over
DDS, so the velocity the port sees is ``hop`` + 1 periods old and the force it decides
lands ``hop`` periods later.  The sampled observer then no longer pairs what the hand
exchanged; ``observe='device'`` credits the controller with the device's own reports
instead (its position and the force it was applying, :meth:`PassivityPort.measure`), as
the bridge does with a driver that reports its force.

The delay of each packet is ``RTT/2 (1 + u)``, ``u`` uniform in ``[-jitter, jitter]``;
packets are lost with probability ``loss``; a receiver keeps the newest packet by its send
stamp (an overtaken one is dropped) and holds it.  The device side runs first in a period,
so RTT 0 is a 1 ms loop delay.
"""
from __future__ import annotations

import dataclasses
from collections import deque
import heapq
import math
import random
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..operator.passivity import SERIES, PassivityConfig, PassivityPort
from ..operator.virtual_hand import HandParams, VirtualHand

Array = NDArray[np.float64]


class DelayedChannel:
    """One direction of the link: :meth:`send` at a time, :meth:`receive` the newest packet
    delivered by then (held while none newer arrives)."""

    def __init__(self, delay: float, jitter: float = 0.0, loss: float = 0.0,
                 rng: random.Random | None = None) -> None:
        self.delay, self.jitter, self.loss = delay, jitter, loss
        self.rng = rng or random.Random(0)
        self._queue: list[tuple[float, int, float, tuple]] = []
        self._n = 0
        self.held: tuple | None = None
        self._held_sent = -math.inf
        self.sent = self.lost = self.overtaken = 0

    def send(self, t: float, payload: tuple) -> None:
        self.sent += 1
        if self.loss > 0 and self.rng.random() < self.loss:
            self.lost += 1
            return
        d = self.delay * (1.0 + self.rng.uniform(-self.jitter, self.jitter))
        self._n += 1
        heapq.heappush(self._queue, (t + d, self._n, t, payload))

    def receive(self, t: float) -> tuple | None:
        q = self._queue
        while q and q[0][0] <= t + 1e-12:
            _, _, sent, payload = heapq.heappop(q)
            if sent > self._held_sent:
                self.held, self._held_sent = payload, sent
            else:
                self.overtaken += 1
        return self.held


@dataclass(frozen=True)
class TeleopSetup:
    """One experiment: link, contact, operator, passivity.

    Attributes
    ----------
    rtt, jitter, loss : float
        Round-trip delay [s], jitter (fraction of the delay), loss probability.
    tdpa : bool
        The passivity controller at the device's port (else its observer only).
    stiffness : float
        Device-equivalent contact stiffness ``K = s k K_soil`` [N/m]; the default is the
        hard cut of ``docs/frontends.md`` (k_p k_s = 7,600 N/m², 0.6 m wide: 4,560 N/m)
        at ``haptic.scale`` 0.02 and a bucket moving 10 m per m of the hand.
    wall : float
        Contact position [m] (device-equivalent); the hand starts at 0.
    push : float
        How far beyond the wall the operator aims [m]; reached after ``approach`` [s].
    seconds : float
        Length of the run [s].
    hand : HandParams
    port : PassivityConfig
        The device port's settings (its form and ``max_force`` are set from here): a
        noise-free virtual device, so a low velocity threshold; the damping cap within
        the discrete limit ``2 m / ΔT`` of the hand and device (1,100 N s/m at 1 kHz).
    servo_time : float
        Time constant of the remote side's position following [s]; ``ΔT`` = at once.
    max_force : float
        The device's force limit [N] (a Touch renders about 3.3 N).
    settle : bool
        Observe the exact energy of each period (:meth:`PassivityPort.settle`) instead of
        ``f_k v_k ΔT``.
    guard : bool
        The haptic bridge's guard before the controller: no force along the device's
        motion (the bridge takes the motion from the commanded twist, here the velocity).
    seed : int
        Of the jitter and loss.
    hop : int
        Periods between the port and the device each way (0: the port sees the velocity
        of the period before and its force is rendered at once).
    observe : str
        The port's ``observe``: ``'sample'`` or ``'device'`` (the device's reports, a
        hop late).
    """

    rtt: float = 0.0
    jitter: float = 0.1
    loss: float = 0.0
    tdpa: bool = True
    stiffness: float = 912.0
    wall: float = 0.02
    push: float = 0.01
    approach: float = 0.5
    seconds: float = 4.0
    hand: HandParams = field(default_factory=HandParams)
    port: PassivityConfig = field(default_factory=lambda: PassivityConfig(
        velocity_threshold=1e-4, max_damping=200.0))
    servo_time: float = 0.001
    max_force: float = 3.0
    settle: bool = False
    guard: bool = False
    seed: int = 1
    hop: int = 0
    observe: str = 'sample'


@dataclass
class TeleopRun:
    """Series (one per period) and figures of one run.

    Attributes
    ----------
    t, x_m, x_ref, v_m, f_m, f_e : arrays
        Time [s], device pose and the operator's aim [m], its velocity [m/s], force
        rendered on the hand and the remote contact's reaction ``-F_e`` at the same
        instant [N].
    observed, energy : arrays
        The observer's energy ``E_in - E_out`` and the exact one of the held force [J].
    damping, x_s : arrays
        The controller's ``α`` [N s/m]; the remote side's pose [m].
    dissipated : float
        Energy the controller took out [J].
    contact_at : float
        First contact [s].
    """

    t: Array
    x_m: Array
    x_ref: Array
    v_m: Array
    f_m: Array
    f_e: Array
    energy: Array
    damping: Array
    x_s: Array
    observed: Array
    dissipated: float
    contact_at: float

    @property
    def min_observed(self) -> float:
        """Least observed energy [J] (what TDPA keeps >= 0)."""
        return float(self.observed.min())

    @property
    def min_energy(self) -> float:
        """Least exact energy [J]."""
        return float(self.energy.min())

    @property
    def max_excursion(self) -> float:
        """Largest distance of the device from where the operator aims it [m]."""
        return float(np.max(np.abs(self.x_m - self.x_ref)))

    def decay_time(self, tol: float = 5e-4, tail: float = 0.5) -> float:
        """Time from first contact until the device last strays more than ``tol`` [m] from
        where it comes to rest (its mean over the last ``tail`` s) [s]; ``inf`` when it is
        still oscillating in that tail (peak to peak over ``2 tol``: sustained or growing).

        By the pose, not the speed: a passivity controller chatters at the loop rate, a
        ripple of millimetres a second but micrometres, which is not an oscillation."""
        end = self.t >= self.t[-1] - tail
        rest = float(np.mean(self.x_m[end]))
        if np.ptp(self.x_m[end]) > 2 * tol:
            return math.inf
        away = np.nonzero((np.abs(self.x_m - rest) > tol) & (self.t >= self.contact_at))[0]
        return 0.0 if away.size == 0 else float(self.t[away[-1]] - self.contact_at)

    def _error_after_contact(self, rendered: Array) -> float:
        """RMS of (rendered - remote reaction) after contact / the peak remote force."""
        sel = self.t >= self.contact_at
        peak = np.max(np.abs(self.f_e[sel])) if sel.any() else 0.0
        if peak == 0.0:
            return 0.0
        return float(np.sqrt(np.mean((rendered[sel] - self.f_e[sel]) ** 2)) / peak)

    @property
    def transparency(self) -> float:
        """RMS of (rendered - remote reaction) after contact, as a fraction of the peak
        remote force."""
        return self._error_after_contact(self.f_m)

    def delay_floor(self, delay: float, max_force: float) -> float:
        """What :attr:`transparency` would be for a rendering that only delayed the remote
        reaction of this run by ``delay`` [s] and clipped it to ``max_force`` [N]: the part
        of the error that is the link's, not the controller's."""
        d = int(round(delay / (self.t[1] - self.t[0])))
        late = np.concatenate([np.zeros(d), self.f_e[:self.f_e.size - d]])
        return self._error_after_contact(np.clip(late, -max_force, max_force))


def run_teleop(setup: TeleopSetup) -> TeleopRun:
    """Run the delayed bilateral loop of the module docstring (1-D, along the contact's
    normal; the device's other axes carry nothing)."""
    s = setup
    dt = s.hand.dt
    dt_ns = int(round(dt * 1e9))
    rng = random.Random(s.seed)
    fwd = DelayedChannel(s.rtt / 2, s.jitter, s.loss, rng)
    back = DelayedChannel(s.rtt / 2, s.jitter, s.loss, rng)
    hand = VirtualHand(s.hand)
    port = PassivityPort(dataclasses.replace(s.port, form=SERIES, max_force=s.max_force,
                                             observe=s.observe), s.tdpa)
    # the hop: states (x, v, the force that moved it) to the port, forces to the device
    to_port = deque([(0.0, 0.0, 0.0)] * (s.hop + 1))
    to_device = deque([0.0] * s.hop)
    obs = port.observer
    n = int(round(s.seconds / dt))
    out = {k: np.zeros(n) for k in ('t', 'x_m', 'x_ref', 'v_m', 'f_m', 'f_e', 'energy',
                                       'damping', 'x_s', 'observed')}
    x_m = v_m = x_s = exact = 0.0
    target = s.wall + s.push
    contact_at = math.inf
    K, wall, servo = s.stiffness, s.wall, min(1.0, dt / s.servo_time)
    f_max = s.max_force if s.max_force > 0 else math.inf
    for k in range(n):
        t = k * dt
        # -- operator station: the newest remote force, rendered as its reaction, through
        # the port with the state the hop delivers
        x_p, v_p, f_p = to_port.popleft()
        port.measure([x_p], [f_p])
        got = back.receive(t)
        f = 0.0 if got is None else max(-f_max, min(f_max, -got[0]))
        if s.guard and f * v_p > 0.0:
            f = 0.0  # the bridge's guard, 1-D: no force along the motion
        (f,), _ = port.step(k * dt_ns, [f], [v_p])  # limited to f_max again inside
        to_device.append(f)
        f = to_device.popleft()
        fwd.send(t, (x_p,))
        aim = min(1.0, t / s.approach) * target
        out['t'][k], out['x_m'][k], out['x_ref'][k], out['v_m'][k] = t, x_m, aim, v_m
        out['f_m'][k], out['damping'][k], x0 = f, port.damping, x_m
        (x_m, _, _), (v_m, _, _) = hand.step((f, 0.0, 0.0), (aim, 0.0, 0.0),
                                            (target / s.approach if t < s.approach else 0.0,
                                             0.0, 0.0))
        exact -= f * (x_m - x0)  # the held force times the displacement: exact
        if s.settle:
            port.settle(f * (x_m - x0))
        to_port.append((x_m, v_m, f))
        out['energy'][k] = exact
        out['observed'][k] = port.energy if s.observe == 'device' else obs.e_in - obs.e_out
        # -- remote side: move towards the newest position, push into the soil
        got = fwd.receive(t)
        x_s += servo * ((x_s if got is None else got[0]) - x_s)
        F_e = K * max(0.0, x_s - wall)
        if F_e > 0 and contact_at == math.inf:
            contact_at = t
        back.send(t, (F_e,))
        out['f_e'][k], out['x_s'][k] = -F_e, x_s
    return TeleopRun(**out, dissipated=port.dissipated,
                     contact_at=min(contact_at, s.seconds))


def unstable(run: TeleopRun, tol: float) -> bool:
    """Sustained or growing oscillation, or the observed network gave out more than
    ``tol`` [J]."""
    return math.isinf(run.decay_time()) or run.min_observed < -tol

