"""``backhoe-dob tune``: search the gains with Optuna over a robustness set of cases.

The spec has the sweep's ``name``, ``base`` and ``report`` and a ``tune`` section::

    tune:
      trials: 60                  # completed trials to reach (a resumed study counts its own)
      seed: 1                     # the sampler's seed
      sampler: tpe                # tpe (default; takes constraints) | random
      params:                     # what is searched, as sample.params of a sweep
        kp: {low: 1, high: 3000, log: true}
        kd: {low: 0.1, high: 300, log: true}
        k0: {low: 1, high: 1000, log: true}
      objective: pos_rms_max      # a row measure, minimised ...
      reduce: max                 # ... over the robustness runs: max (worst case) | mean
      constraints:                # on the worst case over the robustness runs
        sat_max: {max: 0.0}       #   never clip at the torque limit
        tau_rms_max: {max: 450}
      robustness:                 # the runs every trial makes (a sweep without sample)
        vary: {nominal_mass_scale: [0.8, 1.0, 1.2], soil.k_p: [0.5, 1.0, 2.0]}
        repeats: 1

Every trial is one chunk (its robustness runs stepped together in one batch) on the same
engines as a sweep.  The study lives in ``DIR/study.log`` (Optuna's journal storage:
append-only, safe to kill), so ``--resume`` continues it; trials that were running when
the process died are marked failed and asked again.  With more than one worker, trials
run in parallel (TPE's constant liar), so a study is reproducible for a given seed only
with ``--workers 1``.  The best feasible trial is written as a ROS parameter file,
``DIR/best.yaml``, that ``--params-file`` (a node) and ``--params`` (simulate, run) load.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from ..core.config import (DEFAULT_PARAMS_FILE, NODES, PARAM_BY_NAME, SHARED, config_dir,
                           read_params_file)
from . import store
from .engine import Interrupt, Progress, Spent, make_engine
from .spec import (SpecError, SweepSpec, Target, _fail, _integer, _mapping, _metric,
                   dimension, parse_spec, parse_target)

TUNE_KEYS = ('trials', 'seed', 'sampler', 'params', 'objective', 'reduce', 'constraints',
             'robustness')
ROBUST_KEYS = ('vary', 'cases', 'repeats', 'seed')
SAMPLERS = ('tpe', 'random')
#: constraint value given to a trial whose runs failed (Optuna wants finite numbers)
_INFEASIBLE = 1e300


@dataclass
class TuneSpec:
    spec: SweepSpec
    robust: SweepSpec
    trials: int
    seed: int
    sampler: str
    dims: tuple
    targets: tuple[Target, ...]
    objective: str
    reduce: str
    constraints: list[tuple[str, str, float]] = field(default_factory=list)

    def constraint_text(self) -> str:
        return ', '.join(f'{m} {"<=" if k == "max" else ">="} {b:g}'
                         for m, k, b in self.constraints) or 'none'


def parse_tune(spec: SweepSpec) -> TuneSpec:
    """The ``tune`` section of a spec, with its robustness set as a sweep."""
    raw = spec.tune
    if raw is None:
        raise _fail('tune', 'a tune spec needs a tune section')
    for key in ('vary', 'cases', 'sample'):
        if key in spec.raw:
            raise _fail(key, 'a tune spec varies its runs under tune.robustness')
    _mapping('tune', raw, TUNE_KEYS)
    trials = _integer('tune.trials', raw.get('trials', 50), 1, 1_000_000)
    seed = _integer('tune.seed', raw.get('seed', 0), 0)
    sampler = raw.get('sampler', 'tpe')
    if sampler not in SAMPLERS:
        raise _fail('tune.sampler', f'must be one of {", ".join(SAMPLERS)}; got {sampler!r}')
    robust_raw = raw.get('robustness') or {}
    _mapping('tune.robustness', robust_raw, ROBUST_KEYS)
    sub = {'name': spec.name, **({'base': spec.raw['base']} if 'base' in spec.raw else {}),
           **robust_raw}
    try:
        robust = parse_spec(sub, path=spec.path, text=spec.text)
    except SpecError as exc:
        raise SpecError(f'tune.robustness.{exc}') from None
    params = raw.get('params')
    if not isinstance(params, Mapping) or not params:
        raise _fail('tune.params', 'must map one or more parameter names to ranges')
    dims, targets = [], []
    from ..core.config import SuiteConfig
    from ..core.errors import ConfigError
    from .spec import Resolver
    resolver = Resolver(spec.base)
    for key, value in params.items():
        where = f'tune.params.{key}'
        t = parse_target(where, key, spec.joint_names)
        if t.param == 'preset':
            raise _fail(where, 'search numbers or choices of parameters, not presets')
        dim = dimension(where, t.text, value)
        for v in (dim.choices if dim.choices is not None else (dim.low, dim.high)):
            try:
                SuiteConfig.from_values(resolver.resolve([(t, v)], None)[2])
            except ConfigError as exc:
                raise _fail(where, f'{t.text} = {v!r}: {exc}') from None
        dims.append(dim)
        targets.append(t)
    objective = _metric('tune.objective', raw.get('objective', 'pos_rms_max'),
                        spec.joint_names)
    reduce = raw.get('reduce', 'max')
    if reduce not in ('max', 'mean'):
        raise _fail('tune.reduce', f'must be max or mean, got {reduce!r}')
    constraints = []
    craw = raw.get('constraints') or {}
    if not isinstance(craw, Mapping):
        raise _fail('tune.constraints', 'must map measures to {max: x} or {min: x}')
    for metric, bound in craw.items():
        where = f'tune.constraints.{metric}'
        _metric(where, metric, spec.joint_names)
        _mapping(where, bound, ('max', 'min'))
        if len(bound) != 1:
            raise _fail(where, 'give one bound: {max: x} or {min: x}')
        kind, b = next(iter(bound.items()))
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b):
            raise _fail(f'{where}.{kind}', f'must be a finite number, got {b!r}')
        constraints.append((metric, kind, float(b)))
    return TuneSpec(spec, robust, trials, seed, sampler, tuple(dims), tuple(targets),
                    objective, reduce, constraints)


def evaluate(ts: TuneSpec, rows: list[dict[str, Any]]) -> tuple[float, list[float]]:
    """(objective, constraint values <= 0 when met) of one trial's rows."""
    def values(metric: str) -> list[float]:
        return [r.get(metric, math.nan) for r in rows]
    failed = any(r.get('error') for r in rows) or not rows
    obj = values(ts.objective)
    if failed or not all(store.finite(v) for v in obj):
        return math.inf, [_INFEASIBLE] * len(ts.constraints)
    value = max(obj) if ts.reduce == 'max' else sum(obj) / len(obj)
    cons = []
    for metric, kind, bound in ts.constraints:
        vals = values(metric)
        if not all(store.finite(v) for v in vals):
            cons.append(_INFEASIBLE)
        elif kind == 'max':
            cons.append(max(vals) - bound)
        else:
            cons.append(bound - min(vals))
    return value, cons


