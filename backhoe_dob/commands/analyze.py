"""``backhoe-dob analyze BAG``: Table 3 errors, Figs. 6-9 and CSV from any recorded run."""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

from ..core.metrics import format_table, metrics_json
from .common import print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('bag', help='bag directory (with or without metadata.yaml) or .mcap file')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--plots', metavar='DIR', help='write Figs. 6-9 as PNG')
    p.add_argument('--csv', metavar='DIR', help='write the aligned time series as CSV')


def write_csv(series, outdir: Path) -> Path:
    """One row per sample: t, then q, q_d, tau_dis, tau_dis_hat, tau per joint."""
    outdir.mkdir(parents=True, exist_ok=True)
    path = outdir / 'series.csv'
    names = series.joint_names
    cols = [('q', series.q), ('q_d', series.q_d), ('tau_dis', series.tau_dis),
            ('tau_dis_hat', series.tau_dis_hat), ('tau', series.tau)]
    tmp = path.with_suffix('.csv.part')
    with open(tmp, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['t'] + [f'{c}_{j}' for c, _ in cols for j in names])
        for i in range(len(series.t)):
            w.writerow([repr(float(series.t[i]))]
                       + [repr(float(a[i, j])) for _, a in cols for j in range(len(names))])
    tmp.replace(path)  # nothing half-written under the final name
    return path


def run(args: argparse.Namespace) -> int:
    from ..analysis import analyze_bag, energy_cycles, payload_cycles
    from ..core.control.payload import format_cycles
    from ..core.sim.hydraulic_plant import format_energy

    start = time.perf_counter()
    # the series (memory for the whole run) only when plots or CSV need it
    result = analyze_bag(args.bag, keep_series=bool(args.plots or args.csv))
    m = result.metrics
    payload = payload_cycles(result)
    energy = energy_cycles(args.bag, result)  # a hydraulic run's, from its pressures
    wall = time.perf_counter() - start
    notes = []
    if result.meta.get('truncated'):
        print(f'backhoe-dob analyze: note: {result.report}', file=sys.stderr)
    for note in result.notes:
        print(f'backhoe-dob analyze: note: {note}', file=sys.stderr)
    series = result.series
    if args.plots:
        from ..plots import plot_runs
        paths = plot_runs({'recorded': series.as_series()}, series.joint_names, args.plots,
                          title=Path(args.bag).name)
        notes.append('plots: ' + ', '.join(str(p) for p in paths))
    if args.csv:
        notes.append(f'csv: {write_csv(series, Path(args.csv))}')
    if args.json:
        custom = result.meta.get('custom', {})
        dob = {'true': True, 'false': False}.get(custom.get('use_dob', ''))
        print_json(metrics_json(m, preset=custom.get('preset') or None, dob=dob,
                                sim_seconds=result.sim_seconds,
                                wall_seconds=wall, samples=result.samples,
                                truncated=bool(result.meta.get('truncated')),
                                recovery=result.report, plans=result.meta['plans'],
                                uncovered=result.meta['uncovered'],
                                **({'payload_cycles': payload} if payload else {}),
                                **({'energy_cycles': energy} if energy else {})))
        return 0
    print(f'bag: {args.bag}   samples: {result.samples}   sim: {result.sim_seconds:.2f} s   '
          f'({result.report})')
    print(format_table([('recorded', m)]))
    if payload:
        print(format_cycles(payload))
    if energy:
        print(format_energy(energy))
    for line in notes:
        print(line)
    return 0
