"""The ``flight`` and ``sim-vehicle`` commands as a user runs them (subprocesses, real UDP)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"


def _run(*args: str, cwd: Path | None = None, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "flight", *args], check=False, capture_output=True, text=True,
                          timeout=timeout, cwd=cwd or ROOT)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_that_a_bad_mission_exits_2_naming_file_and_field_before_anything_starts(tmp_path: Path) -> None:
    # Fixture: a typo in a key.
    mission = tmp_path / "typo.yaml"
    mission.write_text("route:\n  waypoints: [[0, 0, 1], [1, 0, 1]]\ntrajectory:\n  speeed_m_s: 0.5\n")
    run_dir = tmp_path / "run"
    # Test
    result = _run("fly", str(mission), "--speed", "max", "--run-dir", str(run_dir))
    # Assert
    assert result.returncode == 2
    assert str(mission) in result.stderr and "trajectory.speeed_m_s" in result.stderr and "Fix:" in result.stderr
    assert "Traceback" not in result.stderr
    assert not run_dir.exists()  # nothing flew, no emulator, no run directory


def test_that_an_infeasible_mission_exits_2_before_arming(tmp_path: Path) -> None:
    # Fixture
    mission = tmp_path / "fast.yaml"
    mission.write_text("route:\n  waypoints: [[0, 0, 1], [2.5, 0, 1]]\ntrajectory:\n  segment_time_s: 0.4\n")
    # Test
    result = _run("fly", str(mission), "--speed", "max", "--run-dir", str(tmp_path / "run"))
    # Assert
    assert result.returncode == 2
    assert "infeasible" in result.stderr and "time_scaling: auto" in result.stderr


def test_that_an_address_with_nothing_behind_it_times_out_cleanly(tmp_path: Path) -> None:
    # Fixture
    port = _free_udp_port()
    # Test
    result = _run("fly", str(MISSIONS / "hover.yaml"), "--connect", f"udpout:127.0.0.1:{port}",
                  "--connect-timeout", "1", "--run-dir", str(tmp_path / "run"))
    # Assert
    assert result.returncode == 3
    assert f"127.0.0.1:{port}" in result.stderr and "heartbeat" in result.stderr.lower()
    assert "Traceback" not in result.stderr


def test_that_fly_prints_the_tables_and_the_run_directory_last(tmp_path: Path) -> None:
    # Fixture
    run_dir = tmp_path / "run"
    # Test
    result = _run("fly", str(MISSIONS / "go2waypoint.yaml"), "--speed", "max", "--run-dir", str(run_dir))
    # Assert
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[-1] == str(run_dir)
    assert "TABLE I: Position Errors." in result.stdout and "TABLE II: Velocity Errors." in result.stdout
    for name in ("mission.yaml", "plan.json", "samples.csv", "traffic.tlog", "summary.json"):
        assert (run_dir / name).is_file(), name
    # The report of that run repeats its numbers.
    report = _run("report", str(run_dir), "--json")
    assert report.returncode == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert json.loads(report.stdout)[0]["position_error"] == summary["position_error"]


@pytest.fixture(scope="module")
def flown_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One go2waypoint run directory, flown in lockstep by the CLI (the tests below copy it)."""
    run_dir = tmp_path_factory.mktemp("flown") / "run"
    result = _run("fly", str(MISSIONS / "go2waypoint.yaml"), "--speed", "max", "--run-dir", str(run_dir))
    assert result.returncode == 0, result.stderr
    return run_dir


def _copy_run(run_dir: Path, target: Path) -> Path:
    target.mkdir()
    for name in ("mission.yaml", "plan.json", "samples.csv", "events.jsonl"):
        (target / name).write_bytes((run_dir / name).read_bytes())
    return target


