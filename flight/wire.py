"""Fast paths for the MAVLink packets that cross the link on every tick.

pymavlink's generated codec builds a message object per packet (about 7 us to
decode and 4 us to pack here), which on the control loop's hot path costs
more than the controller.  These functions use the *same* dialect tables
(each message class's ``struct`` format, ``crc_extra`` and field order), and
the same CRC (``fastcrc``, pymavlink's own accelerator), but return and take
plain tuples.  They cover unsigned MAVLink 2 frames only: anything else
(signed frames, MAVLink 1, unknown ids) returns ``None`` so the caller falls
back to ``MAVLink.decode`` / ``msg.pack``, which handle every case.

Tests pin both directions byte for byte against pymavlink.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

try:
    from fastcrc import crc16 as _crc16

    def _x25(data: bytes | bytearray) -> int:
        return int(_crc16.mcrf4xx(bytes(data)))
except ImportError:  # pragma: no cover - fastcrc is a declared dependency

    def _x25(data: bytes | bytearray) -> int:
        return int(mavlink2.x25crc(bytearray(data)).crc)


__all__ = ["BadFrame", "FrameCodec"]

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class BadFrame(ValueError):
    """A frame whose checksum does not match its contents."""


class _Kind:
    __slots__ = ("crc_extra", "msg_id", "size", "unpacker")

    def __init__(self, msg_id: int) -> None:
        cls = mavlink2.mavlink_map[msg_id]
        self.msg_id = msg_id
        self.unpacker: struct.Struct = cls.unpacker
        self.size = cls.unpacker.size
        self.crc_extra = cls.crc_extra


class FrameCodec:
    """Tuple-level pack and unpack for a chosen set of message ids.

    Parameters
    ----------
    mav:
        The pymavlink codec whose system/component ids, sequence counter and
        signing state are shared (packing advances ``mav.seq``).
    msg_ids:
        Which messages get the fast path.
    """

    def __init__(self, mav: Any, msg_ids: tuple[int, ...]) -> None:
        self._mav = mav
        self._kinds = {i: _Kind(i) for i in msg_ids}

    def unpack(self, frame: bytearray) -> tuple[int, int, int, tuple[Any, ...]] | None:
        """``(msg_id, system, component, values)`` of an unsigned MAVLink 2 frame on the fast path.

        ``values`` are the fields flattened in wire order (the order of the
        message class's ``ordered_fieldnames``, arrays expanded), with the
        truncated tail zero-filled.  ``None`` means "decode it with pymavlink".

        Raises
        ------
        BadFrame
            The CRC does not match.
        """
        if frame[0] != 0xFD or frame[2] != 0:
            return None
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        kind = self._kinds.get(msg_id)
        if kind is None:
            return None
        length = frame[1]
        end = 10 + length
        if len(frame) != end + 2:
            return None
        check = bytearray(frame[1:end])
        check.append(kind.crc_extra)
        if _x25(check) != (frame[end] | (frame[end + 1] << 8)):
            raise BadFrame(f"bad CRC in message {msg_id}")
        payload = bytes(frame[10:end])
        if length < kind.size:
            payload += bytes(kind.size - length)
        elif length > kind.size:
            payload = payload[: kind.size]
        return msg_id, frame[5], frame[6], kind.unpacker.unpack(payload)

    def pack(self, msg_id: int, *values: Any) -> bytes | None:
        """The frame of ``msg_id`` with ``values`` in wire order; ``None`` when signing is on."""
        mav = self._mav
        if mav.signing.sign_outgoing:
            return None
        kind = self._kinds[msg_id]
        payload = kind.unpacker.pack(*values)
        length = len(payload)
        while length > 1 and payload[length - 1] == 0:
            length -= 1  # MAVLink 2 truncates trailing zero bytes
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        frame = bytearray(_HEADER.pack(0xFD, length, 0, 0, seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16))
        frame += payload[:length]
        check = bytearray(frame[1:])
        check.append(kind.crc_extra)
        frame += _CRC.pack(_x25(check))
        return bytes(frame)
