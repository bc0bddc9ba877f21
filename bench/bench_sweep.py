"""Sweep throughput: 1,000 dig cycles on the local pool and on a Dask LocalCluster.

    PYTHONPATH=. .venv/bin/python bench/bench_sweep.py [--runs 1000] [--workers 2]
        [--repeat 1] [--engines local,dask] [--json]

Each dig cycle is the full 8.5 s run (8 s cycle + 0.5 s settle, 1 kHz, RK4) of a random
design over K_p, K_0, the nominal mass scale and the soil factor (every run different, as
in a real sweep), with every row streamed to the journal and the tables written (no report).
Reported per engine, from one process so the two compare under the same load:

- wall time of the sweep (engine start-up excluded, reported apart) and the aggregate
  speed, simulated seconds / wall seconds (goal: 1,000 cycles in <= 60 s, i.e. >= 142x;
  aim >= 500x on 2 cores);
- CPU time of every process involved (this one, which also hosts the Dask scheduler and
  nannies, plus the workers, read from /proc) and the speed per CPU second, which a
  shared machine's load does not inflate;
- Dask over local, by wall and by CPU time;
- the load average before and after;
- one ``simulate`` of the base cycle (the fused loop, this process) before each sweep, and
  the sweep's aggregate over it (issue 21: a 96-run sweep >= 1.5x one simulate's rate on 2
  cores), also counting the engine's start-up.

    PYTHONPATH=. .venv/bin/python bench/bench_sweep.py --runs 96 --engines local --repeat 3

``--tree NAME=PATH`` (repeat) times instead, in a fresh process of each source tree, what
``backhoe-dob sweep`` does up to its tables: starting the fork server, building the
command's parser (its imports), reading and expanding the spec,
the pool's start-up, the runs and the tables (`CLI_SWEEP`: the command without its report,
whose SALib indices are another matter), in interleaved rounds, each round after one
``simulate`` in this process (the median of three after a first).  Three ratios to that
simulate, each round: the **loop**'s, as the sweep's own speed line counts its aggregate
(simulated seconds over the runs' wall time; the issue's 108x was this one); **with
start-up**, also counting what the pool's start and warm-up still cost once the spec is
expanded (the start overlaps the expansion); and the **whole process**, from interpreter
start to the tables written::

    PYTHONPATH=. .venv/bin/python bench/bench_sweep.py --runs 96 --repeat 3 \\
        --tree before=/tmp/before --tree after=.

Timing goals live here, never in tests.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEC = '''
name: bench
base: {{preset: tuned}}
sample:
  method: random
  n: {n}
  seed: 2026
  params:
    kp: {{low: 100, high: 2500, log: true}}
    k0: {{low: 5, high: 500, log: true}}
    nominal_mass_scale: {{low: 0.85, high: 1.15}}
    soil.k_p: {{low: 0.5, high: 2.0}}
'''


def loadavg() -> str:
    return ' '.join(Path('/proc/loadavg').read_text().split()[:3])


def proc_cpu(pid: int) -> float:
    """utime + stime of a process [s] (0 once it is gone)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def worker_pids(engine) -> list[int]:
    if engine.kind == 'local':
        return list(engine.pool._processes)
    return list(engine.client.run(os.getpid).values())


def simulate_rate(repeat: int = 3) -> tuple[float, float]:
    """Real-time factor of one ``simulate`` of the bench's base cycle (tuned, fused), as
    ``simulate`` reports it (its loop's wall time): the median of `repeat` calls after a
    first one (so its imports and first-call costs do not flatter the sweep), by wall time
    and by this process's CPU time (which a shared machine's load does not inflate)."""
    import statistics
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate
    simulate(load_config(preset='tuned'))
    wall, cpu = [], []
    for _ in range(repeat):
        cfg = load_config(preset='tuned')
        c = time.process_time()
        r = simulate(cfg)
        cpu.append(r.sim_seconds / (time.process_time() - c))
        wall.append(r.sim_seconds / r.wall_seconds)
    return statistics.median(wall), statistics.median(cpu)


