"""Fixtures of the ROS-user tests: the real ``ros2`` command line when it is there
(``ros_procs`` and ``ros_client`` come from ``test/conftest.py``).

The ``ros_cli`` tests need the ROS 2 CLI (ros2cli, launch, launch_ros). They look for it in
``BACKHOE_ROS2_ENV`` (the ``ros2-env.sh`` that ``ros2-cli-harness.sh`` writes), else for
``ros2`` and ``colcon`` on PATH, and skip with that reason when neither is there, so
``make test`` passes on a machine without it::

    BACKHOE_ROS2_ENV=/work/ros2cli-venv/ros2-env.sh .venv/bin/python -m pytest -m ros_cli
"""
from __future__ import annotations

from pathlib import Path
import sys

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from .ros2cli import Ros2Cli, find_ros2_env  # noqa: E402


@pytest.fixture(scope='session')
def ros2_workspace(tmp_path_factory):
    """A colcon workspace with this repository built into it by the real CLI (once)."""
    env_script, reason = find_ros2_env()
    if reason:
        pytest.skip(reason)
    cli = Ros2Cli(env_script, tmp_path_factory.mktemp('ros2_ws'))
    cli.build()
    return cli


@pytest.fixture
def ros2(ros2_workspace, tmp_path):
    """`Ros2Cli` on a fresh ROS domain, running from `tmp_path`; ends what it starts."""
    cli = ros2_workspace.for_test(tmp_path)
    try:
        yield cli
    finally:
        cli.close()
