"""The MAVLink boundary over a real UDP loopback pair, plus the in-memory twin and addresses.

The vehicle side is a raw pymavlink MAVLink 2 codec, not our link, so what is
checked is the wire format other MAVLink software sees.  Expected quaternions
come from scipy, not from :mod:`flight.frames`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from scipy.spatial.transform import Rotation

from flight.errors import ConfigError, LinkTimeout
from flight.mavlink import transport as transport_module
from flight.mavlink.events import (
    AttitudeReport,
    CommandAck,
    Heartbeat,
    LandedState,
    LocalPosition,
    MocapPose,
    StatusText,
    SysStatus,
    TickRequest,
)
from flight.mavlink.link import MavlinkLink, wait_for
from flight.mavlink.signing import configure_signing
from flight.mavlink.tlog import TlogWriter
from flight.mavlink.transport import UdpTransport, memory_pair, parse_address

WAIT_S = 2.0  # upper bound for a loopback datagram; never reached when things work
DEG = math.pi / 180.0


def q_from_euler_wxyz(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Z-Y-X Euler angles to (w, x, y, z), by scipy."""
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    return np.array([w, x, y, z])


def assert_same_rotation(q: tuple[float, ...] | list[float], expected: np.ndarray, atol: float = 1e-6) -> None:
    a = np.asarray(q, dtype=float)
    assert min(np.abs(a - expected).max(), np.abs(a + expected).max()) < atol, (q, expected)


class Vehicle:
    """The far end: a UDP socket and a plain pymavlink codec (system 1, component 1)."""

    def __init__(self, transport: UdpTransport) -> None:
        self.transport = transport
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)

    def send(self, *messages: object, mav: object | None = None) -> None:
        codec = mav or self.mav
        self.transport.send(b"".join(bytes(m.pack(codec)) for m in messages))  # type: ignore[attr-defined]

    def receive(self) -> list[object]:
        return list(self.parser.parse_buffer(self.transport.receive(WAIT_S)) or [])

    def heartbeat(self, mav_type: int = 2, autopilot: int = 12, base_mode: int = 157, custom_mode: int = 393216) -> object:
        return self.mav.heartbeat_encode(mav_type, autopilot, base_mode, custom_mode, 4)


@pytest.fixture
def udp() -> Iterator[tuple[MavlinkLink, Vehicle]]:
    """Our link listening on 127.0.0.1 (an ephemeral port), the vehicle connected to it."""
    ours = UdpTransport.listen("127.0.0.1", 0)
    theirs = UdpTransport.connect("127.0.0.1", ours.local_address[1])
    link = MavlinkLink(ours)
    try:
        yield link, Vehicle(theirs)
    finally:
        link.close()
        theirs.close()


# --- vehicle to us ----------------------------------------------------------------------