def best_params_file(ts: TuneSpec, params: Mapping[str, Any], *, header: str) -> str:
    """The gains of a trial as a ROS parameter file (one block per node).

    It holds the searched parameters and every controller, observer or shared value the
    base sets away from the package defaults (e.g. a preset's K_d when only K_p was
    searched), so a node that loads it runs the trial's controller; plant, soil and noise
    values are the environment, not the controller, and are left out.
    """
    from .spec import Resolver
    resolver = Resolver(ts.spec.base)
    items = [(t, params[t.text]) for t in ts.targets]
    _, overrides, values = resolver.resolve(items, None)
    defaults = read_params_file(config_dir() / DEFAULT_PARAMS_FILE)
    keep = {t.param for t in ts.targets}
    for name, spec in PARAM_BY_NAME.items():
        if name == 'preset' or spec.node not in (SHARED, 'controller_node', 'observer_node'):
            continue
        if name in values and values[name] != defaults.get(name, spec.default):
            keep.add(name)
    blocks: dict[str, dict[str, Any]] = {}
    for name in sorted(keep, key=lambda n: list(PARAM_BY_NAME).index(n)):
        node = PARAM_BY_NAME[name].node
        key = '/**' if node == SHARED else node
        value = values[name]
        if name in ('kp', 'kd', 'k0') and isinstance(value, (int, float)):
            value = [value] * len(ts.spec.joint_names)
        if isinstance(value, list):
            value = [float(v) if isinstance(v, (int, float)) and not isinstance(v, bool)
                     else v for v in value]
        blocks.setdefault(key, {})[name] = value
    doc = {node: {'ros__parameters': blocks[node]} for node in
           ['/**', *NODES] if node in blocks}
    return header + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


@dataclass
class TuneOutcome(Spent):
    study: Any
    best: Any = None
    best_file: Path | None = None
    best_text: str = ''
    written: list[Path] = field(default_factory=list)
    summary: str = ''


def _storage(out: Path):
    import optuna
    from optuna.storages.journal import JournalFileBackend
    return optuna.storages.JournalStorage(JournalFileBackend(str(out / 'study.log')))


