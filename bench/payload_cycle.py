"""The dig-swing-dump cycle and its weighing: the figures and tables of docs/payload.md.

    PYTHONPATH=. .venv/bin/python bench/payload_cycle.py [--out docs/figures/payload_cycle.png]
        [--json]

Runs the ``dig-swing-dump`` preset (exact model) and ``dig-swing-dump-mismatch`` (10 % light
model, encoder noise) offline, weighs both as the observer node does (the mismatched run
also without its tare), and prints: the payload per loaded swing, Table 3 for the four
joints (with and without the observer), the peak torques against the actuator limits, the
weighing's cost per sample, and the load average. Writes the plot of estimated vs true
payload over the cycle.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from backhoe_dob.core.config import load_config
from backhoe_dob.core.metrics import format_table, run_metrics
from backhoe_dob.core.control.payload import format_cycles, weigh_run, weighing_table
from backhoe_dob.core.sim.simulator import simulate
from backhoe_dob.core.build import make_cycle, make_nominal_model


def weigh(cfg, r, *, tare=True):
    cfg = cfg if tare else cfg.replace(**{'swing_dump.tare': False})
    model = make_nominal_model(cfg)
    start = time.process_time()
    est, readings = weigh_run(cfg, model, r.t, r.q, r.v, r.tau_dis_hat)
    cpu = time.process_time() - start
    rows = weighing_table(est.weighings, lambda t_ns: r.payload[int(round(t_ns * 1e-6))])
    if not tare:  # the first outward swing is the (empty) tare swing: not a bucket
        rows = [dict(row, cycle=row['cycle'] - 1) for row in rows[1:]]
        first = min(x.cycle for x in readings)
        readings = [x for x in readings if x.cycle != first]
    return est, readings, rows, cpu / len(r.t)


def plot(path: Path, cycle, runs) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    exact = runs['exact']
    t = exact['result'].t
    fig, axes = plt.subplots(2, 1, figsize=(10, 7.2), gridspec_kw={'height_ratios': [3, 2]})
    ax = axes[0]
    shade = {'swing-out': ('#d0ebff', 'loaded swing'), 'tare-out': ('#fff3bf', 'tare swing'),
             'dump': ('#ffe3e3', 'dump'), 'dig': ('#ebfbee', 'dig')}
    seen = set()
    for ph in cycle.phases:
        if ph.name in shade:
            color, label = shade[ph.name]
            for a in axes[:1]:
                a.axvspan(ph.start, ph.end, color=color, lw=0,
                          label=None if ph.name in seen else label)
            seen.add(ph.name)
    ax.plot(t, exact['result'].payload, 'k-', lw=1.6, label='true payload (1.3 t/m³ × v_d)')
    style = {'exact': ('C0', 'estimate, exact model'),
             'tared': ('C3', 'estimate, 10 % light model + noise, tared'),
             'untared': ('C1', 'same, without the tare')}
    for key, (color, label) in style.items():
        x = runs[key]['readings']
        ax.plot([r.t_ns * 1e-9 for r in x], [r.mass for r in x], '.', ms=2.5, color=color,
                label=label)
    ax.set_ylabel('payload [kg]')
    ax.set_xlabel('time [s]')
    ax.set_xlim(0, t[-1])
    for key, (color, _) in style.items():  # the weighing at the end of each loaded swing
        for row in runs[key]['rows']:
            ax.errorbar(row['end_s'], row['estimated_kg'], yerr=row['std_kg'], fmt='o',
                        ms=4, color=color, mfc='none')
    ax.legend(fontsize=7, loc='center left', bbox_to_anchor=(0.005, 0.5))
    ax.grid(True, alpha=0.3)
    ax.set_title('dig-swing-dump: the payload over the cycle (the estimate is published '
                 'during each loaded swing)', fontsize=9)
    ax = axes[1]
    for key, (color, label) in style.items():
        x, result = runs[key]['readings'], runs[key]['result']
        for i, c in enumerate(sorted({r.cycle for r in x}), start=1):
            pts = [r for r in x if r.cycle == c]
            t0 = pts[0].t_ns
            true = np.array([result.payload[int(round(r.t_ns * 1e-6))] for r in pts])
            err = 100 * (np.array([r.mass for r in pts]) - true) / true
            ax.plot([(r.t_ns - t0) * 1e-9 for r in pts], err, color=color, lw=1,
                    ls='-' if i == 1 else '--', label=f'{label}, swing {i}')
    ax.axhspan(-1, 1, color='#d3f9d8', lw=0, label='±1 % (exact-model goal)')
    ax.axhline(3, color='#868e96', lw=0.8, ls=':', label='±3 % (mismatch goal, after tare)')
    ax.axhline(-3, color='#868e96', lw=0.8, ls=':')
    ax.set_ylim(-6, 6)
    ax.set_xlabel('time into the loaded swing\'s weighing window [s]')
    ax.set_ylabel('payload error [%]')
    ax.legend(fontsize=6.5, loc='lower right', ncol=2)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', default='docs/figures/payload_cycle.png')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args()
    out = {'loadavg_start': open('/proc/loadavg').read().split()[:3]}
    runs = {}
    tables = []
    for key, preset in (('exact', 'dig-swing-dump'), ('tared', 'dig-swing-dump-mismatch')):
        cfg = load_config(preset=preset)
        r = simulate(cfg)
        alone = simulate(cfg.replace(use_dob=False))
        est, readings, rows, cpu = weigh(cfg, r)
        runs[key] = {'cfg': cfg, 'result': r, 'readings': readings, 'rows': rows}
        m = run_metrics(r.joint_names, r.q, r.q_d, r.tau_dis, r.tau_dis_hat)
        m0 = run_metrics(alone.joint_names, alone.q, alone.q_d, alone.tau_dis,
                         alone.tau_dis_hat)
        model = make_nominal_model(cfg)
        out[key] = {'preset': preset, 'payload_cycles': rows,
                    'weigh_cpu_us_per_sample': 1e6 * cpu,
                    'position_rms_rad': m.position_rms_rad.tolist(),
                    'position_rms_rad_ctc_alone': m0.position_rms_rad.tolist(),
                    'disturbance_rms_nm': m.disturbance_rms_nm.tolist(),
                    'peak_disturbance_nm': m.peak_disturbance_nm.tolist(),
                    'peak_torque_nm': np.abs(r.tau).max(axis=0).tolist(),
                    'peak_torque_nm_ctc_alone': np.abs(alone.tau).max(axis=0).tolist(),
                    'effort_limit_nm': model.effort_limit.tolist(),
                    'sim_seconds': r.sim_seconds}
        tables.append((preset, format_table([('CTC + DOB', m), ('CTC alone', m0)]),
                       format_cycles(rows)))
        if key == 'tared':
            _, readings_u, rows_u, _ = weigh(cfg, r, tare=False)
            runs['untared'] = {'cfg': cfg, 'result': r, 'readings': readings_u,
                               'rows': rows_u}
            out['untared'] = {'payload_cycles': rows_u}
            tables.append((preset + ', no tare', '', format_cycles(rows_u)))
    plot(Path(args.out), make_cycle(runs['exact']['cfg']), runs)
    out['figure'] = args.out
    out['loadavg_end'] = open('/proc/loadavg').read().split()[:3]
    out['cpus'] = os.cpu_count()
    if args.json:
        print(json.dumps(out, indent=1, default=float))
        return
    for preset, table, cycles in tables:
        print(f'== {preset}')
        if table:
            print(table)
        print(cycles)
        key = 'exact' if preset == 'dig-swing-dump' else 'tared'
        if table:
            o = out[key]
            print('peak |tau| CTC + DOB (N m): ' + ', '.join(
                f'{j} {a:.0f} / {lim:.0f}' for j, a, lim in zip(
                    o and runs[key]['cfg'].joint_names, o['peak_torque_nm'],
                    o['effort_limit_nm'])))
            print(f'weighing: {o["weigh_cpu_us_per_sample"]:.1f} µs CPU per sample')
        print()
    print(f'figure: {args.out}   load average {" ".join(out["loadavg_start"])} -> '
          f'{" ".join(out["loadavg_end"])} ({out["cpus"]} CPUs)')


if __name__ == '__main__':
    main()
