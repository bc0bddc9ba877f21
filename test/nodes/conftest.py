"""Node tests: real processes on a per-test ROS domain (``ros_procs`` and ``ros_client``
come from ``test/conftest.py``; see ``test/rosproc.py``)."""
from __future__ import annotations

from pathlib import Path
import sys

# test/ is not a package; make its helper modules importable from here
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