def test_that_a_run_without_its_summary_is_rebuilt_from_its_samples_and_marked_incomplete(flown_run: Path, tmp_path: Path) -> None:
    # Fixture: the run directory as a kill -9 before the summary leaves it.
    summary = json.loads((flown_run / "summary.json").read_text())
    run_dir = _copy_run(flown_run, tmp_path / "killed")
    # Test
    table = _run("report", str(run_dir))
    report = _run("report", str(run_dir), "--json")
    # Assert: the same Tables I-II numbers as the written summary, marked incomplete.
    assert table.returncode == 0, table.stderr
    assert "go2waypoint (INCOMPLETE)" in table.stdout
    assert f"INCOMPLETE: the offboard process ended without writing its summary; last tick at t = {summary['last_tick_s']:.3f} s" in table.stdout
    assert report.returncode == 0, report.stderr
    rebuilt = json.loads(report.stdout)[0]
    assert rebuilt["complete"] is False and rebuilt["outcome"] == "INCOMPLETE"
    for key in ("position_error", "velocity_error"):  # to the samples' 9 significant digits
        for stat, values in summary[key].items():
            assert rebuilt[key][stat] == pytest.approx(values, rel=1e-6, abs=1e-9), (key, stat)
    assert rebuilt["last_tick_s"] == pytest.approx(summary["last_tick_s"], rel=1e-9) and rebuilt["samples"] == summary["samples"]
    # The finished run reports as complete.
    finished = json.loads(_run("report", str(flown_run), "--json").stdout)[0]
    assert finished["complete"] is True and finished["outcome"] == "COMPLETED"


def test_that_a_last_line_cut_short_is_dropped_not_an_error(flown_run: Path, tmp_path: Path) -> None:
    # Fixture: a power cut in the middle of writing a row and an event.
    run_dir = _copy_run(flown_run, tmp_path / "cut")
    samples = (run_dir / "samples.csv").read_bytes()
    rows = samples.count(b"\n") - 1
    (run_dir / "samples.csv").write_bytes(samples + samples.splitlines(keepends=True)[-1][:17])
    events = (run_dir / "events.jsonl").read_bytes()
    (run_dir / "events.jsonl").write_bytes(events + b'{"t_s": 12.5, "eve')
    # Test
    report = _run("report", str(run_dir), "--json")
    # Assert
    assert report.returncode == 0, report.stderr
    assert json.loads(report.stdout)[0]["samples"] == rows


def test_that_a_broken_line_inside_the_samples_exits_2_naming_file_and_line(flown_run: Path, tmp_path: Path) -> None:
    # Fixture
    run_dir = _copy_run(flown_run, tmp_path / "broken")
    lines = (run_dir / "samples.csv").read_text().splitlines(keepends=True)
    lines[5] = "1,2,oops\n"
    (run_dir / "samples.csv").write_text("".join(lines))
    # Test
    report = _run("report", str(run_dir))
    # Assert
    assert report.returncode == 2
    assert str(run_dir / "samples.csv") in report.stderr and "line 6" in report.stderr and "Fix:" in report.stderr
    assert "Traceback" not in report.stderr


def test_that_report_on_a_folder_that_is_no_run_exits_2(tmp_path: Path) -> None:
    # Test
    report = _run("report", str(tmp_path))
    # Assert
    assert report.returncode == 2
    assert "samples.csv" in report.stderr and "summary.json" in report.stderr and "Traceback" not in report.stderr


def test_that_the_default_run_directory_is_a_new_folder_under_logs(tmp_path: Path) -> None:
    # Test: run from an empty folder, so logs/ is created there.
    result = _run("fly", str(MISSIONS / "go2waypoint.yaml"), "--speed", "max", cwd=tmp_path)
    # Assert
    assert result.returncode == 0, result.stderr
    run_dir = Path(result.stdout.strip().splitlines()[-1])
    assert run_dir.parent == Path("logs") and (tmp_path / run_dir / "summary.json").is_file()


