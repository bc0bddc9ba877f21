"""Speed of the offline closed loop on the MuJoCo plant against the Pinocchio plant.

For each engine and integrator, the dig cycle runs through
:func:`backhoe_dob.core.sim.simulator.simulate` (the loop ``backhoe-dob simulate`` runs) and the
best of ``--repeat`` runs is kept.  Reported per engine:

* **real-time factor** (sim seconds per wall second) and **µs per 1 kHz step** of the whole
  loop (plant, observer, reference, controller, records);
* **plant µs/step**: the share inside the plant's ``measure()`` and ``step()``, timed by a
  wrapper around the plant in the same loop (the rest is the same code for both engines);
* the **position RMS** of the run, so a fast but wrong engine shows.

The runs alternate between engines, so a machine whose load drifts affects both alike.

Run from the repository root::

    PYTHONPATH=. .venv/bin/python bench/bench_mujoco.py
    PYTHONPATH=. .venv/bin/python bench/bench_mujoco.py --preset paper-cosim --repeat 5 --json
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from backhoe_dob.core.sim import simulator  # noqa: E402
from backhoe_dob.core.config import load_config  # noqa: E402
from backhoe_dob.core.metrics import rms  # noqa: E402

ENGINES = ('pinocchio', 'mujoco')
INTEGRATORS = ('rk4', 'semi_implicit')


class TimedPlant:
    """A plant whose ``measure`` and ``step`` add their wall time to ``ns``."""

    def __init__(self, plant) -> None:
        self._plant = plant
        self.ns = 0

    def measure(self):
        c0 = time.perf_counter_ns()
        out = self._plant.measure()
        self.ns += time.perf_counter_ns() - c0
        return out

    def step(self, tau):
        c0 = time.perf_counter_ns()
        self._plant.step(tau)
        self.ns += time.perf_counter_ns() - c0

    def __getattr__(self, name: str):
        return getattr(self._plant, name)


def one_run(cfg) -> dict:
    """One dig cycle: loop µs/step, plant µs/step, position RMS."""
    timed: list[TimedPlant] = []
    real = simulator.make_plant

    def make_timed(cfg_, model=None):
        plant = TimedPlant(real(cfg_, model))
        timed.append(plant)
        return plant

    simulator.make_plant = make_timed
    try:
        r = simulator.simulate(cfg)
    finally:
        simulator.make_plant = real
    steps = len(r.t)
    # the wrapper's two clock reads per call cost about as much as the loop's own timer
    return {'steps': steps, 'sim_seconds': r.sim_seconds, 'wall_seconds': r.wall_seconds,
            'rtf': r.sim_seconds / r.wall_seconds,
            'us_per_step': r.wall_seconds / steps * 1e6,
            'plant_us_per_step': timed[0].ns / steps * 1e-3,
            'position_rms_rad': rms(r.q_d - r.q).tolist()}


def rerun_command(args: argparse.Namespace) -> str:
    return (f'PYTHONPATH=. .venv/bin/python bench/bench_mujoco.py --preset {args.preset} '
            f'--repeat {args.repeat} --integrator {" ".join(args.integrator)}'
            + (f' --duration {args.duration:g}' if args.duration else ''))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--preset', default='tuned', help='configuration preset (default tuned)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='sim seconds per run; 0 = the whole dig cycle plus settle time')
    p.add_argument('--repeat', type=int, default=3, help='runs per case (best kept)')
    p.add_argument('--integrator', nargs='+', default=list(INTEGRATORS), choices=INTEGRATORS)
    p.add_argument('--json', action='store_true', help='print one JSON object instead')
    args = p.parse_args(argv)
    cases = [(e, i) for i in args.integrator for e in ENGINES]
    cfgs = {(e, i): load_config(preset=args.preset, overrides={
        'engine': e, 'integrator': i, 'duration': args.duration}) for e, i in cases}
    best: dict[tuple[str, str], dict] = {}
    for _ in range(args.repeat):
        for case in cases:  # interleaved: drifting machine load hits both engines alike
            res = one_run(cfgs[case])
            if case not in best or res['wall_seconds'] < best[case]['wall_seconds']:
                best[case] = res
    import mujoco  # only to report its version; the runs above imported it already

    dt = next(iter(cfgs.values())).dt
    if args.json:
        json.dump({'preset': args.preset, 'dt': dt, 'cpus': os.cpu_count(),
                   'mujoco': mujoco.__version__, 'command': rerun_command(args),
                   'results': {f'{e}/{i}': r for (e, i), r in best.items()}}, sys.stdout)
        sys.stdout.write('\n')
        return 0
    first = best[cases[0]]
    print(f'offline loop, preset {args.preset}, dt = {dt * 1e3:g} ms, '
          f'{first["sim_seconds"]:.2f} sim s per run, best of {args.repeat}, '
          f'{os.cpu_count()} CPUs, MuJoCo {mujoco.__version__}')
    print()
    head = (f'{"engine":<11}{"integrator":<15}{"real-time factor":>17}{"loop µs/step":>14}'
            f'{"plant µs/step":>15}{"rest µs/step":>14}   position RMS [rad]')
    print(head)
    print('-' * len(head))
    for (e, i), r in best.items():
        rest = r['us_per_step'] - r['plant_us_per_step']
        print(f'{e:<11}{i:<15}{r["rtf"]:>16.2f}x{r["us_per_step"]:>14.1f}'
              f'{r["plant_us_per_step"]:>15.1f}{rest:>14.1f}   '
              + ' '.join(f'{x:.3g}' for x in r['position_rms_rad']))
    print()
    for i in args.integrator:
        a, b = best[('mujoco', i)], best[('pinocchio', i)]
        print(f'{i}: MuJoCo plant / Pinocchio plant = '
              f'{a["plant_us_per_step"] / b["plant_us_per_step"]:.2f}x per step, whole loop '
              f'{a["us_per_step"] / b["us_per_step"]:.2f}x; position RMS differs by at most '
              f'{np.max(np.abs(np.subtract(a["position_rms_rad"], b["position_rms_rad"]))):.2g}'
              ' rad')
    print()
    print('rerun: ' + rerun_command(args))
    return 0


if __name__ == '__main__':
    sys.exit(main())