def test_that_att_pos_mocap_in_ned_becomes_a_mocap_pose_in_enu(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: 1 m north, 2 m east, 1.5 m up (down = -1.5); FRD attitude roll 10, pitch -20,
    # yaw 60 deg in NED, which is roll 10, pitch 20, yaw 90 - 60 = 30 deg in ENU/FLU
    link, vehicle = udp
    q_ned = q_from_euler_wxyz(10 * DEG, -20 * DEG, 60 * DEG)
    vehicle.send(vehicle.mav.att_pos_mocap_encode(1_234_567, q_ned.tolist(), 1.0, 2.0, -1.5))

    # Test
    events = link.poll(WAIT_S)

    # Assert
    assert len(events) == 1
    pose = events[0]
    assert isinstance(pose, MocapPose)
    assert pose.capture_time_s == pytest.approx(1.234567)
    assert pose.position_m == pytest.approx((2.0, 1.0, 1.5))
    assert_same_rotation(pose.attitude, q_from_euler_wxyz(10 * DEG, 20 * DEG, 30 * DEG))
    assert link.stats.packets_received == 1 and link.stats.datagrams_received == 1


def test_that_a_vehicle_facing_east_in_ned_is_the_enu_identity(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: NED yaw 90 deg (east) = (cos 45, 0, 0, sin 45)
    link, vehicle = udp
    h = math.sqrt(0.5)
    vehicle.send(vehicle.mav.att_pos_mocap_encode(0, [h, 0.0, 0.0, h], 0.0, 0.0, 0.0))

    # Test
    (pose,) = link.poll(WAIT_S)

    # Assert
    assert isinstance(pose, MocapPose)
    assert_same_rotation(pose.attitude, np.array([1.0, 0.0, 0.0, 0.0]))


def test_that_a_gcs_heartbeat_is_ignored_and_an_autopilot_heartbeat_is_not(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: a QGroundControl-like heartbeat (type 6 GCS, autopilot 8 INVALID) from system 255,
    # then PX4's (type 2 quad, autopilot 12 PX4) armed in OFFBOARD
    link, vehicle = udp
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    vehicle.send(gcs.heartbeat_encode(6, 8, 0, 0, 4), mav=gcs)

    # Test
    ignored = link.poll(WAIT_S)
    vehicle.send(vehicle.heartbeat())
    events = link.poll(WAIT_S)

    # Assert
    assert ignored == []
    assert link.stats.packets_received == 2
    assert events == [Heartbeat(1, 1, 2, 12, 157, 393216, 4)]
    hb = events[0]
    assert isinstance(hb, Heartbeat)
    assert hb.armed and hb.px4_main_mode == 6 and hb.px4_sub_mode == 0
    assert (link.target_system, link.target_component) == (1, 1)


def test_that_a_quad_type_heartbeat_with_an_invalid_autopilot_is_ignored(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: another offboard computer announcing itself as a quad but autopilot INVALID
    link, vehicle = udp
    vehicle.send(vehicle.heartbeat(mav_type=2, autopilot=8))

    # Test
    events = link.poll(WAIT_S)

    # Assert
    assert events == []
    assert link.target_system == 0


def test_that_packets_from_another_system_are_counted_as_foreign(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: system 1 is our vehicle; system 7 then sends a mocap pose
    link, vehicle = udp
    vehicle.send(vehicle.heartbeat())
    link.poll(WAIT_S)
    stranger = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)

    # Test
    vehicle.send(stranger.att_pos_mocap_encode(0, [1, 0, 0, 0], 0, 0, 0), mav=stranger)
    events = link.poll(WAIT_S)

    # Assert
    assert events == []
    assert link.stats.foreign_packets == 1


def test_that_a_message_of_another_dialect_is_counted_as_unknown_not_bad(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: CURRENT_MODE (436) is in pymavlink's development dialect, not in common (PX4 sends it)
    from pymavlink.dialects.v20 import development

    link, vehicle = udp
    other = development.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = bytes(other.current_mode_encode(1, 393216, 393216).pack(other))
    good = bytes(vehicle.heartbeat().pack(vehicle.mav))  # type: ignore[attr-defined]

    # Test: the foreign-dialect frame and a heartbeat in one datagram
    vehicle.transport.send(frame + good)
    events = link.poll(WAIT_S)

    # Assert
    assert [type(e) for e in events] == [Heartbeat]
    assert link.stats.unknown_packets == 1
    assert link.stats.bad_packets == 0
    assert link.stats.packets_received == 2  # both are in the tlog


def test_that_garbage_in_a_datagram_is_counted_and_never_raises(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture
    link, vehicle = udp

    # Test
    vehicle.transport.send(b"hello, this is not MAVLink at all")
    events = link.poll(WAIT_S)

    # Assert
    assert events == []
    assert link.stats.bad_packets >= 1
    assert link.stats.packets_received == 0


def test_that_a_good_packet_after_garbage_in_the_same_datagram_still_arrives(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture
    link, vehicle = udp
    good = bytes(vehicle.mav.att_pos_mocap_encode(5_000_000, [1, 0, 0, 0], 0.5, 0.0, -1.0).pack(vehicle.mav))

    # Test
    vehicle.transport.send(b"\x00junk\x01\x02" + good)
    events = link.poll(WAIT_S)

    # Assert
    assert link.stats.bad_packets >= 1
    assert len(events) == 1
    pose = events[0]
    assert isinstance(pose, MocapPose) and pose.position_m == pytest.approx((0.0, 0.5, 1.0))


def test_that_a_corrupted_checksum_is_a_bad_packet() -> None:
    # Fixture: one flipped bit in the CRC of an otherwise valid heartbeat
    ours, theirs = memory_pair()
    link = MavlinkLink(ours)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = bytearray(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav))
    packet[-1] ^= 0x01

    # Test
    theirs.send(bytes(packet))
    events = link.poll(0.0)

    # Assert
    assert events == []
    assert link.stats.bad_packets == 1
    assert link.target_system == 0


def test_that_random_datagrams_never_raise() -> None:
    # Fixture: 300 seeded random datagrams, half of them starting with a MAVLink 2 magic byte
    rng = np.random.default_rng(1234)
    ours, theirs = memory_pair()
    link = MavlinkLink(ours)

    # Test
    for _ in range(300):
        data = rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        theirs.send((b"\xfd" if rng.random() < 0.5 else b"") + data)
        link.poll(0.0)

    # Assert: everything was looked at and the garbage noticed
    assert link.stats.datagrams_received == 300
    assert link.stats.bad_packets > 0


def test_that_the_other_vehicle_messages_are_translated_to_enu_and_si(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: one datagram holding six messages, as PX4 batches them
    link, vehicle = udp
    m = vehicle.mav
    q_ned = q_from_euler_wxyz(0.0, 0.0, 0.0)  # facing north, level
    vehicle.send(
        m.command_ack_encode(176, 1),
        m.extended_sys_state_encode(0, 2),
        m.sys_status_encode(0, 0, 0b1111, 500, 12_150, -1, 87, 0, 0, 0, 0, 0, 0),
        m.local_position_ned_encode(2_500, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3),
        m.attitude_quaternion_encode(2_600, *q_ned.tolist(), 0.0, 0.0, 0.0),
        m.statustext_encode(4, b"Failsafe enabled"),
    )

    # Test
    events = link.poll(WAIT_S)

    # Assert
    ack, landed, status, local, attitude, text = events
    assert ack == CommandAck(176, 1)
    assert landed == LandedState(2)
    assert isinstance(status, SysStatus)
    assert (status.sensors_health, status.battery_voltage_v, status.battery_remaining_pct) == (0b1111, pytest.approx(12.15), 87)
    assert isinstance(local, LocalPosition)
    assert local.time_s == pytest.approx(2.5)
    assert local.position_m == pytest.approx((2.0, 1.0, 3.0))
    assert local.velocity_m_s == pytest.approx((0.2, 0.1, 0.3))
    assert isinstance(attitude, AttitudeReport)
    assert attitude.time_s == pytest.approx(2.6)
    assert_same_rotation(attitude.attitude, q_from_euler_wxyz(0.0, 0.0, 90 * DEG))  # ENU yaw 90 = north
    assert text == StatusText(4, "Failsafe enabled")


def test_that_signed_frames_give_the_same_events_as_the_unsigned_fast_path() -> None:
    # Fixture: the same messages, once unsigned (tuple fast path) and once signed
    # (pymavlink checks the signature; the values then take the same translation).
    key = bytes(range(32))
    plain_vehicle, plain_link = memory_pair()
    signed_vehicle, signed_link = memory_pair()
    ours_plain = MavlinkLink(plain_link)
    ours_signed = MavlinkLink(signed_link, signing_key=key)
    plain = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    configure_signing(signed, key)
    q_ned = q_from_euler_wxyz(0.1, -0.2, 0.3).tolist()

    def messages(m: object) -> list[object]:
        return [
            m.heartbeat_encode(2, 12, 157, 393216, 4),  # type: ignore[attr-defined]
            m.att_pos_mocap_encode(1_234_567, q_ned, 1.0, 2.0, -3.0),  # type: ignore[attr-defined]
            m.timesync_encode(0, 5_000_000),  # type: ignore[attr-defined]
            m.extended_sys_state_encode(0, 2),  # type: ignore[attr-defined]
            m.sys_status_encode(1, 2, 0b1111, 500, 12_150, -1, 87, 0, 0, 0, 0, 0, 0),  # type: ignore[attr-defined]
            m.local_position_ned_encode(2_500, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3),  # type: ignore[attr-defined]
            m.attitude_quaternion_encode(2_600, *q_ned, 0.0, 0.0, 0.0),  # type: ignore[attr-defined]
        ]

    plain_vehicle.send(b"".join(bytes(msg.pack(plain)) for msg in messages(plain)))  # type: ignore[attr-defined]
    signed_vehicle.send(b"".join(bytes(msg.pack(signed)) for msg in messages(signed)))  # type: ignore[attr-defined]
    # Test
    fast = ours_plain.poll(WAIT_S)
    slow = ours_signed.poll(WAIT_S)
    # Assert
    assert len(fast) == 7
    assert fast == slow
    assert ours_signed.stats.packets_received == ours_plain.stats.packets_received == 7


def test_that_a_timesync_request_is_a_tick_and_a_reply_is_not(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: a request (tc1 = 0) and someone's reply (tc1 != 0)
    link, vehicle = udp
    vehicle.send(vehicle.mav.timesync_encode(0, 3_000_000_000), vehicle.mav.timesync_encode(5, 6))

    # Test
    events = link.poll(WAIT_S)

    # Assert
    assert events == [TickRequest(3_000_000_000)]


def test_that_silence_raises_link_timeout_and_wait_for_returns_nothing(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture
    link, _ = udp

    # Test / Assert: a zero timeout polls without waiting
    with pytest.raises(LinkTimeout):
        link.poll(0.0)
    assert wait_for(link, 0.0) == []


# --- us to the vehicle ------------------------------------------------------------------


def test_that_set_attitude_target_carries_mask_7_the_ned_quaternion_and_thrust(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture: learn the vehicle from its heartbeat; command ENU roll 5, pitch 10, yaw 30 deg
    link, vehicle = udp
    vehicle.send(vehicle.heartbeat())
    link.poll(WAIT_S)

    # Test
    link.queue_attitude_target(2.5, 5 * DEG, 10 * DEG, 30 * DEG, 0.45)
    link.flush()
    (msg,) = vehicle.receive()

    # Assert: FRD in NED is roll 5, pitch -10, yaw 60 deg
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191)
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert msg.type_mask == 7
    assert msg.time_boot_ms == 2500
    assert_same_rotation(msg.q, q_from_euler_wxyz(5 * DEG, -10 * DEG, 60 * DEG))
    assert msg.thrust == pytest.approx(0.45, abs=1e-7)  # float32 on the wire
    assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate) == (0.0, 0.0, 0.0)


def test_that_a_level_east_facing_command_is_ned_yaw_90(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture
    link, vehicle = udp
    vehicle.send(vehicle.heartbeat())
    link.poll(WAIT_S)

    # Test
    link.queue_attitude_target(0.0, 0.0, 0.0, 0.0, 0.5)
    link.flush()
    (msg,) = vehicle.receive()

    # Assert
    h = math.sqrt(0.5)
    assert_same_rotation(msg.q, np.array([h, 0.0, 0.0, h]))


def test_that_queued_packets_leave_in_one_datagram_on_flush(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture
    link, vehicle = udp
    vehicle.send(vehicle.heartbeat())
    link.poll(WAIT_S)

    # Test
    link.queue_heartbeat()
    link.queue_command(400, (1.0,))
    link.queue_tick_reply(42)
    nothing_yet = link.stats.packets_sent
    link.flush()
    heartbeat, command, timesync = vehicle.receive()

    # Assert
    assert nothing_yet == 0 and link.stats.packets_sent == 3
    assert (heartbeat.type, heartbeat.autopilot, heartbeat.system_status) == (18, 8, 4)
    assert command.command == 400 and (command.target_system, command.target_component) == (1, 1)
    assert [command.param1, command.param2, command.param3, command.param7] == [1.0, 0.0, 0.0, 0.0]
    assert (timesync.tc1, timesync.ts1) == (42, 42)


def test_that_flush_with_nothing_queued_sends_nothing(udp: tuple[MavlinkLink, Vehicle]) -> None:
    # Fixture
    link, vehicle = udp
    vehicle.send(vehicle.heartbeat())
    link.poll(WAIT_S)

    # Test
    link.flush()

    # Assert
    with pytest.raises(LinkTimeout):
        vehicle.transport.receive(0.0)
    assert link.stats.packets_sent == 0


# --- the tlog ---------------------------------------------------------------------------


def test_that_the_tlog_reads_back_with_mavutil_in_order(tmp_path: Path) -> None:
    # Fixture: a link recording to a .tlog, stamped by a fake clock at 1 ms steps
    ours = UdpTransport.listen("127.0.0.1", 0)
    vehicle_to_us = UdpTransport.connect("127.0.0.1", ours.local_address[1])
    stamps = iter(range(1_700_000_000_000_000, 1_800_000_000_000_000, 1000))
    path = tmp_path / "run.tlog"
    tlog = TlogWriter(path.open("wb"), lambda: next(stamps))
    link = MavlinkLink(ours, tlog=tlog)
    far = Vehicle(vehicle_to_us)

    # Test: in HEARTBEAT + ATT_POS_MOCAP, out SET_ATTITUDE_TARGET + HEARTBEAT, in COMMAND_ACK
    try:
        far.send(far.heartbeat(), far.mav.att_pos_mocap_encode(0, [1, 0, 0, 0], 0, 0, -1))
        link.poll(WAIT_S)
        link.queue_attitude_target(0.0, 0.0, 0.0, 0.0, 0.4)
        link.queue_heartbeat()
        link.flush()
        far.transport.receive(WAIT_S)
        far.send(far.mav.command_ack_encode(400, 0))
        link.poll(WAIT_S)
    finally:
        tlog.close()
        link.close()
        vehicle_to_us.close()
    log = mavutil.mavlink_connection(str(path))
    read: list[tuple[str, float]] = []
    try:
        while (msg := log.recv_match(blocking=False)) is not None:
            read.append((msg.get_type(), msg._timestamp))
    finally:
        log.close()

    # Assert
    assert [t for t, _ in read] == ["HEARTBEAT", "ATT_POS_MOCAP", "SET_ATTITUDE_TARGET", "HEARTBEAT", "COMMAND_ACK"]
    assert [s for _, s in read] == pytest.approx([1_700_000_000.0 + 0.001 * i for i in range(5)])


def test_that_the_tlog_record_is_a_big_endian_microsecond_stamp_then_the_packet(tmp_path: Path) -> None:
    # Fixture
    path = tmp_path / "one.tlog"
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = bytes(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav))

    # Test
    writer = TlogWriter(path.open("wb"), lambda: 0x0102030405060708)
    writer.write(packet)
    writer.close()

    # Assert
    assert path.read_bytes() == bytes([1, 2, 3, 4, 5, 6, 7, 8]) + packet


# --- the in-memory twin -----------------------------------------------------------------


def test_that_a_memory_pair_carries_datagrams_both_ways_in_order() -> None:
    # Fixture
    a, b = memory_pair()

    # Test
    a.send(b"one")
    a.send(b"two")
    b.send(b"back")

    # Assert
    assert b.receive(0.0) == b"one"
    assert b.receive(0.0) == b"two"
    assert a.receive(0.0) == b"back"
    with pytest.raises(LinkTimeout):
        b.receive(0.0)


def test_that_closing_a_memory_end_drops_what_it_had_not_read() -> None:
    # Fixture
    a, b = memory_pair()
    a.send(b"unread")

    # Test
    b.close()

    # Assert
    with pytest.raises(LinkTimeout):
        b.receive(1.0)


def test_that_a_memory_pair_joins_two_links() -> None:
    # Fixture: our link on one end, a second MavlinkLink posing as the vehicle on the other
    ours, theirs = memory_pair()
    link = MavlinkLink(ours)
    vehicle = MavlinkLink(theirs, system_id=1, component_id=1)

    # Test: the vehicle link queues a heartbeat as an onboard controller, which ours ignores
    vehicle.queue_heartbeat()
    vehicle.flush()
    events = link.poll(0.0)

    # Assert
    assert events == []
    assert link.stats.packets_received == 1


# --- UDP transport ----------------------------------------------------------------------


def test_that_a_listening_transport_answers_whoever_spoke_last() -> None:
    # Fixture
    server = UdpTransport.listen("127.0.0.1", 0)
    first = UdpTransport.connect("127.0.0.1", server.local_address[1])
    second = UdpTransport.connect("127.0.0.1", server.local_address[1])
    try:
        # Test
        server.send(b"to nobody")  # no peer yet: dropped silently
        first.send(b"hi from 1")
        got_first = server.receive(WAIT_S)
        second.send(b"hi from 2")
        got_second = server.receive(WAIT_S)
        server.send(b"reply")

        # Assert
        assert (got_first, got_second) == (b"hi from 1", b"hi from 2")
        assert server.peer == second.local_address
        assert second.receive(WAIT_S) == b"reply"
        with pytest.raises(LinkTimeout):
            first.receive(0.0)
    finally:
        for t in (server, first, second):
            t.close()


@pytest.mark.parametrize("busy_poll_s", [0.0, WAIT_S])
def test_that_keep_first_peer_drops_strangers(busy_poll_s: float) -> None:
    # Fixture: sleeping or busy-polling receives
    server = UdpTransport.listen("127.0.0.1", 0, keep_first_peer=True)
    first = UdpTransport.connect("127.0.0.1", server.local_address[1])
    second = UdpTransport.connect("127.0.0.1", server.local_address[1])
    server.busy_poll_s = busy_poll_s
    try:
        first.send(b"1")
        server.receive(WAIT_S)

        # Test
        second.send(b"stranger")
        first.send(b"friend")
        got = server.receive(WAIT_S)

        # Assert
        assert got == b"friend"
        assert server.dropped_foreign == 1
        assert server.peer == first.local_address
    finally:
        for t in (server, first, second):
            t.close()


@pytest.mark.parametrize("timeout_s", [0.0, -1.0])
def test_that_a_udp_receive_without_waiting_raises_link_timeout(timeout_s: float) -> None:
    # Fixture
    t = UdpTransport.listen("127.0.0.1", 0)
    try:
        # Test / Assert: the Transport contract, as MemoryTransport does
        with pytest.raises(LinkTimeout):
            t.receive(timeout_s)
    finally:
        t.close()


def test_that_a_busy_polling_receive_gets_a_datagram_sent_while_it_polls() -> None:
    # Fixture: the sender waits on a real thread until the receiver is polling.
    server = UdpTransport.listen("127.0.0.1", 0)
    client = UdpTransport.connect("127.0.0.1", server.local_address[1])
    server.busy_poll_s = WAIT_S
    sender = threading.Timer(0.01, client.send, args=(b"tick",))
    try:
        sender.start()
        # Test
        got = server.receive(WAIT_S)
        # Assert: picked up by the poll itself, not by a sleeping wait after it
        assert got == b"tick"
        assert server.peer == client.local_address
        assert server.busy_poll_misses == 0
    finally:
        sender.join()
        for t in (server, client):
            t.close()


def test_that_a_busy_polling_receive_still_times_out_and_then_sleeps_until_data() -> None:
    # Fixture: a poll budget longer than the wait.
    server = UdpTransport.listen("127.0.0.1", 0)
    client = UdpTransport.connect("127.0.0.1", server.local_address[1])
    server.busy_poll_s = 1.0
    try:
        # Test / Assert: silence is a LinkTimeout after the caller's timeout, not the budget.
        with pytest.raises(LinkTimeout, match="within 0.020 s"):
            server.receive(0.02)
        assert server.busy_poll_misses == 1
        # After the miss the next waits are asleep: data still arrives, in order.
        client.send(b"a")
        client.send(b"b")
        assert [server.receive(WAIT_S), server.receive(WAIT_S)] == [b"a", b"b"]
        with pytest.raises(LinkTimeout):
            server.receive(0.0)
        with pytest.raises(LinkTimeout):
            server.receive(-1.0)  # after polling left the socket blocking: still no wait
    finally:
        for t in (server, client):
            t.close()


@pytest.mark.parametrize("value", [-0.001, math.nan, math.inf])
def test_that_a_bad_busy_poll_budget_is_refused(value: float) -> None:
    # Fixture
    t = UdpTransport.listen("127.0.0.1", 0)
    try:
        # Test / Assert
        with pytest.raises(ValueError, match="busy_poll_s"):
            t.busy_poll_s = value
        assert t.busy_poll_s == 0.0
    finally:
        t.close()


def test_that_busy_polling_is_refused_where_the_platform_cannot_do_it(monkeypatch: pytest.MonkeyPatch) -> None:
    # Fixture: a platform without MSG_DONTWAIT (Windows)
    monkeypatch.setattr(transport_module, "BUSY_POLL_AVAILABLE", False)
    t = UdpTransport.listen("127.0.0.1", 0)
    try:
        # Test / Assert
        with pytest.raises(ValueError, match="MSG_DONTWAIT"):
            t.busy_poll_s = 0.001
        t.busy_poll_s = 0.0  # sleeping waits stay fine
    finally:
        t.close()


# --- addresses --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "parsed"),
    [
        ("udpin:0.0.0.0:14540", ("in", "0.0.0.0", 14540)),
        ("udp:127.0.0.1:14550", ("in", "127.0.0.1", 14550)),
        ("udpout:10.0.0.2:14540", ("out", "10.0.0.2", 14540)),
        ("127.0.0.1:14540", ("out", "127.0.0.1", 14540)),
        ("localhost:0", ("out", "localhost", 0)),
        ("udpout:drone.local:65535", ("out", "drone.local", 65535)),
    ],
)
def test_that_address_forms_parse_to_mode_host_and_port(url: str, parsed: tuple[str, str, int]) -> None:
    # Fixture / Test / Assert
    assert parse_address(url) == parsed


@pytest.mark.parametrize(
    "url",
    ["tcp:127.0.0.1:5760", "serial:/dev/ttyUSB0:57600", "14540", "udpin:14540", "udp::14550", "127.0.0.1:port", "udpout:127.0.0.1:70000", ":14540", ""],
)
def test_that_bad_addresses_are_config_errors(url: str) -> None:
    # Fixture / Test
    with pytest.raises(ConfigError) as info:
        parse_address(url, source="--vehicle-address")

    # Assert
    assert info.value.source == "--vehicle-address"
    assert info.value.field == "address"
    assert "HOST:PORT" in str(info.value)
