"""Pointing the stack at a "real" vehicle: both emulator flavours through the --connect path.

Every flight here goes through ``flight fly --connect`` (or ``fly`` with
``RunOptions.connect``) to a standalone ``sim-vehicle`` process over loopback
UDP, the path a user takes with a real PX4 or ArduPilot vehicle.  Flights are
lockstep (simulated time) so assertions do not depend on the machine; the one
test that needs real time (MAVProxy) asserts only outcomes with generous
bounded waits.
"""

from __future__ import annotations

import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from flight.mission import load_mission
from flight.runner import RunOptions, fly

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
SHORT = {"route": {"waypoints": [[0, 0, 0.8], [0.4, 0.2, 0.8]]}, "trajectory": {"segment_time_s": 1.5}, "hold_s": 0.5}


@contextmanager
def emulator(*args: str) -> Iterator[tuple[str, list[str]]]:
    """A standalone sim-vehicle on a free port; yields (address, output lines after it stops)."""
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--listen", "127.0.0.1:0", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 60.0)
    line = proc.stdout.readline() if ready else ""
    assert "listening on" in line, (line, proc.stderr.read() if proc.stderr else "")
    out: list[str] = [line]
    try:
        yield line.split("listening on ", 1)[1].split()[0], out
    finally:
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=20)
        out.extend(rest.splitlines())


def final_state(lines: list[str]) -> str:
    return next(l for l in lines if l.startswith("sim-vehicle final state"))


def events(summary: dict[str, Any]) -> list[str]:
    return [e["event"] for e in summary["events"]]


@pytest.fixture
def mission_file(tmp_path: Path) -> Callable[..., Path]:
    import yaml

    def write(data: dict[str, Any] | None = None, name: str = "m") -> Path:
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(data or SHORT), encoding="utf-8")
        return path

    return write


def fly_connected(path: Path, address: str, run_dir: Path, **options: Any) -> dict[str, Any]:
    return fly(load_mission(path), RunOptions(connect=address, lockstep=True, speed=None, run_dir=run_dir, **options))


@pytest.mark.slow
@pytest.mark.parametrize("flavour, extra", [("px4", {}), ("ardupilot", {}), ("ardupilot", {"ardupilot_thrust": "climb_rate"})])
def test_that_both_autopilot_flavours_fly_through_the_connect_path(mission_file: Callable[..., Path], tmp_path: Path,
                                                                   flavour: str, extra: dict[str, Any]) -> None:
    # Fixture
    path = mission_file()
    with emulator("--lockstep", "--speed", "max", "--autopilot", flavour) as (address, out):
        # Test: --autopilot auto reads HEARTBEAT.autopilot
        summary = fly_connected(path, address, tmp_path / "run", **extra)
    # Assert
    assert summary["outcome"] == "COMPLETED", events(summary)
    text = events(summary)
    assert any(t.startswith(f"connect: autopilot {12 if flavour == 'px4' else 3} ({flavour})") for t in text)
    assert "setup: MAV_CMD_SET_MESSAGE_INTERVAL SYS_STATUS at 2 Hz: ACCEPTED" in text
    hover = "MPC_THR_HOVER" if flavour == "px4" else "MOT_THST_HOVER"
    assert any(t.startswith("setup: hover thrust") and hover in t for t in text)
    if flavour == "ardupilot":
        wanted = "GUID_OPTIONS set to 8 and verified" if not extra else "GUID_OPTIONS = 0: thrust means a climb rate"
        assert any(wanted in t for t in text), text
        assert any(t.startswith("READY: waiting for the autopilot's pre-arm checks to pass") for t in text)
    assert max(summary["position_error"]["max"]) < 0.2
    assert final_state(out).startswith("sim-vehicle final state: disarmed, on the ground")


