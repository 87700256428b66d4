"""End-to-end flights of the seed's missions: offboard loop <-> emulator process over loopback UDP.

Every flight runs in lockstep (simulated time), so the assertions do not depend
on the machine's speed.  Error bounds are the seed's Table I rows (the baseline
to beat) and tighter bounds of our own.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from flight.files import load_vehicle
from flight.mission import load_mission
from flight.offboard.result import SAMPLE_COLUMNS
from sim_vehicle.truth import pair_with_ticks, true_states

MISSIONS = Path(__file__).resolve().parents[2] / "missions"

# Seed Table I, average position error per axis (m).
SEED_TABLE_I_AVERAGE = {
    "hover": (0.0649, 0.0691, 0.0879),
    "trajectory1": (0.0570, 0.0494, 0.0199),
}

FlyFn = Callable[..., tuple[dict[str, Any], Path]]


def _samples(run_dir: Path) -> np.ndarray:
    return np.loadtxt(run_dir / "samples.csv", delimiter=",", skiprows=1)


def _col(name: str) -> int:
    return SAMPLE_COLUMNS.index(name)


@pytest.mark.slow
def test_that_the_hover_mission_holds_1_9_m_better_than_the_seed(fly_lockstep: FlyFn) -> None:
    # Fixture / Test
    summary, run_dir = fly_lockstep(MISSIONS / "hover.yaml")
    # Assert
    assert summary["completed"], summary["events"]
    average = summary["position_error"]["average"]
    for axis, (ours, seed) in enumerate(zip(average, SEED_TABLE_I_AVERAGE["hover"])):
        assert ours < seed, f"axis {axis}: {ours} not below the seed's {seed}"
        assert ours < 0.02
    samples = _samples(run_dir)
    hold = samples[samples[:, _col("phase")] == 7]
    assert len(hold) > 2500  # 30 s of hold at 100 Hz
    assert abs(np.median(hold[:, _col("z_m")]) - 1.9) < 0.02
    assert summary["samples"] == len(samples)


@pytest.mark.slow
def test_that_trajectory1_tracks_both_segments_better_than_the_seed(fly_lockstep: FlyFn) -> None:
    # Fixture / Test
    summary, run_dir = fly_lockstep(MISSIONS / "trajectory1.yaml")
    # Assert
    assert summary["completed"], summary["events"]
    assert summary["trajectory_duration_s"] == pytest.approx(6.0)
    for ours, seed in zip(summary["position_error"]["average"], SEED_TABLE_I_AVERAGE["trajectory1"]):
        assert ours < seed
    assert max(summary["position_error"]["max"]) < 0.1
    samples = _samples(run_dir)
    track = samples[samples[:, _col("phase")] == 6]
    t = track[:, _col("mission_t_s")]
    # The desired velocity is zero at 0, 3 and 6 s (the seed's Fig. 3 check).
    for knot in (0.0, 3.0):
        row = track[np.argmin(np.abs(t - knot))]
        assert np.linalg.norm(row[[_col("vx_des_m_s"), _col("vy_des_m_s"), _col("vz_des_m_s")]]) < 0.01


def test_that_the_estimated_velocity_follows_the_true_one_within_a_few_mm_s(fly_lockstep: FlyFn) -> None:
    # Fixture / Test: trajectory 1 with the default 2 mm mocap noise
    summary, run_dir = fly_lockstep(MISSIONS / "trajectory1.yaml")
    assert summary["completed"], summary["events"]
    samples = _samples(run_dir)
    tracked = samples[(samples[:, _col("phase")] >= 6) & (samples[:, _col("phase")] <= 7)]
    # Each true state (the emulator's LOCAL_POSITION_NED) with the control tick at the same simulated time.
    at, truth = pair_with_ticks(tracked[:, _col("t_s")], true_states(run_dir / "traffic.tlog"))
    estimate = tracked[at][:, [_col("vx_m_s"), _col("vy_m_s"), _col("vz_m_s")]]
    error = np.abs(estimate - truth[:, 4:7])
    # Assert: over 200 pairs; a constant-velocity filter on the same poses gives 15-30 mm/s
    # on average and 50-100 mm/s at the 99th percentile.
    assert len(error) > 200
    assert np.all(error.mean(axis=0) < 0.010)
    assert np.all(np.percentile(error, 99, axis=0) < 0.035)


@pytest.mark.slow
def test_that_the_same_mission_twice_in_one_process_gives_identical_samples(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: a short mission with noise and a random dropout process.
    path = write_mission({
        "route": {"waypoints": [[0, 0, 0.5], [0.5, 0.3, 1.0]]},
        "trajectory": {"kind": "quintic", "segment_time_s": 2.0},
        "hold_s": 0.5,
        "emulator": {"seed": 7, "mocap": {"dropout_probability": 0.01, "dropout_mean_s": 0.05}},
    })
    # Test
    first, dir1 = fly_lockstep(path)
    second, dir2 = fly_lockstep(path)
    # Assert
    assert first["completed"] and second["completed"]
    assert (dir1 / "samples.csv").read_bytes() == (dir2 / "samples.csv").read_bytes()
    assert first["position_error"] == second["position_error"]


@pytest.mark.slow
def test_that_both_lockstep_hand_offs_give_identical_samples(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: how the two processes pass ticks (polling on two cores, or
    # sleeping on one) is a wall-clock matter only.
    path = write_mission({
        "route": {"waypoints": [[0, 0, 0.5], [0.5, 0.3, 1.0]]},
        "trajectory": {"kind": "quintic", "segment_time_s": 2.0},
        "hold_s": 0.5,
        "emulator": {"seed": 3, "mocap": {"dropout_probability": 0.01, "dropout_mean_s": 0.05}},
    })
    # Test
    polled, dir1 = fly_lockstep(path, handoff="busy-poll")
    shared, dir2 = fly_lockstep(path, handoff="shared-core")
    # Assert
    assert polled["completed"] and shared["completed"]
    assert (dir1 / "samples.csv").read_bytes() == (dir2 / "samples.csv").read_bytes()
    assert (dir1 / "traffic.tlog").stat().st_size == (dir2 / "traffic.tlog").stat().st_size


@pytest.mark.slow
def test_that_another_seed_gives_another_noise_realisation(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture
    base = {"route": {"waypoints": [[0, 0, 0.5], [0.5, 0.0, 0.5]]}, "trajectory": {"segment_time_s": 1.0}, "hold_s": 0.2}
    a = write_mission({**base, "emulator": {"seed": 1}}, "a")
    b = write_mission({**base, "emulator": {"seed": 2}}, "b")
    # Test
    _, dir_a = fly_lockstep(a)
    _, dir_b = fly_lockstep(b)
    # Assert
    assert (dir_a / "samples.csv").read_bytes() != (dir_b / "samples.csv").read_bytes()


@pytest.mark.slow
def test_that_one_mission_flies_on_the_px4_class_frame_too(fly_lockstep: FlyFn) -> None:
    # Fixture: trajectory 1 flown on the 1.5 kg profile instead of the nano.
    mission = load_mission(MISSIONS / "trajectory1.yaml").with_vehicle(load_vehicle("px4_quad"), "px4_quad")
    # Test
    summary, run_dir = fly_lockstep(mission)
    # Assert
    assert summary["completed"], summary["events"]
    assert summary["vehicle"] == "px4_quad"
    assert max(summary["position_error"]["average"]) < 0.05
    thrust = _samples(run_dir)[:, _col("thrust_n")]
    assert np.median(thrust) == pytest.approx(1.5 * 9.81, rel=0.1)  # hovering a 1.5 kg frame


@pytest.mark.slow
def test_that_an_unknown_true_mass_is_flown_with_a_bounded_height_error(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: the offboard side believes 0.2 kg, the vehicle weighs 0.22 kg (the seed had no scale).
    path = write_mission({
        "route": {"waypoints": [[0, 0, 1.0], [0, 0, 1.0]]},
        "trajectory": {"segment_time_s": 3.0},
        "hold_s": 2.0,
        "emulator": {"true_mass_kg": 0.22},
    })
    # Test
    summary, run_dir = fly_lockstep(path)
    # Assert: PD without integral action sags by about dm g / (m kp) = 0.1 * 9.81 / 11 = 0.089 m.
    assert summary["completed"], summary["events"]
    samples = _samples(run_dir)
    hold = samples[samples[:, _col("phase")] == 7]
    sag = 1.0 - np.mean(hold[:, _col("z_m")])
    assert 0.06 < sag < 0.12


@pytest.mark.slow
def test_that_short_dropouts_are_coasted_and_logged(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: the seed's two Vicon losses, shortened, during the track.
    path = write_mission({
        "route": {"waypoints": [[0, 0, 1.0], [1.0, 0.5, 1.2], [0.0, 1.0, 1.0]]},
        "trajectory": {"segment_time_s": 2.5},
        "hold_s": 0.5,
        "emulator": {"mocap": {"scheduled_dropouts": [[3.0, 0.3], [5.0, 0.3]]}},
    })
    # Test
    summary, run_dir = fly_lockstep(path)
    # Assert
    assert summary["completed"], summary["events"]
    events = [e["event"] for e in summary["events"]]
    assert events.count("pose dropout: coasting on prediction") == 2
    assert events.count("pose back") == 2
    samples = _samples(run_dir)
    coasting = samples[(samples[:, _col("flags")].astype(int) & 1) == 1]
    assert 40 <= len(coasting) <= 70  # two 0.3 s gaps at 100 Hz, minus the 1.5-period grace
    assert max(summary["position_error"]["max"]) < 0.1


@pytest.mark.slow
def test_that_a_long_pose_loss_lands_the_vehicle_through_the_autopilot(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: the pose stream stops for good in the middle of the track.
    path = write_mission({
        "route": {"waypoints": [[0, 0, 1.0], [1.0, 0.0, 1.0]]},
        "trajectory": {"segment_time_s": 4.0},
        "pose_timeout_s": 0.5,
        "emulator": {"mocap": {"scheduled_dropouts": [[4.0, 1000.0]]}},
    })
    # Test
    summary, _ = fly_lockstep(path)
    # Assert
    assert summary["outcome"] == "POSE_LOST"
    events = {e["event"]: e["t_s"] for e in summary["events"]}
    failsafe = next(t for text, t in events.items() if text.startswith("failsafe: no pose"))
    assert 4.4 < failsafe < 4.7
    assert "vehicle reports disarmed" in events
    assert "failsafe: vehicle landed and disarmed" in events


@pytest.mark.slow
def test_that_the_tlog_holds_both_directions_and_reads_with_pymavlink(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture
    path = write_mission({"route": {"waypoints": [[0, 0, 0.5], [0.3, 0, 0.5]]}, "trajectory": {"segment_time_s": 1.0}, "hold_s": 0.2})
    summary, run_dir = fly_lockstep(path)
    # Test
    log = mavutil.mavlink_connection(str(run_dir / "traffic.tlog"))
    counts: dict[str, int] = {}
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    log.close()
    # Assert
    for name in ("HEARTBEAT", "ATT_POS_MOCAP", "SET_ATTITUDE_TARGET", "COMMAND_LONG", "COMMAND_ACK", "TIMESYNC"):
        assert counts.get(name, 0) > 0, name
    assert counts["SET_ATTITUDE_TARGET"] >= summary["samples"]
    assert json.loads((run_dir / "summary.json").read_text())["samples"] == summary["samples"]


@pytest.mark.slow
def test_that_a_mission_flown_in_another_process_gives_the_same_samples(fly_lockstep: FlyFn, write_mission: Callable[..., Path], tmp_path: Path) -> None:
    # Fixture: no module-level state may leak between flights, so the CLI in a fresh
    # process and this process (which has flown other missions) must agree to the byte.
    import subprocess
    import sys

    path = write_mission({"route": {"waypoints": [[0, 0, 0.6], [0.4, 0.2, 0.9]]}, "trajectory": {"segment_time_s": 1.5},
                          "hold_s": 0.3, "emulator": {"seed": 11}}, "cross")
    # Test
    _, here = fly_lockstep(path)
    there = tmp_path / "there"
    result = subprocess.run([sys.executable, "-m", "flight", "fly", str(path), "--speed", "max", "--run-dir", str(there)],
                            check=False, capture_output=True, text=True, timeout=120)
    # Assert
    assert result.returncode == 0, result.stderr
    assert (here / "samples.csv").read_bytes() == (there / "samples.csv").read_bytes()


@pytest.mark.slow
def test_that_a_vehicle_that_cannot_lift_off_is_landed_and_disarmed(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: the profile believes 0.2 kg; the vehicle weighs 2.5 kg, beyond its 4.9 N of thrust
    path = write_mission({
        "route": {"waypoints": [[0, 0, 1.0], [0.5, 0, 1.0]]},
        "trajectory": {"segment_time_s": 2.0},
        "emulator": {"true_mass_kg": 2.5},
    })
    # Test
    summary, run_dir = fly_lockstep(path)
    # Assert: the reference waited on the floor instead of climbing away, then gave up cleanly
    assert summary["outcome"] == "NO_LIFTOFF", summary["events"]
    events = [e["event"] for e in summary["events"]]
    assert "waiting for lift-off: the reference holds until the vehicle leaves the floor" in events
    assert any(e.startswith("failsafe: no lift-off 10 s after the climb began") for e in events)
    assert events.index("landed") < events.index("disarmed")
    samples = _samples(run_dir)
    airborne_phases = np.isin(samples[:, _col("phase")], (5, 6))
    assert np.max(samples[airborne_phases, _col("z_des_m")] - samples[airborne_phases, _col("z_m")]) < 0.1
