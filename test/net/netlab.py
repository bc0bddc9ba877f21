"""Network namespaces as the project's own test hosts, joined by veth links through a switch.

A `Lab` is a small network on this machine: one namespace per host (``<tag>-<host>``), each
with one veth interface ``eth0`` and an address from 192.0.2.0/24 (TEST-NET-1, RFC 5737,
documentation only), all plugged into a Linux bridge in a switch namespace (``<tag>-sw``;
its ports are ``p-<host>``).  Nothing is created in the root namespace and nothing leaves
the lab: the hosts have no other interface and no route but their own subnet.

Names carry ``bdn-<pid>-<n>``, so a run never collides with another one; `sweep_leftovers`
removes the namespaces of earlier runs whose process is gone (killed before its finalizers
ran).  `Lab.close` ends every process started in the lab by its pid, then deletes every
namespace (which removes their links).

Faults the kernel here offers (it has no ``netem``, no tc actions, no nftables/iptables;
found by trying, see ``docs/deployment.md``): a link taken down at the switch port, as if its
cable were pulled, or blacked out by a zero-length ``pfifo`` queue on both ends (`Lab.cut` /
`Lab.restore`), and a token-bucket rate limit (``tbf``) on a port, a slow link whose queue
delays and, when full, drops.  Delay, loss and reordering of
single packets come from the `wire` module, a user-space link between tap devices.
"""
from __future__ import annotations

import itertools
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import time
from typing import Sequence

PREFIX = 'bdn'
NETWORK = '192.0.2'  # TEST-NET-1: documentation addresses, never routed
_counter = itertools.count()
WIRE = Path(__file__).with_name('wire.py')
_NAME = re.compile(rf'^{PREFIX}-(\d+)-\d+-')


