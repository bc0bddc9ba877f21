"""The lab itself: hosts reach each other and nothing else, and nothing outlives a test."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from . import netlab


def test_hosts_have_only_their_link_and_reach_each_other(lab):
    for host in lab.hosts.values():
        links = host.run('ip', '-o', 'link', 'show').stdout
        assert sorted(line.split(':')[1].strip().split('@')[0]
                      for line in links.splitlines()) == ['eth0', 'lo']
        routes = host.run('ip', 'route', 'show').stdout.splitlines()
        # the own subnet and multicast on eth0: no default route, nothing else is reachable
        assert sorted(r.split()[0] for r in routes) == ['192.0.2.0/24', '224.0.0.0/4'], routes
    # a UDP datagram from machine to station, through the switch
    listen = ('import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); '
              's.bind(("0.0.0.0", 7)); s.settimeout(20); print(s.recvfrom(64)[0].decode())')
    rx = subprocess.Popen([*lab['station'].exec_prefix(), sys.executable, '-c', listen],
                          stdout=subprocess.PIPE, text=True)
    try:
        send = ('import socket, time\ns = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n'
                'for _ in range(100):\n    s.sendto(b"over the link", ("192.0.2.2", 7))\n'
                '    time.sleep(0.1)\n')
        tx = subprocess.Popen([*lab['machine'].exec_prefix(), sys.executable, '-c', send])
        out, _ = rx.communicate(timeout=30)
        assert out.strip() == 'over the link'
    finally:
        for p in (rx, tx):
            if p.poll() is None:
                p.kill()
            p.wait()


def test_cuts_take_the_carrier_or_every_frame_and_restore_undoes_them(lab):
    machine = lab['machine']
    assert 'LOWER_UP' in machine.run('ip', 'link', 'show', 'eth0').stdout
    lab.cut('machine')
    assert 'NO-CARRIER' in machine.run('ip', 'link', 'show', 'eth0').stdout
    lab.restore('machine')
    assert 'NO-CARRIER' not in machine.run('ip', 'link', 'show', 'eth0').stdout
    lab.cut('machine', 'blackout')
    assert 'pfifo' in machine.run('tc', 'qdisc', 'show', 'dev', 'eth0').stdout
    assert 'LOWER_UP' in machine.run('ip', 'link', 'show', 'eth0').stdout
    lab.restore('machine')
    assert 'pfifo' not in machine.run('tc', 'qdisc', 'show', 'dev', 'eth0').stdout


def test_close_ends_what_runs_inside_and_removes_every_namespace(netns_allowed):
    lab = netlab.Lab(['a', 'b'])
    names = [lab.switch] + [h.ns for h in lab.hosts.values()]
    assert set(names) <= set(netlab.namespaces())
    sleeper = subprocess.Popen([*lab['a'].exec_prefix(), 'sleep', '600'])
    lab.close()
    assert sleeper.wait(10) == -9
    assert not set(names) & set(netlab.namespaces())


def test_a_failed_set_up_leaves_nothing(netns_allowed):
    before = set(netlab.namespaces())
    with pytest.raises(RuntimeError):
        netlab.Lab(['a', 'b', 'a'])  # the second 'a' exists: ip netns add refuses it
    assert set(netlab.namespaces()) == before


def test_sweep_removes_leftovers_of_dead_runs_only(netns_allowed):
    dead = subprocess.Popen(['true'])
    dead.wait()
    stale = f'{netlab.PREFIX}-{dead.pid}-0-sw'
    ours = f'{netlab.PREFIX}-{os.getpid()}-999-sw'
    for ns in (stale, ours):
        netlab.ip('netns', 'add', ns)
    try:
        removed = netlab.sweep_leftovers()
        assert stale in removed and ours not in removed
        assert ours in netlab.namespaces() and stale not in netlab.namespaces()
    finally:
        for ns in (stale, ours):
            netlab.ip('netns', 'del', ns, check=False)


def test_unavailable_gives_the_reason_without_root(monkeypatch):
    monkeypatch.setattr(os, 'geteuid', lambda: 1000)
    assert 'root' in netlab.unavailable()
