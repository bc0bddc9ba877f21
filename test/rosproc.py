"""Start ROS processes for integration tests and always end them.

Each test gets its own ROS domain id so concurrent tests never see each other's topics.
A pytest process (each pytest-xdist worker, each session in another worktree or terminal)
claims a block of BACKHOE_TEST_DOMAIN_SPAN (default 10) ids for as long as it lives (a lock
file per id in ``/tmp/backhoe_dob_test_domains``, held with flock, released when the process
ends however it ends), and its tests take the block's ids in turn:

    domain = first id of the claimed block + (per-process counter mod span)

The first block tried is BACKHOE_TEST_DOMAIN_BASE (default 40) + worker index * span, then
the next ones up to id 199 (200-232 are left for graphs started by hand).  A block is only
claimed when no live process on the machine runs on one of its ids (a session of an older
checkout, which does not lock, or a graph started by hand), and an id some other process
took meanwhile is skipped.  Without the claim every session's worker 0 used 40-49: two
suites run at once recorded each other's graphs (a 3 s `run --haptic` bag had 3060 states).

Processes run with ``ROS_DOMAIN_ID`` set to it, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
unbuffered Python output, and stdout/stderr captured to files. `ProcessSet` ends every process
it started (SIGTERM, then SIGKILL, by pid); the ``ros_procs`` fixture in
``test/nodes/conftest.py`` wraps it. `RosClient` is an in-test node on the same domain, in a
private rclpy context, to publish, wait for messages and set parameters.
"""
from __future__ import annotations

import fcntl
import itertools
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import time
from typing import Callable, Sequence

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DOMAIN_BASE = 40
DEFAULT_DOMAIN_SPAN = 10
MAX_DOMAIN_ID = 232  # Fast DDS's port arithmetic stops here
MAX_TEST_DOMAIN_ID = 199  # 200-232: graphs started by hand
LOCK_DIR = Path('/tmp/backhoe_dob_test_domains')
HANG = 60.0
"""Default deadline (s) of every wait on a condition: tests wait for counts, stamps and
lines, never for a wall-clock budget, so a deadline only bounds a hang and may be generous
(a shared 2-core machine under load is slow, not wrong)."""
#: The one timeout `RosClient.spin_for` waits with [s].  rclpy's executor keeps the callbacks
#: one wait made ready across ``spin_once`` calls only while the call's arguments stay the
#: same: a timeout that shrinks from call to call makes every call wait afresh and run the
#: first ready callback in creation order alone, so a subscription made early and always
#: ready (a fake driver's 1 kHz force commands) starved every later one (a test saw no
#: twist, segment or diagnostics for 3-20 s, then a burst).
SPIN_SLICE_S = 0.002

_counter = itertools.count()


def worker_index() -> int:
    """pytest-xdist worker number (``gw3`` -> 3), 0 without xdist."""
    match = re.search(r'(\d+)$', os.environ.get('PYTEST_XDIST_WORKER', ''))
    return int(match.group(1)) if match else 0


_block: tuple[int, int] | None = None  # (first id, span) this process claimed
_block_locks: list = []                 # its ids' lock files, open (locked) while we live


def domains_in_use(exclude_pids: set[int] | None = None) -> dict[int, int]:
    """``{ROS domain id: pid}`` of live processes whose environment sets ROS_DOMAIN_ID
    (others' graphs; in-process rclpy contexts are not seen)."""
    skip = (exclude_pids or set()) | {os.getpid()}
    out: dict[int, int] = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit() or int(entry) in skip:
            continue
        try:
            env = Path(f'/proc/{entry}/environ').read_bytes()
        except OSError:
            continue
        match = re.search(rb'(?:^|\0)ROS_DOMAIN_ID=(\d+)(?:\0|$)', env)
        if match:
            out.setdefault(int(match.group(1)), int(entry))
    return out


def _our_children() -> set[int]:
    """Pids of this process's descendants (our own graphs are not someone else's)."""
    parent: dict[int, int] = {}
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                stat = Path(f'/proc/{entry}/stat').read_text()
            except OSError:
                continue
            parent[int(entry)] = int(stat.rsplit(')', 1)[1].split()[1])
    ours, grew = {os.getpid()}, True
    while grew:
        more = {pid for pid, ppid in parent.items() if ppid in ours} - ours
        ours |= more
        grew = bool(more)
    return ours


def _claim_block(base: int, span: int) -> tuple[int, int]:
    """Lock every id of the first free block of ``span`` ids; keep the locks for our life."""
    lock_dir = LOCK_DIR  # not $TMPDIR: every session on the machine must see the same one
    lock_dir.mkdir(parents=True, exist_ok=True)
    first = base + worker_index() * span
    top = max(MAX_TEST_DOMAIN_ID, first + span - 1)
    if first < 0 or top > MAX_DOMAIN_ID:
        raise RuntimeError(f'ROS domain ids {first}..{top} out of range 0..{MAX_DOMAIN_ID}; '
                           'lower BACKHOE_TEST_DOMAIN_BASE or BACKHOE_TEST_DOMAIN_SPAN')
    busy = domains_in_use()
    for start in [first] + [b for b in range(base, top - span + 2, span) if b != first]:
        if any(start <= d < start + span for d in busy):
            continue
        held = []
        for domain in range(start, start + span):  # one lock per id: any base and span mix
            f = open(lock_dir / f'{domain}.lock', 'a')
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # another test process has it
                f.close()
                break
            held.append(f)
        if len(held) == span:
            _block_locks.extend(held)
            return start, span
        for f in held:
            f.close()
    raise RuntimeError(f'no free block of {span} ROS domain ids in {base}..{top}: each is '
                       f'claimed by another test process or in use ({sorted(busy)})')


