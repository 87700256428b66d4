"""``kill -9`` of the offboard process in TRACK on real firmware, flying through ``sim-fault-proxy`` at
10 % loss: the flight gets through every phase up to TRACK over the lossy link, the autopilot's own
failsafe lands and disarms the vehicle after the kill, and the run directory reports, marked
INCOMPLETE.

The flight is the harness's hover with the estimate as pose (tests/firmware/test_flights.py),
started as a process of its own and killed with SIGKILL half-way up the climb.  The proxy sits
where the stack would connect: for PX4 it listens on the port PX4's offboard link sends to
(``--to udpin:127.0.0.1:14540+N``) and the stack connects to the proxy over UDP; for ArduCopter it
connects to SITL's TCP server and the stack connects to the proxy over TCP.  A second MAVLink
link watches the firmware: PX4 SITL's GCS link (UDP 18570+N, which sends to whoever talks to it
first) and ArduCopter SITL's SERIAL1 (TCP 5762+10N, open once SERIAL0 has a client), under a
system id that is no ground station's (254), so that it cannot stand in for the dead stack.

What each firmware does once the setpoints stop: PX4 flies the last setpoint for
``COM_OF_LOSS_T`` (PX4 SITL's start script makes it the speed-up in seconds: 5 s, in which a climb's
thrust carried the vehicle 2-30 m up), then its failsafe returns it from there and lands; ArduCopter after
``GUID_TIMEOUT`` only levels and holds, so the stack makes itself the vehicle's GCS for ArduPilot's
GCS failsafe (``MAV_GCS_SYSID`` its own system id, ``FS_GCS_ENABLE`` 5, Land): ``FS_GCS_TIMEOUT``
after the last HEARTBEAT of the stack, the vehicle lands.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

from flight.offboard.result import SAMPLE_COLUMNS, Phase
from tests.firmware.conftest import StartFirmware
from tests.firmware.firmware import REPO_ROOT, Firmware, RunningFirmware

pytestmark = [pytest.mark.firmware, pytest.mark.slow]

MISSION = REPO_ROOT / "missions" / "hover.yaml"
ESTIMATE_ARGS = {"px4": ("--param", "EKF2_HGT_REF=0")}  # as tests/firmware/test_flights.py
READY_S = {"px4": 10.0, "ardupilot": 50.0}  # simulated seconds before a fresh firmware arms
_T, _PHASE, _Z = SAMPLE_COLUMNS.index("t_s"), SAMPLE_COLUMNS.index("phase"), SAMPLE_COLUMNS.index("z_m")
_KILL_HEIGHT_M = 1.0  # in TRACK, half-way up the hover's climb to 1.9 m
_ARMED = 128
# HEARTBEAT.custom_mode of the failsafe. ArduCopter: LAND (the GCS failsafe the stack sets up).
# PX4 SITL without RC: AUTO.RTL (measured, with COM_OBL_RC_ACT 0 and with 4 alike: "Failsafe
# activated", then "RTL: start return ... land at destination" from the height it was at), or
# AUTO.LAND where its failsafe picks that.
LAND_MODES = {"px4": (4 << 16 | 6 << 24, 4 << 16 | 5 << 24), "ardupilot": (9,)}
_ON_GROUND = 1
# Simulated seconds from the kill to disarmed on the floor: the setpoint-loss timeout (PX4 1 s, and
# its 5 s COM_FAIL_ACT_T hold; ArduCopter FS_GCS_TIMEOUT 5 s), a descent from up to 1.9 m at the
# land speed (PX4 MPC_LAND_SPEED 0.7 m/s, ArduCopter LAND_SPEED 0.5 m/s below LAND_ALT_LOW), the
# land detector and the disarm delay; doubled.
LAND_BOUND_S = 60.0


def _watch_address(running: RunningFirmware) -> str:
    if running.firmware.name == "px4":
        return f"udpout:127.0.0.1:{18570 + running.instance}"
    return f"tcp:127.0.0.1:{5762 + 10 * running.instance}"


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@contextlib.contextmanager
def fault_proxy(running: RunningFirmware, out: list[str]) -> Iterator[str]:
    """``sim-fault-proxy`` at 10 % loss both ways in front of the firmware; yields the address to connect
    to; its output (counters) goes to ``out`` once it has stopped."""
    scheme, _, rest = running.connect.partition(":")
    if running.firmware.name == "px4":
        port = _free_port(socket.SOCK_DGRAM)
        listen, to, connect = f"udpin:127.0.0.1:{port}", f"udpin:{rest}", f"udpout:127.0.0.1:{port}"
    else:
        assert scheme == "tcp", running.connect
        port = _free_port(socket.SOCK_STREAM)
        listen, to, connect = f"tcpin:127.0.0.1:{port}", running.connect, f"tcp:127.0.0.1:{port}"
    proxy = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.fault_proxy", "--listen", listen, "--to", to, "--link-loss", "0.1",
         "--seed", "1", "--wait", "60"],
        cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proxy.stdout is not None
        ready, _, _ = select.select([proxy.stdout], [], [], 30.0)
        banner = proxy.stdout.readline() if ready else ""
        assert "listening on" in banner, banner
        yield connect
    finally:
        if proxy.poll() is None:
            proxy.send_signal(signal.SIGTERM)
        try:
            text, _ = proxy.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proxy.kill()
            text, _ = proxy.communicate()
        out.append(text)


@contextlib.contextmanager
def offboard(running: RunningFirmware, connect: str, run_dir: Path, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """The harness's ``flight fly`` (tests/firmware/firmware.py) as a process to kill; killed if still running."""
    fw = running.firmware
    args = [sys.executable, "-m", "flight", "fly", str(MISSION), "--connect", connect, "--autopilot", fw.name,
            "--speed", f"{running.speed:g}", "--vehicle", fw.vehicle, "--run-dir", str(run_dir),
            "--pose-source", "autopilot"]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH", "")) if p)
    with open(log, "wb") as out:
        proc = subprocess.Popen(args, cwd=REPO_ROOT, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


class Watch:
    """A second MAVLink link to the firmware: its HEARTBEAT, landed state and height, as they come."""

    def __init__(self, running: RunningFirmware) -> None:
        self.system_id = running.system_id
        self.conn = mavutil.mavlink_connection(_watch_address(running), source_system=254, source_component=190,
                                               dialect="common", autoreconnect=False)
        self.armed: bool | None = None
        self.modes: list[int] = []  # HEARTBEAT.custom_mode, each change
        self.landed_state: int | None = None
        self.max_height_m = -math.inf
        self.max_height_after_m = -math.inf  # reset by the test at the kill
        self.messages = 0
        self._next_hello = 0.0

    def poll(self, duration_s: float) -> None:
        """Read for ``duration_s`` wall seconds; says hello (and asks for the streams) once a second."""
        end = time.monotonic() + duration_s
        while True:
            now = time.monotonic()
            if now >= self._next_hello:
                self._next_hello = now + 1.0
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS-type peer (PX4 answers whoever talks first)
                for msg_id, rate_hz in ((245, 5.0), (32, 5.0)):  # EXTENDED_SYS_STATE, LOCAL_POSITION_NED
                    self.conn.mav.command_long_send(self.system_id, 1, 511, 0, msg_id, 1e6 / rate_hz, 0, 0, 0, 0, 0)
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - now)))
            if msg is not None and msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == 1:
                self.messages += 1
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.type != 6:
                    self.armed = bool(msg.base_mode & _ARMED)
                    if not self.modes or self.modes[-1] != msg.custom_mode:
                        self.modes.append(msg.custom_mode)
                elif kind == "EXTENDED_SYS_STATE":
                    self.landed_state = msg.landed_state
                elif kind == "LOCAL_POSITION_NED":
                    self.max_height_m = max(self.max_height_m, -msg.z)
                    self.max_height_after_m = max(self.max_height_after_m, -msg.z)
            if time.monotonic() >= end:
                return

    def close(self) -> None:
        self.conn.close()


