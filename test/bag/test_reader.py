"""open_bag: clean, truncated, damaged, foreign and invalid inputs."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from backhoe_dob.bag.cdr import encode_joint_state
from backhoe_dob.bag.reader import open_bag
from backhoe_dob.bag.schemas import BagError, message_definition
from backhoe_dob.bag.writer import BagWriter

NAMES = ['swing', 'boom', 'arm', 'bucket']
T0 = 1_700_000_000_000_000_000


def make_bag(path: Path, n: int = 300, *, flush_period_s: float = 0.02,
             compression: str = 'none') -> list[tuple[str, int, bytes]]:
    """JointState at 1 kHz plus a string every 25 ms; returns what was written, in order."""
    written = []
    with BagWriter(path, flush_period_s=flush_period_s, compression=compression) as bag:
        bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        bag.add_topic('/chatter', 'std_msgs/msg/String')
        for i in range(n):
            t = T0 + i * 1_000_000
            data = encode_joint_state(t, NAMES, np.full(4, float(i)), np.zeros(4), np.ones(4))
            bag.write('/joint_states', data, t)
            written.append(('/joint_states', t, data))
            if i % 25 == 0:
                bag.write_message('/chatter', {'data': f'#{i}'}, t)
                written.append(('/chatter', t, bag_string(f'#{i}')))
    return written


def bag_string(text: str) -> bytes:
    from backhoe_dob.bag.codec import encoder_for  # what write_message encodes with
    return encoder_for('std_msgs/msg/String')({'data': text})


@pytest.fixture(scope='module')
def bag_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp('reader') / 'run'
    return path, make_bag(path)


def read_all(path) -> tuple[list[tuple[str, int, bytes]], object]:
    with open_bag(path) as bag:
        return [(t, log, data) for t, _, log, data in bag.messages()], bag.report


def test_a_cleanly_closed_bag_reads_from_its_summary(bag_dir):
    path, written = bag_dir
    got, report = read_all(path)
    assert got == sorted(written, key=lambda m: m[1])  # stable: file order within a time
    assert not report.truncated and report.recovered_messages == len(written)
    assert 'closed cleanly' in report.message


@pytest.mark.parametrize('form', ['directory', 'metadata.yaml', 'mcap', 'no-metadata'])
def test_open_accepts_a_directory_its_metadata_file_or_the_bare_mcap(bag_dir, tmp_path, form):
    path, written = bag_dir
    target = {'directory': path, 'metadata.yaml': path / 'metadata.yaml',
              'mcap': path / 'run_0.mcap'}.get(form)
    if form == 'no-metadata':
        target = tmp_path / 'copy'
        target.mkdir()
        shutil.copy(path / 'run_0.mcap', target / 'run_0.mcap')
    with open_bag(target) as bag:
        assert bag.message_count == len(written)
        assert (bag.metadata is not None) == (form in ('directory', 'metadata.yaml'))


def test_topics_list_types_counts_and_offered_qos(bag_dir):
    path, written = bag_dir
    with open_bag(path) as bag:
        topics = bag.topics()
        assert bag.start_time_ns == T0 and bag.end_time_ns == written[-1][1]
    assert set(topics) == {'/joint_states', '/chatter'}
    assert topics['/joint_states'].msgtype == 'sensor_msgs/msg/JointState'
    assert topics['/joint_states'].message_count == 300
    assert topics['/chatter'].message_count == 12
    assert topics['/chatter'].offered_qos_profiles[0]['reliability'] == 'reliable'
    assert topics['/chatter'].type_description_hash.startswith('RIHS01_')


def test_messages_filter_by_topic_and_relative_names_resolve(bag_dir):
    path, written = bag_dir
    with open_bag(path) as bag:
        chatter = list(bag.messages('chatter'))
        both = list(bag.messages(['/chatter', 'joint_states']))
        with pytest.raises(BagError, match=r"'/nope' is not in .*topics: /chatter, /joint"):
            bag.messages('/nope')
    assert [m[3] for m in chatter] == [d for t, _, d in written if t == '/chatter']
    assert {m[1] for m in chatter} == {'std_msgs/msg/String'}
    assert len(both) == len(written)


def test_decode_uses_the_schema_stored_in_the_bag(bag_dir):
    path, _ = bag_dir
    with open_bag(path) as bag:
        _, msgtype, _, data = next(iter(bag.messages('/chatter')))
        assert bag.decode(msgtype, data).data == '#0'
        with pytest.raises(BagError, match='no schema'):
            bag.decode('geometry_msgs/msg/Twist', data)
        with pytest.raises(BagError, match='cannot decode'):
            bag.decode('sensor_msgs/msg/JointState', data)


def test_joint_states_are_arrays_in_log_time_order(bag_dir):
    path, _ = bag_dir
    with open_bag(path) as bag:
        arrays = bag.joint_states('joint_states')
        with pytest.raises(BagError, match='std_msgs/msg/String, not sensor_msgs'):
            bag.joint_states('/chatter')
    assert arrays.names == tuple(NAMES) and len(arrays) == 300
    np.testing.assert_array_equal(arrays.position[:, 0], np.arange(300.0))
    np.testing.assert_array_equal(arrays.log_time_ns, T0 + np.arange(300) * 1_000_000)
    np.testing.assert_array_equal(arrays.stamp_ns, arrays.log_time_ns)


def cut_points(data: bytes, step: int) -> list[int]:
    """Every ``step``-th offset, plus both sides of every top-level record boundary."""
    points = set(range(0, len(data) + 1, step))
    pos = 8
    while pos + 9 <= len(data):
        length = int.from_bytes(data[pos + 1:pos + 9], 'little')
        points.update({pos - 1, pos, pos + 1, pos + 9})
        pos += 9 + length
    return sorted(p for p in points if 0 <= p <= len(data))


@pytest.mark.parametrize('compression', ['none', 'lz4'])
def test_a_file_cut_at_any_offset_yields_a_prefix_or_a_bag_error(tmp_path, compression):
    written = make_bag(tmp_path / 'src', n=200, compression=compression)
    data = (tmp_path / 'src' / 'src_0.mcap').read_bytes()
    per_topic = {t: [m for m in written if m[0] == t] for t in ('/joint_states', '/chatter')}
    recovered = []
    for cut in cut_points(data, 97):
        path = tmp_path / f'cut{cut}.mcap'
        path.write_bytes(data[:cut])
        try:
            with open_bag(path) as bag:
                got = [(t, log, d) for t, _, log, d in bag.messages()]
                report = bag.report
                if got:
                    assert len(bag.joint_states('/joint_states')) == sum(
                        1 for m in got if m[0] == '/joint_states')
        except BagError:
            assert cut == 0, f'cut at {cut} raised although a prefix is readable'
            continue
        finally:
            path.unlink()
        assert report.recovered_messages == len(got)
        assert report.truncated == (cut < len(data)), cut
        for topic, sent in per_topic.items():
            mine = [m for m in got if m[0] == topic]
            assert mine == sent[:len(mine)], f'cut at {cut}: {topic} is not a prefix'
        recovered.append(len(got))
    assert recovered == sorted(recovered)  # a longer file never recovers less
    assert recovered[-1] == len(written)


def test_a_file_cut_inside_its_summary_still_recovers_every_message(bag_dir, tmp_path):
    path, written = bag_dir
    data = (path / 'run_0.mcap').read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:-20])
    with open_bag(tmp_path / 'cut.mcap') as bag:
        assert bag.report.truncated and bag.report.recovered_messages == len(written)
        assert 'all' in bag.report.message


def test_random_corruption_never_raises_anything_but_bag_error(bag_dir, tmp_path):
    path, written = bag_dir
    data = (path / 'run_0.mcap').read_bytes()
    rng = np.random.default_rng(11)
    target = tmp_path / 'bad.mcap'
    for trial in range(150):
        damaged = bytearray(data)
        for pos in rng.integers(0, len(data), size=int(rng.integers(1, 20))):
            damaged[pos] = int(rng.integers(0, 256))
        if trial % 3 == 0:  # overwrite a whole region with garbage
            start = int(rng.integers(0, len(data)))
            damaged[start:start + 300] = rng.integers(0, 256, 300, dtype=np.uint8).tobytes()
        target.write_bytes(bytes(damaged[:len(data)]))
        try:
            with open_bag(target) as bag:
                count = sum(1 for _ in bag.messages())
                bag.joint_states('/joint_states')
                for _, msgtype, _, payload in bag.messages('/chatter'):
                    bag.decode(msgtype, payload)
            assert count <= len(written) + 50
        except BagError as exc:
            assert '\n' not in str(exc)


def test_files_from_the_mcap_ros2_writer_are_read_streamed_or_indexed(tmp_path):
    from mcap_ros2.writer import Writer

    path = tmp_path / 'foreign.mcap'
    with open(path, 'wb') as f:
        writer = Writer(f, chunk_size=2000)  # zstd chunks holding schemas and channels
        schema = writer.register_msgdef('std_msgs/msg/String',
                                        message_definition('std_msgs/msg/String'))
        for i in range(100):
            writer.write_message('/chatter', schema, {'data': f'm{i}'}, log_time=i, sequence=i)
        writer.finish()
    data = path.read_bytes()
    with open_bag(path) as bag:
        texts = [bag.decode(ty, d).data for _, ty, _, d in bag.messages()]
        assert not bag.report.truncated
    assert texts == [f'm{i}' for i in range(100)]
    (tmp_path / 'foreign_cut.mcap').write_bytes(data[:len(data) * 2 // 3])
    with open_bag(tmp_path / 'foreign_cut.mcap') as bag:
        texts = [bag.decode(ty, d).data for _, ty, _, d in bag.messages()]
        assert bag.report.truncated and 0 < len(texts) < 100
    assert texts == [f'm{i}' for i in range(len(texts))]


def test_an_unchunked_mcap_is_read_by_scanning(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / 'flat.mcap'
    with open(path, 'wb') as f:
        writer = Writer(f, use_chunking=False)
        writer.start('ros2', 'test')
        sid = writer.register_schema('sensor_msgs/msg/JointState', 'ros2msg',
                                     message_definition('sensor_msgs/msg/JointState').encode())
        cid = writer.register_channel('/joint_states', 'cdr', sid)
        for i in (3, 1, 2):
            writer.add_message(cid, T0 + i, encode_joint_state(i, NAMES, np.full(4, i)), T0 + i)
        writer.finish()
    with open_bag(path) as bag:
        assert [t for _, _, t, _ in bag.messages()] == [T0 + 1, T0 + 2, T0 + 3]
        np.testing.assert_array_equal(bag.joint_states('/joint_states').stamp_ns, [1, 2, 3])
        assert not bag.report.truncated


def write_mcap(path: Path, encoding: str = 'cdr', schema_encoding: str = 'ros2msg',
               msgtype: str = 'sensor_msgs/msg/JointState', schema: bytes | None = None,
               payload: bytes | None = None) -> Path:
    from mcap.writer import Writer

    with open(path, 'wb') as f:
        writer = Writer(f)
        writer.start('ros2', 'test')
        sid = writer.register_schema(msgtype, schema_encoding, schema if schema is not None
                                     else message_definition(msgtype).encode())
        cid = writer.register_channel('/joint_states', encoding, sid)
        writer.add_message(cid, 1, payload or encode_joint_state(0, NAMES, np.zeros(4)), 1)
        writer.finish()
    return path


def test_a_topic_that_is_not_cdr_is_refused_as_not_ros2(tmp_path):
    with pytest.raises(BagError, match="not a ROS 2 bag: topic '/joint_states' has message "
                                       "encoding 'json'"):
        open_bag(write_mcap(tmp_path / 'json.mcap', encoding='json'))
    with pytest.raises(BagError, match="schema of topic '/joint_states' is 'jsonschema'"):
        open_bag(write_mcap(tmp_path / 'js.mcap', schema_encoding='jsonschema'))


def test_joint_states_refuses_a_wrong_schema(tmp_path):
    path = write_mcap(tmp_path / 'wrong.mcap', schema=b'int32 x\nfloat64[] position\n')
    with open_bag(path) as bag, pytest.raises(BagError, match='not the standard sensor_msgs'):
        bag.joint_states('/joint_states')


def test_joint_states_refuses_payloads_that_do_not_decode(tmp_path):
    path = write_mcap(tmp_path / 'junk.mcap', payload=b'\x00\x01\x00\x00\x05')
    with open_bag(path) as bag, pytest.raises(BagError, match='ends early'):
        bag.joint_states('/joint_states')


@pytest.mark.parametrize('setup, match', [
    (lambda p: p / 'missing', 'does not exist'),
    (lambda p: p, 'not a bag: it holds no metadata.yaml and no .mcap file'),
    (lambda p: write(p / 'empty.mcap', b''), r'empty \(0 bytes\)'),
    (lambda p: write(p / 'text.mcap', b'hello, world\n' * 10), 'not an MCAP file'),
    (lambda p: write(p / 'noise.bin', bytes(range(256)) * 4), 'not an MCAP file'),
    # several files are read as one split bag
    (lambda p: write(p / 'a.mcap', b'x', p / 'b.mcap', b'y') and p, 'a.mcap is not an MCAP'),
    (lambda p: meta(p, {'storage_identifier': 'sqlite3',
                        'relative_file_paths': ['x.db3']}), "lists 'x.db3'"),
    (lambda p: meta(p, {'storage_identifier': 'mcap',
                        'relative_file_paths': ['a.mcap', 'b.mcap']}), "lists 'a.mcap'"),
    (lambda p: meta(p, {'storage_identifier': 'mcap',
                        'relative_file_paths': ['gone.mcap']}), "lists 'gone.mcap'"),
    (lambda p: write(p / 'head.mcap', b'\x89MCAP0\r\n\x07' + bytes(40)), 'no header record'),
])
def test_bad_inputs_raise_one_bag_error_with_a_clear_message(tmp_path, setup, match):
    target = setup(tmp_path)
    with pytest.raises(BagError, match=match) as info:
        open_bag(target)
    assert '\n' not in str(info.value)


def write(path: Path, data: bytes, *more) -> Path:
    path.write_bytes(data)
    if more:
        write(*more)
    return path


def meta(directory: Path, info: dict) -> Path:
    (directory / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information':
                                                             info}))
    return directory


def test_an_unreadable_metadata_yaml_is_noted_and_the_mcap_read(bag_dir, tmp_path):
    path, written = bag_dir
    target = tmp_path / 'badmeta'
    target.mkdir()
    shutil.copy(path / 'run_0.mcap', target / 'run_0.mcap')
    (target / 'metadata.yaml').write_text('{{{ not yaml')
    with open_bag(target) as bag:
        assert bag.message_count == len(written) and bag.metadata is None
        assert 'metadata.yaml is unreadable' in bag.report.message


def test_a_closed_bag_refuses_reads(bag_dir):
    path, _ = bag_dir
    bag = open_bag(path)
    bag.close()
    bag.close()
    with pytest.raises(BagError, match='closed'):
        list(bag.messages())
    with pytest.raises(BagError, match='closed'):
        bag.joint_states()
