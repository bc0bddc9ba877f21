"""``backhoe-dob reindex BAG``: make a bag whose writer died readable by every tool.

The job of ``ros2 bag reindex`` (regenerate ``metadata.yaml``) and ``mcap recover`` (give
a cut MCAP file its summary and index) at once; see :mod:`backhoe_dob.bag.reindex`.
"""
from __future__ import annotations

import argparse

from .common import print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('bag', help='bag directory (or one .mcap file) to repair in place')
    p.add_argument('--json', action='store_true', help='print one JSON object')


def run(args: argparse.Namespace) -> int:
    from ..bag.reindex import reindex

    result = reindex(args.bag)
    if args.json:
        print_json({'bag': str(result.path), 'message_count': result.message_count,
                    'files': [{'path': str(f.path), 'action': f.action,
                               'messages': f.messages, 'dropped_bytes': f.dropped_bytes,
                               'backup': str(f.backup) if f.backup else None}
                              for f in result.files]})
        return 0
    for line in result.lines():
        print(line)
    return 0
