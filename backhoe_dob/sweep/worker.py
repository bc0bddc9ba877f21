"""What a sweep worker does with a chunk of runs: one batch call, one row of measures each.

:func:`run_chunk` is the only function the engines send (a process pool pickles it by
name, as does Dask), so a worker needs nothing but this package installed.  A chunk is a
list of ``(index, values)`` pairs, ``values`` the run's full flat parameter mapping (no
resolved paths: a worker on another machine validates it against its own package files).

Measures per joint, over every sample of the run (the paper's eqs. 15-16 and more):

==================  ===========================================================
``pos_rms_J``       eq. (15), RMS of q_d - q, measured q (with sensor noise) [rad]
``pos_rms_true_J``  the same against the true joint angle [rad]
``dis_rms_J``       eq. (16), RMS of tau_dis - tau_dis_hat [N m]
``dis_peak_J``      max |tau_dis| [N m]
``tau_rms_J``       RMS of the command [N m];  ``tau_peak_J``: max |tau| [N m]
``tau_rate_rms_J``  RMS of the command's rate, (tau_k - tau_k-1) / dt [N m/s]: the chatter
                    that gains and sensor noise put on the actuators
``sat_J``           share of the steps whose command was clipped at the torque limit
``lag_J``           estimate lag [s]: the delay d at which the estimate correlates best
                    with the loading torque, tau_dis_hat(t) ~ tau_dis(t - d) (for the
                    momentum observer about 1/K_0); NaN without soil contact
==================  ===========================================================

and over joints: ``pos_rms_max`` (worst joint), ``pos_rms_mean``, ``pos_rms_true_max``,
``dis_rms_max``, ``dis_rel_max`` (eq. 16 over the peak load, worst joint),
``tau_rms_max``, ``tau_peak_max``, ``tau_rate_rms_max``, ``sat_max``, ``lag_max``.
"""
from __future__ import annotations

import math
import os
import socket
import time
from typing import Any

import numpy as np

PER_JOINT = ('pos_rms', 'pos_rms_true', 'dis_rms', 'dis_peak', 'tau_rms', 'tau_peak',
             'tau_rate_rms', 'sat', 'lag')
SUMMARY = ('pos_rms_max', 'pos_rms_mean', 'pos_rms_true_max', 'dis_rms_max', 'dis_rel_max',
           'tau_rms_max', 'tau_peak_max', 'tau_rate_rms_max', 'sat_max', 'lag_max')
#: the series a worker keeps of each run (for the lag and the torque rate)
KEEP = ('tau_dis', 'tau_dis_hat', 'tau')
#: longest estimate lag looked for [s]
MAX_LAG_S = 2.0
#: models and reference tables a worker keeps between chunks (a sweep over gains builds
#: each once); cleared past this many entries
CACHE_ENTRIES = 64
_cache: dict = {}


def metric_names(joint_names: tuple[str, ...] | list[str]) -> list[str]:
    """Every measure column of a row, per joint then summaries."""
    return [f'{m}_{j}' for m in PER_JOINT for j in joint_names] + list(SUMMARY)


