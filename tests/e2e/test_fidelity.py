"""The emulator's firmware flavours answer steps as the firmware does (issue 15).

``fidelity_firmware.json`` holds the step responses measured on PX4 SITL (SIH) and ArduCopter
SITL in ``../shared/firmware`` (re-record: ``python -m benchmarks.fidelity --only steps --record``).
Here the same missions (``missions/identification/``) fly on the emulator's flavours, lockstep over
loopback UDP, with the same gains and the same pose source, and their rise time must be within
20 % of the firmware's and their overshoot within 20 % of it or 2 points of a percent (a step the
firmware answers with no overshoot cannot be matched within 20 % of nothing).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from flight.files import load_vehicle
from flight.identification import delay_and_lag_of_samples, step_of_samples
from flight.mission import load_mission
from flight.offboard.result import SAMPLE_COLUMNS
from flight.runlog import read_samples

HERE = Path(__file__).resolve().parent
IDENTIFICATION = HERE.parents[1] / "missions" / "identification"
RECORDED = json.loads((HERE / "fidelity_firmware.json").read_text(encoding="utf-8"))
VEHICLES = {"px4": "px4_sih", "ardupilot": "arducopter_sitl"}
POSE = {"roll_step": "autopilot", "climb_step": "mocap"}  # as benchmarks/fidelity.py flies them


@pytest.mark.parametrize("step", ["roll_step", "climb_step"])
@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_that_the_emulator_flavour_answers_a_step_as_the_firmware_did(
        fly_lockstep: Callable[..., tuple[dict[str, Any], Path]], firmware: str, step: str) -> None:
    # Fixture
    recorded = RECORDED[firmware][step]
    vehicle = VEHICLES[firmware]
    mission = load_mission(IDENTIFICATION / f"{step}.yaml").with_vehicle(load_vehicle(vehicle), vehicle)
    spec = mission.excitation
    assert spec is not None
    # Test
    summary, run_dir = fly_lockstep(mission, autopilot=firmware, pose_source=POSE[step])
    # Assert
    assert summary["completed"], summary["events"][-10:]
    response = step_of_samples(read_samples(run_dir / "samples.csv"), SAMPLE_COLUMNS, spec.kind, spec.start_s,
                               spec.amplitude, spec.duration_s)
    measured = f"emulator {response.rise_time_s:.3f} s / {100 * response.overshoot:.1f} %, firmware " \
               f"{recorded['rise_time_s']:.3f} s / {100 * recorded['overshoot']:.1f} %"
    assert response.rise_time_s == pytest.approx(recorded["rise_time_s"], rel=0.2), measured
    assert abs(response.overshoot - recorded["overshoot"]) <= max(0.2 * recorded["overshoot"], 0.02), measured


def _roll_responses(fly_lockstep: Callable[..., tuple[dict[str, Any], Path]], firmware: str,
                    *emulator_args: str) -> tuple[float, float]:
    """The median delay and lag (:func:`flight.identification.delay_and_lag`) of the flavour's
    roll step, flown on its estimate, on seeds 0-2.

    The whole response, not the step's 10 %: before the step the controller rolls a little either
    way on the wandering estimate, which moved one emulated flight's 10 % delay over 0.00-0.22 s
    across eight seeds (and PX4's own over 0.08-0.20 s across three runs), where the fit moved 4 ms."""
    vehicle = VEHICLES[firmware]
    base = load_mission(IDENTIFICATION / "roll_step.yaml").with_vehicle(load_vehicle(vehicle), vehicle)
    spec = base.excitation
    assert spec is not None
    fits = []
    for seed in range(3):
        mission = dataclasses.replace(base, emulator=dataclasses.replace(base.emulator, seed=seed))
        summary, run_dir = fly_lockstep(mission, autopilot=firmware, pose_source="autopilot",
                                        emulator_args=emulator_args)
        assert summary["completed"], summary["events"][-10:]
        fits.append(delay_and_lag_of_samples(read_samples(run_dir / "samples.csv"), SAMPLE_COLUMNS, spec.start_s,
                                             spec.end_s))
    return statistics.median(f.delay_s for f in fits), statistics.median(f.lag_s for f in fits)


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_that_the_flavour_delays_and_lags_a_roll_step_as_the_firmware_did(
        fly_lockstep: Callable[..., tuple[dict[str, Any], Path]], firmware: str) -> None:
    # Fixture / Test: the firmware's delay between a setpoint and its attitude loop, modelled
    # (sim_vehicle/firmware_models.py control_delay_s)
    delay, lag = _roll_responses(fly_lockstep, firmware)
    # Assert: within 15 ms (a tick and a half) and 15 %
    recorded = RECORDED[firmware]["roll_step"]
    measured = f"emulator {delay:.3f} + {lag:.3f} s, firmware {recorded['response_delay_s']:.3f} + " \
               f"{recorded['response_lag_s']:.3f} s"
    assert abs(delay - recorded["response_delay_s"]) < 0.015, measured
    assert lag == pytest.approx(recorded["response_lag_s"], rel=0.15), measured


def test_that_without_its_firmware_model_the_px4_flavour_misses_the_firmwares_roll_step(
        fly_lockstep: Callable[..., tuple[dict[str, Any], Path]]) -> None:
    # Fixture / Test: the roll step with --firmware-model off: the airframe alone answers early
    delay, _ = _roll_responses(fly_lockstep, "px4", "--firmware-model", "off")
    # Assert
    assert delay < RECORDED["px4"]["roll_step"]["response_delay_s"] - 0.015, delay


@pytest.mark.parametrize(("name", "factor", "flights"), [
    ("go2waypoint", 1.0, 3), ("trajectory1", 1.5, 3),  # 5.3 s and 7 s flown: the mean of three
    ("hover", 1.0, 1), ("trajectory3_helix_slow", 1.5, 1),  # 35 s and 29 s: one flight
])
def test_that_the_fidelity_benchmark_flies_a_short_mission_several_times_on_the_firmware(
        tmp_path: Path, name: str, factor: float, flights: int) -> None:
    # Fixture: the benchmark's own mission variant (its speed factor, the emulator's start)
    from benchmarks.fidelity import (
        FIRMWARE,
        STAGGER_S,
        emulator_seeds,
        firmware_flights,
        firmware_settle_times,
        variant,
    )
    path = variant(name, factor, 0, tmp_path)
    # Test / Assert: PX4's flights of a short mission take off ever later after their fresh starts
    # (SIH's noise repeats from every start); ArduCopter's clock waits for its first client
    assert firmware_flights(path, short_flights=3) == flights
    assert firmware_settle_times(path, 3, FIRMWARE["px4"]) == [i * STAGGER_S for i in range(flights)]
    assert firmware_settle_times(path, 3, FIRMWARE["ardupilot"]) == [0.0] * flights
    assert emulator_seeds(path, seeds=3, short_flights=3) == 3 * flights
    assert load_mission(path).emulator.start_m == (0.0, 0.0, 0.0)
