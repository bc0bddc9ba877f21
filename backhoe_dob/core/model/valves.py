"""The proportional valve's flow law and the supply (see :mod:`.hydraulics`).

Effective opening ``x_e = sign(x_v) max(0, |x_v| - d) / (1 - d)`` (``d`` the deadband,
spool overlap), orifice flow ``Q = k x g(Δp)`` with ``k = C_d A_v √(2/ρ)`` (``A_v`` the
full opening) and ``g(Δp) = Δp / (Δp² + p_tr²)^(1/4)``: ``sign(Δp) √|Δp|`` above the
laminar transition ``p_tr``, linear through zero below it::

    x_e > 0:  Q_A = k x_e g(p_S - p_A),  Q_B = -k x_e g(p_B - p_T)
    x_e < 0:  Q_A = -k |x_e| g(p_A - p_T),  Q_B = k |x_e| g(p_S - p_B)

Supply: ``p_S`` constant (a pressure-compensated pump), or load sensing
``p_S = min(p_S,max, max_i p_load,i + Δp_LS)`` with ``p_load`` the pressure of the chamber
each open valve feeds (``Δp_LS`` alone when none is open).
"""
from __future__ import annotations

import math
from typing import Sequence


def orifice(dp: float, p_lam2: float) -> float:
    """``g(Δp) = Δp / (Δp² + p_tr²)^(1/4)`` [Pa^½]: turbulent above ``p_tr``, laminar
    (linear) through zero."""
    return dp / math.sqrt(math.sqrt(dp * dp + p_lam2))


def deadband(x: float, d: float) -> float:
    """Effective opening of a spool at ``x`` with overlap ``d`` (clipped to [-1, 1])."""
    if x > d:
        return min(1.0, (x - d) / (1.0 - d))
    if x < -d:
        return max(-1.0, (x + d) / (1.0 - d))
    return 0.0


def load_sensing_supply(p_max: float, p_tank: float, margin: float, p_a: Sequence[float],
                        p_b: Sequence[float], x_e: Sequence[float]) -> float:
    """Load-sensing ``p_S``: the highest chamber an open valve feeds (``x_e > 0`` feeds A,
    ``x_e < 0`` feeds B), at least tank, plus the margin, capped at ``p_max``."""
    load = p_tank
    for pa, pb, x in zip(p_a, p_b, x_e):
        if x > 0.0 and pa > load:
            load = pa
        elif x < 0.0 and pb > load:
            load = pb
    return min(p_max, load + margin)
