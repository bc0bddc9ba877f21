"""The sweep package is ROS-free like the core: it runs on Dask workers with no ROS."""
from __future__ import annotations

import pytest

from ..conftest import REPO_ROOT
from ..core.test_core_purity import imported_modules, is_ros

SOURCES = sorted((REPO_ROOT / 'backhoe_dob' / 'sweep').glob('*.py'))


@pytest.mark.parametrize('path', SOURCES, ids=lambda p: p.name)
def test_sweep_module_imports_no_ros_package(path):
    assert sorted(m for m in imported_modules(path) if is_ros(m)) == []


def test_the_sweep_package_has_its_modules():
    assert {p.stem for p in SOURCES} >= {'spec', 'sampling', 'worker', 'engine', 'store',
                                         'report', 'driver', 'tuning'}