def _prepare(out: Path, ts: TuneSpec, resume: bool) -> None:
    meta = {'name': ts.spec.name, 'spec_path': str(ts.spec.path), 'spec': ts.spec.text}
    path = out / 'tune.json'
    old = store.previous(out, path, 'study', resume=resume,
                         present=path.is_file() or (out / 'study.log').is_file())
    if old is None:
        store.write_meta(path, meta)
    # the same study: the same spec, comments and layout aside
    elif yaml.safe_load(old.get('spec') or '') != yaml.safe_load(meta['spec']):
        raise SpecError(f'{out} holds a study of another spec ({old.get("spec_path")}); '
                        'choose another --out')


def run_tune(ts: TuneSpec, out: Path, *, scheduler: str | None = None,
             workers: int | None = None, resume: bool = False, trials: int | None = None,
             progress: str = 'auto', plots: bool = True) -> TuneOutcome:
    """Run (or continue) the study until ``trials`` trials are complete."""
    import optuna
    from optuna.trial import TrialState
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    _prepare(out, ts, resume)
    target = trials or ts.trials
    if ts.sampler == 'tpe':
        # constraints reach TPE through Trial.set_constraint (Optuna 5)
        sampler = optuna.samplers.TPESampler(seed=ts.seed)
    else:
        sampler = optuna.samplers.RandomSampler(seed=ts.seed)
    study = optuna.create_study(study_name=ts.spec.name, storage=_storage(out),
                                sampler=sampler, direction='minimize', load_if_exists=True)
    # trials a killed process left running: failed, and asked again
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)
        study.enqueue_trial(t.params)
    outcome = TuneOutcome(study)
    journal = store.Journal(out / store.JOURNAL)
    robust_runs = ts.robust.runs()  # validated once; trials only change the searched values
    R = len(robust_runs)

    def complete() -> int:
        return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))

    todo = max(0, target - complete())
    if todo:
        from .driver import base_row
        t0 = time.perf_counter()
        engine = make_engine(scheduler, workers)
        outcome.engine = engine.describe()
        slots = max(1, engine.slots // 2)
        bar = Progress(target, complete(), f'tune {ts.spec.name}', mode=progress,
                       unit='trial')
        inflight: dict[Any, tuple[Any, list]] = {}
        abort = False
        t1 = time.perf_counter()
        try:
            with Interrupt('stopping: finishing the running trials (Ctrl-C again to drop '
                           'them)') as stop:
                asked = 0
                while inflight or (asked < todo and not stop.requested.is_set()):
                    while (asked < todo and len(inflight) < slots
                           and not stop.requested.is_set()):
                        trial = study.ask()
                        asked += 1
                        params = {}
                        for dim in ts.dims:
                            if dim.choices is not None:
                                params[dim.name] = trial.suggest_categorical(
                                    dim.name, list(dim.choices))
                            else:
                                params[dim.name] = trial.suggest_float(
                                    dim.name, dim.low, dim.high, log=dim.log)
                        extra = [(t, params[t.text]) for t in ts.targets]
                        runs = ts.robust.runs(extra=extra, validate=False)
                        payload = [(r.index, r.values) for r in runs]
                        inflight[engine.submit(payload)] = (trial, runs)
                    for fut in engine.wait(list(inflight), 0.2):
                        trial, runs = inflight.pop(fut)
                        res = engine.result(fut)
                        rows = []
                        for r in runs:
                            row = base_row(r, ts.spec.joint_names)
                            row.update(res['rows'][r.index])
                            row.update(trial=trial.number, run=trial.number * R + r.index,
                                       cpu_s=res['cpu_s'] / R, wall_s=res['wall_s'] / R,
                                       worker=res['worker'])
                            for t in ts.targets:
                                row[t.text] = trial.params[t.text]
                            rows.append(row)
                        journal.append(rows)
                        value, cons = evaluate(ts, rows)
                        for (metric, kind, _), c in zip(ts.constraints, cons):
                            trial.set_constraint(f'{metric} {kind}', c)
                        trial.set_user_attr('constraints', cons)
                        trial.set_user_attr('feasible', all(c <= 0 for c in cons))
                        study.tell(trial, value)
                        sim = sum(r.get('sim_s') or 0.0 for r in rows
                                  if store.finite(r.get('sim_s')))
                        outcome.ran += 1
                        outcome.sim_s += sim
                        outcome.cpu_s += res['cpu_s']
                        bar.update(1, sim)
            outcome.interrupted = stop.requested.is_set()
        except KeyboardInterrupt:
            outcome.interrupted = abort = True
        finally:
            outcome.wall_s = time.perf_counter() - t1
            outcome.startup_s = t1 - t0
            bar.close()
            journal.close()
            engine.close(abort=abort)
            # trials asked but not told (a second Ctrl-C): failed, asked again on --resume
            for trial, _ in inflight.values():
                study.tell(trial, state=TrialState.FAIL)
                study.enqueue_trial(trial.params)
    _finish(ts, out, outcome, plots)
    return outcome


def best_trial(study):
    """The feasible complete trial of least value (None if there is none)."""
    from optuna.trial import TrialState
    ok = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
          if t.user_attrs.get('feasible', True) and t.value is not None
          and math.isfinite(t.value)]
    return min(ok, key=lambda t: (t.value, t.number)) if ok else None


