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
NAMES = ['boom', 'stick', 'bucket']


def discovery_env(lab: netlab.Lab, host: str, mode: str) -> dict[str, str]:
    """Environment of a process on `host` for discovery `mode`:

    ``subnet``: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (multicast on the link);
    ``static``: ``LOCALHOST`` plus ``ROS_STATIC_PEERS`` = every other host's address (unicast
    only, no multicast leaves the host).
    """
    env = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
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

    def counts(self) -> dict[str, int]:
        """Messages recorded per topic, as last printed."""
        lines = [ln for ln in self.proc.stdout().splitlines() if ln.startswith('counts ')]
        if not lines:
            return {}
        return {k: int(v) for k, v in (kv.split('=') for kv in lines[-1].split()[1:])}

    def stamps(self) -> dict[str, int]:
        """Newest header stamp recorded per topic [ns], as last printed."""
        lines = [ln for ln in self.proc.stdout().splitlines() if ln.startswith('stamps ')]
        if not lines:
            return {}
        return {k: int(v) for k, v in (kv.split('=') for kv in lines[-1].split()[1:])}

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
    """

    def __init__(self, lab: netlab.Lab, procs: ProcessSet, discovery: str = 'subnet',
                 env: dict[str, dict[str, str]] | None = None) -> None:
        self.lab, self.procs, self.discovery = lab, procs, discovery
        self.extra_env = env or {}

    def env(self, host: str) -> dict[str, str]:
        return {**discovery_env(self.lab, host, self.discovery),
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


__all__ = ['NAMES', 'NetGraph', 'REPO_ROOT', 'Recording', 'discovery_env', 'netlab']