def estimate_lag(tau_dis: np.ndarray, tau_hat: np.ndarray, dt: float,
                 max_lag_s: float = MAX_LAG_S) -> np.ndarray:
    """Per joint, the delay ``d`` in [0, max_lag_s] at which the estimate correlates best
    with the delayed loading torque, ``corr(tau_hat[k], tau_dis[k - d])``, means removed,
    over the soil contact (from the first loaded sample to the last plus ``max_lag_s``);
    refined between steps by a parabola through the three best; NaN without contact.

    Correlation rather than a least-squares fit, because with a wrong model the estimate
    is the *lumped* disturbance (soil load plus model error): the model error adds an
    offset and a scale to the estimate, which correlation ignores and a fit does not.
    Every lag at once from one FFT cross-correlation and cumulative sums, O(N log N):
    about 1 ms for a dig cycle's three joints (~4 % of its run).  numpy's FFT, not
    scipy's: importing ``scipy.fft`` cost every worker 0.6 s of its start-up.
    """
    fft = np.fft
    x = np.asarray(tau_dis, dtype=float)
    y = np.asarray(tau_hat, dtype=float)
    steps, n = x.shape
    out = np.full(n, math.nan)
    D = int(round(max_lag_s / dt))
    for j in range(n):
        loaded = np.flatnonzero(x[:, j])
        if loaded.size < 3:
            continue
        lo, hi = loaded[0], min(steps, loaded[-1] + D + 1)
        a, b = x[lo:hi, j], y[lo:hi, j]
        m = hi - lo
        dmax = min(D, m // 2)
        if dmax < 2:
            continue
        L = next_fast_len(2 * m)
        # sab[d] = sum_k a[k] b[k + d], k < m - d
        sab = fft.irfft(np.conj(fft.rfft(a, L)) * fft.rfft(b, L), L)[:dmax + 1]
        d = np.arange(dmax + 1)
        cnt = m - d
        ca, caa = np.cumsum(a), np.cumsum(a * a)
        cb, cbb = np.cumsum(b[::-1])[::-1], np.cumsum((b * b)[::-1])[::-1]
        sa, saa = ca[m - 1 - d], caa[m - 1 - d]      # a[0 .. m-d-1]
        sb, sbb = cb[d], cbb[d]                      # b[d .. m-1]
        cov = sab - sa * sb / cnt
        var = (saa - sa * sa / cnt) * (sbb - sb * sb / cnt)
        with np.errstate(invalid='ignore', divide='ignore'):
            r = np.where(var > 0, cov / np.sqrt(np.maximum(var, 0.0)), -np.inf)
        i = int(np.argmax(r))
        if not np.isfinite(r[i]):
            continue
        frac = 0.0
        if 0 < i < dmax and np.isfinite(r[i - 1]) and np.isfinite(r[i + 1]):
            den = r[i - 1] - 2.0 * r[i] + r[i + 1]
            if den < 0:
                frac = 0.5 * (r[i - 1] - r[i + 1]) / den
        out[j] = (i + frac) * dt
    return out


def next_fast_len(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n: a length the FFT does fast (``scipy.fft.next_fast_len``
    for a real transform)."""
    n = int(n)
    best = 1 << max(0, (n - 1).bit_length())  # a power of two is always one
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            # the smallest power of two that lifts p35 to n or above
            q = p35 << max(0, (-(-n // p35) - 1).bit_length())
            best = min(best, q)
            p35 *= 3
        p5 *= 5
    return best


def measures(br: Any, joint_names: tuple[str, ...], dt: float) -> dict[str, float]:
    """The measure columns of one :class:`~backhoe_dob.core.sim.simulator.BatchResult`."""
    lag = estimate_lag(br.series['tau_dis'], br.series['tau_dis_hat'], dt)
    tau = br.series['tau']
    rate = (np.sqrt(np.mean(np.square(np.diff(tau, axis=0) / dt), axis=0)) if len(tau) > 1
            else np.full(tau.shape[1], math.nan))
    per = {'pos_rms': br.position_rms_rad, 'pos_rms_true': br.position_rms_true_rad,
           'dis_rms': br.disturbance_rms_nm, 'dis_peak': br.peak_disturbance_nm,
           'tau_rms': br.torque_rms_nm, 'tau_peak': br.torque_peak_nm,
           'tau_rate_rms': rate, 'sat': br.saturated_fraction, 'lag': lag}
    row = {f'{m}_{j}': float(per[m][i]) for m in PER_JOINT for i, j in enumerate(joint_names)}
    peak = np.maximum(br.peak_disturbance_nm, 1e-12)
    with np.errstate(invalid='ignore'):
        row.update(pos_rms_max=float(np.max(br.position_rms_rad)),
                   pos_rms_mean=float(np.mean(br.position_rms_rad)),
                   pos_rms_true_max=float(np.max(br.position_rms_true_rad)),
                   dis_rms_max=float(np.max(br.disturbance_rms_nm)),
                   dis_rel_max=float(np.max(br.disturbance_rms_nm / peak)),
                   tau_rms_max=float(np.max(br.torque_rms_nm)),
                   tau_peak_max=float(np.max(br.torque_peak_nm)),
                   tau_rate_rms_max=float(np.max(rate)),
                   sat_max=float(np.max(br.saturated_fraction)),
                   lag_max=float(np.nanmax(lag)) if np.any(np.isfinite(lag)) else math.nan)
    return row


def _failed(joint_names: tuple[str, ...], message: str) -> dict[str, Any]:
    row: dict[str, Any] = {name: math.nan for name in metric_names(joint_names)}
    row['error'] = message
    return row


def warm(values: dict[str, Any] | None = None) -> int:
    """Make this worker ready: the simulator and the measures imported, and with ``values``
    (a run's flat parameters) the models and the reference table runs like it share built
    into the worker's cache, so its first chunk costs what the others do.  Returns the pid."""
    if values is not None:
        from ..core.config import SuiteConfig
        from ..core.sim.simulator import prepare
        try:
            prepare(SuiteConfig.from_values(values), _cache)
        except Exception:  # noqa: BLE001 - the run itself will report what is wrong
            pass
    return os.getpid()


def _simulate(cfgs: list) -> list:
    from ..core.sim.simulator import simulate_batch
    if len(_cache) > CACHE_ENTRIES:
        _cache.clear()
    return simulate_batch(cfgs, keep=KEEP, errors='keep', cache=_cache)


def run_chunk(chunk: list[tuple[int, dict[str, Any]]]) -> dict[str, Any]:
    """Run a chunk of a sweep in one :func:`simulate_batch` call.

    Returns ``{'rows': {index: measures}, 'cpu_s', 'wall_s', 'worker'}``; a run the loop
    refused, or whose configuration this worker cannot build, gets NaN measures and its
    message in ``error`` (the others are unaffected).
    """
    from ..core.config import SuiteConfig
    from ..core.errors import BackhoeError
    # this thread only: a Dask worker process also runs its event loop and profiler
    cpu0, wall0 = time.thread_time(), time.perf_counter()
    rows: dict[int, dict[str, Any]] = {}
    cfgs, idx = [], []
    for index, values in chunk:
        try:
            cfgs.append(SuiteConfig.from_values(values))
            idx.append(index)
        except BackhoeError as exc:
            rows[index] = _failed(tuple(values.get('joint_names') or ()), str(exc))
    try:
        results = list(zip(idx, cfgs, _simulate(cfgs)))
    except BackhoeError:
        # one configuration the batch cannot build (e.g. a model the kernels refuse):
        # run them one by one so only that one fails
        results = []
        for index, cfg in zip(idx, cfgs):
            try:
                results.append((index, cfg, _simulate([cfg])[0]))
            except BackhoeError as exc:
                rows[index] = _failed(cfg.joint_names, str(exc))
    for index, cfg, br in results:
        if br.error:
            rows[index] = _failed(cfg.joint_names, br.error)
            rows[index]['steps_done'] = br.steps_done
            continue
        row = measures(br, cfg.joint_names, cfg.dt)
        row.update(error='', steps_done=br.steps_done, sim_s=br.sim_seconds,
                   loop_s=br.wall_seconds)
        rows[index] = row
    return {'rows': rows, 'cpu_s': time.thread_time() - cpu0,
            'wall_s': time.perf_counter() - wall0,
            'worker': f'{socket.gethostname()}:{os.getpid()}'}