def measure(kind: str, spec, runs, workers: int, tmp: Path) -> dict:
    from backhoe_dob.sweep.driver import run_sweep
    from backhoe_dob.sweep.engine import make_engine
    t0 = time.perf_counter()
    engine = make_engine('local' if kind == 'dask' else None, workers)
    startup = time.perf_counter() - t0
    try:
        pids = worker_pids(engine)
        cpu0 = time.process_time() + sum(proc_cpu(p) for p in pids)
        before = loadavg()
        out = tmp / kind
        o = run_sweep(spec, runs, out, engine=engine, progress='none', report=False)
        cpu = time.process_time() + sum(proc_cpu(p) for p in pids) - cpu0
        after = loadavg()
    finally:
        engine.close()
    failed = int((o.frame['error'].fillna('') != '').sum())
    single, single_cpu = simulate_rate()
    return {'engine': o.engine, 'runs': o.ran, 'failed': failed, 'sim_s': o.sim_s,
            'simulate_x': single, 'over_simulate': o.sim_s / o.wall_s / single,
            'simulate_cpu_x': single_cpu, 'per_cpu_over_simulate': o.sim_s / cpu / single_cpu,
            'over_simulate_with_startup': o.sim_s / (o.wall_s + startup + o.startup_s)
            / single,
            'wall_s': o.wall_s, 'startup_s': startup, 'cpu_s': cpu,
            'worker_compute_cpu_s': o.cpu_s, 'aggregate_x': o.sim_s / o.wall_s,
            'per_cpu_x': o.sim_s / cpu, 'load_before': before, 'load_after': after}


CLI_SWEEP = """
import json, sys, time
from pathlib import Path
try:  # as cli.main starts the fork server, where the tree has it
    from backhoe_dob.sweep.forkserver import prestart
    prestart(['sweep', sys.argv[1]])
except ImportError:
    pass
from backhoe_dob.cli import build_parser
try:  # as cli.main builds it: the sweep's arguments (older trees: every subcommand's)
    build_parser('sweep')
except TypeError:
    build_parser()
from backhoe_dob.sweep.driver import run_sweep
from backhoe_dob.sweep.spec import load_spec
spec = load_spec(sys.argv[1])
try:  # as commands/sweep.py starts it, where the tree has it
    from backhoe_dob.sweep.engine import StartingEngine
    engine = StartingEngine(None, None)
except ImportError:
    engine = None
try:
    o = run_sweep(spec, spec.runs(), Path(sys.argv[2]), engine=engine, progress='none',
                  report=False)
finally:
    if engine is not None:
        engine.close()
import resource
ru = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({'sim_s': o.sim_s, 'wall_s': o.wall_s, 'startup_s': o.startup_s,
                  'cpu_s': ru.ru_utime + ru.ru_stime + o.cpu_s}))
"""


