"""Lockstep flights through the faults no other test flies through, and the helix target.

Each flight is an ordinary lockstep flight against the bundled emulator with one fault asked of
it (the options of ``sim-vehicle --help``); it must complete within a bound on Table I's average
error relative to the same mission's fault-free flight, or end in its documented failsafe landed
and disarmed, and the offboard side must have counted what the fault did.  Bounds are the fault
matrix's figures (README "What the stack survives", seed 0) with margin.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from flight.mission import Mission, load_mission, mission_from_mapping
from flight.runner import RunOptions, fly

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def _short_hover() -> Mission:
    path = MISSIONS / "hover.yaml"
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    data["hold_s"] = 12.0
    return mission_from_mapping(data, path)


def _fly(mission: Mission, run_dir: Path, *args: str) -> dict[str, Any]:
    return fly(mission, RunOptions(lockstep=True, speed=None, run_dir=run_dir, emulator_args=args))


def _average(summary: dict[str, Any]) -> float:
    return math.hypot(*summary["position_error"]["average"])


def _disarmed(summary: dict[str, Any]) -> bool:
    return any("disarmed" in e["event"] for e in summary["events"])


@pytest.fixture(scope="module")
def fault_free(tmp_path_factory: pytest.TempPathFactory) -> float:
    summary = _fly(_short_hover(), tmp_path_factory.mktemp("clean"))
    assert summary["outcome"] == "COMPLETED"
    return _average(summary)


CASES = {
    # name: (emulator options, largest average error against the fault-free flight, what must be counted)
    "loss in bursts": (("--link-burst", "0.01:5"), 1.5, "coasting_episodes"),
    "delay alone": (("--link-delay", "0.02"), 1.5, None),
    "corrupted bytes": (("--link-corrupt", "0.05"), 1.3, "bad_packets"),
    "uplink loss only": (("--link-loss", "0.3", "--link-direction", "up"), 1.5, None),
    "mocap latency step": (("--mocap-latency-step", "5:0.05"), 1.5, "coasting_episodes"),
    "mocap rate step": (("--mocap-rate-step", "5:30"), 2.0, "coasting_episodes"),
    "payload": (("--payload", "8:0.01"), 40.0, None),
    "gust": (("--gust", "8:0.5:0.2,0,0"), 8.0, None),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_that_a_hover_flies_through_the_fault(case: str, fault_free: float, tmp_path: Path) -> None:
    # Arrange
    args, bound, counted = CASES[case]
    # Act
    summary = _fly(_short_hover(), tmp_path / "run", *args)
    # Assert
    assert summary["outcome"] == "COMPLETED", summary["events"][-3:]
    assert _average(summary) <= bound * fault_free + 1e-3, (_average(summary), fault_free)
    if counted is not None:
        seen = {**summary["anomalies"], **summary["link"]}
        assert seen.get(counted, 0) > 0, seen


@pytest.mark.slow
def test_that_long_loss_bursts_end_in_the_pose_failsafe_landed_and_disarmed(tmp_path: Path) -> None:
    # Bursts of 20 datagrams on average (100 ms at 200 Hz), exponential: some outlast the 0.5 s pose timeout.
    summary = _fly(_short_hover(), tmp_path / "run", "--link-burst", "0.05:40")
    assert summary["outcome"] == "POSE_LOST", summary["events"][-3:]
    assert _disarmed(summary)


@pytest.mark.slow
def test_that_the_helix_meets_its_target_through_loss_jitter_and_dropouts(tmp_path: Path) -> None:
    # The target: the helix within 2x its fault-free average error at 20 % independent loss,
    # 10 ms +/- 5 ms jitter and 200 ms mocap dropouts every 10 s.
    mission = load_mission(MISSIONS / "trajectory3_helix_slow.yaml")
    dropouts = [arg for k in range(1, 8) for arg in ("--dropout", f"{10 * k}:0.2")]
    clean = _fly(mission, tmp_path / "clean")
    faulty = _fly(mission, tmp_path / "faulty", "--link-loss", "0.2", "--link-delay", "0.01", "--link-jitter", "0.005",
                  *dropouts)
    assert clean["outcome"] == faulty["outcome"] == "COMPLETED"
    assert _average(faulty) <= 2.0 * _average(clean)
    assert faulty["anomalies"]["coasting_episodes"] > 0


def _with_offset_compensation(compensate: bool, faults: dict[str, Any], **fields: Any) -> Mission:
    """The hover with the seed's PD law, the learned bias, the attitude-offset observer on or off,
    these emulator faults and these mission fields replaced."""
    path = MISSIONS / "hover.yaml"
    data = {**yaml.safe_load(path.read_text(encoding="utf-8")), **fields}
    data["controller"] = {"kind": "pd", "gains": "seed_hardware", "bias_compensation": True,
                          "attitude_offset_compensation": compensate}
    data["emulator"] = {"faults": faults}
    return mission_from_mapping(data, path)


@pytest.mark.slow
def test_that_an_autopilot_holding_its_attitude_off_the_commands_is_learned_from_the_mocap_and_cancelled(
    tmp_path: Path,
) -> None:
    # Arrange: the autopilot's attitude estimate tilted 2 deg in roll and -1 deg in pitch (PX4's EKF2
    # held 1-2 deg for seconds on SIH), so the vehicle holds each command off by that; the seed's
    # PD law without the compensation answers it only with position error (g * 2 deg / kp 11: 3 cm),
    # and the learned bias does not see it (its input is thrust along the measured axis)
    def hover(compensate: bool) -> Mission:
        return _with_offset_compensation(compensate, {"vehicle": {"attitude_errors": [[0.0, 2.0, -1.0]]}}, hold_s=12.0)

    # Act
    plain = _fly(hover(False), tmp_path / "plain")
    compensated = _fly(hover(True), tmp_path / "compensated")
    # Assert
    assert plain["outcome"] == compensated["outcome"] == "COMPLETED", compensated["events"][-3:]
    x0, y0, _ = plain["position_error"]["average"]
    x1, y1, _ = compensated["position_error"]["average"]
    assert y0 > 0.02 and x0 > 0.01, plain["position_error"]  # the fault does what it says
    assert x1 < 0.3 * x0 and y1 < 0.3 * y0, (compensated["position_error"], plain["position_error"])
    said = [float(e["event"].split(" deg off")[0].rsplit(" ", 1)[1])
            for e in compensated["events"] if " deg off the commands" in e["event"]]
    assert said and 1.7 <= said[-1] <= math.hypot(2.0, 1.0) + 0.05, said  # 2.24 deg in all


@pytest.mark.slow
def test_that_mocap_markers_set_off_the_vehicles_axes_do_not_pull_the_vehicle_off_with_the_offset_learned(
    tmp_path: Path,
) -> None:
    # Arrange: the mocap's body frame 3 deg off in roll and -1.5 deg in pitch. The learned bias alone
    # reads thrust along the misaligned axis as an acceleration that never comes and cancels it
    # (g * 3 deg / kp 11 is 4.7 cm of pull); the attitude-offset observer reads the same
    # misalignment as an offset, the two cancel each other, and the vehicle flies where asked.
    def leg(compensate: bool) -> Mission:
        return _with_offset_compensation(
            compensate, {"mocap": {"body_offset_deg": [3.0, -1.5, 0.0]}}, hold_s=8.0,
            route={"waypoints": [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.5, 1.0]]},
            trajectory={"kind": "quintic", "segment_time_s": 3.0})

    # Act
    bias_only = _fly(leg(False), tmp_path / "bias")
    both = _fly(leg(True), tmp_path / "both")
    # Assert
    assert bias_only["outcome"] == both["outcome"] == "COMPLETED", both["events"][-3:]
    x0, y0, _ = bias_only["position_error"]["average"]
    x1, y1, _ = both["position_error"]["average"]
    assert math.hypot(x0, y0) > 0.03, bias_only["position_error"]  # the misalignment pulls the bias alone
    assert math.hypot(x1, y1) < 0.25 * math.hypot(x0, y0), (both["position_error"], bias_only["position_error"])
