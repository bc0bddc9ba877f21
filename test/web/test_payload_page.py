"""The live page shows the weighed payload on the dig-swing-dump cycle (real Chromium)."""
from __future__ import annotations

import time

import pytest
from geometry_msgs.msg import InertiaStamped
from sensor_msgs.msg import JointState

from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.payload import payload_frame, weigh_run
from backhoe_dob.core.sim.simulator import simulate
from backhoe_dob.core.build import make_nominal_model
from backhoe_dob.nodes.conversions import fill_payload
from backhoe_dob.nodes.ros_util import STATE_QOS, arrays_to_joint_state

from webutil import start_gateway

pytestmark = pytest.mark.ros

#: The compact cycle of test/nodes/test_cycle_lockstep.py, on the mismatched model (so the
#: estimate and the truth differ visibly).
COMPACT = {'cycle_times': [0.0, 0.75, 1.15, 1.65, 2.5, 3.25, 4.0],
           'swing_dump.swing_time': 1.0, 'swing_dump.dump_time': 1.6,
           'swing_dump.dump_hold': 0.1, 'swing_dump.transit_time': 1.0,
           'swing_dump.cycles': 1, 'duration': 8.0}


@pytest.fixture(scope='module')
def weighed():
    cfg = load_config(preset='dig-swing-dump-mismatch', overrides=COMPACT)
    r = simulate(cfg)
    model = make_nominal_model(cfg)
    _, readings = weigh_run(cfg, model, r.t, r.q, r.v, r.tau_dis_hat)
    return cfg, model, r, readings[-1]  # the final weighing of the loaded swing


def test_page_shows_the_payload_estimate_its_uncertainty_and_the_truth(
        ros_procs, ros_client, browser_page, weighed):
    cfg, model, r, final = weighed
    _, _, http_port = start_gateway(ros_procs, '-p', 'preset:=dig-swing-dump')
    page = browser_page
    page.goto(f'http://127.0.0.1:{http_port}/', wait_until='load')
    page.wait_for_function('window.backhoe && window.backhoe.connected', timeout=15000)
    assert page.is_visible('#payload-box')
    node = ros_client.node
    pubs = {t: node.create_publisher(JointState, t, STATE_QOS)
            for t in ('joint_states', 'disturbance_estimate', 'disturbance_true')}
    pubs.update({t: node.create_publisher(InertiaStamped, t, STATE_QOS)
                 for t in ('payload_estimate', 'payload_estimate_std', 'payload_true')})
    assert ros_client.spin_until(lambda: all(p.get_subscription_count() > 0
                                             for p in pubs.values()), timeout=15)
    names = list(cfg.joint_names)
    k = int(round(final.t_ns * 1e-6))
    args = (payload_frame(model), cfg.payload.com, cfg.payload.unit_inertia().tolist())
    end = time.monotonic() + 0.8
    while time.monotonic() < end:
        t = final.t_ns
        pubs['joint_states'].publish(arrays_to_joint_state(names, t, position=r.q[k],
                                                           velocity=r.v[k], effort=r.tau[k]))
        pubs['disturbance_true'].publish(arrays_to_joint_state(names, t, effort=r.tau_dis[k]))
        pubs['payload_estimate'].publish(fill_payload(InertiaStamped(), t, final.mass, *args))
        pubs['payload_estimate_std'].publish(fill_payload(InertiaStamped(), t, final.std,
                                                          *args))
        pubs['payload_true'].publish(fill_payload(InertiaStamped(), t, r.payload[k], *args))
        pubs['disturbance_estimate'].publish(arrays_to_joint_state(names, t,
                                                                   effort=r.tau_dis_hat[k]))
        ros_client.spin_for(0.01)
    page.wait_for_function('window.backhoe.payload.est !== null && '
                           'window.backhoe.payload.true !== null', timeout=15000)
    page.wait_for_timeout(150)  # a few animation frames
    assert float(page.text_content('#payload-est')) == pytest.approx(final.mass, abs=0.006)
    assert float(page.text_content('#payload-std')) == pytest.approx(final.std, abs=0.006)
    assert float(page.text_content('#payload-true')) == pytest.approx(r.payload[k], abs=0.006)
    err = 100 * (final.mass - r.payload[k]) / r.payload[k]
    assert float(page.text_content('#payload-err')) == pytest.approx(err, abs=6e-4)
    assert float(page.text_content('#swing')) == pytest.approx(r.q[k][0], abs=6e-4)
    assert page.errors == []


def test_the_planar_dig_has_no_payload_box(ros_procs, browser_page):
    _, _, http_port = start_gateway(ros_procs)
    page = browser_page
    page.goto(f'http://127.0.0.1:{http_port}/', wait_until='load')
    page.wait_for_function('window.backhoe && window.backhoe.config', timeout=15000)
    assert not page.is_visible('#payload-box')
    assert page.errors == []
