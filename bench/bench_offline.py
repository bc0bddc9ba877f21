"""Speed of the offline closed loop (``backhoe_dob.core.sim.simulator.simulate``) at 1 kHz.

Three measurements, each the best of ``--repeat`` runs on one core, for every kernels path
(``--kernels compiled pinocchio``, measured in the same run so their ratio is meaningful):

1. **Real-time factor** of the whole loop, as ``backhoe-dob simulate`` runs it (compiled:
   the fused C loop; pinocchio: the objects from Python), and for compiled also the objects
   called one by one from Python (what the nodes do): sim seconds per wall second and
   microseconds per step, for every integrator asked for; and the same from the process's
   CPU time, which a busy machine (other processes on the cores) does not inflate.  The
   load average before and after is printed with the table.
2. **Breakdown** per component, from a copy of the simulator's loop with a clock around each
   call (plant measure, observer, reference sampling, controller, plant step, and the
   bookkeeping that records the step's arrays and stacks them at the end), each the best
   over the runs.  The clocks themselves cost about ``timer`` µs per step, shown on its
   own line.
3. **Pinocchio share** (pinocchio path): every ``pinocchio`` function the core calls is
   counted and timed (through a proxy of the module), giving calls per step and µs spent
   inside Pinocchio, i.e. the floor that Python-side work cannot remove.

Run from the repository root::

    PYTHONPATH=. .venv/bin/python bench/bench_offline.py
    PYTHONPATH=. .venv/bin/python bench/bench_offline.py --preset tuned-mismatch \
        --integrator rk4 --duration 4 --repeat 5 --json
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from backhoe_dob.core.model import backhoe as model_module  # noqa: E402
from backhoe_dob.core.config import load_config  # noqa: E402
from backhoe_dob.core.sim.simulator import simulate
from backhoe_dob.core.build import (make_controller, make_nominal_model, make_observer, make_plant,
                                    make_reference, make_sampler, make_true_model)

COMPONENTS = ('measure', 'observer', 'reference', 'controller', 'plant step', 'bookkeeping')


def rerun_command(args: argparse.Namespace) -> str:
    parts = ['PYTHONPATH=. .venv/bin/python bench/bench_offline.py', f'--preset {args.preset}',
             f'--duration {args.duration:g}', f'--repeat {args.repeat}',
             '--integrator ' + ' '.join(args.integrator),
             '--kernels ' + ' '.join(args.kernels)]
    return ' '.join(parts)


def full_loop(cfg, repeat: int, fused: bool = True) -> dict:
    """Best-of-``repeat`` time of :func:`simulate`'s loop (setup excluded), wall and CPU.

    The CPU figure (``time.process_time``, setup subtracted) is what a run costs when the
    process has the core to itself; the wall figure is what it took, including any time the
    scheduler gave the core to someone else.
    """
    setup_cpu = []
    for _ in range(3):
        c0 = time.process_time()
        simulate(cfg.replace(duration=cfg.dt), fused=fused)
        setup_cpu.append(time.process_time() - c0)
    best_wall, best_cpu = None, None
    for _ in range(repeat):
        c0 = time.process_time()
        r = simulate(cfg, fused=fused)
        cpu = time.process_time() - c0 - min(setup_cpu)
        best_wall = r if best_wall is None or r.wall_seconds < best_wall.wall_seconds \
            else best_wall
        best_cpu = cpu if best_cpu is None else min(best_cpu, cpu)
    steps = len(best_wall.t)
    return {'steps': steps, 'sim_seconds': best_wall.sim_seconds,
            'wall_seconds': best_wall.wall_seconds, 'cpu_seconds': best_cpu,
            'rtf': best_wall.sim_seconds / best_wall.wall_seconds,
            'rtf_cpu': best_wall.sim_seconds / best_cpu,
            'us_per_step': best_wall.wall_seconds / steps * 1e6,
            'cpu_us_per_step': best_cpu / steps * 1e6}


def breakdown(cfg, repeat: int) -> dict:
    """Per-component µs/step from an instrumented copy of the simulator loop."""
    clock = time.perf_counter_ns
    best: dict[str, float] | None = None
    for _ in range(repeat):
        true_model, nominal = make_true_model(cfg), make_nominal_model(cfg)
        plant = make_plant(cfg, true_model)
        sampler = make_sampler(cfg, make_reference(cfg, nominal))
        observer = make_observer(cfg, nominal)
        controller = make_controller(cfg, nominal)
        steps = int(round(cfg.run_duration / cfg.dt))
        n = true_model.nv
        rec: dict[str, list] = {k: [] for k in ('t', 'q', 'v', 'q_d', 'v_d', 'tau',
                                                 'tau_dis', 'tau_dis_hat', 'force')}
        t_l, q_l, v_l, qd_l, vd_l, tau_l, dis_l, hat_l, f_l = rec.values()
        acc = dict.fromkeys(COMPONENTS, 0)
        timer = 0
        for k in range(steps):
            c0 = clock()
            meas = plant.measure()
            c1 = clock()
            tau_hat = observer.update(meas.t_ns, meas.q, meas.v, meas.tau)
            c2 = clock()
            ts = meas.t_ns * 1e-9
            ref = sampler.evaluate(ts)
            c3 = clock()
            tau = controller.update(meas.q, meas.v, ref[0], ref[1], ref[2], tau_hat)
            c4 = clock()
            plant.step(tau)
            c5 = clock()
            t_l.append(ts)
            q_l.append(meas.q)
            v_l.append(meas.v)
            qd_l.append(ref[0])
            vd_l.append(ref[1])
            tau_l.append(tau)
            dis_l.append(meas.tau_dis)
            hat_l.append(tau_hat)
            f_l.append(meas.force)
            c6 = clock()
            c7 = clock()
            acc['measure'] += c1 - c0
            acc['observer'] += c2 - c1
            acc['reference'] += c3 - c2
            acc['controller'] += c4 - c3
            acc['plant step'] += c5 - c4
            acc['bookkeeping'] += c6 - c5
            timer += c7 - c6
        c0 = clock()
        for key, series in rec.items():  # the simulator stacks its records after the loop
            np.array(series, dtype=float).reshape(steps, 3 if key == 'force' else n
                                                  ) if key != 't' else np.array(series)
        acc['bookkeeping'] += clock() - c0
        per = {name: ns / steps * 1e-3 for name, ns in acc.items()}
        per['timer'] = timer / steps * 1e-3
        # each component's best over the runs: a run the scheduler interrupted only
        # inflates the components it interrupted
        best = per if best is None else {k: min(best[k], per[k]) for k in per}
    best['total'] = sum(best.values())
    return best


class _PinProxy:
    """Stands in for the ``pinocchio`` module inside ``backhoe_dob.core.model.backhoe``.

    Functions are wrapped to count calls and accumulate their wall time; everything else
    (classes, constants) passes through untouched.
    """

    def __init__(self, module) -> None:
        self._module = module
        self.calls: dict[str, int] = defaultdict(int)
        self.ns: dict[str, int] = defaultdict(int)
        self._wrapped: dict[str, object] = {}

    def __getattr__(self, name: str):
        attr = getattr(self._module, name)
        if not callable(attr) or isinstance(attr, type):
            return attr
        if name not in self._wrapped:
            clock, calls, ns = time.perf_counter_ns, self.calls, self.ns

            def wrapped(*args, **kwargs):
                c0 = clock()
                try:
                    return attr(*args, **kwargs)
                finally:
                    ns[name] += clock() - c0
                    calls[name] += 1
            self._wrapped[name] = wrapped
        return self._wrapped[name]


def _counted(cfg) -> _PinProxy:
    real = model_module.pin
    proxy = _PinProxy(real)
    model_module.pin = proxy
    try:
        simulate(cfg)
    finally:
        model_module.pin = real
    return proxy


def pinocchio_share(cfg, repeat: int) -> dict:
    """Pinocchio calls per step and µs inside them (best over ``repeat`` runs per function).

    The counts include the setup (models, reference table), so a one-step run is counted
    too and subtracted.
    """
    steps = int(round(cfg.run_duration / cfg.dt)) - 1
    runs = [_counted(cfg) for _ in range(repeat)]
    setups = [_counted(cfg.replace(duration=cfg.dt)) for _ in range(repeat)]
    per_call = {}
    for name in sorted(runs[0].calls):
        calls = runs[0].calls[name] - setups[0].calls.get(name, 0)
        if calls <= 0:
            continue
        ns = min(r.ns[name] for r in runs) - min(s.ns.get(name, 0) for s in setups)
        per_call[name] = {'calls_per_step': calls / steps, 'us_per_call': ns / calls * 1e-3,
                          'us_per_step': ns / steps * 1e-3}
    return {'functions': per_call,
            'us_per_step': sum(f['us_per_step'] for f in per_call.values()),
            'calls_per_step': sum(f['calls_per_step'] for f in per_call.values())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--preset', default='tuned', help='configuration preset (default tuned)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='sim seconds per run; 0 = the whole dig cycle plus settle time')
    p.add_argument('--repeat', type=int, default=3, help='runs per measurement (best kept)')
    p.add_argument('--integrator', nargs='+', default=['rk4', 'semi_implicit'],
                   choices=('rk4', 'semi_implicit'))
    p.add_argument('--kernels', nargs='+', default=['compiled', 'pinocchio'],
                   choices=('compiled', 'pinocchio'))
    p.add_argument('--json', action='store_true', help='print one JSON object instead')
    args = p.parse_args(argv)
    load = os.getloadavg()
    results = {}
    for kern in args.kernels:
        for integ in args.integrator:
            cfg = load_config(preset=args.preset, overrides={
                'integrator': integ, 'duration': args.duration, 'kernels': kern})
            res = {'loop': full_loop(cfg, args.repeat), 'breakdown': breakdown(cfg, args.repeat)}
            if kern == 'compiled':
                res['objects'] = full_loop(cfg, args.repeat, fused=False)
            else:
                res['pinocchio'] = pinocchio_share(cfg, args.repeat)
            results[f'{kern} {integ}'] = res
    if args.json:
        json.dump({'preset': args.preset, 'dt': cfg.dt, 'cpus': os.cpu_count(),
                   'load_average': [load[0], os.getloadavg()[0]],
                   'results': results, 'command': rerun_command(args)}, sys.stdout)
        sys.stdout.write('\n')
        return 0
    print(f'offline loop, preset {args.preset}, dt = {cfg.dt * 1e3:g} ms, '
          f'{next(iter(results.values()))["loop"]["sim_seconds"]:.2f} sim s per run, '
          f'best of {args.repeat}; load average {load[0]:.2f} -> {os.getloadavg()[0]:.2f} '
          f'on {os.cpu_count()} CPUs')
    print()
    print(f'{"kernels, loop":<34}{"real-time factor":>18}{"µs/step":>10}'
          f'{"CPU: factor":>14}{"µs/step":>10}')
    for integ, res in results.items():
        rows = [('fused' if integ.startswith('compiled') else 'objects', res['loop'])]
        if 'objects' in res:
            rows.append(('objects', res['objects']))
        for loop, lp in rows:
            print(f'{integ + ", " + loop:<34}{lp["rtf"]:>17.1f}x{lp["us_per_step"]:>10.1f}'
                  f'{lp["rtf_cpu"]:>13.1f}x{lp["cpu_us_per_step"]:>10.1f}')
    for integ in args.integrator:
        c, p_ = results.get(f'compiled {integ}'), results.get(f'pinocchio {integ}')
        if c and p_:
            print(f'ratio compiled/pinocchio, {integ}: fused {c["loop"]["rtf_cpu"] / p_["loop"]["rtf_cpu"]:.1f}x, '
                  f'objects {c["objects"]["rtf_cpu"] / p_["loop"]["rtf_cpu"]:.1f}x (CPU time)')
    print()
    names = list(COMPONENTS) + ['timer', 'total']
    print('breakdown, objects called from Python (as the nodes call them):')
    head = f'{"µs/step":<16}' + ''.join(f'{integ:>22}' for integ in results)
    print(head)
    print('-' * len(head))
    for name in names:
        cells = ''
        for res in results.values():
            b = res['breakdown']
            cells += f'{b[name]:>15.1f} ({100 * b[name] / b["total"]:3.0f}%)'
        print(f'{name:<16}{cells}')
    print()
    for integ, res in results.items():
        if 'pinocchio' not in res:
            continue
        pin_share = res['pinocchio']
        print(f'Pinocchio, {integ}: {pin_share["calls_per_step"]:.1f} calls/step, '
              f'{pin_share["us_per_step"]:.1f} µs/step (timed through a proxy)')
        for name, f in pin_share['functions'].items():
            print(f'  {name:<34}{f["calls_per_step"]:6.2f} calls/step '
                  f'{f["us_per_call"]:6.2f} µs/call {f["us_per_step"]:6.1f} µs/step')
    print()
    print('rerun: ' + rerun_command(args))
    return 0


if __name__ == '__main__':
    sys.exit(main())
