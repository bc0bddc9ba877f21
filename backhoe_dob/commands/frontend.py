"""``backhoe-dob frontend``: the WebSocket gateway and live web page for operators.

Starts ``frontend_node`` in this process (Foxglove WebSocket on ``--port``, the page on
``--http-port``, both on ``--host``, localhost by default) and prints the URLs.  With
``--demo`` it also starts a graph to drive (``--mode``, realtime by default) — plant,
trajectory (in teleop mode), controller, observer and the haptic bridge — as child processes,
and ends them on exit.

:class:`FoxgloveClient` is a minimal client of the gateway's protocol (the subset the page
uses), for tests, benchmarks and scripts.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..core.errors import BackhoeError
from .common import stop_processes

DEMO_NODES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node',
              'haptic_bridge_node')


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--host', default='127.0.0.1',
                   help='listen address (default 127.0.0.1; 0.0.0.0 = every interface)')
    p.add_argument('--port', type=int, default=8765,
                   help='Foxglove WebSocket port (default 8765; 0 = any free port)')
    p.add_argument('--http-port', type=int, default=None, metavar='PORT',
                   help='web page port (default: --port + 1; 0 = any free port, -1 = none)')
    p.add_argument('--rate', type=float, default=100.0,
                   help='messages per second streamed per topic (default 100)')
    p.add_argument('--params', metavar='FILE',
                   help='ROS parameter file (default: the package\'s config/backhoe_dob.yaml)')
    p.add_argument('--demo', action='store_true',
                   help='also start a graph in teleop mode (plant, trajectory, controller, '
                        'observer, haptic bridge) to drive from the page')
    p.add_argument('--duration', type=float, default=3600.0, metavar='S',
                   help='--demo: sim time the plant runs [s] (default 3600)')
    p.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime',
                   help='--demo: timing mode of the graph (default realtime)')


def _ros_args(args: argparse.Namespace) -> list[str]:
    http_port = args.http_port
    if http_port is None:
        http_port = args.port + 1 if args.port else 0
    values = {'frontend.host': args.host, 'frontend.port': args.port,
              'frontend.http_port': http_port, 'frontend.rate': float(args.rate)}
    out = ['--ros-args']
    if args.params:
        out += ['--params-file', args.params]
    for k, v in values.items():
        out += ['-p', f'{k}:={json.dumps(v) if isinstance(v, str) else v}']
    return out


def _start_demo(args: argparse.Namespace) -> tuple[list[subprocess.Popen], Path]:
    from .run import node_command
    log_dir = Path(tempfile.mkdtemp(prefix='backhoe_frontend_'))
    procs = []
    common = ['-p', f'mode:={args.mode}']
    if args.params:
        common = ['--params-file', args.params] + common
    extra = {'plant_node': ['-p', f'duration:={float(args.duration)}'],
             'trajectory_node': ['-p', 'trajectory_mode:=teleop']}
    for name in DEMO_NODES[1:] + DEMO_NODES[:1]:  # the plant last, once the others are up
        if name == 'plant_node':
            time.sleep(2.0)
        with open(log_dir / f'{name}.log', 'wb') as out:
            procs.append(subprocess.Popen(
                node_command(name) + ['--ros-args', *common, *extra.get(name, [])],
                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True))
    return procs, log_dir


def run(args: argparse.Namespace) -> int:
    if not 0 < args.rate <= 1000:
        raise BackhoeError(f'--rate must be in (0, 1000] Hz, got {args.rate}')
    from ..nodes.frontend_node import FrontendNode
    from ..nodes.params import check_params_files
    from ..nodes.ros_util import run_node
    from ..core.errors import ConfigError

    ros_args = _ros_args(args)
    check_params_files(ros_args)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    procs: list[subprocess.Popen] = []
    if args.demo:
        procs, log_dir = _start_demo(args)
        print(f'demo graph started ({args.mode}, teleop; logs in {log_dir})', flush=True)
    try:
        run_node(FrontendNode, ['backhoe-dob-frontend', *ros_args],
                 config_errors=(ConfigError,))
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        stop_processes(procs)
    return 0


class FoxgloveClient:
    """A small synchronous client of the Foxglove WebSocket protocol (the gateway's JSON
    channels by the suite's topic names; CDR channels by their advertised names, raw).

    Parameters
    ----------
    url : str
        ``ws://host:port`` of the gateway.
    timeout : float
        Seconds to wait for the server's channel advertisements.

    Examples
    --------
    >>> with FoxgloveClient('ws://127.0.0.1:8765') as c:
    ...     c.subscribe('joint_states')
    ...     topic, log_time_ns, msg = c.receive()
    ...     c.advertise('teleop/bucket_twist')
    ...     c.publish('teleop/bucket_twist', {'twist': {'linear': {'x': 0.1}}})
    """

    def __init__(self, url: str, timeout: float = 5.0) -> None:
        from websockets.sync.client import connect
        self.ws = connect(url, subprotocols=['foxglove.sdk.v1', 'foxglove.websocket.v1'],
                          open_timeout=timeout, max_size=2 ** 22)
        self.channels: dict[str, int] = {}
        self.topics: dict[int, str] = {}
        self.status: list[dict] = []
        self._subs: dict[int, str] = {}
        self._next_sub = 1
        self._client_channels: dict[str, int] = {}
        end = time.monotonic() + timeout
        while 'joint_states' not in self.channels and time.monotonic() < end:
            self._read(max(0.01, end - time.monotonic()))

    def _read(self, timeout: float):
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return None
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg.get('op') == 'advertise':
                for ch in msg['channels']:
                    self.channels[ch['topic']] = ch['id']
                    self.topics[ch['id']] = ch['topic']
                    if ch.get('encoding') == 'json':  # '/json/joint_states' as 'joint_states'
                        bare = ch['topic'].removeprefix('/json/').lstrip('/')
                        self.channels.setdefault(bare, ch['id'])
            elif msg.get('op') == 'status':
                self.status.append(msg)
            return None
        if frame[0] == 1:  # message data: u8 op, u32 subscription, u64 log time, payload
            sub, log_time = struct.unpack_from('<IQ', frame, 1)
            return self._subs.get(sub), log_time, frame[13:]
        return None

    def subscribe(self, *topics: str) -> None:
        """Subscribe to server channels by topic: as advertised (``/joint_states``, CDR), or
        by the suite's bare name for the JSON channel (``joint_states`` is
        ``/json/joint_states``, ``frontend/status`` is ``/frontend/status``)."""
        subs = []
        for topic in topics:
            sid = self._next_sub
            self._next_sub += 1
            self._subs[sid] = topic
            subs.append({'id': sid, 'channelId': self.channels[topic]})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def receive(self, timeout: float = 5.0, *, raw: bool = False):
        """Next message on a subscribed channel: ``(topic, log_time_ns, message)`` (the
        message as a dict, or bytes with ``raw``); ``None`` on timeout."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            got = self._read(left)
            if got is not None and got[0] is not None:
                topic, log_time, payload = got
                return topic, log_time, payload if raw else json.loads(payload)

    def advertise(self, topic: str, schema_name: str = 'geometry_msgs/msg/TwistStamped',
                  encoding: str = 'json') -> int:
        """Advertise a client channel; returns its id."""
        cid = len(self._client_channels) + 1
        self._client_channels[topic] = cid
        self.ws.send(json.dumps({'op': 'advertise', 'channels': [
            {'id': cid, 'topic': topic, 'encoding': encoding, 'schemaName': schema_name}]}))
        return cid

    def unadvertise(self, topic: str) -> None:
        cid = self._client_channels.pop(topic)
        self.ws.send(json.dumps({'op': 'unadvertise', 'channelIds': [cid]}))

    def publish(self, topic: str, message: dict | bytes) -> None:
        """Send a message on an advertised client channel (dict -> JSON)."""
        payload = message if isinstance(message, (bytes, bytearray)) else \
            json.dumps(message).encode()
        self.ws.send(b'\x01' + struct.pack('<I', self._client_channels[topic]) + payload)

    def send_raw(self, frame: bytes | str) -> None:
        """Send a frame as it is (for tests of malformed input)."""
        self.ws.send(frame)

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


if __name__ == '__main__':  # python -m backhoe_dob.commands.frontend
    parser = argparse.ArgumentParser(prog='backhoe-dob frontend')
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
