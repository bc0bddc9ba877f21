"""Fixtures of the browser tests: real headless Chromium (Debian's /usr/bin/chromium driven by
the ``playwright`` package, whose own browsers are never downloaded), the gateway and a node
graph on a per-test ROS domain (``test/rosproc.py``)."""
from __future__ import annotations

from pathlib import Path
import shutil
import sys

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosproc import ProcessSet, RosClient  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from webutil import CHROMIUM, CHROMIUM_FLAGS  # noqa: E402


@pytest.fixture
def ros_procs(tmp_path):
    procs = ProcessSet(tmp_path / 'ros_logs')
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture
def ros_client(ros_procs):
    client = RosClient(ros_procs.domain_id)
    try:
        yield client
    finally:
        client.close()


@pytest.fixture
def browser_page(tmp_path):
    """A page of a fresh headless Chromium (own --user-data-dir); closed afterwards."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f'{CHROMIUM} is absent (apt-get install chromium)')
    sync_api = pytest.importorskip('playwright.sync_api',
                                   reason='the playwright package is not installed')
    profile = tmp_path / 'chromium-profile'
    with sync_api.sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS,
            viewport={'width': 1280, 'height': 900}, chromium_sandbox=False)
        try:
            page = context.pages[0] if context.pages else context.new_page()
            page.errors = []
            page.on('pageerror', lambda exc: page.errors.append(str(exc)))
            yield page
        finally:
            context.close()
    shutil.rmtree(profile, ignore_errors=True)
