"""Autopilot profiles, the frames on the wire for both autopilots, signing keys and stream transports.

Expected numbers come from ``shared/mavlink-facts.md`` (sections 1-5), not
from the modules under test.
"""

from __future__ import annotations

import hashlib
import math
import os
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import ConfigError, LinkTimeout
from flight.frames import quaternion_from_euler
from flight.mavlink.autopilots import ARDUPILOT, PX4, climb_rate_thrust, resolve_profile
from flight.mavlink.events import MocapPose, ParamValue, SysStatus
from flight.mavlink.link import MavlinkLink
from flight.mavlink.signing import load_signing_key
from flight.mavlink.streams import TcpTransport, complete_frames
from flight.mavlink.transport import memory_pair

H = math.sqrt(0.5)


def test_that_auto_picks_the_profile_from_heartbeat_autopilot() -> None:
    assert resolve_profile("auto", 12) is PX4
    assert resolve_profile("auto", 3) is ARDUPILOT
    assert PX4.offboard_mode == (1.0, 6.0, 0.0) and PX4.land_mode == (1.0, 4.0, 6.0)
    assert ARDUPILOT.offboard_mode[1] == 20.0 and ARDUPILOT.land_mode[1] == 9.0
    assert PX4.in_offboard(393216) and ARDUPILOT.in_offboard(20)


@pytest.mark.parametrize(("requested", "seen", "match"), [
    ("auto", 0, "neither PX4"), ("px4", 3, "reports ArduPilot"), ("ardupilot", 12, "reports PX4"), ("inav", 12, "unknown"),
])
def test_that_a_contradicting_or_unknown_autopilot_is_a_config_error(requested: str, seen: int, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        resolve_profile(requested, seen)


@pytest.mark.parametrize(("climb", "thrust"), [(0.0, 0.5), (2.5, 1.0), (-1.5, 0.0), (1.0, 0.7), (-0.9, 0.2), (9.0, 1.0)])
def test_that_climb_rate_thrust_inverts_ardupilots_mapping(climb: float, thrust: float) -> None:
    # ArduPilot: above 0.5 climbs at (t - 0.5) * 2 * up; below descends toward dn (up 2.5, dn 1.5 m/s).
    assert climb_rate_thrust(climb, 2.5, 1.5) == pytest.approx(thrust)


# --- frames on the wire: yaw 90 deg ENU (facing north) ------------------------------------------


def _pair() -> tuple[MavlinkLink, object, object]:
    ours, theirs = memory_pair()
    link = MavlinkLink(ours)
    link.target_system, link.target_component = 1, 1
    return link, theirs, mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def _decode(theirs: object) -> list[object]:
    parser = mavlink2.MAVLink(None)
    return list(parser.parse_buffer(theirs.receive(0.0)) or [])  # type: ignore[attr-defined]


def test_that_yaw_90_enu_leaves_as_the_ned_identity_for_both_autopilots() -> None:
    # Facing north: ENU yaw +90 deg is NED yaw 0, so q_NED = (1, 0, 0, 0) (closed form (w+z, x+y, x-y, w-z)/sqrt2).
    link, theirs, _ = _pair()
    q_enu = quaternion_from_euler(0.0, 0.0, math.pi / 2)
    link.queue_attitude_target(0.0, 0.0, 0.0, math.pi / 2, 0.5)
    link.queue_vision_odometry(0.0, (1.0, 2.0, 3.0), q_enu)
    link.queue_vision_position_estimate(0.0, (1.0, 2.0, 3.0), q_enu)
    link.flush()
    target, odometry, vision = _decode(theirs)
    for q in (target.q, odometry.q):  # type: ignore[attr-defined]
        assert max(abs(a - b) for a, b in zip(q, (1.0, 0.0, 0.0, 0.0))) < 1e-6, q
    assert math.isclose(math.hypot(*target.q), 1.0, abs_tol=1e-6)  # type: ignore[attr-defined]  # ArduPilot: unit only
    assert (odometry.x, odometry.y, odometry.z) == pytest.approx((2.0, 1.0, -3.0))  # type: ignore[attr-defined]
    assert (odometry.frame_id, odometry.child_frame_id, odometry.estimator_type) == (1, 12, 2)  # type: ignore[attr-defined]
    assert (vision.x, vision.y, vision.z) == pytest.approx((2.0, 1.0, -3.0))  # type: ignore[attr-defined]
    assert (vision.roll, vision.pitch, vision.yaw) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)  # type: ignore[attr-defined]


