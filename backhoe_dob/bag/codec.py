"""Any ROS 2 message to and from CDR, through ``mcap_ros2``, from its definition.

The bag layer's general codec: :meth:`BagWriter.write_message
<backhoe_dob.bag.writer.BagWriter.write_message>` encodes with :func:`encoder_for` (from the
installed definition, the one the bag's schema records), and ``decode`` of the MCAP and
``.db3`` readers with :func:`decoder_for` (from the definition recorded in the bag).  The
few types handled in bulk have hand-written codecs in :mod:`.cdr`, which are an order of
magnitude faster.  ``mcap_ros2``'s version is pinned in requirements.txt.
"""
from __future__ import annotations

from typing import Any

from .cdr import check_header
from .schemas import BagError, message_definition


def encoder_for(msgtype: str) -> Any:
    """``mcap_ros2``'s CDR encoder of ``msgtype`` from its installed definition (the one the
    bag's schema records).  ``serialize_dynamic`` is what ``mcap_ros2.writer.Writer`` encodes
    with; the version is pinned in requirements.txt."""
    from mcap_ros2._dynamic import serialize_dynamic

    try:
        return serialize_dynamic(msgtype, message_definition(msgtype))[msgtype]
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - a definition mcap_ros2 cannot parse
        raise BagError(f'cannot build an encoder for {msgtype}: {exc}') from None


def plain(value: Any) -> Any:
    """``value`` with NumPy arrays (and array.array) as lists, which mcap_ros2 encodes."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, bytes):  # rclpy's byte fields: b'\x02' for one, bytes for arrays
        return value[0] if len(value) == 1 else list(value)
    if hasattr(value, 'tolist') and not isinstance(value, str):
        return value.tolist()
    if hasattr(value, 'get_fields_and_field_types'):  # an rclpy message
        return {k: plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    return value


def decoder_for(msgtype: str, text: str) -> Any:
    """A function CDR bytes -> message (attributes as the fields; ``mcap_ros2``'s decoder
    for the definition ``text``) that raises :class:`BagError` on bad data."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    try:
        decode = DecoderFactory().decoder_for(
            'cdr', Schema(id=1, name=msgtype, encoding='ros2msg', data=text.encode('utf-8')))
    except Exception as exc:  # noqa: BLE001 - mcap_ros2 raises its own parse errors
        raise BagError(f'cannot use the definition of {msgtype}: '
                       f'{" ".join(str(exc).split())}') from None

    def decoder(data: bytes | memoryview) -> Any:
        check_header(data)
        try:
            return decode(bytes(data))
        except Exception as exc:  # noqa: BLE001 - truncated or wrong data, whatever it says
            raise BagError(f'cannot decode {msgtype} from {len(data)} bytes: '
                           f'{type(exc).__name__}: {exc}') from None
    return decoder
