"""Fixtures for tests against real autopilot firmware (PX4 SITL with SIH, ArduCopter SITL).

The firmware is found at ``../shared/firmware`` relative to the repository root, or in the folder
``FLIGHT_FIRMWARE_DIR`` names.  Where it is absent the tests skip, saying why; with ``CI=true``
an absent firmware is an error instead, so that CI cannot pass by skipping them.

Every test gets fresh instances (``start_firmware``), each on its own ``--instance`` number, and
each is stopped with all its processes when the test ends, whatever the test did.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

from tests.firmware.firmware import (
    FIRMWARE,
    Firmware,
    FirmwareError,
    InstanceAllocator,
    RunningFirmware,
    find_firmware_dir,
    start_firmware,
)

StartFirmware = Callable[..., RunningFirmware]


def _absent(reason: str) -> None:
    if os.environ.get("CI", "") == "true":
        pytest.fail(f"firmware tests cannot run in CI: {reason}", pytrace=False)
    pytest.skip(f"firmware not available: {reason} (see tests/firmware/conftest.py)")


@pytest.fixture(scope="session")
def firmware_dir() -> Path:
    """The firmware folder; skips (fails under CI=true) when there is none."""
    path, reason = find_firmware_dir()
    if path is None:
        _absent(reason)
    assert path is not None
    return path


@pytest.fixture(scope="session")
def instance_allocator() -> InstanceAllocator:
    """Instance numbers for this test process (a disjoint share per pytest-xdist worker)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:]
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")
    return InstanceAllocator(int(worker) if worker.isdigit() else 0, int(workers) if workers.isdigit() else 1)


@pytest.fixture(params=sorted(FIRMWARE), ids=sorted(FIRMWARE))
def firmware(request: pytest.FixtureRequest, firmware_dir: Path) -> Firmware:
    """Each kind of firmware in turn; skips (fails under CI=true) a kind whose script is missing."""
    kind = FIRMWARE[request.param]
    if not (firmware_dir / kind.script).is_file():
        _absent(f"{firmware_dir / kind.script} is missing")
    return kind


@pytest.fixture
def start_firmware_instance(firmware_dir: Path, instance_allocator: InstanceAllocator) -> Iterator[StartFirmware]:
    """``start(firmware, speed=None, extra_args=())`` -> a fresh running instance, stopped at teardown."""
    started: list[RunningFirmware] = []

    def start(firmware: Firmware, speed: float | None = None, extra_args: Sequence[str] = ()) -> RunningFirmware:
        instance = instance_allocator.lease(firmware)
        try:
            running = start_firmware(firmware_dir, firmware, instance, speed=speed, extra_args=extra_args)
        except BaseException:
            instance_allocator.release(firmware, instance)
            raise
        started.append(running)
        return running

    yield start
    errors = []
    for running in reversed(started):
        try:
            running.stop()
        except FirmwareError as exc:  # every instance gets its stop; report all that failed
            errors.append(exc)
        finally:
            instance_allocator.release(running.firmware, running.instance)
    if errors:
        raise errors[0]
