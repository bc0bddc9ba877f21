"""The core stays ROS-free: no rclpy and no message packages, by source and at import."""
from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ..conftest import REPO_ROOT

CORE = REPO_ROOT / 'backhoe_dob' / 'core'
SOURCES = sorted(CORE.rglob('*.py'))


def is_ros(module: str) -> bool:
    top = module.split('.')[0]
    return (top in ('rclpy', 'rosidl_runtime_py', 'rosbag2_py', 'launch', 'launch_ros')
            or top.endswith('_msgs') or top.endswith('_srvs'))


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
        elif (isinstance(node, ast.Call) and getattr(node.func, 'attr', '') == 'import_module'
              and node.args and isinstance(node.args[0], ast.Constant)):
            out.add(str(node.args[0].value))
    return out


def test_is_ros_recognises_what_it_must():
    assert is_ros('rclpy.node') and is_ros('sensor_msgs.msg') and is_ros('std_srvs.srv')
    assert not is_ros('numpy') and not is_ros('pinocchio')
    assert any(is_ros(m) for m in imported_modules(REPO_ROOT / 'backhoe_dob' / 'nodes' /
                                                   'plant_node.py'))


@pytest.mark.parametrize('path', SOURCES, ids=lambda p: str(p.relative_to(CORE)))
def test_core_module_source_imports_no_ros_package(path):
    ros = sorted(m for m in imported_modules(path) if is_ros(m))
    assert ros == [], f'{path.name} imports {ros}'


def test_importing_the_whole_core_loads_no_ros_package():
    modules = ['.'.join(('backhoe_dob', 'core', *p.relative_to(CORE).with_suffix('').parts))
               for p in SOURCES if p.stem != '__init__']
    code = (
        'import importlib, json, sys\n'
        f'for name in {modules!r}:\n'
        '    try:\n'
        '        importlib.import_module(name)\n'
        '    except ModuleNotFoundError as exc:  # an optional engine that is not installed\n'
        '        if exc.name == name: raise\n'
        'print(json.dumps(sorted(sys.modules)))\n')
    # rclpy and the message packages are installed here, so an import would succeed and
    # show up in sys.modules
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(
        [str(REPO_ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p])}
    out = subprocess.run([sys.executable, '-c', code], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    loaded = json.loads(out.stdout.splitlines()[-1])
    assert 'backhoe_dob.core.sim.simulator' in loaded
    assert sorted(m for m in loaded if is_ros(m)) == []
