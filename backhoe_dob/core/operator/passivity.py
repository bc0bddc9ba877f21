"""Time-domain passivity (TDPA): an observer of the energy through a port and a controller
that dissipates exactly its excess, ROS-free.

Hannaford & Ryu (2002) for one port, Ryu & Preusche / Artigas et al. for a delayed channel
(``../shared/research/hydraulics-tdpa.md``, section 6).

**Convention.**  A port is where the teleoperation network (device rendering, channel,
remote controller) meets something outside it: the operator's hand, or the environment at
the remote side.  At each port we take the force ``f`` the network applies *to* the outside
and the velocity ``v`` of the port, so ``p = f · v`` is the power flowing *out* of the
network.  :class:`PassivityObserver` integrates ``p`` over the samples actually exchanged,
with their stamps, into an output energy ``E_out`` (the positive part) and an input energy
``E_in`` (the negative part, as a positive number).  The network is passive at a port when
it never gives out more than it was given::

    W(n) = E_credit(n) - E_out(n) >= 0

where the credit is the port's own input energy (one port, Hannaford & Ryu: the network
behind a haptic device seen from the hand) or the input energy of the *other* port as far
as it has arrived over the channel (two ports across a delay, the TDPN form: the channel
never outputs on one side more than was put in on the other, whatever the delay, jitter or
loss, because what arrives is a past value of a non-decreasing quantity).

**Integration.**  Sample ``k`` with stamp ``t_k`` adds ``f_k · v_k (t_k - t_{k-1})``: the
causal rectangle of the discrete observer ``E(n) = ΔT Σ f(k) v(k)``, with the true period of
each sample, so irregular periods are integrated as they happened.  A stamp that does not
advance adds nothing (counted in ``late``); a gap longer than ``max_gap`` is integrated
over ``max_gap`` only (counted in ``gaps``): the held force and velocity say nothing about a
second of silence, and a lost burst must not inflate or drain the energy.

**Controller, and the form per causality.**  With the force-voltage analogy of Hannaford &
Ryu, a *series* passivity controller shares the port's velocity and adds a force, ``f' = f
- α v``: it fits a port of **impedance causality** (velocity in, force out) — a haptic
device, which measures the hand's velocity and renders a force; the haptic bridge and the
bench use it.  A *parallel* controller shares the force and subtracts a velocity, ``v' = v -
β f``: it fits a port of **admittance causality** (force in, velocity out) — the machine
side of a position-forwarding channel, which takes the contact force and hands a velocity
command to a position-controlled bucket (available here, not yet run by a node).  Either
way the damping is chosen so that the sample's output uses up exactly the energy
available::

    series:    α = (p Δt - W) / (Δt |v|²)       parallel:  β = (p Δt - W) / (Δt |f|²)

when ``p Δt > W`` (else 0), and the observer is then given the *corrected* exchange, so what
it holds is what the port really did (the correction of the observer after damping of
sai2-primitives).  The energy dissipated, ``(p - p') Δt``, is kept.

**Pitfalls, handled.**

- *Noise at low speed*: ``α`` divides by ``|v|²``, so a deficit met at a standstill would ask
  for a huge damping on a noisy velocity.  Below ``velocity_threshold`` (``force_threshold``
  for the parallel form) the controller does nothing and the deficit waits (``W < 0``,
  at most ``|f| v_threshold Δt`` a sample) for a sample that can pay it.
- *Damping the device cannot render*: the part of ``α`` that only cancels the output,
  ``(f · v)/|v|²``, never adds force nor reverses it (``f'`` along ``v`` goes from ``f · v̂``
  towards 0), so it is not capped; the damper beyond it, which pays a debt, is capped at
  ``max_damping`` (``max_admittance``), which must stay below the device's discrete limit
  ``2 m / ΔT`` (a damper acting on last period's velocity overshoots above it).  A capped
  sample leaves the rest of the debt to the next ones.  ``max_force`` clips the result
  before it is observed, so the observer counts what is rendered.
- *Over-dissipation*: the damping pays the deficit of this sample and no more (``W' = 0``,
  not ``W' > 0``), and a port with credit is not touched at all.
- *The hold*: ``f_k v_k ΔT`` is what the sample says; a force held over the period does
  ``f_k (x_{k+1} - x_k)``, and a large force on a light hand reverses it within one period,
  so a sample counted as input is output.  :meth:`PassivityPort.settle` replaces the
  sample by the measured energy when the displacement is known, and ``debt='withhold'``
  then renders only damping until the debt so revealed is paid (a force exchanges energy
  on a guess of the coming motion, no force exchanges none).  With both, the exact energy
  stays within one period's hold of zero (``bench/bench_passivity.py``); without, the
  observed energy does, the exact one does not.
- *Drift of the credit*: over a long passive stretch (the soil dissipates all the work the
  operator does) ``W`` grows without bound, and a large stored credit would let a later
  active burst through unobserved.  ``energy_cap`` (> 0) forgets credit above it (counted
  in ``forgotten``), so ``W <= energy_cap``: an active burst is caught after at most that
  much energy.  It must exceed the energy a contact legitimately stores and gives back
  (a spring pushed and released), or releasing it feels sticky.
- *A delay inside the port*: the observer is only as good as the pairing of force and
  velocity.  Where the device sits behind a hop (a driver in another process, over DDS),
  the velocity that reaches the controller is a millisecond or more old and the force it
  decides lands a millisecond or more later, so ``f_k v_k ΔT`` is not what the hand
  exchanged: with a stiff contact the hand is then pushed out while the sampled energy
  stays positive (measured over DDS and offline, ``docs/frontends.md``).  With ``observe =
  'device'`` the controller is credited with what the device itself reports instead:
  :meth:`PassivityPort.measure` takes each of its state reports (position, and the force it
  was applying) and counts ``f_i · (x_i - x_{i-1})``, the force held over the interval
  times the displacement, both measured at the device (a ros2_control driver reads its
  state, then writes the new command: the force a report reads back is the one written
  after the previous read, which moved the device from there); the controller acts on
  that energy (a report late) with the velocity it has.  The sampled observer runs on beside it
  (``observer``), for comparison.
- *Position drift*: what the controller withholds the device (or a parallel-form slave)
  does not follow; the caller decides how to make it up.  In the bench the remote side
  follows the device's *position*, so nothing accumulates on the link, and the hand sinks
  into a contact whose force was withheld — the transparency the bench reports.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

SERIES, PARALLEL = 'series', 'parallel'
#: What the controller does while the port owes energy (``W < 0``): see ``debt``.
DEBTS = ('damp', 'withhold')
#: Whose energy the controller is credited with: see ``observe``.
OBSERVES = ('sample', 'device')


@dataclass(frozen=True)
class PassivityConfig:
    """Settings of one port's observer and controller (module docstring).

    Attributes
    ----------
    form : str
        ``'series'`` (impedance causality: ``f' = f - α v``) or ``'parallel'`` (admittance
        causality: ``v' = v - β f``).
    velocity_threshold : float
        Series form: below this speed no damping is added [m/s], >= 0.
    max_damping : float
        Series form: cap of ``α`` [N s/m], > 0.
    force_threshold : float
        Parallel form: below this force no admittance is added [N], >= 0.
    max_admittance : float
        Parallel form: cap of ``β`` [m/(N s)], > 0.
    energy_cap : float
        Largest credit ``W`` kept [J]; 0 = unbounded.
    max_gap : float
        Longest period integrated for one sample [s], > 0.
    max_force : float
        Series form: the device's force limit, applied after the damping so that the
        observer counts what is rendered [N]; 0 = none.
    debt : str
        While ``W < 0`` (a hold that did more than the sample said, a slow sample, a
        capped damping): ``'damp'`` keeps the force and adds the damping that pays
        (Hannaford & Ryu); ``'withhold'`` renders only that damping, not the network's
        force (velocity), until the debt is paid.
    observe : str
        ``'sample'``: the energy of the samples the port exchanges, ``f_k · v_k ΔT``;
        ``'device'``: the energy the device reports through :meth:`PassivityPort.measure`
        (module docstring, a delay inside the port).
    """

    form: str = SERIES
    velocity_threshold: float = 1e-3
    max_damping: float = 50.0
    force_threshold: float = 1e-2
    max_admittance: float = 1.0
    energy_cap: float = 0.0
    max_gap: float = 0.05
    max_force: float = 0.0
    debt: str = 'damp'
    observe: str = 'sample'

    def __post_init__(self) -> None:
        if self.form not in (SERIES, PARALLEL):
            raise ValueError(f'form must be {SERIES!r} or {PARALLEL!r}, got {self.form!r}')
        for name in ('velocity_threshold', 'force_threshold', 'energy_cap', 'max_force'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'{name} must be >= 0')
        for name in ('max_damping', 'max_admittance', 'max_gap'):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be > 0')
        if self.debt not in DEBTS:
            raise ValueError(f'debt must be one of {DEBTS}, got {self.debt!r}')
        if self.observe not in OBSERVES:
            raise ValueError(f'observe must be one of {OBSERVES}, got {self.observe!r}')


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return sum(x * y for x, y in zip(a, b))


class PassivityObserver:
    """Energy through one port from the stamped force and velocity samples exchanged.

    Attributes
    ----------
    e_in, e_out : float
        Energy into and out of the network at this port so far [J], both >= 0.
    forgotten : float
        Credit dropped by ``energy_cap`` [J].
    late, gaps : int
        Samples whose stamp did not advance; periods clamped to ``max_gap``.
    """

    def __init__(self, max_gap: float = 0.05) -> None:
        self.max_gap = max_gap
        self.reset()

    def reset(self) -> None:
        self.e_in = self.e_out = self.forgotten = 0.0
        self.t_ns: int | None = None
        self.late = self.gaps = 0

    def period(self, t_ns: int) -> float:
        """The period this sample stands for [s] (0 for the first or a late one); the
        stamp is taken as the observer's time."""
        t_ns = int(t_ns)
        if self.t_ns is None:
            self.t_ns = t_ns
            return 0.0
        if t_ns <= self.t_ns:
            self.late += 1
            return 0.0
        dt = (t_ns - self.t_ns) * 1e-9
        self.t_ns = t_ns
        if dt > self.max_gap:
            self.gaps += 1
            dt = self.max_gap
        return dt

    def add(self, power: float, dt: float) -> None:
        """Integrate ``power`` (out of the network, [W]) over ``dt``."""
        self.add_energy(power * dt)

    def add_energy(self, e: float) -> None:
        """Count ``e`` [J] out of the network (negative: into it)."""
        if e > 0.0:
            self.e_out += e
        else:
            self.e_in -= e

    def observe(self, t_ns: int, force: Sequence[float], velocity: Sequence[float]) -> float:
        """One exchanged sample; returns its energy out of the network [J]."""
        dt = self.period(t_ns)
        p = _dot(force, velocity)
        self.add(p, dt)
        return p * dt

    def available(self, credit: float | None = None, cap: float = 0.0) -> float:
        """``W = credit - E_out`` (credit: own ``E_in`` when None), after forgetting credit
        above ``cap`` (> 0)."""
        w = (self.e_in if credit is None else credit) - self.e_out - self.forgotten
        if cap > 0.0 and w > cap:
            self.forgotten += w - cap
            w = cap
        return w


class PassivityPort:
    """Observer and controller of one port: :meth:`step` takes the force and velocity the
    port is about to exchange and returns them corrected so that ``W`` stays >= 0.

    Parameters
    ----------
    cfg : PassivityConfig
    control : bool
        False: observe only (the energies and ``W`` without any correction).

    Attributes
    ----------
    observer : PassivityObserver
        The sampled exchange, ``f_k · v_k ΔT`` (with ``observe = 'sample'`` the one ``W``
        is taken from).
    meter : PassivityObserver
        The device's reports (:meth:`measure`; ``W`` with ``observe = 'device'``).
    damping : float
        ``α`` (series, [N s/m]) or ``β`` (parallel, [m/(N s)]) of the last sample.
    dissipated : float
        Energy the controller took out so far [J].
    active : int
        Samples on which it added damping.
    energy : float
        ``W`` after the last sample [J] (the state on diagnostics).
    """

    def __init__(self, cfg: PassivityConfig, control: bool = True) -> None:
        self.cfg = cfg
        self.control = control
        self.observer = PassivityObserver(cfg.max_gap)
        self.meter = PassivityObserver(cfg.max_gap)
        self.reset()

    def reset(self) -> None:
        self.observer.reset()
        self.meter.reset()
        self._reported: list[float] | None = None
        self.reports = 0
        self.damping = self.dissipated = self.energy = 0.0
        self.active = 0
        self._provisional = 0.0
        self._credit: float | None = None

    def configure(self, cfg: PassivityConfig) -> None:
        """New settings from the next sample on; the energies carry on."""
        self.cfg = cfg
        self.observer.max_gap = self.meter.max_gap = cfg.max_gap

    @property
    def source(self) -> PassivityObserver:
        """The observer ``W`` is taken from (``observe``)."""
        return self.meter if self.cfg.observe == 'device' else self.observer

    def _available(self, credit: float | None) -> float:
        return self.source.available(credit, self.cfg.energy_cap)

    def measure(self, position: Sequence[float], force: Sequence[float]) -> None:
        """One state report of the device: its `position` and the `force` it was applying
        to the hand (what the hardware reads back: the command written after the previous
        report).  The interval since the previous report exchanged that force times the
        displacement, out of the network [J]; a non-finite report is skipped (the next one
        measures from the last good one)."""
        x = [float(a) for a in position]
        f = [float(a) for a in force]
        if not all(math.isfinite(a) for a in x + f) or len(x) != len(f):
            return
        if self._reported is not None:
            self.meter.add_energy(_dot(f, [a - b for a, b in zip(x, self._reported)]))
        self._reported = x
        self.reports += 1
        if self.cfg.observe == 'device':
            self.energy = self._available(self._credit)

    def step(self, t_ns: int, force: Sequence[float], velocity: Sequence[float],
             credit: float | None = None) -> tuple[list[float], list[float]]:
        """Correct one sample and observe what is then exchanged.

        Parameters
        ----------
        t_ns : int
            Stamp of the sample [ns], any monotonic clock.
        force, velocity : sequences of floats
            What the network applies to the outside at the port, and the port's velocity.
        credit : float or None
            Energy this port may give out in total [J]: None = its own input energy (one
            port); the other port's input energy as received (two ports across a channel).

        Returns
        -------
        force, velocity : lists of floats
            Series form: the force with ``-α v`` added, the velocity as given; parallel
            form: the force as given, the velocity with ``-β f`` added.
        """
        cfg, obs = self.cfg, self.observer
        f = [float(x) for x in force]
        v = [float(x) for x in velocity]
        dt = obs.period(t_ns)
        w = self._available(credit)
        p = _dot(f, v)
        gain = 0.0
        if self.control and dt > 0.0 and w < 0.0 and cfg.debt == 'withhold':
            # in debt: render no force (velocity) of the network's, only the damping that
            # pays; a force exchanges energy on a guess of the coming motion, none exchanges
            # none
            if cfg.form == SERIES:
                f = [0.0] * len(f)
            else:
                v = [0.0] * len(v)
            p = 0.0
        if self.control and dt > 0.0 and p * dt > w:
            deficit = p * dt - w
            # the gain that cancels the output (never more force, never a reversed one) is
            # not capped; what pays a deficit beyond it (W < 0) is a real damper, capped
            if cfg.form == SERIES:
                vv = _dot(v, v)
                if vv > cfg.velocity_threshold ** 2:
                    gain = min(deficit / (dt * vv), max(0.0, p / vv) + cfg.max_damping)
                    f = [a - gain * b for a, b in zip(f, v)]
                    if cfg.max_force > 0.0:
                        mag = math.sqrt(_dot(f, f))
                        if mag > cfg.max_force:
                            f = [a * cfg.max_force / mag for a in f]
            else:
                ff = _dot(f, f)
                if ff > cfg.force_threshold ** 2:
                    gain = min(deficit / (dt * ff), max(0.0, p / ff) + cfg.max_admittance)
                    v = [b - gain * a for a, b in zip(f, v)]
        p2 = _dot(f, v)
        if not math.isfinite(p2):  # cannot happen with finite inputs; never pass it on
            raise ValueError(f'non-finite exchange f={f} v={v}')
        obs.add(p2, dt)
        self._provisional, self._credit = p2 * dt, credit
        self.damping = gain
        if gain > 0.0:
            self.active += 1
            self.dissipated += (p - p2) * dt
        self.energy = self._available(credit)
        return f, v

    def settle(self, energy: float) -> None:
        """Replace the last sample's energy, counted as ``f · v Δt`` when it was decided, by
        what the period really exchanged once it is over [J out of the network]: the
        held force times the measured displacement at a device (exact for a force held
        over the period), the mean of the contact force at both ends times the
        displacement at a spring.  Any excess this reveals is a deficit the next samples
        pay."""
        obs = self.observer
        if self._provisional > 0.0:
            obs.e_out -= self._provisional
        else:
            obs.e_in += self._provisional
        obs.add_energy(energy)
        self._provisional = energy
        self.energy = self._available(self._credit)
