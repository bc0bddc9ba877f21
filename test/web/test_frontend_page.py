"""The live page in real headless Chromium: it loads, its numbers follow a simulated dig,
rumble follows the load, and a key press moves the simulated bucket."""
from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from backhoe_dob.core.config import load_config
from backhoe_dob.core.sim.simulator import simulate
from backhoe_dob.core.build import make_nominal_model
from backhoe_dob.nodes.conversions import fill_wrench
from backhoe_dob.nodes.ros_util import STATE_QOS, arrays_to_joint_state

from webutil import start_gateway

pytestmark = pytest.mark.ros

JOINTS = ['boom', 'stick', 'bucket']
FAKE_GAMEPAD = """
window.__rumble = [];
const pad = {id: 'fake pad', connected: true, index: 0, axes: [0, 0, 0, 0], buttons: [],
             vibrationActuator: {type: 'dual-rumble', playEffect: (type, p) => {
               window.__rumble.push([type, p.strongMagnitude, p.weakMagnitude]);
               return Promise.resolve('complete'); }}};
window.__pad = pad;
navigator.getGamepads = () => [pad];
"""


@pytest.fixture(scope='module')
def dig():
    """An offline dig cycle (the suite's simulator) to replay: samples during the drag."""
    return simulate(load_config(overrides={'duration': 4.6}))


#: Records (t, tip x, tip z) each time the page's sim time changes (every animation frame
#: looks), so a speed is measured on the samples the page had, not on two of them a
#: polling round trip apart.
TRACE_JS = """() => { window.__trace = [];
  const rec = () => { const b = window.backhoe, n = window.__trace;
    if (!n.length || n[n.length - 1][0] !== b.t) n.push([b.t, b.tip[0], b.tip[1]]);
    requestAnimationFrame(rec); };
  rec(); }"""
#: Braking distance the teleop reference keeps from a workspace bound at 0.3 m/s (it
#: brakes with 0.8 of 1.5 m/s^2: 3.75 cm), and a margin.
BRAKING_M = 0.05


def _free_speed(trace, axis: int, start: float, sign: int) -> float:
    """Speed along ``axis`` (1 x, 2 z) of the tip in sim time, fitted to the page's samples
    from ``start`` on, short of where it stopped by the braking distance: in lockstep the
    sim runs faster than the page polls, and a 0.4 s wait let the bucket reach the reach
    limit (2.247 m) and stop there, which read as 0.14 m/s."""
    tr = np.array(trace, dtype=float)
    pos = sign * tr[:, axis]
    # stopped at a bound (the last samples within a millimetre): leave out its braking
    stopped = len(pos) >= 3 and pos[-1] - pos[-3] < 1e-3
    free = (pos >= sign * start) & (pos <= pos.max() - (BRAKING_M if stopped else 0.0))
    assert free.sum() >= 2 and np.ptp(tr[free, 0]) >= 0.15, (tr.tolist(), start)
    return float(np.polyfit(tr[free, 0], pos[free], 1)[0])


def _wait(page, expr, timeout=15.0):
    page.wait_for_function(expr, timeout=timeout * 1000)


def _publisher_set(client):
    node = client.node
    pubs = {
        'joint_states': node.create_publisher(JointState, 'joint_states', STATE_QOS),
        'disturbance_estimate': node.create_publisher(JointState, 'disturbance_estimate',
                                                      STATE_QOS),
        'disturbance_true': node.create_publisher(JointState, 'disturbance_true', STATE_QOS),
        'bucket_wrench_estimate': node.create_publisher(WrenchStamped,
                                                        'bucket_wrench_estimate', 10),
        'bucket_wrench_true': node.create_publisher(WrenchStamped, 'bucket_wrench_true', 10),
    }
    assert client.spin_until(lambda: all(p.get_subscription_count() > 0
                                         for p in pubs.values()), timeout=15)
    return pubs


