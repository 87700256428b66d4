"""A ground station beside the stack on real firmware: MAVProxy on the firmware's GCS link watches
a flight of ``flight fly ... --connect`` from a fresh start.

GCS links: PX4 SITL's is UDP 18570+N (it sends to 127.0.0.1:14550 until someone talks to it, then
to that peer; MAVProxy ``udpout`` talks first, so instances never share 14550); ArduCopter SITL's
is SERIAL1, TCP 5762+10N, which it opens only once SERIAL0 (the stack's 5760+10N) has a client.
MAVProxy requests its usual streams (``--streamrate`` 4) and fetches the parameters, as a user's
would.  The flight is the one of tests/firmware/test_flights.py (hover, the estimate as pose).

What a ground station changes, measured here: both firmware forward MAVProxy's HEARTBEAT (system
255) to the stack's link, which counts it as foreign and ignores it; MAVProxy's stream requests
change only its own link (ArduPilot's SR1_, PX4's per-link rates).  On ArduCopter MAVProxy's
system id is MAV_GCS_SYSID (SYSID_MYGCS before 4.7, 255): it is the vehicle's GCS.  With
FS_GCS_ENABLE 0 (this SITL's value) that changes nothing; with FS_GCS_ENABLE 1 a ground station
that goes away mid-flight triggers ArduPilot's GCS failsafe (RTL, ``GCS Failsafe``) about
FS_GCS_TIMEOUT later, which takes the vehicle from the stack (the flight ends TAKEN_OVER).  PX4 flies at a speed-up of 2 here,
not the harness's 5: PX4 SITL's GCS link sends about 46 Hz of ATTITUDE, LOCAL_POSITION_NED and more
of its own time, so at 5x MAVProxy parses some 2000 messages a wall second (half a core) and on a
loaded two-core machine the flight lost its pose or link with or without MAVProxy.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.e2e.test_real_vehicle import _mavproxy_script
from tests.firmware.conftest import StartFirmware
from tests.firmware.firmware import REPO_ROOT, FlightRun, InstanceAllocator, RunningFirmware, fly
from tests.ground_station import ConsoleLines, Forwarded, stop_mavproxy

pytestmark = [pytest.mark.firmware, pytest.mark.slow]

MISSION = REPO_ROOT / "missions" / "hover.yaml"
WATCHED_HOLD_S = 5.0  # the seed's hover with a 5 s hold (not 30 s): what is watched is the whole flight's phases
SEED_HOVER = (0.0649, 0.0691, 0.0879)  # the seed's Table I row, average x / y / z position error, m
OFFBOARD_MODE = {"px4": 6 << 16, "ardupilot": 20}  # HEARTBEAT.custom_mode: PX4 OFFBOARD, ArduCopter GUIDED_NOGPS
INSTANCES_ENV = "FLIGHT_FIRMWARE_INSTANCES"


class _OnlyInstances(InstanceAllocator):
    def __init__(self, only: set[int]) -> None:
        super().__init__()
        self._only = only

    def candidates(self, firmware: Any) -> list[int]:
        return [n for n in super().candidates(firmware) if n in self._only]


@pytest.fixture(scope="session")
def instance_allocator() -> InstanceAllocator:
    """As tests/firmware/conftest.py's; ``FLIGHT_FIRMWARE_INSTANCES=3,4`` keeps to those numbers
    (a machine whose other instances are someone else's)."""
    named = os.environ.get(INSTANCES_ENV, "")
    if named:
        return _OnlyInstances({int(n) for n in named.split(",") if n.strip()})
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:]
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")
    return InstanceAllocator(int(worker) if worker.isdigit() else 0, int(workers) if workers.isdigit() else 1)


def _gcs_master(running: RunningFirmware) -> str:
    if running.firmware.name == "px4":
        return f"udpout:127.0.0.1:{18570 + running.instance}"
    return f"tcp:127.0.0.1:{5762 + 10 * running.instance}"


def _tcp_client_on(port: int) -> bool:
    """Whether a TCP connection to local ``port`` is established (/proc/net/tcp, state 01)."""
    try:
        rows = Path("/proc/net/tcp").read_text(encoding="ascii").splitlines()[1:]
    except OSError:
        return False
    for row in rows:
        fields = row.split()
        if len(fields) > 3 and fields[3] == "01" and int(fields[1].rsplit(":", 1)[1], 16) == port:
            return True
    return False


