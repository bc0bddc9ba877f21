"""PNG figures like the paper's Figs. 6-9 (and 11-12), from aligned arrays.

A *series* is a mapping with ``t`` (N,) [s] and (N, n) arrays ``q``, ``q_d``, ``tau_dis``,
``tau_dis_hat``, so a simulator result and a bag read back plot alike.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

FIGURES = (
    ('fig6_position_tracking.png', 'Position tracking', 'angle [rad]'),
    ('fig7_position_error.png', 'Position error q_d - q', 'error [rad]'),
    ('fig8_disturbance_tracking.png', 'Loading torque: true and estimated', 'torque [N m]'),
    ('fig9_disturbance_error.png', 'Disturbance error tau_dis - tau_dis_hat', 'error [N m]'),
)


def plot_runs(runs: Mapping[str, Mapping[str, np.ndarray]], joints: Sequence[str],
              outdir: str | Path, *, title: str = '') -> list[Path]:
    """Write the four figures for one or more labelled runs; return their paths."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = []
    n = len(joints)
    for idx, (fname, name, ylabel) in enumerate(FIGURES):
        fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n + 0.6), sharex=True,
                                 squeeze=False)
        for j, ax in enumerate(axes[:, 0]):
            for k, (label, s) in enumerate(runs.items()):
                color = f'C{k}'
                t = s['t']
                if idx == 0:
                    if k == 0:
                        ax.plot(t, s['q_d'][:, j], 'k--', lw=1.2, label='desired')
                    ax.plot(t, s['q'][:, j], color=color, lw=1, label=label)
                elif idx == 1:
                    ax.plot(t, s['q_d'][:, j] - s['q'][:, j], color=color, lw=1, label=label)
                elif idx == 2:
                    if k == 0:
                        ax.plot(t, s['tau_dis'][:, j], 'k-', lw=1.6, label='true')
                    ax.plot(t, s['tau_dis_hat'][:, j], color=color, lw=1, ls='--',
                            label=f'estimate, {label}')
                else:
                    ax.plot(t, s['tau_dis'][:, j] - s['tau_dis_hat'][:, j], color=color,
                            lw=1, label=label)
            ax.set_ylabel(f'({chr(97 + j)}) {joints[j]}\n{ylabel}', fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=7, loc='best')
        axes[-1, 0].set_xlabel('time [s]')
        fig.suptitle(f'{name}{" - " + title if title else ""}', fontsize=10)
        fig.tight_layout()
        path = outdir / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
