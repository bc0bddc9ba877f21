"""A user-space link: delay, jitter, loss, reordering and cuts of single frames.

The kernel of this machine has no ``netem`` (and no tc actions, no nftables/iptables), so
packet-level faults come from here: the host's ``eth0`` and its switch port ``p-<host>``
are tap devices, and this process moves every Ethernet frame from one to the other, holding
it for ``delay`` (+ uniform ``jitter``), dropping it with probability ``loss``, holding it
``reorder_ms`` longer with probability ``reorder`` (so frames sent after it overtake it), or
dropping everything while ``cut``.  ARP frames are delayed but never lost, cut or reordered:
the faults are on the traffic, not on address resolution.

Run as ``python wire.py HOST_NS HOST_IF SWITCH_NS SWITCH_IF [--seed N]`` (as root).  It
creates both taps (they vanish when it exits), prints ``wire ready``, then reads commands
on stdin, one per line:

    set delay_ms=2 jitter_ms=0.5 loss=0.05 reorder=0.05 reorder_ms=3
    cut | restore | counts | quit

and prints ``counts key=n ...`` for ``counts`` and on exit.  The same settings apply to
both directions, each frame drawn independently.  Timing is by ``CLOCK_MONOTONIC``, with
epoll's 1 ms resolution: a frame leaves at its due time or up to about 1 ms later.
"""
from __future__ import annotations

import argparse
import ctypes
import fcntl
import heapq
import os
import random
import select
import struct
import sys
import time

TUNSETIFF = 0x400454CA
IFF_TAP, IFF_NO_PI = 0x0002, 0x1000
CLONE_NEWNET = 0x40000000
ETH_P_ARP = b'\x08\x06'
MAX_FRAME = 65536

_libc = ctypes.CDLL(None, use_errno=True)


def setns(path: str) -> None:
    """Move this (single-threaded) process into the network namespace at `path`."""
    fd = os.open(path, os.O_RDONLY)
    try:
        if _libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f'setns {path}: {os.strerror(err)}')
    finally:
        os.close(fd)


def open_tap(name: str) -> int:
    """Create tap `name` in the current namespace; the returned fd owns it."""
    fd = os.open('/dev/net/tun', os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack('16sH', name.encode(), IFF_TAP | IFF_NO_PI))
    return fd


class Wire:
    def __init__(self, a: int, b: int, seed: int) -> None:
        self.peer = {a: b, b: a}
        self.rng = random.Random(seed)
        self.delay_ns = self.jitter_ns = self.reorder_ns = 0
        self.loss = self.reorder = 0.0
        self.is_cut = False
        self.queue: list[tuple[int, int, int, bytes]] = []
        self.seq = 0
        self.c = {'frames': 0, 'sent': 0, 'lost': 0, 'cut': 0, 'reordered': 0,
                  'write_errors': 0}

    def set(self, **kw: str) -> None:
        for k, v in kw.items():
            if k in ('delay_ms', 'jitter_ms', 'reorder_ms'):
                setattr(self, k.replace('_ms', '_ns'), int(float(v) * 1e6))
            elif k in ('loss', 'reorder'):
                setattr(self, k, float(v))
            else:
                raise ValueError(f'unknown setting {k}')

    def take(self, fd: int, frame: bytes, now: int) -> None:
        self.c['frames'] += 1
        arp = frame[12:14] == ETH_P_ARP
        due = now + self.delay_ns
        if not arp:
            if self.is_cut:
                self.c['cut'] += 1
                return
            if self.loss and self.rng.random() < self.loss:
                self.c['lost'] += 1
                return
            if self.jitter_ns:
                due += int(self.rng.random() * self.jitter_ns)
            if self.reorder and self.rng.random() < self.reorder:
                due += self.reorder_ns
                self.c['reordered'] += 1
        if due <= now and not self.queue:
            self.send(self.peer[fd], frame)
            return
        self.seq += 1
        heapq.heappush(self.queue, (due, self.seq, self.peer[fd], frame))

    def send(self, fd: int, frame: bytes) -> None:
        try:
            os.write(fd, frame)
            self.c['sent'] += 1
        except OSError:  # the far tap is down (cut at the other end, or not up yet)
            self.c['write_errors'] += 1

    def flush(self, now: int) -> None:
        q = self.queue
        while q and q[0][0] <= now:
            _, _, fd, frame = heapq.heappop(q)
            self.send(fd, frame)

    def counts(self) -> str:
        return 'counts ' + ' '.join(f'{k}={v}' for k, v in self.c.items())


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument('host_ns')
    p.add_argument('host_if')
    p.add_argument('switch_ns')
    p.add_argument('switch_if')
    p.add_argument('--seed', type=int, default=1)
    args = p.parse_args()
    home = f'/proc/{os.getpid()}/ns/net'
    home_fd = os.open(home, os.O_RDONLY)
    setns(f'/run/netns/{args.host_ns}')
    a = open_tap(args.host_if)
    setns(f'/run/netns/{args.switch_ns}')
    b = open_tap(args.switch_if)
    if _libc.setns(home_fd, CLONE_NEWNET) != 0:
        raise OSError(ctypes.get_errno(), 'setns back')
    os.close(home_fd)
    wire = Wire(a, b, args.seed)
    ep = select.epoll()
    for fd in (a, b):
        ep.register(fd, select.EPOLLIN)
    ep.register(sys.stdin.fileno(), select.EPOLLIN)
    print('wire ready', flush=True)
    stdin_buf = b''
    try:
        while True:
            timeout = -1.0
            if wire.queue:
                timeout = max(0.0, (wire.queue[0][0] - time.monotonic_ns()) * 1e-9)
            for fd, _ in ep.poll(timeout):
                if fd == sys.stdin.fileno():
                    chunk = os.read(fd, 4096)
                    if not chunk:
                        return 0
                    stdin_buf += chunk
                    while b'\n' in stdin_buf:
                        line, stdin_buf = stdin_buf.split(b'\n', 1)
                        if command(wire, line.decode().split()):
                            return 0
                    continue
                while True:
                    try:
                        frame = os.read(fd, MAX_FRAME)
                    except BlockingIOError:
                        break
                    wire.take(fd, frame, time.monotonic_ns())
            wire.flush(time.monotonic_ns())
    finally:
        print(wire.counts(), flush=True)


def command(wire: Wire, words: list[str]) -> bool:
    """Apply one stdin command; True to quit."""
    if not words:
        return False
    if words[0] == 'set':
        wire.set(**dict(w.split('=', 1) for w in words[1:]))
        print('ok ' + ' '.join(words), flush=True)
    elif words[0] == 'cut':
        wire.is_cut = True
        print('ok cut', flush=True)
    elif words[0] == 'restore':
        wire.is_cut = False
        print('ok restore', flush=True)
    elif words[0] == 'counts':
        print(wire.counts(), flush=True)
    elif words[0] == 'quit':
        return True
    return False


if __name__ == '__main__':
    sys.exit(main())
