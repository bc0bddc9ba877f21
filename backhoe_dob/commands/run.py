"""``backhoe-dob run``: the four nodes as separate processes over DDS, recorded and measured.

Writes the resolved configuration (defaults, params file, preset, ``--set``) to one
parameter file that every node loads, starts plant, trajectory, controller and observer from
the installed executables (``lib/backhoe_dob/<node>`` of an ament prefix, else
``python -m backhoe_dob.nodes.<node>``), records their topics in-process into a bag, waits
until the plant has simulated the run, stops every process it started (SIGINT, then
SIGTERM/SIGKILL) and prints the same table as ``simulate`` from the bag.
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
from ..core.errors import BackhoeError
from ..core.metrics import format_table, metrics_json, run_metrics
from ..topics import PAYLOAD_TOPICS
from .common import Progress, add_config_arguments, config_from_args, print_json

GRAPH = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument('--mode', choices=('lockstep', 'realtime'), help='timing mode '
                   '(default: the parameter file\'s, lockstep)')
    p.add_argument('--bag', metavar='DIR', help='keep the recorded bag in DIR')
    p.add_argument('--compression', choices=('none', 'lz4', 'zstd'), default='none',
                   help='MCAP chunk compression of the bag (default none, as rosbag2)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--timeout', type=float, default=None, metavar='S',
                   help='give up after S wall seconds (default: 20 + 5 x sim time)')
    p.add_argument('--log-dir', metavar='DIR', help='keep each node\'s output in DIR')
    p.add_argument('--composed', action='store_true',
                   help='run the four nodes in one process (one executor) instead of four')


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
    return [sys.executable, '-m', f'backhoe_dob.nodes.{name}']


def run_labels(cfg: SuiteConfig, source: str) -> dict[str, str]:
    """What a bag records about the run that made it (bag custom_data)."""
    return {'source': source, 'preset': cfg.preset, 'mode': cfg.mode, 'engine': cfg.engine,
            'use_dob': 'true' if cfg.use_dob else 'false', 'cycle': cfg.cycle}


def pick_domain_id() -> int:
    """ROS_DOMAIN_ID of the environment, else one derived from our pid (1..100)."""
    env = os.environ.get('ROS_DOMAIN_ID')
    if env:
        return int(env)
    return 1 + os.getpid() % 100


class Graph:
    """The node processes of one run; ends every one of them."""

    def __init__(self, params_file: Path, env: dict, log_dir: Path) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.params_file, self.env, self.log_dir = params_file, env, log_dir

    def start(self, name: str) -> None:
        log = self.log_dir / f'{name}.log'
        self.logs[name] = log
        with open(log, 'wb') as out:
            self.procs[name] = subprocess.Popen(
                node_command(name) + ['--ros-args', '--params-file', str(self.params_file)],
                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                env=self.env, start_new_session=True)

    def failed(self) -> str | None:
        """Name and last line of a node that exited with an error, if any."""
        for name, p in self.procs.items():
            rc = p.poll()
            if rc is not None and (rc != 0 or name not in ('plant_node', 'composed')):
                lines = self.logs[name].read_text(errors='replace').strip().splitlines()
                return f'{name} exited with code {rc}: {lines[-1] if lines else "no output"}'
        return None

    def stop(self, grace: float = 5.0) -> None:
        alive = [p for p in self.procs.values() if p.poll() is None]
        for p in alive:
            p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace
        for p in alive:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def open_start_gate(node, executor, timeout: float) -> None:
    """Set the plant's ``start_gate`` false through its parameter service."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = node.create_client(SetParameters, 'plant_node/set_parameters')
    end = time.monotonic() + timeout
    while not client.service_is_ready():
        executor.spin_once(0.05)
        if time.monotonic() > end:
            raise BackhoeError('plant_node offers no parameter service: cannot start it')
    future = client.call_async(SetParameters.Request(
        parameters=[Parameter('start_gate', value=False).to_parameter_msg()]))
    while not future.done():
        executor.spin_once(0.05)
        if time.monotonic() > end:
            raise BackhoeError('plant_node did not answer the start request')
    result = future.result().results[0]
    if not result.successful:
        raise BackhoeError(f'plant_node refused to start: {result.reason}')
    node.destroy_client(client)