@pytest.mark.slow
def test_that_a_wrong_autopilot_choice_stops_before_anything_arms(mission_file: Callable[..., Path], tmp_path: Path) -> None:
    with emulator("--lockstep", "--speed", "max", "--autopilot", "ardupilot") as (address, out):
        summary = fly_connected(mission_file(), address, tmp_path / "run", autopilot="px4")
    assert summary["outcome"] == "ABORTED_BEFORE_ARMING"
    assert any("--autopilot px4 was given but the vehicle reports ArduPilot" in t for t in events(summary))
    assert "armed" not in " ".join(l for l in out if l.startswith("sim-vehicle event"))


@pytest.mark.slow
@pytest.mark.parametrize("flavour, option, reason, refused", [
    ("px4", "--deny-arming", "battery unhealthy", "MAV_CMD_COMPONENT_ARM_DISARM"),
    ("px4", "--deny-mode", "no RC", "OFFBOARD MAV_CMD_DO_SET_MODE"),
    ("ardupilot", "--deny-mode", "compass not calibrated", "GUIDED_NOGPS MAV_CMD_DO_SET_MODE"),
    ("ardupilot", "--deny-arming", "Throttle too high", "MAV_CMD_COMPONENT_ARM_DISARM"),
])
def test_that_a_refused_mode_or_arm_aborts_cleanly_and_says_why(mission_file: Callable[..., Path], tmp_path: Path,
                                                                 flavour: str, option: str, reason: str, refused: str) -> None:
    with emulator("--lockstep", "--speed", "max", "--autopilot", flavour, option, reason) as (address, out):
        summary = fly_connected(mission_file(), address, tmp_path / "run")
    # Assert
    assert summary["outcome"] == "REJECTED"
    text = events(summary)
    last = text[-2]
    if flavour == "px4":
        # PX4 answers TEMPORARILY_REJECTED: asked again, with a countdown, until the phase's limit.
        phase = "ARM" if "ARM" in refused else "OFFBOARD"
        assert sum(t.startswith(f"{phase}: waiting for the autopilot to accept") for t in text) >= 10, text
        assert last.startswith(f"{phase.lower()} timed out: waited 60 s"), last
        assert f"last answer: {refused}" in last and "TEMPORARILY_REJECTED" in last, last
    else:
        assert last.startswith(refused), last
        assert "FAILED" in last
    assert reason in last  # the vehicle's STATUSTEXT, quoted
    assert final_state(out).startswith("sim-vehicle final state: disarmed, on the ground")
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["outcome"] == "REJECTED"


@pytest.mark.slow
def test_that_an_autopilot_that_never_becomes_armable_times_out_with_a_countdown(mission_file: Callable[..., Path], tmp_path: Path) -> None:
    with emulator("--lockstep", "--speed", "max", "--autopilot", "ardupilot", "--estimator-delay", "1000") as (address, _):
        summary = fly(load_mission(mission_file()), RunOptions(connect=address, lockstep=True, speed=None, run_dir=tmp_path / "r"))
    assert summary["outcome"] == "PREFLIGHT_FAILED"
    text = events(summary)
    countdown = [t for t in text if t.startswith("READY: waiting for the autopilot's pre-arm checks to pass")]
    assert len(countdown) >= 10  # every 5 s of the 60 s
    assert any("waited 60 s for the autopilot's pre-arm checks to pass" in t for t in text), text