def ip(*args: str, check: bool = True, netns: str | None = None) -> subprocess.CompletedProcess:
    """Run ``ip [-n netns] args``; `RuntimeError` with its stderr if it fails and `check`."""
    cmd = ['ip', *(('-n', netns) if netns else ()), *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    if check and r.returncode != 0:
        raise RuntimeError(f'{" ".join(cmd)}: {r.stderr.strip() or r.returncode}')
    return r


def _tc(netns: str, *args: str) -> None:
    r = subprocess.run(['tc', '-n', netns, *args], capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        raise RuntimeError(f'tc -n {netns} {" ".join(args)}: {r.stderr.strip()}')


def unavailable() -> str | None:
    """Why network namespaces cannot be used here (a skip reason), or None if they can."""
    if not sys.platform.startswith('linux'):
        return 'network namespaces need Linux'
    if os.geteuid() != 0:
        return 'network namespaces need root (ip netns add); run as root, as CI does'
    if shutil.which('ip') is None:
        return 'iproute2 (the ip command) is not installed'
    probe = f'{PREFIX}-{os.getpid()}-probe'
    r = ip('netns', 'add', probe, check=False)
    if r.returncode != 0:
        return f'ip netns add refused: {r.stderr.strip()}'
    try:
        r = ip('link', 'add', 'eth0', 'type', 'veth', 'peer', 'name', 'eth1', netns=probe,
               check=False)
        if r.returncode != 0:
            return f'veth links refused: {r.stderr.strip()}'
        r = ip('link', 'add', 'br0', 'type', 'bridge', netns=probe, check=False)
        if r.returncode != 0:
            return f'bridges refused: {r.stderr.strip()}'
    finally:
        ip('netns', 'del', probe, check=False)
    return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def namespaces() -> list[str]:
    """Names of every network namespace (``ip netns list``)."""
    r = ip('netns', 'list', check=False)
    return [line.split()[0] for line in r.stdout.splitlines() if line.strip()]


def sweep_leftovers() -> list[str]:
    """Delete the lab namespaces of earlier runs whose pytest (or bench) process is gone,
    after ending the processes still inside them (by pid).  Returns the names removed."""
    removed = []
    for name in namespaces():
        m = _NAME.match(name)
        if not m or _alive(int(m.group(1))):
            continue
        _kill_inside(name)
        ip('netns', 'del', name, check=False)
        removed.append(name)
    return removed


def _kill_inside(ns: str) -> None:
    """SIGKILL the processes still running in namespace `ns` (each by its pid)."""
    r = ip('netns', 'pids', ns, check=False)
    for pid in (int(p) for p in r.stdout.split() if p.isdigit()):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


class Host:
    """One namespace of a `Lab`: its name, address and the command prefix to run in it."""

    def __init__(self, lab: 'Lab', name: str, index: int) -> None:
        self.lab = lab
        self.name = name
        self.ns = f'{lab.tag}-{name}'
        self.addr = f'{NETWORK}.{index}'
        self.port = f'p-{name}'[:15]  # its port on the switch

    def exec_prefix(self) -> list[str]:
        """Prepend to an argv to run it in this host (``ip netns exec`` execs, same pid)."""
        return ['ip', 'netns', 'exec', self.ns]

    def run(self, *argv: str, timeout: float = 30) -> subprocess.CompletedProcess:
        """Run a short command in this host and return its result."""
        return subprocess.run([*self.exec_prefix(), *argv], capture_output=True, text=True,
                              timeout=timeout)

    def counters(self) -> dict[str, int]:
        """Packets and bytes through its interface, as the kernel counts them."""
        base = Path('/sys/class/net/eth0/statistics')  # read inside the namespace
        r = self.run('sh', '-c', f'cd {base} && grep . rx_packets tx_packets rx_bytes '
                     'tx_bytes tx_dropped rx_dropped')
        out = {}
        for line in r.stdout.split():
            key, _, value = line.partition(':')
            out[key] = int(value)
        return out

    def __repr__(self) -> str:
        return f'Host({self.name!r}, {self.addr}, ns={self.ns})'


class WireLink:
    """A host's link through ``wire.py``: two taps and the process between them.

    `set` changes delay, jitter, loss and reordering at run time, `cut`/`restore` drop
    everything but ARP, `counts` reads its frame counters.  `close` ends the process (by
    pid), which removes both taps.
    """

    def __init__(self, host_ns: str, host_if: str, switch_ns: str, switch_if: str,
                 seed: int = 1) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(WIRE), host_ns, host_if, switch_ns, switch_if,
             '--seed', str(seed)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1)
        line = self.proc.stdout.readline()
        if line.strip() != 'wire ready':
            rest = self.proc.communicate(timeout=10)[0] if self.proc.poll() is not None else ''
            self.close()
            raise RuntimeError(f'wire.py did not start: {line}{rest}')

    def _say(self, line: str, expect: str) -> str:
        self.proc.stdin.write(line + '\n')
        self.proc.stdin.flush()
        while True:
            out = self.proc.stdout.readline()
            if not out:
                raise RuntimeError(f'wire.py exited (rc {self.proc.poll()})')
            if out.startswith(expect):
                return out.strip()

    def set(self, **settings: float) -> None:
        """``delay_ms``, ``jitter_ms``, ``loss``, ``reorder``, ``reorder_ms``."""
        self._say('set ' + ' '.join(f'{k}={v}' for k, v in settings.items()), 'ok set')

    def cut(self) -> None:
        self._say('cut', 'ok cut')

    def restore(self) -> None:
        self._say('restore', 'ok restore')

    def counts(self) -> dict[str, int]:
        line = self._say('counts', 'counts ')
        return {k: int(v) for k, v in (kv.split('=') for kv in line.split()[1:])}

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()  # EOF: it exits
                self.proc.wait(5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
        self.proc.wait()
        self.proc.stdout.close()


class Lab:
    """Hosts in network namespaces on one switch; `close` (or the context manager) removes
    everything.

    Parameters
    ----------
    hosts : sequence of str
        Host names (short: ``p-<name>`` must fit 15 characters); addresses 192.0.2.1, .2, ...
        in this order.
    wired : sequence of str
        Hosts whose link is a `WireLink` (tap devices and ``wire.py`` in between, for delay,
        loss and reordering) instead of a veth pair.
    """

    def __init__(self, hosts: Sequence[str], wired: Sequence[str] = ()) -> None:
        self.tag = f'{PREFIX}-{os.getpid()}-{next(_counter)}'
        self.switch = f'{self.tag}-sw'
        self.hosts: dict[str, Host] = {}
        self.wires: dict[str, WireLink] = {}
        self._wired = set(wired)
        self._cuts: dict[str, str] = {}
        self._created: list[str] = []
        try:
            self._add_ns(self.switch)
            ip('link', 'add', 'br0', 'type', 'bridge', netns=self.switch)
            # forward at once: no STP listening/learning delay on the ports
            ip('link', 'set', 'br0', 'type', 'bridge', 'stp_state', '0', 'forward_delay', '0',
               netns=self.switch)
            ip('link', 'set', 'br0', 'up', netns=self.switch)
            for i, name in enumerate(hosts, start=1):
                self._add_host(name, i)
        except BaseException:
            self.close()
            raise

    def _add_ns(self, ns: str) -> None:
        ip('netns', 'add', ns)
        self._created.append(ns)
        ip('link', 'set', 'lo', 'up', netns=ns)
        # IPv4 only: no IPv6 router solicitations or DAD on the links (if IPv6 is built in)
        subprocess.run(['ip', 'netns', 'exec', ns, 'sh', '-c',
                        'for f in /proc/sys/net/ipv6/conf/*/disable_ipv6; do '
                        'echo 1 > "$f"; done 2>/dev/null'], capture_output=True, timeout=30)

    def _add_host(self, name: str, index: int) -> None:
        host = Host(self, name, index)
        self._add_ns(host.ns)
        if name in self._wired:
            self.wires[name] = WireLink(host.ns, 'eth0', self.switch, host.port,
                                        seed=index)
        else:
            ip('link', 'add', 'eth0', 'netns', host.ns, 'type', 'veth', 'peer', 'name',
               host.port, 'netns', self.switch)
        ip('link', 'set', host.port, 'master', 'br0', netns=self.switch)
        ip('link', 'set', host.port, 'up', netns=self.switch)
        ip('addr', 'add', f'{host.addr}/24', 'dev', 'eth0', netns=host.ns)
        ip('link', 'set', 'eth0', 'up', netns=host.ns)
        # DDS discovery (SUBNET) sends to 239.255.0.1: route multicast out of eth0, the only
        # interface (there is no default route, so nothing else is reachable)
        ip('route', 'add', '224.0.0.0/4', 'dev', 'eth0', netns=host.ns)
        self.hosts[name] = host

    def __getitem__(self, name: str) -> Host:
        return self.hosts[name]

    def peers(self, *names: str) -> str:
        """``ROS_STATIC_PEERS`` value listing these hosts' addresses."""
        return ';'.join(self.hosts[n].addr for n in names)

    # -- faults ------------------------------------------------------------------------
    def cut(self, name: str, kind: str = 'carrier') -> None:
        """Cut the host's link.

        ``carrier``: take its switch port down, so the host's eth0 loses carrier as if its
        cable were pulled; after `restore` this kernel passes the first frame about 0.5 s
        later (measured with plain UDP: carrier and link-state handling, not DDS).
        ``blackout``: the link stays up but drops every frame both ways (a ``pfifo`` queue of
        length 0 on both ends); `restore` passes frames again at once.
        """
        host = self.hosts[name]
        if kind == 'carrier':
            ip('link', 'set', host.port, 'down', netns=self.switch)
        elif kind == 'blackout':
            _tc(self.switch, 'qdisc', 'replace', 'dev', host.port, 'root', 'pfifo', 'limit', '0')
            _tc(host.ns, 'qdisc', 'replace', 'dev', 'eth0', 'root', 'pfifo', 'limit', '0')
        else:
            raise ValueError(f'cut kind {kind!r}')
        self._cuts[name] = kind

    def restore(self, name: str) -> None:
        """Undo `cut`."""
        host = self.hosts[name]
        kind = self._cuts.pop(name, 'carrier')
        if kind == 'carrier':
            ip('link', 'set', host.port, 'up', netns=self.switch)
        else:
            _tc(self.switch, 'qdisc', 'del', 'dev', host.port, 'root')
            _tc(host.ns, 'qdisc', 'del', 'dev', 'eth0', 'root')

    def throttle(self, name: str, rate: str, burst: str = '4kb', latency: str = '20ms'
                 ) -> None:
        """Rate-limit what the switch sends to the host (``tc qdisc ... tbf``)."""
        _tc(self.switch, 'qdisc', 'replace', 'dev', self.hosts[name].port, 'root', 'tbf',
            'rate', rate, 'burst', burst, 'latency', latency)

    def port_drops(self, name: str) -> int:
        """Packets the switch port's queue dropped (tbf overflow)."""
        r = subprocess.run(['tc', '-n', self.switch, '-s', 'qdisc', 'show', 'dev',
                            self.hosts[name].port], capture_output=True, text=True, timeout=30)
        m = re.search(r'dropped (\d+)', r.stdout)
        return int(m.group(1)) if m else 0

    # -- teardown ----------------------------------------------------------------------
    def close(self) -> None:
        """End what still runs in the lab's namespaces (by pid), then delete them all."""
        for wire in self.wires.values():
            wire.close()
        self.wires.clear()
        for ns in reversed(self._created):
            _kill_inside(ns)
            r = ip('netns', 'del', ns, check=False)
            if r.returncode != 0 and ns in namespaces():
                time.sleep(0.2)
                ip('netns', 'del', ns, check=False)
        self._created.clear()

    def __enter__(self) -> 'Lab':
        return self

    def __exit__(self, *exc) -> None:
        self.close()
