"""The emulator's ArduCopter flavour against ArduCopter's documented behaviour (fact sheet sections 1, 8).

Most tests fly the pure state machine on the real dynamics (no sockets), 100 Hz ticks.  The GCS
failsafe is also tested over real loopback UDP (a ``sim-vehicle --autopilot ardupilot`` process
and a pymavlink peer), and through a whole ``flight.runner.fly`` against the bundled emulator.
"""

from __future__ import annotations

import math
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from flight.files import load_vehicle
from flight.frames import quaternion_from_euler
from flight.mission import load_mission
from flight.runner import RunOptions, fly
from sim_vehicle.ardupilot import GUIDED, GUIDED_NOGPS, LAND, STABILIZE, ArduCopterAutopilot
from sim_vehicle.autopilot import MAV_RESULT, AutopilotConfig
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.vehicle_state import RigidBodyState

LEVEL = quaternion_from_euler(0.0, 0.0, 0.0)
TICK_S = 0.01


class Flight:
    """Autopilot + quadrotor stepped together; ``setpoint`` is re-sent every tick unless None."""

    def __init__(self, **config: object) -> None:
        self.profile = load_vehicle("nano")
        self.autopilot = ArduCopterAutopilot(self.profile, AutopilotConfig(**config))  # type: ignore[arg-type]
        self.quad = Quadrotor(self.profile)
        self.state: RigidBodyState = self.quad.initial_state((0.0, 0.0, 0.0))
        self.t = 0.0

    def run(self, seconds: float, thrust: float | None = None, type_mask: int = 7) -> None:
        for _ in range(round(seconds / TICK_S)):
            if thrust is not None:
                self.autopilot.on_attitude_target(self.t, type_mask, LEVEL, thrust)
            sp = self.autopilot.control(self.t, self.state)
            self.state = self.quad.advance(self.state, sp, TICK_S)
            self.t += TICK_S

    def command(self, command: int, *params: float) -> int:
        padded = tuple(params) + (0.0,) * (7 - len(params))
        return self.autopilot.on_command(self.t, command, padded)

    def arm_in(self, mode: int) -> None:
        assert self.command(176, 1, mode) == MAV_RESULT["ACCEPTED"]
        assert self.command(400, 1) == MAV_RESULT["ACCEPTED"]


def test_that_it_boots_in_stabilize_and_reports_ardupilot_in_the_heartbeat() -> None:
    # Fixture / Test
    ap = Flight().autopilot
    # Assert
    assert ap.mav_autopilot == 3
    assert ap.custom_mode == STABILIZE
    assert ap.base_mode & 1 and not ap.base_mode & 128


def test_that_attitude_targets_act_only_in_guided_modes() -> None:
    # Fixture
    flight = Flight()
    # Test: a setpoint in STABILIZE is ignored; in GUIDED_NOGPS it is taken.
    flight.autopilot.on_attitude_target(0.0, 7, LEVEL, 0.6)
    ignored = flight.autopilot.setpoints_ignored
    flight.command(176, 1, GUIDED_NOGPS)
    flight.autopilot.on_attitude_target(0.0, 7, LEVEL, 0.6)
    # Assert
    assert ignored == 1
    assert flight.autopilot.setpoints_received == 1


@pytest.mark.parametrize("mask", [64, 1, 3, 128])
def test_that_throttle_ignore_partial_rates_and_rate_only_targets_are_rejected(mask: int) -> None:
    # Fixture
    flight = Flight()
    flight.command(176, 1, GUIDED_NOGPS)
    # Test
    flight.autopilot.on_attitude_target(0.0, mask, LEVEL, 0.6)
    # Assert
    assert flight.autopilot.setpoints_received == 0 and flight.autopilot.setpoints_ignored == 1


def test_that_a_non_unit_quaternion_is_rejected() -> None:
    # Fixture
    flight = Flight()
    flight.command(176, 1, GUIDED_NOGPS)
    # Test: |q| = 1.01 (ArduCopter wants 1 +- 1e-3).
    flight.autopilot.on_attitude_target(0.0, 7, (1.01, 0.0, 0.0, 0.0), 0.6)
    # Assert
    assert flight.autopilot.setpoints_received == 0


