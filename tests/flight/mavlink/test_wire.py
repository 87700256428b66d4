"""The hot-path frame codec must agree with pymavlink byte for byte, both ways."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from flight.mavlink.wire import BadFrame, FrameCodec

floats = st.floats(-1e6, 1e6, allow_nan=False, width=32)


def _pair() -> tuple[object, object, FrameCodec]:
    ours = mavlink2.MAVLink(None, srcSystem=7, srcComponent=191)
    reference = mavlink2.MAVLink(None, srcSystem=7, srcComponent=191)
    return ours, reference, FrameCodec(ours, (138, 111, 82))


@given(t=st.integers(0, 2**63), q=st.lists(floats, min_size=4, max_size=4), xyz=st.lists(floats, min_size=3, max_size=3))
def test_that_packing_att_pos_mocap_matches_pymavlink_to_the_byte(t: int, q: list[float], xyz: list[float]) -> None:
    # Fixture
    _, reference, codec = _pair()
    # Test
    fast = codec.pack(138, t, *q, *xyz, *([0.0] * 21))
    slow = reference.att_pos_mocap_encode(t, q, *xyz).pack(reference)
    # Assert
    assert fast == slow


def test_that_packing_advances_the_sequence_number_like_mav_send() -> None:
    # Fixture
    ours, _, codec = _pair()
    # Test
    frames = [codec.pack(111, 0, k) for k in range(300)]
    # Assert: the 5th byte is the sequence, wrapping at 256.
    assert [f[4] for f in frames[:3]] == [0, 1, 2]  # type: ignore[index]
    assert frames[256][4] == 0 and ours.seq == 300 % 256  # type: ignore[index, attr-defined]


@given(values=st.tuples(st.integers(0, 2**32 - 1), *([floats] * 8), st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)))
def test_that_unpacking_set_attitude_target_matches_pymavlink(values: tuple) -> None:  # type: ignore[type-arg]
    # Fixture: pymavlink packs (with its own trailing-zero truncation), we unpack.
    _, reference, codec = _pair()
    ms, q0, q1, q2, q3, r, p, y, thrust, ts, tc, mask = values
    frame = bytearray(reference.set_attitude_target_encode(ms, ts, tc, mask, [q0, q1, q2, q3], r, p, y, thrust).pack(reference))
    # Test
    msg_id, system, component, got = codec.unpack(frame)  # type: ignore[misc]
    decoded = reference.decode(bytearray(frame))
    # Assert
    assert (msg_id, system, component) == (82, 7, 191)
    expected = (decoded.time_boot_ms, *decoded.q, decoded.body_roll_rate, decoded.body_pitch_rate, decoded.body_yaw_rate,
                decoded.thrust, decoded.target_system, decoded.target_component, decoded.type_mask)
    assert all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(got, expected, strict=True))


def test_that_a_corrupted_frame_is_refused_and_others_fall_back() -> None:
    # Fixture
    _, reference, codec = _pair()
    good = bytearray(reference.timesync_encode(0, 123).pack(reference))
    bad = bytearray(good)
    bad[12] ^= 0xFF
    heartbeat = bytearray(reference.heartbeat_encode(2, 12, 0, 0, 3).pack(reference))
    # Test / Assert
    assert codec.unpack(good) == (111, 7, 191, (0, 123))
    with pytest.raises(BadFrame):
        codec.unpack(bad)
    assert codec.unpack(heartbeat) is None  # not on the fast path: pymavlink decodes it


def test_that_parse_splits_a_datagram_and_unpacks_only_the_fast_path_frames() -> None:
    # Fixture: garbage, a fast-path frame, a frame pymavlink must decode, a
    # corrupted fast-path frame, and a truncated tail.
    _, reference, codec = _pair()
    tick = bytes(reference.timesync_encode(0, 99).pack(reference))
    heartbeat = bytes(reference.heartbeat_encode(2, 12, 0, 0, 3).pack(reference))
    corrupted = bytearray(reference.timesync_encode(0, 100).pack(reference))
    corrupted[12] ^= 0xFF
    data = b"junk" + tick + heartbeat + bytes(corrupted) + tick[:5]
    # Test
    items, garbage, bad = codec.parse(data)
    # Assert
    assert [frame for frame, _ in items] == [tick, heartbeat]
    assert [hot for _, hot in items] == [(111, 7, 191, (0, 99)), None]
    assert (garbage, bad) == (2, 1)


@given(values=st.tuples(st.integers(0, 2**32 - 1), *([floats] * 6)))
def test_that_a_truncated_payload_unpacks_zero_filled_like_pymavlink(values: tuple) -> None:  # type: ignore[type-arg]
    # Fixture: LOCAL_POSITION_NED with trailing zeros, which MAVLink 2 drops on the wire.
    _, reference, _ = _pair()
    codec = FrameCodec(reference, (32,))
    frame = bytearray(reference.local_position_ned_encode(*values).pack(reference))
    # Test
    _, _, _, got = codec.unpack(frame)  # type: ignore[misc]
    decoded = reference.decode(bytearray(frame))
    # Assert
    expected = (decoded.time_boot_ms, decoded.x, decoded.y, decoded.z, decoded.vx, decoded.vy, decoded.vz)
    assert all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(got, expected, strict=True))
