"""Every seed mission and one planned mission, flown on real firmware through the CLI.

Each test starts the firmware fresh (no user action: the stack has to wait out the estimator's
start-up itself), flies ``flight fly MISSION --connect URL --pose-source autopilot`` in a
subprocess with a hard timeout, and judges the exit status and the run's ``summary.json``
against the seed's Table I row (average position error per axis, with the autopilot's estimate
as pose). The airframe profile is the firmware's own (``px4_sih``, ``arducopter_sitl``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flight.flightplan import make_flight_plan
from flight.metrics import SEED_TABLE_I as SEED_ROWS
from flight.mission import load_mission
from flight.offboard.result import SAMPLE_COLUMNS
from tests.firmware.conftest import StartFirmware
from tests.firmware.firmware import PX4, REPO_ROOT, Firmware, fly

pytestmark = [pytest.mark.firmware, pytest.mark.slow]

MISSIONS = REPO_ROOT / "missions"

# The seed's Table I rows (flight.metrics) of the missions flown here; under_astar is planned and
# has no row: it must complete. It starts above the origin, where both simulators rest their vehicle
# (a planned mission starting elsewhere takes off straight up where the vehicle rests, and the
# window world's wall stands at x = 0: the take-off's check refuses it there).
SEED_TABLE_I: dict[str, tuple[float, float, float] | None] = {
    **{name: SEED_ROWS[name] for name in ("hover", "go2waypoint", "trajectory1", "trajectory2",
                                           "trajectory3_helix_slow", "trajectory4_zigzag_quintic")},
    "under_astar": None,
}

# PX4 SIH's estimate takes its height from GNSS by default (EKF2_HGT_REF 1), which rests 0.2-0.7 m
# off and jumps by up to half a metre after arming (a geofence breach at z = -0.5 m, and a vehicle
# whose estimate rose 0.47 m on the floor until PX4's land detector disarmed it): a lab flying at
# 0.5-2 m sets the barometer as height reference, as here.
ESTIMATE_ARGS: dict[str, tuple[str, ...]] = {"px4": ("--param", "EKF2_HGT_REF=0")}

# Simulated seconds before a fresh firmware arms: PX4 SIH about 4 s; ArduCopter SITL reports a
# position only once its EKF uses GPS, 41.6 s after the first client connects.
READY_S = {"px4": 10.0, "ardupilot": 50.0}
# Take-off ramp, landing from up to 2 m at the missions' 0.3 m/s, the landing detectors, disarm.
MARGIN_S = 30.0

# Missions known to miss the seed's row on a firmware, with the reason (an expected failure, not
# strict: completion, landing and disarming are still asserted first). None now: PX4 SIH's slow
# helix, zig-zag and trajectory 1 missed it (x 1.8-2.0 cm against 1.4-1.5, trajectory 1's z 2.3-2.8
# cm beside the other tests against 2.0) until the px4_sih profile learned its bias fast from the
# estimate (1.2 / 0.9 / 0.7, 1.2 / 1.1 / 1.0 and 1.6 / 1.5 / 1.4 cm).
KNOWN_FAILURES: dict[tuple[str, str], str] = {}


def _timeout_s(firmware: Firmware, speed: float, mission: Path) -> float:
    loaded = load_mission(mission)
    flown_s = make_flight_plan(loaded).trajectory.duration_s + loaded.hold_s
    return 15.0 + 2.0 * (READY_S[firmware.name] + flown_s + MARGIN_S) / speed


@pytest.mark.parametrize("name", sorted(SEED_TABLE_I))
def test_that_a_mission_flies_on_fresh_firmware_with_its_estimate_as_pose(
    name: str, firmware: Firmware, start_firmware_instance: StartFirmware, tmp_path: Path,
) -> None:
    # Fixture: a fresh firmware instance at the tests' speed-up
    mission = MISSIONS / f"{name}.yaml"
    running = start_firmware_instance(firmware, extra_args=ESTIMATE_ARGS.get(firmware.name, ()))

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
        beaten = all(a < s for a, s in zip(flown, seed, strict=True))
        if not beaten and (firmware.name, name) in KNOWN_FAILURES:
            pytest.xfail(f"{KNOWN_FAILURES[firmware.name, name]}; this run {flown} m")
        assert beaten, f"{name} on {firmware.name}: average |error| x/y/z {flown} m, seed's Table I {seed} m"


def error_after_10_s_of_hold(run_dir: Path) -> tuple[float, float, float]:
    """Average |position error| per axis over a hover's HOLD from 10 s after it began, m."""
    samples = np.genfromtxt(run_dir / "samples.csv", delimiter=",", skip_header=1)
    col = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
    hold = samples[samples[:, col["phase"]] == 7]
    settled = hold[hold[:, col["t_s"]] >= hold[0, col["t_s"]] + 10.0]
    error = np.abs(settled[:, [col["x_m"], col["y_m"], col["z_m"]]] - settled[:, [col["x_des_m"], col["y_des_m"], col["z_des_m"]]])
    assert len(settled) > 1000
    x, y, z = (float(v) for v in error.mean(axis=0))
    return x, y, z


def test_that_a_vehicle_25_percent_heavier_than_its_profile_does_not_sag_after_10_s(
    start_firmware_instance: StartFirmware, tmp_path: Path,
) -> None:
    # Fixture: PX4 SIH weighing 1.25 kg while the px4_sih profile (and MPC_THR_HOVER) believe 1.0 kg
    running = start_firmware_instance(PX4, extra_args=[*ESTIMATE_ARGS["px4"], "--param", "SIH_MASS=1.25"])
    mission = MISSIONS / "hover.yaml"
    # Test
    flight = fly(running, mission, tmp_path / "run", timeout_s=_timeout_s(PX4, running.speed, mission),
                 extra_args=["--pose-source", "autopilot"])
    # Assert: no sag once the learned bias has settled (the seed's PD law sags about 21 cm here)
    assert flight.returncode == 0, flight.describe()
    x, y, z = error_after_10_s_of_hold(tmp_path / "run")
    # The target is 2 cm, on the axis a mass error moves: with px4_sih's fast bias z measured
    # 0.65-0.82 cm over six fresh starts (1.6-2.1 cm before it), against the seed's law's 21 cm of sag.
    # With mocap in the loop the target holds on every axis (test_mocap_flights.py).
    assert z < 0.02, f"average |error| x/y/z after 10 s: {(x, y, z)} m"
    # x and y are not what a mass error moves; PX4 SIH's GNSS estimate wanders 1.1-2.0 cm here
    # (x 1.50-1.96, y 1.13-1.62 cm in six runs), as in hover at the profile's own mass
    assert x < 0.03 and y < 0.03, f"average |error| x/y/z after 10 s: {(x, y, z)} m"
