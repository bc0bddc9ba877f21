"""reindex: a bag whose writer died is made whole for rosbags, mcap and ros2 bag info.

Every recovered message must read back through the independent readers (``rosbags``'
AnyReader over the bag directory and metadata.yaml, ``mcap``'s indexed reader with CRC
checks), byte for byte and with its times, and metadata.yaml must count what the files hold.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from backhoe_dob.bag.cdr import encode_joint_state
from backhoe_dob.bag.reader import open_bag
from backhoe_dob.bag.reindex import reindex
from backhoe_dob.bag.schemas import BagError
from backhoe_dob.bag.split import bag_files
from backhoe_dob.bag.writer import BagWriter

from .independent import check_whole, metadata, ours, with_mcap
from .test_crash import run_and_kill

NAMES = ['boom', 'stick', 'bucket']
T0 = 1_700_000_000_000_000_000
REPO = Path(__file__).resolve().parents[2]


def write_bag(path: Path, n: int, compression: str = 'none', **kwargs) -> BagWriter:
    """An open writer holding ``n`` JointStates (publish time = log time - 5) and strings."""
    bag = BagWriter(path, compression=compression, flush_period_s=0.01,
                    custom_data={'preset': 'tuned', 'mode': 'lockstep'}, **kwargs)
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState',
                  qos={'depth': 0, 'history': 'unknown'})
    bag.add_topic('/chatter', 'std_msgs/msg/String')
    for i in range(n):
        t = T0 + i * 1_000_000
        bag.write('/joint_states', encode_joint_state(t, NAMES, np.full(3, float(i))), t, t - 5)
        if i % 50 == 0:
            bag.write_message('/chatter', {'data': f'#{i}'}, t + 1)
    return bag


def abandon(bag: BagWriter) -> None:
    """What SIGKILL leaves: the file as written so far, nothing closed, no metadata.yaml."""
    os.close(bag._fd)
    bag._fd = -1
    bag._closed = True


@pytest.mark.parametrize('paced', [True, False], ids=['real-time', 'free-running'])
def test_a_sigkilled_writer_is_made_whole_for_rosbags_and_mcap(tmp_path, paced):
    bag_path, _ = run_and_kill(tmp_path, paced, at_least=1500 if paced else 20000)
    assert not (bag_path / 'metadata.yaml').exists()
    recovered = ours(bag_path)
    assert len(recovered) > 1000
    from rosbags.rosbag2 import Reader, ReaderError
    with pytest.raises(ReaderError):  # what the issue saw: the independent reader refuses it
        with Reader(bag_files(bag_path)[0]) as reader:
            list(reader.messages())
    result = reindex(bag_path)
    assert [f.action for f in result.files] == ['repaired']
    assert result.message_count == len(recovered)
    check_whole(bag_path, recovered)
    # a second reindex finds nothing to repair and writes the same metadata
    before = metadata(bag_path)
    again = reindex(bag_path)
    assert [f.action for f in again.files] == ['intact'] and metadata(bag_path) == before


@pytest.mark.parametrize('compression', ['none', 'zstd', 'lz4'])
def test_a_file_cut_anywhere_reindexes_to_exactly_what_was_recoverable(tmp_path, compression):
    writer = write_bag(tmp_path / 'src', 400, compression)
    writer.close()
    src = bag_files(tmp_path / 'src')[0]
    data = src.read_bytes()
    rng = np.random.default_rng(7)
    cuts = sorted({len(data) - 1, len(data) - 30, *rng.integers(200, len(data), 12).tolist()})
    for cut in cuts:
        target = tmp_path / f'cut{cut}'
        target.mkdir()
        (target / f'cut{cut}_0.mcap').write_bytes(data[:cut])
        recovered = ours(target)
        result = reindex(target)
        assert result.files[0].action == 'repaired' and result.files[0].backup is None
        check_whole(target, recovered)
        # the publish times and sequences of what was written survive
        for topic, log, publish, _seq, _ in with_mcap(bag_files(target)):
            assert publish == (log - 5 if topic == '/joint_states' else log)
        shutil.rmtree(target)


def test_a_cleanly_closed_bag_gets_back_the_metadata_its_writer_wrote(tmp_path):
    bag = write_bag(tmp_path / 'clean', 300)
    bag.close()
    written = metadata(tmp_path / 'clean')
    (tmp_path / 'clean' / 'metadata.yaml').unlink()
    result = reindex(tmp_path / 'clean')
    assert [f.action for f in result.files] == ['intact']
    assert metadata(tmp_path / 'clean') == written


def test_reindex_writes_the_final_metadata_record_and_keeps_custom_data(tmp_path):
    from mcap.reader import make_reader

    bag = write_bag(tmp_path / 'k', 500)
    abandon(bag)
    reindex(tmp_path / 'k')
    info = metadata(tmp_path / 'k')
    assert info['custom_data'] == {'preset': 'tuned', 'mode': 'lockstep'}
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in info['topics_with_message_count']}
    assert topics['/joint_states']['offered_qos_profiles'][0]['history'] == 'unknown'
    with open(bag_files(tmp_path / 'k')[0], 'rb') as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == 'rosbag2']
    assert yaml.safe_load(records[-1].metadata['serialized_metadata']) == info


def test_a_split_bag_killed_in_its_third_file_is_reindexed_file_by_file(tmp_path):
    bag = write_bag(tmp_path / 'split', 3000, max_bag_duration=1.0)
    files = bag.files
    abandon(bag)
    assert len(files) == 3
    recovered = ours(tmp_path / 'split')
    result = reindex(tmp_path / 'split')
    assert [f.action for f in result.files] == ['intact', 'intact', 'repaired']
    check_whole(tmp_path / 'split', recovered)


def test_damage_inside_the_file_keeps_the_original_beside_the_repaired_one(tmp_path):
    bag = write_bag(tmp_path / 'src', 400)
    bag.close()
    src = bag_files(tmp_path / 'src')[0]
    data = bytearray(src.read_bytes())
    with open_bag(tmp_path / 'src') as b:
        middle = sorted(b.index.chunks, key=lambda c: c.offset)[len(b.index.chunks) // 2]
        at = middle.records_start + 40
    data[at] ^= 0xFF  # the chunk's CRC fails: the scan stops there, more data follows
    target = tmp_path / 'flip'
    target.mkdir()
    (target / 'flip_0.mcap').write_bytes(bytes(data[:-100]))  # and no footer
    recovered = ours(target)
    result = reindex(target)
    backup = target / 'flip_0.mcap.orig'
    assert result.files[0].backup == backup and backup.read_bytes() == bytes(data[:-100])
    check_whole(target, recovered)
    assert 0 < len(recovered) < 400


def test_a_message_index_that_lies_is_rewritten_from_its_chunk(tmp_path):
    bag = write_bag(tmp_path / 'src', 300)
    abandon(bag)
    src = bag_files(tmp_path / 'src')[0]
    data = bytearray(src.read_bytes())
    with open_bag(tmp_path / 'src') as b:
        chunk = sorted(b.index.chunks, key=lambda c: c.offset)[2]
        where = next(iter(chunk.index.values()))
    data[where + 15 + 8] ^= 0x40  # the first entry's offset now points elsewhere
    src.write_bytes(bytes(data))
    recovered = ours(tmp_path / 'src')
    result = reindex(tmp_path / 'src')
    assert 'rewritten' in result.files[0].note
    check_whole(tmp_path / 'src', recovered)


@pytest.mark.parametrize('setup, match', [
    (lambda p: p, 'does not exist'),
    (lambda p: (p.mkdir(), p)[1], 'holds no .mcap file'),
    (lambda p: (p.mkdir(), (p / 'x_0.mcap').write_text('not mcap'), p)[2], 'not an MCAP'),
])
def test_reindex_refuses_what_is_not_a_bag_with_one_line_and_exit_2(tmp_path, setup, match):
    target = setup(tmp_path / 'bad')
    with pytest.raises(BagError, match=match):
        reindex(target)
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'reindex', str(target)],
                       capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, 'PYTHONPATH': str(REPO)}, timeout=60)
    assert r.returncode == 2 and 'Traceback' not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and match in r.stderr


def test_the_command_reports_each_file_and_the_metadata(tmp_path):
    bag = write_bag(tmp_path / 'cmd', 200)
    abandon(bag)
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'reindex',
                        str(tmp_path / 'cmd')], capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, 'PYTHONPATH': str(REPO)}, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    n = len(ours(tmp_path / 'cmd'))
    assert lines[0].startswith(f'cmd_0.mcap: repaired, {n} messages indexed')
    assert lines[-1] == f'metadata.yaml: {n} messages on 2 topics in 1 file'
