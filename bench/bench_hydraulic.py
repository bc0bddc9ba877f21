"""Offline speed of the hydraulic backhoe against the ideal actuators, in one run (issue 22's
goal: the fused hydraulic loop at least 100x real time).

Both configurations run the whole dig of ``--preset`` on the compiled kernels (the fused C
loop), interleaved ``--repeat`` times after a warm-up run each; the best wall and CPU time of
each are kept, and the ratio hydraulic/ideal is measured in the same run (compare machines by
it, not by the absolute factors)::

    PYTHONPATH=. .venv/bin/python bench/bench_hydraulic.py --repeat 7
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backhoe_dob.core.config import load_config  # noqa: E402
from backhoe_dob.core.sim.simulator import simulate  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--preset', default='tuned')
    p.add_argument('--repeat', type=int, default=7, help='interleaved runs (best kept)')
    args = p.parse_args(argv)
    load = os.getloadavg()[0]
    cfgs = {a: load_config(preset=args.preset, overrides={'actuation': a,
                                                          'kernels': 'compiled'})
            for a in ('ideal', 'hydraulic')}
    sim_s = {a: float(simulate(c).t[-1]) + c.dt for a, c in cfgs.items()}  # warm-up
    best = {a: (float('inf'), float('inf')) for a in cfgs}
    for _ in range(args.repeat):
        for a, c in cfgs.items():
            w0, c0 = time.perf_counter(), time.process_time()
            simulate(c)
            w, cpu = time.perf_counter() - w0, time.process_time() - c0
            best[a] = (min(best[a][0], w), min(best[a][1], cpu))
    print(f'offline dig, preset {args.preset}, compiled (fused), best of {args.repeat}; '
          f'load average {load:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs')
    for a, (w, cpu) in best.items():
        print(f'{a:<10} {sim_s[a]:.2f} s sim: wall {w * 1e3:7.1f} ms = {sim_s[a] / w:5.0f}x '
              f'real time, CPU {cpu * 1e3:7.1f} ms = {sim_s[a] / cpu:5.0f}x')
    print(f'hydraulic / ideal (wall): {best["hydraulic"][0] / best["ideal"][0]:.2f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
