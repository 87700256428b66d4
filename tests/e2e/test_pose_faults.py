"""Lockstep flights through bad poses and a bad link, against a real emulator over loopback UDP.

Each flight flies a short route (take-off, 1.5 s to a second waypoint, hold, land) against a
standalone ``sim-vehicle`` seeded from its ``--seed``, so that what the emulator injected (its
closing ``faults`` lines) can be held against what the flight counted (``anomalies`` in
summary.json).  The fault-free flight of the same route has average errors of 5.4 / 2.3 / 5.3 mm
and largest errors of 9.6 / 5.4 / 13.2 mm (x / y / z); a flight through a fault it copes with
must stay within 8 mm on average and 25 mm at worst per axis.  A fault it cannot fly through
ends in the documented failsafe, landed and disarmed.
"""

from __future__ import annotations

import functools
import math
import re
import select
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import yaml

from flight.mission import load_mission
from flight.runner import RunOptions, fly

ROUTE = {"route": {"waypoints": [[0, 0, 0.8], [0.4, 0.2, 0.8]]}, "trajectory": {"segment_time_s": 1.5}, "hold_s": 0.5}
AVERAGE_BOUND_M = 0.008
MAX_BOUND_M = 0.025
POSE_RATE_HZ = 100.0  # the emulator's default mocap rate


@functools.cache
def _emulator_options() -> frozenset[str]:
    from sim_vehicle.cli import build_parser

    return frozenset(s for action in build_parser()._actions for s in action.option_strings)


def needs(option: str) -> pytest.MarkDecorator:
    """Skip where the emulator does not have ``option`` yet."""
    return pytest.mark.skipif(option not in _emulator_options(), reason=f"sim-vehicle has no {option} option yet")


@contextmanager
def emulator(*args: str) -> Iterator[tuple[str, list[str]]]:
    """A standalone lockstep sim-vehicle on a free port; yields (address, its output lines once it stopped)."""
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--listen", "127.0.0.1:0", "--lockstep", "--speed", "max",
                             *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 60.0)
    line = proc.stdout.readline() if ready else ""
    out: list[str] = [line]
    try:
        assert "listening on" in line, (line, proc.stderr.read() if proc.stderr else "")
        yield line.split("listening on ", 1)[1].split()[0], out
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rest, _ = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            rest, _ = proc.communicate()
        out.extend(rest.splitlines())


def fly_through(tmp_path: Path, *fault_args: str) -> tuple[dict[str, Any], list[str]]:
    """Fly ROUTE through the emulator's ``fault_args``; returns (summary, the emulator's output)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    mission_path = tmp_path / "route.yaml"
    mission_path.write_text(yaml.safe_dump(ROUTE), encoding="utf-8")
    with emulator(*fault_args) as (address, out):
        summary = fly(load_mission(mission_path), RunOptions(connect=address, lockstep=True, speed=None, run_dir=tmp_path / "run"))
    return summary, out


def injected(out: list[str], what: str) -> int:
    """A count from the emulator's closing ``sim-vehicle faults:`` line, e.g. ``outliers``."""
    line = next(l for l in out if l.startswith("sim-vehicle faults:"))
    match = re.search(rf"(\d+) {what}\b", line)
    assert match is not None, line
    return int(match.group(1))


def poses_sent(out: list[str]) -> int:
    """How many poses the emulator sent (its closing ``stopped at`` line)."""
    line = next(l for l in out if l.startswith("sim-vehicle stopped at"))
    match = re.search(r"(\d+) poses", line)
    assert match is not None, line
    return int(match.group(1))


def link_faults(out: list[str], direction: str, what: str) -> int:
    """A count from the emulator's ``link faults`` line: ``direction`` ``up`` or ``down``, ``what`` e.g. ``duplicated``."""
    line = next(l for l in out if l.startswith("sim-vehicle link faults"))
    part = line.split(f" {direction} ", 1)[1].split(";")[0]
    match = re.search(rf"{what} (\d+)", part)
    assert match is not None, line
    return int(match.group(1))


def landed_and_disarmed(out: list[str]) -> bool:
    return any(l.startswith("sim-vehicle final state: disarmed, on the ground") for l in out)


def assert_flown_within_bounds(summary: dict[str, Any], out: list[str]) -> None:
    assert summary["outcome"] == "COMPLETED", [e["event"] for e in summary["events"]]
    assert landed_and_disarmed(out)
    assert max(summary["position_error"]["average"]) < AVERAGE_BOUND_M
    assert max(summary["position_error"]["max"]) < MAX_BOUND_M


def events(summary: dict[str, Any]) -> list[str]:
    return [e["event"] for e in summary["events"]]


