"""A ground station beside the stack: other MAVLink peers watching the bundled emulator while
``flight fly --connect`` flies it.

The emulator serves several peers at once, as PX4 SITL does (telemetry to all, commands from any,
the offboard stream from one).  MAVProxy, a ground station we did not write, watches a whole
real-time flight through the emulator's GCS link (``--gcs-to``, PX4 SITL's link to 14550); plain
pymavlink peers on the GCS link and on the vehicle port check, in lockstep, that they are served
and cannot change the flight: its samples are the same as without them.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Self

import pytest
from pymavlink import mavutil

from tests.e2e.test_real_vehicle import (
    SHORT,
    _mavproxy_script,
    emulator,
    events,
    final_state,
    fly_connected,
)
from tests.ground_station import ConsoleLines, Forwarded, stop_mavproxy

pytestmark = pytest.mark.slow

_OFFBOARD = 6 << 16  # PX4 custom_mode of OFFBOARD (main mode 6)
_IN_AIR, _ON_GROUND = 2, 1  # MAV_LANDED_STATE


@pytest.fixture
def mission_file(tmp_path: Path) -> Callable[..., Path]:
    import yaml

    def write(data: dict[str, Any] | None = None) -> Path:
        path = tmp_path / "m.yaml"
        path.write_text(yaml.safe_dump(data or SHORT), encoding="utf-8")
        return path

    return write


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture
def mavproxy(tmp_path: Path) -> Iterator[Callable[[str, int], tuple[subprocess.Popen[str], ConsoleLines]]]:
    """``start(master, out)`` -> a MAVProxy on that master forwarding all it gets to UDP port ``out``,
    interactive on a pipe; always stopped."""
    started: list[subprocess.Popen[str]] = []

    def start(master: str, out: int) -> tuple[subprocess.Popen[str], ConsoleLines]:
        # MAVProxy reads console commands from stdin only when interactive: a pipe keeps it running.
        proc = subprocess.Popen(
            [sys.executable, _mavproxy_script(), f"--master={master}", f"--out=udp:127.0.0.1:{out}",
             "--default-modules=mode,arm,cmdlong,param", f"--state-basedir={tmp_path}", "--streamrate=-1"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
        started.append(proc)
        return proc, ConsoleLines(proc.stdout)

    yield start
    for proc in started:
        stop_mavproxy(proc)


def test_that_mavproxy_on_the_gcs_link_watches_a_whole_flight(
    tmp_path: Path, mission_file: Callable[..., Path], mavproxy: Callable[[str, int], tuple[subprocess.Popen[str], ConsoleLines]],
) -> None:
    # Fixture: the emulator in real time with its GCS link sent to MAVProxy's port, as PX4 SITL sends
    #   to 14550; MAVProxy up and seeing the vehicle (and fetching its parameters) before the flight.
    gcs_port = _free_udp_port()
    forwarded = Forwarded()
    # Real time at twice the wall's pace (emulator and flight alike): every phase as a user's flight
    # has them, in half the wall time.
    with emulator("--gcs-to", f"127.0.0.1:{gcs_port}", "--speed", "2") as (address, out):
        proc, console = mavproxy(f"udpin:127.0.0.1:{gcs_port}", forwarded.port)
        console.wait_for(r"Detected vehicle 1:1", 30.0, "MAVProxy never saw the vehicle")
        console.wait_for(r"Received \d+ parameters", 30.0, "MAVProxy's parameter fetch was never answered")

        # Test: the stack flies the vehicle through the vehicle port, MAVProxy watching.
        flight = subprocess.run([sys.executable, "-m", "flight", "fly", str(mission_file()), "--connect", address,
                                 "--speed", "2", "--run-dir", str(tmp_path / "run")],
                                check=False, capture_output=True, text=True, timeout=60)
        console.wait_for(r"\bDISARMED\b", 10.0, "MAVProxy never saw the vehicle disarm")
        stop_mavproxy(proc)

    # Assert: the flight as usual...
    assert flight.returncode == 0, flight.stderr[-2000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["outcome"] == "COMPLETED", events(summary)
    assert max(summary["position_error"]["max"]) < 0.2
    assert max(summary["position_error"]["average"]) < 0.02
    assert final_state(out).startswith("sim-vehicle final state: disarmed, on the ground")
    stopped = next(l for l in out if l.startswith("sim-vehicle stopped"))
    assert re.search(r" 2 peers, 0 setpoints from other peers ignored", stopped), stopped
    # ... and MAVProxy saw all of it: armed in OFFBOARD, in the air, then landed and disarmed.
    text = "\n".join(console.lines)
    assert re.search(r"^ARMED$", text, re.MULTILINE) and re.search(r"Mode OFFBOARD", text), text
    seen = forwarded.close()
    beats = [m for kind, m in seen if kind == "HEARTBEAT"]
    armed = [i for i, (kind, m) in enumerate(seen) if kind == "HEARTBEAT" and m.base_mode & 128]
    assert armed, f"MAVProxy forwarded {len(beats)} heartbeats, none armed"
    assert any(seen[i][1].custom_mode == _OFFBOARD for i in armed)
    in_air = [i for i, (kind, m) in enumerate(seen) if kind == "EXTENDED_SYS_STATE" and m.landed_state == _IN_AIR]
    assert in_air and armed[0] < in_air[0]
    landed = [i for i, (kind, m) in enumerate(seen[in_air[-1]:]) if kind == "EXTENDED_SYS_STATE"
              and m.landed_state == _ON_GROUND]
    assert landed, "MAVProxy never saw the vehicle on the ground after its flight"
    after = seen[in_air[-1] + landed[0]:]
    assert any(kind == "HEARTBEAT" and not m.base_mode & 128 for kind, m in after), "no disarmed HEARTBEAT after landing"


class Peers:
    """Two pymavlink peers beside a lockstep flight, in a thread: one on the GCS link, one on the
    vehicle port.  Once the vehicle is armed (by the stack) each asks for something and the GCS
    one streams a setpoint of its own; they record what came back."""

    def __init__(self, gcs_port: int, vehicle_address: str) -> None:
        self.gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190,
                                              dialect="common")
        self.other = mavutil.mavlink_connection(f"udpout:{vehicle_address}", source_system=254, source_component=190,
                                                dialect="common")
        self.gcs_seen: dict[str, int] = {}
        self.other_seen: dict[str, int] = {}
        self.armed_offboard = False
        self.disarmed_after = False
        self.error = ""
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._thread.join(timeout=30)
        self.gcs.close()
        self.other.close()
        if self._thread.is_alive():
            pytest.fail("the peers' thread did not end within 30 s of the flight")

    def _run(self) -> None:
        deadline = time.monotonic() + 60
        asked = False
        while time.monotonic() < deadline and not self.disarmed_after:
            msg = self.gcs.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.gcs_seen[msg.get_type()] = self.gcs_seen.get(msg.get_type(), 0) + 1
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    armed = bool(msg.base_mode & 128)
                    if armed and msg.custom_mode == _OFFBOARD:
                        self.armed_offboard = True
                    elif not armed and self.armed_offboard:
                        self.disarmed_after = True
            if self.armed_offboard and not asked:
                asked = True
                # A second offboard source: ignored, the stack streams already.
                self.gcs.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.0)
                self.gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
                self.other.mav.heartbeat_send(6, 8, 0, 0, 4)
                self.other.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # AUTOPILOT_VERSION
            while asked and (m := self.other.recv_match(blocking=False)) is not None:
                self.other_seen[m.get_type()] = self.other_seen.get(m.get_type(), 0) + 1
        if not self.disarmed_after:
            self.error = f"no disarm after an armed OFFBOARD heartbeat within 60 s (GCS saw {self.gcs_seen})"


def test_that_peers_beside_a_lockstep_flight_are_served_and_change_nothing(
    tmp_path: Path, mission_file: Callable[..., Path],
) -> None:
    # Fixture: the same flight alone, and with two peers (a held hover gives them time to act).
    path = mission_file({**SHORT, "hold_s": 4.0})
    with emulator("--lockstep", "--speed", "max") as (address, _):
        alone = fly_connected(path, address, tmp_path / "alone")
    gcs_port = _free_udp_port()

    # Test
    with emulator("--lockstep", "--speed", "max", "--gcs-to", f"127.0.0.1:{gcs_port}") as (address, out), \
            Peers(gcs_port, address) as peers:
        watched = fly_connected(path, address, tmp_path / "watched")

    # Assert: the same flight, sample for sample...
    assert watched["outcome"] == "COMPLETED", events(watched)
    assert watched["samples"] == alone["samples"]
    assert watched["position_error"] == alone["position_error"]
    assert watched["velocity_error"] == alone["velocity_error"]
    # ... while the peers were served: telemetry to both, each one's answers to it alone.
    assert not peers.error, peers.error
    assert peers.gcs_seen.get("PARAM_VALUE") == 1 and peers.gcs_seen.get("ATTITUDE", 0) > 10, peers.gcs_seen
    assert "ATT_POS_MOCAP" not in peers.gcs_seen  # the GCS link carries no mocap
    assert peers.other_seen.get("COMMAND_ACK") == 1 and peers.other_seen.get("AUTOPILOT_VERSION") == 1, peers.other_seen
    assert peers.other_seen.get("ATT_POS_MOCAP", 0) > 10 and peers.other_seen.get("HEARTBEAT", 0) >= 1
    stopped = next(l for l in out if l.startswith("sim-vehicle stopped"))
    assert re.search(r" 3 peers, 1 setpoints from other peers ignored", stopped), stopped


def test_that_a_ground_station_speaking_first_does_not_take_the_lockstep_clock(
    tmp_path: Path, mission_file: Callable[..., Path],
) -> None:
    # Fixture: a ground station is the first peer on the vehicle port; it answers no TIMESYNC.
    with emulator("--lockstep", "--speed", "max") as (address, out):
        gcs = mavutil.mavlink_connection(f"udpout:{address}", source_system=255, source_component=190, dialect="common")
        try:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
            assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None, "the emulator never answered"

            # Test: the stack connects second and echoes the ticks
            summary = fly_connected(mission_file(), address, tmp_path / "run")
            served = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        finally:
            gcs.close()

    # Assert: the stack took the clock and flew; the ground station stayed served
    assert summary["outcome"] == "COMPLETED", events(summary)
    assert max(summary["position_error"]["max"]) < 0.2
    assert served is not None
    stopped = next(l for l in out if l.startswith("sim-vehicle stopped"))
    assert " 2 peers, 0 setpoints from other peers ignored" in stopped, stopped
