"""``backhoe-dob run``: the four nodes as separate processes over DDS, recorded and measured.

Writes the resolved configuration (defaults, params file, preset, ``--set``) to one
parameter file that every node loads, starts plant, trajectory, controller and observer from
the installed executables (``lib/backhoe_dob/<node>`` of an ament prefix, else
``python -m backhoe_dob.nodes.<node>``), or all four in one process (``--composed``),
records their topics in-process into a bag, waits until the plant has simulated the run,
stops every process it started (SIGINT, then SIGKILL to their process group) and prints the
same table as ``simulate`` from the bag.

Nothing it starts outlives it: the nodes run in one process group of their own (so a
terminal's Ctrl-C reaches only ``run``, which stops them in order), and each asks the kernel
for a SIGTERM when ``run`` dies, even by SIGKILL (``ros_util.PARENT_ENV``). Its temporary
directory (parameter file, node logs, the bag unless ``--bag``) is removed on every exit
but a SIGKILL of ``run`` itself.

It gives up only when nothing progresses for ``--timeout`` wall seconds (a progress
watchdog: no new state; while starting, no topic matched and no CPU used by the nodes), so
a slow machine finishes, a hung graph does not wait forever.  A node other than the plant
that dies degrades the run rather than ending it (the observer: CTC alone, the
compensation faded out; the controller: the plant holds): it is started again, and what
degraded when is listed in the result
(``degraded`` in ``--json``), with the compensation fades and holds the nodes reported.
With ``--haptic`` it also starts ``haptic_bridge_node`` and records its outputs: the
operator's whole chain.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from ..core.config import NODES, PARAMS, SHARED, SuiteConfig
from ..core.control.cycle_start import NO_STATE_YET
from ..core.errors import BackhoeError
from ..core.metrics import format_table, metrics_json, run_metrics
from ..bag.options import bag_options, hydraulic_labels
from ..topics import ANALYSIS_TOPICS, HYDRAULIC_TOPICS, PAYLOAD_TOPICS, bare
from .common import (Progress, add_config_arguments, config_from_args, print_json,
                     refuse_unread, stop_processes)

GRAPH = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
COMPOSED = 'composed_node'  # the four in one process: executable of backhoe_dob.nodes.composed
RESTARTS = 3  # a node that dies more often than this ends the run
#: ``--haptic``: the bridge, and what it publishes (recorded, so the bag shows the feedback).
HAPTIC = ('haptic_bridge_node',)
HAPTIC_TOPICS = ['haptic/force_feedback', 'haptic/joint_feedback']
#: What run records unless ``record_topics`` says otherwise (it must keep ANALYSIS_TOPICS).
RUN_TOPICS = ('joint_states', 'effort_command', 'reference_trajectory', 'disturbance_estimate',
              'disturbance_true', 'bucket_wrench_estimate', 'bucket_wrench_true', 'clock',
              'diagnostics')


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument('--mode', choices=('lockstep', 'realtime'), help='timing mode '
                   '(default: the parameter file\'s, lockstep)')
    p.add_argument('--bag', metavar='DIR', help='keep the recorded bag in DIR')
    p.add_argument('--compression', choices=('none', 'lz4', 'zstd'),
                   help='MCAP chunk compression of the bag (default: the compression '
                        'parameter\'s, none, as rosbag2)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--timeout', type=float, default=60.0, metavar='S',
                   help='give up when nothing progresses for S wall seconds (default 60)')
    p.add_argument('--log-dir', metavar='DIR', help='keep each node\'s output in DIR')
    p.add_argument('--composed', action='store_true',
                   help='run the four nodes in one process (one executor) instead of four')
    p.add_argument('--managed', action='store_true',
                   help='start controller_node and observer_node unconfigured '
                        '(lifecycle: managed) and bring them up through their lifecycle '
                        'services: configure, then activate (observer first)')
    p.add_argument('--haptic', action='store_true',
                   help='also start haptic_bridge_node and record haptic/force_feedback and '
                        'haptic/joint_feedback (the operator\'s whole chain)')


def params_yaml(cfg: SuiteConfig) -> dict:
    """Every parameter of ``cfg`` in ROS parameter-file form, one block per node."""
    blocks: dict[str, dict] = {}
    for spec in PARAMS:
        if spec.name == 'preset':
            continue  # already applied into the values
        value = cfg.values[spec.name]
        if hasattr(value, 'tolist'):
            value = value.tolist()
        if isinstance(value, tuple):
            value = list(value)
        if spec.name == 'urdf_path':
            value = str(cfg.urdf_path)
        key = '/**' if spec.node == SHARED else spec.node
        blocks.setdefault(key, {})[spec.name] = value
    return {k: {'ros__parameters': v} for k, v in blocks.items()}


def node_command(name: str) -> list[str]:
    """How to start a node: the installed executable if there is one."""
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        exe = Path(prefix) / 'lib' / 'backhoe_dob' / name
        if prefix and exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    # through entry: a signal while the node imports ends it quietly
    module = 'composed' if name == COMPOSED else name
    return [sys.executable, '-m', 'backhoe_dob.nodes.entry', f'backhoe_dob.nodes.{module}']


def run_labels(cfg: SuiteConfig, source: str) -> dict[str, str]:
    """What a bag records about the run that made it (bag custom_data)."""
    labels = {'source': source, 'preset': cfg.preset, 'mode': cfg.mode, 'engine': cfg.engine,
              'use_dob': 'true' if cfg.use_dob else 'false', 'cycle': cfg.cycle}
    return labels | hydraulic_labels(cfg.values)


def pick_domain_id() -> int:
    """ROS_DOMAIN_ID of the environment, else one derived from our pid (1..100)."""
    env = os.environ.get('ROS_DOMAIN_ID')
    if env:
        return int(env)
    return 1 + os.getpid() % 100


class Graph:
    """The node processes of one run, in one process group; ends every one of them."""

    def __init__(self, params_file: Path, env: dict, log_dir: Path) -> None:
        from ..nodes.ros_util import PARENT_ENV
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.starts: dict[str, int] = {}
        self.params_file, self.log_dir = params_file, log_dir
        # each node asks for a SIGTERM when this process dies (ros_util.die_with_parent)
        self.env = dict(env, **{PARENT_ENV: str(os.getpid())})
        self.pgid = 0  # 0: the next node starts the group

    def start(self, name: str) -> None:
        n = self.starts.get(name, 0)
        log = self.log_dir / (f'{name}.log' if n == 0 else f'{name}.{n}.log')
        self.logs[name] = log
        self.starts[name] = n + 1
        from ..nodes.entry import START_IDLE_ENV
        with open(log, 'wb') as out:
            cmd = node_command(name) + ['--ros-args', '--params-file', str(self.params_file)]
            # a replacement starts up in SCHED_IDLE, behind the loop nodes still running
            # (BACKHOE_START_IDLE=0 in run's own environment: as any other start)
            idle = n > 0 and os.environ.get(START_IDLE_ENV) != '0'
            env = {k: v for k, v in self.env.items() if k != START_IDLE_ENV}
            if idle:
                env[START_IDLE_ENV] = '1'
            kw = dict(stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                      env=env)
            try:
                p = subprocess.Popen(cmd, process_group=self.pgid, **kw)
            except (PermissionError, ProcessLookupError, subprocess.SubprocessError):
                p = subprocess.Popen(cmd, process_group=0, **kw)  # the group had emptied
                self.pgid = p.pid
        self.procs[name] = p
        self.pgid = self.pgid or p.pid

    def cpu_seconds(self) -> float:
        """CPU time the node processes used so far (user + system, /proc) [s]."""
        total = 0
        for p in self.procs.values():
            try:
                with open(f'/proc/{p.pid}/stat') as f:
                    fields = f.read().rsplit(')', 1)[1].split()
                total += int(fields[11]) + int(fields[12])
            except (OSError, IndexError, ValueError):
                pass
        return total / os.sysconf('SC_CLK_TCK')

    def last_line(self, name: str) -> str:
        lines = self.logs[name].read_text(errors='replace').strip().splitlines()
        return lines[-1] if lines else 'no output'

    def exited(self, essential: tuple[str, ...]) -> tuple[str | None, list[tuple[str, int]]]:
        """(why the run cannot go on, or None; the other nodes that exited, with codes).

        An essential node (the plant, or the composed process) may only exit with 0, when
        its run is done; any other node that exits is the caller's to restart."""
        dead = []
        for name, p in self.procs.items():
            rc = p.poll()
            if rc is None:
                continue
            if name in essential:
                if rc != 0:
                    return f'{name} exited with code {rc}: {self.last_line(name)}', dead
            elif rc == 2 or self.starts[name] > RESTARTS:
                # exit 2 is a configuration error: starting it again would fail again
                return (f'{name} exited with code {rc} ({self.starts[name]} starts): '
                        f'{self.last_line(name)}'), dead
            else:
                dead.append((name, rc))
        return None, dead

    def stop(self, grace: float = 5.0) -> None:
        """SIGINT to every node, then SIGKILL to the group after `grace` seconds."""
        stop_processes(self.procs.values(), grace)
        if self.pgid:
            try:  # anything a node started and left behind
                os.killpg(self.pgid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def call_service(node, executor, srv_type, name: str, request, end: float, problem=None):
    """Call service `name` and spin until it answers; None when it is not offered or does
    not answer by `end` (time.monotonic()); BackhoeError as soon as ``problem()`` says
    what went wrong (a node that exited)."""
    client = node.create_client(srv_type, name)

    def spin_until(ready) -> bool:
        while not ready():
            executor.spin_once(0.05)
            if time.monotonic() > end:
                return False
            if problem is not None and problem():
                raise BackhoeError(problem())
        return True
    try:
        if not spin_until(client.service_is_ready):
            return None
        future = client.call_async(request)
        if not spin_until(future.done):
            return None
        return future.result()
    finally:
        node.destroy_client(client)


def open_start_gate(node, executor, timeout: float) -> None:
    """Set the plant's ``start_gate`` false through its parameter service."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    got = call_service(node, executor, SetParameters, 'plant_node/set_parameters',
                       SetParameters.Request(parameters=[
                           Parameter('start_gate', value=False).to_parameter_msg()]),
                       time.monotonic() + timeout)
    if got is None:
        raise BackhoeError('plant_node did not answer the start request on its parameter '
                           'service: cannot start it')
    result = got.results[0]
    if not result.successful:
        raise BackhoeError(f'plant_node refused to start: {result.reason}')


#: The lifecycle nodes, in the order run brings them up: the estimate before the commands.
MANAGED = ('observer_node', 'controller_node')
RETRY_S = 2.0  # a lifecycle request unanswered this long is sent again (bring_up)


def bring_up(node, executor, name: str, timeout: float, problem=None) -> None:
    """Configure, then activate, the lifecycle node `name` through ``<name>/change_state``;
    BackhoeError with the transition and the node's state when one fails (or with
    ``problem()``, a node that exited meanwhile).

    A request unanswered for `RETRY_S` is sent again: a node restarted after a SIGKILL has
    a predecessor whose service DDS still lists until its lease ends, and a request that
    went to it is lost. One that arrived after all is seen in the node's state."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    end = time.monotonic() + timeout
    for label, tid, goal in (('configure', Transition.TRANSITION_CONFIGURE, 'inactive'),
                             ('activate', Transition.TRANSITION_ACTIVATE, 'active')):
        while True:
            got = call_service(node, executor, ChangeState, f'{name}/change_state',
                               ChangeState.Request(transition=Transition(id=tid)),
                               min(end, time.monotonic() + RETRY_S), problem)
            if got is not None and got.success:
                break
            state = call_service(node, executor, GetState, f'{name}/get_state',
                                 GetState.Request(), min(end, time.monotonic() + RETRY_S),
                                 problem)
            now = None if state is None else state.current_state.label
            if now == goal:
                break  # an earlier request did it
            if got is not None and now is not None:
                raise BackhoeError(f'{name} refused to {label} (now {now}): its log says '
                                   'why')
            if time.monotonic() > end:
                raise BackhoeError(f'{name} did not answer {label} on {name}/change_state '
                                   f'in {timeout:.0f} s')


