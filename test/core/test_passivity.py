"""Time-domain passivity (core/operator/passivity.py), the virtual hand and the delayed
bilateral loop (core/sim/delayed_teleop.py)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from backhoe_dob.core.operator.passivity import (PARALLEL, SERIES, PassivityConfig,
                                                 PassivityObserver, PassivityPort)
from backhoe_dob.core.operator.virtual_hand import HandParams, VirtualHand
from backhoe_dob.core.sim.delayed_teleop import (DelayedChannel, TeleopSetup, run_teleop,
                                                 unstable)

MS = 1_000_000


def test_the_observer_integrates_the_exchange_with_its_stamps():
    """Scripted exchange, irregular periods, a late stamp and a gap; the energy by hand:
    sample k adds f_k · v_k (t_k - t_{k-1}), the positive part out, the negative in."""
    obs = PassivityObserver(max_gap=0.05)
    script = [  # t [ms], force (3,), velocity (3,)
        (0, (1.0, 0.0, 0.0), (0.5, 0.0, 0.0)),    # first: no period, adds nothing
        (1, (2.0, 1.0, 0.0), (0.5, 0.2, 0.0)),    # 1.2 W * 1 ms out
        (3, (-2.0, 0.0, 0.0), (0.4, 0.0, 1.0)),   # -0.8 W * 2 ms in
        (3, (9.0, 0.0, 0.0), (9.0, 0.0, 0.0)),    # stamp did not advance: nothing
        (2, (9.0, 0.0, 0.0), (9.0, 0.0, 0.0)),    # stamp went back: nothing
        (3.5, (1.0, 1.0, 1.0), (0.1, 0.2, 0.3)),  # 0.6 W * 0.5 ms out
        (203.5, (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),  # -1 W over a 200 ms gap: 50 ms counted
    ]
    for t, f, v in script:
        obs.observe(int(t * MS), f, v)
    e_out = 1.2e-3 + 0.6 * 0.5e-3
    e_in = 0.8 * 2e-3 + 1.0 * 0.05
    assert obs.e_out == pytest.approx(e_out, rel=1e-12)
    assert obs.e_in == pytest.approx(e_in, rel=1e-12)
    assert obs.available() == pytest.approx(e_in - e_out, rel=1e-12)
    assert obs.late == 2 and obs.gaps == 1


def _active_port(control: bool, steps: int = 400, **kw) -> PassivityPort:
    """A port that first takes 1.98 mJ from the outside (99 periods of 20 mW: the first
    sample has no period), then gives out 10 mW steadily (an active network: a delayed
    spring giving back more than it got)."""
    port = PassivityPort(PassivityConfig(**kw), control=control)
    for k in range(steps):
        t = k * MS
        if k < 100:
            port.step(t, [-0.4, 0.0, 0.0], [0.05, 0.0, 0.0])   # 20 mW in
        else:
            port.step(t, [0.2, 0.0, 0.0], [0.05, 0.0, 0.0])    # 10 mW out
    return port


def test_the_controller_dissipates_exactly_the_excess_of_an_active_port():
    free = _active_port(control=False)
    assert free.energy == pytest.approx(1.98e-3 - 300 * 1e-5, rel=1e-9) and free.energy < 0
    port = _active_port(control=True)
    # 1.98 mJ of credit pays 198 samples of output; the rest is damped away exactly:
    # the energy ends at zero, not below (active) and not above (over-dissipation)
    assert port.energy >= 0.0
    assert port.energy == pytest.approx(0.0, abs=1e-15)
    assert port.dissipated == pytest.approx(-free.energy, rel=1e-9)
    assert port.observer.e_out == pytest.approx(1.98e-3, rel=1e-9)
    assert port.active in (102, 103)  # only once the credit is spent (rounding at the edge)
    # the damping the last sample needed: f v = 0 -> alpha = f / v
    assert port.damping == pytest.approx(0.2 / 0.05, rel=1e-9)


def test_the_damping_cap_and_the_velocity_threshold_limit_what_the_controller_does():
    # below the threshold nothing is corrected (the deficit waits), above it the cap holds
    slow = _active_port(control=True, velocity_threshold=0.1)
    assert slow.active == 0 and slow.energy < 0
    port = PassivityPort(PassivityConfig(max_damping=1.0, debt='damp'))
    port.step(0, [0.0], [0.1])
    f, _ = port.step(MS, [0.0], [0.1])  # no credit, no output: nothing to do
    assert f == [0.0] and port.active == 0
    port.observer.e_out += 1e-3  # a debt of 1 mJ
    f, _ = port.step(2 * MS, [0.5], [0.1])
    # the part that cancels the output (alpha = f/v = 5) is not capped, the damper beyond it
    # is: 5 + 1 N s/m
    assert port.damping == pytest.approx(6.0) and f[0] == pytest.approx(0.5 - 0.6)


def test_in_debt_the_withholding_controller_renders_only_damping():
    port = PassivityPort(PassivityConfig(debt='withhold', max_damping=10.0))
    port.step(0, [0.0], [0.1])
    port.observer.e_out += 1e-3
    f, _ = port.step(MS, [-2.0], [0.1])  # an input-looking force, but the port owes energy
    assert f[0] == pytest.approx(-1.0)    # -alpha v with alpha = 1e-3 / (1e-3 * 0.01) = 100,
    assert port.damping == 10.0           # capped at 10: -1 N, none of the -2 N
    assert port.energy == pytest.approx(-1e-3 + 1.0 * 0.1 * 1e-3)


def test_the_parallel_form_corrects_the_velocity():
    port = PassivityPort(PassivityConfig(form=PARALLEL, force_threshold=0.0))
    port.step(0, [2.0], [0.0])
    f, v = port.step(MS, [2.0], [0.5])  # 1 W out with no credit: the velocity goes
    assert f == [2.0] and v[0] == pytest.approx(0.0, abs=1e-12)
    assert port.energy == pytest.approx(0.0, abs=1e-15)


def test_across_a_channel_the_port_gives_out_at_most_the_credit_received():
    """The two-port form: the credit is the other side's input energy as it arrives."""
    port = PassivityPort(PassivityConfig(velocity_threshold=0.0))
    for k in range(300):  # 10 mW out; 1 mJ put in at the other side, arrived after 50 ms
        port.step(k * MS, [0.2], [0.05], credit=0.0 if k < 50 else 1e-3)
    assert port.observer.e_out == pytest.approx(1e-3, rel=1e-9)
    assert port.energy == pytest.approx(0.0, abs=1e-15)
    assert port.observer.e_in == 0.0  # nothing of its own: all from the credit


