"""Every seed mission and one planned mission, flown on real firmware through the CLI.

Each test starts the firmware fresh (no user action: the stack has to wait out the estimator's
start-up itself), flies ``flight fly MISSION --connect URL --pose-source autopilot`` in a
subprocess with a hard timeout, and judges the exit status and the run's ``summary.json``
against the seed's Table I row (average position error per axis, with the autopilot's estimate
as pose). The airframe profile is the firmware's own (``px4_sih``, ``arducopter_sitl``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from flight.flightplan import make_flight_plan
from flight.mission import load_mission
from tests.firmware.conftest import StartFirmware
from tests.firmware.firmware import REPO_ROOT, Firmware, fly

pytestmark = [pytest.mark.firmware, pytest.mark.slow]

MISSIONS = REPO_ROOT / "missions"

# The seed's Table I, average x / y / z position error, m (README "Results against the seed").
SEED_TABLE_I: dict[str, tuple[float, float, float] | None] = {
    "hover": (0.0649, 0.0691, 0.0879),
    "go2waypoint": (0.0897, 0.0547, 0.0857),
    "trajectory1": (0.0570, 0.0494, 0.0199),
    "trajectory2": (0.0381, 0.0553, 0.0583),
    "trajectory3_helix_slow": (0.0136, 0.0293, 0.0527),
    "trajectory4_zigzag_quintic": (0.0149, 0.0443, 0.0560),
    "window_astar": None,  # planned: no seed row; it must complete
}

# Simulated seconds before a fresh firmware arms: PX4 SIH about 4 s; ArduCopter SITL reports a
# position only once its EKF uses GPS, 41.6 s after the first client connects.
READY_S = {"px4": 10.0, "ardupilot": 50.0}
# Take-off ramp, landing from up to 2 m at the missions' 0.3 m/s, the landing detectors, disarm.
MARGIN_S = 30.0

# What the flight loop at the time of writing does on each firmware (issue 11), measured from a
# fresh start at the speed-ups in tests/firmware/firmware.py: expected to fail until it is fixed.
_HANG = ("issue 11: against ArduCopter the CONNECT phase waits for a pose stream it asks for only after "
         "CONNECT, and ignores SIGTERM; killed at the hard timeout")
_PX4_ACCURACY = "issue 11: PX4 SIH tracks worse than the seed's Table I row with the estimate as pose"
KNOWN_FAILURES: dict[tuple[str, str], str] = {
    **{("ardupilot", name): _HANG for name in SEED_TABLE_I},
    ("px4", "go2waypoint"): _PX4_ACCURACY + " (x 0.090-0.092 against 0.0897; y 0.10 against 0.055)",
    ("px4", "trajectory1"): _PX4_ACCURACY + " (8 / 9 / 6 cm against 5.7 / 4.9 / 2.0 cm)",
    ("px4", "trajectory2"): "issue 11: PX4's estimate starts below z = 0 (-0.18 m seen): preflight 'outside the "
                            "flight volume'; otherwise as trajectory1",
    ("px4", "trajectory3_helix_slow"): _PX4_ACCURACY + " (16 / 13 / 7 cm against 1.4 / 2.9 / 5.3 cm)",
    ("px4", "trajectory4_zigzag_quintic"): _PX4_ACCURACY + " (y 9 cm against 4.4 cm)",
}


def _timeout_s(firmware: Firmware, speed: float, mission: Path) -> float:
    loaded = load_mission(mission)
    flown_s = make_flight_plan(loaded).trajectory.duration_s + loaded.hold_s
    return 15.0 + 2.0 * (READY_S[firmware.name] + flown_s + MARGIN_S) / speed


@pytest.mark.parametrize("name", sorted(SEED_TABLE_I))
def test_that_a_mission_flies_on_fresh_firmware_with_its_estimate_as_pose(
    name: str, firmware: Firmware, start_firmware_instance: StartFirmware, tmp_path: Path,
    request: pytest.FixtureRequest,
) -> None:
    # Fixture: a fresh firmware instance at the tests' speed-up
    if (firmware.name, name) in KNOWN_FAILURES:
        request.applymarker(pytest.mark.xfail(strict=False, reason=KNOWN_FAILURES[firmware.name, name]))
    mission = MISSIONS / f"{name}.yaml"
    running = start_firmware_instance(firmware)

    # Test
    flight = fly(running, mission, tmp_path / "run", timeout_s=_timeout_s(firmware, running.speed, mission),
                 extra_args=["--pose-source", "autopilot"])

    # Assert
    assert flight.returncode == 0, flight.describe()
    summary = flight.summary()
    assert summary is not None, flight.describe()
    assert (summary["completed"], summary["outcome"]) == (True, "COMPLETED"), flight.describe()
    seed = SEED_TABLE_I[name]
    if seed is not None:
        flown = tuple(summary["position_error"]["average"])
        assert all(a < s for a, s in zip(flown, seed, strict=True)), (
            f"{name} on {firmware.name}: average |error| x/y/z {flown} m, seed's Table I {seed} m")