def _replay(client, pubs, dig, k, force_hat=None):
    """Publish sample k of the simulated dig on every topic the page shows."""
    t_ns = int(round(dig.t[k] * 1e9))
    pubs['joint_states'].publish(arrays_to_joint_state(JOINTS, t_ns, position=dig.q[k],
                                                       velocity=dig.v[k], effort=dig.tau[k]))
    pubs['disturbance_estimate'].publish(arrays_to_joint_state(JOINTS, t_ns,
                                                               effort=dig.tau_dis_hat[k]))
    pubs['disturbance_true'].publish(arrays_to_joint_state(JOINTS, t_ns, effort=dig.tau_dis[k]))
    f_hat = dig.force[k] if force_hat is None else force_hat
    pubs['bucket_wrench_estimate'].publish(fill_wrench(WrenchStamped(), t_ns, f_hat))
    pubs['bucket_wrench_true'].publish(fill_wrench(WrenchStamped(), t_ns, dig.force[k]))


def test_page_loads_and_its_numbers_follow_a_replayed_dig(ros_procs, ros_client, browser_page,
                                                           dig):
    _, ws_port, http_port = start_gateway(ros_procs)
    page = browser_page
    page.add_init_script(FAKE_GAMEPAD)
    page.goto(f'http://127.0.0.1:{http_port}/', wait_until='load')
    assert page.title().startswith('backhoe_dob')
    _wait(page, 'window.backhoe && window.backhoe.connected')
    pubs = _publisher_set(ros_client)
    model = make_nominal_model(load_config())
    ks = [int(i) for i in np.searchsorted(dig.t, [2.0, 3.2, 4.5])]
    for k in ks:
        # replay the neighbourhood of the sample for a while (the gateway streams at 100 Hz)
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            _replay(ros_client, pubs, dig, k)
            ros_client.spin_for(0.01)
        _wait(page, f'window.backhoe.t !== null && Math.abs(window.backhoe.t - {dig.t[k]}) '
                    '< 1e-6')
        page.wait_for_timeout(150)  # a few animation frames
        x, z, phi = model.planar_forward(dig.q[k])
        assert float(page.text_content('#tip-x')) == pytest.approx(x, abs=1e-3)
        assert float(page.text_content('#tip-z')) == pytest.approx(z, abs=1e-3)
        assert float(page.text_content('#phi')) == pytest.approx(phi, abs=1e-3)
        assert float(page.text_content('#t')) == pytest.approx(dig.t[k], abs=0.006)
        for j, name in enumerate(JOINTS):
            assert float(page.text_content(f'#tau-hat-{name}')) == pytest.approx(
                dig.tau_dis_hat[k][j], abs=0.06)
            assert float(page.text_content(f'#tau-true-{name}')) == pytest.approx(
                dig.tau_dis[k][j], abs=0.06)
        f = np.linalg.norm(dig.force[k])
        assert float(page.text_content('#force-hat')) == pytest.approx(f, abs=0.06)
    assert page.evaluate('window.backhoe.history.length') > 10
    # rumble follows the estimated load: |F̂| / 150 N, on the gamepad's actuator
    page.evaluate('window.__rumble = []')
    for f_hat, expected in (((75.0, 0.0, 0.0), 0.5), ((0.0, 0.0, 135.0), 0.9)):
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            _replay(ros_client, pubs, dig, ks[-1], force_hat=f_hat)
            ros_client.spin_for(0.01)
        _wait(page, f'window.__rumble.length > 0 && Math.abs(window.__rumble.at(-1)[1] - '
                    f'{expected}) < 1e-6')
    assert page.errors == []