def test_the_bridge_maps_the_commanded_twist_back_to_the_hand():
    """The bridge's port velocity inverts the driver's mapping, for the Touch map and for a
    map that drops an axis (the pseudo-inverse: nothing along it)."""
    from backhoe_dob.core.config import PARAMS
    from backhoe_dob.core.operator.haptic import HapticConfig, bucket_velocity_from_hand
    values = {p.name: p.default for p in PARAMS}
    values['haptic.teleop_gain'] = 2.5
    hc = HapticConfig.from_values(values)
    v_hand = np.array([0.03, -0.1, 0.2])
    v_b = bucket_velocity_from_hand(hc.axis_map, v_hand, 2.5)
    np.testing.assert_allclose(hc.hand_map @ v_b, v_hand, atol=1e-12)
    values['haptic.axis_map'] = [1.0, 0, 0, 0, 0, 0, 0, 0, 1.0]  # device y unused
    flat = HapticConfig.from_values(values)
    np.testing.assert_allclose(flat.hand_map @ [0.5, 0.7, 1.0], [0.2, 0.0, 0.4], atol=1e-12)


def test_energy_cap_forgets_credit_above_it():
    port = PassivityPort(PassivityConfig(energy_cap=1e-3))
    for k in range(200):
        port.step(k * MS, [-1.0], [0.05])  # 50 mW in for 0.2 s: 10 mJ
    assert port.energy == pytest.approx(1e-3)
    assert port.observer.forgotten == pytest.approx(9e-3 - 0.05e-3, rel=1e-6)


