"""Fixtures for node tests: real processes on a per-test ROS domain (see ``test/rosproc.py``)."""
from __future__ import annotations

from pathlib import Path
import sys

import pytest

# test/ is not a package; make its helper modules importable from here
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosproc import ProcessSet, RosClient  # noqa: E402


@pytest.fixture
def ros_procs(tmp_path):
    """A `rosproc.ProcessSet` on a fresh ROS domain; every process is ended afterwards.

    Start processes with ``ros_procs.start_module('backhoe_dob.nodes.plant_node', ...)``,
    ``start_script(path, ...)`` or ``start(argv)``; their output is in ``tmp_path``.
    """
    procs = ProcessSet(tmp_path / 'ros_logs')
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture
def ros_client(ros_procs):
    """A `rosproc.RosClient` node in the test process, on ``ros_procs.domain_id``."""
    client = RosClient(ros_procs.domain_id)
    try:
        yield client
    finally:
        client.close()
