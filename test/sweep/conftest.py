"""Helpers of the sweep tests: specs written to tmp_path, the CLI in and out of process."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ..conftest import REPO_ROOT


def cli_env() -> dict[str, str]:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(REPO_ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env['MPLBACKEND'] = 'Agg'
    return env


def cli(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    """``backhoe-dob ARGS`` as its own process (the real entry point)."""
    return subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=timeout, env=cli_env(),
                          **kw)


@pytest.fixture
def write_spec(tmp_path):
    """``write_spec(text, name='spec')``: a spec file in tmp_path (text dedented)."""
    def write(text: str, name: str = 'spec') -> Path:
        path = tmp_path / f'{name}.yaml'
        path.write_text(textwrap.dedent(text))
        return path
    return write
