"""CDR encoding and decoding of ROS 2 messages without rclpy, and a bulk JointState decoder.

ROS 2 (rmw_fastrtps, Jazzy) serializes messages as plain CDR (XCDR1): a 4-byte encapsulation
header ``00 01 00 00`` (little endian, options ignored), then the fields in definition order.
Every primitive of size ``s`` is aligned to a multiple of ``s`` counted from the end of the
header (8-byte types included, as in XCDR1); a string is a ``uint32`` length that counts the
terminating NUL, the bytes and the NUL; a sequence is a ``uint32`` count then its elements, and
an empty sequence adds no padding.  Fast DDS leaves padding bytes uninitialised and may append
a few spare bytes after the last field, so decoders here ignore both.

:class:`Codec` compiles one message type's definition (see
:func:`~backhoe_dob.bag.schemas.parse_message_definition`) into straight-line Python, the way
rosbags' serde does: runs of fixed-size fields become one :class:`struct.Struct` call with the
padding worked out at compile time wherever the offset's alignment is known.

For ``sensor_msgs/msg/JointState``, :func:`decode_joint_state` decodes one message straight to
NumPy arrays and :func:`decode_joint_states` decodes many at once: messages whose layout
(frame id, joint names, array lengths) equals the first one's are copied out as fixed-size
rows of the buffer with one NumPy gather per block, and only the others are decoded one by one.
"""
from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .schemas import BagError, Field, message_definition, parse_message_definition, short_msgtype

#: Encapsulation header written by :meth:`Codec.encode` (CDR, little endian, no options).
CDR_LE_HEADER = b'\x00\x01\x00\x00'

_PRIMITIVES: dict[str, tuple[str, int, str]] = {
    # .msg type: (struct code, size, numpy dtype)
    'bool': ('?', 1, '?'), 'byte': ('B', 1, 'u1'), 'char': ('B', 1, 'u1'),
    'int8': ('b', 1, 'i1'), 'uint8': ('B', 1, 'u1'), 'int16': ('h', 2, '<i2'),
    'uint16': ('H', 2, '<u2'), 'int32': ('i', 4, '<i4'), 'uint32': ('I', 4, '<u4'),
    'int64': ('q', 8, '<i8'), 'uint64': ('Q', 8, '<u8'), 'float32': ('f', 4, '<f4'),
    'float64': ('d', 8, '<f8'),
}
_PAD = tuple(bytes(k) for k in range(8))
_MISSING = object()
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_STAMP_LEN = struct.Struct('<iII')
_NO_VALUES = np.empty(0)
_NO_VALUES.flags.writeable = False


class _TruncatedError(Exception):
    """Raised inside generated decoders when a length points past the end of the data."""


def check_header(data: bytes | memoryview) -> None:
    """Raise :class:`BagError` unless ``data`` starts with a little-endian plain-CDR header."""
    if len(data) < 4:
        raise BagError(f'CDR data of {len(data)} bytes is shorter than its 4-byte header')
    if data[0] != 0 or data[1] != 1:
        kind = bytes(data[:2]).hex()
        raise BagError(f'CDR encapsulation 0x{kind} is not supported (only 0x0001, plain CDR '
                       'little endian, as ROS 2 Fast DDS writes it)')


# --- helpers the generated code calls -------------------------------------------------------

def _get(obj: Any, name: str) -> Any:
    if type(obj) is dict:
        return obj.get(name)
    value = getattr(obj, name, _MISSING)
    if value is _MISSING:
        return obj.get(name) if isinstance(obj, Mapping) else None
    return value


def _get_byte(obj: Any, name: str) -> Any:
    value = _get(obj, name)
    if isinstance(value, (bytes, bytearray, str)) and len(value) == 1:
        return ord(value)
    return 0 if value is None else value


def _get_num(obj: Any, name: str) -> Any:
    value = _get(obj, name)
    return 0 if value is None else value


def _get_struct(obj: Any, name: str) -> Any:
    value = _get(obj, name)
    return {} if value is None else value


def _get_seq(obj: Any, name: str) -> Any:
    value = _get(obj, name)
    return () if value is None else value


