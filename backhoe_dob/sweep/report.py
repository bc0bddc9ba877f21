"""What a tuner looks at: heat maps, the Pareto front, sensitivity indices, a summary.

All of it is computed from the results table (one row per run), first averaged over the
noise repeats of each design point.  ``report`` in the spec chooses the measures::

    report:
      metrics: [pos_rms_max, dis_rms_max, tau_rms_max, lag_max]   # summary, heat maps
      heatmaps: [{x: nominal_mass_scale, y: soil.k_p, metric: pos_rms_max}]
      pareto: {x: pos_rms_max, y: tau_rms_max}       # tracking error vs effort
      sensitivity: {metrics: [pos_rms_max], log: true}   # log: analyze log10 of the measure
      top: 5                                          # best points in the summary

Sensitivity indices come from SALib on the spec's ``sample`` inputs: Sobol' first-order
and total indices for a ``saltelli`` design, Morris' mu* and sigma for ``morris``, and the
moment-independent delta (with S1) for random, lhs or sobol designs; one analysis per
combination of the other inputs (cases, grid axes).
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .spec import SweepSpec
from .worker import SUMMARY

_MAX_FACETS = 12
_MAX_LEVELS = 30


def points_table(df, spec: SweepSpec):
    """One row per design point: inputs, and each measure averaged over its repeats
    (``n_ok`` finished without error, ``n`` runs)."""
    import pandas as pd
    if df.empty:
        return df
    measures = [c for c in df.columns if c in _measure_columns(df, spec)]
    ok = df[df['error'].fillna('') == ''] if 'error' in df else df
    inputs = [c for c in spec.inputs if c in df.columns]
    first = df.groupby('point', sort=True)[inputs].first() if inputs else \
        pd.DataFrame(index=sorted(df['point'].unique()))
    mean = ok.groupby('point', sort=True)[measures].mean()
    counts = df.groupby('point').size().rename('n')
    n_ok = ok.groupby('point').size().rename('n_ok')
    out = first.join([mean, counts, n_ok], how='left')
    out['n_ok'] = out['n_ok'].fillna(0).astype(int)
    return out.reset_index()


def _measure_columns(df, spec: SweepSpec) -> list[str]:
    from .worker import metric_names
    return [c for c in metric_names(spec.joint_names) if c in df.columns]


def pareto_front(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the points no other point beats in both x and y (both minimised),
    sorted by x; non-finite points are never on it."""
    ok = np.nonzero(np.isfinite(x) & np.isfinite(y))[0]
    order = ok[np.lexsort((y[ok], x[ok]))]
    front, best = [], math.inf
    for i in order:
        if y[i] < best:
            front.append(i)
            best = y[i]
    return np.array(front, dtype=int)