def test_settle_replaces_the_sampled_energy_by_the_measured_one():
    port = PassivityPort(PassivityConfig(), control=False)
    port.step(0, [1.0], [0.0])
    port.step(MS, [1.0], [0.1])   # counted 0.1 mJ out
    port.settle(-0.05e-3)         # the hand in fact moved back: 0.05 mJ in
    assert port.observer.e_out == pytest.approx(0.0, abs=1e-18)
    assert port.observer.e_in == pytest.approx(0.05e-3)


def test_a_bad_form_or_bound_is_refused():
    with pytest.raises(ValueError):
        PassivityConfig(form='both')
    with pytest.raises(ValueError):
        PassivityConfig(max_damping=0.0)
    with pytest.raises(ValueError):
        PassivityConfig(debt='forget')
    with pytest.raises(ValueError):
        PassivityConfig(observe='guess')


def test_the_virtual_hand_settles_where_its_spring_balances_the_force():
    p = HandParams()
    hand = VirtualHand(p)
    for _ in range(5000):
        x, v = hand.step((-1.0, 0.5, 0.0), (0.01, 0.0, 0.0))
    np.testing.assert_allclose(x, [0.01 - 1.0 / p.hand_stiffness, 0.5 / p.hand_stiffness, 0.0],
                               atol=1e-9)
    assert np.all(np.abs(v) < 1e-9)
    # undamped, the symplectic step keeps the oscillation's energy (no growth of its own)
    free = VirtualHand(HandParams(hand_damping=0.0, device_damping=0.0), x0=(0.01, 0, 0))
    xs = [free.step((0, 0, 0), (0, 0, 0))[0][0] for _ in range(20000)]  # 20 s, 38 cycles
    assert max(abs(x) for x in xs[-2000:]) == pytest.approx(0.01, rel=0.01)


def test_the_channel_delays_jitters_loses_and_keeps_the_newest():
    import random
    ch = DelayedChannel(0.010, jitter=0.1, loss=0.05, rng=random.Random(3))
    got = []
    for k in range(2000):
        ch.send(k * 1e-3, (k,))
        m = ch.receive(k * 1e-3)
        got.append(-1 if m is None else m[0])
    lag = [k - g for k, g in enumerate(got) if g >= 0]
    assert 9 <= min(lag) and max(lag) <= 20  # 9-11 ms, more after a loss
    assert all(b >= a for a, b in zip(got, got[1:]))  # never an older packet after a newer
    assert 50 < ch.lost < 150


#: The stated tolerance of "passive" [J]: the energy a 3 N hold can do within one 1 ms period
#: on the 0.55 kg hand (F² ΔT² / m = 16 µJ), three times.
TOL = 5e-5


@pytest.mark.parametrize('loss', [0.0, 0.05])
def test_a_stiff_contact_across_20_ms_is_stable_with_tdpa_and_oscillates_without(loss):
    """Round trip 20 ms (10 % jitter): without the controller the hand bounces on the
    contact for good and the link gives out energy; with it the observed energy stays above
    -TOL, the hand is held within a centimetre of where it aims and settles."""
    off = run_teleop(TeleopSetup(rtt=0.020, loss=loss, tdpa=False))
    assert unstable(off, TOL)
    assert math.isinf(off.decay_time()) and off.min_observed < -0.1  # -0.4 J
    on = run_teleop(TeleopSetup(rtt=0.020, loss=loss, tdpa=True))
    assert not unstable(on, TOL)
    assert on.min_observed >= -TOL and on.max_excursion < 0.010 and on.decay_time() < 1.0
    assert on.transparency < 0.2


