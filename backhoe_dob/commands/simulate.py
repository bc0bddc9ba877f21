"""``backhoe-dob simulate``: the dig cycle offline, in one process, no ROS."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..core.config import PARAMS
from ..core.metrics import format_table, metrics_json, run_metrics
from ..core.control.payload import format_cycles, weigh_run, weighing_table
from ..core.sim.simulator import SimulationResult, simulate
from ..core.build import make_nominal_model
from .common import (Progress, add_config_arguments, config_from_args, print_json,
                     refuse_unread)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument('--compare', action='store_true',
                   help='also run the other case (with/without observer) and show both')
    p.add_argument('--plots', metavar='DIR', help='write Figs. 6-9 as PNG (runs both cases)')
    p.add_argument('--bag', metavar='DIR', help='record the run as a rosbag2 MCAP bag')
    p.add_argument('--json', action='store_true', help='print one JSON object')


def series(r: SimulationResult) -> dict:
    return {'t': r.t, 'q': r.q, 'q_d': r.q_d, 'tau_dis': r.tau_dis,
            'tau_dis_hat': r.tau_dis_hat}


def label(dob: bool) -> str:
    return 'CTC + DOB' if dob else 'CTC alone'


def _payload_cycles(cfg, result: SimulationResult) -> list[dict]:
    """Per loaded swing, estimated vs true payload (dig-swing-dump only), as the observer
    node would weigh the run."""
    if cfg.cycle != 'dig-swing-dump':
        return []
    est, _ = weigh_run(cfg, make_nominal_model(cfg), result.t, result.q, result.v,
                       result.tau_dis_hat)
    return weighing_table(est.weighings,
                          lambda t_ns: result.payload[int(round(t_ns / (cfg.dt * 1e9)))],
                          est.tare_model)


def simulate_config(args: argparse.Namespace):
    """The configuration simulate runs, every ``--set`` that would not take effect refused:
    the offline run reads the loop's values; with ``--bag``, the recorder's settings too."""
    cfg = config_from_args(args)
    refused = {'bag_path': 'give the bag directory as --bag'}
    if not args.bag:
        refused.update((p.name, 'a setting of the bag: with --bag only')
                       for p in PARAMS if p.reader == 'recorder')
    refuse_unread(args, cfg, {'offline', 'recorder'} if args.bag else {'offline'},
                  'simulate' + (' --bag' if args.bag else ''), refused)
    return cfg


def run(args: argparse.Namespace) -> int:
    cfg = simulate_config(args)
    if args.bag:
        from ..sim_bag import simulate_to_bag
        result = simulate_to_bag(cfg, args.bag, progress=Progress(
            'simulate', cfg.run_duration, enabled=None if not args.json else False))
    else:
        result = simulate(cfg, progress=Progress(
            'simulate', cfg.run_duration, enabled=None if not args.json else False))
    results = {cfg.use_dob: result}
    if args.compare or args.plots:
        other = cfg.replace(use_dob=not cfg.use_dob)
        results[other.use_dob] = simulate(other)
    metrics = {dob: run_metrics(r.joint_names, r.q, r.q_d, r.tau_dis, r.tau_dis_hat)
               for dob, r in results.items()}
    main = metrics[cfg.use_dob]
    payload = _payload_cycles(cfg, result)
    energy = []
    if result.hydraulic is not None:
        from ..core.sim.hydraulic_plant import energy_per_cycle
        energy = energy_per_cycle(cfg, result)
    if args.plots:
        from ..plots import plot_runs
        paths = plot_runs({label(d): series(results[d]) for d in (True, False)},
                          result.joint_names, args.plots,
                          title=args.preset or Path(args.params or 'default').stem)
    if args.json:
        extra = {}
        if len(results) > 1:
            o = metrics[not cfg.use_dob]
            extra['other'] = metrics_json(o, preset=args.preset, dob=not cfg.use_dob,
                                          sim_seconds=results[not cfg.use_dob].sim_seconds,
                                          wall_seconds=results[not cfg.use_dob].wall_seconds)
        print_json(metrics_json(main, preset=args.preset, dob=cfg.use_dob,
                                sim_seconds=result.sim_seconds,
                                wall_seconds=result.wall_seconds,
                                engine=cfg.engine, **extra,
                                **({'payload_cycles': payload} if payload else {}),
                                **({'energy_cycles': energy} if energy else {})))
        return 0
    order = sorted(results, reverse=True)
    print(f'preset: {args.preset or "(parameter file)"}   engine: {cfg.engine}   '
          f'dt: {cfg.dt * 1e3:g} ms   sim: {result.sim_seconds:.2f} s   wall: '
          f'{result.wall_seconds:.2f} s ({result.sim_seconds / result.wall_seconds:.1f}x '
          'real time)')
    print(format_table([(label(d), metrics[d]) for d in order]))
    if payload:
        print(format_cycles(payload))
    if energy:
        from ..core.sim.hydraulic_plant import format_energy
        print(format_energy(energy))
    if args.plots:
        print('plots: ' + ', '.join(str(p) for p in paths))
    if args.bag:
        print(f'bag: {args.bag}')
    sys.stdout.flush()
    return 0