def _fmt(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            return 'nan'
        return f'{v:.3g}'
    return str(v)


def _label(row, names: list[str]) -> str:
    return ', '.join(f'{n}={_fmt(row[n])}' for n in names)


# -- sensitivity --------------------------------------------------------------------------
def sensitivity(df, spec: SweepSpec):
    """SALib indices of the sampled inputs, per group of the other inputs.

    Returns (table, notes): a DataFrame with columns group, metric, param, index, value,
    conf; notes say what was skipped and why.
    """
    import pandas as pd
    notes: list[str] = []
    if spec.sample is None or df.empty:
        return pd.DataFrame(), notes
    from SALib.analyze import delta, morris, sobol
    from . import sampling
    samp = spec.sample
    S = samp.size
    X = samp.design()
    problem = sampling.problem(samp.dims)
    pts = points_table(df, spec)
    groups = pts['point'] // S
    others = [c for c in spec.inputs if c not in [t.text for t in samp.targets]]
    rows = []
    log = spec.report['sensitivity']['log']
    for g in sorted(groups.unique()):
        sub = pts[groups == g].set_index('point')
        label = _label(sub.iloc[0], others) if others else 'all'
        want = np.arange(g * S, (g + 1) * S)
        for metric in spec.report['sensitivity']['metrics']:
            if metric not in sub:
                continue
            y = sub[metric].reindex(want).to_numpy(dtype=float)
            if log:
                with np.errstate(divide='ignore', invalid='ignore'):
                    y = np.where(y > 0, np.log10(y), np.nan)
            if not np.all(np.isfinite(y)):
                notes.append(f'{label}: {metric}: {int(np.sum(~np.isfinite(y)))} of {S} '
                             'points missing or failed; not analyzed')
                continue
            if np.ptp(y) == 0:
                notes.append(f'{label}: {metric} does not vary; not analyzed')
                continue
            seed = samp.seed
            if samp.method == 'saltelli':
                si = sobol.analyze(problem, y, calc_second_order=False, seed=seed)
                kinds = (('S1', 'S1_conf'), ('ST', 'ST_conf'))
            elif samp.method == 'morris':
                si = morris.analyze(problem, X, y, num_levels=samp.levels, seed=seed)
                kinds = (('mu_star', 'mu_star_conf'), ('sigma', None))
            else:
                # the classic (Plischke) estimator; SALib 1.6 also gives 'balanced' and
                # 'step' variants, the latter for inputs split at zero
                # SALib resets the warning filters and warns about the variants not used:
                # recorded and dropped
                with warnings.catch_warnings(record=True):
                    si = delta.analyze(problem, X, y, seed=seed)
                si['delta'], si['delta_conf'] = si['delta_raw'], si['delta_raw_conf']
                kinds = (('delta', 'delta_conf'), ('S1', 'S1_conf'))
            for k, dim in enumerate(samp.dims):
                for name, conf in kinds:
                    rows.append({'group': label, 'metric': ('log10 ' if log else '') + metric,
                                 'param': dim.name, 'index': name,
                                 'value': float(np.asarray(si[name])[k]),
                                 'conf': float(np.asarray(si[conf])[k]) if conf else math.nan})
    return pd.DataFrame(rows), notes


# -- plots --------------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _safe(name: str) -> str:
    return ''.join(c if c.isalnum() or c in '-_.' else '_' for c in name)


def _levels(values, *, sort: bool = True) -> list:
    """Distinct values, sorted (or in order of appearance)."""
    uniq = []
    for v in values:
        if not any(v == u for u in uniq):
            uniq.append(v)
    if not sort:
        return uniq
    try:
        return sorted(uniq)
    except TypeError:
        return uniq


def heatmaps(pts, spec: SweepSpec, out: Path) -> list[Path]:
    """Heat maps of measures over two inputs, one panel per value of the other grid
    inputs (or case), averaged over sampled inputs and repeats."""
    plt = _plt()
    from matplotlib.colors import LogNorm, Normalize
    grid_inputs = (['case'] if spec.cases else []) + [t.text for t, _ in spec.axes]
    wanted = spec.report.get('heatmaps')
    if wanted is None:
        axes_ = [t.text for t, _ in spec.axes]
        if len(axes_) >= 2:
            x, y = axes_[0], axes_[1]
        elif len(axes_) == 1 and spec.cases:
            x, y = axes_[0], 'case'
        else:
            return []
        wanted = [{'x': x, 'y': y, 'metric': m} for m in spec.report['metrics']]
    paths = []
    for h in wanted:
        x, y, metric = h['x'], h['y'], h['metric']
        if metric not in pts or x not in pts or y not in pts:
            continue
        facets = [c for c in grid_inputs if c not in (x, y) and c in pts]
        keys = pts[facets].astype(str).agg(', '.join, axis=1) if facets else None
        # panels in the spec's order (cases as listed, grid values as given)
        groups = _levels(list(keys), sort=False) if keys is not None else ['']
        groups = groups[:_MAX_FACETS]
        xs, ys = _levels(pts[x].tolist()), _levels(pts[y].tolist())
        if len(xs) > _MAX_LEVELS or len(ys) > _MAX_LEVELS:
            continue
        vals = pts[metric].to_numpy(dtype=float)
        finite = vals[np.isfinite(vals)]
        if finite.size == 0:
            continue
        if np.all(finite > 0) and finite.max() / finite.min() > 10:
            norm = LogNorm(finite.min(), finite.max())
        else:
            norm = Normalize(finite.min(), finite.max())
        ncol = min(len(groups), 3)
        nrow = math.ceil(len(groups) / ncol)
        fig, axs = plt.subplots(nrow, ncol, figsize=(4.2 * ncol + 1.2, 3.6 * nrow),
                                squeeze=False, constrained_layout=True)
        im = None
        for k, gname in enumerate(groups):
            ax = axs[k // ncol][k % ncol]
            sub = pts if keys is None else pts[keys == gname]
            Z = np.full((len(ys), len(xs)), np.nan)
            for i, yv in enumerate(ys):
                for j, xv in enumerate(xs):
                    cell = sub[(sub[x] == xv) & (sub[y] == yv)][metric].to_numpy(dtype=float)
                    cell = cell[np.isfinite(cell)]
                    if cell.size:
                        Z[i, j] = cell.mean()
            im = ax.imshow(Z, origin='lower', aspect='auto', norm=norm, cmap='viridis')
            ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], rotation=30)
            ax.set_yticks(range(len(ys)), [_fmt(v) for v in ys])
            ax.set_xlabel(x)
            ax.set_ylabel(y)
            ax.set_title(gname or metric, fontsize=9)
            if len(xs) * len(ys) <= 100:
                for i in range(len(ys)):
                    for j in range(len(xs)):
                        if np.isfinite(Z[i, j]):
                            bright = norm(Z[i, j]) > 0.6  # viridis is light at the top
                            ax.text(j, i, f'{Z[i, j]:.2g}', ha='center', va='center',
                                    fontsize=7, color='k' if bright else 'w')
        for k in range(len(groups), nrow * ncol):
            axs[k // ncol][k % ncol].set_visible(False)
        fig.colorbar(im, ax=axs, label=metric, shrink=0.9)
        fig.suptitle(f'{spec.name}: {metric} over {x} x {y}', fontsize=10)
        path = out / f'heatmap_{_safe(metric)}_{_safe(x)}_{_safe(y)}.png'
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def pareto_plot(pts, spec: SweepSpec, out: Path):
    """Tracking error against effort, every design point, the front highlighted.

    Returns (path, front table)."""
    plt = _plt()
    xm, ym = spec.report['pareto']['x'], spec.report['pareto']['y']
    if xm not in pts or ym not in pts:
        return None, None
    x = pts[xm].to_numpy(dtype=float)
    y = pts[ym].to_numpy(dtype=float)
    front = pareto_front(x, y)
    fig, ax = plt.subplots(figsize=(6.4, 4.6), constrained_layout=True)
    color_by = 'case' if spec.cases else next(
        (c for c in spec.inputs if c in pts and len(_levels(pts[c].tolist())) <= 8), None)
    if color_by:
        for lv in _levels(pts[color_by].tolist(), sort=color_by != 'case'):
            m = (pts[color_by] == lv).to_numpy()
            ax.scatter(x[m], y[m], s=14, alpha=0.7, label=f'{color_by}={_fmt(lv)}')
    else:
        ax.scatter(x, y, s=14, alpha=0.6, color='0.5', label='design points')
    if front.size:
        ax.plot(x[front], y[front], 'ko-', lw=1, ms=7, mfc='none',
                label=f'Pareto front ({front.size})')
    pos = np.isfinite(x) & np.isfinite(y)
    for v, setter in ((x[pos], ax.set_xscale), (y[pos], ax.set_yscale)):
        if v.size and np.all(v > 0) and v.max() > 10 * v.min():
            setter('log')
    ax.set_xlabel(xm)
    ax.set_ylabel(ym)
    ax.set_title(f'{spec.name}: {len(pts)} design points', fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(True, which='both', alpha=0.3)
    path = out / f'pareto_{_safe(xm)}_{_safe(ym)}.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path, pts.iloc[front]


def sensitivity_plot(table, spec: SweepSpec, out: Path) -> list[Path]:
    """Bar charts of the indices: one figure per group, a panel per measure."""
    if table is None or table.empty:
        return []
    plt = _plt()
    paths = []
    for g, (group, sub) in enumerate(table.groupby('group', sort=False)):
        if g >= _MAX_FACETS:
            break
        metrics = list(dict.fromkeys(sub['metric']))
        fig, axs = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics) + 0.6, 3.8),
                                squeeze=False, constrained_layout=True)
        for k, metric in enumerate(metrics):
            ax = axs[0][k]
            m = sub[sub['metric'] == metric]
            params = list(dict.fromkeys(m['param']))
            kinds = list(dict.fromkeys(m['index']))
            w = 0.8 / len(kinds)
            for j, kind in enumerate(kinds):
                mk = m[m['index'] == kind].set_index('param').reindex(params)
                err = mk['conf'].to_numpy(dtype=float)
                ax.bar(np.arange(len(params)) + (j - (len(kinds) - 1) / 2) * w,
                       mk['value'].to_numpy(dtype=float), w, label=kind,
                       yerr=None if np.all(np.isnan(err)) else np.nan_to_num(err),
                       capsize=3)
            ax.set_xticks(range(len(params)), params, rotation=30, ha='right')
            ax.set_title(metric, fontsize=9)
            ax.axhline(0, color='k', lw=0.5)
            ax.legend(fontsize=7)
        fig.suptitle(f'{spec.name}: sensitivity ({spec.sample.method} design)'
                     + (f' — {group}' if group != 'all' else ''), fontsize=10)
        path = out / f'sensitivity_{g:02d}.png'
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


