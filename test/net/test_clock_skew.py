"""Hosts whose clocks disagree: the loop does not care, the logs say whose clock they use.

Network namespaces share the kernel's clock, so the skew is put into the processes: every
process on ``station`` runs with its wall clock (``CLOCK_REALTIME``, what ROS time, rcutils
log stamps and Fast DDS source timestamps read) one hour ahead, and the recorder on
``logger`` 90 s behind, by ``LD_PRELOAD`` of the libfaketime shipped with the
``libfaketime`` package; ``CLOCK_MONOTONIC`` is left alone, as on real hosts (each has its
own, and nothing compares them across hosts).

The lockstep loop is stamped with the plant's sim time only, so the split run still equals
offline bit for bit; the bag's log times are the logger's clock (90 s behind), and the
station's log lines carry its own (an hour ahead): ``docs/deployment.md`` says what that
means for a user.
"""
from __future__ import annotations

from pathlib import Path
import re
import time

import pytest

from . import NetGraph, assert_equals_offline, run_lockstep

pytestmark = pytest.mark.ros

DURATION = 1.0
STATION_SKEW_S = 3600.0
LOGGER_SKEW_S = -90.0


def faketime_env(offset_s: float) -> dict[str, str]:
    """Environment that shifts a process's wall clock by `offset_s` (monotonic untouched)."""
    libfaketime = pytest.importorskip('libfaketime', reason='libfaketime (requirements-dev)')
    lib = Path(libfaketime.__file__).parent / 'vendor' / 'libfaketime' / 'src' / \
        'libfaketime.so.1'
    if not lib.is_file():
        pytest.skip(f'libfaketime ships no {lib.name} here')
    return {'LD_PRELOAD': str(lib), 'FAKETIME': f'{offset_s:+.0f}', 'FAKETIME_NO_CACHE': '1',
            'FAKETIME_DONT_FAKE_MONOTONIC': '1', 'DONT_FAKE_MONOTONIC': '1'}


def test_skewed_host_clocks_leave_lockstep_bit_for_bit_and_show_in_log_times(
        lab, ros_procs, tmp_path):
    from backhoe_dob.bag.reader import open_bag

    net = NetGraph(lab, ros_procs, env={'station': faketime_env(STATION_SKEW_S),
                                        'logger': faketime_env(LOGGER_SKEW_S)})
    start_ns = time.time_ns()
    bag, _, _ = run_lockstep(net, tmp_path, DURATION)
    end_ns = time.time_ns()
    assert_equals_offline(bag, DURATION)
    # the recorder's log times are the logger's clock ...
    with open_bag(bag) as b:
        logs = [log for _, _, log, _ in b.messages('joint_states')]
    assert start_ns + LOGGER_SKEW_S * 1e9 <= min(logs) <= max(logs) \
        <= end_ns + LOGGER_SKEW_S * 1e9, (min(logs) - start_ns) * 1e-9
    # ... and the station's nodes log with theirs (rcutils stamps, [INFO] [sec.nsec])
    ctl = next(p for p in ros_procs.procs if p.name == 'controller_node@station')
    stamps = [float(s) for s in re.findall(r'\[INFO\] \[(\d+\.\d+)\]', ctl.stderr())]
    assert stamps, ctl.output()
    assert start_ns * 1e-9 + STATION_SKEW_S - 5 <= stamps[0] <= end_ns * 1e-9 + STATION_SKEW_S
