"""Fault-injection tests (issue 7): the suite fails to known states and loses nothing.

Shared helpers of ``test/faults/test_*.py``; real processes over Fast DDS as in
``test/nodes``, each test on its own ROS domain (``test/rosproc.py``, base
``BACKHOE_TEST_DOMAIN_BASE``):

- `ros_procs` / `fault_client` fixtures (import them into a test module to use them);
- `FaultClient`: an in-test node on the processes' domain, served by the `LeanExecutor`
  (it keeps up with 1 kHz streams), with raw recorders of topics, a diagnostics collector
  and the parameter services;
- `start_graph`: the four suite nodes as processes, with per-node arguments;
- `RELAY`: the code of a relay process that sits between the plant and the controller and
  drops or delays ``joint_states`` / ``effort_command``;
- `decode_states` and `tracking_error`: measured q against the reference at each stamp.
"""
from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
import sys
import time
from typing import Callable, Sequence

import numpy as np
import pytest

TEST_DIR = Path(__file__).resolve().parents[1]
if str(TEST_DIR) not in sys.path:
    sys.path.insert(0, str(TEST_DIR))

from rosproc import HANG, REPO_ROOT, ProcessSet, RosProcess  # noqa: E402

NODES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
NAMES = ['boom', 'stick', 'bucket']


@pytest.fixture
def ros_procs(tmp_path):
    """A `rosproc.ProcessSet` on a fresh ROS domain; every process is ended afterwards."""
    procs = ProcessSet(tmp_path / 'ros_logs')
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture
def fault_client(ros_procs):
    """A `FaultClient` on ``ros_procs.domain_id``."""
    client = FaultClient(ros_procs.domain_id)
    try:
        yield client
    finally:
        client.close()


def start_graph(procs: ProcessSet, *args: str, nodes: Sequence[str] = NODES,
                extra: dict[str, Sequence[str]] | None = None,
                suffix: str = '') -> dict[str, RosProcess]:
    """Start suite nodes as processes: ``args`` are ``-p`` pairs for all, ``extra[node]``
    more ``--ros-args`` arguments (remaps) for one."""
    out = {}
    for node in nodes:
        argv = ['--ros-args', *args, *((extra or {}).get(node, ()))]
        out[node] = procs.start_module(f'backhoe_dob.nodes.{node}', *argv,
                                       name=node + suffix)
    return out


#: SCHED_FIFO priority of the realtime graphs under test: other work on a shared machine
#: (other tests, other users) then cannot starve the loop.  Where it is not permitted the
#: nodes warn once and run normally (``docs/realtime.md``).
REALTIME_PRIORITY = 10


def realtime_args(dt: float = 0.001, duration: float = 60.0, **params) -> list[str]:
    """``-p`` arguments for a realtime run (at `REALTIME_PRIORITY`)."""
    values = {'mode': 'realtime', 'dt': dt, 'duration': duration,
              'realtime_priority': REALTIME_PRIORITY, **params}
    out = []
    for k, v in values.items():
        out += ['-p', f'{k}:={v}']
    return out


@dataclass
class Status:
    """One DiagnosticStatus as received."""

    wall: float
    level: int
    message: str
    values: dict[str, str]
    stamp_ns: int = 0

    def count(self, key: str) -> int:
        return int(self.values.get(key, 0))