# -- summary ------------------------------------------------------------------------------
def summary(df, pts, spec: SweepSpec, *, front=None, sens=None, notes=(), top: int | None = None
            ) -> str:
    """A short text summary: failures, the best points, the front, the top indices."""
    import pandas as pd
    lines = []
    if df.empty:
        return 'no finished runs'
    errors = df[df['error'].fillna('') != ''] if 'error' in df else df.iloc[:0]
    if len(errors):
        lines.append(f'{len(errors)} run(s) failed, e.g. run {int(errors.iloc[0]["run"])}: '
                     f'{errors.iloc[0]["error"]}')
    metrics = [m for m in spec.report['metrics'] if m in pts]
    key = metrics[0] if metrics else None
    top = spec.report['top'] if top is None else top
    inputs = [c for c in spec.inputs if c in pts]
    if key and top:
        best = pts.sort_values(key, na_position='last').head(top)
        cols = ['point'] + inputs + metrics
        table = best[cols].copy()
        for c in table.columns:
            table[c] = [_fmt(v) for v in table[c]]
        reps = f' (mean of {spec.repeats} noise seeds)' if spec.repeats > 1 else ''
        lines.append(f'best {len(best)} of {len(pts)} design points by {key}{reps}:')
        with pd.option_context('display.width', 200, 'display.max_columns', 50):
            lines.append(table.to_string(index=False))
    if front is not None and len(front):
        xm, ym = spec.report['pareto']['x'], spec.report['pareto']['y']
        lines.append(f'Pareto front ({xm} vs {ym}): {len(front)} of {len(pts)} points, from '
                     f'{_fmt(front[xm].iloc[0])} at {ym} {_fmt(front[ym].iloc[0])} to '
                     f'{_fmt(front[xm].iloc[-1])} at {_fmt(front[ym].iloc[-1])}')
    if sens is not None and not sens.empty:
        lead = {'saltelli': 'ST', 'morris': 'mu_star'}.get(spec.sample.method, 'delta')
        for (group, metric), sub in sens[sens['index'] == lead].groupby(['group', 'metric'],
                                                                        sort=False):
            sub = sub.sort_values('value', ascending=False)
            parts = ', '.join(f'{r.param} {r.value:.2f}' + (f' ± {r.conf:.2f}'
                                                             if math.isfinite(r.conf) else '')
                              for r in sub.itertuples())
            where = '' if group == 'all' else f' [{group}]'
            lines.append(f'sensitivity {lead} of {metric}{where}: {parts}')
    lines.extend(f'note: {n}' for n in notes)
    return '\n'.join(lines)