def _last_rows(path: Path) -> list[list[float]]:
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - 16384))
            tail = f.read().decode("utf-8")
    except FileNotFoundError:
        return []
    return [[float(v) for v in line.split(",")] for line in tail.split("\n")[1:-1] if not line.startswith("t_s")]


def _events_tail(run_dir: Path, n: int = 25) -> str:
    """The run's last events (events.jsonl), which say why a flight ended."""
    try:
        lines = (run_dir / "events.jsonl").read_text(encoding="utf-8").splitlines()[-n:]
    except OSError as exc:
        return f"(no events: {exc})"
    return "events:\n" + "\n".join(lines)


def test_that_the_firmware_lands_and_disarms_after_the_offboard_process_flying_through_loss_is_killed(
    firmware: Firmware, start_firmware_instance: StartFirmware, tmp_path: Path,
) -> None:
    # Fixture: a fresh firmware, the hover flying on it through the fault proxy, a watcher on its second link.
    running = start_firmware_instance(firmware, extra_args=ESTIMATE_ARGS.get(firmware.name, ()))
    run_dir, log = tmp_path / "run", tmp_path / "flight.log"
    watch: Watch | None = None
    proxy_out: list[str] = []
    try:
        with fault_proxy(running, proxy_out) as connect, offboard(running, connect, run_dir, log) as proc:
            deadline = time.monotonic() + 15.0 + 2.0 * (READY_S[firmware.name] + 10.0) / running.speed
            killed = False
            while time.monotonic() < deadline:
                assert proc.poll() is None, f"flight fly ended early ({proc.returncode}):\n{log.read_text()[-3000:]}" \
                                            f"\n{_events_tail(run_dir)}"
                rows = _last_rows(run_dir / "samples.csv")
                if watch is None and rows:
                    watch = Watch(running)  # the stack is connected: ArduCopter's SERIAL1 is open now
                if watch is not None:
                    watch.poll(0.05)
                else:
                    time.sleep(0.05)
                if any(r[_PHASE] == Phase.TRACK and r[_Z] >= _KILL_HEIGHT_M for r in rows):
                    # Test
                    proc.kill()
                    killed = True
                    break
            assert killed, f"no TRACK row at z >= {_KILL_HEIGHT_M} m within the bound:\n{log.read_text()[-3000:]}"
            proc.wait(timeout=10)
        assert watch is not None
        killed_wall = time.monotonic()
        modes_before = len(watch.modes)
        height_at_kill_m = watch.max_height_m
        watch.max_height_after_m = -math.inf
        assert watch.armed, f"the watch link saw {watch.messages} messages, the vehicle not armed"
        # Assert: disarmed on the floor within the bound (simulated seconds at the firmware's speed-up).
        bound_wall_s = LAND_BOUND_S / running.speed + 10.0
        while time.monotonic() < killed_wall + bound_wall_s and not (watch.armed is False and watch.landed_state == _ON_GROUND):
            watch.poll(0.2)
        landed_after_s = (time.monotonic() - killed_wall) * running.speed
    finally:
        if watch is not None:
            watch.close()
    # The proxy lost packets both ways on the way up to TRACK.
    stopped = [line for line in "".join(proxy_out).splitlines() if line.startswith("sim-fault-proxy stopped")]
    assert stopped, "".join(proxy_out)[-1500:]
    up, _, down = stopped[-1].partition("; down ")
    assert " dropped 0," not in up and " dropped 0," not in down, stopped[-1]
    assert watch.armed is False and watch.landed_state == _ON_GROUND, (
        f"{firmware.name}: {bound_wall_s:g} s (wall) after the kill: armed {watch.armed}, landed state "
        f"{watch.landed_state}, highest {watch.max_height_m:.2f} m\n{running.log_tail(30)}")
    assert watch.max_height_m >= _KILL_HEIGHT_M - 0.2, watch.max_height_m  # it was in the air when killed
    after = watch.modes[modes_before:]
    assert any(m in LAND_MODES[firmware.name] for m in after), f"modes after the kill: {after}"
    (tmp_path / "landed.json").write_text(json.dumps({"firmware": firmware.name, "landed_after_s": landed_after_s}))
    print(f"{firmware.name}: landed and disarmed about {landed_after_s:.1f} s (simulated) after the kill; "
          f"modes after it {after}, highest {watch.max_height_after_m:.2f} m (at the kill {height_at_kill_m:.2f} m)")
    # The run directory reports, marked incomplete.
    report = subprocess.run([sys.executable, "-m", "flight", "report", str(run_dir), "--json"], check=False,
                            capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert report.returncode == 0, report.stderr
    rebuilt = json.loads(report.stdout)[0]
    assert rebuilt["complete"] is False and rebuilt["samples"] > 0
    assert all(math.isfinite(v) for v in rebuilt["position_error"]["average"])
