"""Realtime across hosts: a 0.5 s link cut holds the plant, and the loop comes back by itself.

The plant (and a recorder, so log times are the plant's receive times) on ``machine``,
trajectory, controller and observer on ``station``; the realtime loop closes over the veth
link.  In the soil, the machine's link is cut for 0.5 s, in the two ways `netlab.Lab.cut`
offers: a blackout (every frame dropped, the link stays up) and a carrier loss (its switch
port down, as if the cable were pulled; this kernel then takes another ~0.5 s after the port
is back before it passes a frame).  What must hold:

- the plant goes into hydraulic hold (no command for ``command_timeout``) and stays there
  while the link is down: every state then is a held one;
- no command is ever non-finite, and none exceeds the actuator limits;
- the loop comes back without anyone restarted: commands reach the plant again, and once
  the arm has caught up with the reference that moved on while it was locked (2.5 s of
  sim time after the loop is back, generous: a carrier cut locks it for ~1 s, and the
  catch-up runs into the torque limits), it tracks and estimates as well as before.

How fast it comes back is measured (printed here, the goal "within 1 s" is a benchmark row
of ``bench/bench_net.py``), not asserted: timing goals are not test assertions.  The run is
at 250 Hz, as the fault suite's realtime tests, so the shared machine's load disturbs it
less; the benchmark runs 500 Hz and 1 kHz.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from . import NetGraph, STATION, params_file
from .measure import fault_metrics

pytestmark = pytest.mark.ros

DT = 0.004
CUT_AT = 1.6   # s of sim time: in the soil
CUT_S = 0.5
AFTER_S = 4.0  # s of sim time recorded after the link is back
CAUGHT_UP_S = 2.5  # s of sim time after the loop is back: errors compared from here
TOPICS = ('joint_states', 'effort_command', 'disturbance_estimate', 'disturbance_true',
          'reference_trajectory', 'diagnostics')
ERR_P99_MRAD = 3.0  # tracking error p99 once caught up (the undisturbed loop: ~0.1-1)
LIMITS = np.array([3000.0, 1500.0, 800.0])  # N m, the URDF effort limits


def run_cut(net: NetGraph, tmp_path, dt: float = DT, cut_s: float = CUT_S,
            kind: str = 'blackout') -> dict:
    """One realtime run with one cut of the machine's link; the fault metrics of its bag."""
    lab = net.lab
    params = params_file(tmp_path, 60.0, mode='realtime', dt=dt)
    for node in STATION:
        net.start_node('station', node, params_file=params)
    net.start_node('machine', 'plant_node', params_file=params)
    rec = net.start_recorder('machine', tmp_path / 'bag', TOPICS,
                             need=[t for t in TOPICS if t != 'diagnostics'], gate=True)
    rec.wait_stamps(['joint_states', 'effort_command'], int(CUT_AT * 1e9), timeout=120)
    lab.cut('machine', kind)
    cut_ns = time.time_ns()
    time.sleep(cut_s)
    restore_ns = time.time_ns()
    lab.restore('machine')
    restored_ns = time.time_ns()
    stamp = rec.stamps()['joint_states']
    rec.wait_stamps(['joint_states', 'effort_command', 'disturbance_estimate'],
                    stamp + int(AFTER_S * 1e9), timeout=120)
    rec.close()
    return fault_metrics(tmp_path / 'bag', cut_ns, restore_ns, restored_ns,
                         after_s=CAUGHT_UP_S)


@pytest.mark.parametrize('kind', ['blackout', 'carrier'])
def test_a_half_second_link_cut_holds_the_plant_and_the_loop_comes_back(net, tmp_path, kind):
    m = run_cut(net, tmp_path, kind=kind)
    print(f'realtime {1 / DT:.0f} Hz across hosts, {CUT_S} s {kind} cut: {m}')
    # held while the link was down
    assert m['held_during_cut'] == 1.0, m
    assert m['hold_after_cut_s'] < CUT_S, m
    # never a non-finite or out-of-limit command
    assert m['nonfinite_commands'] == 0, m
    assert np.all(np.array(m['max_abs_command']) <= LIMITS), m
    # back by itself: commands reach the plant again, and once settled it tracks and
    # estimates as well as before the cut
    assert np.isfinite(m['loop_back_s']) and m['sim_after_back_s'] > CAUGHT_UP_S + 0.5, m
    assert m['quiet_after_s'] > 0.25, m  # sim time, not a count of states
    # (absolute bounds: before the cut the bucket is barely in the soil, and a loaded
    # machine's CPU-stall holds make that window a poor baseline; a loop that had not
    # recovered would be off by hundreds of mrad and tens of N m)
    assert np.all(np.array(m['err_p99_after_mrad']) <= ERR_P99_MRAD), m
    assert np.all(np.array(m['est_err_p99_after_nm'])
                  <= 0.1 * np.maximum(m['tau_dis_peak_after_nm'], 1.0)), m
    # the link carried nothing meanwhile: the longest silence is the cut
    assert m['command_gap_s'] >= 0.9 * CUT_S, m
