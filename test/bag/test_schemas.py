"""Message definitions as rosbag2 stores them, rebuilt from the installed .msg files."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from backhoe_dob.bag.schemas import (
    SUITE_MSGTYPES,
    BagError,
    interface_prefixes,
    message_definition,
    normalize_msgtype,
    type_description_hash,
)

SEPARATOR = '=' * 80


def msg_file(msgtype: str, suffix: str = '.msg') -> Path:
    pkg, _, name = normalize_msgtype(msgtype).split('/')
    for prefix in interface_prefixes():
        path = prefix / 'share' / pkg / 'msg' / f'{name}{suffix}'
        if path.is_file():
            return path
    raise AssertionError(f'{msgtype} is not installed')


def sections(text: str) -> list[tuple[str, str]]:
    """(MSG name, body) of every appended section."""
    parts = text.split(f'\n{SEPARATOR}\n')
    out = []
    for part in parts[1:]:
        header, _, body = part.partition('\n')
        assert header.startswith('MSG: ')
        out.append((header[5:], body))
    return out


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_definition_starts_with_the_installed_msg_text_verbatim(msgtype):
    text = message_definition(msgtype)
    assert text.startswith(msg_file(msgtype).read_bytes().decode())


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_each_appended_section_is_a_nested_type_once_with_its_verbatim_text(msgtype):
    found = sections(message_definition(msgtype))
    names = [name for name, _ in found]
    assert len(names) == len(set(names))
    for name, body in found:
        assert re.fullmatch(r'[a-z_]+/[A-Za-z0-9]+', name)  # as written: pkg/Type
        assert body.startswith(msg_file(name).read_bytes().decode())


def test_joint_state_definition_is_byte_for_byte_the_rosbag2_concatenation():
    read = {t: msg_file(t).read_bytes().decode() for t in (
        'sensor_msgs/msg/JointState', 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time')}
    expected = (read['sensor_msgs/msg/JointState']
                + f'\n{SEPARATOR}\nMSG: std_msgs/Header\n' + read['std_msgs/msg/Header']
                + f'\n{SEPARATOR}\nMSG: builtin_interfaces/Time\n'
                + read['builtin_interfaces/msg/Time'])
    assert message_definition('sensor_msgs/msg/JointState') == expected


def test_dependencies_are_visited_depth_first_in_sorted_order():
    names = [n for n, _ in sections(message_definition('diagnostic_msgs/msg/DiagnosticArray'))]
    assert names == ['diagnostic_msgs/DiagnosticStatus', 'diagnostic_msgs/KeyValue',
                     'std_msgs/Header', 'builtin_interfaces/Time']
    names = [n for n, _ in sections(message_definition('trajectory_msgs/msg/JointTrajectory'))]
    assert names == ['std_msgs/Header', 'builtin_interfaces/Time',
                     'trajectory_msgs/JointTrajectoryPoint', 'builtin_interfaces/Duration']


def test_a_type_without_nested_types_is_its_file_alone():
    assert message_definition('std_msgs/msg/String') == msg_file(
        'std_msgs/msg/String').read_bytes().decode()


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_definitions_parse_with_mcap_ros2_and_rosbags(msgtype):
    from mcap_ros2._dynamic import generate_dynamic
    from rosbags.typesys import get_types_from_msg

    assert msgtype in generate_dynamic(msgtype, message_definition(msgtype))
    assert msgtype in get_types_from_msg(message_definition(msgtype), msgtype)


@pytest.mark.parametrize('msgtype', SUITE_MSGTYPES)
def test_type_hash_is_the_one_of_the_installed_type_description(msgtype):
    data = json.loads(msg_file(msgtype, '.json').read_text())
    expected = next(h['hash_string'] for h in data['type_hashes'] if h['type_name'] == msgtype)
    assert type_description_hash(msgtype) == expected
    assert expected.startswith('RIHS01_')


def test_an_uninstalled_type_raises_bag_error_naming_it():
    with pytest.raises(BagError, match='no_such_msgs/msg/Thing'):
        message_definition('no_such_msgs/msg/Thing')
    assert type_description_hash('no_such_msgs/msg/Thing') == ''


@pytest.mark.parametrize('name, full', [('std_msgs/String', 'std_msgs/msg/String'),
                                        ('std_msgs/msg/String', 'std_msgs/msg/String')])
def test_normalize_accepts_short_and_full_names(name, full):
    assert normalize_msgtype(name) == full


@pytest.mark.parametrize('name', ['String', 'std_msgs/srv/String', 'a/b/c/d', '', 3])
def test_normalize_rejects_names_that_are_not_message_types(name):
    with pytest.raises(BagError, match='pkg/msg/Type'):
        normalize_msgtype(name)


def test_joint_state_schema_check_takes_rosbag2s_and_rosbags_text_and_refuses_others():
    from rosbags.typesys import Stores, get_typestore

    from backhoe_dob.bag.batches import check_joint_state_schema

    js = 'sensor_msgs/msg/JointState'
    check_joint_state_schema('/j', message_definition(js))  # ours, as rosbag2 writes it
    generated, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(js, ros_version=2)
    check_joint_state_schema('/j', generated)  # what rosbags writes into a .db3 bag
    other = message_definition(js).replace('float64[] position', 'float32[] position')
    with pytest.raises(BagError, match="not the standard sensor_msgs/msg/JointState"):
        check_joint_state_schema('/j', other)
    with pytest.raises(BagError, match='JointState'):
        check_joint_state_schema('/j', 'int32 x\n')


def test_the_bag_layer_never_imports_rclpy():
    code = ('import sys, backhoe_dob.bag, backhoe_dob.bag.reader, backhoe_dob.bag.writer; '
            'print(sorted(m for m in sys.modules if m.startswith("rcl")))')
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, 'PYTHONPATH': str(root)}
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                         check=False)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == '[]'
