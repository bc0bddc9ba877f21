"""Sampled designs: random, Latin hypercube, Sobol' (scrambled), Saltelli and Morris.

Every method draws points in the unit cube (or, for the two sensitivity designs, in the
space SALib analyzes) from its seed alone, so the same spec gives the same design on any
machine, and the report can rebuild the design matrix for the analysis without storing it.
Libraries do the drawing: ``scipy.stats.qmc`` for Latin hypercube and Sobol',
``SALib.sample`` for Saltelli's and Morris's designs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

METHODS = ('random', 'lhs', 'sobol', 'saltelli', 'morris')
#: designs a sensitivity analysis needs exactly (SALib analyzes the design matrix itself)
SA_DESIGNS = {'saltelli': 'sobol', 'morris': 'morris'}


@dataclass(frozen=True)
class Dimension:
    """One sampled input: a numeric range (linear or logarithmic) or a list of choices."""

    name: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Any, ...] | None = None

    @property
    def bounds(self) -> tuple[float, float]:
        """Bounds in the space the design is drawn in (log10 for a log range)."""
        if self.choices is not None:
            return 0.0, float(len(self.choices))
        if self.log:
            return math.log10(self.low), math.log10(self.high)
        return float(self.low), float(self.high)

    def value(self, x: float) -> Any:
        """The input value at design coordinate ``x`` (within :attr:`bounds`)."""
        if self.choices is not None:
            return self.choices[min(len(self.choices) - 1, max(0, int(math.floor(x))))]
        if self.log:
            return float(10.0 ** x)
        return float(x)


def _unit(method: str, n: int, d: int, seed: int) -> np.ndarray:
    if method == 'random':
        return np.random.default_rng(seed).random((n, d))
    from scipy.stats import qmc
    if method == 'lhs':
        return qmc.LatinHypercube(d=d, rng=seed).random(n)
    return qmc.Sobol(d=d, scramble=True, rng=seed).random_base2(int(round(math.log2(n))))


def problem(dims: tuple[Dimension, ...]) -> dict[str, Any]:
    """SALib's problem description of the dimensions (bounds in design space)."""
    return {'num_vars': len(dims), 'names': [d.name for d in dims],
            'bounds': [list(d.bounds) for d in dims]}


def design(method: str, n: int, seed: int, dims: tuple[Dimension, ...], *,
           levels: int = 4) -> np.ndarray:
    """The design matrix, one row per point, in design space (see :attr:`Dimension.bounds`).

    ``n`` is the number of points for random, lhs and sobol (a power of two for sobol),
    the base sample size for saltelli (``n (d + 2)`` points, first-order and total
    indices) and the number of trajectories for morris (``n (d + 1)`` points).
    """
    d = len(dims)
    if method == 'saltelli':
        from SALib.sample import sobol as saltelli
        return saltelli.sample(problem(dims), n, calc_second_order=False, seed=seed)
    if method == 'morris':
        from SALib.sample import morris
        return morris.sample(problem(dims), n, num_levels=levels, seed=seed)
    u = _unit(method, n, d, seed)
    lo = np.array([dim.bounds[0] for dim in dims])
    hi = np.array([dim.bounds[1] for dim in dims])
    return lo + u * (hi - lo)


def points(method: str, n: int, seed: int, dims: tuple[Dimension, ...], *,
           levels: int = 4) -> list[tuple[Any, ...]]:
    """The design's input values, one tuple (in the order of ``dims``) per point."""
    X = design(method, n, seed, dims, levels=levels)
    return [tuple(dim.value(x) for dim, x in zip(dims, row)) for row in X]


def size(method: str, n: int, d: int) -> int:
    """Number of points of a design (without drawing it)."""
    if method == 'saltelli':
        return n * (d + 2)
    if method == 'morris':
        return n * (d + 1)
    return n
