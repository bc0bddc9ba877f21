"""Weighing on any motion over real Fast DDS: the four node processes in lockstep weigh one
tare and three loaded swings of different carry pose, swing angle and swing time, and
publish each bucket's weight on ``payload_weight`` exactly as ``simulate`` weighs it."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosproc import REPO_ROOT, allocate_domain_id, ros_env  # noqa: E402
from test.core.test_payload_motion import NOISELESS, VARIED  # noqa: E402
#: the compact cycle (the dig at twice its speed, 1 s swings): 12 s of sim time reach past
#: the first loaded swing after the transit, where the default timing needs 28
from test.nodes.test_cycle_lockstep import COMPACT  # noqa: E402

#: ~33 s of sim time through four processes: minutes on a loaded 2-core machine
pytestmark = [pytest.mark.ros, pytest.mark.timeout(1500)]

#: The 10 % light model without sensor noise: a noisy lockstep run is not bit for bit (every
#: keep-alive re-send draws new noise, docs/payload.md), a noiseless one is.
SETTINGS = {**VARIED, **NOISELESS}


def _end_of_third_swing(cfg) -> float:
    from backhoe_dob.core.build import make_cycle, make_nominal_model

    swings = [p for p in make_cycle(cfg, make_nominal_model(cfg)).phases
              if p.name == 'swing-out']
    return round(swings[2].end + 0.3, 3)


def test_lockstep_weighs_three_unlike_swings_as_simulate_does(tmp_path):
    from backhoe_dob.analysis import analyze_bag, payload_cycles
    from backhoe_dob.core.build import make_nominal_model
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.control.payload import weigh_run, weighing_table
    from backhoe_dob.core.sim.simulator import simulate

    cfg = load_config(preset='dig-swing-dump-mismatch', overrides=SETTINGS)
    duration = _end_of_third_swing(cfg)  # past the third loaded swing, not the whole run
    bag = tmp_path / 'bag'
    sets = [a for k, v in SETTINGS.items() for a in ('--set', f'{k}={json.dumps(v)}')]
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--preset',
                        'dig-swing-dump-mismatch', *sets,
                        '--set', 'check_velocity_limits=false',  # the tare swings fast
                        '--duration', str(duration),
                        '--bag', str(bag), '--json'],
                       env=ros_env(allocate_domain_id()), cwd=REPO_ROOT, capture_output=True,
                       text=True, timeout=1400)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    off = simulate(cfg.replace(duration=duration))
    est, _ = weigh_run(cfg, make_nominal_model(cfg), off.t, off.q, off.v, off.tau_dis_hat)
    want = weighing_table(est.weighings, lambda t: off.payload[int(round(t * 1e-6))],
                          est.tare_model)
    got = payload_cycles(analyze_bag(bag))
    assert [w['cycle'] for w in want] == [g['cycle'] for g in got] == [1, 2, 3]
    for g, w in zip(got, want):
        for key in ('estimated_kg', 'std_kg', 'tare_kg', 'tare_model', 'true_kg',
                    'error_pct', 'samples', 'end_s'):
            assert g[key] == w[key], (key, g, w)
        assert abs(g['error_pct']) <= 1e-3  # the goal is 3 %: the model is exact here
    assert [row['estimated_kg'] for row in summary['payload_cycles']] == \
        [w['estimated_kg'] for w in want]


def test_a_cycle_started_on_request_from_a_low_bucket_weighs_its_load(tmp_path):
    """Weighing started by the interface, on a robot with wall-clock stamps, from a bucket
    left low (2.1, 0.2) m: the transit lifts the tip on a straight line, so the tare swing
    is empty and the first bucket weighs as it does from the cycle's own start.  (With the
    old joint-space transit the teeth went 0.28 m through the soil on the way, the tare
    weighed 32.5 kg of it and the bucket came out 25 % light.)"""
    bag = tmp_path / 'bag'
    sets = [a for k, v in COMPACT.items() for a in ('--set', f'{k}={json.dumps(v)}')]
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--preset',
                        'dig-swing-dump', '--set', 'cycle_start=on_request',
                        '--set', 'initial_pose=[2.1, 0.2, -1.2]', '--set', 'stamp_clock=wall',
                        '--set', 'check_velocity_limits=false',  # the tare swings fast
                        *sets, '--duration', '12', '--bag', str(bag), '--json'],
                       env=ros_env(allocate_domain_id()), cwd=REPO_ROOT, capture_output=True,
                       text=True, timeout=1400)
    assert r.returncode == 0, r.stderr
    (first,) = json.loads(r.stdout)['payload_cycles']
    assert first['end_ns'] > 1_577_836_800 * 10 ** 9  # the robot's clock: wall time
    assert abs(first['tare_kg']) < 0.5, first
    assert abs(first['error_pct']) <= 1.0, first  # the goal (exact model); 7e-6 % measured