def test_that_a_fault_free_flight_counts_no_anomaly(tmp_path: Path) -> None:
    # Fixture / Test
    summary, out = fly_through(tmp_path)

    # Assert: every kind is in the summary, at zero, and the closing line says so
    assert_flown_within_bounds(summary, out)
    assert set(summary["anomalies"].values()) == {0}
    assert "anomalies: none" in events(summary)


def test_that_a_scheduled_dropout_is_coasted_through_and_counted(tmp_path: Path) -> None:
    # Fixture / Test: 0.2 s without poses in the middle of the route
    summary, out = fly_through(tmp_path, "--dropout", "3:0.2")

    # Assert: one coasting episode, flown within the bounds
    assert_flown_within_bounds(summary, out)
    assert injected(out, "dropped") == 20
    assert summary["anomalies"]["coasting_episodes"] == 1
    assert events(summary).count("pose dropout: coasting on prediction") == 1


def test_that_random_dropouts_are_coasted_through(tmp_path: Path) -> None:
    # Fixture / Test: bursts start at 2 % of the frames, 30 ms long on average
    summary, out = fly_through(tmp_path, "--dropout-probability", "0.02", "--dropout-mean", "0.03", "--seed", "5")

    # Assert: a burst of two frames or more is a coasting episode; at most one per burst
    assert_flown_within_bounds(summary, out)
    dropped = injected(out, "dropped")
    assert dropped > 0
    assert 1 <= summary["anomalies"]["coasting_episodes"] <= dropped


@needs("--mocap-outliers")
def test_that_mocap_outliers_are_rejected_one_for_one(tmp_path: Path) -> None:
    # Fixture / Test: 5 % of the frames 0.3 m off in a random direction
    summary, out = fly_through(tmp_path, "--mocap-outliers", "0.05:0.3", "--seed", "3")

    # Assert: every injected outlier rejected, none of the rest; their number within 4 sigma of
    # the binomial count over the frames the flight saw; flown within the bounds
    assert_flown_within_bounds(summary, out)
    rejected = summary["anomalies"]["outliers_rejected"]
    assert rejected == injected(out, "outliers")
    frames = poses_sent(out)
    assert abs(rejected - 0.05 * frames) < 4.0 * math.sqrt(frames * 0.05 * 0.95)
    assert summary["anomalies"]["relocks"] == 0


@needs("--mocap-freeze")
def test_that_a_short_freeze_of_the_tracker_is_coasted_through(tmp_path: Path) -> None:
    # Fixture / Test: the tracker repeats its last pose for 0.3 s (below the 0.5 s pose timeout)
    summary, out = fly_through(tmp_path, "--mocap-freeze", "3:0.3")

    # Assert: every repeat seen as frozen; one coasting episode; flown within the bounds
    assert_flown_within_bounds(summary, out)
    assert summary["anomalies"]["frozen_poses"] == injected(out, "frozen") == 30
    assert summary["anomalies"]["coasting_episodes"] == 1


@needs("--mocap-freeze")
def test_that_a_long_freeze_of_the_tracker_ends_in_the_pose_lost_failsafe(tmp_path: Path) -> None:
    # Fixture / Test: frozen for 2 s, longer than the 0.5 s pose timeout
    summary, out = fly_through(tmp_path, "--mocap-freeze", "3:2")

    # Assert: POSE_LOST, the autopilot's land mode landed and disarmed it
    assert summary["outcome"] == "POSE_LOST"
    assert landed_and_disarmed(out)
    assert summary["anomalies"]["frozen_poses"] > 0
    assert any(e.startswith("failsafe: no pose for") for e in events(summary))


@needs("--mocap-jump")
def test_that_a_jump_of_the_tracker_is_relocked_on_and_landed_from(tmp_path: Path) -> None:
    # Fixture / Test: from 3 s on, every pose 0.4 m east and 0.1 m up of the truth
    summary, out = fly_through(tmp_path, "--mocap-jump", "3:0.4,0,0.1")

    # Assert: 0.2 s of poses refused (20 frames), one re-lock on the jump, then a landing from
    # where the vehicle was, closed loop: landed and disarmed
    assert summary["outcome"] == "POSE_JUMPED"
    assert landed_and_disarmed(out)
    assert summary["anomalies"]["relocks"] == 1
    assert summary["anomalies"]["outliers_rejected"] == 20
    jumped = next(e for e in events(summary) if e.startswith("pose source jumped by"))
    assert "[0.39" in jumped or "[0.40" in jumped


