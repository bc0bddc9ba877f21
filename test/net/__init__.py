"""Across machines (issue 16): the suite split over network namespaces on veth links.

Shared helpers of ``test/net/test_*.py`` (fixtures in ``conftest.py``):

- `netlab.Lab`: hosts in network namespaces on one switch, addresses from 192.0.2.0/24;
- `NetGraph`: processes started in those hosts (``ip netns exec``, same pid), all on one
  test ROS domain, every one ended by `rosproc.ProcessSet`; the discovery settings a user
  would set on two real hosts (`discovery_env`);
- `hostrec.py`: a recorder on a host that starts the plant once it is matched.

Every process in the lab gets ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: namespaces share this
machine's ``/dev/shm``, and Fast DDS would otherwise also try its shared-memory transport
between them (it announces the same host), a path two real machines do not have.  With UDP
only, every message crosses the veth links, which the tests check on the kernel's packet
counters.
"""
from __future__ import annotations

from pathlib import Path
import re
import sys
from typing import Sequence

TEST_DIR = Path(__file__).resolve().parents[1]
if str(TEST_DIR) not in sys.path:
    sys.path.insert(0, str(TEST_DIR))

from rosproc import REPO_ROOT, ProcessSet, RosProcess  # noqa: E402

from . import netlab  # noqa: E402

HOSTREC = Path(__file__).with_name('hostrec.py')
#: The Fast DDS profile docs/deployment.md recommends across hosts (20 ms heartbeats).
PROFILE = REPO_ROOT / 'config' / 'fastdds_across_hosts.xml'
NAMES = ['boom', 'stick', 'bucket']
DT = 0.001
STATION = ('trajectory_node', 'controller_node', 'observer_node')
RECORDED = ('joint_states', 'effort_command', 'reference_trajectory', 'disturbance_estimate',
            'disturbance_true', 'bucket_wrench_estimate', 'bucket_wrench_true', 'clock',
            'diagnostics')
#: What the recorder must be matched with before the plant may start (as backhoe-dob run).
NEEDED = ('joint_states', 'effort_command', 'reference_trajectory', 'disturbance_estimate',
          'disturbance_true', 'bucket_wrench_true')
LOOP_TOPICS = ('joint_states', 'effort_command', 'disturbance_estimate', 'disturbance_true')


def discovery_env(lab: netlab.Lab, host: str, mode: str, profile: bool = True
                  ) -> dict[str, str]:
    """Environment of a process on `host` for discovery `mode`:

    ``subnet``: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (multicast on the link);
    ``static``: ``LOCALHOST`` plus ``ROS_STATIC_PEERS`` = every other host's address (unicast
    only, no multicast leaves the host).

    With `profile`, Fast DDS loads `PROFILE` (short heartbeats, see its comments).
    """
    env = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    if profile:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(PROFILE)
    if mode == 'subnet':
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
    elif mode == 'static':
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env['ROS_STATIC_PEERS'] = lab.peers(*(h for h in lab.hosts if h != host))
    else:
        raise ValueError(f'discovery mode {mode!r}')
    return env


class Recording:
    """A running `hostrec.py` process."""

    def __init__(self, proc: RosProcess, bag: Path) -> None:
        self.proc, self.bag = proc, bag

    def _last(self, prefix: str) -> dict[str, int]:
        """The newest whole line starting with `prefix`, as ``{key: int}``.  A line the
        recorder is still writing is not read: a fresh clone's suite once caught one half
        written (``stamps joint_sta``) and failed on it."""
        text = self.proc.stdout()
        whole = text.splitlines()
        if whole and not text.endswith('\n'):
            whole.pop()
        lines = [ln for ln in whole if ln.startswith(prefix)]
        if not lines:
            return {}
        return {k: int(v) for k, v in (kv.split('=') for kv in lines[-1].split()[1:])}

    def counts(self) -> dict[str, int]:
        """Messages recorded per topic, as last printed."""
        return self._last('counts ')

    def stamps(self) -> dict[str, int]:
        """Newest header stamp recorded per topic [ns], as last printed."""
        return self._last('stamps ')

    def wait_stamps(self, topics: Sequence[str], stamp_ns: int, timeout: float = 60.0) -> None:
        """Until every topic of `topics` has a message stamped `stamp_ns` or later."""
        import time

        end = time.monotonic() + timeout
        while not all(self.stamps().get(t, -1) >= stamp_ns for t in topics):
            if self.proc.returncode is not None or time.monotonic() > end:
                raise AssertionError(f'recorder did not reach stamp {stamp_ns} on {topics} '
                                     f'in {timeout} s: {self.stamps()}\n{self.proc.output()}')
            time.sleep(0.05)

    def close(self, timeout: float = 20.0) -> int:
        """SIGINT, wait for the bag to be closed; the number of messages written."""
        import signal

        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout)
        m = re.search(r'closed (\d+)', self.proc.stdout())
        assert m, self.proc.output()
        return int(m.group(1))


