"""Drive the real ROS 2 command line (``colcon``, ``ros2 run/launch/param/...``) from tests.

Commands run in ``bash`` with the harness's ``ros2-env.sh`` sourced (or the ``ros2`` on
PATH), then the test workspace's ``install/setup.bash``, on the test's own ROS domain with
localhost discovery, and without the project venv's ``PYTHONPATH``: the package is imported
from the colcon install, as a ROS user would have it. `Ros2Cli.start` puts each long-running
command in a session of its own, so a test can signal the whole process group the way a
terminal's Ctrl-C does; `Ros2Cli.close` ends every group it started.
"""
from __future__ import annotations

import os
from pathlib import Path
import shlex
import shutil
import signal
import subprocess
import time

from rosproc import REPO_ROOT, allocate_domain_id

#: Environment variable naming the harness's ros2-env.sh.
ENV_VAR = 'BACKHOE_ROS2_ENV'

# the project's own interpreter settings must not leak into the ROS user's shell
_DROP = ('PYTHONPATH', 'AMENT_PREFIX_PATH', 'VIRTUAL_ENV', 'PYTHONHOME', 'COLCON_PREFIX_PATH',
         'PYTEST_XDIST_WORKER', 'PYTEST_CURRENT_TEST', 'ROS_DOMAIN_ID')


def find_ros2_env() -> tuple[Path | None, str | None]:
    """``(ros2-env.sh or None for PATH, skip reason or None)``."""
    value = os.environ.get(ENV_VAR)
    if value:
        path = Path(value)
        if path.is_file():
            return path, None
        return None, f'{ENV_VAR}={value}: no such file'
    if shutil.which('ros2') and shutil.which('colcon'):
        return None, None
    return None, (f'no ROS 2 command line: set {ENV_VAR} to the ros2-env.sh that '
                  'ros2-cli-harness.sh builds, or put ros2 and colcon on PATH')


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _DROP}
    venv_bin = str(REPO_ROOT / '.venv' / 'bin')
    env['PATH'] = os.pathsep.join(p for p in env.get('PATH', '').split(os.pathsep)
                                  if p and not p.startswith(venv_bin))
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


