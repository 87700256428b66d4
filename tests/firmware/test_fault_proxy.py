"""``sim-fault-proxy`` in front of real firmware: a hover at 10 % loss on PX4 SITL (UDP) and ArduCopter SITL (TCP).

The proxy sits where the stack would connect: for PX4 it listens on the port PX4's offboard
link sends to (``--to udpin:127.0.0.1:14540+N``) and the stack connects to the proxy over UDP;
for ArduCopter it connects to SITL's TCP server and the stack connects to the proxy over TCP.
The flight must complete, or end in a clean failsafe: landed and disarmed.
"""

from __future__ import annotations

import dataclasses
import select
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.firmware.conftest import StartFirmware
from tests.firmware.firmware import REPO_ROOT, Firmware, fly
from tests.firmware.test_flights import ESTIMATE_ARGS, _timeout_s

pytestmark = [pytest.mark.firmware, pytest.mark.slow]

MISSIONS = REPO_ROOT / "missions"


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def test_that_a_hover_through_the_fault_proxy_at_10_percent_loss_completes_or_lands_cleanly(
    firmware: Firmware, start_firmware_instance: StartFirmware, tmp_path: Path,
) -> None:
    # Fixture: fresh firmware; the proxy between it and the stack
    running = start_firmware_instance(firmware, extra_args=ESTIMATE_ARGS.get(firmware.name, ()))
    scheme, _, rest = running.connect.partition(":")
    if firmware.name == "px4":
        port = _free_port(socket.SOCK_DGRAM)
        listen, to, connect = f"udpin:127.0.0.1:{port}", f"udpin:{rest}", f"udpout:127.0.0.1:{port}"
    else:
        assert scheme == "tcp", running.connect
        port = _free_port(socket.SOCK_STREAM)
        listen, to, connect = f"tcpin:127.0.0.1:{port}", running.connect, f"tcp:127.0.0.1:{port}"
    mission = MISSIONS / "hover.yaml"
    timeout_s = _timeout_s(firmware, running.speed, mission)
    proxy = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.fault_proxy", "--listen", listen, "--to", to, "--link-loss", "0.1",
         "--seed", "1", "--wait", "60"],
        cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proxy.stdout is not None
        ready, _, _ = select.select([proxy.stdout], [], [], 30.0)
        banner = proxy.stdout.readline() if ready else ""
        assert "listening on" in banner, banner
        # Test
        flight = fly(dataclasses.replace(running, connect=connect), mission, tmp_path / "run", timeout_s=timeout_s,
                     extra_args=["--pose-source", "autopilot"])
    finally:
        proxy.send_signal(signal.SIGTERM)
        try:
            out, err = proxy.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proxy.kill()
            out, err = proxy.communicate()
    # Assert: completed, or a failsafe that ended landed and disarmed; and the loss was applied
    summary = flight.summary()
    assert summary is not None, flight.describe() + out[-1500:] + err[-1500:]
    events = " | ".join(str(e.get("event", "")) for e in summary.get("events", []))
    if summary["outcome"] != "COMPLETED":
        assert "disarmed" in events and ("landed" in events or "on the ground" in events), flight.describe()
    assert "dropped" in out and "stopped at" in out, out[-1500:]
    stopped = [line for line in out.splitlines() if line.startswith("sim-fault-proxy stopped")][-1]
    assert " dropped 0," not in stopped.split("; down ")[0], stopped  # up lost some
