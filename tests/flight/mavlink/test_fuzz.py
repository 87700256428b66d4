"""Fuzzing the offboard side's MAVLink boundary over real loopback UDP.

A :class:`~flight.mavlink.link.MavlinkLink` listens on a loopback socket and
has heard its vehicle (system 1); the test sends it fuzzed datagrams: random
bytes; well-formed frames of every message of the common dialect, MAVLink 2
and 1, with any field values, from the vehicle and from other systems; frames
with a bad CRC or an undefined id; and the messages the flight reads with
absurd values (NaN poses, non-unit quaternions, out-of-range enums, a negative
lockstep time).  The link must never raise, every event it returns must hold
finite values in range, and its counters must add up to what was sent.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from flight.mavlink.events import (
    AttitudeReport,
    CommandAck,
    Event,
    Heartbeat,
    LandedState,
    LocalPosition,
    MocapPose,
    ParamValue,
    StatusText,
    SysStatus,
    TickRequest,
)
from flight.mavlink.link import LinkStats, MavlinkLink
from flight.mavlink.transport import UdpTransport
from tests.mavlink_fuzz import (
    Part,
    corrupt_frames,
    frames,
    garbage,
    join,
    pack,
    unknown_frames,
    values_of,
    with_fields,
)

WAIT_S = 10.0
VEHICLE = 1
READ = (138, 331, 31, 32, 245, 1, 111, 22)  # messages whose values can raise bad_poses or malformed_packets
COUNTERS = ("packets_received", "bad_packets", "unknown_packets", "foreign_packets", "malformed_packets", "bad_poses")
BAD = st.sampled_from((math.nan, math.inf, -math.inf))
NON_UNIT = st.sampled_from(((math.nan, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0),
                            (1.0, math.inf, 0.0, 0.0), (0.9, 0.0, 0.0, 0.0), (3.4e38, 3.4e38, 0.0, 0.0)))


def from_vehicle(msg_id: int, values: tuple[Any, ...], expect: str) -> Part:
    return Part("frame", pack(msg_id, values, system=VEHICLE, component=1), msg_id, VEHICLE, 1, values, expect)


@st.composite
def absurd(draw: st.DrawFn) -> Part:
    """A message the flight reads, from the vehicle, holding an absurd value."""
    kind = draw(st.sampled_from(("mocap", "odometry", "attitude", "position", "landed", "battery", "tick", "param")))
    if kind in ("mocap", "odometry"):
        msg_id = 138 if kind == "mocap" else 331
        values = draw(values_of(msg_id))
        if draw(st.booleans()):
            values = with_fields(msg_id, values, q=draw(NON_UNIT))
        else:
            values = with_fields(msg_id, values, q=(1.0, 0.0, 0.0, 0.0), **{draw(st.sampled_from("xyz")): draw(BAD)})
        if msg_id == 331:
            values = with_fields(331, values, frame_id=draw(st.sampled_from((1, 20))), estimator_type=draw(st.integers(0, 7)))
        return from_vehicle(msg_id, values, "bad_poses")
    if kind == "attitude":
        return from_vehicle(31, with_fields(31, draw(values_of(31)), q1=draw(BAD)), "malformed_packets")
    if kind == "position":
        field = draw(st.sampled_from(("x", "y", "z", "vx", "vy", "vz")))
        return from_vehicle(32, with_fields(32, draw(values_of(32)), **{field: draw(BAD)}), "malformed_packets")
    if kind == "landed":
        values = with_fields(245, draw(values_of(245)), landed_state=draw(st.integers(5, 255)))
        return from_vehicle(245, values, "malformed_packets")
    if kind == "battery":
        level = draw(st.one_of(st.integers(-128, -2), st.integers(101, 127)))
        return from_vehicle(1, with_fields(1, draw(values_of(1)), battery_remaining=level), "malformed_packets")
    if kind == "tick":
        values = with_fields(111, draw(values_of(111)), tc1=0, ts1=draw(st.integers(-(1 << 63), -1)))
        return from_vehicle(111, values, "malformed_packets")
    return from_vehicle(22, with_fields(22, draw(values_of(22)), param_value=draw(BAD)), "malformed_packets")


UNIT = st.sampled_from(((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.5, -0.5, 0.5, -0.5)))
FINITE = st.floats(-1e6, 1e6, width=32)


@st.composite
def good(draw: st.DrawFn) -> Part:
    """A message the flight reads, from the vehicle, with sane values: it must come out as its event."""
    kind = draw(st.sampled_from(("MocapPose", "TickRequest", "SysStatus", "LandedState")))
    if kind == "MocapPose":
        values = with_fields(138, draw(values_of(138)), q=draw(UNIT), x=draw(FINITE), y=draw(FINITE), z=draw(FINITE))
        return from_vehicle(138, values, kind)
    if kind == "TickRequest":
        return from_vehicle(111, with_fields(111, draw(values_of(111)), tc1=0, ts1=draw(st.integers(0, 1 << 62))), kind)
    if kind == "SysStatus":
        return from_vehicle(1, with_fields(1, draw(values_of(1)), battery_remaining=draw(st.integers(-1, 100))), kind)
    return from_vehicle(245, with_fields(245, draw(values_of(245)), landed_state=draw(st.integers(0, 4))), kind)


PARTS = st.lists(st.one_of(frames(), frames(ids=READ), corrupt_frames(), unknown_frames(), garbage(), absurd(), good()),
                 min_size=1, max_size=6)


def assert_sane(event: Event) -> None:
    """Every number finite, every quaternion of unit norm, every enum and percentage in range."""
    if isinstance(event, MocapPose):
        assert math.isfinite(event.capture_time_s) and event.capture_time_s >= 0.0
        assert all(math.isfinite(v) for v in event.position_m)
        assert abs(math.sqrt(sum(c * c for c in event.attitude)) - 1.0) < 1e-9
    elif isinstance(event, AttitudeReport):
        assert math.isfinite(event.time_s)
        assert abs(math.sqrt(sum(c * c for c in event.attitude)) - 1.0) < 1e-9
    elif isinstance(event, LocalPosition):
        assert all(math.isfinite(v) for v in (event.time_s, *event.position_m, *event.velocity_m_s))
    elif isinstance(event, TickRequest):
        assert event.time_ns >= 0
    elif isinstance(event, LandedState):
        assert 0 <= event.state <= 4
    elif isinstance(event, SysStatus):
        assert -1 <= event.battery_remaining_pct <= 100 and math.isfinite(event.battery_voltage_v)
    elif isinstance(event, ParamValue):
        assert math.isfinite(event.value) and isinstance(event.name, str)
    elif isinstance(event, Heartbeat):
        assert event.system_id == VEHICLE
    elif isinstance(event, CommandAck | StatusText):
        pass
    else:
        raise TypeError(f"unexpected event {event!r}")


def counters(stats: LinkStats) -> dict[str, int]:
    return {name: int(getattr(stats, name)) for name in COUNTERS}


@pytest.fixture
def link() -> Iterator[tuple[MavlinkLink, UdpTransport]]:
    """A link that has heard its vehicle (system 1), and a socket that talks to it."""
    ours = UdpTransport.listen("127.0.0.1", 0)
    link = MavlinkLink(ours)
    sender = UdpTransport.connect(*ours.local_address)
    mav = mavlink2.MAVLink(None, srcSystem=VEHICLE, srcComponent=1)
    sender.send(bytes(mav.heartbeat_encode(2, 12, 1, 0, 3).pack(mav)))
    assert any(isinstance(e, Heartbeat) for e in link.poll(WAIT_S)) and link.target_system == VEHICLE
    yield link, sender
    sender.close()
    link.close()


FUZZ = settings(max_examples=400, derandomize=True, suppress_health_check=[HealthCheck.too_slow,
                                                                           HealthCheck.function_scoped_fixture])


def test_that_fuzzed_datagrams_never_raise_give_sane_events_and_are_counted_by_kind(
        link: tuple[MavlinkLink, UdpTransport]) -> None:
    # Fixture
    ours, sender = link
    seen: set[type] = set()

    @FUZZ
    @given(pieces=PARTS)
    def fuzz(pieces: list[Part]) -> None:
        datagram, runs = join(pieces)
        before = counters(ours.stats)
        # Test
        sender.send(datagram)
        events = ours.poll(WAIT_S)
        # Assert
        for event in events:
            assert_sane(event)
            seen.add(type(event))
        delta = {name: value - before[name] for name, value in counters(ours.stats).items()}
        kinds = [p.kind for p in pieces]
        assert delta["packets_received"] == kinds.count("frame") + kinds.count("unknown")
        assert delta["bad_packets"] == kinds.count("corrupt") + runs
        assert delta["unknown_packets"] == kinds.count("unknown")
        assert delta["foreign_packets"] == sum(p.kind == "frame" and p.system != VEHICLE for p in pieces)
        exact = not any(p.kind == "frame" and not p.expect and p.system == VEHICLE and p.msg_id in READ for p in pieces)
        for name in ("malformed_packets", "bad_poses"):
            expected = sum(p.expect == name for p in pieces)
            assert delta[name] == expected if exact else delta[name] >= expected, (name, delta, pieces)
        for kind in ("MocapPose", "TickRequest", "SysStatus", "LandedState"):  # the sane ones came through
            assert sum(type(e).__name__ == kind for e in events) >= sum(p.expect == kind for p in pieces)

    fuzz()
    # Assert
    assert {MocapPose, TickRequest, SysStatus, LandedState} <= seen, seen


def test_that_random_bytes_never_raise(link: tuple[MavlinkLink, UdpTransport]) -> None:
    # Fixture
    ours, sender = link
    before = ours.stats.bad_packets, ours.stats.datagrams_received
    sent = 0

    @FUZZ
    @given(data=st.binary(min_size=1, max_size=600))
    def fuzz(data: bytes) -> None:
        nonlocal sent
        # Test
        sender.send(data)
        sent += 1
        events = ours.poll(WAIT_S)
        # Assert
        for event in events:
            assert_sane(event)

    fuzz()
    # Assert: every datagram read, the damage counted.
    assert ours.stats.datagrams_received - before[1] == sent
    assert ours.stats.bad_packets > before[0]


def test_that_fuzzed_datagrams_on_the_pose_port_never_raise_and_bad_poses_are_counted() -> None:
    # Fixture: a link reading poses on a port of their own (a mocap bridge's), from any system.
    vehicle = UdpTransport.listen("127.0.0.1", 0)
    poses = UdpTransport.listen("127.0.0.1", 0)
    ours = MavlinkLink(vehicle, pose_transport=poses)
    bridge = UdpTransport.connect(*poses.local_address)
    pose_parts = st.lists(st.one_of(frames(ids=(138, 331)), frames(), corrupt_frames(), garbage(), absurd()),
                          min_size=1, max_size=4)

    @settings(FUZZ, max_examples=200)
    @given(pieces=pose_parts)
    def fuzz(pieces: list[Part]) -> None:
        datagram, runs = join(pieces)
        bad_before, poses_before = ours.stats.bad_packets, ours.stats.bad_poses
        # Test
        bridge.send(datagram)
        events = ours.poll(WAIT_S)
        # Assert: only poses come from there, each sane; damage and absurd poses counted.
        for event in events:
            assert isinstance(event, MocapPose)
            assert_sane(event)
        assert ours.stats.bad_packets - bad_before == sum(p.kind == "corrupt" for p in pieces) + runs
        absurd_poses = sum(p.expect == "bad_poses" for p in pieces)
        assert ours.stats.bad_poses - poses_before >= absurd_poses

    try:
        fuzz()
    finally:
        bridge.close()
        ours.close()
