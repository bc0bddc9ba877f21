"""Lockstep across hosts equals the offline simulation, bit for bit, on a clean link and
through link faults.

The plant runs on ``machine`` (192.0.2.1), trajectory, controller and observer on
``station`` (.2), a recorder on ``logger`` (.3): three network namespaces on one switch,
discovering each other over the veth links, either by multicast (``SUBNET``) or by unicast
to listed peers (``LOCALHOST`` + ``ROS_STATIC_PEERS``), the two settings of
``docs/deployment.md``.  Every state goes out over the machine's link and every command
comes back over it (the kernel's packet counters say so), and the recorded run is compared
sample by sample with ``simulate`` of the same configuration.

Faults: the machine's link runs through ``wire.py`` (the kernel has no netem) with delay,
jitter, loss and reordering, and is cut for 0.5 s in the middle of the run.  Lockstep has
nothing to lose: every topic in the loop is reliable, so the run only takes longer, and must
still equal offline to the last bit, with nobody restarted.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from . import DT, NetGraph, assert_equals_offline, netlab, run_lockstep

pytestmark = pytest.mark.ros

DURATION = 2.5  # s of sim time: approach and the first second in the soil
STEPS = round(DURATION / DT)


@pytest.mark.parametrize('discovery', ['subnet', 'static'])
def test_lockstep_across_three_hosts_equals_the_offline_simulation(lab, ros_procs, tmp_path,
                                                                    discovery):
    net = NetGraph(lab, ros_procs, discovery)
    bag, before, after = run_lockstep(net, tmp_path, DURATION)
    assert_equals_offline(bag, DURATION)
    # every state left the machine over its link (to the station's two readers and the
    # logger: one datagram each) and every command came back over it
    sent = after['machine']['tx_packets'] - before['machine']['tx_packets']
    got = after['machine']['rx_packets'] - before['machine']['rx_packets']
    assert sent >= 3 * STEPS and got >= STEPS, (sent, got)
    print(f'{discovery}: machine link {sent} packets out, {got} in for {STEPS} steps')


FAULT_DURATION = 1.0
FAULTS = {'delay_ms': 1.0, 'jitter_ms': 0.5, 'loss': 0.03, 'reorder': 0.05, 'reorder_ms': 2.0}
CUT_S = 0.5


def test_lockstep_through_delay_loss_reordering_and_a_cut_still_equals_offline(
        netns_allowed, ros_procs, tmp_path):
    with netlab.Lab(['machine', 'station', 'logger'], wired=['machine']) as lab:
        wire = lab.wires['machine']
        net = NetGraph(lab, ros_procs)
        times = {}

        def faults(rec):
            wire.set(**FAULTS)
            end = time.monotonic() + 120
            while rec.stamps().get('joint_states', 0) < 0.5 * FAULT_DURATION * 1e9:
                assert time.monotonic() < end, rec.stamps()
                time.sleep(0.01)
            wire.cut()
            time.sleep(0.3)  # the recorder prints every 0.2 s; nothing moves meanwhile
            cut_stamp = rec.stamps()['joint_states']
            time.sleep(CUT_S - 0.3)
            wire.restore()
            restored = time.monotonic()
            while rec.stamps().get('joint_states', 0) <= cut_stamp:
                assert time.monotonic() < end, rec.stamps()
                time.sleep(0.002)
            times['resumed_after_s'] = time.monotonic() - restored
            times['counts'] = wire.counts()

        started = time.monotonic()
        bag, _, _ = run_lockstep(net, tmp_path, FAULT_DURATION, during=faults)
        wall = time.monotonic() - started
        counts = wire.counts()
        ros_procs.close()
    assert_equals_offline(bag, FAULT_DURATION)
    # the wire did what it was asked: frames lost, reordered and cut (not ARP: never)
    assert counts['lost'] > 0 and counts['reordered'] > 0, counts
    assert counts['cut'] > 0 and times['counts']['cut'] > 0, counts
    lost = counts['lost'] / max(1, counts['frames'])
    assert abs(lost - FAULTS['loss']) < 0.02, counts
    assert np.isfinite(times['resumed_after_s'])
    print(f'lockstep through faults {FAULTS} and a {CUT_S} s cut: '
          f'{round(FAULT_DURATION / DT)} steps in {wall:.1f} s wall, new states '
          f'{times["resumed_after_s"]:.3f} s after the link came back; wire {counts}')
