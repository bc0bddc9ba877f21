"""Concurrent test sessions get disjoint ROS domain ids (test/rosproc.py allocate_domain_id).

Two suites run at once (two worktrees, two terminals) used to share worker 0's ids 40-49,
and a bag of one recorded the other's graph."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

TEST_DIR = Path(__file__).resolve().parent
CLAIM = ('import sys; sys.path.insert(0, sys.argv[1]); import rosproc; '
         'ids = [rosproc.allocate_domain_id() for _ in range(12)]; '
         'print(*ids, flush=True); sys.stdin.read()')


def _session(**env) -> tuple[subprocess.Popen, list[int]]:
    """A process that allocates 12 ids and keeps its claim until its stdin closes."""
    full = {**os.environ, 'BACKHOE_TEST_DOMAIN_BASE': '150', **env}
    full.pop('PYTEST_XDIST_WORKER', None)
    proc = subprocess.Popen([sys.executable, '-c', CLAIM, str(TEST_DIR)], env=full,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    return proc, [int(x) for x in proc.stdout.readline().split()]


def test_two_sessions_claim_disjoint_blocks_and_skip_ids_in_use():
    # a graph started by hand (or by a session that does not lock) on one id of 150-159
    squatter = subprocess.Popen([sys.executable, '-c', 'import sys; sys.stdin.read()'],
                                env={**os.environ, 'ROS_DOMAIN_ID': '155'},
                                stdin=subprocess.PIPE)
    a = b = None
    try:
        a, ids_a = _session()
        b, ids_b = _session()
        assert len(ids_a) == len(ids_b) == 12, (ids_a, ids_b)
        for ids in (ids_a, ids_b):
            block = set(ids)
            assert len(block) == 10 and max(block) - min(block) == 9  # one block, in turn
            assert ids[10:] == ids[:2]
            assert 155 not in block and 150 <= min(block) and max(block) <= 199
        assert not set(ids_a) & set(ids_b), (ids_a, ids_b)
    finally:
        for p in (a, b, squatter):
            if p is not None:
                p.stdin.close()
                p.wait(timeout=30)
    # the claims end with their processes: a new session gets a block again at once
    start = time.monotonic()
    c, ids_c = _session()
    c.stdin.close()
    c.wait(timeout=30)
    assert len(set(ids_c)) == 10 and time.monotonic() - start < 30