def _str_bytes(value: Any) -> bytes:
    if value is None:
        return b'\x00'
    if isinstance(value, (bytes, bytearray)):
        return bytes(value) + b'\x00'
    try:
        return str(value).encode('utf-8') + b'\x00'
    except UnicodeEncodeError:
        raise BagError(f'string {value!r} cannot be encoded as UTF-8') from None


def _write_string(out: bytearray, value: Any) -> None:
    raw = _str_bytes(value)
    out += _PAD[(4 - len(out)) % 4]
    out += _U32.pack(len(raw))
    out += raw


def _seq_bytes(value: Any, code: str, dtype: str) -> bytes:
    if isinstance(value, np.ndarray):
        return np.ascontiguousarray(value, dtype=dtype).tobytes()
    if code in 'Bb' and isinstance(value, (bytes, bytearray)):
        return bytes(value)
    return struct.pack(f'<{len(value)}{code}', *value)


def _check_len(value: Any, size: int, name: str, exact: bool) -> Any:
    if (len(value) != size) if exact else (len(value) > size):
        relation = 'exactly' if exact else 'at most'
        raise BagError(f'field {name!r} needs {relation} {size} elements, got {len(value)}')
    return value


def _fixed(obj: Any, name: str, size: int, default: Any) -> Any:
    value = _get(obj, name)
    if value is None:
        return (default,) * size
    return _check_len(value, size, name, True)


def _read_string(data: Any, offset: int) -> tuple[str, int]:
    (size,) = _U32.unpack_from(data, offset)
    offset += 4
    if size == 0:
        return '', offset
    end = offset + size
    if end > len(data):
        raise _TruncatedError(f'a string of {size} bytes at byte {offset - 4} runs past the end')
    return str(data[offset:end - 1], 'utf-8'), end


def _read_strings(data: Any, offset: int, count: int) -> tuple[list[str], int]:
    if count > len(data) - offset:
        raise _TruncatedError(f'{count} strings cannot fit in {len(data) - offset} bytes')
    values = []
    for _ in range(count):
        offset += (4 - offset) % 4
        value, offset = _read_string(data, offset)
        values.append(value)
    return values, offset


def _read_array(data: Any, offset: int, count: int, size: int,
                dtype: str) -> tuple[NDArray[Any], int]:
    if count == 0:  # an empty sequence is not aligned
        return np.empty(0, dtype=dtype), offset
    if size > 1:
        offset += (4 - offset) % size
    end = offset + count * size
    if end > len(data):
        raise _TruncatedError(f'an array of {count} x {size} bytes at byte {offset} runs past '
                              'the end')
    return np.frombuffer(data, dtype=dtype, count=count, offset=offset).copy(), end


def _check_count(data: Any, offset: int, count: int) -> None:
    if count > len(data) - offset:
        raise _TruncatedError(f'{count} elements cannot fit in {len(data) - offset} bytes')


# --- code generation --------------------------------------------------------------------------

class _Namespace:
    """Constants, helpers and generated functions shared by one codec's generated code."""

    def __init__(self) -> None:
        self.values: dict[str, Any] = {
            'BagError': BagError, '_PAD': _PAD, '_U32': _U32, '_get': _get, '_fixed': _fixed,
            '_get_num': _get_num, '_get_byte': _get_byte, '_get_struct': _get_struct,
            '_get_seq': _get_seq,
            '_str_bytes': _str_bytes, '_write_string': _write_string, '_seq_bytes': _seq_bytes,
            '_check_len': _check_len, '_read_string': _read_string, '_read_strings': _read_strings,
            '_read_array': _read_array, '_check_count': _check_count,
        }
        self.sources: list[str] = []
        self.counter = 0

    def const(self, value: Any) -> str:
        self.counter += 1
        name = f'_c{self.counter}'
        self.values[name] = value
        return name

    def tmp(self) -> str:
        self.counter += 1
        return f'_v{self.counter}'


class _Block:
    """Lines of one generated function plus what is known of the offset's alignment.

    The offset (counted from the end of the CDR header) is known to be ``res`` modulo ``mod``
    (``mod`` in 1, 2, 4, 8); padding is static while ``mod`` covers the alignment needed.
    """

    def __init__(self, ns: _Namespace, indent: int, mod: int) -> None:
        self.ns = ns
        self.lines: list[str] = []
        self.indent = '    ' * indent
        self.mod, self.res = mod, 0
        self.fmt: list[str] = []
        self.items: list[str] = []

    def line(self, text: str) -> None:
        self.lines.append(self.indent + text)

    def unknown(self, mod: int = 1) -> None:
        self.mod, self.res = mod, 0