def write_report(df, spec: SweepSpec, out: Path, *, plots: bool = True) -> dict[str, Any]:
    """Points table, Pareto front, sensitivity and plots; what was written and the summary."""
    pts = points_table(df, spec)
    written: list[Path] = []
    front = None
    sens, notes = None, []
    if not pts.empty:
        pts.to_csv(out / 'points.csv', index=False)
        written.append(out / 'points.csv')
        xm, ym = spec.report['pareto']['x'], spec.report['pareto']['y']
        if xm in pts and ym in pts:
            idx = pareto_front(pts[xm].to_numpy(dtype=float), pts[ym].to_numpy(dtype=float))
            front = pts.iloc[idx]
            front.to_csv(out / 'pareto.csv', index=False)
            written.append(out / 'pareto.csv')
        complete = len(df) == spec.size
        if spec.sample is not None:
            if complete:
                sens, notes = sensitivity(df, spec)
                if sens is not None and not sens.empty:
                    sens.to_csv(out / 'sensitivity.csv', index=False)
                    written.append(out / 'sensitivity.csv')
            else:
                notes.append(f'sensitivity needs every run ({len(df)} of {spec.size} '
                             'finished); run again with --resume')
        if plots:
            pdir = out / 'plots'
            pdir.mkdir(exist_ok=True)
            written += heatmaps(pts, spec, pdir)
            path, _ = pareto_plot(pts, spec, pdir)
            if path:
                written.append(path)
            written += sensitivity_plot(sens, spec, pdir)
    return {'points': pts, 'front': front, 'sensitivity': sens, 'notes': notes,
            'written': written,
            'summary': summary(df, pts, spec, front=front, sens=sens, notes=notes)}


__all__ = ['SUMMARY', 'points_table', 'pareto_front', 'sensitivity', 'write_report']
