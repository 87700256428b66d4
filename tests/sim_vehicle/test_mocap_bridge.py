"""The mocap bridge: geodetic to ENU, truth messages to the stack's frames, ATT_POS_MOCAP out,
and the bridge loop over real loopback UDP (a scripted sender standing in for the firmware)."""

from __future__ import annotations

import math
import os
import socket

import pytest
from hypothesis import given
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from flight.errors import ConfigError
from flight.frames import euler_from_quaternion, quaternion_from_euler, rotate_vector
from sim_vehicle.mocap import MocapConfig, PoseSample
from sim_vehicle.mocap_bridge import (
    Geodetic,
    MocapBridge,
    att_pos_mocap_fields,
    geodetic_to_enu,
    parse_origin,
    truth_from_message,
)
from tests.ground_station import queued_mocap_frames

# PX4 SIH's origin (SIH_LOC_LAT0, SIH_LOC_LON0, SIH_LOC_H0) and ArduPilot SITL's default home.
SIH = Geodetic(47.3977432, 8.5455942, 489.4)
CMAC = Geodetic(-35.363261, 149.165230, 584.0)

A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)


def radii_of_curvature(lat_deg: float) -> tuple[float, float]:
    """Meridional (M) and prime-vertical (N) radii of WGS84 at a latitude, m: textbook formulas,
    independent of the bridge's ECEF route."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1 - E2 * s * s)
    return A * (1 - E2) / w**3, A / w


def tangent_plane(origin: Geodetic, p: Geodetic) -> tuple[float, float, float]:
    """East/north/up to first order: d_lon (N + h) cos(lat), d_lat (M + h), d_alt."""
    m, n = radii_of_curvature(origin.lat_deg)
    north = math.radians(p.lat_deg - origin.lat_deg) * (m + origin.alt_m)
    east = math.radians(p.lon_deg - origin.lon_deg) * (n + origin.alt_m) * math.cos(math.radians(origin.lat_deg))
    return east, north, p.alt_m - origin.alt_m


# --- geodetic to ENU ---------------------------------------------------------------------------


def test_that_one_e7_degree_of_latitude_at_sih_origin_is_1_11_cm_north() -> None:
    # Fixture: M(47.3977 deg) = 6 369 ... km; 1e-7 deg = 1.745e-9 rad -> 1.1118 cm
    step = Geodetic(SIH.lat_deg + 1e-7, SIH.lon_deg, SIH.alt_m)
    m, _ = radii_of_curvature(SIH.lat_deg)

    # Test
    east, north, up = geodetic_to_enu(SIH, step)

    # Assert
    assert north == pytest.approx(math.radians(1e-7) * (m + SIH.alt_m), rel=1e-6)
    assert north == pytest.approx(0.011118, abs=2e-6)
    assert abs(east) < 1e-9 and abs(up) < 1e-6


@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-5, 20), st.sampled_from([SIH, CMAC]))
def test_that_enu_agrees_with_the_tangent_plane_formula_within_a_millimetre(
    de_m: float, dn_m: float, du_m: float, origin: Geodetic
) -> None:
    # Fixture: a point placed with the first-order formula, inverted by hand
    m, n = radii_of_curvature(origin.lat_deg)
    p = Geodetic(origin.lat_deg + math.degrees(dn_m / (m + origin.alt_m)),
                 origin.lon_deg + math.degrees(de_m / ((n + origin.alt_m) * math.cos(math.radians(origin.lat_deg)))),
                 origin.alt_m + du_m)

    # Test
    east, north, up = geodetic_to_enu(origin, p)

    # Assert: within 50 m the curvature terms (d^2 / 2R, about 0.2 mm) stay below a millimetre
    assert east == pytest.approx(de_m, abs=1e-3)
    assert north == pytest.approx(dn_m, abs=1e-3)
    assert up == pytest.approx(du_m, abs=1e-3)


def test_that_a_pure_climb_is_pure_up() -> None:
    # Fixture / Test
    east, north, up = geodetic_to_enu(SIH, Geodetic(SIH.lat_deg, SIH.lon_deg, SIH.alt_m + 1.9))

    # Assert
    assert up == pytest.approx(1.9, abs=1e-8)  # ECEF coordinates of 6.4e6 m carry about 1e-9 m
    assert abs(east) < 1e-8 and abs(north) < 1e-8


# --- truth messages ----------------------------------------------------------------------------


def hil_state(q_ned: tuple[float, float, float, float], lat_e7: int, lon_e7: int, alt_mm: int,
              v_cm_s: tuple[int, int, int] = (0, 0, 0)) -> mavlink.MAVLink_hil_state_quaternion_message:
    return mavlink.MAVLink_hil_state_quaternion_message(0, list(q_ned), 0.0, 0.0, 0.0, lat_e7, lon_e7, alt_mm,
                                                        *v_cm_s, 0, 0, 0, 0, 0)


def ned_euler_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """FRD -> NED quaternion from Z-Y-X Euler angles, written out here rather than borrowed."""
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def ned_dcm_column(roll: float, pitch: float, yaw: float, body: tuple[float, float, float]) -> tuple[float, ...]:
    """R_ned(roll, pitch, yaw) @ body, with R = Rz Ry Rx by explicit matrices."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    r = ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
         (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
         (-sp, cp * sr, cp * cr))
    return tuple(sum(r[i][j] * body[j] for j in range(3)) for i in range(3))