class _Encoder(_Block):
    def align(self, size: int) -> None:
        if size == 1:
            return
        if self.mod >= size:
            pad = (-self.res) % size
            if pad:
                self.fmt.append(f'{pad}x')
                self.res = (self.res + pad) % self.mod
        else:
            self.flush()
            self.line(f'out += _PAD[(4 - len(out)) % {size}]')
            self.mod, self.res = size, 0

    def prim(self, code: str, size: int, expr: str, count: int = 1) -> None:
        self.align(size)
        self.fmt.append(code if count == 1 else f'{count}{code}')
        self.items.append(expr if count == 1 else f'*{expr}')
        self.res = (self.res + size * count) % self.mod

    def flush(self) -> None:
        if self.items:
            packer = self.ns.const(struct.Struct('<' + ''.join(self.fmt)))
            self.line(f'out += {packer}.pack({", ".join(self.items)})')
        elif self.fmt:
            self.line(f'out += bytes({struct.calcsize("<" + "".join(self.fmt))})')
        self.fmt, self.items = [], []


class _Decoder(_Block):
    def align(self, size: int) -> None:
        if size == 1:
            return
        if self.mod >= size:
            pad = (-self.res) % size
            if pad:
                self.fmt.append(f'{pad}x')
                self.res = (self.res + pad) % self.mod
        else:
            self.flush()
            self.line(f'o += (4 - o) % {size}')
            self.mod, self.res = size, 0

    def prim(self, code: str, size: int, target: str) -> None:
        self.align(size)
        self.fmt.append(code)
        self.items.append(target)
        self.res = (self.res + size) % self.mod

    def flush(self) -> None:
        if self.fmt:
            unpacker = struct.Struct('<' + ''.join(self.fmt))
            if self.items:
                targets = ', '.join(self.items) + (',' if len(self.items) == 1 else '')
                self.line(f'{targets} = {self.ns.const(unpacker)}.unpack_from(b, o)')
            elif unpacker.size:
                self.line(f'if o + {unpacker.size} > len(b): raise _Trunc("padding")')
            self.line(f'o += {unpacker.size}')
        self.fmt, self.items = [], []


