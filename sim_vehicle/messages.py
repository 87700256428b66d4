"""The emulator's MAVLink codec: every message in and out as one wire-order tuple.

A message's fields are handled in one form only, the dialect's wire order
(``ordered_fieldnames``, arrays expanded, a truncated tail zero-filled), so
what a message means is written down once, where it is read or built
(:mod:`sim_vehicle.inbound`, :mod:`sim_vehicle.telemetry`).

* **In**: unsigned MAVLink 2 frames of the messages in the table are cut,
  checked and unpacked in one pass by :class:`flight.mavlink.wire.FrameCodec`;
  every other frame (signed, MAVLink 1, outside the table) is checked by
  pymavlink (CRC, and the signature with a key), then its payload is unpacked
  with the same table.  Both give the same :data:`Packet`.
* **Out**: :meth:`MessageCodec.pack` packs a wire-order tuple with the fast
  packer, or, when signing, builds the pymavlink message from the same tuple
  so that pymavlink signs it.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from flight.mavlink.wire import FrameCodec, split_frames

if TYPE_CHECKING:
    from sim_vehicle.emulator import EmulatorStats

__all__ = ["MessageCodec", "Packet", "Values", "wire_index"]

Values = tuple[Any, ...]
"""A message's fields in wire order (arrays expanded, a ``char[]`` field as one ``bytes``)."""

Packet = tuple[int, int, int, Values | None]
"""A received message: ``(msg_id, system, component, values)``; ``values`` is None outside the table."""


def wire_index(msg_id: int, field: str) -> int:
    """Position of ``field`` of message ``msg_id`` in its wire-order tuple (an array: its first element)."""
    cls = mavlink2.mavlink_map[msg_id]
    position = 0
    for name, length in zip(cls.ordered_fieldnames, cls.lengths, strict=True):
        if name == field:
            return position
        position += length
    raise KeyError(f"{cls.msgname} has no field {field!r}")


class _Layout:
    """One message of the table: its payload struct and its constructor's arguments as wire slices."""

    __slots__ = ("cls", "size", "slices", "unpacker", "zeros")

    def __init__(self, msg_id: int) -> None:
        cls = mavlink2.mavlink_map[msg_id]
        self.cls = cls
        self.unpacker: struct.Struct = cls.unpacker
        self.size = cls.unpacker.size
        self.zeros = bytes(self.size)
        # Wire field k spans values[start:start + length]; the constructor takes the fields in
        # ``fieldnames`` order, which is wire field ``orders[i]`` for argument i.
        spans = []
        start = 0
        for length in cls.lengths:
            spans.append((start, length))
            start += length
        self.slices: tuple[tuple[int, int], ...] = tuple(spans[order] for order in cls.orders)

    def message(self, values: Values) -> Any:
        """The pymavlink message holding ``values`` (for pymavlink to pack and sign)."""
        args = [values[start] if length == 1 else list(values[start : start + length])
                for start, length in self.slices]
        return self.cls(*args)

    def unpack(self, frame: bytes | bytearray) -> Values:
        """The wire-order values of a whole frame already checked by pymavlink."""
        header = 6 if frame[0] == 0xFE else 10
        payload = bytes(frame[header : header + frame[1]])
        return self.unpacker.unpack((payload + self.zeros)[: self.size])


class MessageCodec:
    """One link's codec for the messages in the table (``msg_ids``), in and out.

    Parameters
    ----------
    mav:
        The pymavlink codec of the link: system/component ids, sequence
        counter and signing state (packing advances ``mav.seq``).
    msg_ids:
        The table: the messages read or written as wire-order tuples.
    """

    __slots__ = ("_fast", "_layouts", "mav")

    def __init__(self, mav: Any, msg_ids: tuple[int, ...]) -> None:
        self.mav = mav
        self._fast = FrameCodec(mav, msg_ids)
        self._layouts = {msg_id: _Layout(msg_id) for msg_id in msg_ids}

    # ---------------------------------------------------------------- out
    def pack(self, msg_id: int, *values: Any) -> bytes:
        """The frame of ``msg_id`` holding ``values`` (wire order), signed when the link signs."""
        frame = self._fast.pack(msg_id, *values)
        if frame is None:  # signing: pymavlink signs the same values
            frame = self.pack_message(self._layouts[msg_id].message(values))
        return frame

    def pack_message(self, msg: Any) -> bytes:
        """The frame of a pymavlink message (the replies that are not in the table)."""
        mav = self.mav
        frame = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256  # pack() leaves the sequence alone (mav.send() would advance it)
        return frame

    # ----------------------------------------------------------------- in
    def decode(self, data: bytes, stats: EmulatorStats) -> tuple[list[Packet], bool]:
        """The packets of a datagram, in order, and whether one was correctly signed.

        Frames that fail their CRC, their length or (with a key) their
        signature are dropped and counted in ``stats``, and so are whole
        frames of ids the dialect does not define (``unknown_packets``).
        """
        mav = self.mav
        signing = mav.signing
        packets: list[Packet] = []
        signed = False
        if signing.secret_key is None:
            items, garbage, bad_crc = self._fast.parse(data)
            stats.bad_packets += garbage + bad_crc
            for frame, hot in items:
                if hot is not None:
                    packets.append(hot)
                    continue
                try:
                    msg = mav.decode(bytearray(frame))
                except Exception:  # noqa: BLE001 - pymavlink raises MAVError/struct errors on bad frames
                    stats.bad_packets += 1
                    continue
                if msg.get_msgId() < 0:
                    stats.unknown_packets += 1
                    continue
                packets.append(self._checked(frame, msg))
            return packets, signed
        frames, garbage = split_frames(data)
        stats.bad_packets += garbage
        for raw in frames:
            try:
                msg = mav.decode(raw)
            except Exception:  # noqa: BLE001 - pymavlink raises MAVError/struct errors on bad frames
                # pymavlink counts a wrong signature in both badsig_count and reject_count.
                if signing.reject_count > stats.unsigned_rejected + stats.bad_signatures:
                    stats.unsigned_rejected = signing.reject_count - signing.badsig_count
                    stats.bad_signatures = signing.badsig_count
                    continue
                stats.bad_packets += 1
                continue
            signed = signed or msg.get_signed()
            if msg.get_msgId() < 0:
                stats.unknown_packets += 1
                continue
            packets.append(self._checked(raw, msg))
        return packets, signed

    def _checked(self, frame: bytes | bytearray, msg: Any) -> Packet:
        """The packet of a frame pymavlink accepted, unpacked with the table."""
        msg_id = msg.get_msgId()
        layout = self._layouts.get(msg_id)
        values = None if layout is None else layout.unpack(frame)
        return msg_id, msg.get_srcSystem(), msg.get_srcComponent(), values