@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.1, 3.1))
def test_that_a_px4_truth_attitude_maps_body_axes_as_the_frames_say(roll: float, pitch: float, yaw: float) -> None:
    # Fixture: HIL_STATE_QUATERNION's FRD->NED attitude; the stack's body x (forward) is FRD x,
    #   its body y (left) is -FRD y; a NED vector (n, e, d) is ENU (e, n, -d)
    msg = hil_state(ned_euler_quaternion(roll, pitch, yaw), 473977432, 85455942, 489400)
    forward_ned = ned_dcm_column(roll, pitch, yaw, (1.0, 0.0, 0.0))
    left_ned = ned_dcm_column(roll, pitch, yaw, (0.0, -1.0, 0.0))

    # Test
    truth = truth_from_message("px4", msg, SIH)

    # Assert
    forward = rotate_vector(truth.attitude, (1.0, 0.0, 0.0))
    left = rotate_vector(truth.attitude, (0.0, 1.0, 0.0))
    assert forward == pytest.approx((forward_ned[1], forward_ned[0], -forward_ned[2]), abs=1e-9)
    assert left == pytest.approx((left_ned[1], left_ned[0], -left_ned[2]), abs=1e-9)
    assert truth.attitude[0] >= 0.0


def test_that_px4s_unnormalised_sign_on_the_ground_is_level_north_is_enu_yaw_90() -> None:
    # Fixture: what SIH sends on the ground, w = -1 (measured), lat/lon/alt of its origin
    msg = hil_state((-1.0, 0.0, 6.4e-9, 2.8e-9), 473977432, 85455942, 489399, (10, -20, 30))

    # Test
    truth = truth_from_message("px4", msg, Geodetic(47.3977432, 8.5455942, 489.399))

    # Assert: nose north = ENU yaw +90 deg; velocity (n, e, d) 0.1, -0.2, 0.3 m/s -> ENU (-0.2, 0.1, -0.3)
    roll, pitch, yaw = euler_from_quaternion(truth.attitude)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-7)
    assert yaw == pytest.approx(math.pi / 2, abs=1e-7)
    assert truth.position_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert truth.velocity_m_s == pytest.approx((-0.2, 0.1, -0.3))


def test_that_sim_state_uses_its_integer_latitude_and_longitude() -> None:
    # Fixture: ArduPilot SITL's SIM_STATE, 1.5 m north and 2 m up of home, the float lat/lon coarse
    m, _ = radii_of_curvature(CMAC.lat_deg)
    lat_int = round((CMAC.lat_deg + math.degrees(1.5 / (m + CMAC.alt_m))) * 1e7)
    q = ned_euler_quaternion(0.1, -0.2, 0.3)
    msg = mavlink.MAVLink_sim_state_message(*q, 0.1, -0.2, 0.3, 0, 0, -9.8, 0, 0, 0, -35.36, 149.16, 586.0, 0, 0,
                                            0.5, 0.0, -1.0, lat_int, round(CMAC.lon_deg * 1e7))

    # Test
    truth = truth_from_message("ardupilot", msg, CMAC)

    # Assert (1e-7 deg is 1.1 cm: that is the resolution)
    assert truth.position_m == pytest.approx((0.0, 1.5, 2.0), abs=0.012)
    assert truth.velocity_m_s == pytest.approx((0.0, 0.5, 1.0))
    roll, pitch, yaw = euler_from_quaternion(truth.attitude)
    assert (roll, pitch, yaw) == pytest.approx((0.1, 0.2, math.pi / 2 - 0.3), abs=1e-6)


