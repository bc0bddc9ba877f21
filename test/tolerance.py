"""How two computations of the same quantity are compared: on the quantity's own scale.

Two paths that compute the same thing with different code (the compiled kernels and
Pinocchio, MuJoCo and Pinocchio, numpy's vectorized sampling and a scalar evaluation, a
hand derivation and the library) agree to rounding, and rounding is relative to the size of
the quantity, not to each entry: an entry that is zero up to rounding (a torque crossing
zero, the first gram of soil in the bucket, an off-diagonal of M) carries the rounding of
the terms it was summed from.  A relative tolerance on such an entry, or an absolute one a
few ulps of the quantity's scale wide, holds on one CPU (or BLAS path, FMA or not) and fails
on the next.  So the rule, written once:

    |actual − desired| ≤ rel × scale  for every entry,  scale = max |desired|

(``floor`` bounds the scale from below, in the quantity's units, for quantities that may be
near zero as a whole; ``scale`` gives it outright).  Comparisons where the *same* code runs
on both sides (the fused loop against the objects it chains, a lockstep ROS run against the
offline run on the same kernels, a run against its repeat) stay bit-for-bit with
``np.testing.assert_array_equal``: there any difference is a defect.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ['assert_close_on_scale', 'error_on_scale']


def _scale(desired: np.ndarray, floor: float, scale: float | None) -> float:
    if scale is not None:
        return float(scale)
    finite = desired[np.isfinite(desired)]
    return max(float(floor), float(np.max(np.abs(finite))) if finite.size else 0.0)


def error_on_scale(actual, desired, *, floor: float = 0.0,
                   scale: float | None = None) -> float:
    """max |actual − desired| / scale (scale as in :func:`assert_close_on_scale`): the
    number to hold to ``rel``, for the worst case over many samples.  0 where both are
    exactly equal (a zero scale included), inf where they differ on a zero scale."""
    a = np.asarray(actual, dtype=float)
    d = np.asarray(desired, dtype=float)
    if a.shape != d.shape:
        raise AssertionError(f'shapes differ: {a.shape} vs {d.shape}')
    diff = float(np.max(np.abs(a - d))) if a.size else 0.0
    if diff == 0.0:
        return 0.0
    s = _scale(d, floor, scale)
    return diff / s if s > 0.0 else float('inf')


def assert_close_on_scale(actual, desired, rel: float = 1e-12, *, floor: float = 0.0,
                          scale: float | None = None, err_msg: str = '',
                          names: Sequence[str] | None = None) -> None:
    """Every entry of ``actual`` within ``rel × scale`` of ``desired``.

    ``scale`` is max |desired| (at least ``floor``) unless given.  NaN must meet NaN.  The
    failure names the worst entry (by ``names`` of the last axis where given), both values,
    the difference and the tolerance.
    """
    a = np.asarray(actual, dtype=float)
    d = np.asarray(desired, dtype=float)
    if a.shape != d.shape:
        raise AssertionError(f'{err_msg}: shapes differ: {a.shape} vs {d.shape}'.lstrip(': '))
    s = _scale(d, floor, scale)
    tol = rel * s
    same_nan = np.isnan(a) & np.isnan(d)
    err = np.where(same_nan, 0.0, np.abs(a - d))
    bad = ~(err <= tol)  # NaN against a number is bad
    if not bad.any():
        return
    worst = np.where(bad, np.where(np.isnan(err), np.inf, err), -1.0)
    idx = np.unravel_index(int(np.argmax(worst)), a.shape) if a.ndim else ()
    at = ''
    if idx:
        at = '[' + ', '.join(str(i) for i in idx[:-1]) + (', ' if len(idx) > 1 else '') + (
            names[idx[-1]] if names is not None else str(idx[-1])) + ']'
    raise AssertionError(
        (f'{err_msg}: ' if err_msg else '')
        + f'{int(bad.sum())} of {a.size} entries differ by more than {rel:g} x scale '
        f'{s:.6g} = {tol:.3g}; worst{at}: {a[idx]!r} vs {d[idx]!r} (|diff| {err[idx]:.3g})')
