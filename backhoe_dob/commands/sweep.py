"""``backhoe-dob sweep``: many dig cycles over a grid or a sampled design, in parallel."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..sweep.spec import load_spec
from .common import print_json


def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    """--out/--workers/--scheduler/--resume/--progress (shared with tune)."""
    p.add_argument('spec', metavar='SPEC.yaml', help='the sweep spec (docs/sweeps.md)')
    p.add_argument('--out', metavar='DIR', help='output folder (default out/sweeps/<name>)')
    p.add_argument('--workers', type=int, metavar='N',
                   help='worker processes (default: one per core; with --scheduler local '
                        'the LocalCluster\'s workers)')
    p.add_argument('--scheduler', metavar='ADDRESS',
                   help='run on Dask distributed: tcp://host:8786, or "local" for a '
                        'LocalCluster on this machine (default: a local process pool)')
    p.add_argument('--resume', action='store_true',
                   help='continue the sweep in --out, skipping the rows it has')
    p.add_argument('--progress', choices=('auto', 'bar', 'lines', 'none'), default='auto',
                   help='progress bar on a terminal, else a line every 10 s (auto)')



def add_output_arguments(p: argparse.ArgumentParser, *, no_plots: str) -> None:
    """--no-plots (what is left without them: `no_plots`) and --json (shared with tune)."""
    p.add_argument('--no-plots', action='store_true', help=no_plots)
    p.add_argument('--json', action='store_true', help='print one JSON object')

def add_arguments(p: argparse.ArgumentParser) -> None:
    add_engine_arguments(p)
    p.add_argument('--chunk', type=int, metavar='N',
                   help='runs per batch a worker steps together (default: auto, <= 16)')
    add_output_arguments(p, no_plots='tables and summary only')


def run(args: argparse.Namespace) -> int:
    from ..sweep.driver import run_sweep
    from ..sweep.engine import StartingEngine, SweepError
    from ..sweep.spec import SpecError
    if args.workers is not None and args.workers < 1:
        raise SweepError(f'--workers must be >= 1, got {args.workers}')
    spec = load_spec(args.spec)
    if args.chunk is not None and args.chunk < 1:
        raise SpecError(f'--chunk must be >= 1, got {args.chunk}')
    # the workers start (and import the simulator) while the runs are expanded and checked
    engine = StartingEngine(args.scheduler, args.workers)
    try:
        runs = spec.runs()  # every run validated before anything starts
        out = Path(args.out or Path('out') / 'sweeps' / spec.name)
        outcome = run_sweep(spec, runs, out, engine=engine, resume=args.resume,
                            chunk=args.chunk, progress=args.progress, plots=not args.no_plots)
    finally:
        engine.close()
    if args.json:
        print_json({'name': spec.name, 'out': str(out), **outcome.as_json()})
    else:
        df = outcome.frame
        finished = 0 if df is None else len(df)
        state = 'interrupted: ' if outcome.interrupted else ''
        print(f'sweep {spec.name}: {state}{finished} of {outcome.total} runs finished'
              + (f' ({outcome.resumed} from before)' if outcome.resumed else ''))
        print(outcome.speed_line())
        if outcome.tables:
            print('results: ' + ', '.join(str(p) for p in outcome.tables))
        plots = [p for p in outcome.report.get('written', []) if p.suffix == '.png']
        if plots:
            print(f'plots: {plots[0].parent}/ ({len(plots)} files)')
        if outcome.report.get('summary'):
            print(outcome.report['summary'])
        if outcome.interrupted:
            print(f'resume with: backhoe-dob sweep {args.spec} --out {out} --resume')
    sys.stdout.flush()
    return 130 if outcome.interrupted else 0
