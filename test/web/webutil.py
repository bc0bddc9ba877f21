"""Helpers of the browser tests and the screenshot script: Chromium's path and flags, the
gateway on free ports."""
from __future__ import annotations

CHROMIUM = '/usr/bin/chromium'
CHROMIUM_FLAGS = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic',
                  '--no-first-run', '--disable-background-networking',
                  '--disable-component-update', '--disable-sync']


def start_gateway(ros_procs, *extra: str):
    """frontend_node on free ports; returns (process, ws_port, http_port)."""
    proc = ros_procs.start_module('backhoe_dob.nodes.frontend_node', '--ros-args',
                                  '-p', 'frontend.port:=0', '-p', 'frontend.http_port:=0',
                                  *extra, name='frontend')
    m = proc.wait_for_line(r'frontend ready: ws://127\.0\.0\.1:(\d+), page '
                           r'http://127\.0\.0\.1:(\d+)/', stream='any', timeout=30)
    return proc, int(m.group(1)), int(m.group(2))