def test_that_thrust_is_a_climb_rate_by_default() -> None:
    # Fixture: armed in GUIDED_NOGPS, climbed to some height at 0.75 (0.5 * 2 * 2.5 m/s = 1.25 m/s).
    flight = Flight()
    flight.arm_in(GUIDED_NOGPS)
    flight.run(3.0, thrust=0.75)
    climbing = flight.state.velocity_m_s[2]
    # Test: 0.5 holds altitude.
    flight.run(2.0, thrust=0.5)
    z0 = flight.state.position_m[2]
    flight.run(2.0, thrust=0.5)
    # Assert
    # The climb-rate loop is proportional, so drag (0.03 N s/m on the 0.2 kg nano) leaves it
    # short by 0.03 * 1.25 / (0.2 * 3) = 0.06 m/s.
    assert climbing == pytest.approx(1.25 - 0.0625, abs=0.02)
    assert abs(flight.state.position_m[2] - z0) < 0.02
    assert abs(flight.state.velocity_m_s[2]) < 0.02


def test_that_guid_options_bit_3_makes_thrust_thrust() -> None:
    # Fixture
    flight = Flight()
    assert flight.autopilot.set_param("GUID_OPTIONS", 8.0)
    flight.arm_in(GUIDED_NOGPS)
    hover = flight.profile.hover_thrust
    # Test: a little above hover thrust climbs and keeps accelerating (no climb-rate loop).
    flight.run(2.0, thrust=hover + 0.05)
    v1 = flight.state.velocity_m_s[2]
    flight.run(1.0, thrust=hover + 0.05)
    # Assert
    assert flight.state.velocity_m_s[2] > v1 > 0.2


def test_that_guid_timeout_levels_holds_altitude_and_stays_armed() -> None:
    # Fixture: climb, then stop sending.
    flight = Flight()
    flight.arm_in(GUIDED_NOGPS)
    flight.run(2.0, thrust=0.7)
    # Test
    flight.run(8.0, thrust=None)
    # Assert: after GUID_TIMEOUT (3 s) it holds zero climb, armed, no failsafe.
    assert flight.autopilot.armed
    assert abs(flight.state.velocity_m_s[2]) < 0.05
    assert flight.state.position_m[2] > 0.5
    assert any("GUID_TIMEOUT" in text for _, text in flight.autopilot.events)


def test_that_land_descends_at_land_speed_and_disarms_on_touchdown() -> None:
    # Fixture
    flight = Flight()
    flight.arm_in(GUIDED_NOGPS)
    flight.run(2.0, thrust=0.8)
    # Test
    assert flight.command(176, 1, LAND) == MAV_RESULT["ACCEPTED"]
    flight.run(2.0)
    sinking = flight.state.velocity_m_s[2]
    flight.run(30.0)
    # Assert: LAND_SPEED 50 cm/s, then disarmed on the ground.
    assert sinking == pytest.approx(-0.5, abs=0.05)
    assert not flight.autopilot.armed
    assert flight.state.on_ground


def test_that_arming_fails_until_the_estimator_is_ready() -> None:
    # Fixture: the EKF takes 5 s to converge.
    flight = Flight(estimator_ready_s=5.0)
    flight.command(176, 1, GUIDED_NOGPS)
    # Test
    early = flight.command(400, 1)
    flight.run(5.05)
    late = flight.command(400, 1)
    # Assert: FAILED with a PreArm reason, then ACCEPTED.
    assert early == MAV_RESULT["FAILED"]
    assert any(text.startswith("PreArm") for _, text in flight.autopilot.statustexts)
    assert late == MAV_RESULT["ACCEPTED"]


def test_that_an_idle_armed_vehicle_disarms_after_disarm_delay() -> None:
    # Fixture
    flight = Flight()
    flight.arm_in(GUIDED)
    # Test: armed on the ground, nothing asked of it.
    flight.run(9.5)
    still = flight.autopilot.armed
    flight.run(1.0)
    # Assert: DISARM_DELAY is 10 s.
    assert still and not flight.autopilot.armed


