"""Geometry of the planned dig cycle: the deepest point of the bucket tip and the angle at
which the tip enters the ground (docs/method.md "Chosen parameters").

    .venv/bin/python bench/dig_cycle.py

Reads the package's parameter file; not timed (``make bench`` runs ``bench_*.py`` only).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backhoe_dob.core.config import load_config  # noqa: E402
from backhoe_dob.core.build import make_nominal_model  # noqa: E402
from backhoe_dob.core.control.trajectory import DigCycle  # noqa: E402


def main() -> None:
    cfg = load_config()
    cycle = DigCycle(make_nominal_model(cfg), cfg.cycle_times, cfg.cycle_waypoints)
    t = np.linspace(0.0, cycle.duration, 80001)
    p, v, _ = cycle.task.evaluate_many(t)
    ground = np.interp(p[:, 0], cfg.soil.ground_x, cfg.soil.ground_z)
    depth = ground - p[:, 1]
    i = int(np.argmax(depth))
    print(f'deepest point: {depth[i] * 100:.1f} cm below the ground at x = {p[i, 0]:.2f} m, '
          f't = {t[i]:.2f} s')
    k = int(np.argmax(depth > 0))  # first sample below the ground
    angle = math.degrees(math.atan2(-v[k, 1], abs(v[k, 0])))
    print(f'the tip enters the ground at t = {t[k]:.3f} s, {angle:.1f} deg below the horizontal')


if __name__ == '__main__':
    main()