class Codec:
    """Encoder and decoder of one ROS 2 message type, compiled from its definition.

    Parameters
    ----------
    msgtype
        ``pkg/msg/Type``.
    definition
        Concatenated ``ros2msg`` text (an MCAP Schema's data); default: the installed one,
        from :func:`~backhoe_dob.bag.schemas.message_definition`.

    Raises
    ------
    BagError
        If the definition cannot be parsed or uses ``wstring``.

    Notes
    -----
    :meth:`encode` takes nested dicts or objects with the fields as attributes (an rclpy
    message, a dataclass); a missing field encodes as zero, ``''``, empty or default-nested.
    NumPy arrays are accepted for arrays.  :meth:`decode` returns nested dicts; numeric arrays
    come back as NumPy arrays, string arrays and arrays of messages as lists.
    """

    def __init__(self, msgtype: str, definition: str | None = None) -> None:
        self.msgtype = msgtype
        text = message_definition(msgtype) if definition is None else definition
        self.fields = parse_message_definition(msgtype, text)
        self._root = short_msgtype(msgtype)
        self._ns = _Namespace()
        self._ns.values['_Trunc'] = _TruncatedError
        self._enc_names: dict[str, str] = {}
        self._dec_names: dict[str, str] = {}
        enc = _Encoder(self._ns, 1, 8)
        self._encode_fields(enc, self._root, 'm')
        enc.flush()
        dec = _Decoder(self._ns, 1, 8)
        value = self._decode_fields(dec, self._root)
        dec.flush()
        self._ns.sources.append('def _encode_root(m, out):\n'
                                + '\n'.join(enc.lines + ['    pass']))
        self._ns.sources.append('def _decode_root(b, o):\n'
                                + '\n'.join(dec.lines + [f'    return {value}, o']))
        self.source = '\n\n'.join(self._ns.sources)
        exec(compile(self.source, f'<cdr codec {msgtype}>', 'exec'), self._ns.values)  # noqa: S102
        self._encode_root: Callable[[Any, bytearray], None] = self._ns.values['_encode_root']
        self._decode_root: Callable[[Any, int], tuple[dict[str, Any], int]] = (
            self._ns.values['_decode_root'])

    # -- public -------------------------------------------------------------------------------

    def encode(self, message: Any) -> bytes:
        """Serialize ``message`` to CDR bytes (header included, padding zeroed).

        Raises
        ------
        BagError
            If a value does not fit its field (wrong type, out of range, wrong array length).
        """
        out = bytearray(CDR_LE_HEADER)
        try:
            self._encode_root(message, out)
        except BagError as exc:
            raise BagError(f'cannot encode {self.msgtype}: {exc}') from None
        except (struct.error, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise BagError(f'cannot encode {self.msgtype}: {exc}') from None
        return bytes(out)

    def decode(self, data: bytes | memoryview) -> dict[str, Any]:
        """Deserialize CDR bytes to nested dicts.

        Raises
        ------
        BagError
            If the data is not little-endian CDR or ends before the message does.
        """
        check_header(data)
        try:
            value, _ = self._decode_root(data, 4)
        except (struct.error, _TruncatedError, ValueError, UnicodeDecodeError) as exc:
            raise BagError(f'cannot decode {self.msgtype} from {len(data)} bytes: {exc}') from None
        return value

    # -- generation ---------------------------------------------------------------------------

    def _struct_fields(self, typename: str) -> tuple[Field, ...]:
        try:
            return self.fields[typename]
        except KeyError:
            raise BagError(f'the definition of {self.msgtype} lacks {typename}') from None

    def _enc_function(self, typename: str) -> str:
        """Name of a generated ``(obj, out)`` encoder of ``typename`` (no alignment known)."""
        if typename not in self._enc_names:
            name = '_enc_' + typename.replace('/', '__')
            self._enc_names[typename] = name
            block = _Encoder(self._ns, 1, 1)
            self._encode_fields(block, typename, 'm')
            block.flush()
            self._ns.sources.append(f'def {name}(m, out):\n'
                                    + '\n'.join(block.lines + ['    pass']))
        return self._enc_names[typename]

    def _dec_function(self, typename: str) -> str:
        """Name of a generated ``(b, o) -> (dict, o)`` decoder of ``typename``."""
        if typename not in self._dec_names:
            name = '_dec_' + typename.replace('/', '__')
            self._dec_names[typename] = name
            block = _Decoder(self._ns, 1, 1)
            value = self._decode_fields(block, typename)
            block.flush()
            self._ns.sources.append(f'def {name}(b, o):\n'
                                    + '\n'.join(block.lines + [f'    return {value}, o']))
        return self._dec_names[typename]

    def _encode_fields(self, blk: _Encoder, typename: str, obj: str) -> None:
        fields = self._struct_fields(typename)
        if not fields:
            blk.prim('B', 1, '0')  # rosidl adds 'uint8 structure_needs_at_least_one_member'
        for field in fields:
            name = repr(field.name)
            if field.type == 'wstring':
                raise BagError(f'{typename}.{field.name}: wstring fields are not supported')
            if not field.array:
                if field.type == 'string':
                    tmp = self._ns.tmp()
                    blk.line(f'{tmp} = _str_bytes(_get({obj}, {name}))')
                    blk.prim('I', 4, f'len({tmp})')
                    blk.flush()
                    blk.line(f'out += {tmp}')
                    blk.unknown()
                elif field.is_primitive:
                    code, size, _ = _PRIMITIVES[field.type]
                    getter = '_get_byte' if field.type in ('byte', 'char') else '_get_num'
                    blk.prim(code, size, f'{getter}({obj}, {name})')
                else:
                    tmp = self._ns.tmp()
                    blk.line(f'{tmp} = _get_struct({obj}, {name})')
                    self._encode_fields(blk, field.type, tmp)
                continue
            tmp = self._ns.tmp()
            if field.array == 'fixed':
                default = {'string': "''"}.get(field.type, '0' if field.is_primitive else '{}')
                blk.line(f'{tmp} = _fixed({obj}, {name}, {field.size}, {default})')
            else:
                blk.line(f'{tmp} = _get_seq({obj}, {name})')
                if field.array == 'bounded':
                    blk.line(f'_check_len({tmp}, {field.size}, {name}, False)')
                blk.prim('I', 4, f'len({tmp})')
            if field.type in _PRIMITIVES and field.array == 'fixed':
                code, size, _ = _PRIMITIVES[field.type]
                blk.prim(code, size, tmp, count=field.size or 0)
            elif field.type in _PRIMITIVES:
                code, size, dtype = _PRIMITIVES[field.type]
                blk.flush()
                if size > 1:
                    blk.line(f'if len({tmp}): out += _PAD[(4 - len(out)) % {size}]')
                blk.line(f'out += _seq_bytes({tmp}, {code!r}, {dtype!r})')
                blk.unknown(min(size, 4))
            else:
                blk.flush()
                item = self._ns.tmp()
                if field.type == 'string':
                    blk.line(f'for {item} in {tmp}: _write_string(out, {item})')
                else:
                    func = self._enc_function(field.type)
                    blk.line(f'for {item} in {tmp}: {func}({item}, out)')
                blk.unknown()

    def _decode_fields(self, blk: _Decoder, typename: str) -> str:
        fields = self._struct_fields(typename)
        if not fields:
            blk.prim('B', 1, '_')
        parts: list[str] = []
        for field in fields:
            if field.type == 'wstring':
                raise BagError(f'{typename}.{field.name}: wstring fields are not supported')
            tmp = self._ns.tmp()
            if not field.array:
                if field.type == 'string':
                    blk.align(4)
                    blk.flush()
                    blk.line(f'{tmp}, o = _read_string(b, o)')
                    blk.unknown()
                elif field.is_primitive:
                    code, size, _ = _PRIMITIVES[field.type]
                    blk.prim(code, size, tmp)
                else:
                    tmp = self._decode_fields(blk, field.type)
                parts.append(f'{field.name!r}: {tmp}')
                continue
            count = str(field.size)
            if field.array != 'fixed':
                count = self._ns.tmp()
                blk.prim('I', 4, count)
            blk.flush()
            if field.type in _PRIMITIVES:
                _, size, dtype = _PRIMITIVES[field.type]
                blk.line(f'{tmp}, o = _read_array(b, o, {count}, {size}, {dtype!r})')
                blk.unknown(min(size, 4) if field.array != 'fixed' else 1)
            elif field.type == 'string':
                blk.line(f'{tmp}, o = _read_strings(b, o, {count})')
                blk.unknown()
            else:
                func = self._dec_function(field.type)
                item = self._ns.tmp()
                blk.line(f'_check_count(b, o, {count})')
                blk.line(f'{tmp} = []')
                blk.line(f'for _ in range({count}):')
                blk.line(f'    {item}, o = {func}(b, o)')
                blk.line(f'    {tmp}.append({item})')
                blk.unknown()
            parts.append(f'{field.name!r}: {tmp}')
        return '{' + ', '.join(parts) + '}'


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


class _Layout(NamedTuple):
    message: JointStateMessage
    counts: tuple[int, ...]          # lengths of position, velocity, effort
    data_offsets: tuple[int, ...]    # where their data start
    spans: tuple[tuple[int, int], ...]  # byte ranges that must match for the same layout
    end: int                         # end of the last field


def _joint_state_layout(data: bytes | memoryview) -> _Layout:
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
    return _Layout(message, tuple(counts), tuple(starts), tuple(spans), offset)


def decode_joint_state(data: bytes | memoryview) -> JointStateMessage:
    """Decode one ``sensor_msgs/msg/JointState`` from CDR bytes.

    Raises
    ------
    BagError
        If the data is not little-endian CDR or ends early.
    """
    return _joint_state_layout(data).message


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
    :func:`decode_joint_state`; byte-identical to :meth:`Codec.encode`).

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
    first = _joint_state_layout(memoryview(buf[offs[0]:offs[0] + lens[0]]))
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
            msg = _joint_state_layout(memoryview(buf[offs[i]:offs[i] + lens[i]])).message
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
