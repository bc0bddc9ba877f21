"""The dig-swing-dump cycle over real Fast DDS: lockstep equals offline, payload included."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosproc import REPO_ROOT, allocate_domain_id, ros_env  # noqa: E402

pytestmark = pytest.mark.ros

#: A compact cycle (about 10 s of sim time instead of 53): tare swing out and back, transit,
#: the dig at twice the speed, the loaded swing (7 to 8 s, weighed) and the dump until the
#: soil is out.
COMPACT = {'cycle_times': [0.0, 0.75, 1.15, 1.65, 2.5, 3.25, 4.0],
           'swing_dump.swing_time': 1.0, 'swing_dump.dump_time': 1.6,
           'swing_dump.dump_hold': 0.1, 'swing_dump.transit_time': 1.0,
           'swing_dump.cycles': 1}
DURATION = 9.3  # s: past the loaded swing and the soil's fall (9.0 to 9.2 s)


@pytest.fixture(scope='module', params=['compiled', 'pinocchio'])
def cycle_bag(request, tmp_path_factory):
    """One lockstep run of the four node processes on the compact cycle, recorded."""
    bag = tmp_path_factory.mktemp('cycle') / 'bag'
    sets = [a for k, v in COMPACT.items() for a in ('--set', f'{k}={json.dumps(v)}')]
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--preset',
                        'dig-swing-dump', *sets, '--set', f'kernels={request.param}',
                        '--set', 'check_velocity_limits=false',  # COMPACT swings fast
                        '--duration', str(DURATION), '--bag', str(bag), '--json'],
                       env=ros_env(allocate_domain_id()), cwd=REPO_ROOT, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return bag, json.loads(r.stdout), request.param


def test_lockstep_whole_cycle_equals_the_offline_simulation(cycle_bag):
    """Bit for bit: the 4-DOF states, the true disturbance with the payload's torque, the
    estimate, every payload reading and true payload the nodes published, and the bucket's
    weight (payload_weight)."""
    from backhoe_dob.analysis import load_run
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.control.payload import weigh_run
    from backhoe_dob.core.sim.simulator import simulate
    from backhoe_dob.core.build import make_nominal_model

    bag, summary, kernels = cycle_bag
    cfg = load_config(preset='dig-swing-dump',
                      overrides={**COMPACT, 'duration': DURATION, 'kernels': kernels})
    ros, off = load_run(bag), simulate(cfg)
    assert off.meta['kernels'] == kernels
    assert summary['joints'] == ['swing', 'boom', 'stick', 'bucket']
    assert len(ros.t) == len(off.t) == int(round(DURATION / cfg.dt))
    for name in ('t', 'q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)
    est, readings = weigh_run(cfg, make_nominal_model(cfg), off.t, off.q, off.v,
                              off.tau_dis_hat)
    t, mass = ros.payload['payload_estimate']
    ts, std = ros.payload['payload_estimate_std']
    assert len(readings) > 50
    np.testing.assert_array_equal(t, [x.t_ns for x in readings])
    np.testing.assert_array_equal(ts, t)
    np.testing.assert_array_equal(mass, [x.mass for x in readings])
    np.testing.assert_array_equal(std, [x.std for x in readings])
    tt, true = ros.payload['payload_true']
    assert len(tt) == int(DURATION / cfg.payload.publish_period)
    np.testing.assert_array_equal(true, off.payload[tt // 1_000_000])
    # the bucket's weight on payload_weight: simulate's weighing, tare included
    from backhoe_dob.core.control.payload import weighing_table
    (want,) = weighing_table(est.weighings, lambda t_ns: off.payload[t_ns // 1_000_000],
                             est.tare_model)
    (got,) = ros.payload['payload_weight']
    for key in ('cycle', 'end_s', 'estimated_kg', 'std_kg', 'tare_kg', 'tare_model',
                'samples'):
        assert got[key] == want[key], key


def test_the_nodes_weigh_the_bucket_and_dump_it(cycle_bag):
    bag, summary, _ = cycle_bag
    (row,) = summary['payload_cycles']
    assert row['true_kg'] == pytest.approx(130.0, rel=1e-3)
    assert abs(row['error_pct']) <= 1.0
    assert 7.5 < row["end_s"] < 8.0  # the loaded swing runs from 7 to 8 s
    from backhoe_dob.analysis import load_run
    tt, true = load_run(bag).payload['payload_true']
    assert true[0] == 0.0 and true.max() == pytest.approx(130.0, rel=1e-3)
    assert true[-1] == 0.0  # released during the dump
    peaks = np.array(summary['peak_disturbance_nm'])
    assert np.all(np.array(summary['disturbance_rms_nm']) < 0.02 * peaks)
