"""Checks of single parameter values, shared by the configuration and its users.

:mod:`backhoe_dob.core.config` validates the suite's values with these, and so do the
settings of the frontends (:mod:`backhoe_dob.core.operator.haptic`,
:mod:`backhoe_dob.core.operator.teleop`),
which ``config`` in turn calls: keeping the checks here lets both sides import them without
importing each other.  Every check raises one :class:`ConfigError` naming the parameter.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import ConfigError

__all__ = ['boolean', 'choice', 'count', 'fixed_vector', 'is_numeric', 'joint_vector',
           'number']


def is_numeric(value: Any) -> bool:
    """A number or a sequence of numbers (booleans are not numbers here)."""
    vals = value if isinstance(value, (list, tuple, np.ndarray)) else [value]
    return all(isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool)
               for x in vals)


def joint_vector(name: str, value: Any, n: int, *, positive: bool = False,
                 nonneg: bool = True) -> np.ndarray:
    """A per-joint vector from one value or `n` values, checked."""
    arr = np.atleast_1d(np.asarray(value, dtype=float)) if is_numeric(value) else None
    if arr is None or arr.ndim != 1:
        raise ConfigError(f'{name} must be a number or a list of {n} numbers, got {value!r}')
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.size != n:
        raise ConfigError(f'{name} needs 1 or {n} values (one per joint), got {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f'{name} must be finite, got {value!r}')
    if positive and np.any(arr <= 0):
        raise ConfigError(f'{name} must be > 0, got {arr.tolist()}')
    if nonneg and np.any(arr < 0):
        raise ConfigError(f'{name} must be >= 0, got {arr.tolist()}')
    return arr


def fixed_vector(name: str, value: Any, n: int) -> np.ndarray:
    """Exactly ``n`` finite numbers (booleans refused) as an array, or a ConfigError."""
    vals = value if isinstance(value, (list, tuple, np.ndarray)) else [value]
    if len(vals) != n or not all(isinstance(x, (int, float, np.floating, np.integer))
                                 and not isinstance(x, bool) for x in vals):
        raise ConfigError(f'{name} needs {n} numbers, got {value!r}')
    arr = np.asarray(vals, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f'{name} must be finite, got {value!r}')
    return arr


def number(name: str, value: Any, *, lo: float | None = None, hi: float | None = None,
           strict_lo: bool = False) -> float:
    """One finite number within [lo, hi] (or (lo, hi] with `strict_lo`)."""
    if not is_numeric(value) or isinstance(value, (list, tuple)):
        raise ConfigError(f'{name} must be a number, got {value!r}')
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f'{name} must be finite, got {value!r}')
    if lo is not None and (x <= lo if strict_lo else x < lo):
        raise ConfigError(f'{name} must be {">" if strict_lo else ">="} {lo}, got {x}')
    if hi is not None and x > hi:
        raise ConfigError(f'{name} must be <= {hi}, got {x}')
    return x


def count(name: str, value: Any) -> int:
    """A non-negative integer."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ConfigError(f'{name} must be a non-negative integer, got {value!r}')
    return value


def choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """One of `choices`."""
    if value not in choices:
        raise ConfigError(f'{name} must be one of {", ".join(choices)}; got {value!r}')
    return value


def boolean(name: str, value: Any) -> bool:
    """``True`` or ``False`` (not 0/1, not a string)."""
    if not isinstance(value, bool):
        raise ConfigError(f'{name} must be true or false, got {value!r}')
    return value
