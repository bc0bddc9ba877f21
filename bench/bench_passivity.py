"""Time-domain passivity across a delayed link, offline (no DDS, no hardware): the virtual
operator and device of ``core.operator.virtual_hand`` against a stiff soil contact across
``core.sim.delayed_teleop``'s channel (delay, 10 % jitter, loss), 4 s per run, 1 kHz.

For every round-trip delay and loss, three ways of running the device's port:

- ``off``: the passivity observer only;
- ``guard``: the haptic bridge's default, no force along the device's motion (observer only);
- ``tdpa``: Hannaford & Ryu's series controller on the sampled observer ``ΔT Σ f_k v_k``,
  a deficit paid by damping on top of the force (``debt: damp``, what the haptic bridge runs
  by default with ``haptic.passivity: tdpa``);
- ``tdpa exact``: the observer settled with the exact energy of the held force,
  ``f_k (x_{k+1} - x_k)``, and while in debt only the damping rendered (``debt: withhold``);
- ``tdpa device``: the series controller credited with the device's own reports (its
  position and the force it was applying, ``observe='device'``: what the bridge does with
  a driver that reports its force, ``haptic.tdpa_observer``), and the same with ``debt:
  withhold``.

``--hop N`` puts N periods each way between the port and the device (a driver over DDS:
the port's velocity arrives late and its force lands late); ``--bridge-port`` runs the port
with the bridge's defaults (``haptic.tdpa_*`` from the parameter table) instead of the
bench's noise-free virtual device's (velocity threshold 0.1 mm/s, damping cap 200 N s/m).

Columns: the least observed energy and the least exact energy [mJ] (passive: >= 0); the
largest distance of the device from where the operator aims it [mm]; the time from first
contact until the device stays within 0.5 mm of where it rests ("sustained": still
oscillating in the last 0.5 s); transparency, RMS(force rendered - remote reaction at the
same instant) after contact, as % of the peak remote force; the delay floor, what that
would be for a rendering that only delayed the remote force by RTT/2 (and clipped it to the
device's limit): the link's share of the error; energy the controller dissipated [mJ].  Then, without a controller, the least round-trip delays (1 ms steps) at
which the loop gives out energy and at which it no longer settles.  Deterministic (seeded jitter and loss); the load average
is printed with the table because the figures are the same under any load.

Run from the repository root::

    PYTHONPATH=. .venv/bin/python bench/bench_passivity.py
    PYTHONPATH=. .venv/bin/python bench/bench_passivity.py --rtt 0 20 100 200 --loss 0 0.05 --json
    PYTHONPATH=. .venv/bin/python bench/bench_passivity.py --hop 2 --bridge-port --seconds 6
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backhoe_dob.core.sim.delayed_teleop import TeleopSetup, run_teleop, unstable  # noqa: E402

MODES = {'off': dict(tdpa=False),
         'guard': dict(tdpa=False, guard=True),
         'tdpa': dict(tdpa=True, settle=False, debt='damp'),
         'tdpa exact': dict(tdpa=True, settle=True, debt='withhold'),
         'tdpa device': dict(tdpa=True, observe='device'),
         'tdpa device withhold': dict(tdpa=True, observe='device', debt='withhold')}
#: Observed energy below this counts as active for the instability search [J].
TOL = 5e-5


def bridge_port():
    """The haptic bridge's port settings, from the parameter table's defaults."""
    from backhoe_dob.core.config import SuiteConfig
    from backhoe_dob.core.operator.haptic import HapticConfig
    return HapticConfig.from_values(SuiteConfig.from_values({}).values).tdpa


def setup(rtt: float, loss: float, mode: str, seconds: float, hop: int = 0,
          port=None) -> TeleopSetup:
    m = dict(MODES[mode])
    debt = m.pop('debt', None)
    s = TeleopSetup(rtt=rtt, loss=loss, seconds=seconds, hop=hop, **m)
    if port is not None:
        s = dataclasses.replace(s, port=port)
    if debt:
        s = dataclasses.replace(s, port=dataclasses.replace(s.port, debt=debt))
    return s


def row(rtt: float, loss: float, mode: str, seconds: float, hop: int = 0, port=None) -> dict:
    s = setup(rtt, loss, mode, seconds, hop, port)
    r = run_teleop(s)
    return dict(delay_floor_pct=r.delay_floor(rtt / 2, s.max_force) * 100,rtt_ms=rtt * 1e3, loss=loss, mode=mode,
                min_observed_mj=r.min_observed * 1e3, min_exact_mj=r.min_energy * 1e3,
                max_excursion_mm=r.max_excursion * 1e3, decay_s=r.decay_time(),
                transparency_pct=r.transparency * 100, dissipated_mj=r.dissipated * 1e3)


def onset(loss: float, seconds: float, hi_ms: int = 40, hop: int = 0
          ) -> tuple[float | None, float | None]:
    """Least RTTs [s] (1 ms steps) at which the loop without a controller gives out energy
    (observed below ``-TOL``) and at which it no longer settles (sustained oscillation)."""
    active = sustained = None
    for ms in range(0, hi_ms + 1):
        r = run_teleop(setup(ms * 1e-3, loss, 'off', seconds, hop))
        if active is None and unstable(r, TOL):
            active = ms * 1e-3
        if math.isinf(r.decay_time()):
            return active, ms * 1e-3
    return active, sustained


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rtt', type=float, nargs='+', default=[0, 20, 100, 200],
                    help='round-trip delays [ms]')
    ap.add_argument('--loss', type=float, nargs='+', default=[0.0, 0.05])
    ap.add_argument('--seconds', type=float, default=4.0)
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--hop', type=int, default=0,
                    help='periods each way between the port and the device')
    ap.add_argument('--bridge-port', action='store_true',
                    help="the port with the bridge's defaults (haptic.tdpa_*)")
    ap.add_argument('--modes', nargs='+', choices=list(MODES), default=list(MODES))
    args = ap.parse_args(argv)
    port = bridge_port() if args.bridge_port else None
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rows = [row(rtt * 1e-3, loss, mode, args.seconds, args.hop, port)
            for loss in args.loss for rtt in args.rtt for mode in args.modes]
    onsets = {loss: onset(loss, args.seconds, hop=args.hop) for loss in args.loss}
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()
    if args.json:
        print(json.dumps(dict(rows=rows, onset_rtt_ms={
            str(k): [None if x is None else x * 1e3 for x in v] for k, v in onsets.items()},
                              load=[load0, load1], wall_s=wall), indent=1))
        return 0
    s = TeleopSetup()
    print(f'contact {s.stiffness:g} N/m (device-equivalent), device limit {s.max_force:g} N, '
          f'hand {s.hand.hand_mass:g}+{s.hand.device_mass:g} kg, '
          f'{s.hand.hand_stiffness:g} N/m, {s.hand.hand_damping:g}+{s.hand.device_damping:g} '
          f'N s/m; jitter {s.jitter:.0%}; {args.seconds:g} s per run; hop {args.hop} '
          f'period(s) each way; port: {"the bridge" if args.bridge_port else "the bench"}\'s')
    print('| RTT ms | loss | mode | min observed mJ | min exact mJ | max excursion mm | '
          'settles after s | transparency % | delay floor % | dissipated mJ |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for r in rows:
        decay = 'sustained' if math.isinf(r['decay_s']) else f'{r["decay_s"]:.2f}'
        print(f'| {r["rtt_ms"]:g} | {r["loss"]:.0%} | {r["mode"]} | '
              f'{r["min_observed_mj"]:.4g} | {r["min_exact_mj"]:.4g} | '
              f'{r["max_excursion_mm"]:.2f} | {decay} | {r["transparency_pct"]:.1f} | '
              f'{r["delay_floor_pct"]:.1f} | {r["dissipated_mj"]:.2f} |')
    for loss, (active, sustained) in onsets.items():
        def ms(x):
            return '> 40' if x is None else f'{x * 1e3:g}'
        print(f'without a controller, loss {loss:.0%}: active (observed energy < '
              f'{-TOL * 1e3:g} mJ) from RTT {ms(active)} ms, sustained oscillation from '
              f'{ms(sustained)} ms')
    print(f'wall {wall:.1f} s; load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} '
          f'before, {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} after')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