def test_gamepad_stick_and_swing_keys_send_teleop_commands(ros_procs, ros_client,
                                                           browser_page):
    from geometry_msgs.msg import TwistStamped
    # the 4-DOF chain, so the page offers the swing (frontend.max_swing_rate 0.6)
    _, ws_port, http_port = start_gateway(ros_procs, '-p', 'preset:=dig-swing-dump')
    got = []
    sub = ros_client.node.create_subscription(TwistStamped, 'teleop/bucket_twist', got.append,
                                              10)
    assert ros_client.spin_until(lambda: sub.get_publisher_count() > 0, timeout=15)
    page = browser_page
    page.add_init_script(FAKE_GAMEPAD)
    page.goto(f'http://127.0.0.1:{http_port}/')
    _wait(page, 'window.backhoe && window.backhoe.connected')
    page.wait_for_timeout(300)  # the client channel is advertised
    page.evaluate('window.__pad.axes = [1.0, -1.0, -0.5, -0.5]')
    assert ros_client.spin_until(lambda: len(got) >= 5, timeout=10)
    t = got[-1].twist
    # full forward and up: clamped to the tip speed, direction kept; curl from the right
    # stick's x, swing (left: counterclockwise) from its y, up
    assert (t.linear.x, t.linear.z) == pytest.approx((0.3 / 2 ** 0.5, 0.3 / 2 ** 0.5),
                                                     abs=1e-6)
    assert t.angular.y == pytest.approx(-0.8 * (0.5 - 0.15) / 0.85, abs=1e-6)
    assert t.angular.z == pytest.approx(0.6 * (0.5 - 0.15) / 0.85, abs=1e-6)
    page.evaluate('window.__pad.axes = [0, 0, 0, 0]')
    assert ros_client.spin_until(lambda: got[-1].twist.linear.x == 0.0, timeout=5)
    page.keyboard.down('KeyC')  # swing right: clockwise, at the full rate
    assert ros_client.spin_until(lambda: got[-1].twist.angular.z == pytest.approx(-0.6),
                                 timeout=5)
    assert (got[-1].twist.linear.x, got[-1].twist.angular.y) == (0.0, 0.0)
    page.keyboard.up('KeyC')
    assert ros_client.spin_until(lambda: got[-1].twist.angular.z == 0.0, timeout=5)
    assert page.errors == []


DEADMAN_S = 0.5


def test_a_key_press_moves_the_simulated_bucket(ros_procs, ros_client, browser_page):
    mode = ('-p', 'mode:=lockstep')
    # the deadman counts wall time: 0.5 s, so a stall of this loaded machine between two of
    # the page's twists is not taken for a released key (the 0.15 s default is tested in
    # test/nodes/test_teleop.py)
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args', *mode,
                           '-p', 'trajectory_mode:=teleop', '-p',
                           f'teleop.deadman_timeout:={DEADMAN_S}', name='trajectory')
    ctrl = ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args', *mode,
                                  name='controller')
    ros_procs.start_module('backhoe_dob.nodes.observer_node', '--ros-args', *mode,
                           name='observer')
    _, ws_port, http_port = start_gateway(ros_procs)
    ctrl.wait_for_line('reference received', stream='any', timeout=30)
    ros_procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', *mode,
                           '-p', 'duration:=120.0', name='plant')
    page = browser_page
    page.goto(f'http://127.0.0.1:{http_port}/')
    _wait(page, 'window.backhoe.connected && window.backhoe.t > 0.3', timeout=40)
    page.wait_for_timeout(300)
    x0, z0, phi0 = page.evaluate('window.backhoe.tip')
    t0 = page.evaluate('window.backhoe.t')
    page.evaluate(TRACE_JS)
    page.keyboard.down('ArrowRight')
    # the bucket starts to move: how soon, in sim time, is the page-to-plan latency (wall
    # time) times the lockstep pace, which a quiet machine makes more than 1: not asserted
    _wait(page, f'window.backhoe.tip[0] > {x0} + 0.03', timeout=30)
    xa, ta = page.evaluate('[window.backhoe.tip[0], window.backhoe.t]')
    _wait(page, f'window.backhoe.t > {ta} + 0.4', timeout=30)  # sim time: lockstep pace
    x1, z1, phi1 = page.evaluate('window.backhoe.tip')
    t1 = page.evaluate('window.backhoe.t')
    trace = page.evaluate('window.__trace')  # before the release brakes it
    page.keyboard.up('ArrowRight')
    assert page.evaluate('window.backhoe.commandsSent') > 5
    # then at the commanded 0.3 m/s (clamped: no faster), straight: no lift, no curl
    speed = _free_speed(trace, 1, x0 + 0.03, +1)
    assert 0.5 * 0.3 < speed < 1.1 * 0.3, (t0, x0, ta, xa, t1, x1)
    assert abs(z1 - z0) < 0.02 and abs(phi1 - phi0) < 0.03
    page.wait_for_timeout(1000 * DEADMAN_S + 100)  # released: the deadman's wall time, ...
    _wait(page, f'window.backhoe.t > {t1} + 0.6', timeout=30)  # ... then braking (sim)
    x2, t2 = page.evaluate('[window.backhoe.tip[0], window.backhoe.t]')
    _wait(page, f'window.backhoe.t > {t2} + 0.3', timeout=30)
    assert abs(page.evaluate('window.backhoe.tip[0]') - x2) < 0.004
    page.evaluate('window.__trace = []')
    page.keyboard.down('KeyS')  # down: again, how soon it starts is latency x pace
    z2 = page.evaluate('window.backhoe.tip[1]')
    _wait(page, f'window.backhoe.tip[1] < {z2} - 0.02', timeout=30)
    xb, zb, tb = page.evaluate('[...window.backhoe.tip.slice(0, 2), window.backhoe.t]')
    _wait(page, f'window.backhoe.t > {tb} + 0.4', timeout=30)
    x3, z3, t3 = page.evaluate('[...window.backhoe.tip.slice(0, 2), window.backhoe.t]')
    trace = page.evaluate('window.__trace')
    page.keyboard.up('KeyS')
    speed = _free_speed(trace, 2, z2 - 0.02, -1)
    assert 0.5 * 0.3 < speed < 1.1 * 0.3, (t2, z2, tb, zb, t3, z3)
    assert abs(x3 - x2) < 0.02
    assert page.errors == []