def cli_rounds(trees: list[tuple[str, Path]], n: int, rounds: int, tmp: Path) -> None:
    """`CLI_SWEEP` in each tree, `rounds` times, interleaved."""
    import subprocess
    import numpy as np
    spec_path = tmp / 'bench.yaml'
    spec_path.write_text(SPEC.format(n=n))
    rows = []
    for rnd in range(1, rounds + 1):
        single, single_cpu = simulate_rate()
        for name, root in trees:
            out = tmp / f'{name}-{rnd}'
            env = dict(os.environ, PYTHONPATH=str(root))
            before = loadavg()
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, '-c', CLI_SWEEP, str(spec_path), str(out)],
                               env=env, cwd=root, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                print(f'round {rnd} {name}: failed: {p.stderr.strip()[-300:]}', flush=True)
                continue
            o = json.loads(p.stdout)
            cpu = o['cpu_s']  # this process's own and the workers' runs (not their start)
            agg = o['sim_s'] / wall
            # as the sweep's own speed line has it: the runs' wall time (the loop), and
            # with the pool's start-up and warm-up in this process
            loop = o['sim_s'] / o['wall_s'] / single
            started = o['sim_s'] / (o['wall_s'] + o['startup_s']) / single
            rows.append(dict(tree=name, agg=agg, ratio=agg / single, wall=wall, cpu=cpu,
                             per_cpu_ratio=o['sim_s'] / cpu / single_cpu, loop=loop,
                             started=started))
            print(f'round {rnd} {name:8s} process {wall:5.2f} s wall, {cpu:5.2f} s CPU: '
                  f'{agg:4.0f}x aggregate; one simulate {single:4.0f}x ({single_cpu:4.0f}x per '
                  f'CPU s): sweep/simulate {agg / single:.2f} (per CPU s '
                  f'{rows[-1]["per_cpu_ratio"]:.2f}); sweep loop {o["wall_s"]:.2f} s + '
                  f'{o["startup_s"]:.2f} s start-up: loop/simulate {loop:.2f}, with start-up '
                  f'{started:.2f}; load {before} -> {loadavg()}', flush=True)
    print('\nmedian [range] over the rounds')
    for name, _ in trees:
        got = [r for r in rows if r['tree'] == name]
        if not got:
            continue
        def span(key):
            x = [r[key] for r in got]
            return f'{np.median(x):.2f} [{min(x):.2f}-{max(x):.2f}]'
        print(f'{name:8s} sweep/simulate: loop {span("loop")}, with start-up '
              f'{span("started")}, whole process {span("ratio")};  process '
              f'{np.median([r["wall"] for r in got]):.2f} s wall, '
              f'{np.median([r["cpu"] for r in got]):.2f} s CPU; per CPU s '
              f'{np.median([r["per_cpu_ratio"] for r in got]):.2f}')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=1000)
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--repeat', type=int, default=1)
    ap.add_argument('--engines', default='local,dask')
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--tree', action='append', metavar='NAME=PATH',
                    help='time a sweep up to its tables in a fresh process of this source '
                         'tree (repeat)')
    args = ap.parse_args()
    if args.tree:
        trees = []
        for text in args.tree:
            name, _, path = text.partition('=')
            trees.append((name, Path(path).resolve()))
        with tempfile.TemporaryDirectory() as d:
            cli_rounds(trees, args.runs, args.repeat, Path(d))
        return 0
    from backhoe_dob.sweep.spec import parse_spec
    import yaml
    text = SPEC.format(n=args.runs)
    spec = parse_spec(yaml.safe_load(text), path=ROOT / 'bench' / 'bench.yaml', text=text)
    t = time.perf_counter()
    runs = spec.runs()
    expand = time.perf_counter() - t
    results = []
    with tempfile.TemporaryDirectory() as d:
        for r in range(args.repeat):
            for kind in args.engines.split(','):
                res = measure(kind, spec, runs, args.workers, Path(d) / f'{r}')
                res['kind'] = kind
                results.append(res)
                if not args.json:
                    print(f'{kind:5s} {res["runs"]} runs ({res["failed"]} failed) on '
                          f'{res["engine"]}: wall {res["wall_s"]:.1f} s '
                          f'(+{res["startup_s"]:.1f} s start-up), {res["aggregate_x"]:.0f}x '
                          f'real time aggregate; CPU {res["cpu_s"]:.1f} s (workers\' '
                          f'compute {res["worker_compute_cpu_s"]:.1f} s), '
                          f'{res["per_cpu_x"]:.0f}x per CPU second; one simulate '
                          f'{res["simulate_x"]:.0f}x: sweep/simulate {res["over_simulate"]:.2f}'
                          f' ({res["over_simulate_with_startup"]:.2f} with start-up); per CPU '
                          f'second sweep/simulate {res["per_cpu_over_simulate"]:.2f}; load '
                          f'{res["load_before"]} -> {res["load_after"]}', flush=True)
    summary = {'runs': args.runs, 'workers': args.workers, 'expand_validate_s': expand,
               'results': results}
    kinds = {r['kind'] for r in results}
    if {'local', 'dask'} <= kinds:
        def best(kind, key):
            return min(r[key] for r in results if r['kind'] == kind)
        summary['dask_over_local_wall'] = best('dask', 'wall_s') / best('local', 'wall_s')
        summary['dask_over_local_cpu'] = best('dask', 'cpu_s') / best('local', 'cpu_s')
    if args.json:
        print(json.dumps(summary))
    else:
        print(f'spec expansion and validation of {args.runs} runs: {expand:.2f} s')
        if 'dask_over_local_wall' in summary:
            print(f'Dask / local: {summary["dask_over_local_wall"]:.2f} by wall time, '
                  f'{summary["dask_over_local_cpu"]:.2f} by CPU time (best of '
                  f'{args.repeat})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