def test_with_the_exact_observer_the_exact_energy_stays_passive_at_200_ms():
    s = TeleopSetup(rtt=0.200, loss=0.05, settle=True)
    on = run_teleop(dataclasses.replace(s, port=dataclasses.replace(s.port, debt='withhold')))
    assert on.min_energy >= -TOL and on.max_excursion < 0.010
    assert not math.isinf(on.decay_time())
    off = run_teleop(TeleopSetup(rtt=0.200, loss=0.05, tdpa=False))
    assert off.min_energy < -0.1 and math.isinf(off.decay_time())


def test_measure_counts_the_reported_force_over_the_displacement_it_made():
    """The device's own reports: each interval exchanged the force the report reads back
    times the displacement since the previous one (out of the network when along it); a
    non-finite report is skipped and the next one measures from the last good one."""
    port = PassivityPort(PassivityConfig(observe='device'), control=False)
    port.measure([0.0, 0.0], [5.0, 0.0])             # the first: a reference only
    port.measure([0.001, 0.0], [2.0, 1.0])           # 2 N along 1 mm: 2 mJ out
    assert port.meter.e_out == pytest.approx(2e-3) and port.meter.e_in == 0.0
    port.measure([float('nan'), 0.0], [2.0, 1.0])    # skipped
    port.measure([0.0, 0.002], [3.0, -1.0])          # from (1 mm, 0): 3*-1e-3 - 1*2e-3
    assert port.meter.e_in == pytest.approx(5e-3)
    assert port.energy == pytest.approx(3e-3) and port.reports == 3
    assert port.observer.e_in == port.observer.e_out == 0.0  # the sampled side saw nothing


def test_the_device_observer_damps_what_the_device_reports_though_the_samples_look_passive():
    """The samples the port exchanges say input (force against the velocity it was given),
    the device reports that its force pushed the hand along: observe='device' believes the
    device and damps; observe='sample' does not."""
    def run(observe):
        port = PassivityPort(PassivityConfig(observe=observe, max_damping=50.0))
        out = []
        for k in range(50):
            port.measure([1e-4 * k], [1.0])           # pushed along: 0.1 mJ a period out
            f, _ = port.step(k * MS, [1.0], [-0.1])   # the stale velocity says "input"
            out.append(f[0])
        return port, out
    device, f_device = run('device')
    sample, f_sample = run('sample')
    assert sample.energy > 0 and sample.active == 0 and f_sample[-1] == 1.0
    assert device.active > 0 and f_device[-1] > 1.0   # damping against the stale velocity
    assert device.energy < 0 < sample.energy           # the report is what it believes


#: The hop the DDS loop has between the device and the bridge's port (each way, periods):
#: measured there as 2-3 ms both ways together (docs/frontends.md).
HOP = 2
#: The bridge's port defaults (haptic.tdpa_*).
BRIDGE_PORT = PassivityConfig(velocity_threshold=1e-3, max_damping=20.0, energy_cap=0.01)


def test_across_a_hop_the_sampled_observer_lets_the_contact_oscillate_and_the_device_one_settles():
    """A driver over DDS: the port's velocity arrives and its force lands a few periods
    late.  Sampled, the observer still sees input while the hand is pushed out, and the
    contact bounces for good (20 ms round trip); credited with the device's reports the
    controller settles the contact, the energy's deficit bounded at 30 mJ (without any
    controller the link gives out half a joule)."""
    base = TeleopSetup(rtt=0.020, hop=HOP, port=BRIDGE_PORT, seconds=6.0)
    off = run_teleop(dataclasses.replace(base, tdpa=False))
    sampled = run_teleop(base)
    device = run_teleop(dataclasses.replace(base, observe='device'))
    assert math.isinf(off.decay_time()) and off.min_energy < -0.3
    assert math.isinf(sampled.decay_time()) and sampled.min_observed >= -TOL
    assert sampled.min_energy < -0.03                   # what the hand really got
    assert device.decay_time() < 2.0 and device.max_excursion < 0.010
    assert device.min_observed == pytest.approx(device.min_energy, abs=1e-3)  # exact at last
    assert device.min_energy > -0.03