class FaultClient:
    """A node in the test process on `domain_id`, private context, `LeanExecutor`.

    Parameters
    ----------
    domain_id : int
        ROS domain of the processes under test.
    name : str
        Node name.
    """

    def __init__(self, domain_id: int, name: str = 'fault_client') -> None:
        import rclpy
        from rclpy.context import Context

        from backhoe_dob.nodes.lean_executor import LeanExecutor

        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context,
                                      start_parameter_services=False)
        self.executor = LeanExecutor(self.node)
        self.status: dict[str, list[Status]] = {}
        self._diag_sub = None
        self._recorders: list = []

    # -- spinning ---------------------------------------------------------------------
    def spin_for(self, seconds: float) -> None:
        """Serve callbacks for `seconds`."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(0.05, left))

    def spin_until(self, condition: Callable[[], bool], timeout: float = HANG) -> bool:
        """Serve callbacks until `condition()`; ``False`` on timeout."""
        end = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    # -- topics -----------------------------------------------------------------------
    def record(self, msg_type, topic: str, qos) -> list[tuple[int, bytes]]:
        """Keep every message of `topic` as ``(monotonic receive ns, CDR bytes)``."""
        got: list[tuple[int, bytes]] = []
        append, now = got.append, time.monotonic_ns
        self._recorders.append(self.node.create_subscription(
            msg_type, topic, lambda data: append((now(), data)), qos, raw=True))
        return got

    def wait_matched(self, timeout: float = HANG) -> None:
        """Until every `record` subscription is matched with a publisher: discovery may
        take seconds for one pair, and what a volatile topic sends before is lost to us."""
        def unmatched():
            return [s.topic_name for s in self._recorders if s.get_publisher_count() == 0]
        assert self.spin_until(lambda: not unmatched(), timeout), \
            f'no publisher matched in {timeout} s: {unmatched()}'

    def watch_diagnostics(self) -> None:
        """Collect every node's diagnostics into `status` (by node name)."""
        from diagnostic_msgs.msg import DiagnosticArray

        def on_diag(msg) -> None:
            wall = time.monotonic()
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            for st in msg.status:
                node = st.name.rsplit('/', 1)[-1]
                level = st.level if isinstance(st.level, int) else ord(st.level)
                self.status.setdefault(node, []).append(Status(
                    wall, level, st.message, {kv.key: kv.value for kv in st.values}, stamp))
        self._diag_sub = self.node.create_subscription(DiagnosticArray, 'diagnostics',
                                                       on_diag, 50)

    def latest(self, node: str) -> Status | None:
        """The last diagnostics of `node`, if any."""
        got = self.status.get(node)
        return got[-1] if got else None

    def wait_status(self, node: str, condition: Callable[[Status], bool],
                    timeout: float = HANG, after: float = 0.0) -> Status:
        """Wait for a diagnostics status of `node` received after `after` (monotonic s)
        that satisfies `condition`; AssertionError with the last one on timeout."""
        found: list[Status] = []

        def check() -> bool:
            for st in reversed(self.status.get(node, [])):
                if st.wall <= after:
                    break
                if condition(st):
                    found.append(st)
                    return True
            return False
        if not self.spin_until(check, timeout):
            raise AssertionError(f'{node}: no such diagnostics in {timeout} s; last: '
                                 f'{self.latest(node)}')
        return found[0]

    # -- services ---------------------------------------------------------------------
    def call(self, srv_type, service: str, request, *, timeout: float = HANG):
        """Call a service; ``TimeoutError`` if it does not answer."""
        client = self.node.create_client(srv_type, service)
        try:
            if not self.spin_until(client.service_is_ready, timeout):
                raise TimeoutError(f'service {service} not available in {timeout} s')
            future = client.call_async(request)
            if not self.spin_until(future.done, timeout):
                raise TimeoutError(f'no response from {service} in {timeout} s')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def set_parameters(self, node: str, values: dict, *, atomically: bool = False):
        """Set parameters through the node's service: a list of results (one per value),
        or one result with ``atomically``.  Values may be rclpy ``Parameter`` objects."""
        from rcl_interfaces.srv import SetParameters, SetParametersAtomically
        from rclpy.parameter import Parameter

        params = [v.to_parameter_msg() if isinstance(v, Parameter)
                  else Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        if atomically:
            req = SetParametersAtomically.Request(parameters=params)
            return self.call(SetParametersAtomically, f'{node}/set_parameters_atomically',
                             req).result
        req = SetParameters.Request(parameters=params)
        return list(self.call(SetParameters, f'{node}/set_parameters', req).results)

    def get_parameters(self, node: str, names: Sequence[str]) -> dict:
        """Parameter values of `node` as Python values (lists for arrays)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        resp = self.call(GetParameters, f'{node}/get_parameters',
                         GetParameters.Request(names=list(names)))
        out = {}
        for name, value in zip(names, resp.values):
            v = parameter_value_to_python(value)
            out[name] = list(v) if hasattr(v, '__len__') and not isinstance(v, str) else v
        return out

    def wait_for_node(self, name: str, timeout: float = HANG) -> None:
        """Until `name` shows in the ROS graph."""
        assert self.spin_until(lambda: name in self.node.get_node_names(), timeout), \
            f'{name} did not appear in {timeout} s'

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# -- decoding ----------------------------------------------------------------------------
def decode_states(rows: Sequence[tuple[int, bytes]]):
    """Recorded JointState rows -> (receive ns (N,), ``JointStateArrays``)."""
    from backhoe_dob.bag.cdr import decode_joint_states

    if not rows:
        raise AssertionError('no messages recorded')
    recv = np.array([r[0] for r in rows], dtype=np.int64)
    lengths = np.array([len(r[1]) for r in rows], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return recv, decode_joint_states(b''.join(r[1] for r in rows), offsets, lengths,
                                     names=NAMES)


def reference_sampler(rows: Sequence[tuple[int, bytes]]):
    """The last recorded reference_trajectory: (sampler, start stamp ns)."""
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import JointTrajectory

    import dataclasses

    from backhoe_dob.core.control.joint_trajectory import from_wire
    from backhoe_dob.nodes.conversions import msg_to_reference
    from backhoe_dob.nodes.ros_util import stamp_to_ns

    msg = deserialize_message(rows[-1][1], JointTrajectory)
    table = msg_to_reference(msg, NAMES)
    start, t_ns = from_wire(stamp_to_ns(msg.header.stamp), table.t_ns)
    return dataclasses.replace(table, t_ns=t_ns).sampler(), start


def held_states(states) -> np.ndarray:
    """Which states were taken in hydraulic hold: the joints are locked, so every velocity
    is exactly zero (the plant also marks them ``frame_id = 'hydraulic_hold'`` and reports
    the lock's holding torque as effort; these tests run without sensor noise).  The state
    at t = 0, at rest before the first command, is not a hold."""
    return np.all(states.velocity == 0.0, axis=1) & (states.stamp_ns > 0)


def plan_times(states, stamps, first, commands=None,
               hold_delay_ns: int = 50_000_000) -> np.ndarray:
    """The reference's time at each distinct state stamp as the controller's ``PlanClock``
    has it (``hold_pauses_plan``, the default); `hold_delay_ns` the plant's
    ``command_timeout``.  With `commands` (the effort_command arrays), the clock runs over
    the states the controller answered, as it saw them (a realtime controller skips some,
    and misses those a cut link lost), and each state gets the pause of the newest answered
    one not after it; without, over every state, commanded once one was not held (the start's
    hold ends with the first command)."""
    from backhoe_dob.core.control.supervision import PlanClock

    held = held_states(states)[first]
    clock = PlanClock(hold_delay_ns=hold_delay_ns)
    if commands is None:
        out = np.empty(len(stamps), dtype=np.int64)
        for k, (s, h) in enumerate(zip(stamps.tolist(), held.tolist())):
            out[k] = clock.update(s, h)
            if s > 0 and not h:  # moving: commanded (at rest at the start reads as held)
                clock.commanded(s)
        return out
    seen = np.intersect1d(np.unique(commands.stamp_ns), stamps)
    held_at = dict(zip(stamps.tolist(), held.tolist()))
    paused = np.empty(len(seen), dtype=np.int64)
    moved = False  # at rest at the start a state reads as held here (v exactly 0: the
    # command is the gravity torque) but is not marked so
    for k, s in enumerate(seen.tolist()):
        paused[k] = s - clock.update(s, held_at[s] and moved)
        clock.commanded(s)
        moved = moved or (s > 0 and not held_at[s])
    i = np.searchsorted(seen, stamps, side='right') - 1
    return stamps - np.where(i >= 0, paused[np.maximum(i, 0)], 0)


def tracking_error(states, sampler, start_ns: int, t_from: float, t_to: float, *,
                   skip_holds: float | None = None, paused: bool = True,
                   commands=None) -> np.ndarray:
    """``q - q_d`` (rad), one row per distinct state stamp in [t_from, t_to] s of sim time,
    ``q_d`` at the plan's time (:func:`plan_times`, with `commands` if given; `paused`
    false: at the stamp, for a controller with ``hold_pauses_plan: false``).

    With ``skip_holds`` (s), states in a hydraulic hold and for that long after it are left
    out (the joints are locked, so the error there measures the hold, not the control loop).
    """
    stamps, first = np.unique(states.stamp_ns, return_index=True)
    plan = plan_times(states, stamps, first, commands) if paused else stamps
    keep = (stamps >= t_from * 1e9) & (stamps <= t_to * 1e9)
    if skip_holds is not None:
        for t in stamps[held_states(states)[first] & (stamps > 0)].tolist():
            keep &= ~((stamps >= t) & (stamps <= t + skip_holds * 1e9))
    q = states.position[first[keep]]
    q_d = np.array([sampler.evaluate((s - start_ns) * 1e-9)[0] for s in plan[keep].tolist()])
    return q - q_d


# -- the relay process -------------------------------------------------------------------
RELAY = r'''
"""Relay between plant and controller: drops and delays joint_states / effort_command.

argv: drop_states drop_commands delay_ms seed
plant joint_states -> relay/joint_states (the controller reads it via a remap);
controller relay/effort_command -> effort_command (the plant reads it).
"""
import sys, time, random, collections
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from backhoe_dob.nodes.ros_util import STATE_QOS, COMMAND_QOS
from backhoe_dob.nodes.runtime import LeanExecutor, ExternalShutdownException
from backhoe_dob.nodes.realtime import RealtimeSettings, apply_realtime

drop_states, drop_commands, delay_ms = map(float, sys.argv[1:4])
rng = random.Random(int(sys.argv[4]))
delay_ns = int(delay_ms * 1e6)
rclpy.init()
node = Node('fault_relay')
out_states = node.create_publisher(JointState, 'relay/joint_states', STATE_QOS)
out_cmds = node.create_publisher(JointState, 'effort_command', COMMAND_QOS)
queue = collections.deque()
counts = {'states_in': 0, 'states_dropped': 0, 'commands_in': 0, 'commands_dropped': 0}

def relay(pub, drop, key):
    def on_msg(data):
        counts[key + '_in'] += 1
        if drop > 0 and rng.random() < drop:
            counts[key + '_dropped'] += 1
            return
        if delay_ns:
            queue.append((time.monotonic_ns() + delay_ns, pub, data))
        else:
            pub.publish(data)
    return on_msg

node.create_subscription(JointState, 'joint_states', relay(out_states, drop_states, 'states'),
                         STATE_QOS, raw=True)
node.create_subscription(JointState, 'relay/effort_command',
                         relay(out_cmds, drop_commands, 'commands'), COMMAND_QOS, raw=True)
exe = LeanExecutor(node)
# in the loop: as the nodes it sits between (REALTIME_PRIORITY), where permitted
apply_realtime(RealtimeSettings(int(sys.argv[5]) if len(sys.argv) > 5 else 0))
print('relay ready', flush=True)
last_print = time.monotonic()
try:
    while True:
        timeout = 0.05
        if queue:
            timeout = max(0.0, (queue[0][0] - time.monotonic_ns()) * 1e-9)
        exe.spin_once(timeout_sec=timeout)
        now = time.monotonic_ns()
        while queue and queue[0][0] <= now:
            _, pub, data = queue.popleft()
            pub.publish(data)
        if time.monotonic() - last_print > 0.5:
            last_print = time.monotonic()
            print('relay counts ' + ' '.join(f'{k}={v}' for k, v in counts.items()),
                  flush=True)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    print('relay counts ' + ' '.join(f'{k}={v}' for k, v in counts.items()), flush=True)
    exe.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
'''


def relay_counts(proc: RosProcess) -> dict[str, int]:
    """The relay's last printed counters."""
    lines = [ln for ln in proc.stdout().splitlines() if ln.startswith('relay counts ')]
    if not lines:
        return {}
    return {k: int(v) for k, v in (kv.split('=') for kv in lines[-1].split()[2:])}


__all__ = ['HANG', 'NAMES', 'NODES', 'REALTIME_PRIORITY', 'REPO_ROOT', 'RELAY', 'FaultClient',
           'Status',
           'compensation_terms', 'decode_states', 'fault_client', 'held_states',
           'realtime_args', 'reference_sampler', 'relay_counts', 'ros_procs', 'start_graph',
           'tracking_error']


def compensation_terms(states, cmds, sampler, start_ns: int, **params):
    """Split each command into CTC and compensation: ``cmd - CTC(q, v, ref)``.

    The controller's CTC is stateless, so the test recomputes it from the state each command
    answers (paired by stamp) with the same core code and parameters.

    Returns
    -------
    stamps (N,), compensation (N, n), saturated (N,) bool
    """
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.build import make_controller

    cfg = load_config(overrides=params or None)
    ctl = make_controller(cfg)
    s_stamps, first = np.unique(states.stamp_ns, return_index=True)
    idx = np.searchsorted(s_stamps, cmds.stamp_ns)
    idx = np.minimum(idx, len(s_stamps) - 1)
    have = s_stamps[idx] == cmds.stamp_ns
    comp = np.full(cmds.effort.shape, np.nan)
    sat = np.zeros(len(cmds), dtype=bool)
    for k in np.flatnonzero(have):
        row = first[idx[k]]
        q, v = states.position[row], states.velocity[row]
        ref = sampler.evaluate((int(cmds.stamp_ns[k]) - start_ns) * 1e-9)
        tau = ctl.update(q, v, ref[0], ref[1], ref[2], None)
        comp[k] = cmds.effort[k] - tau
        sat[k] = bool(ctl.saturated.any()) or bool(
            np.any(np.abs(cmds.effort[k]) >= ctl.torque_limit * (1 - 1e-12)))
    return cmds.stamp_ns[have], comp[have], sat[have]


def answered(state_rows, cmd_rows, since: float = 0.0) -> tuple[float, int, int]:
    """How the states received after ``since`` (monotonic s) were answered by commands:
    (fraction answered, longest run of consecutive unanswered states, states).

    Counted by stamp, so it measures the controller, not when this process got to read.
    """
    _, states = decode_states([r for r in state_rows if r[0] >= since * 1e9])
    _, cmds = decode_states(cmd_rows)
    stamps = np.unique(states.stamp_ns)
    if len(stamps) > 1:
        stamps = stamps[:-1]  # the last one may still be on its way
    ok = np.isin(stamps, cmds.stamp_ns)
    longest, run = 0, 0
    for flag in ok.tolist():
        run = 0 if flag else run + 1
        longest = max(longest, run)
    return float(ok.mean()), longest, int(len(stamps))