class Ros2Cli:
    """A colcon workspace holding this repository (``src/backhoe_dob``) and its shell.

    Parameters
    ----------
    env_script : Path or None
        ``ros2-env.sh`` to source, or None when ``ros2`` is on PATH.
    ws : Path
        Workspace directory.
    """

    def __init__(self, env_script: Path | None, ws: Path) -> None:
        self.env_script = env_script
        self.ws = Path(ws)
        self.domain_id: int | None = None
        self.cwd = self.ws
        self.started: list[tuple[subprocess.Popen, Path]] = []

    @property
    def install(self) -> Path:
        return self.ws / 'install' / 'backhoe_dob'

    @property
    def share(self) -> Path:
        return self.install / 'share' / 'backhoe_dob'

    def build(self) -> str:
        """``colcon build --packages-select backhoe_dob`` with the repository under src/."""
        src = self.ws / 'src'
        src.mkdir(parents=True, exist_ok=True)
        link = src / 'backhoe_dob'
        if not link.exists():
            link.symlink_to(REPO_ROOT)
        r = self.run('colcon build --packages-select backhoe_dob', timeout=600, setup=False)
        if r.returncode != 0:
            raise AssertionError(f'colcon build failed:\n{r.stdout[-3000:]}{r.stderr[-3000:]}')
        return r.stdout

    def for_test(self, cwd: Path) -> Ros2Cli:
        """The same workspace, on a fresh ROS domain, running commands from `cwd`, which
        looks like the workspace root (``src/`` and ``install/`` link to it)."""
        other = Ros2Cli(self.env_script, self.ws)
        other.domain_id = allocate_domain_id()
        other.cwd = Path(cwd)
        for name in ('src', 'install'):
            if not (other.cwd / name).exists():
                (other.cwd / name).symlink_to(self.ws / name)
        return other

    def script(self, command: str, *, setup: bool = True, replace: bool = False) -> str:
        """The bash script that runs `command` as a ROS user would type it (`replace`:
        ``exec`` it, so its pid is the script's)."""
        lines = ['set -e']
        if self.env_script is not None:
            lines.append(f'. {shlex.quote(str(self.env_script))}')
        if setup:
            lines.append(f'. {shlex.quote(str(self.ws / "install" / "setup.bash"))}')
        if self.domain_id is not None:
            lines.append(f'export ROS_DOMAIN_ID={self.domain_id}')
        lines.append('set +e')
        lines.append(f'exec {command}' if replace else command)
        return '\n'.join(lines)

    def run(self, command: str, *, timeout: float = 120.0, setup: bool = True,
            cwd: Path | None = None) -> subprocess.CompletedProcess:
        """Run `command` to the end; stdout and stderr as text."""
        return subprocess.run(['bash', '-c', self.script(command, setup=setup)],
                              cwd=str(cwd or self.cwd), env=_clean_env(), text=True,
                              capture_output=True, timeout=timeout)

    def start(self, command: str, name: str, *, cwd: Path | None = None) -> subprocess.Popen:
        """Start `command` in a session of its own (its pid is the group's id); output in
        ``<cwd>/<name>.log``."""
        log = Path(cwd or self.cwd) / f'{name}.log'
        with open(log, 'wb') as out:
            p = subprocess.Popen(['bash', '-c', self.script(command, replace=True)],
                                 cwd=str(cwd or self.cwd),
                                 env=_clean_env(), stdout=out, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
        self.started.append((p, log))
        return p

    def log(self, p: subprocess.Popen) -> str:
        """Output of a command started with `start`."""
        for proc, log in self.started:
            if proc is p:
                return log.read_text(errors='replace')
        raise KeyError(p)

    def wait_for_log(self, p: subprocess.Popen, text: str, timeout: float) -> bool:
        """Wait until `text` appears in the output of `p` (False on timeout or exit)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in self.log(p):
                return True
            if p.poll() is not None:
                return text in self.log(p)
            time.sleep(0.1)
        return False

    @staticmethod
    def signal_group(p: subprocess.Popen, sig: int = signal.SIGINT) -> None:
        """Send `sig` to the process group of `p`, as a terminal's Ctrl-C does."""
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass

    @staticmethod
    def group_alive(p: subprocess.Popen) -> list[int]:
        """Pids still in the process group (session) of `p`."""
        alive = []
        for entry in Path('/proc').iterdir():
            if not entry.name.isdigit():
                continue
            try:
                fields = (entry / 'stat').read_text().rsplit(')', 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == p.pid and fields[0] != 'Z':  # pgrp, not a zombie
                alive.append(int(entry.name))
        return alive

    def close(self, timeout: float = 10.0) -> None:
        """End every group started (SIGINT, then SIGKILL after `timeout`) and the ros2
        daemon that commands such as ``ros2 topic list`` start on this domain."""
        for p, _ in self.started:
            if self.group_alive(p):
                self.signal_group(p, signal.SIGINT)
        end = time.monotonic() + timeout
        for p, _ in self.started:
            while self.group_alive(p) and time.monotonic() < end:
                time.sleep(0.1)
            if self.group_alive(p):
                self.signal_group(p, signal.SIGKILL)
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                pass
        if self.domain_id is not None:
            self.run('ros2 daemon stop', timeout=60)

    def leftovers(self) -> list[str]:
        """Command lines of processes still running from this workspace's install."""
        mine = str(self.install)
        out = []
        for entry in Path('/proc').iterdir():
            if not entry.name.isdigit():
                continue
            try:
                cmd = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
                env = (entry / 'environ').read_bytes()
            except OSError:
                continue
            domain = f'ROS_DOMAIN_ID={self.domain_id}'.encode()
            if mine in cmd and domain in env.split(b'\0'):
                out.append(cmd)
        return out