#: What a lockstep loop answers each state with, one message per step: the controller's
#: command and the observer's estimate.
ANSWERS = ('effort_command', 'disturbance_estimate')


def answered(cfg, topics, degradation) -> dict[str, int]:
    """The count each of :data:`ANSWERS` must reach in the bag of a lockstep run: the
    plant's steps (none to expect in realtime, where a late answer is skipped, or after a
    node was restarted, which missed the steps it was gone)."""
    if cfg.mode != 'lockstep' or degradation.events():
        return {}
    return {t: cfg.run_steps for t in ANSWERS if t in topics}


def lost(recorder, node, expect: dict[str, int]) -> str | None:
    """The error of a bag that lacks some of what the loop answered (never silently)."""
    short = []
    for topic, n in expect.items():
        got = recorder.counts.get(node.resolve_topic_name(topic), 0)
        if got < n:
            short.append(f'{topic} {got} of {n}')
    if not short:
        return None
    return ('the bag lacks messages the loop sent: ' + ', '.join(short) + ' (the recorder '
            'fell behind and the writers ended first; docs/limits.md)')


#: share of a realtime run's steps that may lack a state in the bag before `run` says so
UNPUBLISHED_SHARE = 0.01


def unpublished(cfg, t) -> dict | None:
    """Realtime: the steps the plant ran without publishing a state, as a degraded event.

    A tick that comes late runs every step due at once and publishes only the last state
    (``plant_node.tick``), so on a machine that cannot hold the rate the bag holds fewer
    states than steps: the analysis is then of a loop that ran slower than configured.
    ``t``: the bag's state stamps [s] (:func:`state_stamps`). None in lockstep, or below
    :data:`UNPUBLISHED_SHARE`.
    """
    import numpy as np
    if cfg.mode != 'realtime' or len(t) < 2:
        return None
    steps = np.rint(np.diff(np.asarray(t, dtype=float)) / cfg.dt).astype(np.int64)
    missing = int(np.clip(steps - 1, 0, None).sum())
    total = missing + len(t)
    if missing <= UNPUBLISHED_SHARE * total:
        return None
    first = float(t[int(np.argmax(steps > 1))])
    return {'what': f'plant_node: {missing} of {total} steps without a state (late ticks '
                    f'caught up: this machine did not hold {1.0 / cfg.dt:.0f} Hz; '
                    'docs/realtime.md)', 'sim_time': round(first, 3)}


