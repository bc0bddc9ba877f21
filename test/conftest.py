"""Shared fixtures of the core and CLI tests.

Closed-loop runs are expensive (a full dig cycle is 8500 steps), so they are made once per
session through :func:`closed_loop` and shared by every test that reads them.
"""
from __future__ import annotations

from pathlib import Path
import sys
from typing import Any

import numpy as np
import pytest

from backhoe_dob.core.config import load_config
from backhoe_dob.core.model.backhoe import BackhoeModel
from backhoe_dob.core.sim.simulator import SimulationResult, simulate

REPO_ROOT = Path(__file__).resolve().parents[1]
# test/ is not a package for every subfolder; its helper modules (rosproc) import from here
sys.path.insert(0, str(Path(__file__).resolve().parent))
URDF = REPO_ROOT / 'config' / 'backhoe.urdf'

#: The 4-DOF chain (swing free) as configuration overrides.
FULL_CHAIN = {'locked_joints': [], 'joint_names': ['swing', 'boom', 'stick', 'bucket'],
              'kp': [900.0], 'kd': [60.0], 'k0': [150.0]}
#: A ground profile the bucket never reaches: no soil load at all.
NO_SOIL = {'soil.ground_x': [-1.0, 6.0], 'soil.ground_z': [-100.0, -100.0]}


@pytest.fixture(scope='session')
def urdf_path() -> Path:
    return URDF


@pytest.fixture(scope='session')
def planar_model() -> BackhoeModel:
    """The 3-DOF dig model (swing locked), true parameters."""
    return BackhoeModel(URDF)


@pytest.fixture(scope='session')
def full_model() -> BackhoeModel:
    """The 4-DOF arm (swing free), true parameters."""
    return BackhoeModel(URDF, locked_joints=())


@pytest.fixture(scope='session', params=['planar', 'full'])
def any_model(request, planar_model, full_model) -> BackhoeModel:
    """Each of the two chains in turn."""
    return planar_model if request.param == 'planar' else full_model


def random_states(model: BackhoeModel, count: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    """``count`` seeded (q, v, a) with q uniform within the joint limits."""
    rng = np.random.default_rng(seed)
    return [(rng.uniform(model.lower, model.upper), rng.normal(0.0, 1.0, model.nv),
             rng.normal(0.0, 2.0, model.nv)) for _ in range(count)]


_RUNS: dict[tuple, SimulationResult] = {}


def _key(preset: str | None, overrides: dict[str, Any]) -> tuple:
    return (preset, tuple(sorted((k, repr(v)) for k, v in overrides.items())))


@pytest.fixture(scope='session')
def closed_loop():
    """``closed_loop(preset, **overrides)``: the simulated run, computed once per session."""
    def run(preset: str | None = None, **overrides: Any) -> SimulationResult:
        key = _key(preset, overrides)
        if key not in _RUNS:
            _RUNS[key] = simulate(load_config(preset=preset, overrides=overrides))
        return _RUNS[key]
    return run


@pytest.fixture
def ros_procs(tmp_path):
    """A `rosproc.ProcessSet` on a fresh ROS domain; every process is ended afterwards.

    Start processes with ``ros_procs.start_module('backhoe_dob.nodes.plant_node', ...)``,
    ``start_script(path, ...)`` or ``start(argv)``; their output is in ``tmp_path``.
    """
    from rosproc import ProcessSet

    procs = ProcessSet(tmp_path / 'ros_logs')
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture
def ros_client(ros_procs):
    """A `rosproc.RosClient` node in the test process, on ``ros_procs.domain_id``."""
    from rosproc import RosClient

    client = RosClient(ros_procs.domain_id)
    try:
        yield client
    finally:
        client.close()


@pytest.fixture(params=['compiled', 'pinocchio'])
def both_kernels(request, monkeypatch):
    """Run a test once on the compiled kernels and once on the Pinocchio path (the core
    objects' default kernels switched for the test)."""
    from backhoe_dob.core.model import kernels

    monkeypatch.setattr(kernels, 'DEFAULT', request.param)
    return request.param