def test_that_plan_json_has_the_documented_fields_and_samples(tmp_path: Path) -> None:
    # Test
    result = _run("plan", str(MISSIONS / "maze_astar.yaml"), "--json", "--samples", "7")
    # Assert
    assert result.returncode == 0, result.stderr
    doc = json.loads(result.stdout)
    for key in ("cost_m", "path", "waypoints", "nodes_expanded", "planning_time_s", "trajectory_duration_s",
                "knots_s", "peak_speed_m_s", "peak_acceleration_m_s2", "peak_thrust_ratio", "peak_tilt_deg"):
        assert key in doc, key
    assert doc["nodes_expanded"] > 0 and doc["cost_m"] > 4.8  # at least the straight line
    assert len(doc["samples"]["t"]) == 7
    for key in ("position", "velocity", "acceleration", "jerk", "snap"):
        assert len(doc["samples"][key]) == 7 and len(doc["samples"][key][0]) == 3


def test_that_plan_works_on_a_map_without_a_mission_and_both_planners_agree() -> None:
    # Test
    costs = []
    for planner in ("astar", "dijkstra"):
        result = _run("plan", "--world", str(MISSIONS / "worlds" / "maze.yaml"), "--start", "-2.4,-2.4,1.0",
                      "--goal", "2.4,-2.4,1.0", "--planner", planner, "--json")
        assert result.returncode == 0, result.stderr
        costs.append(json.loads(result.stdout)["cost_m"])
    # Assert
    assert costs[0] == pytest.approx(costs[1], rel=1e-9)


def test_that_an_unreachable_goal_exits_2_saying_why(tmp_path: Path) -> None:
    # Fixture: a goal sealed in a box.
    world = tmp_path / "sealed.yaml"
    world.write_text(
        "bounds_m: [0, 4, 0, 4, 0, 2]\nblocks:\n"
        "  - extents_m: [2.5, 3.5, 2.5, 2.6, 0, 2]\n  - extents_m: [2.5, 3.5, 3.4, 3.5, 0, 2]\n"
        "  - extents_m: [2.5, 2.6, 2.5, 3.5, 0, 2]\n  - extents_m: [3.4, 3.5, 2.5, 3.5, 0, 2]\n"
    )
    # Test
    result = _run("plan", "--world", str(world), "--start", "0.5,0.5,1", "--goal", "3.0,3.0,1", "--margin", "0.1")
    # Assert
    assert result.returncode == 2
    assert "goal" in result.stderr.lower() and "reach" in result.stderr.lower()


def test_that_ctrl_c_in_flight_lands_and_disarms(tmp_path: Path) -> None:
    # Fixture: a long hold, so the interrupt arrives in flight whatever the machine's speed.
    mission = tmp_path / "long.yaml"
    mission.write_text("route:\n  waypoints: [[0, 0, 0.8], [0.2, 0, 0.8]]\ntrajectory:\n  segment_time_s: 1.0\nhold_s: 600\n")
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "flight", "fly", str(mission), "--speed", "max", "--run-dir", str(run_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stderr is not None
    # Test: wait for the HOLD phase line (event-driven, no sleep), then interrupt.
    for line in proc.stderr:
        if "HOLD" in line:
            break
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    # Assert
    assert proc.returncode == 1, err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "INTERRUPTED"
    events = [e["event"] for e in summary["events"]]
    assert "interrupt: landing from the current position" in events
    assert events.index("landed") < events.index("disarmed")
    assert summary["duration_s"] < 600


def test_that_sim_vehicle_help_documents_every_option() -> None:
    # Test
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--help"], check=False, capture_output=True, text=True, timeout=60)
    # Assert
    assert result.returncode == 0
    for option in ("--listen", "--vehicle", "--mass", "--lockstep", "--speed", "--physics-rate", "--mocap-rate",
                   "--mocap-noise", "--mocap-latency", "--dropout", "--dropout-probability", "--seed", "--setpoint-timeout",
                   "--busy-poll"):
        assert option in result.stdout, option


@pytest.mark.parametrize("value", ["-0.001", "2", "nan"])
def test_that_sim_vehicle_refuses_a_bad_busy_poll_budget(value: str) -> None:
    # Test
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--listen", "127.0.0.1:0", "--lockstep", "--busy-poll", value],
                            check=False, capture_output=True, text=True, timeout=60)
    # Assert: a clear error before anything listens
    assert result.returncode == 2
    assert "--busy-poll" in result.stderr and "between 0 and 1 s" in result.stderr
    assert "Traceback" not in result.stderr
