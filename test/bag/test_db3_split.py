"""``.db3`` (sqlite3) and split bags through open_bag and analyze.

The ``.db3`` bags are written by the independent ``rosbags`` writer (we write MCAP only),
the split ones by our writer with a duration limit; both must give exactly the numbers of
the one-file MCAP bag they were copied from.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from backhoe_dob.analysis import analyze_bag, load_run
from backhoe_dob.bag.reader import open_bag
from backhoe_dob.bag.schemas import BagError
from backhoe_dob.bag.split import SplitBag

from .independent import to_db3, to_split

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def source(tmp_path_factory):
    """A 1.5 s run recorded with every topic of a ROS run, as one MCAP file."""
    from backhoe_dob.sim_bag import simulate_to_bag
    from backhoe_dob.core.config import load_config

    bag = tmp_path_factory.mktemp('src') / 'run'
    simulate_to_bag(load_config(overrides={'duration': 1.5}), bag)
    return bag


def same_numbers(a, b) -> None:
    # equal but for the order of the sums (the batches differ): to the last bits
    for field in ('position_rms_rad', 'disturbance_rms_nm', 'peak_disturbance_nm'):
        np.testing.assert_allclose(getattr(a.metrics, field), getattr(b.metrics, field),
                                   rtol=1e-13, atol=0)
    assert a.samples == b.samples and a.sim_seconds == b.sim_seconds


def test_a_db3_bag_written_by_rosbags_analyzes_to_the_same_numbers(source, tmp_path):
    db3 = to_db3(source, tmp_path / 'db3')
    assert sorted(p.suffix for p in db3.iterdir()) == ['.db3', '.yaml']
    same_numbers(analyze_bag(db3), analyze_bag(source))
    mine, theirs = load_run(db3), load_run(source)
    np.testing.assert_array_equal(mine.q_d, theirs.q_d)
    with open_bag(db3) as bag:
        assert 'sqlite3, read with rosbags' in bag.report.message
        assert bag.message_count == open_bag(source).message_count
        _, msgtype, _, data = next(iter(bag.messages('reference_trajectory')))
        assert len(bag.decode(msgtype, data).points) > 100


def test_a_db3_file_is_opened_through_its_directory(source, tmp_path):
    db3 = to_db3(source, tmp_path / 'db3')
    same_numbers(analyze_bag(next(db3.glob('*.db3'))), analyze_bag(source))
    (db3 / 'metadata.yaml').unlink()
    with pytest.raises(BagError, match='without its metadata.yaml'):
        open_bag(next(db3.glob('*.db3')))


def test_a_split_bag_analyzes_to_the_same_numbers_file_by_file(source, tmp_path):
    split = to_split(source, tmp_path / 'split', 0.4)
    files = sorted(split.glob('*.mcap'))
    assert [p.name for p in files] == [f'split_{k}.mcap' for k in range(4)]
    with open_bag(split) as bag:
        assert isinstance(bag, SplitBag) and not bag.report.truncated
        assert bag.message_count == open_bag(source).message_count
    same_numbers(analyze_bag(split), analyze_bag(source))
    # every file opens alone (schemas and channels repeated), and the rosbags reader takes
    # the whole bag
    for file in files:
        with open_bag(file) as bag:
            assert bag.message_count > 0
    from rosbags.highlevel import AnyReader
    with AnyReader([split]) as reader:
        assert reader.message_count == open_bag(source).message_count


def test_analyze_takes_db3_and_split_bags_on_the_command_line(source, tmp_path):
    env = {**os.environ, 'PYTHONPATH': str(REPO)}
    outputs = []
    for bag in (source, to_db3(source, tmp_path / 'db3'), to_split(source, tmp_path / 's', 0.5)):
        r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'analyze', str(bag),
                            '--json'], capture_output=True, text=True, env=env, timeout=120)
        assert r.returncode == 0, r.stderr
        import json
        out = json.loads(r.stdout)
        outputs.append(out['position_rms_rad'] + out['disturbance_rms_nm'] + [out['samples']])
    np.testing.assert_allclose(outputs[1], outputs[0], rtol=1e-13, atol=0)
    np.testing.assert_allclose(outputs[2], outputs[0], rtol=1e-13, atol=0)
