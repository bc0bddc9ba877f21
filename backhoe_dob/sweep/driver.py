"""A sweep from spec to tables: resume, chunk, execute, stream rows, report."""
from __future__ import annotations

import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import store
from .engine import Interrupt, Progress, Spent, StartingEngine, execute, make_engine
from .spec import Run, SweepSpec

#: largest chunk sent to a worker: batches of 16 run at ~1.2x the speed of single runs
#: (docs/kernels.md); larger ones only make progress and Ctrl-C coarser
MAX_CHUNK = 16


def chunk_size(pending: int, workers: int) -> int:
    """Runs per chunk: up to :data:`MAX_CHUNK`, and at least ~4 chunks per worker."""
    return max(1, min(MAX_CHUNK, math.ceil(pending / (4 * max(1, workers)))))


def make_chunks(runs: list[Run], size: int) -> list[list[Run]]:
    """Runs grouped by length (a batch steps equal lengths together), then cut."""
    order = sorted(runs, key=lambda r: (_steps(r), r.index))
    return [order[i:i + size] for i in range(0, len(order), size)]


def _steps(run: Run) -> float:
    v = run.values
    dur = v.get('duration') or 0.0
    if not dur:
        times = v.get('cycle_times') or [0.0]
        dur = float(times[-1]) + float(v.get('settle_time', 0.5))
    return round(float(dur) / float(v.get('dt', 0.001)))


def _vector(value: Any, n: int) -> list[float]:
    vals = list(value) if isinstance(value, (list, tuple)) else [value]
    return vals * n if len(vals) == 1 else vals


def base_row(run: Run, joints: tuple[str, ...]) -> dict[str, Any]:
    """The input columns of a run's row (everything but its measures)."""
    row: dict[str, Any] = {'run': run.index, 'point': run.point, 'repeat': run.repeat,
                           'seed': run.seed, **run.inputs}
    for name in ('kp', 'kd', 'k0'):
        for j, x in zip(joints, _vector(run.values[name], len(joints))):
            row[f'{name}_{j}'] = float(x)
    row.update(preset=run.preset or '', use_dob=bool(run.values.get('use_dob', True)),
               key=run.key, overrides=json.dumps(run.overrides), command=run.command())
    return row


@dataclass
class Outcome(Spent):
    total: int
    resumed: int = 0
    frame: Any = None
    report: dict[str, Any] = field(default_factory=dict)
    tables: list[Path] = field(default_factory=list)

    def speed_line(self) -> str:
        if not self.ran:
            return 'nothing to run: every row was already there'
        agg = self.sim_s / self.wall_s if self.wall_s > 0 else math.nan
        per = self.sim_s / self.cpu_s if self.cpu_s > 0 else math.nan
        return (f'{self.ran} runs, {self.sim_s:.0f} s simulated in {self.wall_s:.1f} s wall '
                f'on {self.engine} (+{self.startup_s:.1f} s start-up): {agg:.0f}x real time '
                f'aggregate; worker CPU {self.cpu_s:.1f} s, {per:.0f}x real time per core')

    def as_json(self) -> dict[str, Any]:
        df = self.frame
        failed = int((df['error'].fillna('') != '').sum()) if df is not None and len(df) \
            else 0
        return {'total': self.total, 'finished': 0 if df is None else int(len(df)),
                'resumed': self.resumed, 'ran': self.ran, 'failed': failed,
                'interrupted': self.interrupted, 'wall_s': self.wall_s,
                'startup_s': self.startup_s, 'cpu_s': self.cpu_s, 'sim_s': self.sim_s,
                'engine': self.engine, 'tables': [str(p) for p in self.tables],
                'written': [str(p) for p in self.report.get('written', [])]}


def run_sweep(spec: SweepSpec, runs: list[Run], out: Path, *, scheduler: str | None = None,
              workers: int | None = None, resume: bool = False, chunk: int | None = None,
              progress: str = 'auto', plots: bool = True, report: bool = True,
              engine=None) -> Outcome:
    """Run what is not in ``out`` yet, stream rows to its journal, write tables and report.

    ``report=False`` writes the tables only.  ``engine``: an engine already started (a
    benchmark's; left open), or a `StartingEngine` (used, and closed at the end), else one
    is made from ``scheduler`` and ``workers`` and closed at the end.  Raises SpecError
    (nothing run) when ``out`` holds another sweep, or results and not ``resume``.
    """
    starting = engine if isinstance(engine, StartingEngine) else None
    if starting is not None:
        engine = None
    own = engine is None
    # the tables' libraries (pandas, pyarrow: ~0.5 s) load while the workers start and run
    threading.Thread(target=store.preload, name='preload-tables', daemon=True).start()
    meta = {'name': spec.name, 'spec_path': str(spec.path), 'spec': spec.text,
            'inputs': spec.inputs, 'joint_names': list(spec.joint_names),
            'total': len(runs), 'keys': [r.key for r in runs]}
    prior = store.prepare(out, meta, resume=resume)
    keys = {r.key: r for r in runs}
    done = {row['key'] for row in prior if row.get('key') in keys}
    pending = [r for r in runs if r.key not in done]
    outcome = Outcome(total=len(runs), resumed=len(done))
    journal = store.Journal(out / store.JOURNAL)
    if pending:
        if resume and done:
            print(f'resuming {spec.name}: {len(done)} of {len(runs)} runs already done, '
                  f'{len(pending)} to run', file=sys.stderr)
        t0 = time.perf_counter()
        engine = engine or (starting.get() if starting is not None
                            else make_engine(scheduler, workers))
        # the workers build what the runs share (models, the plan) before the clock starts
        engine.warm(pending[0].values)
        outcome.engine = engine.describe()
        outcome.startup_s = time.perf_counter() - t0
        size = chunk or spec.chunk or chunk_size(len(pending), engine.slots // 2)
        chunks = make_chunks(pending, size)
        payloads = [[(r.index, r.values) for r in c] for c in chunks]
        bar = Progress(len(runs), len(done), spec.name, mode=progress)
        joints = spec.joint_names
        by_index = {r.index: r for r in runs}

        def on_result(i: int, res: dict[str, Any]) -> None:
            n = max(1, len(res['rows']))
            rows = []
            for index, measures in res['rows'].items():
                row = base_row(by_index[int(index)], joints)
                row.update(measures)
                row.update(wall_s=res['wall_s'] / n, cpu_s=res['cpu_s'] / n,
                           worker=res['worker'])
                rows.append(row)
            journal.append(rows)
            sim = sum(r['sim_s'] for r in rows if store.finite(r.get('sim_s')))
            outcome.ran += len(rows)
            outcome.sim_s += sim
            outcome.cpu_s += res['cpu_s']
            bar.update(len(rows), sim)

        t1 = time.perf_counter()
        abort = False
        try:
            with Interrupt() as stop:
                complete = execute(engine, payloads, on_result, stop)
            outcome.interrupted = not complete
        except KeyboardInterrupt:
            outcome.interrupted = abort = True
        finally:
            outcome.wall_s = time.perf_counter() - t1
            bar.close()
            journal.close()
            if starting is not None:
                starting.close(abort=abort)
            elif own or abort:
                engine.close(abort=abort)
    elif starting is not None:
        starting.close()  # nothing to run (all resumed)
    rows = journal.read()
    df = store.frame([r for r in rows if r.get('key') in keys], spec.inputs)
    outcome.frame = df
    if not df.empty:
        outcome.tables = store.write_tables(df, out)
    if not df.empty and report:
        from .report import write_report  # pandas, matplotlib, SALib: only when needed
        outcome.report = write_report(df, spec, out, plots=plots)
    return outcome