def test_that_nav_takeoff_in_guided_climbs_to_the_altitude_and_holds() -> None:
    # Fixture
    flight = Flight()
    flight.arm_in(GUIDED)
    # Test
    assert flight.command(22, 0, 0, 0, 0, 0, 0, 1.5) == MAV_RESULT["ACCEPTED"]
    flight.run(12.0)
    # Assert
    assert flight.state.position_m[2] == pytest.approx(1.5, abs=0.1)
    assert math.isclose(flight.state.velocity_m_s[2], 0.0, abs_tol=0.05)


# ------------------------------------------------------------------ the GCS failsafe
GCS_SYSID = 1  # the offboard stack's system id, which its SETUP makes the vehicle's GCS


def test_that_the_gcs_failsafe_is_off_by_default_with_arducopters_defaults() -> None:
    # Fixture / Test
    params = Flight().autopilot.params
    # Assert: Copter 4.7 names (the SITL in shared/firmware is 4.7.0-dev), ArduCopter's defaults.
    assert params["FS_GCS_ENABLE"] == 0.0 and params["FS_GCS_TIMEOUT"] == 5.0 and params["MAV_GCS_SYSID"] == 255.0
    assert "SYSID_MYGCS" not in params


def gcs_flight(**params: float) -> Flight:
    """Armed in GUIDED_NOGPS, climbed to about 1.3 m with the GCS (system 1) heard every tick."""
    flight = Flight()
    for name, value in {"FS_GCS_ENABLE": 5.0, "MAV_GCS_SYSID": float(GCS_SYSID), **params}.items():
        assert flight.autopilot.set_param(name, value)
    flight.arm_in(GUIDED_NOGPS)
    for tick in range(150):
        assert flight.autopilot.on_heartbeat(flight.t, GCS_SYSID)
        flight.run(TICK_S, thrust=0.8 if tick < 100 else 0.5)  # climb, then hold (0.5 is zero climb)
    return flight


def test_that_a_silent_gcs_lands_and_disarms_the_vehicle_after_fs_gcs_timeout() -> None:
    # Fixture: in the air, the GCS last heard now; its setpoints stop too.
    flight = gcs_flight()
    assert flight.state.position_m[2] > 0.5
    silent_from = flight.t
    # Test: fly on with nothing from the GCS.
    flight.run(4.9)
    before = flight.autopilot.mode
    flight.run(0.2)
    switched = flight.autopilot.mode
    flight.run(10.0)
    # Assert: GUID_TIMEOUT's hold until FS_GCS_TIMEOUT (5 s), then LAND, which lands and disarms.
    assert before == GUIDED_NOGPS and switched == LAND
    assert not flight.autopilot.armed and flight.state.on_ground
    texts = [text for _, text in flight.autopilot.events]
    assert any(text.startswith("failsafe: GCS lost for FS_GCS_TIMEOUT (5 s), FS_GCS_ENABLE 5 (Land)") for text in texts)
    assert "disarmed: landed in LAND" in texts
    assert (4, "GCS Failsafe") in flight.autopilot.statustexts
    landing_at = next(t for t, text in flight.autopilot.events if text.startswith("failsafe: GCS lost"))
    assert landing_at - silent_from == pytest.approx(5.0, abs=2 * TICK_S)


def test_that_heartbeats_from_another_system_are_not_gcs_contact() -> None:
    # Fixture: the GCS (system 1) goes silent; a ground station (system 255) keeps talking.
    flight = gcs_flight()
    # Test
    for _ in range(600):
        assert not flight.autopilot.on_heartbeat(flight.t, 255)
        flight.run(TICK_S)
    # Assert: it is not the GCS, so the failsafe came all the same.
    assert flight.autopilot.mode == LAND


def test_that_the_gcs_failsafe_waits_while_the_gcs_talks_and_never_fires_disabled() -> None:
    # Fixture: one flight whose GCS keeps talking (heartbeats at 1 Hz), one with the failsafe off.
    talking, disabled = gcs_flight(), gcs_flight(FS_GCS_ENABLE=0.0)
    # Test
    for _ in range(10):
        talking.autopilot.on_heartbeat(talking.t, GCS_SYSID)
        talking.run(1.0)
    disabled.run(10.0)
    # Assert
    assert talking.autopilot.mode == GUIDED_NOGPS and talking.autopilot.armed
    assert disabled.autopilot.mode == GUIDED_NOGPS and disabled.autopilot.armed