def state_stamps(bag_dir):
    """The distinct stamps [s] of the bag's joint_states, every state the plant published
    (the analysed series keeps only those with an estimate and a plan)."""
    import numpy as np
    from ..bag.reader import open_bag
    bag = open_bag(bag_dir)
    try:
        stamps = bag.joint_states('joint_states').stamp_ns
    finally:
        bag.close()
    return np.unique(stamps[stamps > 0]) * 1e-9


def request_cycle(node, executor, timeout: float) -> None:
    """``cycle_start: on_request``: start the cycle through ``trajectory_node/start_cycle``
    (asked again while the node has no state yet: the plant's first is on its way)."""
    from std_srvs.srv import Trigger

    end = time.monotonic() + timeout
    while True:
        got = call_service(node, executor, Trigger, 'trajectory_node/start_cycle',
                           Trigger.Request(), end)
        if got is None:
            raise BackhoeError('trajectory_node did not answer on start_cycle')
        if got.success:
            return
        if got.message != NO_STATE_YET or time.monotonic() > end:
            raise BackhoeError(f'trajectory_node refused to start the cycle: {got.message}')
        executor.spin_once(0.05)


class Degradation:
    """What degraded when: nodes that died and were started again, and the warnings the
    nodes raise on ``diagnostics`` (the controller's compensation fading, the plant's
    hydraulic hold), each with the sim time it was seen at (the newest ``clock``: the
    recorder may lag behind the graph on a busy machine, the clock keeps only the newest)."""

    WATCHED = ('controller_node', 'plant_node', 'observer_node')

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rosgraph_msgs.msg import Clock

        from ..nodes.ros_util import topic_qos

        self.seen: list[tuple[float, str]] = []  # (sim time s, what)
        self.ended = False
        self.sim_ns = 0
        self._warned: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag,
                                 topic_qos('diagnostics', node='backhoe_dob_run'))
        node.create_subscription(Clock, 'clock', self._on_clock, topic_qos('clock'))

    def _on_clock(self, msg) -> None:
        self.sim_ns = max(self.sim_ns, msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def note(self, what: str) -> None:
        if not self.ended:  # what the nodes say once the plant is done is no news
            self.seen.append((round(self.sim_ns * 1e-9, 3), what))

    def end(self) -> None:
        self.ended = True

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            name = st.name.rsplit('/', 1)[-1]
            if name not in self.WATCHED:
                continue
            level = st.level if isinstance(st.level, int) else ord(st.level)
            # one event per kind of warning: "compensation at 40 %" -> its part before ':'
            kind = st.message.split(':')[0] if level else ''
            if kind != self._warned.get(name, ''):
                if kind:
                    self.note(f'{name}: {kind}')
                elif name in self._warned:
                    self.note(f'{name}: ok again')
                self._warned[name] = kind

    def events(self) -> list[dict]:
        return [{'what': what, 'sim_time': sim} for sim, what in self.seen]


def run_config(args: argparse.Namespace) -> SuiteConfig:
    """The configuration run hands its nodes and its recorder: the options resolved, every
    ``--set`` that would not take effect refused (one line each), run's own settings on top.
    """
    if args.mode:
        args.set = list(args.set) + [f'mode={args.mode}']
    if getattr(args, 'managed', False):
        args.set = list(args.set) + ['lifecycle=managed']
    cfg = config_from_args(args)
    # what run's graph reads: the loop's values (the realtime ones in realtime mode), its
    # recorder's, and the bridge's with --haptic; replay and gateway values it refuses
    readers = {'offline', 'nodes', 'recorder'} | ({'realtime'} if cfg.mode == 'realtime'
                                                  else set()) | ({'haptic'} if args.haptic
                                                                 else set())
    refuse_unread(args, cfg, readers, 'run', {
        'bag_path': 'give the bag directory as --bag',
        'exit_when_done': 'run ends the plant when its run is done',
        'start_gate': 'run opens the start gate once its recorder is matched',
        'wait_for_subscribers': 'run has the plant wait for its three readers'})
    given = cfg.values['compression']
    if args.compression is not None:
        if any(item.startswith('compression=') for item in args.set) \
                and args.compression != given:
            raise BackhoeError(f'--compression {args.compression} and --set compression='
                               f'{given} disagree: give it once')
        cfg = cfg.replace(compression=args.compression)
    missing = sorted(set(ANALYSIS_TOPICS) - set(map(bare, cfg.values['record_topics'])))
    if cfg.values['record_topics'] and missing:
        raise BackhoeError(f'--set record_topics: run analyzes the bag it records, which '
                           f'needs {", ".join(missing)} too')
    # the plant holds at t = 0 until we open its start gate, once our recorder is matched
    # with every publisher (a reliable volatile topic keeps nothing for a late reader)
    # and, once open, until its joint_states writer has matched the recorder, controller
    # and observer: a reader that matched the writer is not yet always matched by it, and
    # what a reliable volatile writer sends before is lost (seen: a lockstep bag without
    # its first 429 states on a loaded machine)
    # (with cycle_start: on_request the trajectory node reads joint_states as well)
    readers = 4 if cfg.values['cycle_start'] == 'on_request' else 3
    return cfg.replace(exit_when_done=True, start_gate=True, wait_for_subscribers=readers)


def recorded_topics(args: argparse.Namespace, cfg: SuiteConfig) -> list[str]:
    """What run's recorder records: ``record_topics``, or what the run needs and shows."""
    payload = PAYLOAD_TOPICS if cfg.cycle == 'dig-swing-dump' else ()
    hydraulic = HYDRAULIC_TOPICS if cfg.actuation == 'hydraulic' else ()
    return [bare(t) for t in cfg.values['record_topics']] or \
        [*RUN_TOPICS, *payload, *hydraulic, *HAPTIC_TOPICS * args.haptic]


def run(args: argparse.Namespace) -> int:
    if not args.timeout > 0:
        raise BackhoeError(f'--timeout must be > 0, got {args.timeout}')
    cfg = run_config(args)
    if args.bag and Path(args.bag).exists():
        raise BackhoeError(f'--bag {args.bag} already exists; choose a new directory')
    work = Path(tempfile.mkdtemp(prefix='backhoe_run_'))
    try:
        return _run(args, cfg, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run(args: argparse.Namespace, cfg: SuiteConfig, work: Path) -> int:
    from ..analysis import energy_cycles, load_run, payload_cycles
    from ..nodes.recorder_node import Recorder

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from ..nodes.ros_util import ShutdownSignals, use_suite_dds_profile
    from ..nodes.lean_executor import LeanExecutor

    log_dir = Path(args.log_dir) if args.log_dir else work
    log_dir.mkdir(parents=True, exist_ok=True)
    # the temporary directory goes when run ends: say how to keep the nodes' output
    logs = f'logs in {log_dir}' if args.log_dir else \
        'rerun with --log-dir DIR to keep each node\'s output'
    bag_dir = Path(args.bag) if args.bag else work / 'bag'
    params_file = work / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params_yaml(cfg), sort_keys=False))
    domain = pick_domain_id()
    use_suite_dds_profile()  # this process and, through the environment, the nodes
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # Ctrl-C, SIGTERM and a closed terminal (SIGHUP, made a SIGTERM) start one orderly stop
    # that a second Ctrl-C does not cut short: the nodes are stopped, the bag closed
    signals = ShutdownSignals(15.0, name='backhoe-dob run').install()
    previous_hup = signal.signal(signal.SIGHUP, lambda *_: os.kill(os.getpid(), signal.SIGTERM))
    rclpy.init(args=[])
    node = Node('backhoe_dob_run')
    prio = int(cfg.values['realtime_priority'])
    if prio:
        # our recorder is a reliable reader of the loop's topics: at normal priority, a
        # busy machine starves it while the loop's writers wait on it (measured with
        # bench_graph --recorder: 13.8 % overruns at normal priority, 1.3-3.7 % at FIFO)
        from ..nodes.realtime import RealtimeSettings, apply_node_realtime
        apply_node_realtime(node, RealtimeSettings(max(1, prio - 10)))
    payload = PAYLOAD_TOPICS if cfg.cycle == 'dig-swing-dump' else ()
    topics = recorded_topics(args, cfg)
    recorder = Recorder(node, bag_dir, topics, custom_data=run_labels(cfg, 'backhoe-dob run'),
                        **bag_options(cfg.values))
    degradation = Degradation(node)
    executor = LeanExecutor(node)
    progress = Progress('run', cfg.run_duration, enabled=False if args.json else None)
    patience = args.timeout
    graph = None
    start = time.monotonic()
    error = None
    names = ((COMPOSED,) if args.composed else GRAPH) + HAPTIC * args.haptic
    essential = (COMPOSED if args.composed else 'plant_node',)
    try:
        if signals.requested:  # before rclpy's handler was there to shut the context down
            raise ExternalShutdownException()
        graph = Graph(params_file, env, log_dir)
        # The plant starts last, once the recorder is matched with the other three nodes'
        # publishers: a reliable volatile topic keeps nothing for a late reader, and DDS
        # discovery between processes can take a second or more on a loaded machine.
        for name in names:
            graph.start(name)
        plant = graph.procs[essential[0]]
        managed = MANAGED if cfg.values['lifecycle'] == 'managed' else ()
        for name in managed:  # (composed_node too: its nodes have their own services)
            bring_up(node, executor, name, patience,
                     lambda: graph.exited(essential + names)[0])
        needed = {'joint_states', 'effort_command', 'reference_trajectory',
                  'disturbance_estimate', 'disturbance_true', 'bucket_wrench_true',
                  *HAPTIC_TOPICS * args.haptic, *payload,
                  *(HYDRAULIC_TOPICS if cfg.actuation == 'hydraulic' else ())} & set(topics)
        # progress watchdog: give up only after `patience` seconds in which nothing moved
        # (a topic matched, a state recorded), never on a fixed budget
        mark, last_progress = None, time.monotonic()
        while True:
            missing = needed & {t.lstrip('/') for t in recorder.unmatched()}
            if not missing:
                break
            executor.spin_once(0.05)
            problem, _ = graph.exited(essential + names)
            if problem:
                raise BackhoeError(problem)
            # starting up is progress too: a node that imports on a busy machine uses CPU
            # for many seconds before its first topic appears
            busy = graph.cpu_seconds()
            if (len(missing), busy) != mark:
                mark, last_progress = (len(missing), busy), time.monotonic()
            elif time.monotonic() - last_progress > patience:
                raise BackhoeError(f'the nodes did not appear: no progress in {patience:.0f} s '
                                   f'(still unmatched: {", ".join(sorted(missing))}; {logs})')
        open_start_gate(node, executor, patience)
        if cfg.values['cycle_start'] == 'on_request':
            request_cycle(node, executor, patience)
        states = node.resolve_topic_name('joint_states')
        mark, last_progress = -1, time.monotonic()
        while plant.poll() is None:
            executor.spin_once(0.05)
            count = recorder.counts[states]
            progress(min(1.0, count * cfg.dt / cfg.run_duration))
            problem, dead = graph.exited(essential)
            if problem:
                error = problem
                break
            for name, rc in dead:
                # degrade, then recover: CTC alone while the observer is gone (the
                # controller fades the compensation out), a hold while the controller is
                degradation.note(f'{name} exited with code {rc}; started again')
                graph.start(name)
                if name in managed:  # it starts unconfigured again
                    bring_up(node, executor, name, patience,
                             lambda: graph.exited(essential)[0])
            now = time.monotonic()
            if count != mark:
                mark, last_progress = count, now
            elif now - last_progress > patience:
                error = f'no progress: no new state for {patience:.0f} s ({logs})'
                break
        degradation.end()
        if error is None and plant.returncode != 0:
            error = graph.exited(essential)[0] or f'the plant exited with code {plant.returncode}'
        # drain what is still in flight: until the graph's topics are quiet for 0.5 s (on a
        # loaded machine the recorder can be seconds behind the plant), 30 s at most; the
        # haptic bridge's outputs are a keep-alive stream that never goes quiet (it made
        # every `run --haptic` wait the whole 30 s)
        expect = answered(cfg, topics, degradation)
        recorder.drain(executor, quiet=0.5, limit=30.0,
                       ignore=('diagnostics', *(t.rsplit('/', 1)[-1] for t in HAPTIC_TOPICS)),
                       expect=expect)
        if error is None:
            error = lost(recorder, node, expect)
    except (KeyboardInterrupt, ExternalShutdownException):
        error = KeyboardInterrupt  # the CLI says 'interrupted' and exits 130
    finally:
        if graph is not None:
            graph.stop()
        recorder.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        signals.done()
        signals.restore()  # Ctrl-C interrupts the analysis below as usual
        signal.signal(signal.SIGHUP, previous_hup)
    wall = time.monotonic() - start
    if error is KeyboardInterrupt:
        raise KeyboardInterrupt
    if error:
        raise BackhoeError(error)
    progress(1.0)
    series = load_run(bag_dir)
    m = run_metrics(series.joint_names, series.q, series.q_d, series.tau_dis,
                    series.tau_dis_hat)
    payload = payload_cycles(series)
    energy = energy_cycles(bag_dir, series)  # a hydraulic run's, as simulate prints it
    degraded = degradation.events()
    # (only realtime: lockstep publishes every step, and reading the bag again costs)
    late = unpublished(cfg, state_stamps(bag_dir)) if cfg.mode == 'realtime' else None
    if late:
        degraded.append(late)
    if args.json:
        print_json(metrics_json(m, preset=args.preset, dob=cfg.use_dob,
                                sim_seconds=series.sim_seconds, wall_seconds=wall,
                                mode=cfg.mode, engine=cfg.engine, domain_id=domain,
                                samples=len(series.t), composed=bool(args.composed),
                                degraded=degraded, bag=str(bag_dir) if args.bag else None,
                                **({'payload_cycles': payload} if payload else {}),
                                **({'energy_cycles': energy} if energy else {})))
        return 0
    label = 'CTC + DOB' if cfg.use_dob else 'CTC alone'
    print(f'preset: {args.preset or "(parameter file)"}   mode: {cfg.mode}   engine: '
          f'{cfg.engine}   ROS_DOMAIN_ID: {domain}   samples: {len(series.t)}   wall: '
          f'{wall:.2f} s')
    print(format_table([(label, m)]))
    if payload:
        from ..core.control.payload import format_cycles
        print(format_cycles(payload))
    if energy:
        from ..core.sim.hydraulic_plant import format_energy
        print(format_energy(energy))
    for event in degraded:
        print(f'degraded: {event["what"]} (sim t = {event["sim_time"]} s)')
    if args.bag:
        print(f'bag: {bag_dir}')
    return 0


__all__ = ['run', 'add_arguments', 'NODES']
