"""BagWriter: rosbag2-compatible bags, read back by the mcap library, rosbags and our reader."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from backhoe_dob.bag import writer as writer_module
from backhoe_dob.bag.cdr import decode_joint_state, encode_joint_state
from backhoe_dob.bag.reader import open_bag
from backhoe_dob.bag.schemas import BagError, message_definition, type_description_hash
from backhoe_dob.bag.qos import qos_profile_dict
from backhoe_dob.bag.writer import BagWriter

NAMES = ['swing', 'boom', 'arm', 'bucket']
T0 = 1_700_000_000_000_000_000


def write_sample(path: Path, n: int = 500, **kwargs) -> dict[str, list]:
    """A bag with JointState at 1 kHz, a wrench every 10 ms and a string every 100 ms."""
    sent: dict[str, list] = {'/joint_states': [], '/wrench': [], '/chatter': []}
    with BagWriter(path, **kwargs) as bag:
        bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        bag.add_topic('/wrench', 'geometry_msgs/msg/WrenchStamped')
        bag.add_topic('/chatter', 'std_msgs/msg/String')
        for i in range(n):
            t = T0 + i * 1_000_000
            q = np.sin(i * 1e-2 + np.arange(4))
            bag.write('/joint_states', encode_joint_state(t, NAMES, q, q * 2, -q), t)
            sent['/joint_states'].append((t, q))
            if i % 10 == 0:
                bag.write_message('/wrench', {'header': {'stamp': {'sec': 1, 'nanosec': i}},
                                              'wrench': {'force': {'x': float(i)}}}, t + 1)
                sent['/wrench'].append((t + 1, float(i)))
            if i % 100 == 0:
                bag.write_message('/chatter', {'data': f'step {i}'}, t + 2)
                sent['/chatter'].append((t + 2, f'step {i}'))
    return sent


@pytest.fixture
def sample(tmp_path):
    path = tmp_path / 'sample'
    return path, write_sample(path)


def test_bag_is_a_directory_with_metadata_and_one_mcap_named_after_it(sample):
    path, _ = sample
    assert sorted(p.name for p in path.iterdir()) == ['metadata.yaml', 'sample_0.mcap']


def test_mcap_reader_validates_crcs_and_decodes_every_message_in_log_time_order(sample):
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    path, sent = sample
    with open(path / 'sample_0.mcap', 'rb') as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    assert type(records[-1]).__name__ == 'Footer'
    with open(path / 'sample_0.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(len(v) for v in sent.values())
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas['sensor_msgs/msg/JointState'].encoding == 'ros2msg'
        assert schemas['sensor_msgs/msg/JointState'].data.decode() == message_definition(
            'sensor_msgs/msg/JointState')
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]['depth'] == 10
            assert channel.metadata['topic_type_hash'] == type_description_hash(
                schemas_by_id(summary)[channel.schema_id])
        got: dict[str, list] = {k: [] for k in sent}
        last = 0
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            assert message.log_time >= last
            last = message.log_time
            if channel.topic == '/joint_states':
                got[channel.topic].append((message.log_time, np.array(decoded.position)))
            elif channel.topic == '/wrench':
                got[channel.topic].append((message.log_time, decoded.wrench.force.x))
            else:
                got[channel.topic].append((message.log_time, decoded.data))
    assert [t for t, _ in got['/joint_states']] == [t for t, _ in sent['/joint_states']]
    for (_, a), (_, b) in zip(got['/joint_states'], sent['/joint_states'], strict=True):
        np.testing.assert_array_equal(a, b)
    assert got['/wrench'] == sent['/wrench'] and got['/chatter'] == sent['/chatter']


def schemas_by_id(summary) -> dict[int, str]:
    return {sid: s.name for sid, s in summary.schemas.items()}


def test_rosbags_reads_the_bag_with_its_metadata_and_decodes_joint_states(sample):
    from rosbags.highlevel import AnyReader

    path, sent = sample
    with AnyReader([path]) as reader:
        assert reader.message_count == sum(len(v) for v in sent.values())
        assert {c.topic: c.msgcount for c in reader.connections} == {
            k: len(v) for k, v in sent.items()}
        qos = [c.ext.offered_qos_profiles for c in reader.connections]
        assert all(q[0].depth == 10 for q in qos)
        got = []
        joint = [c for c in reader.connections if c.topic == '/joint_states']
        for connection, timestamp, raw in reader.messages(connections=joint):
            msg = reader.deserialize(raw, connection.msgtype)
            got.append((timestamp, msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                        msg.name, msg.position, msg.effort))
    assert len(got) == len(sent['/joint_states'])
    for (t, stamp, names, position, effort), (t_sent, q) in zip(got, sent['/joint_states'],
                                                                strict=True):
        assert t == stamp == t_sent and names == NAMES
        np.testing.assert_array_equal(position, q)
        np.testing.assert_array_equal(effort, -q)


def test_rosbags_reads_the_bare_mcap_too(sample):
    from rosbags.rosbag2 import Reader

    path, sent = sample
    with Reader(path / 'sample_0.mcap') as reader:
        assert reader.message_count == sum(len(v) for v in sent.values())


def test_rclpy_serialized_bytes_written_raw_read_back_identical(tmp_path):
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    payloads = []
    with BagWriter(tmp_path / 'raw') as bag:
        bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for i in range(200):
            msg = JointState(name=NAMES, position=[float(i)] * 4, velocity=[], effort=[1.0] * 4)
            msg.header.stamp.sec, msg.header.frame_id = i, 'base_link'
            payloads.append(serialize_message(msg))
            bag.write('/joint_states', payloads[-1], T0 + i, publish_time_ns=T0 + i - 5)
    with open_bag(tmp_path / 'raw') as bag:
        got = [data for _, _, _, data in bag.messages()]
        arrays = bag.joint_states('/joint_states')
    assert got == payloads
    assert deserialize_message(got[7], JointState).position.tolist() == [7.0] * 4
    np.testing.assert_array_equal(arrays.stamp_ns, np.arange(200) * 10**9)
    assert np.isnan(arrays.velocity).all()
    from mcap.reader import make_reader
    with open(tmp_path / 'raw' / 'raw_0.mcap', 'rb') as f:
        messages = [m for _, _, m in make_reader(f).iter_messages(log_time_order=True)]
    assert [m.data for m in messages] == payloads
    assert [m.publish_time for m in messages] == [T0 + i - 5 for i in range(200)]
    assert [m.sequence for m in messages] == list(range(200))


def test_metadata_yaml_has_the_rosbag2_jazzy_fields(tmp_path):
    path = tmp_path / 'meta'
    sent = write_sample(path, custom_data={'preset': 'tuned'}, ros_distro='jazzy')
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['message_count'] == sum(len(v) for v in sent.values())
    times = [t for v in sent.values() for t, _ in v]
    assert info['starting_time'] == {'nanoseconds_since_epoch': min(times)}
    assert info['duration'] == {'nanoseconds': max(times) - min(times)}
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['relative_file_paths'] == ['meta_0.mcap']
    assert info['files'] == [{'path': 'meta_0.mcap', 'starting_time': info['starting_time'],
                              'duration': info['duration'],
                              'message_count': info['message_count']}]
    assert info['custom_data'] == {'preset': 'tuned'} and info['ros_distro'] == 'jazzy'
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    js = topics['/joint_states']
    assert js['message_count'] == len(sent['/joint_states'])
    assert js['topic_metadata']['type'] == 'sensor_msgs/msg/JointState'
    assert js['topic_metadata']['serialization_format'] == 'cdr'
    assert js['topic_metadata']['type_description_hash'] == type_description_hash(
        'sensor_msgs/msg/JointState')
    assert js['topic_metadata']['offered_qos_profiles'] == [qos_profile_dict()]


def test_mcap_holds_the_same_metadata_as_a_rosbag2_record(sample):
    from mcap.reader import make_reader

    path, _ = sample
    with open(path / 'sample_0.mcap', 'rb') as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == 'rosbag2']
    final = yaml.safe_load(records[-1].metadata['serialized_metadata'])
    on_disk = yaml.safe_load((path / 'metadata.yaml').read_text())
    assert final == on_disk['rosbag2_bagfile_information']


def test_metadata_yaml_is_written_at_close_only_so_it_never_contradicts_the_file(tmp_path):
    # rosbag2 writes metadata.yaml when the bag closes; one written earlier would say 0
    # messages for a file that holds many once the writer is killed
    bag = BagWriter(tmp_path / 'open', flush_period_s=0.001)
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    for i in range(50):
        bag.write('/joint_states', encode_joint_state(i, NAMES), T0 + i * 1_000_000)
    assert not (tmp_path / 'open' / 'metadata.yaml').exists()
    with open_bag(tmp_path / 'open') as reader:
        assert reader.report.truncated and reader.message_count > 0
    bag.close()
    info = yaml.safe_load((tmp_path / 'open' / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['message_count'] == 50 and info['relative_file_paths'] == ['open_0.mcap']


def test_an_existing_path_is_refused_with_one_bag_error_and_left_untouched(tmp_path):
    target = tmp_path / 'taken'
    target.mkdir()
    (target / 'keep.txt').write_text('mine')
    with pytest.raises(BagError, match='already exists; refusing to overwrite'):
        BagWriter(target)
    assert [p.name for p in target.iterdir()] == ['keep.txt']
    (tmp_path / 'file').write_text('x')
    with pytest.raises(BagError, match='already exists'):
        BagWriter(tmp_path / 'file')


def test_qos_is_recorded_from_rclpy_profiles_dicts_and_lists(tmp_path):
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    profile = QoSProfile(depth=3, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         deadline=Duration(seconds=1, nanoseconds=5))
    as_dict = qos_profile_dict(profile)
    assert as_dict['depth'] == 3 and as_dict['reliability'] == 'best_effort'
    assert as_dict['durability'] == 'transient_local' and as_dict['history'] == 'keep_last'
    assert as_dict['deadline'] == {'sec': 1, 'nsec': 5}
    with BagWriter(tmp_path / 'qos') as bag:
        bag.add_topic('/a', 'std_msgs/msg/String', qos=profile)
        bag.add_topic('/b', 'std_msgs/msg/String', qos={'reliability': 'best_effort', 'depth': 1})
        bag.add_topic('/c', 'std_msgs/msg/String', qos=[None, {'durability': 2}])
    with open_bag(tmp_path / 'qos') as bag:
        topics = bag.topics()
    assert topics['/a'].offered_qos_profiles == [as_dict]
    assert topics['/b'].offered_qos_profiles[0]['reliability'] == 'best_effort'
    assert [p['durability'] for p in topics['/c'].offered_qos_profiles] == ['volatile'] * 2


@pytest.mark.parametrize('qos, match', [({'reliability': 'sometimes'}, 'reliability'),
                                        ({'depth': -1}, 'depth'),
                                        ({'deadline': {'sec': 1}}, 'deadline')])
def test_invalid_qos_raises_bag_error(tmp_path, qos, match):
    with BagWriter(tmp_path / 'q') as bag, pytest.raises(BagError, match=match):
        bag.add_topic('/a', 'std_msgs/msg/String', qos=qos)


@pytest.mark.parametrize('compression', ['lz4', 'zstd'])
def test_compressed_chunks_are_read_by_every_reader(tmp_path, compression):
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    path = tmp_path / compression
    sent = write_sample(path, n=300, compression=compression)
    total = sum(len(v) for v in sent.values())
    with open(path / f'{compression}_0.mcap', 'rb') as f:
        assert len(list(make_reader(f).iter_messages())) == total
    with AnyReader([path]) as reader:
        assert len(list(reader.messages())) == total
    with open_bag(path) as bag:
        arrays = bag.joint_states('/joint_states')
        assert len(list(bag.messages())) == total
    np.testing.assert_array_equal(arrays.position, [q for _, q in sent['/joint_states']])


def test_chunks_close_every_flush_period_of_log_time(tmp_path, monkeypatch):
    from mcap.reader import make_reader

    monkeypatch.setattr(writer_module.time, 'monotonic', lambda: 0.0)  # wall clock stands still
    with BagWriter(tmp_path / 'chunks', flush_period_s=0.05) as bag:
        bag.add_topic('/j', 'sensor_msgs/msg/JointState')
        for i in range(1000):
            bag.write('/j', encode_joint_state(i, NAMES), T0 + i * 1_000_000)
    with open(tmp_path / 'chunks' / 'chunks_0.mcap', 'rb') as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    spans = [c.message_end_time - c.message_start_time for c in indexes]
    assert len(indexes) == 20 and max(spans) == 50_000_000


def test_chunks_also_close_after_flush_period_of_wall_time(tmp_path, monkeypatch):
    now = [1000.0]
    monkeypatch.setattr(writer_module.time, 'monotonic', lambda: now[0])
    bag = BagWriter(tmp_path / 'wall', flush_period_s=0.1)
    bag.add_topic('/j', 'sensor_msgs/msg/JointState')
    mcap = tmp_path / 'wall' / 'wall_0.mcap'
    size = mcap.stat().st_size
    bag.write('/j', encode_joint_state(0, NAMES), T0)  # same log time: only the clock moves
    assert mcap.stat().st_size == size
    now[0] += 0.1
    bag.write('/j', encode_joint_state(0, NAMES), T0)
    assert mcap.stat().st_size > size
    bag.close()


def test_flush_hands_the_open_chunk_to_the_os(tmp_path):
    bag = BagWriter(tmp_path / 'f', flush_period_s=100.0)
    bag.add_topic('/j', 'sensor_msgs/msg/JointState')
    bag.write('/j', encode_joint_state(0, NAMES), T0)
    with open_bag(tmp_path / 'f') as reader:
        assert reader.report.recovered_messages == 0
    bag.flush()
    with open_bag(tmp_path / 'f') as reader:
        assert reader.report.truncated and reader.report.recovered_messages == 1
    bag.close()


def test_messages_written_out_of_order_read_back_in_log_time_order(tmp_path):
    from mcap.reader import make_reader

    times = [T0 + k * 7_000_000 for k in (5, 1, 9, 3, 0, 8, 2, 7, 4, 6) * 30]
    with BagWriter(tmp_path / 'ooo', flush_period_s=0.02) as bag:
        bag.add_topic('/s', 'std_msgs/msg/String')
        for i, t in enumerate(times):
            bag.write_message('/s', {'data': str(i)}, t + i)
    expected = sorted(t + i for i, t in enumerate(times))
    with open_bag(tmp_path / 'ooo') as reader:
        assert [t for _, _, t, _ in reader.messages()] == expected
    with open(tmp_path / 'ooo' / 'ooo_0.mcap', 'rb') as f:
        assert [m.log_time for _, _, m in make_reader(f).iter_messages(
            log_time_order=True)] == expected


def test_an_empty_bag_is_valid_for_every_reader(tmp_path):
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    with BagWriter(tmp_path / 'empty') as bag:
        bag.add_topic('/j', 'sensor_msgs/msg/JointState')
    with open(tmp_path / 'empty' / 'empty_0.mcap', 'rb') as f:
        assert make_reader(f).get_summary().statistics.message_count == 0
    with AnyReader([tmp_path / 'empty']) as reader:
        assert reader.message_count == 0
    with open_bag(tmp_path / 'empty') as reader:
        assert reader.topics()['/j'].message_count == 0 and not reader.report.truncated
        assert len(reader.joint_states('/j')) == 0


def test_the_context_manager_closes_the_bag_when_the_body_raises(tmp_path):
    with pytest.raises(RuntimeError), BagWriter(tmp_path / 'ctx') as bag:
        bag.add_topic('/j', 'sensor_msgs/msg/JointState')
        bag.write('/j', encode_joint_state(0, NAMES), T0)
        raise RuntimeError('simulated failure')
    with open_bag(tmp_path / 'ctx') as reader:
        assert not reader.report.truncated and reader.message_count == 1


def test_write_message_encodes_dicts_and_rclpy_objects_alike(tmp_path):
    from sensor_msgs.msg import JointState

    msg = JointState(name=NAMES, position=[1.0, 2.0, 3.0, 4.0])
    msg.header.stamp.sec = 3
    with BagWriter(tmp_path / 'wm') as bag:
        bag.add_topic('/j', 'sensor_msgs/msg/JointState')
        bag.write_message('/j', msg, T0)
        bag.write_message('/j', {'header': {'stamp': {'sec': 3}}, 'name': NAMES,
                                 'position': np.array([1.0, 2.0, 3.0, 4.0])}, T0 + 1)
    with open_bag(tmp_path / 'wm') as reader:
        first, second = [data for _, _, _, data in reader.messages()]
    assert first == second
    assert decode_joint_state(first).position.tolist() == [1.0, 2.0, 3.0, 4.0]


@pytest.mark.parametrize('action, match', [
    (lambda b: b.write('/nope', b'\x00\x01\x00\x00', 0), 'not added'),
    (lambda b: b.write('/j', 'text', 0), 'serialized bytes'),
    (lambda b: b.write('/j', b'', -1), 'log_time_ns'),
    (lambda b: b.write('/j', b'', 1.5), 'log_time_ns'),
    (lambda b: b.write('/j', b'', 'soon'), 'log_time_ns'),
    (lambda b: b.write('/j', b'', 0, publish_time_ns=-3), 'publish_time_ns'),
    (lambda b: b.write_message('/j', b'\x00', 0), 'not bytes'),
    (lambda b: b.write_message('/j', {'position': 'abc'}, 0), 'cannot encode'),
    (lambda b: b.add_topic('/j', 'std_msgs/msg/String'), 'was added as'),
    (lambda b: b.add_topic('/k', 'no_msgs/msg/Nothing'), 'no .msg file'),
    (lambda b: b.add_topic('', 'std_msgs/msg/String'), 'non-empty'),
])
def test_misuse_raises_one_bag_error_with_a_clear_message(tmp_path, action, match):
    with BagWriter(tmp_path / 'misuse') as bag:
        bag.add_topic('/j', 'sensor_msgs/msg/JointState')
        with pytest.raises(BagError, match=match):
            action(bag)


def test_a_closed_writer_refuses_writes_and_close_is_idempotent(tmp_path):
    bag = BagWriter(tmp_path / 'closed')
    bag.add_topic('/j', 'sensor_msgs/msg/JointState')
    bag.close()
    bag.close()
    with pytest.raises(BagError, match='closed'):
        bag.write('/j', encode_joint_state(0, NAMES), 0)


@pytest.mark.parametrize('kwargs, match', [({'flush_period_s': 0}, 'flush_period_s'),
                                           ({'flush_period_s': float('nan')}, 'flush_period_s'),
                                           ({'compression': 'gzip'}, 'compression')])
def test_invalid_writer_options_raise_bag_error_before_creating_anything(tmp_path, kwargs,
                                                                         match):
    with pytest.raises(BagError, match=match):
        BagWriter(tmp_path / 'opts', **kwargs)
    assert not (tmp_path / 'opts').exists()


def test_a_failing_disk_write_closes_the_writer_and_keeps_what_was_written(tmp_path,
                                                                           monkeypatch):
    import errno

    monkeypatch.setattr(writer_module.time, 'monotonic', lambda: 0.0)  # chunks by log time only
    bag = BagWriter(tmp_path / 'full', flush_period_s=0.01)
    bag.add_topic('/j', 'sensor_msgs/msg/JointState')
    for i in range(20):
        bag.write('/j', encode_joint_state(i, NAMES), T0 + i * 1_000_000)

    def no_space(fd, data):
        raise OSError(errno.ENOSPC, 'No space left on device')

    os_write = writer_module.os.write
    monkeypatch.setattr(writer_module.os, 'write', no_space)
    with pytest.raises(BagError, match='No space left on device; the bag was closed'):
        for i in range(20, 40):
            bag.write('/j', encode_joint_state(i, NAMES), T0 + i * 1_000_000)
    with pytest.raises(BagError, match='closed'):
        bag.write('/j', encode_joint_state(0, NAMES), T0)
    bag.close()
    monkeypatch.setattr(writer_module.os, 'write', os_write)
    with open_bag(tmp_path / 'full') as reader:
        assert reader.report.truncated and reader.message_count == 11


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_a_size_split_file_stays_within_max_bag_size(tmp_path, compression):
    """docs/bags.md: no file of a size-split bag is larger than ``max_bag_size`` (before, the
    last chunk and the summary put files 15-20 % over), and none is far under it."""
    limit = 60_000
    bag = BagWriter(tmp_path / 'b', flush_period_s=0.05, max_bag_size=limit,
                    compression=compression)
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    bag.add_topic('/disturbance_estimate', 'sensor_msgs/msg/JointState')
    rng = np.random.default_rng(3)
    for i in range(6000):
        data = encode_joint_state(T0 + i * 1_000_000, NAMES,
                                  position=rng.normal(size=4).tolist())
        bag.write('/joint_states' if i % 2 else '/disturbance_estimate', data,
                  T0 + i * 1_000_000)
    bag.close()
    sizes = [p.stat().st_size for p in bag.files]
    assert len(sizes) > 3
    assert max(sizes) <= limit, sizes
    assert min(sizes[:-1]) > 0.9 * limit, sizes
    with open_bag(tmp_path / 'b') as b:
        assert b.message_count == 6000


def test_each_file_opens_and_closes_with_a_rosbag2_record_as_rosbag2_writes(tmp_path):
    """rosbag2's MCAP storage writes ``rosbag2`` Metadata ``{ROS_DISTRO}`` at open and at
    close; ours likewise, the first with custom_data, the last with the bag metadata: no
    record says ``message_count: 0`` of a file that holds messages."""
    from mcap.reader import make_reader
    bag = BagWriter(tmp_path / 'b', custom_data={'preset': 'tuned'}, ros_distro='jazzy')
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    for i in range(10):
        bag.write('/joint_states', encode_joint_state(i, NAMES), T0 + i * 1_000_000)
    bag.close()
    with open(bag.files[0], 'rb') as f:
        records = [m.metadata for m in make_reader(f).iter_metadata() if m.name == 'rosbag2']
    assert len(records) == 2
    assert records[0]['ROS_DISTRO'] == records[1]['ROS_DISTRO'] == 'jazzy'
    assert 'serialized_metadata' not in records[0]
    assert yaml.safe_load(records[0]['custom_data']) == {'preset': 'tuned'}
    assert yaml.safe_load(records[1]['serialized_metadata'])['message_count'] == 10