@pytest.mark.slow
def test_that_a_dry_run_checks_everything_and_arms_nothing(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    with emulator("--lockstep", "--speed", "max") as (address, out):
        proc = subprocess.run([sys.executable, "-m", "flight", "fly", str(mission_file()), "--connect", address, "--lockstep",
                               "--speed", "max", "--dry-run", "--run-dir", str(tmp_path / "run")],
                              check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["outcome"] == "DRY_RUN"
    last = events(summary)[-2]
    assert last.startswith("dry run: every check passed. Would switch to OFFBOARD (MAV_CMD_DO_SET_MODE 1, 6, 0), arm")
    assert "preflight passed" in events(summary)
    emulator_events = [l for l in out if l.startswith("sim-vehicle event")]
    assert not any("armed" in l or "mode" in l for l in emulator_events), emulator_events


@pytest.mark.slow
def test_that_a_low_battery_fails_preflight(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    with emulator("--lockstep", "--speed", "max", "--battery", "12") as (address, _):
        summary = fly_connected(mission_file(), address, tmp_path / "run")
    assert summary["outcome"] == "PREFLIGHT_FAILED"
    assert "preflight failed: battery at 12 % (minimum 20 %)" in events(summary)


@pytest.mark.slow
@pytest.mark.parametrize("flavour, land_mode", [("px4", "AUTO.LAND"), ("ardupilot", "LAND")])
def test_that_a_stale_pose_lands_through_the_autopilot(tmp_path: Path, mission_file: Callable[..., Path], flavour: str, land_mode: str) -> None:
    path = mission_file({**SHORT, "trajectory": {"segment_time_s": 6.0}})
    with emulator("--lockstep", "--speed", "max", "--autopilot", flavour, "--dropout", "9:1000") as (address, out):
        summary = fly_connected(path, address, tmp_path / "run")
    assert summary["outcome"] == "POSE_LOST"
    text = events(summary)
    assert any(t.startswith("failsafe: no pose") and t.endswith(land_mode) for t in text), text
    assert "failsafe: vehicle landed and disarmed" in text
    assert final_state(out).startswith("sim-vehicle final state: disarmed, on the ground")


@pytest.mark.slow
def test_that_a_lost_link_ends_landed_and_disarmed_and_says_so(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    # Fixture: the radio is out for 12 s of simulated time in the middle of the track.
    path = mission_file({**SHORT, "trajectory": {"segment_time_s": 8.0}})
    with emulator("--lockstep", "--speed", "max", "--link-outage", "9:12") as (address, out):
        summary = fly_connected(path, address, tmp_path / "run")
    # Assert: PX4's own setpoint-loss failsafe landed it; the flight says why.
    assert summary["outcome"] == "LINK_LOST"
    text = events(summary)
    assert any(t.startswith("failsafe: nothing from the autopilot (no HEARTBEAT, no telemetry) for 3 s; link lost") for t in text), text
    assert "link back: the vehicle is disarmed" in text
    state = final_state(out)
    assert state.startswith("sim-vehicle final state: disarmed, on the ground"), state
    assert any("failsafe: offboard setpoints lost" in l for l in out)


@pytest.mark.slow
def test_that_a_geofence_breach_lands_from_where_the_vehicle_is(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    # Fixture: a much lighter true vehicle than believed climbs through a ceiling 0.15 m above the hover.
    import yaml

    vehicle = yaml.safe_load((Path(__file__).resolve().parents[2] / "flight" / "vehicles" / "nano.yaml").read_text())
    vehicle["flight_volume_m"] = [-2.0, 2.0, -2.0, 2.0, 0.0, 0.9]
    vpath = tmp_path / "tight.yaml"
    vpath.write_text(yaml.safe_dump(vehicle))
    path = mission_file({**SHORT, "vehicle": str(vpath), "hold_s": 3.0})
    with emulator("--lockstep", "--speed", "max", "--vehicle", str(vpath), "--mass", "0.12") as (address, out):
        summary = fly_connected(path, address, tmp_path / "run", geofence_margin_m=0.05)
    assert summary["outcome"] == "GEOFENCE", events(summary)
    assert any(t.startswith("failsafe: geofence breach at") for t in events(summary))
    assert final_state(out).startswith("sim-vehicle final state: disarmed, on the ground")
    assert float(re.search(r"max z=([0-9.]+)", final_state(out)).group(1)) < 2.0  # never flew away


@pytest.mark.slow
def test_that_sigterm_lands_then_disarms(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    path = mission_file({**SHORT, "hold_s": 600.0})
    with emulator("--lockstep", "--speed", "max") as (address, out):
        proc = subprocess.Popen([sys.executable, "-m", "flight", "fly", str(path), "--connect", address, "--lockstep",
                                 "--speed", "max", "--run-dir", str(tmp_path / "run")],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stderr is not None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if "HOLD" in line or not line:
                break
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
    assert proc.returncode == 1
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["outcome"] == "INTERRUPTED"
    text = events(summary)
    assert "interrupt: landing from the current position" in text
    assert text.index("landed") < text.index("disarmed")
    assert final_state(out).startswith("sim-vehicle final state: disarmed, on the ground")


@pytest.mark.slow
def test_that_signing_rejects_unsigned_strangers_and_flies_signed(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    # Fixture: a key file; an attacker speaks first, unsigned and with a wrong key.
    key = tmp_path / "key.hex"
    key.write_text(os.urandom(32).hex())
    wrong = os.urandom(32)
    with emulator("--lockstep", "--speed", "max", "--signing-key", str(key)) as (address, out):
        host, port = address.rsplit(":", 1)
        attacker = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=1, source_component=191, dialect="common")
        # MAVLink 2 explicitly: mavutil picks MAVLink 1 unless MAVLINK20 happens to be set in the
        # environment, and a MAVLink 1 packet cannot carry the (wrong) signature this test needs.
        attacker.mav = mavlink2.MAVLink(attacker, srcSystem=1, srcComponent=191)
        for _ in range(3):
            attacker.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm, unsigned
            attacker.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9)
        attacker.setup_signing(wrong, sign_outgoing=True)
        attacker.mav.command_long_send(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)  # forced disarm, wrong key
        time.sleep(0.3)  # let the emulator read them before the flight starts (outcome only asserted)
        # Test
        summary = fly_connected(mission_file(), address, tmp_path / "run", signing_key=key)
        attacker.close()
    # Assert
    assert summary["outcome"] == "COMPLETED", events(summary)
    stopped = next(l for l in out if l.startswith("sim-vehicle stopped"))
    unsigned = int(re.search(r"(\d+) unsigned rejected", stopped).group(1))
    bad = int(re.search(r"(\d+) wrongly signed", stopped).group(1))
    assert unsigned >= 6 and bad >= 1, stopped
    assert summary["link"]["unsigned_rejected"] == 0
    assert any("signed; 0 unsigned" in t for t in events(summary))


@pytest.mark.slow
def test_that_an_unsigned_flight_to_a_signing_vehicle_never_connects(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    key = tmp_path / "key.bin"
    key.write_bytes(os.urandom(32))
    with emulator("--lockstep", "--speed", "max", "--signing-key", str(key)) as (address, _):
        proc = subprocess.run([sys.executable, "-m", "flight", "fly", str(mission_file()), "--connect", address, "--lockstep",
                               "--speed", "max", "--connect-timeout", "2", "--run-dir", str(tmp_path / "run")],
                              check=False, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3
    assert "nothing answered" in proc.stderr


@pytest.mark.slow
def test_that_poses_from_a_separate_mocap_port_fly_and_are_forwarded(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    mocap_port = sock.getsockname()[1]
    sock.close()
    with emulator("--lockstep", "--speed", "max", "--mocap-to", f"127.0.0.1:{mocap_port}") as (address, out):
        summary = fly_connected(mission_file(), address, tmp_path / "run", pose_source=f"mocap:udpin:127.0.0.1:{mocap_port}",
                                forward_mocap=True)
    assert summary["outcome"] == "COMPLETED", events(summary)
    assert summary["link"]["pose_datagrams"] > 100
    stopped = next(l for l in out if l.startswith("sim-vehicle stopped"))
    assert int(re.search(r"(\d+) vision poses in", stopped).group(1)) > 50
    log = mavutil.mavlink_connection(str(tmp_path / "run" / "traffic.tlog"))
    odometry = []
    while (msg := log.recv_match(type="ODOMETRY")) is not None:
        odometry.append(msg)
    log.close()
    assert odometry and all(m.estimator_type == 2 and m.frame_id == 1 and m.child_frame_id == 12 for m in odometry)


@pytest.mark.slow
def test_that_the_autopilot_pose_source_flies_on_local_position(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    with emulator("--lockstep", "--speed", "max", "--autopilot", "ardupilot") as (address, _):
        summary = fly_connected(mission_file(), address, tmp_path / "run", pose_source="autopilot")
    assert summary["outcome"] == "COMPLETED", events(summary)
    assert "setup: MAV_CMD_SET_MESSAGE_INTERVAL LOCAL_POSITION_NED at 100 Hz: ACCEPTED" in events(summary)


def _mavproxy_script() -> str:
    """MAVProxy's entry script in this environment (a declared test dependency), PATH or not."""
    import sysconfig

    script = Path(sysconfig.get_path("scripts")) / "mavproxy.py"
    found = script if script.is_file() else shutil.which("mavproxy.py")
    assert found, "MAVProxy is missing: install the test extras (pip install '.[test]')"
    return str(found)


@pytest.mark.slow
def test_that_mavproxy_arms_the_ardupilot_emulator_and_climbs(tmp_path: Path) -> None:
    # Fixture: the emulator in real time; MAVProxy (a tool we did not write) connects and forwards to us.
    # MAVProxy reads its console commands from stdin only in interactive mode (--non-interactive
    # ignores them), so it runs interactive with a pipe for stdin.
    import socket

    watch = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    watch.bind(("127.0.0.1", 0))
    watch_port = watch.getsockname()[1]
    watch.close()
    with emulator("--autopilot", "ardupilot", "--estimator-delay", "1", "--mocap-rate", "50") as (address, _):
        mavproxy = subprocess.Popen(
            [sys.executable, _mavproxy_script(), f"--master=udpout:{address}", f"--out=udp:127.0.0.1:{watch_port}",
             "--default-modules=mode,arm,cmdlong,param", f"--state-basedir={tmp_path}", "--streamrate=10"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
        watcher = mavutil.mavlink_connection(f"udpin:127.0.0.1:{watch_port}", dialect="common")
        try:
            assert mavproxy.stdin is not None
            watcher.wait_heartbeat(timeout=30)
            armed, top_m = False, 0.0
            deadline = time.monotonic() + 60
            sent_at = -10.0
            while time.monotonic() < deadline and not (armed and top_m > 1.5):
                if time.monotonic() - sent_at > 4.0:
                    commands = "mode GUIDED\narm throttle\n" if not armed else "takeoff 2\n"
                    mavproxy.stdin.write(commands)
                    mavproxy.stdin.flush()
                    sent_at = time.monotonic()
                msg = watcher.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=1.0)
                if msg is None:
                    continue
                if msg.get_type() == "HEARTBEAT" and msg.autopilot == 3:
                    if msg.base_mode & 128 and not armed:
                        armed = True
                        sent_at = -10.0
                elif msg.get_type() == "LOCAL_POSITION_NED":
                    top_m = max(top_m, -msg.z)
        finally:
            watcher.close()
            mavproxy.terminate()
            try:
                mavproxy.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                mavproxy.kill()
    # Assert
    assert armed
    assert top_m > 1.5


class _TakeOver:
    """A ground station on the emulator's GCS link: once it sees the vehicle armed in OFFBOARD it
    switches it to AUTO.LAND (or, with ``kill``, force-disarms it), as a pilot or a GCS operator
    taking the vehicle back would."""

    def __init__(self, kill: bool = False) -> None:
        self.kill = kill
        import socket
        import threading

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = int(self.sock.getsockname()[1])
        self.sent = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        parser = mavlink2.MAVLink(None)
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(65536)
            except OSError:
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() != "HEARTBEAT" or self.sent:
                    continue
                armed = bool(msg.base_mode & 128)
                if armed and (msg.custom_mode >> 16) & 0xFF == 6:  # PX4 main mode 6: OFFBOARD
                    if self.kill:  # MAV_CMD_COMPONENT_ARM_DISARM 0, forced (21196): motors off in the air
                        land = mav.command_long_encode(msg.get_srcSystem(), msg.get_srcComponent(), 400, 0,
                                                       0, 21196, 0, 0, 0, 0, 0)
                    else:
                        land = mav.command_long_encode(msg.get_srcSystem(), msg.get_srcComponent(), 176, 0,
                                                       1, 4, 6, 0, 0, 0, 0)  # DO_SET_MODE AUTO.LAND
                    self.sock.sendto(bytes(land.pack(mav)), peer)
                    self.sent = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sock.close()


def _fly_with_ground_station(tmp_path: Path, mission_file: Callable[..., Path], *, kill: bool
                             ) -> tuple[dict[str, Any], list[str]]:
    """A long hold (so the ground station acts in flight whatever the machine's speed), flown in
    lockstep with a :class:`_TakeOver` on the emulator's GCS link; (summary, emulator output)."""
    gcs = _TakeOver(kill=kill)
    path = mission_file({**SHORT, "hold_s": 600.0})
    try:
        with emulator("--lockstep", "--speed", "max", "--gcs-to", f"127.0.0.1:{gcs.port}") as (address, out):
            summary = fly_connected(path, address, tmp_path / "run")
    finally:
        gcs.close()
    assert gcs.sent
    assert summary["duration_s"] < 600
    return summary, out


@pytest.mark.slow
def test_that_a_ground_station_taking_the_vehicle_mid_flight_ends_the_offboard_flight(
        tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    # Test: the ground station switches to AUTO.LAND mid-flight
    summary, out = _fly_with_ground_station(tmp_path, mission_file, kill=False)
    # Assert: the stack saw the mode change, stopped flying the mission and waited for the landing
    assert summary["outcome"] == "TAKEN_OVER", events(summary)
    text = events(summary)
    assert any(t.startswith("failsafe: the autopilot left OFFBOARD") for t in text), text
    assert text[-2] == "failsafe: vehicle landed and disarmed", text
    assert final_state(out).startswith("sim-vehicle final state: disarmed, on the ground")


@pytest.mark.slow
def test_that_a_vehicle_disarmed_in_flight_ends_the_mission_at_once(tmp_path: Path, mission_file: Callable[..., Path]) -> None:
    # Test: the ground station kills the motors mid-flight (PX4's land detector does the same to a
    # vehicle it believes landed)
    summary, _ = _fly_with_ground_station(tmp_path, mission_file, kill=True)
    # Assert: not a completed mission, and not 600 s of holding a disarmed vehicle
    assert summary["outcome"] == "DISARMED_IN_FLIGHT", events(summary)
    assert events(summary)[-2].startswith("failsafe: the autopilot disarmed the vehicle in "), events(summary)


@pytest.mark.slow
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_that_a_lost_mode_or_arm_ack_is_taken_from_the_heartbeat_and_the_flight_completes(
        mission_file: Callable[..., Path], tmp_path: Path, flavour: str) -> None:
    # Fixture: the vehicle switches mode and arms, but no COMMAND_ACK of either ever arrives
    # (through a lossy proxy, no DO_SET_MODE ack from ArduCopter SITL arrived in four tries)
    with emulator("--lockstep", "--speed", "max", "--autopilot", flavour, "--lose-ack", "176", "--lose-ack", "400") \
            as (address, out):
        summary = fly_connected(mission_file(), address, tmp_path / "run")
    # Assert: both taken from HEARTBEAT; the flight completes, lands and disarms
    text = events(summary)
    assert summary["outcome"] == "COMPLETED", text[-10:]
    assert any(t.startswith("the mode switch not acknowledged yet, but HEARTBEAT shows it done") for t in text), text
    assert any(t.startswith("arming not acknowledged yet, but HEARTBEAT shows it done") for t in text), text
    assert final_state(out).startswith("sim-vehicle final state: disarmed, on the ground")
