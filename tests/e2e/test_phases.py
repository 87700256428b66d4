"""Every phase of a flight ends: against a vehicle that only sends HEARTBEATs, as ArduPilot does
until it is asked for streams, ``flight fly`` says what it waits for and honours SIGTERM and Ctrl-C.

The vehicle is a scripted TCP server (ArduPilot SITL serves TCP) speaking raw pymavlink: it sends a
HEARTBEAT every 0.1 s and answers nothing.  The flight runs as a user runs it, in a subprocess.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

ROOT = Path(__file__).resolve().parents[2]


class HeartbeatOnlyVehicle:
    """A TCP MAVLink server that sends ArduCopter HEARTBEATs (autopilot 3) and ignores everything."""

    def __init__(self) -> None:
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = int(self._server.getsockname()[1])
        self._stop = threading.Event()
        self.received = 0
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        self._server.settimeout(30.0)
        try:
            conn, _ = self._server.accept()
        except OSError:
            return
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        conn.settimeout(0.1)
        with conn:
            while not self._stop.is_set():
                try:
                    conn.sendall(bytes(mav.heartbeat_encode(2, 3, 89, 0, 3).pack(mav)))
                    self.received += len(conn.recv(65536))
                except TimeoutError:
                    continue
                except OSError:
                    return

    def close(self) -> None:
        self._stop.set()
        self._server.close()
        self._thread.join(timeout=5.0)


@pytest.fixture
def vehicle() -> Iterator[HeartbeatOnlyVehicle]:
    v = HeartbeatOnlyVehicle()
    try:
        yield v
    finally:
        v.close()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_that_a_signal_ends_a_flight_waiting_on_a_silent_autopilot(vehicle: HeartbeatOnlyVehicle, tmp_path: Path,
                                                                     signum: int) -> None:
    # Fixture
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "flight", "fly", str(ROOT / "missions" / "hover.yaml"), "--connect",
         f"tcp:127.0.0.1:{vehicle.port}", "--autopilot", "ardupilot", "--pose-source", "autopilot",
         "--run-dir", str(run_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stderr is not None
    # Test: wait for the countdown line of the setup wait (event-driven), then signal;
    # a flight that never prints one is killed by the watchdog and fails below.
    watchdog = threading.Timer(60.0, proc.kill)
    watchdog.start()
    seen = []
    try:
        for line in proc.stderr:
            seen.append(line)
            if "waiting for" in line:
                break
    finally:
        watchdog.cancel()
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the flight did not end within 10 s of the signal")
    # Assert
    assert any(line.startswith("flight.offboard: SETUP: waiting for answers to the setup requests: ")
               and "s left" in line for line in seen), seen
    assert proc.returncode == 1, err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "ABORTED_BEFORE_ARMING"
    events = [e["event"] for e in summary["events"]]
    assert "interrupt before arming" in events
    assert not any("armed" in e and "vehicle reports" in e for e in events)
    assert vehicle.received > 0  # the stack asked for its streams right after the HEARTBEAT


def test_that_a_silent_autopilot_ends_the_flight_naming_what_never_came(vehicle: HeartbeatOnlyVehicle,
                                                                        tmp_path: Path) -> None:
    # Fixture: nothing is ever answered; every request is retried then given up
    run_dir = tmp_path / "run"
    # Test
    proc = subprocess.run(
        [sys.executable, "-m", "flight", "fly", str(ROOT / "missions" / "hover.yaml"), "--connect",
         f"tcp:127.0.0.1:{vehicle.port}", "--autopilot", "ardupilot", "--run-dir", str(run_dir)],
        capture_output=True, text=True, cwd=ROOT, timeout=120.0, check=False)
    # Assert: a preflight failure that names the request nobody answered; nothing armed
    assert proc.returncode == 1, proc.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "PREFLIGHT_FAILED"
    events = [e["event"] for e in summary["events"]]
    assert any("never acknowledged" in e for e in events), events
    assert events[-2].startswith("preflight failed: "), events
    assert "GUID_OPTIONS" in events[-2], events