def _finish(ts: TuneSpec, out: Path, outcome: TuneOutcome, plots: bool) -> None:
    import pandas as pd
    from optuna.trial import TrialState
    study = outcome.study
    trials = study.get_trials(deepcopy=False)
    table = pd.DataFrame([{
        'trial': t.number, 'state': t.state.name, 'value': t.value,
        'feasible': t.user_attrs.get('feasible'),
        **{f'constraint {m}': (c if i < len(t.user_attrs.get('constraints', [])) else None)
           for i, ((m, _, _), c) in enumerate(zip(ts.constraints,
                                                  t.user_attrs.get('constraints', [])))},
        **t.params} for t in trials])
    written = []
    if not table.empty:
        table.to_csv(out / 'trials.csv', index=False)
        written.append(out / 'trials.csv')
    rows = store.Journal(out / store.JOURNAL).read()
    told = {t.number for t in trials if t.state == TrialState.COMPLETE}
    rows = [r for r in rows if r.get('trial') in told]
    df = store.frame(rows, ['trial'] + ts.robust.inputs + [t.text for t in ts.targets])
    if not df.empty:
        written += store.write_tables(df, out)
    best = best_trial(study)
    outcome.best = best
    n_done = len(told)
    lines = [f'{n_done} trials complete; objective: {ts.reduce} of {ts.objective} over '
             f'{len(ts.robust.runs(validate=False))} robustness runs; constraints: '
             f'{ts.constraint_text()}']
    if best is None:
        lines.append('no feasible trial yet')
    else:
        header = (f'# backhoe-dob tune {ts.spec.path.name}: best of {n_done} trials '
                  f'(trial {best.number})\n# objective: {ts.reduce} of {ts.objective} over '
                  f'the robustness runs = {best.value:.6g}; constraints: '
                  f'{ts.constraint_text()}\n'
                  f'# load with: backhoe-dob simulate --params {out / "best.yaml"}   or   '
                  'ros2 run ... --ros-args --params-file best.yaml\n')
        text = best_params_file(ts, best.params, header=header)
        path = out / 'best.yaml'
        path.write_text(text)
        outcome.best_file, outcome.best_text = path, text
        written.append(path)
        lines.append(f'best: trial {best.number}, {ts.objective} ({ts.reduce}) = '
                     f'{best.value:.4g}: ' + ', '.join(f'{k}={v:.4g}' if isinstance(v, float)
                                                        else f'{k}={v}'
                                                        for k, v in best.params.items()))
        sub = df[df['trial'] == best.number] if not df.empty else df
        if not sub.empty:
            cols = [c for c in ts.robust.inputs if c in sub] + [ts.objective] + \
                [m for m, _, _ in ts.constraints if m != ts.objective]
            view = sub[cols].copy()
            for c in view.columns:
                view[c] = [f'{v:.3g}' if isinstance(v, float) else str(v) for v in view[c]]
            lines.append('best trial per robustness run:')
            lines.append(view.to_string(index=False))
    if plots and not table.empty:
        written += _history_plot(table, ts, out)
    outcome.written = written
    outcome.summary = '\n'.join(lines)


def _history_plot(table, ts: TuneSpec, out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np
    done = table[(table['state'] == 'COMPLETE') & np.isfinite(table['value'].astype(float))]
    if done.empty:
        return []
    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    feas = done['feasible'].fillna(True).astype(bool)
    ax.scatter(done['trial'][feas], done['value'][feas], s=14, label='feasible')
    if (~feas).any():
        ax.scatter(done['trial'][~feas], done['value'][~feas], s=14, marker='x',
                   color='0.5', label='constraint violated')
    best = np.minimum.accumulate(np.where(feas, done['value'], np.inf))
    ax.step(done['trial'], best, where='post', color='k', lw=1, label='best so far')
    if (done['value'] > 0).all():
        ax.set_yscale('log')
    ax.set_xlabel('trial')
    ax.set_ylabel(f'{ts.reduce} {ts.objective}')
    ax.set_title(f'tune {ts.spec.name}', fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(True, which='both', alpha=0.3)
    (out / 'plots').mkdir(exist_ok=True)
    path = out / 'plots' / 'history.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