def run(args: argparse.Namespace) -> int:
    if args.mode:
        args.set = list(args.set) + [f'mode={args.mode}']
    # the plant holds at t = 0 until we open its start gate, once our recorder is matched
    # with every publisher (a reliable volatile topic keeps nothing for a late reader)
    cfg = config_from_args(args).replace(exit_when_done=True, start_gate=True)
    from ..analysis import load_run, payload_cycles
    from ..nodes.recorder_node import Recorder

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from ..nodes.runtime import LeanExecutor

    work = Path(tempfile.mkdtemp(prefix='backhoe_run_'))
    log_dir = Path(args.log_dir) if args.log_dir else work
    log_dir.mkdir(parents=True, exist_ok=True)
    bag_dir = Path(args.bag) if args.bag else work / 'bag'
    if bag_dir.exists():
        raise BackhoeError(f'--bag {bag_dir} already exists; choose a new directory')
    params_file = work / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params_yaml(cfg), sort_keys=False))
    domain = pick_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rclpy.init(args=[])
    node = Node('backhoe_dob_run')
    payload = PAYLOAD_TOPICS if cfg.cycle == 'dig-swing-dump' else ()
    recorder = Recorder(node, bag_dir, [t for t in ('joint_states', 'effort_command',
                        'reference_trajectory', 'disturbance_estimate', 'disturbance_true',
                        'bucket_wrench_estimate', 'bucket_wrench_true', 'clock',
                        'diagnostics', *payload)],
                        custom_data=run_labels(cfg, 'backhoe-dob run'),
                        compression=args.compression)
    executor = LeanExecutor(node)
    progress = Progress('run', cfg.run_duration, enabled=False if args.json else None)
    timeout = args.timeout or 20.0 + 5.0 * cfg.run_duration
    graph = None
    start = time.monotonic()
    error = None
    try:
        graph = Graph(params_file, env, log_dir)
        # The plant starts last, once the recorder is matched with the other three nodes'
        # publishers: a reliable volatile topic keeps nothing for a late reader, and DDS
        # discovery between processes can take a second or more on a loaded machine.
        for name in (('composed',) if args.composed else GRAPH):
            graph.start(name)
        plant = graph.procs['composed' if args.composed else 'plant_node']
        needed = {'joint_states', 'effort_command', 'reference_trajectory',
                  'disturbance_estimate', 'disturbance_true', 'bucket_wrench_true', *payload}
        while needed & {t.lstrip('/') for t in recorder.unmatched()}:
            executor.spin_once(0.05)
            problem = graph.failed()
            if problem or time.monotonic() - start > timeout:
                raise BackhoeError(problem or f'the nodes did not appear within '
                                   f'{timeout:.0f} s (logs in {log_dir})')
        open_start_gate(node, executor, timeout)
        states = node.resolve_topic_name('joint_states')
        while plant.poll() is None:
            executor.spin_once(0.05)
            progress(min(1.0, recorder.counts[states] * cfg.dt / cfg.run_duration))
            problem = graph.failed()
            if problem:
                error = problem
                break
            if time.monotonic() - start > timeout:
                error = f'no result after {timeout:.0f} s (logs in {log_dir})'
                break
        if error is None and plant.returncode != 0:
            error = graph.failed() or f'the plant exited with code {plant.returncode}'
        # drain what is still in flight
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(0.02)
    except (KeyboardInterrupt, ExternalShutdownException):
        error = 'interrupted'
    finally:
        if graph is not None:
            graph.stop()
        recorder.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    wall = time.monotonic() - start
    if error:
        raise BackhoeError(error)
    progress(1.0)
    series = load_run(bag_dir)
    m = run_metrics(series.joint_names, series.q, series.q_d, series.tau_dis,
                    series.tau_dis_hat)
    payload = payload_cycles(series)
    if not args.bag:
        shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print_json(metrics_json(m, preset=args.preset, dob=cfg.use_dob,
                                sim_seconds=series.sim_seconds, wall_seconds=wall,
                                mode=cfg.mode, engine=cfg.engine, domain_id=domain,
                                samples=len(series.t), bag=str(bag_dir) if args.bag else None,
                                **({'payload_cycles': payload} if payload else {})))
        return 0
    label = 'CTC + DOB' if cfg.use_dob else 'CTC alone'
    print(f'preset: {args.preset or "(parameter file)"}   mode: {cfg.mode}   engine: '
          f'{cfg.engine}   ROS_DOMAIN_ID: {domain}   samples: {len(series.t)}   wall: '
          f'{wall:.2f} s')
    print(format_table([(label, m)]))
    if payload:
        from ..core.payload import format_cycles
        print(format_cycles(payload))
    if args.bag:
        print(f'bag: {bag_dir}')
    return 0


__all__ = ['run', 'add_arguments', 'NODES']
