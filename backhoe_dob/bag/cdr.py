"""CDR of the few message types the bag layer handles in bulk, without rclpy.

ROS 2 (rmw_fastrtps, Jazzy) serializes messages as plain CDR (XCDR1): a 4-byte encapsulation
header ``00 01 00 00`` (little endian, options ignored), then the fields in definition order.
Every primitive of size ``s`` is aligned to a multiple of ``s`` counted from the end of the
header (8-byte types included, as in XCDR1); a string is a ``uint32`` length that counts the
terminating NUL, the bytes and the NUL; a sequence is a ``uint32`` count then its elements, and
an empty sequence adds no padding.  Fast DDS leaves padding bytes uninitialised and may append
a few spare bytes after the last field, so decoders here ignore both.

What is here, and why it is not a library call (``mcap_ros2`` encodes and decodes any message
from its definition, and the bag layer uses it for everything else, see
:meth:`~backhoe_dob.bag.writer.BagWriter.write_message` and
:meth:`~backhoe_dob.bag.reader.Bag.decode`):

- :func:`decode_joint_states` decodes many ``sensor_msgs/msg/JointState`` at once: messages
  whose layout (frame id, joint names, array lengths) equals the first one's are copied out
  as fixed-size rows of the buffer with a few NumPy operations per block, the others one by
  one.  About 0.4 us a message (``/tmp`` measurement on 500k, see the commit history); a
  library decodes one message in 10-20 us, so an hour at 1 kHz (10.8 M JointStates) would take
  minutes instead of seconds.
- :func:`encode_joint_state`, :func:`encode_wrench_stamped` and :func:`encode_clock` write the
  types ``simulate --bag`` writes every step: with ``mcap_ros2``'s encoder for the per-step
  wrenches and clock, ``simulate --bag`` of the dig cycle took 0.87-0.94 s of CPU against
  0.51-0.57 s (load 7-9).
"""
from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .schemas import BagError

#: Encapsulation header of plain CDR, little endian, no options (what Fast DDS writes).
CDR_LE_HEADER = b'\x00\x01\x00\x00'

_PAD = tuple(bytes(k) for k in range(8))
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_STAMP_LEN = struct.Struct('<iII')
_SIX_DOUBLES = struct.Struct('<6d')
_NO_VALUES = np.empty(0)
_NO_VALUES.flags.writeable = False


class _TruncatedError(Exception):
    """Raised inside the decoders when a length points past the end of the data."""


def check_header(data: bytes | memoryview) -> None:
    """Raise :class:`BagError` unless ``data`` starts with a little-endian plain-CDR header."""
    if len(data) < 4:
        raise BagError(f'CDR data of {len(data)} bytes is shorter than its 4-byte header')
    if data[0] != 0 or data[1] != 1:
        kind = bytes(data[:2]).hex()
        raise BagError(f'CDR encapsulation 0x{kind} is not supported (only 0x0001, plain CDR '
                       'little endian, as ROS 2 Fast DDS writes it)')


def _write_string(out: bytearray, value: str) -> None:
    try:
        raw = value.encode('utf-8') + b'\x00'
    except UnicodeEncodeError:
        raise BagError(f'string {value!r} cannot be encoded as UTF-8') from None
    out += _PAD[(4 - len(out)) % 4]
    out += _U32.pack(len(raw))
    out += raw


