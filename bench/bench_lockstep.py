"""Lockstep before/after: four processes and composed, for one or more source trees, in
interleaved rounds (issue 21's comparison on a shared machine).

Each round runs, for every ``--tree`` in turn, a lockstep row of the four node processes and
one of ``composed_node`` (``bench/bench_graph.py``'s `lockstep_row`, imported from that tree,
so each tree runs its own nodes and its own Fast DDS profile).  A row reports steps per second
of wall time, the real-time factor, the CPU time of every process per step (user + system from
``/proc/<pid>/stat``: what a step costs whatever else the machine runs) and the 1-minute load
average before and after it.  The summary gives the median and range over the rounds and the
ratio of each tree to the first.

A tree is ``NAME=PATH``: a checkout with its kernels built, e.g. the commit before a change
exported next to this one (the kernels' build is the same file when ``_kernels.c`` did not
change)::

    mkdir /tmp/before && git archive <commit> | tar -x -C /tmp/before
    cp backhoe_dob/core/model/_kernels.*.so /tmp/before/backhoe_dob/core/model/
    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \\
        .venv/bin/python bench/bench_lockstep.py --tree before=/tmp/before --tree after=. \\
        --rounds 4 --seconds 10 --json out.json
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
from pathlib import Path
import sys
import tempfile

import numpy as np

HERE = Path(__file__).resolve().parent


def _bench_graph(root: Path, cache: dict):
    """``bench/bench_graph.py`` of the tree at `root`, as its own module."""
    if root not in cache:
        spec = importlib.util.spec_from_file_location(f'_bench_graph_{len(cache)}',
                                                      root / 'bench' / 'bench_graph.py')
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        cache[root] = mod
    return cache[root]


def _tree(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition('=')
    if not sep or not name:
        raise argparse.ArgumentTypeError(f'a tree is NAME=PATH, got {text!r}')
    root = Path(path).resolve()
    if not (root / 'bench' / 'bench_graph.py').is_file():
        raise argparse.ArgumentTypeError(f'{root} has no bench/bench_graph.py')
    return name, root


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--tree', type=_tree, action='append', metavar='NAME=PATH',
                   help='a source tree to run (repeat; default: this one, as "this")')
    p.add_argument('--rounds', type=int, default=3)
    p.add_argument('--seconds', type=float, default=10.0, help='measured per row [s]')
    p.add_argument('--rate', type=int, default=1000, metavar='HZ', help='1/dt of the plant')
    p.add_argument('--deployments', nargs='+', default=['4procs', 'composed'],
                   choices=['4procs', 'composed'])
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID') or 211))
    p.add_argument('--json', metavar='FILE', help='also write the rows as JSON')
    args = p.parse_args(argv)
    trees = args.tree or [('this', HERE.parent)]
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    base_env = dict(os.environ)
    cache: dict = {}
    rows = []
    for rnd in range(1, args.rounds + 1):
        for deployment in args.deployments:
            for name, root in trees:
                # the tree's own modules in the node processes (bench_graph puts its root first)
                os.environ.clear()
                os.environ.update(base_env)
                os.environ['PYTHONPATH'] = str(root)
                bench = _bench_graph(root, cache)
                load0 = os.getloadavg()[0]
                with tempfile.TemporaryDirectory(prefix='bench_lockstep_') as tmp:
                    try:
                        row = bench.lockstep_row(args.domain, 'lean', args.rate, args.seconds,
                                                 Path(tmp), composed=deployment == 'composed')
                    except RuntimeError as exc:
                        row = {'failed': str(exc)}
                row.update(tree=name, deployment=deployment, round=rnd,
                           load=[round(load0, 2), round(os.getloadavg()[0], 2)])
                rows.append(row)
                if 'failed' in row:
                    print(f'round {rnd} {deployment:8} {name:10} failed: {row["failed"]}',
                          flush=True)
                    continue
                cpu = row['cpu_us_per_cycle']
                row['cpu_us_per_step'] = round(sum(cpu.values()), 1)
                each = ', '.join(f'{k.split("_")[0]} {v:.0f}' for k, v in sorted(cpu.items()))
                print(f'round {rnd} {deployment:8} {name:10} {row["steps_per_s"]:7.0f} steps/s '
                      f'{row["realtime_factor"]:6.2f}x  CPU/step {row["cpu_us_per_step"]:6.0f} us '
                      f'({each})'
                      f'  load {row["load"][0]:.1f}-{row["load"][1]:.1f}', flush=True)
                if args.json:
                    Path(args.json).write_text(json.dumps(rows, indent=1))
    os.environ.clear()
    os.environ.update(base_env)
    print('\nmedian [range] over the rounds; ratio to the first tree')
    for deployment in args.deployments:
        first = None
        for name, _ in trees:
            ok = [r for r in rows if r['tree'] == name and r['deployment'] == deployment
                  and 'failed' not in r]
            failed = sum(1 for r in rows if r['tree'] == name and r['deployment'] == deployment
                         and 'failed' in r)
            if not ok:
                print(f'{deployment:8} {name:10} no row ({failed} failed)')
                continue
            f = [r['realtime_factor'] for r in ok]
            c = [r['cpu_us_per_step'] for r in ok]
            loads = [x for r in ok for x in r['load']]
            med_f, med_c = float(np.median(f)), float(np.median(c))
            if first is None:
                first = (med_f, med_c)
            print(f'{deployment:8} {name:10} {med_f:5.2f}x [{min(f):.2f}-{max(f):.2f}] '
                  f'({med_f / first[0]:.2f} of the first)  CPU/step {med_c:5.0f} us '
                  f'[{min(c):.0f}-{max(c):.0f}] ({med_c / first[1]:.2f})  load '
                  f'{min(loads):.1f}-{max(loads):.1f}' + (f'  ({failed} failed)' if failed else ''))
    print(f'\n{os.cpu_count()} CPUs; rerun: ' + ' '.join([Path(sys.argv[0]).name, *(
        sys.argv[1:] if argv is None else argv)]))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