def allocate_domain_id() -> int:
    """Next ROS domain id of the block this process claimed (see the module docstring)."""
    global _block
    if _block is None:
        base = int(os.environ.get('BACKHOE_TEST_DOMAIN_BASE', DEFAULT_DOMAIN_BASE))
        span = int(os.environ.get('BACKHOE_TEST_DOMAIN_SPAN', DEFAULT_DOMAIN_SPAN))
        _block = _claim_block(base, span)
    start, span = _block
    busy = domains_in_use(_our_children())
    for _ in range(span):
        domain = start + next(_counter) % span
        if domain not in busy:
            return domain
    return domain  # every id of our block in use by others: the counter's, as before


def node_pids(name: str, domain: int) -> list[int]:
    """Pids of the ``backhoe_dob.nodes.<name>`` processes on ROS domain ``domain`` (from
    /proc: their command line and environment)."""
    want = f'ROS_DOMAIN_ID={domain}'.encode()
    out = []
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes()
            env = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
        except OSError:
            continue
        if f'backhoe_dob.nodes.{name}'.encode() in cmd and want in env:
            out.append(int(pid))
    return out


def ros_env(domain_id: int, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process on `domain_id`, with the repository importable."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    paths = [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
    if str(REPO_ROOT) not in paths:
        env['PYTHONPATH'] = os.pathsep.join([str(REPO_ROOT), *paths])
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env.pop('PYTEST_XDIST_WORKER', None)
    if extra:
        env.update(extra)
    return env


class RosProcess:
    """One child process with its output in ``<log_dir>/<name>.out`` / ``.err``.

    Use `ProcessSet.start` rather than constructing it directly.
    """

    def __init__(self, cmd: Sequence[str], *, name: str, domain_id: int, log_dir: Path,
                 env: dict[str, str] | None = None, cwd: Path | None = None) -> None:
        self.cmd = [str(c) for c in cmd]
        self.name = name
        self.domain_id = domain_id
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path = log_dir / f'{name}.out'
        self.stderr_path = log_dir / f'{name}.err'
        with open(self.stdout_path, 'wb') as out, open(self.stderr_path, 'wb') as err:
            # own session: a Ctrl-C meant for pytest reaches the children only via cleanup
            self.popen = subprocess.Popen(
                self.cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                env=ros_env(domain_id, env), cwd=str(cwd or REPO_ROOT), start_new_session=True)
        self.pid = self.popen.pid

    @property
    def returncode(self) -> int | None:
        """Exit status, ``None`` while running (negative: killed by that signal)."""
        return self.popen.poll()

    def stdout(self) -> str:
        """Everything written to stdout so far."""
        return self.stdout_path.read_text(errors='replace')

    def stderr(self) -> str:
        """Everything written to stderr so far."""
        return self.stderr_path.read_text(errors='replace')

    def output(self) -> str:
        """Both streams, labelled: for assertion messages."""
        return (f'--- {self.name} (pid {self.pid}, rc {self.returncode}) {" ".join(self.cmd)}\n'
                f'--- stdout\n{self.stdout()}--- stderr\n{self.stderr()}')

    def wait_for_line(self, pattern: str, *, timeout: float = HANG,
                      stream: str = 'stdout') -> re.Match:
        """Wait until a line matching the regular expression `pattern` appears.

        Parameters
        ----------
        pattern : str
            ``re.search`` pattern, matched line by line.
        timeout : float
            Seconds before giving up.
        stream : {'stdout', 'stderr', 'any'}
            Where to look.

        Returns
        -------
        re.Match
            The first match.

        Raises
        ------
        TimeoutError
            No such line in time, or the process exited without printing it; the message
            holds the process output.
        """
        regex = re.compile(pattern)
        paths = {'stdout': [self.stdout_path], 'stderr': [self.stderr_path],
                 'any': [self.stdout_path, self.stderr_path]}[stream]
        end = time.monotonic() + timeout
        while True:
            exited = self.returncode is not None
            for path in paths:
                for line in path.read_text(errors='replace').splitlines():
                    match = regex.search(line)
                    if match:
                        return match
            if exited:
                raise TimeoutError(f'{self.name} exited before printing /{pattern}/\n'
                                   f'{self.output()}')
            if time.monotonic() > end:
                raise TimeoutError(f'{self.name} printed no /{pattern}/ in {timeout} s\n'
                                   f'{self.output()}')
            time.sleep(0.02)

    def send_signal(self, sig: int) -> None:
        """Send `sig` to the process (by pid) if it is still running."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    def wait(self, timeout: float = HANG) -> int:
        """Wait for exit and return the status; ``subprocess.TimeoutExpired`` if it doesn't."""
        return self.popen.wait(timeout)

    def stop(self, *, timeout: float = 5.0) -> int:
        """SIGTERM, wait up to `timeout`, then SIGKILL; return the exit status."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                return self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
        return self.popen.wait(timeout)


class ProcessSet:
    """Processes of one test, all on one fresh ROS domain; `close` ends them all.

    Parameters
    ----------
    log_dir : pathlib.Path
        Where the output files go (the fixture passes ``tmp_path``).
    domain_id : int, optional
        Defaults to `allocate_domain_id`.
    """

    def __init__(self, log_dir: Path, domain_id: int | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.domain_id = allocate_domain_id() if domain_id is None else domain_id
        self.procs: list[RosProcess] = []

    def start(self, cmd: Sequence[str], *, name: str | None = None,
              env: dict[str, str] | None = None) -> RosProcess:
        """Start an executable: ``cmd`` is its argv."""
        name = name or f'{Path(str(cmd[0])).name}-{len(self.procs)}'
        proc = RosProcess(cmd, name=name, domain_id=self.domain_id, log_dir=self.log_dir,
                          env=env)
        self.procs.append(proc)
        return proc

    def start_module(self, module: str, *args: str, name: str | None = None,
                     env: dict[str, str] | None = None) -> RosProcess:
        """Start ``python -m module args...`` with this interpreter."""
        return self.start([sys.executable, '-m', module, *args],
                          name=name or f'{module.rsplit(".", 1)[-1]}-{len(self.procs)}', env=env)

    def start_script(self, script: str | Path, *args: str, name: str | None = None,
                     env: dict[str, str] | None = None) -> RosProcess:
        """Start ``python script args...`` with this interpreter."""
        return self.start([sys.executable, str(script), *args],
                          name=name or f'{Path(script).stem}-{len(self.procs)}', env=env)

    def output(self) -> str:
        """Output of every process, for assertion messages."""
        return '\n'.join(p.output() for p in self.procs)

    def close(self, timeout: float = 5.0) -> None:
        """End every process: SIGTERM to all, then SIGKILL to whoever is left."""
        for proc in self.procs:
            proc.send_signal(signal.SIGTERM)
        end = time.monotonic() + timeout
        for proc in self.procs:
            try:
                proc.popen.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.popen.kill()
                proc.popen.wait()

    def __enter__(self) -> ProcessSet:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RosClient:
    """A node in the test process on `domain_id`, with its own context and executor.

    Parameters
    ----------
    domain_id : int
        ROS domain of the processes under test.
    name : str
        Node name.

    Examples
    --------
    >>> with RosClient(ros_procs.domain_id) as client:
    ...     client.set_parameters('/controller', {'K0': 20.0})
    """

    def __init__(self, domain_id: int, name: str = 'test_client') -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_for(self, seconds: float) -> None:
        """Serve the node's callbacks for `seconds`."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=SPIN_SLICE_S)

    def spin_until(self, condition: Callable[[], bool], timeout: float = HANG) -> bool:
        """Serve callbacks until `condition()` is true; ``False`` on timeout."""
        end = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def wait_for_messages(self, msg_type, topic: str, count: int = 1, *, qos=10,
                          timeout: float = HANG, raw: bool = False) -> list:
        """Subscribe to `topic` and return the first `count` messages (fewer on timeout)."""
        got: list = []
        sub = self.node.create_subscription(msg_type, topic, got.append, qos, raw=raw)
        try:
            self.spin_until(lambda: len(got) >= count, timeout)
        finally:
            self.node.destroy_subscription(sub)
        return got[:count]

    def call(self, srv_type, service: str, request, *, timeout: float = HANG):
        """Call a service and return the response; ``TimeoutError`` if none comes."""
        client = self.node.create_client(srv_type, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f'service {service} not available in {timeout} s')
            future = client.call_async(request)
            # not spin_until_future_complete: its shrinking timeout starves the response
            # behind any always-ready subscription (SPIN_SLICE_S)
            if not self.spin_until(future.done, timeout):
                raise TimeoutError(f'no response from {service} in {timeout} s')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def set_parameters(self, node_name: str, values: dict, *, timeout: float = HANG) -> list:
        """Set parameters of `node_name` (e.g. ``'/plant'``) through its parameter service.

        Returns the ``rcl_interfaces/SetParametersResult`` list, one per value.
        """
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request()
        request.parameters = [Parameter(k, value=v).to_parameter_msg()
                              for k, v in values.items()]
        return list(self.call(SetParameters, f'{node_name}/set_parameters', request,
                              timeout=timeout).results)

    def get_parameters(self, node_name: str, names: Sequence[str], *,
                       timeout: float = HANG) -> list:
        """Get parameters of `node_name` as Python values, in `names` order."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        request = GetParameters.Request(names=list(names))
        response = self.call(GetParameters, f'{node_name}/get_parameters', request,
                             timeout=timeout)
        return [parameter_value_to_python(v) for v in response.values]

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> RosClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
