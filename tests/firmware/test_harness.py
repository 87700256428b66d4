"""The firmware harness itself: finding the firmware, starting and stopping it, that a fresh
instance answers as the stack needs (HEARTBEAT, a pose stream on request), and ``sim-mocap-bridge``
on its simulator's truth (ATT_POS_MOCAP)."""

from __future__ import annotations

import itertools
import math
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.firmware.conftest import StartFirmware
from tests.firmware.firmware import (
    ARDUPILOT,
    FIRMWARE_DIR_ENV,
    PX4,
    REPO_ROOT,
    Firmware,
    InstanceAllocator,
    RunningFirmware,
    find_firmware_dir,
    port_free,
    watch_pose,
)
from tests.ground_station import queued_mocap_frames

# --- finding the firmware (no firmware needed) ---------------------------------------------------


def test_that_the_environment_variable_names_the_firmware_folder(tmp_path: Path) -> None:
    # Fixture: a folder of one's own, named by the variable
    env = {FIRMWARE_DIR_ENV: str(tmp_path)}

    # Test
    path, reason = find_firmware_dir(env, repo_root=tmp_path / "repo")

    # Assert
    assert (path, reason) == (tmp_path.resolve(), "")


def test_that_a_named_folder_that_does_not_exist_is_reported_not_replaced(tmp_path: Path) -> None:
    # Fixture: the variable names a missing folder although ../shared/firmware exists
    (tmp_path / "shared" / "firmware").mkdir(parents=True)
    env = {FIRMWARE_DIR_ENV: str(tmp_path / "nowhere")}

    # Test
    path, reason = find_firmware_dir(env, repo_root=tmp_path / "repo")

    # Assert
    assert path is None
    assert "nowhere" in reason and FIRMWARE_DIR_ENV in reason


def test_that_without_the_variable_the_folder_beside_the_clone_is_used(tmp_path: Path) -> None:
    # Fixture: repo/ and shared/firmware/ side by side, as on the developers' machines and in CI
    (tmp_path / "shared" / "firmware").mkdir(parents=True)
    (tmp_path / "repo").mkdir()

    # Test
    found, _ = find_firmware_dir({}, repo_root=tmp_path / "repo")
    missing, reason = find_firmware_dir({}, repo_root=tmp_path / "elsewhere" / "repo")

    # Assert
    assert found == (tmp_path / "shared" / "firmware").resolve()
    assert missing is None and "shared/firmware" in reason


@pytest.mark.parametrize(("ci", "outcome"), [("", "1 skipped"), ("true", "1 error")])
def test_that_an_absent_firmware_skips_on_a_users_clone_and_fails_in_ci(tmp_path: Path, ci: str, outcome: str) -> None:
    # Fixture: a firmware test run in a child pytest, with the firmware folder pointing nowhere
    env = dict(os.environ, **{FIRMWARE_DIR_ENV: str(tmp_path / "absent"), "CI": ci})
    test = "tests/firmware/test_harness.py::test_that_a_fresh_instance_answers_streams_a_pose_feeds_the_mocap_bridge_and_stops_freeing_its_ports[px4]"

    # Test
    done = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", test], cwd=REPO_ROOT,
                          env=env, capture_output=True, text=True, timeout=120, check=False)

    # Assert
    assert outcome in done.stdout, done.stdout[-2000:]
    assert str(tmp_path / "absent") in done.stdout


def test_that_workers_share_px4s_nine_instances_without_overlap() -> None:
    # Fixture: three pytest-xdist workers
    allocators = [InstanceAllocator(index, 3) for index in range(3)]

    # Test
    shares = [set(a.candidates(PX4)) for a in allocators]

    # Assert
    assert set().union(*shares) == set(range(1, 10))
    assert sum(len(share) for share in shares) == 9


def test_that_a_lease_skips_leased_numbers_and_numbers_with_a_busy_port() -> None:
    # Fixture: ArduPilot instance 1's TCP port taken by someone else
    allocator = InstanceAllocator()
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as other:
        other.bind(("127.0.0.1", ARDUPILOT.ports(1)[0][1]))
        other.listen()

        # Test
        first, second = allocator.lease(ARDUPILOT), allocator.lease(ARDUPILOT)
        allocator.release(ARDUPILOT, first)
        third = allocator.lease(ARDUPILOT)

    # Assert
    assert 1 not in (first, second)
    assert first != second
    assert third == first


