"""Fixtures of the cross-host tests: a lab of network namespaces, skipped where not allowed.

The tests need root, iproute2 and a kernel that lets us create network namespaces, veth
pairs and a bridge (CI runs as root on such a machine); anywhere else every test here skips
with the reason.  Before the first lab, namespaces left by an earlier run that was killed
before its finalizers ran (its pid is gone) are removed.
"""
from __future__ import annotations

import pytest

from ..faults import ros_procs  # noqa: F401 - the fault suite's fixture, as it is
from . import netlab


@pytest.fixture(scope='session')
def netns_allowed():
    reason = netlab.unavailable()
    if reason:
        pytest.skip(reason)
    netlab.sweep_leftovers()
    return True


@pytest.fixture
def lab(netns_allowed):
    """Three hosts: ``machine`` (the backhoe's computer, 192.0.2.1), ``station`` (the
    operator station, .2) and ``logger`` (a third box for recorder and frontends, .3)."""
    with netlab.Lab(['machine', 'station', 'logger']) as network:
        yield network


@pytest.fixture
def net(lab, ros_procs):
    """A `NetGraph` on `lab`, SUBNET discovery.  It asks for `lab` before `ros_procs`, so the
    processes end (by pid) before the namespaces are deleted."""
    from . import NetGraph

    return NetGraph(lab, ros_procs, 'subnet')
