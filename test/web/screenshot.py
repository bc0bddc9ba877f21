"""Make docs/frontend.png: the live page during a dig (lockstep graph, cycle mode).

    .venv/bin/python test/web/screenshot.py [--out docs/frontend.png] [--at 4.8]

Starts plant, trajectory (dig cycle), controller, observer, haptic bridge and the gateway on
a fresh ROS domain (test/rosproc.py), opens the page in headless Chromium, waits until sim
time reaches --at seconds and saves a screenshot; every process is ended.
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
import tempfile

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parents[1]))

from webutil import CHROMIUM, CHROMIUM_FLAGS, start_gateway  # noqa: E402
from rosproc import ProcessSet  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', default=str(HERE.parents[1] / 'docs' / 'frontend.png'))
    ap.add_argument('--at', type=float, default=4.8, help='sim time of the shot [s]')
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright
    work = Path(tempfile.mkdtemp(prefix='backhoe_shot_'))
    mode = ('-p', 'mode:=lockstep')
    with ProcessSet(work / 'logs') as procs:
        for name in ('trajectory', 'controller', 'observer', 'haptic_bridge'):
            procs.start_module(f'backhoe_dob.nodes.{name}_node', '--ros-args', *mode,
                               name=name)
        _, ws_port, http_port = start_gateway(procs)
        procs.procs[1].wait_for_line('reference received', stream='any', timeout=30)
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                str(work / 'profile'), executable_path=CHROMIUM, headless=True,
                args=CHROMIUM_FLAGS, viewport={'width': 1280, 'height': 900},
                chromium_sandbox=False)
            page = ctx.pages[0] if ctx.pages else ctx.new_page()
            page.goto(f'http://127.0.0.1:{http_port}/')
            page.wait_for_function('window.backhoe && window.backhoe.connected')
            procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', *mode,
                               '-p', 'duration:=20.0', name='plant')
            page.wait_for_function(f'window.backhoe.t > {args.at}', timeout=120_000)
            out = Path(args.out)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out), full_page=True)
            ctx.close()
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
