"""``backhoe-dob replay BAG``: republish a bag with its recorded timing (replay_node)."""
from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('bag', help='bag directory (with or without metadata.yaml) or .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    p.add_argument('--loop', action='store_true', help='start over at the end')
    p.add_argument('--topics', nargs='+', default=[], metavar='T',
                   help='replay only these topics (default: all but clock)')
    p.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                   help='publish topic FROM on TO (repeatable)')
    p.add_argument('--clock', action='store_true', help='also replay the recorded clock')


def run(args: argparse.Namespace) -> int:
    from ..bag.schemas import BagError
    from ..nodes import replay_node

    params = {'bag': str(args.bag), 'rate': float(args.rate), 'loop': bool(args.loop),
              'replay_topics': list(args.topics), 'remap': list(args.remap),
              'publish_clock': bool(args.clock), 'exit_when_done': True}
    ros_args = ['backhoe-dob-replay', '--ros-args']
    for name, value in params.items():
        ros_args += ['-p', f'{name}:={json.dumps(value)}']
    failure = replay_node.replay(ros_args)
    if failure:
        raise BagError(failure)
    return 0