def _header(stamp_ns: int, frame_id: str) -> bytearray:
    stamp = int(stamp_ns)
    out = bytearray(CDR_LE_HEADER)
    out += _STAMP.pack(stamp // 1_000_000_000, stamp % 1_000_000_000)
    _write_string(out, frame_id)
    return out


def encode_wrench_stamped(stamp_ns: int, force: Any, torque: Any = (0.0, 0.0, 0.0), *,
                          frame_id: str = '') -> bytes:
    """CDR of a ``geometry_msgs/msg/WrenchStamped`` (byte-identical to rclpy's)."""
    out = _header(stamp_ns, frame_id)
    out += _PAD[(4 - len(out)) % 8]
    fx, fy, fz = (float(x) for x in force)
    tx, ty, tz = (float(x) for x in torque)
    out += _SIX_DOUBLES.pack(fx, fy, fz, tx, ty, tz)
    return bytes(out)


def encode_clock(stamp_ns: int) -> bytes:
    """CDR of a ``rosgraph_msgs/msg/Clock`` (byte-identical to rclpy's)."""
    stamp = int(stamp_ns)
    return CDR_LE_HEADER + _STAMP.pack(stamp // 1_000_000_000, stamp % 1_000_000_000)


# --- sensor_msgs/msg/JointState ---------------------------------------------------------------

class JointStateMessage(NamedTuple):
    """One decoded ``sensor_msgs/msg/JointState``.

    Attributes
    ----------
    stamp_ns
        ``header.stamp`` in nanoseconds (``sec * 10**9 + nanosec``).
    frame_id
        ``header.frame_id``.
    names
        Joint names.
    position, velocity, effort
        Arrays as sent (rad or m; rad/s or m/s; N m or N), each of length ``len(names)`` or 0.
    """

    stamp_ns: int
    frame_id: str
    names: tuple[str, ...]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    effort: NDArray[np.float64]


@dataclass(frozen=True)
class JointStateArrays:
    """Many JointState messages as arrays, columns in the order of :attr:`names`.

    Attributes
    ----------
    names
        Joint names, ``J`` of them.
    stamp_ns
        ``(N,)`` int64, ``header.stamp`` in ns.
    position, velocity, effort
        ``(N, J)`` float64; NaN where a message sent an empty array.
    log_time_ns
        ``(N,)`` int64 receive (log) times when read from a bag, else ``None``.
    """

    names: tuple[str, ...]
    stamp_ns: NDArray[np.int64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    effort: NDArray[np.float64]
    log_time_ns: NDArray[np.int64] | None = None

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])


class JointStateLayout(NamedTuple):
    """One decoded JointState and where its parts are in the CDR bytes."""

    message: JointStateMessage
    counts: tuple[int, ...]          # lengths of position, velocity, effort
    data_offsets: tuple[int, ...]    # where their data start
    spans: tuple[tuple[int, int], ...]  # byte ranges that must match for the same layout
    end: int                         # end of the last field


def joint_state_layout(data: bytes | memoryview) -> JointStateLayout:
    """Decode one JointState and say where its fields are (what the bulk decoder, and the
    nodes' fixed-layout codec, compare messages by).

    Raises
    ------
    BagError
        If the data is not little-endian CDR or ends early.
    """
    check_header(data)
    size = len(data)
    spans = [(0, 2)]
    try:
        sec, nanosec, length = _STAMP_LEN.unpack_from(data, 4)
        offset = 16 + length
        if offset > size:
            raise _TruncatedError('header.frame_id')
        spans.append((12, offset))
        frame_id = str(data[16:offset - 1], 'utf-8') if length else ''
        offset += (4 - offset) % 4
        (n_names,) = _U32.unpack_from(data, offset)
        spans.append((offset, offset + 4))
        offset += 4
        if n_names > size - offset:
            raise _TruncatedError(f'{n_names} names')
        names = []
        for _ in range(n_names):
            offset += (4 - offset) % 4
            (length,) = _U32.unpack_from(data, offset)
            stop = offset + 4 + length
            if stop > size:
                raise _TruncatedError('a joint name')
            spans.append((offset, stop))
            names.append(str(data[offset + 4:stop - 1], 'utf-8') if length else '')
            offset = stop
        arrays, counts, starts = [], [], []
        for _ in range(3):
            offset += (4 - offset) % 4
            (count,) = _U32.unpack_from(data, offset)
            spans.append((offset, offset + 4))
            offset += 4
            if count:
                offset += (4 - offset) % 8
                if offset + 8 * count > size:
                    raise _TruncatedError(f'an array of {count} values')
                arrays.append(np.frombuffer(data, '<f8', count, offset).copy())
            else:
                arrays.append(_NO_VALUES)
            counts.append(count)
            starts.append(offset)
            offset += 8 * count
    except (struct.error, _TruncatedError) as exc:
        raise BagError(f'JointState CDR of {size} bytes ends early ({exc})') from None
    except UnicodeDecodeError as exc:
        raise BagError(f'JointState CDR holds a name that is not UTF-8: {exc}') from None
    message = JointStateMessage(sec * 1_000_000_000 + nanosec, frame_id, tuple(names), *arrays)
    return JointStateLayout(message, tuple(counts), tuple(starts), tuple(spans), offset)


def decode_joint_state(data: bytes | memoryview) -> JointStateMessage:
    """Decode one ``sensor_msgs/msg/JointState`` from CDR bytes.

    Raises
    ------
    BagError
        If the data is not little-endian CDR or ends early.
    """
    return joint_state_layout(data).message


_PREFIXES: dict[tuple[str, tuple[str, ...]], bytes] = {}


def _joint_state_prefix(frame_id: str, names: tuple[str, ...]) -> bytes:
    """CDR of ``header.frame_id`` and ``name`` (everything between stamp and position)."""
    key = (frame_id, names)
    prefix = _PREFIXES.get(key)
    if prefix is None:
        out = bytearray(CDR_LE_HEADER + bytes(8))
        _write_string(out, frame_id)
        out += _PAD[(4 - len(out)) % 4]
        out += _U32.pack(len(names))
        for name in names:
            _write_string(out, name)
        prefix = bytes(out[12:])
        if len(_PREFIXES) > 256:
            _PREFIXES.clear()
        _PREFIXES[key] = prefix
    return prefix


def encode_joint_state(stamp_ns: int, names: Sequence[str], position: Any = (),
                       velocity: Any = (), effort: Any = (), *, frame_id: str = '') -> bytes:
    """Encode a ``sensor_msgs/msg/JointState`` to CDR bytes (the inverse of
    :func:`decode_joint_state`; rclpy reads it back equal; padding is zeroed, where Fast DDS
    leaves it uninitialised).

    Parameters
    ----------
    stamp_ns
        ``header.stamp`` in ns.
    names
        Joint names.
    position, velocity, effort
        Sequences or arrays of length ``len(names)`` or 0.
    frame_id
        ``header.frame_id``.
    """
    stamp = int(stamp_ns)
    out = bytearray(CDR_LE_HEADER)
    out += _STAMP.pack(stamp // 1_000_000_000, stamp % 1_000_000_000)
    out += _joint_state_prefix(frame_id, tuple(names))
    for values in (position, velocity, effort):
        raw = np.ascontiguousarray(values, dtype='<f8').tobytes() if len(values) else b''
        out += _PAD[(4 - len(out)) % 4]
        out += _U32.pack(len(raw) // 8)
        if raw:
            out += _PAD[(4 - len(out)) % 8]
            out += raw
    return bytes(out)


def _empty_arrays(names: tuple[str, ...]) -> JointStateArrays:
    empty = np.empty((0, len(names)))
    return JointStateArrays(names, np.empty(0, np.int64), empty, empty.copy(), empty.copy())


def decode_joint_states(buffer: Any, offsets: NDArray[np.integer] | Sequence[int],
                        lengths: NDArray[np.integer] | Sequence[int], *,
                        names: Sequence[str] | None = None,
                        block: int = 65536) -> JointStateArrays:
    """Decode many JointState messages held in one buffer.

    Parameters
    ----------
    buffer
        Bytes-like object (``bytes``, ``mmap``, uint8 array) holding the messages.
    offsets, lengths
        ``(N,)`` start (of the CDR header) and size in bytes of each message in ``buffer``.
    names
        Column order; default: the first message's names.  Messages naming the same joints in
        another order are mapped by name.
    block
        Messages gathered per NumPy operation (bounds the temporary memory).

    Returns
    -------
    JointStateArrays
        In input order; ``log_time_ns`` is ``None``.

    Raises
    ------
    BagError
        If a message cannot be decoded, names other joints, or has arrays of a length other
        than ``len(names)`` or 0.
    """
    buf = buffer if isinstance(buffer, np.ndarray) else np.frombuffer(buffer, dtype=np.uint8)
    offs = np.asarray(offsets, dtype=np.int64)
    lens = np.asarray(lengths, dtype=np.int64)
    if offs.shape != lens.shape or offs.ndim != 1:
        raise BagError('offsets and lengths must be 1-D arrays of the same length')
    n = offs.shape[0]
    if n and (offs.min() < 0 or int((offs + lens).max()) > buf.shape[0] or lens.min() < 0):
        raise BagError('a message offset or length lies outside the buffer')
    if n == 0:
        return _empty_arrays(tuple(names or ()))
    first = joint_state_layout(memoryview(buf[offs[0]:offs[0] + lens[0]]))
    columns = tuple(names) if names is not None else first.message.names
    if not columns and any(first.counts):
        raise BagError('JointState messages without joint names cannot be mapped by name')
    joints = len(columns)
    stamp = np.zeros(n, np.int64)
    arrays = [np.full((n, joints), np.nan) for _ in range(3)]
    todo = np.ones(n, dtype=bool)
    same = (first.message.names == columns
            and all(count in (0, joints) for count in first.counts))
    if same:
        width = first.end
        # Rows of ``wide`` bytes (a multiple of 8) from each message start; the bytes that
        # fix the layout (header, frame id, names, array counts; not the padding, which
        # Fast DDS leaves uninitialised) are compared 8 at a time under a mask: about 10x
        # faster than gathering them column by column.
        wide = -(-width // 8) * 8
        fits = (lens >= width) & (offs + wide <= buf.shape[0])
        mask = np.zeros(wide, np.uint8)
        for a, b in first.spans:
            mask[a:b] = 0xFF
        reference = np.zeros(wide, np.uint8)
        reference[:width] = buf[int(offs[0]):int(offs[0]) + width]
        mask64 = mask.view('<u8')
        reference64 = (reference & mask).view('<u8')
        candidates = np.flatnonzero(fits)
        # (messages too close to the buffer's end for a row of ``wide`` bytes go one by one)
        windows = (np.lib.stride_tricks.sliding_window_view(buf, wide) if candidates.size
                   else None)
        for lo in range(0, candidates.shape[0], block):
            idx = candidates[lo:lo + block]
            rows = windows[offs[idx]]
            good = ~((rows.view('<u8') & mask64) != reference64).any(axis=1)
            if good.all():
                if idx[-1] - idx[0] + 1 == idx.shape[0]:
                    idx = slice(int(idx[0]), int(idx[-1]) + 1)  # the common case: no scatter
            else:
                idx, rows = idx[good], rows[good]
            words = rows.view('<u4')
            stamp[idx] = words[:, 1].view('<i4').astype(np.int64) * 1_000_000_000 + words[:, 2]
            for k in range(3):
                if first.counts[k]:
                    a = first.data_offsets[k]
                    arrays[k][idx] = np.ascontiguousarray(rows[:, a:a + 8 * joints]).view('<f8')
            todo[idx] = False
    index = {name: j for j, name in enumerate(columns)}
    for i in np.flatnonzero(todo):
        try:
            msg = joint_state_layout(memoryview(buf[offs[i]:offs[i] + lens[i]])).message
        except BagError as exc:
            raise BagError(f'JointState message {i}: {exc}') from None
        if set(msg.names) != set(columns) or len(msg.names) != joints:
            raise BagError(f'JointState message {i} names joints {list(msg.names)}, '
                           f'not {list(columns)}')
        order = [index[name] for name in msg.names]
        stamp[i] = msg.stamp_ns
        for k, values in enumerate((msg.position, msg.velocity, msg.effort)):
            if values.shape[0] == joints:
                arrays[k][i, order] = values
            elif values.shape[0]:
                raise BagError(f'JointState message {i} has {values.shape[0]} values for '
                               f'{joints} joints')
    return JointStateArrays(columns, stamp, arrays[0], arrays[1], arrays[2])