def test_that_a_gcs_never_heard_starts_no_failsafe() -> None:
    # Fixture: FS_GCS_ENABLE set, but MAV_GCS_SYSID (255) never speaks (ArduCopter's gcs_last_seen_ms == 0).
    flight = Flight()
    flight.autopilot.set_param("FS_GCS_ENABLE", 5.0)
    flight.arm_in(GUIDED_NOGPS)
    # Test
    flight.run(1.5, thrust=0.8)
    flight.run(8.0)
    # Assert
    assert flight.autopilot.mode == GUIDED_NOGPS and flight.autopilot.armed


def test_that_the_gcs_failsafe_on_the_ground_disarms_at_once() -> None:
    # Fixture: armed on the ground in GUIDED, the GCS heard once.
    flight = Flight()
    flight.autopilot.set_param("FS_GCS_ENABLE", 5.0)
    flight.autopilot.set_param("MAV_GCS_SYSID", float(GCS_SYSID))
    flight.arm_in(GUIDED)
    flight.autopilot.on_heartbeat(flight.t, GCS_SYSID)
    # Test
    flight.run(5.1)
    # Assert: ArduCopter's should_disarm_on_failsafe (landed): disarmed, not switched to LAND.
    assert not flight.autopilot.armed and flight.autopilot.mode == GUIDED
    assert (4, "GCS Failsafe - Disarming") in flight.autopilot.statustexts


# ------------------------------------------------------------ over real loopback UDP
@contextmanager
def ardupilot_emulator(*args: str) -> Iterator[str]:
    """A real-time ``sim-vehicle --autopilot ardupilot`` on a free loopback port; yields its address."""
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--listen", "127.0.0.1:0", "--autopilot", "ardupilot",
                             *args], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 60.0)
        line = proc.stdout.readline() if ready else ""
        assert "listening on" in line, line
        yield line.split("listening on ", 1)[1].split()[0]
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


class Peer:
    """A pymavlink peer with system id 1 over UDP (``udpout``), as the offboard stack talks."""

    def __init__(self, address: str) -> None:
        self.conn: Any = mavutil.mavlink_connection(f"udpout:{address}", source_system=GCS_SYSID, source_component=191)
        self.last: Any = None

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(18, 8, 0, 0, 4)

    def wait(self, kind: str, timeout_s: float = 5.0, heartbeats: bool = True, **fields: Any) -> Any:
        """The next ``kind`` message whose fields match; a HEARTBEAT of ours every 0.5 s meanwhile."""
        deadline = time.monotonic() + timeout_s
        next_beat = 0.0
        while time.monotonic() < deadline:
            if heartbeats and time.monotonic() >= next_beat:
                self.heartbeat()
                next_beat = time.monotonic() + 0.5
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT":
                self.last = msg
            if msg.get_type() == kind and all(getattr(msg, k) == v for k, v in fields.items()):
                return msg
        pytest.fail(f"no {kind} with {fields} within {timeout_s:g} s")

    def param(self, name: str, value: float | None = None) -> float:
        """Read (or set, with ``value``) one parameter; the PARAM_VALUE it is answered with."""
        if value is None:
            self.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        else:
            self.conn.mav.param_set_send(1, 1, name.encode(), value, 6)
        return float(self.wait("PARAM_VALUE", param_id=name).param_value)

    def command(self, command: int, *params: float) -> int:
        values = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *values)
        return int(self.wait("COMMAND_ACK", command=command).result)

    def close(self) -> None:
        self.conn.close()


