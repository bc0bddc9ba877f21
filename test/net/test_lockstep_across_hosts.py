"""Lockstep across hosts equals the offline simulation, bit for bit.

The plant runs on ``machine`` (192.0.2.1), trajectory, controller and observer on
``station`` (.2), a recorder on ``logger`` (.3): three network namespaces on one switch,
discovering each other over the veth links, either by multicast (``SUBNET``) or by unicast
to listed peers (``LOCALHOST`` + ``ROS_STATIC_PEERS``), the two settings of
``docs/deployment.md``.  Every state goes out over the machine's link and every command
comes back over it (the kernel's packet counters say so), and the recorded run is compared
sample by sample with ``simulate`` of the same configuration.
"""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from . import NetGraph

pytestmark = pytest.mark.ros

DURATION = 2.5  # s of sim time: approach and the first second in the soil
DT = 0.001
STEPS = int(DURATION / DT)
STATION = ('trajectory_node', 'controller_node', 'observer_node')
RECORDED = ('joint_states', 'effort_command', 'reference_trajectory', 'disturbance_estimate',
            'disturbance_true', 'bucket_wrench_estimate', 'bucket_wrench_true', 'clock',
            'diagnostics')
NEEDED = ('joint_states', 'effort_command', 'reference_trajectory', 'disturbance_estimate',
          'disturbance_true', 'bucket_wrench_true')


def params_file(tmp_path, **overrides):
    """One parameter file for every node, as ``backhoe-dob run`` writes it, with the plant
    held at t = 0 until the recorder opens its start gate.  The plant stays up after its
    last step (the test ends it once the recorder has everything): a process that exits
    takes its writers' unacknowledged messages with it."""
    from backhoe_dob.commands.run import params_yaml
    from backhoe_dob.core.config import load_config

    cfg = load_config(overrides={'duration': DURATION, **overrides}).replace(
        exit_when_done=False, start_gate=True)
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(params_yaml(cfg), sort_keys=False))
    return path


def run_split(net: NetGraph, tmp_path, station_prefix=(), **overrides):
    """Run the split graph once; (bag, packet counters of each host before and after)."""
    lab = net.lab
    params = params_file(tmp_path, **overrides)
    before = {h: lab[h].counters() for h in lab.hosts}
    for node in STATION:
        net.start_node('station', node, params_file=params, prefix=station_prefix)
    plant = net.start_node('machine', 'plant_node', params_file=params)
    bag = tmp_path / 'bag'
    rec = net.start_recorder('logger', bag, RECORDED, need=NEEDED, gate=True)
    last = (STEPS - 1) * int(DT * 1e9)
    rec.wait_stamps(('joint_states', 'effort_command', 'disturbance_estimate',
                     'disturbance_true'), last, timeout=60 + 20 * DURATION)
    assert plant.returncode is None, net.procs.output()
    rec.close()
    after = {h: lab[h].counters() for h in lab.hosts}
    return bag, before, after


@pytest.mark.parametrize('discovery', ['subnet', 'static'])
def test_lockstep_across_three_hosts_equals_the_offline_simulation(lab, ros_procs, tmp_path,
                                                                    discovery):
    from backhoe_dob.analysis import load_run
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.simulator import simulate

    net = NetGraph(lab, ros_procs, discovery)
    bag, before, after = run_split(net, tmp_path)
    ros = load_run(bag)
    off = simulate(load_config(overrides={'duration': DURATION}))
    assert len(ros.t) == len(off.t) == STEPS
    np.testing.assert_array_equal(ros.t, off.t)
    for name in ('q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)
    np.testing.assert_allclose(ros.q_d, off.q_d, rtol=1e-14, atol=1e-15)
    assert np.max(np.abs(off.tau_dis)) > 10.0  # the comparison covers the loaded part
    # every state left the machine over its link (to the station's two readers and the
    # logger: one datagram each) and every command came back over it
    sent = after['machine']['tx_packets'] - before['machine']['tx_packets']
    got = after['machine']['rx_packets'] - before['machine']['rx_packets']
    assert sent >= 3 * STEPS and got >= STEPS, (sent, got)
    print(f'{discovery}: machine link {sent} packets out, {got} in for {STEPS} steps')