@needs("--link-duplicate")
def test_that_duplicated_datagrams_change_nothing(tmp_path: Path) -> None:
    # Fixture: the same flight without faults
    clean, _ = fly_through(tmp_path / "clean", "--seed", "4")

    # Test: 20 % of the datagrams both ways delivered twice
    summary, out = fly_through(tmp_path / "dup", "--link-duplicate", "0.2", "--seed", "4")

    # Assert: each duplicated datagram that carried a pose gave one stale pose (the share of the
    # downlink's datagrams that carry one, within 5 sigma); the errors are the clean flight's
    assert_flown_within_bounds(summary, out)
    duplicated = link_faults(out, "down", "duplicated")
    share = poses_sent(out) / link_faults(out, "down", "offered")
    stale = summary["anomalies"]["stale_poses"]
    assert 0 < stale <= duplicated
    assert abs(stale - share * duplicated) < 5.0 * math.sqrt(duplicated * share * (1.0 - share))
    assert summary["position_error"] == clean["position_error"]


@needs("--link-reorder")
def test_that_reordered_datagrams_are_flown_on_their_timestamps(tmp_path: Path) -> None:
    # Fixture / Test: 20 % of the datagrams both ways held back behind the next one
    summary, out = fly_through(tmp_path, "--link-reorder", "0.2", "--seed", "4")

    # Assert: a pose overtaken by a newer one is stale, never fused; flown within the bounds
    assert_flown_within_bounds(summary, out)
    stale = summary["anomalies"]["stale_poses"]
    assert 0 < stale <= link_faults(out, "down", "reordered")