def test_frontend_command_serves_the_page_and_stops_cleanly(ros_procs):
    import signal
    import urllib.request
    proc = ros_procs.start_module('backhoe_dob.cli', 'frontend', '--port', '0',
                                  '--http-port', '0', '--rate', '200', name='cli')
    m = proc.wait_for_line(r'frontend ready: ws://127\.0\.0\.1:(\d+), page '
                           r'http://127\.0\.0\.1:(\d+)/ \(200 Hz', stream='any', timeout=30)
    base = f'http://127.0.0.1:{m.group(2)}'
    for path, needle in (('/', b'<canvas id="side"'), ('/app.js', b'foxglove.sdk.v1'),
                         ('/style.css', b'.bar'), ('/config.json', b'"ws_port"')):
        body = urllib.request.urlopen(base + path, timeout=5).read()
        assert needle in body, path
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(base + '/../setup.py', timeout=5)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(15) == 0, proc.output()


def test_frontend_command_reports_a_busy_port_in_one_line(ros_procs):
    import socket
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        sock.listen()
        port = sock.getsockname()[1]
        proc = ros_procs.start_module('backhoe_dob.cli', 'frontend', '--port', str(port),
                                      '--http-port', '-1', name='busy')
        assert proc.wait(30) == 2, proc.output()
    err = proc.stderr().strip().splitlines()
    assert err and 'frontend.port' in err[-1] and 'Traceback' not in proc.stderr()