def test_that_the_ned_identity_arrives_as_yaw_90_enu() -> None:
    link, theirs, mav = _pair()
    theirs.send(bytes(mav.att_pos_mocap_encode(0, [1.0, 0.0, 0.0, 0.0], 2.0, 1.0, -3.0).pack(mav)))  # type: ignore[attr-defined]
    (pose,) = link.poll(0.0)
    assert isinstance(pose, MocapPose)
    assert pose.position_m == pytest.approx((1.0, 2.0, 3.0))
    expected = quaternion_from_euler(0.0, 0.0, math.pi / 2)  # (cos 45, 0, 0, sin 45)
    assert pose.attitude == pytest.approx(expected, abs=1e-9)
    assert expected == pytest.approx((H, 0.0, 0.0, H))


def test_that_param_values_and_prearm_health_are_translated() -> None:
    link, theirs, mav = _pair()
    prearm = 268435456
    theirs.send(bytes(mav.param_value_encode(b"MOT_THST_HOVER", 0.39, 9, 10, 2).pack(mav))  # type: ignore[attr-defined]
                + bytes(mav.sys_status_encode(prearm, prearm, 0, 0, 16000, -1, 80, 0, 0, 0, 0, 0, 0).pack(mav)))
    param, status = link.poll(0.0)
    assert isinstance(param, ParamValue) and param.name == "MOT_THST_HOVER" and param.value == pytest.approx(0.39)
    assert isinstance(status, SysStatus) and status.reports_prearm and not status.armable


# --- signing ---------------------------------------------------------------------------------


def test_that_key_files_read_as_raw_hex_or_passphrase(tmp_path: Path) -> None:
    raw = os.urandom(32)
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex() + "\n")
    (tmp_path / "pass").write_text("correct horse\n")
    (tmp_path / "empty").write_text("  \n")
    assert load_signing_key(tmp_path / "raw") == raw
    assert load_signing_key(tmp_path / "hex") == raw
    assert load_signing_key(tmp_path / "pass") == hashlib.sha256(b"correct horse").digest()
    with pytest.raises(ConfigError, match="empty"):
        load_signing_key(tmp_path / "empty")
    with pytest.raises(ConfigError, match="cannot read"):
        load_signing_key(tmp_path / "missing")


def test_that_a_signing_link_rejects_and_counts_unsigned_and_wrongly_signed_packets() -> None:
    key = os.urandom(32)
    ours, theirs = memory_pair()
    link = MavlinkLink(ours, signing_key=key)
    plain = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    wrong = MavlinkLink(theirs, system_id=1, component_id=1, signing_key=os.urandom(32))
    theirs.send(bytes(plain.heartbeat_encode(2, 12, 157, 393216, 4).pack(plain)))
    wrong.queue_heartbeat()
    wrong.flush()
    assert link.poll(0.0) == [] and link.poll(0.0) == []
    assert (link.stats.unsigned_rejected, link.stats.bad_signatures) == (1, 1)
    time.sleep(0.001)  # pymavlink records a stream's timestamp even from a bad signature: sign later
    good = MavlinkLink(theirs, system_id=1, component_id=1, signing_key=key)
    good._queue(good._mav.heartbeat_encode(2, 12, 157, 393216, 4))
    good.flush()
    (heartbeat,) = link.poll(0.0)
    assert heartbeat.autopilot == 12  # type: ignore[union-attr]


# --- stream transports -----------------------------------------------------------------------


def test_that_a_frame_split_across_tcp_reads_arrives_whole() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = bytes(mav.heartbeat_encode(2, 12, 81, 0, 3).pack(mav))
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]

    def serve() -> None:
        conn, _ = server.accept()
        conn.sendall(b"\x00\x01" + packet[:7])
        threading.Event().wait(0.05)
        conn.sendall(packet[7:] + packet)
        threading.Event().wait(0.2)
        conn.close()

    thread = threading.Thread(target=serve)
    thread.start()
    link = MavlinkLink(TcpTransport.connect("127.0.0.1", port))
    seen = []
    try:
        while len(seen) < 2:
            seen += link.poll(2.0)
        with pytest.raises(LinkTimeout, match="closed"):
            link.poll(2.0)
    finally:
        link.close()
        thread.join()
        server.close()
    assert [h.autopilot for h in seen] == [12, 12]  # type: ignore[union-attr]
    assert link.stats.bad_packets == 1  # the two garbage bytes


def test_that_complete_frames_stops_before_a_partial_frame() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = bytes(mav.heartbeat_encode(2, 12, 81, 0, 3).pack(mav))
    assert complete_frames(bytearray(packet + packet[:5])) == len(packet)
    assert complete_frames(bytearray(b"\x01\x02")) == 2
    assert complete_frames(bytearray(packet[:2])) == 0