def _mocap_track(tlog: Path) -> list[tuple[float, float]]:
    """Horizontal ENU positions of every ATT_POS_MOCAP in a flight's tlog (the emulator's truth, 2 mm noise)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    track = []
    try:
        while (m := log.recv_match(type="ATT_POS_MOCAP")) is not None:
            track.append((m.y, m.x))  # NED -> ENU
    finally:
        log.close()
    return track


@needs("--estimate-freeze")
def test_that_a_frozen_autopilot_estimate_is_caught_within_a_second_and_failed_safe(tmp_path: Path) -> None:
    # Fixture: a 2 m leg flown on the autopilot's estimate, which stops moving horizontally 1.5 s
    # into the leg and for the rest of the flight (as PX4 SITL's EKF2 did for 6 s in a take-off turn)
    route = {"route": {"waypoints": [[0, 0, 1.0], [2.0, 0, 1.0]]}, "trajectory": {"segment_time_s": 4.0}, "hold_s": 1.0}
    mission_path = tmp_path / "leg.yaml"
    mission_path.write_text(yaml.safe_dump(route), encoding="utf-8")
    # Test
    with emulator("--estimate-freeze", "6:600") as (address, out):
        summary = fly(load_mission(mission_path), RunOptions(connect=address, lockstep=True, speed=None,
                                                             run_dir=tmp_path / "run", pose_source="autopilot"))
    # Assert: the pose is taken as lost within a second of the freeze, and the vehicle lands and disarms
    assert summary["outcome"] == "POSE_LOST", events(summary)
    caught = next(e for e in summary["events"] if "does not answer" in e["event"])
    assert 6.0 < caught["t_s"] < 7.0, caught
    assert landed_and_disarmed(out), out[-6:]
    assert injected(out, "estimates frozen") > 100
    # Where it went (the emulator's mocap, its truth): 10.8 m, where the stack chasing the frozen
    # pose at its tilt limit flew it 47 m in the same time, and on for as long as the freeze lasted.
    track = _mocap_track(tmp_path / "run" / "traffic.tlog")
    assert 2.0 < max(math.hypot(x, y) for x, y in track) < 15.0


def hover_on_the_estimate(tmp_path: Path, reset: str, *, hold_s: float) -> tuple[dict[str, Any], list[str]]:
    """Hover at 1 m on the autopilot's estimate (``hover.yaml``), which resets as ``--estimate-reset``
    ``reset`` says; returns (summary, the emulator's output)."""
    route = {"route": {"waypoints": [[0, 0, 1.0], [0, 0, 1.0]]}, "trajectory": {"segment_time_s": 3.0}, "hold_s": hold_s}
    mission_path = tmp_path / "hover.yaml"
    mission_path.write_text(yaml.safe_dump(route), encoding="utf-8")
    with emulator(f"--estimate-reset={reset}") as (address, out):
        summary = fly(load_mission(mission_path), RunOptions(connect=address, lockstep=True, speed=None,
                                                             run_dir=tmp_path / "run", pose_source="autopilot"))
    return summary, out


@needs("--estimate-reset")
def test_that_an_autopilot_estimate_reset_is_followed_at_once_and_landed_from(tmp_path: Path) -> None:
    # Fixture: a hover on the autopilot's estimate, which resets 0.5 m up at 8 s (PX4 SITL's EKF2
    # moved its height 0.56 m in one sample; read as motion, the jump made 3.4 m/s of climb and the
    # stack cut the thrust to nothing; followed and flown on, a 0.72 m one took the vehicle to the
    # floor while its estimate stayed in the air)
    import numpy as np

    from flight.offboard.result import SAMPLE_COLUMNS

    # Test
    summary, out = hover_on_the_estimate(tmp_path, "8:0,0,0.5", hold_s=6.0)
    # Assert: followed once, then a landing from where the vehicle was: landed and disarmed
    assert summary["outcome"] == "POSE_JUMPED", events(summary)
    assert landed_and_disarmed(out), out[-6:]
    assert "landing from where the vehicle is, closed loop on the moved pose" in events(summary)
    assert summary["anomalies"]["estimate_resets"] == 1
    reset = next(e for e in summary["events"] if e["event"].startswith("the autopilot's estimate reset by"))
    assert re.search(r"reset by \[0\.00\d, 0\.00\d, 0\.(49|50)\d\]", reset["event"]), reset
    # The loop read no climb the vehicle never made: the thrust stayed above a third of the weight
    # through the second after it (fused as a measurement: 0 N, and 2.9 m/s of climb read)
    samples = np.loadtxt(tmp_path / "run" / "samples.csv", delimiter=",", skiprows=1)
    col = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
    after = samples[(samples[:, col["t_s"]] >= reset["t_s"]) & (samples[:, col["t_s"]] < reset["t_s"] + 1.0)]
    weight = load_mission(tmp_path / "hover.yaml").vehicle.mass_kg * 9.81
    assert len(after) > 50 and after[:, col["thrust_n"]].min() > weight / 3, after[:, col["thrust_n"]].min()
    assert abs(after[:, col["vz_m_s"]]).max() < 1.0


@needs("--estimate-reset")
def test_that_a_small_autopilot_estimate_reset_in_the_air_is_followed_and_flown_on(tmp_path: Path) -> None:
    # Fixture: a 0.12 m reset in the hover (PX4 SITL's moved its height 0.1 m at touchdown)
    # Test
    summary, out = hover_on_the_estimate(tmp_path, "8:0.12,0,0", hold_s=6.0)
    # Assert: followed (not read as motion), and the mission flown to its end
    assert summary["outcome"] == "COMPLETED", events(summary)
    assert landed_and_disarmed(out), out[-6:]
    assert summary["anomalies"]["estimate_resets"] == 1


@needs("--estimate-reset")
@pytest.mark.parametrize("at_s", [0.5, 2.2])  # in PREFLIGHT, and in STREAM after it (arming at 2.5 s)
def test_that_an_autopilot_estimate_reset_on_the_floor_before_take_off_is_followed_and_the_mission_flown(
        tmp_path: Path, at_s: float) -> None:
    # Fixture: the estimate resets 0.6 m up before arming (PX4 SITL's EKF2 does half a second after
    # the stack connects)
    # Test
    summary, out = hover_on_the_estimate(tmp_path, f"{at_s}:0,0,0.6", hold_s=2.0)
    # Assert: followed, and the mission flown from the new frame to its end
    assert summary["outcome"] == "COMPLETED", events(summary)
    assert landed_and_disarmed(out), out[-6:]
    assert summary["anomalies"]["estimate_resets"] == 1
    reset = next(e for e in summary["events"] if e["event"].startswith("the autopilot's estimate reset by"))
    assert reset["t_s"] < next(e["t_s"] for e in summary["events"] if e["event"] == "phase ARM"), events(summary)
    assert max(summary["position_error"]["average"]) < 0.02


def test_that_commands_pinned_at_the_limit_while_the_pose_follows_too_slowly_end_the_mission(tmp_path: Path) -> None:
    # Fixture: a leg the nano cannot fly against a 1.6 N head wind (more than its 35 deg can hold
    # at 0.2 kg): the pose answers (it is pushed back), but falls ever further behind
    route = {"route": {"waypoints": [[0, 0, 1.0], [2.0, 0, 1.0]]}, "trajectory": {"segment_time_s": 4.0}, "hold_s": 1.0,
             "emulator": {"faults": {"vehicle": {"gusts": [[5.0, 60.0, -1.6, 0.0, 0.0]]}}}}
    mission_path = tmp_path / "wind.yaml"
    mission_path.write_text(yaml.safe_dump(route), encoding="utf-8")
    # Test
    summary = fly(load_mission(mission_path), RunOptions(lockstep=True, speed=None, run_dir=tmp_path / "run"))
    # Assert
    assert summary["outcome"] == "CANNOT_FOLLOW", events(summary)
    assert any("cannot follow" in e for e in events(summary))
    assert summary["anomalies"].get("unanswered_commands", 0) == 0
