"""The gateway's web page over HTTP: the static files of ``backhoe_dob/web`` and
``/config.json`` (ports, joint names, link geometry, joint limits, ground profile, teleop
limits), on ``frontend.host``:``frontend.http_port``.  docs/frontends.md.
"""
from __future__ import annotations

import functools
import json
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from ..core.build import make_nominal_model
from ..core.operator.teleop import TeleopConfig
from .fox_channels import JSON_PREFIX

WEB_DIR = Path(__file__).resolve().parents[1] / 'web'


class _PageHandler(SimpleHTTPRequestHandler):
    """Static files of the page, plus /config.json; GET and HEAD only."""

    config_json = b'{}'

    def do_GET(self) -> None:  # noqa: N802 - http.server API
        if self.path.split('?', 1)[0] == '/config.json':
            self.send_response(200)
            self.send_header('Content-Type', 'application/json')
            self.send_header('Cache-Control', 'no-store')
            self.send_header('Content-Length', str(len(self.config_json)))
            self.end_headers()
            self.wfile.write(self.config_json)
            return
        super().do_GET()

    def end_headers(self) -> None:
        self.send_header('Cache-Control', 'no-store')
        super().end_headers()

    def log_message(self, fmt, *args) -> None:  # quiet: one line per request is noise
        pass


def page_config(cfg, fc, ws_port: int, teleop_topic: str) -> dict:
    """What the page reads from ``/config.json``."""
    model = make_nominal_model(cfg)
    tc = TeleopConfig.from_values(cfg.values)
    g = model.geometry
    idx = list(model.planar_indices)
    return {
        'ws_port': ws_port, 'rate': fc.rate,
        'joint_names': list(cfg.joint_names),
        'planar_joints': [cfg.joint_names[i] for i in idx],
        'pivot': g.pivot.tolist(), 'lengths': g.lengths.tolist(),
        'lower': model.lower[idx].tolist(), 'upper': model.upper[idx].tolist(),
        'effort_limit': model.effort_limit[idx].tolist(),
        'ground_x': list(cfg.soil.ground_x), 'ground_z': list(cfg.soil.ground_z),
        'max_tip_speed': min(fc.max_tip_speed, tc.max_tip_speed),
        'max_curl_rate': min(fc.max_curl_rate, tc.max_curl_rate),
        'max_swing_rate': (min(fc.max_swing_rate, tc.max_swing_rate)
                           if 'swing' in model.joint_names else 0.0),
        'teleop_topic': teleop_topic, 'cycle': cfg.cycle,
        'json_prefix': JSON_PREFIX,
    }


def serve_page(host: str, port: int, config: dict) -> ThreadingHTTPServer:
    """Serve the page with ``config`` as ``/config.json`` on its own threads (raises OSError
    when it cannot listen)."""
    handler = type('PageHandler', (_PageHandler,),
                   {'config_json': json.dumps(config).encode()})
    http = ThreadingHTTPServer((host, port), functools.partial(handler, directory=str(WEB_DIR)))
    http.daemon_threads = True
    threading.Thread(target=http.serve_forever, name='frontend-http', daemon=True).start()
    return http
