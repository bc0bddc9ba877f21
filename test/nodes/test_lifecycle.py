"""Managed bring-up over real Fast DDS: controller_node and observer_node as lifecycle nodes.

An unconfigured or inactive controller never commands, counted on ``effort_command`` in each
state of a lockstep graph (the plant waits for each command, so a command withheld shows as
a plant that re-sends the same state); a failed configure says why and leaves the node
unconfigured; ``backhoe-dob run --managed`` (four processes, and composed under the lean
executor) brings the nodes up through their services and still equals the offline run.
"""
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

MANAGED = ('--ros-args', '-p', 'lifecycle:=managed', '-p', 'duration:=60.0')
DURATION = 2.5  # s of sim time for the run comparisons: approach and the soil


def change_state(client, node: str, transition: str) -> bool:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    tid = getattr(Transition, f'TRANSITION_{transition.upper()}')
    return client.call(ChangeState, f'/{node}/change_state',
                       ChangeState.Request(transition=Transition(id=tid))).success


def get_state(client, node: str) -> str:
    from lifecycle_msgs.srv import GetState

    return client.call(GetState, f'/{node}/get_state', GetState.Request()).current_state.label


class Loop:
    """What the test client hears of the loop: states, commands, estimates, diagnostics."""

    def __init__(self, client) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        from backhoe_dob.nodes.ros_util import topic_qos

        self.client = client
        self.states: list[int] = []    # joint_states stamps [ns]
        self.commands: list[int] = []  # effort_command stamps [ns]
        self.estimates = 0
        self.unanswered = 0            # the controller's states_unanswered_inactive
        node = client.node
        node.create_subscription(JointState, 'joint_states', lambda m: self.states.append(
            _ns(m)), topic_qos('joint_states'))
        node.create_subscription(JointState, 'effort_command', lambda m: self.commands.append(
            _ns(m)), topic_qos('effort_command'))
        node.create_subscription(JointState, 'disturbance_estimate', self._on_estimate,
                                 topic_qos('disturbance_estimate'))
        node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag,
                                 topic_qos('diagnostics'))

    def _on_estimate(self, msg) -> None:
        self.estimates += 1

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name.endswith('/controller_node'):
                values = {kv.key: kv.value for kv in st.values}
                self.unanswered = int(values.get('states_unanswered_inactive', 0))

    def until(self, condition, what: str) -> None:
        assert self.client.spin_until(condition), f'never: {what}'

    def stalled(self, resends: int) -> int:
        """Wait until the plant has sent its newest state `resends` more times (lockstep
        keep-alives: nobody answers it); its stamp."""
        self.until(lambda: len(self.states) >= 2 and self.states[-1] == self.states[-2],
                   'the plant waiting on a state')
        stamp, seen = self.states[-1], len(self.states)
        self.until(lambda: len(self.states) >= seen + resends or self.states[-1] != stamp,
                   f'{resends} re-sends of the state at {stamp} ns')
        assert self.states[-1] == stamp, 'the plant moved on: something answered it'
        return stamp


def unbuildable_urdf(tmp_path: Path) -> Path:
    """Our URDF with one joint's parent link missing: its joints are named (what the
    parameters check), but no URDF parser builds a model from it (what configure does)."""
    urdf = (REPO_ROOT / 'config' / 'backhoe.urdf').read_text()
    bad = tmp_path / 'bad.urdf'
    bad.write_text(urdf.replace('<parent link="stick_link"/>', '<parent link="nowhere"/>'))
    return bad