class _Flight:
    """The harness's ``fly`` in a thread, so that MAVProxy can be started beside it."""

    def __init__(self, running: RunningFirmware, mission: Path, run_dir: Path, timeout_s: float) -> None:
        self.result: FlightRun | None = None
        self.timeout_s = timeout_s
        self._thread = threading.Thread(target=self._run, args=(running, mission, run_dir), daemon=True)
        self._thread.start()

    def _run(self, running: RunningFirmware, mission: Path, run_dir: Path) -> None:
        self.result = fly(running, mission, run_dir, timeout_s=self.timeout_s, extra_args=["--pose-source", "autopilot"])

    def alive(self) -> bool:
        return self._thread.is_alive()

    def join(self) -> FlightRun:
        # fly() ends the flight at its own hard timeout, then gives it 3 s after SIGTERM.
        self._thread.join(timeout=self.timeout_s + 15)
        assert self.result is not None, f"the flight thread did not end within {self.timeout_s + 15:g} s"
        return self.result


# ArduCopter only (its GCS link opens after SERIAL0's client, and MAVProxy becomes its GCS). PX4's
# variant passed (26-42 s at its 2x speed-up) and was dropped for CI's time budget: PX4's GCS link
# is watched through a flight and a crash in tests/firmware/test_crash.py, and MAVProxy watches the
# emulator's in tests/e2e/test_ground_station.py.
@pytest.mark.parametrize("firmware", ["ardupilot"], indirect=True)
def test_that_mavproxy_on_the_gcs_link_watches_a_flight_on_fresh_firmware(
    firmware: Any, start_firmware_instance: StartFirmware, tmp_path: Path,
) -> None:
    # Fixture: a fresh firmware; MAVProxy on its GCS link forwarding all it receives to a socket here.
    running = start_firmware_instance(firmware, speed=2.0 if firmware.name == "px4" else None)
    forwarded = Forwarded(running.system_id)
    ready_s = 10.0 if firmware.name == "px4" else 50.0
    timeout_s = 15.0 + 2.0 * (ready_s + 11.0 + 30.0) / running.speed
    mission = tmp_path / "hover_short.yaml"
    mission.write_text(yaml.safe_dump({**yaml.safe_load(MISSION.read_text(encoding="utf-8")), "hold_s": WATCHED_HOLD_S}),
                       encoding="utf-8")
    def start_mavproxy() -> tuple[subprocess.Popen[str], ConsoleLines]:
        proc = subprocess.Popen(
            [sys.executable, _mavproxy_script(), f"--master={_gcs_master(running)}",
             f"--out=udp:127.0.0.1:{forwarded.port}", "--default-modules=mode,arm,cmdlong,param",
             f"--state-basedir={tmp_path}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
        return proc, ConsoleLines(proc.stdout)

    proc: subprocess.Popen[str] | None = None
    try:
        if firmware.name == "px4":
            # PX4's GCS link is there from the start: MAVProxy first, as a user's ground station would be.
            proc, console = start_mavproxy()
            console.wait_for(rf"Detected vehicle {running.system_id}:1", 30.0, "MAVProxy never saw PX4")
            flight = _Flight(running, mission, tmp_path / "run", timeout_s)
        else:
            # ArduCopter opens SERIAL1 only once SERIAL0 has a client: the stack first.
            flight = _Flight(running, mission, tmp_path / "run", timeout_s)
            deadline = time.monotonic() + 30.0
            while not _tcp_client_on(5760 + 10 * running.instance):
                assert time.monotonic() < deadline and flight.alive(), "the stack never connected to SERIAL0 within 30 s"
                time.sleep(0.1)
            proc, console = start_mavproxy()
            console.wait_for(r"Detected vehicle 1:1", 30.0, "MAVProxy never saw ArduCopter on SERIAL1")

        # Test
        result = flight.join()
        if result.returncode == 0:
            console.wait_for(r"\bDISARMED\b", 15.0, "MAVProxy never saw the vehicle disarm")
    finally:
        if proc is not None:
            stop_mavproxy(proc)
        seen = forwarded.close()

    # Assert: the flight as without a ground station...
    assert result.returncode == 0, result.describe()
    summary = result.summary()
    assert summary is not None and summary["outcome"] == "COMPLETED", result.describe()
    flown = tuple(summary["position_error"]["average"])
    assert all(a < s for a, s in zip(flown, SEED_HOVER, strict=True)), (flown, SEED_HOVER)
    # The firmware forwards MAVProxy's HEARTBEAT to the stack's link: counted as foreign, ignored.
    assert summary["link"]["foreign_packets"] >= 1, summary["link"]
    # ... and MAVProxy saw it armed in the offboard mode, then landed and disarmed.
    text = "\n".join(console.lines)
    beats = [m for kind, m in seen if kind == "HEARTBEAT"]
    armed = [i for i, (kind, m) in enumerate(seen) if kind == "HEARTBEAT" and m.base_mode & 128]
    assert armed, f"MAVProxy forwarded {len(beats)} heartbeats, none armed\n{text[-2000:]}"
    assert any(seen[i][1].custom_mode == OFFBOARD_MODE[firmware.name] for i in armed), [seen[i][1] for i in armed]
    after = seen[armed[-1] + 1:]
    assert any(kind == "HEARTBEAT" and not m.base_mode & 128 for kind, m in after), "no disarmed HEARTBEAT after the flight"
    states = [m.landed_state for kind, m in seen if kind == "EXTENDED_SYS_STATE"]
    if states:  # PX4 streams it on its GCS link; ArduCopter when MAVProxy's stream request covers it
        assert 2 in states and states[-1] == 1, states
    (tmp_path / "seen.json").write_text(json.dumps({"console": console.lines, "link": summary["link"]}, indent=1))


@pytest.mark.parametrize("firmware", ["ardupilot"], indirect=True)
def test_that_a_ground_station_going_away_under_fs_gcs_enable_takes_the_vehicle_on_arducopter(
    firmware: Any, start_firmware_instance: StartFirmware, tmp_path: Path,
) -> None:
    # Fixture: ArduCopter with its GCS failsafe on; MAVProxy (system 255, MAV_GCS_SYSID) on SERIAL1.
    #   FS_GCS_TIMEOUT counts simulated seconds, and MAVProxy beats once a wall second: at the
    #   default 5 s the failsafe came and went between its heartbeats at a 10x speed-up, and once
    #   (on a busy machine) it was on as the stack armed, and ArduCopter disarmed on the floor.
    #   Two wall seconds of silence it is.
    timeout = max(5, round(2.0 * firmware.speed))
    running = start_firmware_instance(firmware, extra_args=["--param", "FS_GCS_ENABLE=1",
                                                            "--param", f"FS_GCS_TIMEOUT={timeout}"])
    timeout_s = 15.0 + 2.0 * (50.0 + 36.0 + 30.0) / running.speed
    flight = _Flight(running, MISSION, tmp_path / "run", timeout_s)
    deadline = time.monotonic() + 30.0
    while not _tcp_client_on(5760 + 10 * running.instance):
        assert time.monotonic() < deadline and flight.alive(), "the stack never connected to SERIAL0 within 30 s"
        time.sleep(0.1)
    proc = subprocess.Popen(
        [sys.executable, _mavproxy_script(), f"--master={_gcs_master(running)}", "--default-modules=mode,arm",
         f"--state-basedir={tmp_path}"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    try:
        console = ConsoleLines(proc.stdout)
        console.wait_for(r"^ARMED$", 60.0, "MAVProxy never saw the stack arm the vehicle")

        # Test: the ground station goes away in mid-flight (killed: no goodbye)
        proc.kill()
        result = flight.join()
    finally:
        stop_mavproxy(proc)

    # Assert: ArduPilot's GCS failsafe took the vehicle (RTL, custom mode 6); the stack let it go,
    #   waited for it to land and disarm, and says so.
    summary = result.summary()
    assert summary is not None, result.describe()
    said = [e["event"] for e in summary["events"]]
    assert any("GCS Failsafe" in e and "Cleared" not in e for e in said), result.describe()
    assert "vehicle mode now custom_mode 6" in said, result.describe()
    assert summary["outcome"] == "TAKEN_OVER", result.describe()
    assert "failsafe: vehicle landed and disarmed" in said
