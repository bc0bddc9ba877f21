"""Position RMS against the true joint angles, not the measured ones.

With encoder noise (preset ``tuned-mismatch``: 1e-4 rad) the table's position RMS compares
the reference with the *measured* q, so it cannot fall below the noise level. This runs the
offline simulation and also keeps the plant's true q at every sample (the state the
measurement was taken of), with and without the observer.

    .venv/bin/python bench/true_tracking.py [--preset tuned-mismatch]

Not timed (``make bench`` runs ``bench_*.py`` only); docs/results.md quotes it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backhoe_dob.core.sim import simulator  # noqa: E402
from backhoe_dob.core.config import load_config  # noqa: E402


def run(preset: str, use_dob: bool) -> tuple[np.ndarray, np.ndarray]:
    """(RMS against the true q, RMS against the measured q) per joint [rad]."""
    cfg = load_config(preset=preset, overrides={'use_dob': use_dob})
    true_q: list[np.ndarray] = []
    make_plant = simulator.make_plant

    def keeping_true_state(*args, **kwargs):
        plant = make_plant(*args, **kwargs)
        measure = plant.measure

        def measure_and_keep():
            true_q.append(plant.q.copy())
            return measure()
        plant.measure = measure_and_keep
        return plant

    with mock.patch.object(simulator, 'make_plant', keeping_true_state):
        res = simulator.simulate(cfg)
    rms = lambda err: np.sqrt(np.mean(err ** 2, axis=0))  # noqa: E731
    return rms(res.q_d - np.array(true_q)), rms(res.q_d - res.q)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--preset', default='tuned-mismatch')
    args = p.parse_args()
    dob_true, dob_meas = run(args.preset, True)
    ctc_true, ctc_meas = run(args.preset, False)
    fmt = lambda a: ' / '.join(f'{x:.2g}' for x in a)  # noqa: E731
    print(f'preset {args.preset}, position RMS [rad] boom / stick / bucket')
    print(f'CTC + DOB  against true q: {fmt(dob_true)}   against measured q: {fmt(dob_meas)}')
    print(f'CTC alone  against true q: {fmt(ctc_true)}   against measured q: {fmt(ctc_meas)}')
    print(f'CTC alone / CTC + DOB  true: {fmt(ctc_true / dob_true)}   measured: '
          f'{fmt(ctc_meas / dob_meas)}')


if __name__ == '__main__':
    main()
