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

    _mcrf4xx = _crc16.mcrf4xx

    def _x25(data: bytes | bytearray | memoryview, initial: int | None = None) -> int:
        return int(_mcrf4xx(data, initial))
except ImportError:  # pragma: no cover - fastcrc is a declared dependency

    def _x25(data: bytes | bytearray | memoryview, initial: int | None = None) -> int:
        crc = mavlink2.x25crc(b"")
        if initial is not None:
            crc.crc = initial
        crc.accumulate(bytearray(data))
        return int(crc.crc)


__all__ = ["BadFrame", "FrameCodec", "Hot", "pack_frame", "split_frames"]

_HEADER = struct.Struct("<BBBBBBBHB")
_HEADER_V1 = struct.Struct("<BBBBBB")
_CRC = struct.Struct("<H")

Hot = tuple[int, int, int, tuple[Any, ...]]
"""A frame on the fast path: ``(msg_id, system, component, values)``."""


class BadFrame(ValueError):
    """A frame whose checksum does not match its contents."""


class _Kind:
    __slots__ = ("crc_extra", "extra", "msg_id", "size", "unpacker", "zeros")

    def __init__(self, msg_id: int) -> None:
        cls = mavlink2.mavlink_map[msg_id]
        self.msg_id = msg_id
        self.unpacker: struct.Struct = cls.unpacker
        self.size = cls.unpacker.size
        self.crc_extra = cls.crc_extra
        self.extra = bytes((cls.crc_extra,))
        self.zeros = bytes(self.size)


def pack_frame(msg_id: int, payload: bytes, *, system: int, component: int, seq: int = 0, version: int = 2,
               crc_extra: int | None = None) -> bytes:
    """An unsigned MAVLink frame of ``msg_id`` around ``payload`` (the fields packed in wire order).

    The payload is framed as given, whatever its fields hold (NaN, a wrong
    target...): this is how a fuzzer or a test builds frames that pymavlink's
    encoder would refuse or never make.  MAVLink 2 drops the payload's
    trailing zero bytes, as its senders must; MAVLink 1 (``version=1``, ids
    below 256) sends it whole.  ``crc_extra`` defaults to the dialect's for
    ``msg_id`` (give one for an id the dialect does not define).

    Raises
    ------
    KeyError
        ``msg_id`` is not in the dialect and no ``crc_extra`` is given.
    ValueError
        A MAVLink 1 frame of an id above 255, or a payload over 255 bytes.
    """
    extra = mavlink2.mavlink_map[msg_id].crc_extra if crc_extra is None else crc_extra
    if version == 1:
        if msg_id > 255 or len(payload) > 255:
            raise ValueError(f"MAVLink 1 carries ids up to 255 and payloads up to 255 bytes, not {msg_id}/{len(payload)}")
        header = _HEADER_V1.pack(0xFE, len(payload), seq & 0xFF, system, component, msg_id)
    else:
        payload = payload.rstrip(b"\0") or b"\0"
        if len(payload) > 255:
            raise ValueError(f"a MAVLink 2 payload holds up to 255 bytes, not {len(payload)}")
        header = _HEADER.pack(0xFD, len(payload), 0, 0, seq & 0xFF, system, component, msg_id & 0xFFFF, msg_id >> 16)
    body = header + payload
    return body + _CRC.pack(_x25(bytes((extra,)), _x25(memoryview(body)[1:])))


def split_frames(data: bytes) -> tuple[list[bytearray], int]:
    """Cut a datagram into whole MAVLink frames, skipping garbage.

    Returns the frames (v1 or v2, signed or not, CRC not yet checked) and the
    number of garbage runs skipped.  Decoding each frame with
    ``MAVLink.decode`` (which checks CRC and signature) is about twice as fast
    as pymavlink's byte-by-byte ``parse_buffer`` for the same result.
    """
    items, garbage, _ = _parse(data, {})
    return [bytearray(frame) for frame, _ in items], garbage


def _parse(data: bytes, kinds: dict[int, _Kind]) -> tuple[list[tuple[bytes, Hot | None]], int, int]:
    items: list[tuple[bytes, Hot | None]] = []
    garbage = bad = 0
    i, n = 0, len(data)
    view = memoryview(data)
    skipping = False
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 3 <= n:
            length = data[i + 1]
            flags = data[i + 2]
            size = 12 + length + (13 if flags & 1 else 0)
        elif magic == 0xFE and i + 2 <= n:
            length = flags = -1
            size = 8 + data[i + 1]
        else:
            if not skipping:
                garbage += 1
                skipping = True
            i += 1
            continue
        if i + size > n:
            garbage += 1  # a truncated frame at the end of the datagram
            break
        skipping = False
        hot = None
        kind = kinds.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)) if flags == 0 else None
        if kind is not None:
            end = i + 10 + length
            if _x25(kind.extra, _x25(view[i + 1 : end])) != data[end] | (data[end + 1] << 8):
                bad += 1
                i += size
                continue
            if length == kind.size:
                values = kind.unpacker.unpack_from(data, i + 10)
            else:  # MAVLink 2 drops trailing zero bytes (and a newer sender may add extensions)
                values = kind.unpacker.unpack((data[i + 10 : end] + kind.zeros)[: kind.size])
            hot = (kind.msg_id, data[i + 5], data[i + 6], values)
        items.append((data[i : i + size], hot))
        i += size
    return items, garbage, bad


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

    def parse(self, data: bytes) -> tuple[list[tuple[bytes, Hot | None]], int, int]:
        """Cut a datagram into frames and unpack those on the fast path.

        Returns ``(items, garbage, bad)``: one ``(frame, hot)`` per whole frame in
        order, where ``hot`` is the frame unpacked as :meth:`unpack` does, or
        ``None`` for a frame to decode with pymavlink (signed, MAVLink 1, not on
        the fast path; wrap it in a ``bytearray`` for ``MAVLink.decode``); the
        garbage runs skipped (as :func:`split_frames`); and the fast-path frames
        dropped for a bad CRC (not in ``items``).
        """
        return _parse(data, self._kinds)

    def unpack(self, frame: bytes | bytearray) -> Hot | None:
        """``(msg_id, system, component, values)`` of an unsigned MAVLink 2 frame on the fast path.

        ``values`` are the fields flattened in wire order (the order of the
        message class's ``ordered_fieldnames``, arrays expanded), with the
        truncated tail zero-filled.  ``None`` means "decode it with pymavlink".

        Raises
        ------
        BadFrame
            The CRC does not match.
        """
        if len(frame) < 12 or frame[0] != 0xFD or frame[2] != 0 or len(frame) != 12 + frame[1]:
            return None
        items, _, bad = _parse(bytes(frame), self._kinds)
        if bad:
            raise BadFrame(f"bad CRC in message {frame[7] | (frame[8] << 8) | (frame[9] << 16)}")
        return items[0][1] if items else None

    def pack(self, msg_id: int, *values: Any) -> bytes | None:
        """The frame of ``msg_id`` with ``values`` in wire order; ``None`` when signing is on."""
        mav = self._mav
        if mav.signing.sign_outgoing:
            return None
        kind = self._kinds[msg_id]
        payload = kind.unpacker.pack(*values).rstrip(b"\0") or b"\0"  # MAVLink 2 truncates trailing zero bytes
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        frame = _HEADER.pack(0xFD, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16) + payload
        return frame + _CRC.pack(_x25(kind.extra, _x25(memoryview(frame)[1:])))
