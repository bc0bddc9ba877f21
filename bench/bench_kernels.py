"""Cost of the compiled kernels from Python, per object and per node cycle, batch and start-up.

Sections (each figure the best of ``--repeat`` rounds; CPU time where the machine is shared):

1. **kernels**: µs per call from Python of each chain kernel (``model.kernels``: M, RNEA,
   N, G, forward dynamics, C, tip, observer momentum terms) next to the Pinocchio call it
   replaces (``BackhoeModel`` methods), and their ratio.
2. **objects**: µs per update of each core object as the nodes and the offline loop call
   it (``Plant.measure``/``step``, ``DisturbanceObserver.update``,
   ``ComputedTorqueController.update``, the reference ``evaluate``) on both kernels.
3. **node cycles**: the core work of one cycle of each node (plant: measure + step;
   observer: update; controller: reference + update), µs of CPU.
4. **batch**: aggregate real-time factor of N = 1, 16, 256 dig cycles stepped together by
   ``simulate_batch`` on one core (CPU time; sums only, no time series).
5. **start-up**: wall time of a fresh process importing the core, building both models and
   their kernels (checked against Pinocchio) and the four objects, as a node does, and of
   ``backhoe-dob simulate --duration 0.01``; median of ``--starts`` processes, warm (files
   in the OS cache) and, with ``--cold`` (root), after dropping the OS file cache before
   each process: nothing is compiled at run time, so cold differs from warm only by
   reading the files.
6. **numba** (only where numba is importable, e.g. ``pip install numba`` in a scratch venv):
   its import time, dispatch cost of a 3-array kernel, and first-call compile/cache-load.

Run from the repository root::

    PYTHONPATH=. .venv/bin/python bench/bench_kernels.py
    PYTHONPATH=. .venv/bin/python bench/bench_kernels.py --json --repeat 7
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from backhoe_dob.core.model import kernels  # noqa: E402
from backhoe_dob.core.config import load_config  # noqa: E402
from backhoe_dob.core.sim.simulator import simulate_batch
from backhoe_dob.core.build import (make_controller, make_nominal_model, make_observer, make_plant,
                                    make_reference, make_sampler)

clock = time.process_time_ns


def per_call(fn, calls: int, repeat: int) -> float:
    """Best-of-``repeat`` CPU µs per call of ``fn()``."""
    best = float('inf')
    for _ in range(repeat):
        c0 = clock()
        for _ in range(calls):
            fn()
        best = min(best, (clock() - c0) / calls * 1e-3)
    return best


def kernel_costs(calls: int, repeat: int) -> list[dict]:
    model = make_nominal_model(load_config())
    kern = model.kernels
    rng = np.random.default_rng(1)
    q, v, a = kernels.random_state(model.lower, model.upper, rng)
    tau = model.inverse_dynamics(q, v, a).copy()
    pairs = [
        ('mass matrix (CRBA)', lambda: kern.mass_matrix(q), lambda: model.mass_matrix(q)),
        ('inverse dynamics (RNEA)', lambda: kern.inverse_dynamics(q, v, a),
         lambda: model.inverse_dynamics(q, v, a)),
        ('nonlinear effects N', lambda: kern.nonlinear_effects(q, v),
         lambda: model.nonlinear_effects(q, v)),
        ('gravity G', lambda: kern.gravity(q), lambda: model.gravity(q)),
        ('forward dynamics (ABA)', lambda: kern.forward_dynamics(q, v, tau),
         lambda: model.forward_dynamics(q, v, tau)),
        ('Coriolis matrix C', lambda: kern.coriolis_matrix(q, v),
         lambda: model.coriolis_matrix(q, v)),
        ('tip position + Jacobian', lambda: kern.tip_kinematics(q),
         lambda: model.tip_kinematics(q)),
        ('observer terms (M v, Cᵀv, G)', lambda: kern.momentum_terms(q, v),
         lambda: (model.mass_matrix(q).dot(v), v.dot(model.coriolis_matrix(q, v)),
                  model.gravity(q))),
    ]
    raw_out = np.empty((3, 3))
    chain = kern.chain
    out = []
    for name, fast, slow in pairs:
        c, p = per_call(fast, calls, repeat), per_call(slow, calls, repeat)
        out.append({'kernel': name, 'compiled_us': c, 'pinocchio_us': p, 'ratio': p / c})
    out.append({'kernel': 'raw _kernels.crba, preallocated output',
                'compiled_us': per_call(lambda: kernels._k.crba(chain, q, raw_out), calls,
                                        repeat),
                'pinocchio_us': float('nan'), 'ratio': float('nan')})
    return out


def _objects(kern: str):
    cfg = load_config(preset='tuned', overrides={'kernels': kern})
    nominal = make_nominal_model(cfg)
    plant = make_plant(cfg)
    sampler = make_sampler(cfg, make_reference(cfg, nominal))
    return cfg, plant, sampler, make_observer(cfg, nominal), make_controller(cfg, nominal)


def object_costs(calls: int, repeat: int) -> dict[str, dict[str, float]]:
    """µs per update of each object, mid-dig (t = 3 s, the bucket in the soil)."""
    out: dict[str, dict[str, float]] = {}
    for kern in ('compiled', 'pinocchio'):
        cfg, plant, sampler, obs, ctrl = _objects(kern)
        q, v, _ = sampler.evaluate(3.0)
        plant.reset(q, v)
        meas = plant.measure()
        obs.update(0, meas.q, meas.v, meas.tau)
        ref = sampler.evaluate(3.0)
        hat = obs.tau_dis_hat
        tau = ctrl.update(meas.q, meas.v, *ref, hat)
        state = [0]

        def observe():
            state[0] += 1_000_000
            obs.update(state[0], meas.q, meas.v, tau)

        def step():
            plant.reset(q, v)  # stay in the soil, at the same state
            plant.step(tau)

        reset_cost = per_call(lambda: plant.reset(q, v), calls, repeat)
        out[kern] = {
            'plant.measure': per_call(plant.measure, calls, repeat),
            'plant.step': per_call(step, calls, repeat) - reset_cost,
            'observer.update': per_call(observe, calls, repeat),
            'controller.update': per_call(lambda: ctrl.update(meas.q, meas.v, *ref, hat),
                                          calls, repeat),
            'reference.evaluate': per_call(lambda: sampler.evaluate(3.0), calls, repeat),
        }
        o = out[kern]
        o['plant node cycle'] = o['plant.measure'] + o['plant.step']
        o['observer node cycle'] = o['observer.update']
        o['controller node cycle'] = o['reference.evaluate'] + o['controller.update']
    return out


def batch_rtf(sizes: list[int], duration: float) -> list[dict]:
    out = []
    base = load_config(preset='tuned', overrides={'duration': duration})
    for n in sizes:
        cfgs = [base.replace(kp=[800.0 + i % 200]) for i in range(n)]  # distinct runs
        c0, w0 = time.process_time(), time.perf_counter()
        rows = simulate_batch(cfgs)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        sim = sum(r.sim_seconds for r in rows)
        out.append({'N': n, 'sim_seconds': sim, 'cpu_seconds': cpu, 'wall_seconds': wall,
                    'aggregate_rtf_cpu': sim / cpu, 'aggregate_rtf_wall': sim / wall})
    return out


STARTUP = '''
import time
t0 = time.perf_counter()
from backhoe_dob.core.config import load_config
from backhoe_dob.core.sim.simulator import (make_controller, make_nominal_model, make_observer,
                                        make_plant, make_reference, make_sampler)
cfg = load_config(overrides={"kernels": "%s"})
nominal = make_nominal_model(cfg)
plant = make_plant(cfg)
sampler = make_sampler(cfg, make_reference(cfg, nominal))
obs, ctrl = make_observer(cfg, nominal), make_controller(cfg, nominal)
print(time.perf_counter() - t0)
'''


def _drop_file_cache() -> None:
    os.sync()
    Path('/proc/sys/vm/drop_caches').write_text('3\n')


def startup(starts: int, cold: bool = False) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = {}
    tag = ', cold' if cold else ''
    prepare = _drop_file_cache if cold else (lambda: None)
    for kern in ('compiled', 'pinocchio'):
        times = []
        for _ in range(starts):
            prepare()
            r = subprocess.run([sys.executable, '-c', STARTUP % kern], env=env,
                               capture_output=True, text=True, check=True)
            times.append(float(r.stdout.strip()))
        out[f'core objects, {kern} (in-process s{tag})'] = statistics.median(times)
    times = []
    for _ in range(starts):
        prepare()
        w0 = time.perf_counter()
        subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'simulate', '--duration',
                        '0.01', '--json'], env=env, capture_output=True, check=True)
        times.append(time.perf_counter() - w0)
    out[f'backhoe-dob simulate --duration 0.01 (process wall s{tag})'] = \
        statistics.median(times)
    times = []
    for _ in range(starts):
        prepare()
        w0 = time.perf_counter()
        subprocess.run([sys.executable, '-c', 'import backhoe_dob.core.model._kernels'], env=env,
                       check=True)
        times.append(time.perf_counter() - w0)
    out[f'python -c "import backhoe_dob.core.model._kernels" (process wall s{tag})'] = \
        statistics.median(times)
    return out


NUMBA = '''
import time, sys
t0 = time.perf_counter()
import numba
import numpy as np
t1 = time.perf_counter()
@numba.njit(cache=True)
def upd(k, x, y, out):
    for i in range(x.shape[0]):
        out[i] = x[i] + k[i] * (y[i] - x[i])
x, y, k, o = np.ones(3), np.ones(3), np.ones(3), np.empty(3)
t2 = time.perf_counter()
upd(k, x, y, o)
t3 = time.perf_counter()
n = 200000
c0 = time.perf_counter()
for _ in range(n):
    upd(k, x, y, o)
c1 = time.perf_counter()
print(numba.__version__, t1 - t0, t3 - t2, (c1 - c0) / n * 1e6)
'''


def numba_costs() -> dict | None:
    try:
        import numba  # noqa: F401
    except ImportError:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / 'nb_kernel.py'
        src.write_text(NUMBA)
        runs = [subprocess.run([sys.executable, str(src)], capture_output=True, text=True,
                               check=True, cwd=tmp).stdout.split() for _ in range(2)]
    version, imp, compile_s, call_us = runs[0]
    _, imp2, cached_s, call2_us = runs[1]
    return {'version': version, 'import_s': float(imp2),
            'first_call_compile_s': float(compile_s), 'first_call_from_cache_s': float(cached_s),
            'call_us_3_arrays': min(float(call_us), float(call2_us))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--repeat', type=int, default=5, help='rounds per figure (best kept)')
    p.add_argument('--calls', type=int, default=20000, help='calls per round')
    p.add_argument('--batch', type=int, nargs='+', default=[1, 16, 256])
    p.add_argument('--batch-duration', type=float, default=0.0,
                   help='sim seconds per batch run (0 = the whole dig cycle)')
    p.add_argument('--starts', type=int, default=5, help='processes per start-up figure')
    p.add_argument('--cold', action='store_true',
                   help='also start with the OS file cache dropped (root; slows others)')
    p.add_argument('--json', action='store_true')
    args = p.parse_args(argv)
    if not kernels.available():
        print(f'error: {kernels.UNAVAILABLE}', file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    res = {'kernels': kernel_costs(args.calls, args.repeat),
           'objects': object_costs(args.calls, args.repeat),
           'batch': batch_rtf(args.batch, args.batch_duration),
           'startup': startup(args.starts), 'numba': numba_costs()}
    if args.cold:
        res['startup'].update(startup(args.starts, cold=True))
    res['load_average'] = [load0, os.getloadavg()[0]]
    res['cpus'] = os.cpu_count()
    res['command'] = ('PYTHONPATH=. .venv/bin/python bench/bench_kernels.py --repeat '
                      f'{args.repeat} --calls {args.calls} --batch '
                      + ' '.join(map(str, args.batch)) + (' --cold' if args.cold else ''))
    if args.json:
        print(json.dumps(res))
        return 0
    print(f'compiled kernels from Python; load average {load0:.2f} -> '
          f'{res["load_average"][1]:.2f} on {os.cpu_count()} CPUs; CPU µs, best of '
          f'{args.repeat}')
    print()
    print(f'{"kernel":<40}{"compiled µs":>12}{"Pinocchio µs":>14}{"ratio":>8}')
    for row in res['kernels']:
        print(f'{row["kernel"]:<40}{row["compiled_us"]:>12.2f}{row["pinocchio_us"]:>14.2f}'
              f'{row["ratio"]:>7.1f}x')
    print()
    obj = res['objects']
    print(f'{"object update (mid-dig)":<40}{"compiled µs":>12}{"Pinocchio µs":>14}'
          f'{"ratio":>8}')
    for key in obj['compiled']:
        c, pn = obj['compiled'][key], obj['pinocchio'][key]
        print(f'{key:<40}{c:>12.2f}{pn:>14.2f}{pn / c:>7.1f}x')
    print()
    print(f'{"batch (one core)":<40}{"sim s":>10}{"CPU s":>10}{"RTF (CPU)":>12}'
          f'{"RTF (wall)":>12}')
    for row in res['batch']:
        print(f'{"N = " + str(row["N"]):<40}{row["sim_seconds"]:>10.1f}'
              f'{row["cpu_seconds"]:>10.2f}{row["aggregate_rtf_cpu"]:>11.0f}x'
              f'{row["aggregate_rtf_wall"]:>11.0f}x')
    print()
    print(f'start-up (median of {args.starts} processes)')
    for key, val in res['startup'].items():
        print(f'  {key:<66}{val:8.3f}')
    nb = res['numba']
    print()
    if nb is None:
        print('numba: not installed here (pip install numba in a scratch venv to compare)')
    else:
        print(f'numba {nb["version"]}: import {nb["import_s"]:.2f} s; a 3-array kernel: '
              f'first call {nb["first_call_compile_s"]:.2f} s compiling, '
              f'{nb["first_call_from_cache_s"]:.2f} s from its cache; '
              f'{nb["call_us_3_arrays"]:.2f} µs per call')
    print()
    print('rerun: ' + res['command'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
