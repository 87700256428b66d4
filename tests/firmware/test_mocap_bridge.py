"""``sim-mocap-bridge`` on real firmware: the simulator's truth arrives as ATT_POS_MOCAP."""

from __future__ import annotations

import itertools
import math
import os
import socket
import subprocess
import sys

import pytest

from tests.firmware.conftest import StartFirmware
from tests.firmware.firmware import REPO_ROOT, Firmware, watch_pose

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

pytestmark = pytest.mark.firmware


def test_that_the_bridge_sends_the_simulators_truth_as_mocap(
    firmware: Firmware, start_firmware_instance: StartFirmware
) -> None:
    # Fixture: a fresh firmware, the stack's mocap port (a plain UDP socket here). ArduCopter SITL
    #   opens its spare port only once a client is on SERIAL0 and its clock only then runs: watch
    #   its pose there first, as the stack would connect.
    running = start_firmware_instance(firmware)
    if firmware.name == "ardupilot":
        watch_pose(running, window_s=0.5, timeout_s=60.0)
    stack = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stack.bind(("127.0.0.1", 0))
    stack.settimeout(0.0)
    port = stack.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p))

    # Test: 2 s of firmware time at 50 Hz, 2 mm noise, 10 ms latency (the defaults)
    done = subprocess.run([sys.executable, "-m", "sim_vehicle.mocap_bridge", "--autopilot", firmware.name,
                           "--instance", str(running.instance), "--to", f"udpout:127.0.0.1:{port}",
                           "--duration", "2", "--timeout", "30", "--seed", "3"],
                          cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=90, check=False)

    # Assert: frames on the firmware's clock at 50 Hz, the grounded vehicle at the origin, level
    parser = mavlink.MAVLink(None)
    frames = []
    while True:
        try:
            data = stack.recv(2048)
        except BlockingIOError:
            break
        frames += [m for m in parser.parse_buffer(data) or [] if m.get_type() == "ATT_POS_MOCAP"]
    stack.close()
    assert done.returncode == 0, done.stdout + done.stderr
    # 100 at 50 Hz; the bridge stamps each truth sample with the firmware's latest ATTITUDE time, and on a
    # busy machine two truth samples can share one stamp, so a frame is skipped (78 and fewer seen in CI
    # beside other work): at least half, what the stack's preflight accepts, and the frames that come
    # are on the firmware's clock at 50 Hz (their median interval).
    assert len(frames) >= 50, f"{len(frames)} ATT_POS_MOCAP in 2 s of firmware time\n{done.stdout}{done.stderr}"
    intervals = sorted(b.time_usec - a.time_usec for a, b in itertools.pairwise(frames))
    assert intervals[len(intervals) // 2] * 1e-6 == pytest.approx(0.02, rel=0.05)
    for f in frames:
        assert math.dist((f.x, f.y, f.z), (0.0, 0.0, 0.0)) < 0.02
        _, x, y, _ = f.q
        assert math.acos(max(-1.0, 1.0 - 2.0 * (x * x + y * y))) < 0.05  # tilt: body z against world z, rad