def test_that_att_pos_mocap_carries_ned_and_frd_on_the_firmware_clock() -> None:
    # Fixture: a frame 2 s after the first sample, which came at 12.5 s of firmware time
    q_enu = quaternion_from_euler(0.05, -0.1, 0.4)
    frame = PoseSample(2.0, (1.0, 2.0, 3.0), q_enu, 200)

    # Test
    usec, q, x, y, z = att_pos_mocap_fields(frame, 12.5)

    # Assert
    assert usec == 14_500_000
    assert (x, y, z) == (2.0, 1.0, -3.0)
    assert euler_from_quaternion(q) == pytest.approx((0.05, 0.1, math.pi / 2 - 0.4), abs=1e-9)


@pytest.mark.parametrize(("text", "expected"), [("first", "first"), ("home", "home"),
                                                ("47.1,8.2,400", Geodetic(47.1, 8.2, 400.0))])
def test_that_an_origin_is_first_home_or_a_point(text: str, expected: object) -> None:
    assert parse_origin(text) == expected


@pytest.mark.parametrize("text", ["", "47,8", "a,b,c", "95,0,0", "nan,1,1"])
def test_that_a_bad_origin_names_the_option(text: str) -> None:
    with pytest.raises(ConfigError, match="--origin"):
        parse_origin(text)


# --- the loop over loopback UDP ------------------------------------------------------------------


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def test_that_the_bridge_turns_a_truth_stream_into_mocap_frames_over_udp() -> None:
    # Fixture: the stack's mocap port (a plain socket), the bridge between, and a scripted
    #   "firmware" that has already sent 0.5 s of a vehicle climbing at 0.5 m/s from 489.4 m: ATTITUDE
    #   (its clock) and HIL_STATE_QUATERNION at 100 Hz, queued in the bridge's socket (103 datagrams
    #   fit a default receive buffer).
    stack = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stack.bind(("127.0.0.1", 0))
    stack.settimeout(0.0)
    bridge_port = free_udp_port()
    vehicle = mavutil.mavlink_connection(f"udpin:127.0.0.1:{bridge_port}", source_system=1, source_component=197,
                                         dialect="common")
    out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{stack.getsockname()[1]}", source_system=1,
                                     source_component=197, dialect="common")
    firmware = mavutil.mavlink_connection(f"udpout:127.0.0.1:{bridge_port}", source_system=2, source_component=1,
                                          dialect="common")
    firmware.mav.heartbeat_send(2, 12, 0, 0, 3)
    for k in range(51):
        boot_ms = 5000 + 10 * k
        firmware.mav.attitude_send(boot_ms, 0, 0, 0, 0, 0, 0)
        firmware.mav.hil_state_quaternion_send(0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 473977432, 85455942,
                                               489400 + 5 * k, 0, 0, -50, 0, 0, 0, 0, 0)
    config = MocapConfig(rate_hz=100.0, position_noise_m=0.0, attitude_noise_rad=0.0, latency_s=0.02)
    bridge = MocapBridge("px4", vehicle, out, config, seed=1, timeout_s=5.0)

    # Test
    stats = bridge.run(duration_s=0.5)

    # Assert: every frame but the last two (still inside the 20 ms latency), z up 5 mm per 10 ms
    frames = queued_mocap_frames(stack)
    for link in (vehicle, out, firmware):
        link.close()
    assert stats.truth_samples == 51
    assert stats.origin is not None
    assert (stats.origin.lat_deg, stats.origin.lon_deg, stats.origin.alt_m) == pytest.approx((47.3977432, 8.5455942, 489.4))
    assert len(frames) == stats.poses_sent == 49
    assert [f.time_usec for f in frames] == [5_000_000 + 10_000 * k for k in range(49)]
    assert [f.z for f in frames] == pytest.approx([-0.005 * k for k in range(49)], abs=1e-6)
    assert all(abs(f.x) < 1e-6 and abs(f.y) < 1e-6 for f in frames)
    assert frames[0].q == pytest.approx(list(att_pos_mocap_fields(PoseSample(0, (0, 0, 0), (math.sqrt(0.5), 0, 0, math.sqrt(0.5)), 0), 0)[1]))
