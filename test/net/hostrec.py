"""A recorder on one lab host: records topics into a bag and can start the plant.

Run in a namespace (``ip netns exec``) by the tests of ``test/net`` and by
``bench/bench_net.py``; it is the suite's own `Recorder` (raw subscriptions, MCAP, log time
= receive time on this host) plus what ``backhoe-dob run`` does around it:

- waits until every topic of ``--need`` has a matched publisher (DDS discovery across the
  link), prints ``matched``;
- with ``--gate``, sets the plant's ``start_gate`` false through its parameter service (the
  plant holds at t = 0 until then, so nothing is sent before this recorder can take it);
- prints ``counts topic=n ...`` and ``stamps topic=ns ...`` (the largest header stamp
  recorded on each topic) every 0.2 s: the tests wait on these;
- on SIGINT/SIGTERM closes the bag (summary and index) and prints ``closed N``.

argv: BAG --topics T [T ...] [--need T ...] [--gate] [--timeout S]
"""
from __future__ import annotations

import argparse
import struct
import sys
import time

_STAMP = struct.Struct('<iI')  # header.stamp right after the 4-byte CDR encapsulation


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument('bag')
    p.add_argument('--topics', nargs='+', required=True)
    p.add_argument('--need', nargs='*', default=None,
                   help='topics that must be matched first (default: all of --topics)')
    p.add_argument('--gate', action='store_true', help="open the plant's start gate")
    p.add_argument('--timeout', type=float, default=60.0)
    args = p.parse_args()

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from backhoe_dob.commands.run import open_start_gate
    from backhoe_dob.nodes.recorder_node import Recorder
    from backhoe_dob.nodes.lean_executor import LeanExecutor

    rclpy.init(args=[])
    node = Node('net_recorder')
    stamps: dict[str, int] = {}

    class StampingRecorder(Recorder):
        # every recorded type starts with a Header (or, for clock, a Time): keep the newest
        def _callback(self, resolved):
            record = super()._callback(resolved)
            stamps[resolved] = 0

            def on_message(data: bytes, info: dict) -> None:
                record(data, info)
                sec, nsec = _STAMP.unpack_from(data, 4)
                stamp = sec * 1_000_000_000 + nsec
                if stamp > stamps[resolved]:
                    stamps[resolved] = stamp
            return on_message

    recorder = StampingRecorder(node, args.bag, args.topics)
    executor = LeanExecutor(node)
    need = set(args.topics if args.need is None else args.need)
    try:
        end = time.monotonic() + args.timeout
        while need & {t.lstrip('/') for t in recorder.unmatched()}:
            executor.spin_once(0.05)
            if time.monotonic() > end:
                missing = sorted(need & {t.lstrip('/') for t in recorder.unmatched()})
                print(f'unmatched after {args.timeout:.0f} s: {" ".join(missing)}', flush=True)
                return 1
        print('matched', flush=True)
        if args.gate:
            open_start_gate(node, executor, args.timeout)
            print('gate open', flush=True)
        last = 0.0
        while True:
            executor.spin_once(0.02)
            now = time.monotonic()
            if now - last >= 0.2:
                last = now
                print('counts ' + ' '.join(f'{k.lstrip("/")}={v}'
                                           for k, v in recorder.counts.items()), flush=True)
                print('stamps ' + ' '.join(f'{k.lstrip("/")}={v}'
                                           for k, v in stamps.items()), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        recorder.close()
        print(f'closed {recorder.bag.message_count}', flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
