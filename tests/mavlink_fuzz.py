"""Hypothesis strategies for fuzzing MAVLink receivers: well-formed frames of every message, and worse.

Import from test modules as ``from tests.mavlink_fuzz import ...``.  A frame is
built from a message's wire-order field values (its struct format in the
dialect) with :func:`flight.mavlink.wire.pack_frame`, so its fields can hold
what no encoder would write: NaN, infinities, the extremes of every integer
type, any target.  :class:`Part` records what a piece of a datagram is, so a
test can say how its receiver must count it.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from typing import Any

from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from flight.mavlink.wire import pack_frame
from sim_vehicle.messages import wire_index

__all__ = [
    "ALL_IDS",
    "FLOAT_SPECIALS",
    "V1_IDS",
    "Part",
    "corrupt_frames",
    "frames",
    "garbage",
    "join",
    "pack",
    "unknown_frames",
    "values_of",
    "with_fields",
]

ALL_IDS = tuple(sorted(mavlink2.mavlink_map))
"""Every message of the common dialect (MAVLink 2)."""
V1_IDS = tuple(sorted(i for i in mavlink1.mavlink_map if i in mavlink2.mavlink_map))
"""The messages MAVLink 1 can carry (ids below 256, without their extensions)."""
UNDEFINED_IDS = tuple(i for i in range(1, 1 << 12) if i not in mavlink2.mavlink_map)
"""Ids the dialect does not define (a sample of them: the low 4096)."""

FLOAT_SPECIALS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0, -0.0, 1.0, -1.0, 0.5, 2.0)
"""Floats a receiver must survive: NaN, infinities, the float32 extremes, and ordinary small values."""

_FIELD = re.compile(r"(\d*)([a-zA-Z?])")
_INT_RANGES = {code: (-(1 << (8 * struct.calcsize(code) - 1)), (1 << (8 * struct.calcsize(code) - 1)) - 1)
               for code in "bhiq"} | {code: (0, (1 << (8 * struct.calcsize(code))) - 1) for code in "BHIQ"}


def _codes(fmt: str) -> list[tuple[str, int]]:
    """A struct format as ``(code, count)`` per field (``count`` is a string's length, else the array's)."""
    return [(code, int(count or 1)) for count, code in _FIELD.findall(fmt.lstrip("<"))]


def _field(code: str) -> st.SearchStrategy[Any]:
    if code in "fd":
        floats = st.floats(width=32) if code == "f" else st.floats()  # NaN and infinities included
        return st.one_of(st.sampled_from(FLOAT_SPECIALS), floats)
    low, high = _INT_RANGES[code]
    return st.one_of(st.sampled_from((low, high, 0, 1)), st.integers(low, high))


@st.composite
def values_of(draw: st.DrawFn, msg_id: int, version: int = 2) -> tuple[Any, ...]:
    """Random wire-order values of message ``msg_id`` (arrays expanded, a ``char[]`` as one ``bytes``)."""
    cls = (mavlink1 if version == 1 else mavlink2).mavlink_map[msg_id]
    values: list[Any] = []
    for code, count in _codes(cls.unpacker.format):
        if code == "s":
            values.append(draw(st.binary(min_size=count, max_size=count)))
        else:
            values.extend(draw(_field(code)) for _ in range(count))
    return tuple(values)



def with_fields(msg_id: int, values: tuple[Any, ...], **fields: Any) -> tuple[Any, ...]:
    """``values`` (wire order) with the named fields replaced (an array by a tuple)."""
    out = list(values)
    for name, value in fields.items():
        start = wire_index(msg_id, name)
        if isinstance(value, tuple):
            out[start : start + len(value)] = value
        else:
            out[start] = value
    return tuple(out)


def pack(msg_id: int, values: tuple[Any, ...], *, system: int, component: int, seq: int = 0,
         version: int = 2) -> bytes:
    """The frame of ``msg_id`` holding ``values`` in wire order (floats rounded to float32 as the wire does)."""
    cls = (mavlink1 if version == 1 else mavlink2).mavlink_map[msg_id]
    return pack_frame(msg_id, cls.unpacker.pack(*values), system=system, component=component, seq=seq,
                      version=version)


@dataclass(frozen=True)
class Part:
    """One piece of a fuzzed datagram: its bytes and what a receiver should make of it.

    ``kind`` is ``frame`` (well formed: it passes its CRC), ``corrupt`` (a frame
    whose CRC is wrong), ``unknown`` (a whole frame of an undefined id) or
    ``garbage`` (bytes holding no frame start, 0xFD or 0xFE).  ``msg_id``,
    ``system``, ``component`` and ``values`` describe a frame; ``expect`` names
    the counter a receiver must raise for it, when the test knows.
    """

    kind: str
    data: bytes
    msg_id: int = -1
    system: int = 0
    component: int = 0
    values: tuple[Any, ...] = ()
    expect: str = ""


_SYSTEMS = st.sampled_from((0, 1, 2, 7, 255))
_COMPONENTS = st.sampled_from((0, 1, 190, 191, 255))


@st.composite
def frames(draw: st.DrawFn, ids: tuple[int, ...] = ALL_IDS, systems: st.SearchStrategy[int] = _SYSTEMS) -> Part:
    """A well-formed frame of any message in ``ids`` (MAVLink 2, or 1 where it can) with random fields."""
    msg_id = draw(st.sampled_from(ids))
    version = draw(st.sampled_from((1, 2))) if msg_id in mavlink1.mavlink_map else 2
    values = draw(values_of(msg_id, version))
    system, component = draw(systems), draw(_COMPONENTS)
    data = pack(msg_id, values, system=system, component=component, seq=draw(st.integers(0, 255)), version=version)
    return Part("frame", data, msg_id, system, component, values)


@st.composite
def corrupt_frames(draw: st.DrawFn) -> Part:
    """A frame whose last CRC byte is wrong (its framing intact)."""
    part = draw(frames())
    flip = draw(st.integers(1, 255))
    return Part("corrupt", part.data[:-1] + bytes((part.data[-1] ^ flip,)), part.msg_id, expect="bad_packets")


@st.composite
def unknown_frames(draw: st.DrawFn) -> Part:
    """A whole MAVLink 2 frame of an id the dialect does not define (any payload, any CRC)."""
    msg_id = draw(st.sampled_from(UNDEFINED_IDS))
    payload = draw(st.binary(min_size=1, max_size=64))
    data = pack_frame(msg_id, payload, system=1, component=1, crc_extra=draw(st.integers(0, 255)))
    return Part("unknown", data, msg_id, expect="unknown_packets")


def garbage() -> st.SearchStrategy[Part]:
    """Bytes that hold no frame start: one garbage run wherever they stand alone."""
    return st.binary(min_size=1, max_size=40).map(
        lambda b: Part("garbage", b.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x01"), expect="bad_packets"))


def join(parts: list[Part]) -> tuple[bytes, int]:
    """The datagram of ``parts`` and the garbage runs in it (adjacent garbage parts make one run)."""
    runs = 0
    previous = ""
    for part in parts:
        if part.kind == "garbage" and previous != "garbage":
            runs += 1
        previous = part.kind
    return b"".join(part.data for part in parts), runs