def _ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_an_unconfigured_or_inactive_controller_never_commands(ros_procs, ros_client):
    procs = {n: ros_procs.start_module(f'backhoe_dob.nodes.{n}', *MANAGED, name=n)
             for n in ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')}
    loop = Loop(ros_client)
    node = ros_client.node
    for name in ('controller_node', 'observer_node'):
        procs[name].wait_for_line(r'lifecycle managed: unconfigured', stream='any')
        assert get_state(ros_client, name) == 'unconfigured'
    # unconfigured: no command writer at all, while the plant re-sends its first state
    assert loop.stalled(3) == 0
    assert node.count_publishers('/effort_command') == 0
    assert loop.commands == [] and loop.estimates == 0

    # inactive: configured (its writer is there), the states reach it, none is answered
    for name in ('observer_node', 'controller_node'):
        assert change_state(ros_client, name, 'configure'), procs[name].output()
        assert get_state(ros_client, name) == 'inactive'
    assert change_state(ros_client, 'observer_node', 'activate')
    loop.until(lambda: node.count_publishers('/effort_command') == 1, 'a command writer')
    loop.until(lambda: loop.unanswered >= 3 or loop.commands,
               'states reaching the inactive controller')
    assert loop.commands == [], 'an inactive controller commanded'
    assert loop.stalled(3) == 0
    assert loop.estimates > 0  # the active observer answers every state it gets

    # active: commands, the plant steps
    assert change_state(ros_client, 'controller_node', 'activate')
    assert get_state(ros_client, 'controller_node') == 'active'
    loop.until(lambda: len(loop.commands) >= 200, '200 commands')
    assert loop.states[-1] > 0

    # deactivated: the plant is held on a state nobody answers
    assert change_state(ros_client, 'controller_node', 'deactivate')
    assert get_state(ros_client, 'controller_node') == 'inactive'
    held = loop.stalled(3)
    before = len(loop.commands)
    assert loop.stalled(3) == held
    assert len(loop.commands) == before, 'a deactivated controller commanded'
    assert held not in loop.commands, 'the held state was answered'

    # cleaned up: its writer goes; configured and activated again, it commands again
    assert change_state(ros_client, 'controller_node', 'cleanup')
    assert get_state(ros_client, 'controller_node') == 'unconfigured'
    loop.until(lambda: node.count_publishers('/effort_command') == 0, 'no command writer')
    assert loop.stalled(2) == held
    assert change_state(ros_client, 'controller_node', 'configure')
    assert change_state(ros_client, 'controller_node', 'activate')
    loop.until(lambda: loop.states[-1] > held + 100_000_000, 'the plant moving again')
    assert held in loop.commands

    # a transition the state does not have is refused; the node runs on
    assert not change_state(ros_client, 'controller_node', 'cleanup')  # active: no cleanup
    assert get_state(ros_client, 'controller_node') == 'active'
    assert change_state(ros_client, 'controller_node', 'active_shutdown')
    assert get_state(ros_client, 'controller_node') == 'finalized'
    loop.until(lambda: node.count_publishers('/effort_command') == 0, 'no command writer')
    for name, p in procs.items():
        assert p.returncode is None, p.output()
        assert 'Traceback' not in p.stderr(), p.output()


def test_a_failed_configure_says_why_and_stays_unconfigured(ros_procs, ros_client, tmp_path):
    """The model is built at configure: a URDF the parameters accept but no parser builds
    fails it, in one line; the node runs on, unconfigured."""
    bad = unbuildable_urdf(tmp_path)
    proc = ros_procs.start_module('backhoe_dob.nodes.controller_node', *MANAGED, '-p',
                                  f'urdf_path:={bad}', name='controller_node')
    proc.wait_for_line(r'lifecycle managed: unconfigured', stream='any')
    assert not change_state(ros_client, 'controller_node', 'configure')
    proc.wait_for_line(r'configure failed: cannot parse URDF .*bad\.urdf', stream='any')
    assert get_state(ros_client, 'controller_node') == 'unconfigured'
    assert not change_state(ros_client, 'controller_node', 'activate')
    assert ros_client.node.count_publishers('/effort_command') == 0
    assert proc.returncode is None and 'Traceback' not in proc.stderr(), proc.output()


def test_the_same_bad_file_still_ends_an_autostart_node_in_one_line(tmp_path):
    """lifecycle: autostart (the default) keeps today's start: exit 2, one line."""
    bad = unbuildable_urdf(tmp_path)
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.nodes.controller_node',
                        '--ros-args', '-p', f'urdf_path:={bad}'], cwd=REPO_ROOT,
                       env=ros_env(allocate_domain_id()), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    ours = [line for line in r.stderr.splitlines() if 'configur' in line]
    assert len(ours) == 1 and 'configuration error: cannot parse URDF' in ours[0], r.stderr
    assert 'Traceback' not in r.stderr


@pytest.mark.parametrize('composed', [False, True], ids=['processes', 'composed'])
def test_a_managed_run_equals_the_offline_simulation(tmp_path, composed):
    """``run --managed``: the nodes brought up through their lifecycle services (composed:
    served by the lean executor) give the lockstep run, bit for bit."""
    from backhoe_dob.analysis import load_run
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate

    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--managed',
                        '--duration', str(DURATION), '--bag', str(bag), '--json',
                        '--log-dir', str(logs), *(['--composed'] * composed)],
                       env=ros_env(allocate_domain_id()), cwd=REPO_ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)['mode'] == 'lockstep'
    text = '\n'.join(p.read_text() for p in logs.iterdir())
    for name in ('controller_node', 'observer_node'):
        assert f'[{name}]: lifecycle managed: unconfigured' in text, text
        assert f'[{name}]: active' in text, text
    ros = load_run(bag)
    off = simulate(load_config(overrides={'duration': DURATION}))
    assert len(ros.t) == len(off.t) == int(DURATION / 0.001)
    for name in ('q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)