def test_that_the_gcs_failsafe_parameters_are_read_and_set_over_udp() -> None:
    with ardupilot_emulator() as address:
        peer = Peer(address)
        try:
            peer.wait("HEARTBEAT")
            # Test: what the stack's SETUP does: read, set, read back; an out-of-range set is refused.
            read = {name: peer.param(name) for name in ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "MAV_GCS_SYSID")}
            set_enable = peer.param("FS_GCS_ENABLE", 5.0)
            set_sysid = peer.param("MAV_GCS_SYSID", float(GCS_SYSID))
            refused = peer.param("FS_GCS_TIMEOUT", 0.5)
            back = {name: peer.param(name) for name in ("FS_GCS_ENABLE", "MAV_GCS_SYSID", "FS_GCS_TIMEOUT")}
        finally:
            peer.close()
    # Assert
    assert read == {"FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "MAV_GCS_SYSID": 255.0}
    assert set_enable == 5.0 and set_sysid == float(GCS_SYSID) and refused == 5.0
    assert back == {"FS_GCS_ENABLE": 5.0, "MAV_GCS_SYSID": float(GCS_SYSID), "FS_GCS_TIMEOUT": 5.0}


@pytest.mark.slow
def test_that_a_silent_peer_over_udp_is_landed_and_disarmed_by_the_gcs_failsafe() -> None:
    with ardupilot_emulator("--estimator-delay", "0") as address:
        peer = Peer(address)
        try:
            # Fixture: the failsafe set up as the stack's SETUP does (2 s, ArduCopter's shortest), in
            # GUIDED, armed, NAV_TAKEOFF to 1 m, heartbeats every 0.5 s.
            peer.wait("HEARTBEAT")
            assert peer.param("FS_GCS_ENABLE", 5.0) == 5.0
            assert peer.param("MAV_GCS_SYSID", float(GCS_SYSID)) == float(GCS_SYSID)
            assert peer.param("FS_GCS_TIMEOUT", 2.0) == 2.0
            assert peer.command(176, 1, GUIDED) == 0
            assert peer.command(400, 1) == 0
            assert peer.command(22, 0, 0, 0, 0, 0, 0, 1.0) == 0
            peer.command(511, 32, 100_000)  # LOCAL_POSITION_NED at 10 Hz
            peer.wait("LOCAL_POSITION_NED", timeout_s=10.0, heartbeats=True)
            deadline = time.monotonic() + 10.0
            while peer.wait("LOCAL_POSITION_NED").z > -0.8:
                assert time.monotonic() < deadline, "no climb to 0.8 m"
            # Test: the peer goes silent.
            silent = time.monotonic()
            landing = peer.wait("HEARTBEAT", timeout_s=10.0, heartbeats=False, custom_mode=LAND)
            landing_after_s = time.monotonic() - silent
            disarmed = peer.wait("HEARTBEAT", timeout_s=20.0, heartbeats=False, base_mode=landing.base_mode & ~128)
        finally:
            peer.close()
    # Assert: LAND about FS_GCS_TIMEOUT after the last heartbeat (0.5 s before silence at most), then disarmed.
    assert landing.base_mode & 128
    assert 1.4 <= landing_after_s <= 4.0, landing_after_s
    assert disarmed.custom_mode == LAND and not disarmed.base_mode & 128


def test_that_an_ardupilot_flight_sets_up_the_gcs_failsafe_without_a_retry(tmp_path: Path) -> None:
    # Fixture: a short mission against the bundled emulator's ArduPilot flavour, in lockstep.
    mission = tmp_path / "m.yaml"
    mission.write_text("route: {waypoints: [[0, 0, 0.8], [0.4, 0.2, 0.8]]}\ntrajectory: {segment_time_s: 1.5}\n"
                       "hold_s: 0.5\n", encoding="utf-8")
    # Test
    summary = fly(load_mission(mission), RunOptions(autopilot="ardupilot", lockstep=True, speed=None,
                                                    run_dir=tmp_path / "run"))
    # Assert: no warning, every answer verified; SETUP's requests all answered first time (a retry
    # waits the 0.5 s command timeout, and SETUP here takes a few ticks).
    events = [(e["t_s"], e["event"]) for e in summary["events"]]
    texts = [text for _, text in events]
    assert summary["outcome"] == "COMPLETED", texts
    assert not any("not reported" in text for text in texts), texts
    assert "setup: FS_GCS_ENABLE set to 5 and verified: the vehicle lands if this process dies" in texts
    assert any(text.startswith("setup: MAV_GCS_SYSID set to 1 (was 255) and verified") for text in texts), texts
    assert not any("never acknowledged" in text for text in texts)
    setup_s = next(t for t, text in events if text == "phase SETUP")
    after_s = next(t for t, text in events if text.startswith("phase ") and t >= setup_s and text != "phase SETUP")
    assert after_s - setup_s < 0.5, (setup_s, after_s)