def test_the_page_shows_the_limit_that_stops_teleop(ros_procs, ros_client, browser_page):
    """Curling the bucket in (Q) drives the stick into its margin: the trajectory node says
    so on diagnostics at once and the page shows which limit holds the bucket; released,
    the notice goes."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rosgraph_msgs.msg import Clock

    from backhoe_dob.nodes.ros_util import CLOCK_QOS, ns_to_stamp
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args',
                           '-p', 'trajectory_mode:=teleop', name='trajectory')
    _, ws_port, http_port = start_gateway(ros_procs)
    node = ros_client.node
    diag = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith('trajectory_node'):
                diag.update({kv.key: kv.value for kv in st.values}, level=st.level,
                            message=st.message)

    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
    clock = node.create_publisher(Clock, 'clock', CLOCK_QOS)
    assert ros_client.spin_until(lambda: clock.get_subscription_count() > 0, timeout=20)
    page = browser_page
    page.goto(f'http://127.0.0.1:{http_port}/')
    _wait(page, 'window.backhoe && window.backhoe.connected')
    page.wait_for_timeout(300)  # the client channel is advertised
    sim = {'t': 0}

    def run_clock_until(expr, timeout=30.0):
        """Sim time at 4x real time (this test is the plant's clock) until ``expr``."""
        end = time.monotonic() + timeout
        while not page.evaluate(expr):
            assert time.monotonic() < end, (expr, diag)
            for _ in range(4):
                sim['t'] += 20_000_000
                clock.publish(Clock(clock=ns_to_stamp(sim['t'])))
                ros_client.spin_for(0.005)

    run_clock_until('window.backhoe.teleop !== null')
    assert page.is_hidden('#limit')
    page.keyboard.down('KeyQ')  # curl in
    run_clock_until("!document.getElementById('limit').hidden")  # drawn at the next frame
    assert page.is_visible('#limit')
    assert page.text_content('#limit-text') == 'stick upper'
    assert ros_client.spin_until(lambda: diag.get('limits') == 'stick upper', timeout=5), diag
    assert diag['level'] == DiagnosticStatus.WARN and 'stick upper' in diag['message']
    assert page.evaluate('window.backhoe.teleop.level') == 1
    page.keyboard.up('KeyQ')  # released: the page sends a zero twist, nothing holds it back
    run_clock_until("document.getElementById('limit').hidden")
    assert page.evaluate('window.backhoe.limits.length') == 0
    assert page.errors == []


def test_the_page_shows_the_passivity_state_of_the_haptic_bridge(ros_procs, ros_client,
                                                                 browser_page):
    """The bridge's passivity state on its diagnostics (mode, port energy, damping added,
    dissipated, the device loop's periods met) reaches the page through /haptic/status; a
    value that is not a finite number shows as a dash, never as NaN."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from backhoe_dob.nodes.ros_util import topic_qos
    _, ws_port, http_port = start_gateway(ros_procs)
    node = ros_client.node
    pub = node.create_publisher(DiagnosticArray, 'diagnostics',
                                topic_qos('diagnostics', writer=True))
    assert ros_client.spin_until(lambda: pub.get_subscription_count() > 0, timeout=20)
    page = browser_page
    page.goto(f'http://127.0.0.1:{http_port}/')
    _wait(page, 'window.backhoe && window.backhoe.connected')
    values = {'passivity': 'guard+tdpa', 'device': 'forcedimension',
              'device_met_pct': '99.950', 'tdpa_energy_mj': '-1.25', 'tdpa_in_mj': '2.0',
              'tdpa_out_mj': '3.25', 'tdpa_damping': '3.5', 'tdpa_dissipated_mj': 'nan',
              'tdpa_active_samples': '12'}
    msg = DiagnosticArray(status=[DiagnosticStatus(
        name='backhoe_dob/haptic_bridge_node', message='ok',
        values=[KeyValue(key=k, value=v) for k, v in values.items()])])
    end = time.monotonic() + 30
    while not page.evaluate('window.backhoe.haptic !== null'):
        assert time.monotonic() < end
        pub.publish(msg)
        ros_client.spin_for(0.2)
    page.wait_for_timeout(300)  # drawn at the next frame
    assert page.text_content('#passivity') == 'guard+tdpa (forcedimension, 99.95 % met)'
    assert page.text_content('#port-energy') == '-1.250'
    assert page.text_content('#port-damping') == '3.50'
    assert page.text_content('#port-dissipated') == '–'
    assert page.evaluate('window.backhoe.haptic.active_samples') == 12
    assert page.errors == []
