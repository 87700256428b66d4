"""The emulator's one codec: wire-order tuples against pymavlink's named fields, unsigned and signed."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flight.mavlink.signing import configure_signing
from sim_vehicle.emulator import EmulatorStats
from sim_vehicle.inbound import MESSAGE_IDS as INBOUND_IDS
from sim_vehicle.messages import MessageCodec, wire_index
from sim_vehicle.server import _MESSAGE_TABLE
from sim_vehicle.telemetry import STREAM_IDS

KEY = bytes(range(32))


def distinct_message(msg_id: int) -> Any:
    """A message of ``msg_id`` whose every field holds a different value (by name, through pymavlink)."""
    cls = mavlink2.mavlink_map[msg_id]
    args: list[Any] = []
    # fieldnames and fieldtypes are in the constructor's order; array_lengths in wire order.
    lengths = [cls.array_lengths[order] for order in cls.orders]
    for n, (ftype, length) in enumerate(zip(cls.fieldtypes, lengths, strict=True)):
        value: Any
        if ftype == "char":
            value = f"F{n}".encode()
        elif ftype in ("float", "double"):
            value = n + 0.5
        else:
            value = n + 1
        args.append([value + k for k in range(length)] if length and ftype != "char" else value)
    return cls(*args)


def named(msg: Any, name: str) -> Any:
    value = getattr(msg, name)
    return list(value) if isinstance(value, list) else value


def wire_value(values: tuple[Any, ...], msg_id: int, name: str) -> Any:
    cls = mavlink2.mavlink_map[msg_id]
    start = wire_index(msg_id, name)
    length = cls.lengths[cls.ordered_fieldnames.index(name)]
    if length == 1:
        value = values[start]
        return value.split(b"\0", 1)[0].decode() if isinstance(value, bytes) else value
    return list(values[start : start + length])


def codec_pair(signed: bool) -> tuple[MessageCodec, MessageCodec]:
    sender = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    receiver = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if signed:
        configure_signing(sender, KEY)
        configure_signing(receiver, KEY)
    return MessageCodec(sender, _MESSAGE_TABLE), MessageCodec(receiver, _MESSAGE_TABLE)


def test_that_the_table_holds_what_the_emulator_reads_and_writes() -> None:
    assert set(INBOUND_IDS) | set(STREAM_IDS) == set(_MESSAGE_TABLE)


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("msg_id", _MESSAGE_TABLE)
def test_that_a_received_packet_holds_each_field_where_pymavlink_names_it(msg_id: int, signed: bool) -> None:
    # Fixture: a message packed by pymavlink from named fields.
    sender, receiver = codec_pair(signed)
    msg = distinct_message(msg_id)
    frame = sender.pack_message(msg)

    # Test
    stats = EmulatorStats()
    packets, was_signed = receiver.decode(frame, stats)

    # Assert
    assert stats == EmulatorStats() and was_signed == signed
    [(got_id, system, component, values)] = packets
    assert (got_id, system, component) == (msg_id, 255, 190)
    assert values is not None
    for name in msg.fieldnames:
        assert wire_value(values, msg_id, name) == pytest.approx(named(msg, name)), name


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("msg_id", _MESSAGE_TABLE)
def test_that_a_packed_tuple_reads_back_in_pymavlink_by_name(msg_id: int, signed: bool) -> None:
    # Fixture: the wire-order tuple of a message with distinct fields.
    sender, receiver = codec_pair(signed)
    msg = distinct_message(msg_id)
    unsigned = MessageCodec(mavlink2.MAVLink(None), _MESSAGE_TABLE)
    [(_, _, _, values)], _ = unsigned.decode(bytes(msg.pack(unsigned.mav)), EmulatorStats())
    assert values is not None

    # Test: the emulator's packer (fast, or pymavlink from the same tuple when signing).
    frame = sender.pack(msg_id, *values)

    # Assert
    decoded = receiver.mav.decode(bytearray(frame))
    assert decoded.get_signed() == signed and decoded.get_seq() == 0 and sender.mav.seq == 1
    for name in msg.fieldnames:
        assert named(decoded, name) == pytest.approx(named(msg, name)), name


def test_that_a_bad_frame_and_an_unsigned_one_are_counted_not_read() -> None:
    # Fixture
    sender, receiver = codec_pair(signed=True)
    unsigned = bytes(mavlink2.MAVLink(None).timesync_encode(1, 2).pack(mavlink2.MAVLink(None)))
    good = sender.pack(111, 1, 2)
    corrupt = bytearray(good)
    corrupt[12] ^= 0xFF

    # Test
    stats = EmulatorStats()
    packets, signed = receiver.decode(unsigned + bytes(corrupt) + good, stats)

    # Assert
    assert signed and [p[3] for p in packets] == [(1, 2)]
    assert stats.unsigned_rejected == 1 and stats.bad_packets + stats.bad_signatures == 1