# --- a fresh instance ------------------------------------------------------------------------------


@pytest.mark.firmware
def test_that_a_fresh_instance_answers_streams_a_pose_feeds_the_mocap_bridge_and_stops_freeing_its_ports(
    firmware: Firmware, start_firmware_instance: StartFirmware
) -> None:
    # One firmware start for three checks (each start costs CI time): the instance as the stack
    # meets it, sim-mocap-bridge on its simulator's truth, and the harness's stop.
    # Fixture: a fresh instance at the tests' speed-up
    running = start_firmware_instance(firmware)
    assert running.alive()

    # Test 1: connect as the stack does, ask for LOCAL_POSITION_NED at 50 Hz, watch 2 s of its time.
    #   (ArduCopter SITL opens its spare port, which the bridge reads, only once a client is on SERIAL0.)
    seen = watch_pose(running, window_s=2.0, rate_hz=50.0, timeout_s=60.0)

    # Assert
    hb = seen.heartbeat
    assert (hb.autopilot, hb.type, hb.get_srcSystem()) == (firmware.autopilot_id, 2, running.system_id)
    assert 40.0 <= seen.rate_hz <= 60.0, f"LOCAL_POSITION_NED at {seen.rate_hz:.1f} per firmware second, asked 50"
    ned = (seen.last.x, seen.last.y, seen.last.z)
    assert all(abs(v) < 1.0 for v in ned), f"a vehicle on the ground at {ned} m from its origin"
    if firmware.name == "ardupilot":
        # Its EKF reports a position only once it uses GPS: about 41.6 s of simulated time.
        assert 20.0 <= seen.first_pose_boot_s <= 60.0

    # Test 2: the mocap bridge, 2 s of firmware time at 50 Hz, 2 mm noise, 10 ms latency (the
    #   defaults), to the stack's mocap port (a plain UDP socket here)
    frames = bridge_frames(running)
    # Assert: frames on the firmware's clock at 50 Hz, the grounded vehicle at the origin, level.
    #   100 at 50 Hz; the bridge stamps each truth sample with the firmware's latest ATTITUDE time, and
    #   on a busy machine two truth samples can share one stamp, so a frame is skipped (78 and fewer
    #   seen in CI beside other work): at least half, what the stack's preflight accepts, and the
    #   frames that come are on the firmware's clock at 50 Hz (their median interval).
    assert len(frames) >= 50, f"{len(frames)} ATT_POS_MOCAP in 2 s of firmware time"
    intervals = sorted(b.time_usec - a.time_usec for a, b in itertools.pairwise(frames))
    assert intervals[len(intervals) // 2] * 1e-6 == pytest.approx(0.02, rel=0.05)
    for f in frames:
        assert math.dist((f.x, f.y, f.z), (0.0, 0.0, 0.0)) < 0.02
        _, x, y, _ = f.q
        assert math.acos(max(-1.0, 1.0 - 2.0 * (x * x + y * y))) < 0.05  # tilt: body z against world z, rad

    # Test 3
    running.stop()
    # Assert: the process is gone and the instance's ports could be taken again
    assert not running.alive()
    busy = [(kind, port) for kind, port in firmware.ports(running.instance) if not port_free(kind, port)]
    assert busy == [], f"still bound after stop: {busy}"


def bridge_frames(running: RunningFirmware) -> list[Any]:
    """``sim-mocap-bridge`` for 2 s of the firmware's time to a UDP socket of this process: its ATT_POS_MOCAP frames."""
    stack = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stack.bind(("127.0.0.1", 0))
    stack.settimeout(0.0)
    port = stack.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p))
    done = subprocess.run([sys.executable, "-m", "sim_vehicle.mocap_bridge", "--autopilot", running.firmware.name,
                           "--instance", str(running.instance), "--to", f"udpout:127.0.0.1:{port}",
                           "--duration", "2", "--timeout", "30", "--seed", "3"],
                          cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=90, check=False)
    frames = queued_mocap_frames(stack)
    assert done.returncode == 0, done.stdout + done.stderr
    return frames