class NetGraph:
    """Processes of one test spread over the hosts of a `netlab.Lab`, on one ROS domain.

    Parameters
    ----------
    lab : netlab.Lab
    procs : rosproc.ProcessSet
        Starts and ends the processes (its domain id is the test's).
    discovery : {'subnet', 'static'}
    profile : bool
        Load the Fast DDS profile of `PROFILE` on every host.
    env : dict, optional
        More environment per host name.
    """

    def __init__(self, lab: netlab.Lab, procs: ProcessSet, discovery: str = 'subnet',
                 profile: bool = True, env: dict[str, dict[str, str]] | None = None) -> None:
        self.lab, self.procs, self.discovery, self.profile = lab, procs, discovery, profile
        self.extra_env = env or {}

    def env(self, host: str) -> dict[str, str]:
        return {**discovery_env(self.lab, host, self.discovery, self.profile),
                **self.extra_env.get(host, {})}

    def start(self, host: str, argv: Sequence[str], name: str,
              prefix: Sequence[str] = ()) -> RosProcess:
        """Start ``argv`` on `host` (optionally behind a wrapper `prefix`, e.g. ``unshare``)."""
        return self.procs.start([*self.lab[host].exec_prefix(), *prefix, *argv], name=name,
                                env=self.env(host))

    def start_node(self, host: str, node: str, *ros_args: str, params_file: Path | None = None,
                   prefix: Sequence[str] = ()) -> RosProcess:
        """A suite node (``python -m backhoe_dob.nodes.<node>``) on `host`."""
        argv = [sys.executable, '-m', f'backhoe_dob.nodes.{node}', '--ros-args']
        if params_file is not None:
            argv += ['--params-file', str(params_file)]
        return self.start(host, [*argv, *ros_args], name=f'{node}@{host}', prefix=prefix)

    def start_recorder(self, host: str, bag: Path, topics: Sequence[str], *,
                       need: Sequence[str] | None = None, gate: bool = False,
                       timeout: float = 60.0) -> Recording:
        """`hostrec.py` on `host`; returns once it says it is matched (and opened the gate)."""
        argv = [sys.executable, str(HOSTREC), str(bag), '--topics', *topics,
                '--timeout', str(timeout)]
        if need is not None:
            argv += ['--need', *need]
        if gate:
            argv.append('--gate')
        proc = self.start(host, argv, name=f'recorder@{host}')
        proc.wait_for_line('gate open' if gate else 'matched', timeout=timeout + 10)
        return Recording(proc, bag)


def params_file(tmp_path: Path, duration: float, **overrides) -> Path:
    """One parameter file for every node, as ``backhoe-dob run`` writes it, with the plant
    held at t = 0 until the recorder opens its start gate.  The plant stays up after its
    last step (the test ends it once the recorder has everything): a process that exits
    takes its writers' unacknowledged messages with it, and a recorder across a link lags."""
    import yaml

    from backhoe_dob.commands.run import params_yaml
    from backhoe_dob.core.config import load_config

    cfg = load_config(overrides={'duration': duration, **overrides}).replace(
        exit_when_done=False, start_gate=True)
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(params_yaml(cfg), sort_keys=False))
    return path


def run_lockstep(net: NetGraph, tmp_path: Path, duration: float, *, during=None,
                 station_prefix: Sequence[str] = (), **overrides) -> tuple[Path, dict, dict]:
    """The split lockstep graph once: plant on ``machine``, `STATION` nodes on ``station``,
    the recorder on ``logger``.  ``during(recording)`` runs once the plant has started.

    Returns the bag and each host's packet counters before and after.
    """
    lab = net.lab
    params = params_file(tmp_path, duration, **overrides)
    before = {h: lab[h].counters() for h in lab.hosts}
    for node in STATION:
        net.start_node('station', node, params_file=params, prefix=station_prefix)
    plant = net.start_node('machine', 'plant_node', params_file=params)
    rec = net.start_recorder('logger', tmp_path / 'bag', RECORDED, need=NEEDED, gate=True)
    if during is not None:
        during(rec)
    steps = round(duration / DT)
    rec.wait_stamps(LOOP_TOPICS, (steps - 1) * round(DT * 1e9), timeout=120 + 30 * duration)
    assert plant.returncode is None, net.procs.output()
    rec.close()
    after = {h: lab[h].counters() for h in lab.hosts}
    return tmp_path / 'bag', before, after


def assert_equals_offline(bag: Path, duration: float, **overrides) -> None:
    """The recorded run equals ``simulate`` of the same configuration, bit for bit."""
    import numpy as np

    from backhoe_dob.analysis import load_run
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate

    ros = load_run(bag)
    off = simulate(load_config(overrides={'duration': duration, **overrides}))
    assert len(ros.t) == len(off.t) == round(duration / DT), (len(ros.t), len(off.t))
    np.testing.assert_array_equal(ros.t, off.t)
    for name in ('q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)
    # q_d of a bag is the recorded plan re-sampled by the analysis (vectorized numpy), not
    # the controller's own evaluation: equal to rounding on q_d's scale
    from ..tolerance import assert_close_on_scale

    assert_close_on_scale(ros.q_d, off.q_d, rel=1e-14, err_msg='q_d')


__all__ = ['DT', 'LOOP_TOPICS', 'NEEDED', 'PROFILE', 'RECORDED', 'STATION',
           'assert_equals_offline', 'params_file', 'run_lockstep',
           'NAMES', 'NetGraph', 'REPO_ROOT', 'Recording', 'discovery_env', 'netlab']
