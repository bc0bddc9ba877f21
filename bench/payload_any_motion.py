"""Weighing on any motion: one tare, three loaded swings of different carry pose, swing
angle and swing time; the tare models compared, and the load centre's sensitivity
(docs/payload.md, "Weighing on any motion" and "Load centre").

    PYTHONPATH=. .venv/bin/python bench/payload_any_motion.py [--json]

Runs the whole cycle offline (the same core objects as the nodes' lockstep graph) with the
tare swing in the dig's carry pose (1.5708 rad in 3.5 s) and three loaded cycles that each
carry in another pose, swing another angle and take another time (``VARIED``), on five
models: exact, the mismatch preset (10 % light links, encoder noise), the same without the
noise, and two per-link mismatches (every link wrong by another amount; mass and inertia
wrong apart).  Weighs each run as the observer node does with each ``payload.tare_model``
(``links``, ``arm``, ``motion``) and without a tare.  Then the load-centre sensitivity: the
estimator's assumed ``payload.com`` moved 5 cm along the bucket frame's x and z against
the plant's, on the exact and the mismatch runs, and on the presets' own cycle (two buckets
carried as the tare was).  Prints the tables and the load average
(the figures are simulated, not timed: load does not change them; the CPU per sample is
timed).
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from backhoe_dob.core.build import make_nominal_model
from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.payload import TARE_MODELS, weigh_run, weighing_table
from backhoe_dob.core.sim.simulator import simulate

#: Three loaded cycles unlike the tare (carry pose 0.90, 0.45 m, -4.19 rad; 1.5708 rad in
#: 3.5 s) and unlike each other.
VARIED = {'swing_dump.cycles': 3, 'swing_dump.swing_angles': [1.2, 0.6, 1.5],
          'swing_dump.swing_times': [2.5, 1.5, 3.5],
          'swing_dump.carry_poses': [1.2, 0.7, -4.05, 0.7, 0.2, -4.25, 1.0, 1.0, -4.1]}
NOISELESS = {'position_noise': 0.0, 'velocity_noise': 0.0}
CASES = {
    'exact': ('dig-swing-dump', {}),
    'mismatch + noise': ('dig-swing-dump-mismatch', {}),
    'mismatch, no noise': ('dig-swing-dump-mismatch', NOISELESS),
    'per-link + noise': ('dig-swing-dump-mismatch', {
        'nominal_mass_scale': [1.0, 0.8, 0.95, 0.75],
        'nominal_inertia_scale': [0.9, 0.8, 0.95, 0.75]}),
    'per-link, m ≠ I, no noise': ('dig-swing-dump-mismatch', {
        **NOISELESS, 'nominal_mass_scale': [1.0, 0.8, 0.95, 0.75],
        'nominal_inertia_scale': [0.8, 1.0, 0.9, 0.9]}),
}
SHIFTS = {'5 cm forward (+x)': (0.05, 0.0), '5 cm back (−x)': (-0.05, 0.0),
          '5 cm up (+z)': (0.0, 0.05), '5 cm down (−z)': (0.0, -0.05)}


def weigh(cfg, run, **changes):
    """Rows of weighing_table, the tare model's coefficients and the CPU per sample."""
    cfg = cfg.replace(**changes) if changes else cfg
    start = time.process_time()
    est, _ = weigh_run(cfg, make_nominal_model(cfg), run.t, run.q, run.v, run.tau_dis_hat)
    cpu = (time.process_time() - start) / len(run.t)
    rows = weighing_table(est.weighings, lambda t_ns: run.payload[int(round(t_ns * 1e-6))])
    if not cfg.swing_dump.tare:  # the first outward swing is the (empty) tare swing
        rows = [dict(r, cycle=r['cycle'] - 1) for r in rows[1:]]
    return rows, est.tare_coefficients.tolist(), cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--json', action='store_true', help='print the results as JSON')
    args = ap.parse_args()
    out: dict = {'load_before': os.getloadavg(), 'cases': {}, 'centre': {}}
    runs = {}
    for name, (preset, extra) in CASES.items():
        cfg = load_config(preset=preset, overrides={**VARIED, **extra})
        run = runs[name] = (cfg, simulate(cfg))
        case = out['cases'][name] = {}
        for model in TARE_MODELS:
            case[model] = weigh(*run, **{'payload.tare_model': model})
        case['no tare'] = weigh(*run, **{'swing_dump.tare': False})
    for preset in ('dig-swing-dump', 'dig-swing-dump-mismatch'):  # the default cycle
        cfg = load_config(preset=preset)
        runs[preset] = (cfg, simulate(cfg))
    for name in ('exact', 'mismatch + noise', 'dig-swing-dump', 'dig-swing-dump-mismatch'):
        cfg, run = runs[name]
        com = np.array(cfg.payload.com)
        for what, (dx, dz) in SHIFTS.items():
            moved = (com + [dx, 0.0, dz]).tolist()
            out['centre'].setdefault(what, {})[name] = weigh(cfg, run,
                                                             **{'payload.com': moved})[0]
    out['load_after'] = os.getloadavg()
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print('Weighing with one tare, three loaded swings of different carry pose, swing angle '
          'and swing time (error % at the end of each swing; true 130.000 kg each)')
    print('| model | tare model | bucket 1 (1.2 rad, 2.5 s) | bucket 2 (0.6 rad, 1.5 s) '
          '| bucket 3 (1.5 rad, 3.5 s) | worst | tare read | CPU/sample |')
    print('|---|---|---|---|---|---|---|---|')
    for name, case in out['cases'].items():
        for model, (rows, coef, cpu) in case.items():
            cells = [f'{r["estimated_kg"]:.3f} ± {r["std_kg"]:.3f}, {r["error_pct"]:+.4f} %'
                     for r in rows]
            worst = max(abs(r['error_pct']) for r in rows)
            tare = rows[0].get('tare_kg')
            print(f'| {name} | {model} | ' + ' | '.join(cells) + f' | **{worst:.4f} %** | '
                  + ('–' if tare is None else f'{tare:+.3f} kg') + f' | {cpu * 1e6:.1f} µs |')
        coef = case['links'][1]
        print(f'|  | links: fitted errors {", ".join(f"{c:+.3f}" for c in coef)} '
              '(swing, boom, stick, bucket) | | | | | | |')
    print('\nLoad centre: the estimator\'s payload.com moved against the plant\'s (tare model '
          'links; error % per bucket)')
    print('| assumed centre | varied, exact: buckets 1 / 2 / 3 | varied, mismatch + noise '
          '| default cycle, exact: buckets 1 / 2 | default cycle, mismatch + noise |')
    print('|---|---|---|---|---|')
    for what, by in out['centre'].items():
        cells = [' / '.join(f'{r["error_pct"]:+.2f} %' for r in by[name])
                 for name in ('exact', 'mismatch + noise', 'dig-swing-dump',
                              'dig-swing-dump-mismatch')]
        print(f'| {what} | ' + ' | '.join(cells) + ' |')
    print(f'\nload average {out["load_before"][0]:.1f} before, {out["load_after"][0]:.1f} '
          f'after ({os.cpu_count()} CPUs)')


if __name__ == '__main__':
    main()
