"""``backhoe-dob tune``: search the gains for an objective over a robustness set."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import print_json
from .sweep import add_engine_arguments, add_output_arguments


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_engine_arguments(p)
    p.add_argument('--trials', type=int, metavar='N',
                   help='complete trials to reach (default: tune.trials of the spec)')
    add_output_arguments(p, no_plots='no optimization history plot')


def run(args: argparse.Namespace) -> int:
    from ..sweep.spec import SpecError, load_spec
    from ..sweep.tuning import parse_tune, run_tune
    spec = load_spec(args.spec, tune=True)
    ts = parse_tune(spec)
    if args.trials is not None and args.trials < 1:
        raise SpecError(f'--trials must be >= 1, got {args.trials}')
    ts.robust.runs()  # every robustness run validated before anything starts
    out = Path(args.out or Path('out') / 'tune' / spec.name)
    o = run_tune(ts, out, scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                 trials=args.trials, progress=args.progress, plots=not args.no_plots)
    if args.json:
        best = o.best
        print_json({'name': spec.name, 'out': str(out), 'interrupted': o.interrupted,
                    'ran': o.ran, 'wall_s': o.wall_s, 'cpu_s': o.cpu_s, 'sim_s': o.sim_s,
                    'engine': o.engine,
                    'best': None if best is None else {'trial': best.number,
                                                       'value': best.value,
                                                       'params': best.params},
                    'best_file': str(o.best_file) if o.best_file else None})
    else:
        if o.ran:
            agg = o.sim_s / o.wall_s if o.wall_s > 0 else float('nan')
            print(f'tune {spec.name}: {"interrupted: " if o.interrupted else ""}{o.ran} '
                  f'trials run, {o.sim_s:.0f} s simulated in {o.wall_s:.1f} s wall on '
                  f'{o.engine}: {agg:.0f}x real time aggregate')
        print(o.summary)
        if o.best_file:
            print(f'best gains ({o.best_file}):')
            print(o.best_text, end='')
        if o.interrupted:
            print(f'resume with: backhoe-dob tune {args.spec} --out {out} --resume')
    sys.stdout.flush()
    return 130 if o.interrupted else 0
