"""Error measures of the paper (eqs. 15-16) and their Table 3 layout.

Metrics take plain arrays, so a simulator result and a bag read back are measured alike::

    Err_q   = sqrt(Σ (q_d - q)² / n)              (15)
    Err_tau = sqrt(Σ (tau_dis - tau_dis_hat)² / n)  (16)

per joint over the ``n`` samples of a run.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: The paper's Table 3 (co-simulation, K_p = 2I, K_d = 0.5I, K_0 = 5I), boom/stick/bucket.
PAPER_TABLE3 = {
    'position_rms_rad': (0.1426, 0.3424, 0.2343),
    'disturbance_rms_nm': (1.319, 1.412, 1.012),
}


def rms(x: Array) -> Array:
    """Root mean square along the first axis (per joint)."""
    x = np.asarray(x, dtype=float)
    return np.sqrt(np.mean(x * x, axis=0))


@dataclass(frozen=True)
class RunMetrics:
    """Per-joint errors of one run.

    Attributes
    ----------
    joints : tuple of str
    position_rms_rad : (n,) array — eq. (15)
    disturbance_rms_nm : (n,) array — eq. (16)
    peak_disturbance_nm : (n,) array — max |tau_dis|
    """

    joints: tuple[str, ...]
    position_rms_rad: Array
    disturbance_rms_nm: Array
    peak_disturbance_nm: Array

    @property
    def disturbance_rms_fraction(self) -> Array:
        """Eq. (16) relative to the peak loading torque of each joint; NaN for a joint
        that carried no load (peak below 1e-9 N m: the swing of a dig, any joint of a run
        that ended before the soil), where the ratio only divides rounding by rounding
        (it printed 6.4e+07 %)."""
        peak = self.peak_disturbance_nm
        with np.errstate(divide='ignore', invalid='ignore'):
            return np.where(peak > 1e-9, self.disturbance_rms_nm / peak, np.nan)


def run_metrics(joints: Sequence[str], q: Array, q_d: Array, tau_dis: Array,
                tau_dis_hat: Array) -> RunMetrics:
    """Eqs. (15)-(16) from aligned (N, n) arrays."""
    return RunMetrics(joints=tuple(joints), position_rms_rad=rms(np.asarray(q_d) - q),
                      disturbance_rms_nm=rms(np.asarray(tau_dis) - tau_dis_hat),
                      peak_disturbance_nm=np.max(np.abs(tau_dis), axis=0))


def metrics_json(m: RunMetrics, *, preset: str | None, dob: bool | None, sim_seconds: float,
                 wall_seconds: float, **extra: Any) -> dict[str, Any]:
    """The ``--json`` object shared by simulate, run and analyze."""
    out: dict[str, Any] = {
        'preset': preset,
        'dob': None if dob is None else bool(dob),
        'joints': list(m.joints),
        'position_rms_rad': [float(x) for x in m.position_rms_rad],
        'disturbance_rms_nm': [float(x) for x in m.disturbance_rms_nm],
        'peak_disturbance_nm': [float(x) for x in m.peak_disturbance_nm],
        'sim_seconds': float(sim_seconds),
        'wall_seconds': float(wall_seconds),
    }
    out.update(extra)
    return out


def format_table(runs: Sequence[tuple[str, RunMetrics]], *, paper: bool = True) -> str:
    """Table 3 layout: one row per measure and run, one column per joint."""
    joints = runs[0][1].joints
    width = max(10, *(len(j) for j in joints))
    label_w = max(34, *(len(name) + 24 for name, _ in runs))
    head = f'{"RMS error":<{label_w}}' + ''.join(f'{j:>{width + 2}}' for j in joints)
    lines = [head, '-' * len(head)]

    def row(label: str, values) -> str:
        return f'{label:<{label_w}}' + ''.join(
            f'{v:>{width + 2}.4g}' if np.isfinite(v) else f'{"n/a":>{width + 2}}'
            for v in values)

    for name, m in runs:
        lines.append(row(f'Trajectory tracking (rad) {name}', m.position_rms_rad))
    for name, m in runs:
        lines.append(row(f'Disturbance tracking (N m) {name}', m.disturbance_rms_nm))
    for name, m in runs:
        lines.append(row(f'  as % of peak |tau_dis| {name}', 100 * m.disturbance_rms_fraction))
    lines.append(row('Peak |tau_dis| (N m)', runs[0][1].peak_disturbance_nm))
    if paper and len(joints) == 3:
        lines.append(row('Paper Table 3, trajectory (rad)', PAPER_TABLE3['position_rms_rad']))
        lines.append(row('Paper Table 3, disturbance (N)', PAPER_TABLE3['disturbance_rms_nm']))
    return '\n'.join(lines)
