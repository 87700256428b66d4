"""The firmware harness itself: finding the firmware, starting and stopping it, and that a fresh
instance answers as the stack needs (HEARTBEAT, a pose stream on request)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.firmware.conftest import StartFirmware
from tests.firmware.firmware import (
    ARDUPILOT,
    FIRMWARE_DIR_ENV,
    PX4,
    REPO_ROOT,
    Firmware,
    InstanceAllocator,
    find_firmware_dir,
    port_free,
    watch_pose,
)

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
    test = "tests/firmware/test_harness.py::test_that_a_fresh_instance_answers_heartbeat_and_streams_a_pose[px4]"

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
def test_that_a_fresh_instance_answers_heartbeat_and_streams_a_pose(
    firmware: Firmware, start_firmware_instance: StartFirmware
) -> None:
    # Fixture: a fresh instance at the tests' speed-up
    running = start_firmware_instance(firmware)

    # Test: connect as the stack does, ask for LOCAL_POSITION_NED at 50 Hz, watch 2 s of its time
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


@pytest.mark.firmware
def test_that_stop_ends_the_firmware_and_frees_its_ports(
    firmware: Firmware, start_firmware_instance: StartFirmware
) -> None:
    # Fixture
    running = start_firmware_instance(firmware)
    assert running.alive()

    # Test
    running.stop()

    # Assert: the process is gone and the instance's ports could be taken again
    assert not running.alive()
    busy = [(kind, port) for kind, port in firmware.ports(running.instance) if not port_free(kind, port)]
    assert busy == [], f"still bound after stop: {busy}"
