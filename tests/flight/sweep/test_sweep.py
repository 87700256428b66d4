"""``flight sweep``: the spec, the design, the local pool against the serial reference, resume, limits.

Every flight is a real lockstep flight against the bundled emulator over
loopback UDP: a hover to 0.5 m with a short hold (1-2 s of wall time each).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from flight.cli import main
from flight.errors import ConfigError
from flight.sweep.executors import LocalPool, SerialExecutor
from flight.sweep.job import FlightJob, run_job
from flight.sweep.results import read_rows
from flight.sweep.spec import design, load_spec
from flight.sweep.sweep import run_sweep
from tests.flight.sweep.short_mission import SHORT_HOVER, short_hover_job

SPEC = """\
name: tiny
missions: [short_hover.yaml]
grid:
  controller.gains.kp[2]: [6.0, 11.0]
seeds: [0, 1]
limits: {flight_wall_s: 60}
"""

FLIGHT = Path(sys.executable).with_name("flight")


def _write(folder: Path, spec: str = SPEC, mission: dict[str, Any] | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "short_hover.yaml").write_text(yaml.safe_dump(mission or SHORT_HOVER), encoding="utf-8")
    path = folder / "spec.yaml"
    path.write_text(spec, encoding="utf-8")
    return path


def _comparable(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Rows by key, without what depends on the machine (wall time)."""
    return {r["key"]: {c: v for c, v in r.items() if c != "wall_time_s"} for r in rows}


def _sessions() -> dict[int, int]:
    """pid -> session id of every process on the machine."""
    out = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            out[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[3])
    return out


class _SharedCoreSerial(SerialExecutor):
    """The serial reference with both processes of a flight on one core: on a machine busy with
    other work, two busy-polling processes wait for cores; the rows are the same either way."""

    def run(self, jobs: Iterable[FlightJob]) -> Iterator[dict[str, Any]]:
        return super().run(dataclasses.replace(j, handoff="shared-core") for j in jobs)


@pytest.fixture(scope="module")
def serial_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny sweep flown one flight at a time in this process: the reference."""
    root = tmp_path_factory.mktemp("serial")
    spec = load_spec(_write(root))
    outcome = run_sweep(spec, root / "out", _SharedCoreSerial, stream=io.StringIO())
    assert outcome.failed == 0 and outcome.total == 4
    return root / "out"


# --- the spec ---------------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "field", "fix"), [
    ("name: x\nmissions: [short_hover.yaml]\nbogus: 1\n", "bogus", "use one of: name, description, missions"),
    ("name: x\nmissions: [nowhere.yaml]\n", "missions[0]", "relative to the spec file"),
    ("name: x\nmissions: [short_hover.yaml]\nseeds: {count: 0}\n", "seeds.count", "seeds: {count: 5"),
    ("name: x\nmissions: [short_hover.yaml]\ngrid: {hold_s: 3}\n", "grid.hold_s", "[a, b, c]"),
    ("name: x\nmissions: [short_hover.yaml]\nrandom: {samples: 2, params: {hold_s: {normal: [0, 1]}}}\n",
     "random.params.hold_s", "uniform"),
    ("name: x\nmissions: [short_hover.yaml]\nrandom: {samples: 2, params: {hold_s: {uniform: [3, 1]}}}\n",
     "random.params.hold_s.uniform", "[1, 10]"),
    ("name: x\nmissions: [short_hover.yaml]\ncontrollers: [fast]\n", "controllers[0]", "seed_hardware"),
    ("name: x\nmissions: [short_hover.yaml]\nlimits: {flight_wall_s: -1}\n", "limits.flight_wall_s", "120"),
    ("name: x\nmissions: [short_hover.yaml]\nlimits: {wall: 1}\n", "limits.wall", "flight_wall_s"),
    # A design point that makes an invalid mission: refused before anything flies.
    ("name: x\nmissions: [short_hover.yaml]\ngrid: {hold_s: [1.0, -2.0]}\n", "hold_s", "change the sweep's values"),
    ("name: x\nmissions: [short_hover.yaml]\ncontrollers: [{kind: pd, integral: {ki: [0, 0, 1]}}]\n",
     "controller.integral", "geometric"),
])
def test_that_a_bad_spec_names_the_file_the_field_and_the_fix(tmp_path: Path, text: str, field: str, fix: str) -> None:
    # Fixture
    path = _write(tmp_path, text)
    # Test
    with pytest.raises(ConfigError) as caught:
        load_spec(path)
    # Assert
    assert str(path) in caught.value.source
    assert caught.value.field == field
    assert fix in caught.value.fix


def test_that_the_cli_refuses_a_bad_spec_with_status_2_and_writes_nothing(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    # Fixture
    path = _write(tmp_path, SPEC + "grid: {}\nextra: 1\n")
    # Test
    status = main(["sweep", str(path), "--out", str(tmp_path / "out")])
    # Assert
    assert status == 2
    assert "extra: unknown key" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_that_the_design_crosses_grid_random_and_seeds_with_stable_keys(tmp_path: Path) -> None:
    # Fixture
    spec_text = """\
name: d
missions: [short_hover.yaml]
controllers: [vehicle, {kind: geometric, gains: seed_simulation}]
grid: {emulator.mocap.latency_s: [0.0, 0.01, 0.02]}
random:
  samples: 4
  seed: 3
  params:
    controller.gains.kp[0]: {uniform: [8, 16]}
    emulator.mocap.position_noise_m: {log_uniform: [0.0005, 0.005]}
    hold_s: {choice: [0.5, 1.0]}
    emulator.physics_rate_hz: {int: [900, 1100]}
seeds: {count: 3, start: 10}
"""
    path = _write(tmp_path, spec_text)
    # Test
    first = design(load_spec(path), tmp_path / "runs")
    again = design(load_spec(path), tmp_path / "runs")
    # Assert
    assert len(first) == 2 * 3 * 4 * 3
    assert [j.key for j in first] == [j.key for j in again]
    assert [j.mission for j in first] == [j.mission for j in again]
    assert len({j.key for j in first}) == len(first)
    assert {j.params["emulator.seed"] for j in first} == {10, 11, 12}
    kp = [j.mission["controller"]["gains"]["kp"][0] for j in first]
    assert all(8 <= k <= 16 for k in kp) and len(set(kp)) == 4
    assert all(900 <= j.mission["emulator"]["physics_rate_hz"] <= 1100 for j in first)
    assert first[0].key == "p0000-short_hover-s10" and first[-1].key == "p0023-short_hover-s12"


# --- the executors ----------------------------------------------------------------------------

def test_that_two_workers_give_the_serial_rows_and_byte_identical_samples(serial_sweep: Path, tmp_path: Path) -> None:
    # Fixture
    spec = load_spec(serial_sweep.parent / "spec.yaml")
    # Test
    outcome = run_sweep(spec, tmp_path / "out", lambda: LocalPool(2), stream=io.StringIO())
    # Assert
    assert outcome.total == 4 and outcome.failed == 0
    serial, pooled = read_rows(serial_sweep / "results.csv"), read_rows(tmp_path / "out" / "results.csv")
    assert _comparable(pooled) == _comparable(serial)
    for key in _comparable(serial):
        a = (serial_sweep / "runs" / key / "samples.csv").read_bytes()
        assert a == (tmp_path / "out" / "runs" / key / "samples.csv").read_bytes()
    assert (tmp_path / "out" / "summary.txt").read_text() == (serial_sweep / "summary.txt").read_text()
    assert (tmp_path / "out" / "plots" / "error_vs_controller.gains.kp_2.png").stat().st_size > 10_000




def _signal_worker_once_flying(samples: Path, signum: int, sent: list[int]) -> None:
    """Send ``signum`` to this process's pool worker once its flight has written samples."""
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if samples.exists() and len(samples.read_text().splitlines()) > 10:
            break
        time.sleep(0.02)
    me = os.getpid()
    for pid, sid in _sessions().items():
        try:
            ppid = int((Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except OSError:
            continue
        if ppid == me and sid == pid:  # a child leading its own session: the worker
            members = sum(1 for s in _sessions().values() if s == pid)
            os.kill(pid, signum)
            sent += [pid, members]


def test_that_invalid_timed_out_crashed_and_hung_flights_are_rows_and_the_sweep_goes_on(tmp_path: Path) -> None:
    # Fixture: a trajectory too fast for the vehicle (found at planning); a limit far
    # below what the flight needs (the worker's own SIGALRM ends it); a worker killed
    # mid-flight; a worker frozen mid-flight (SIGSTOP: only the pool's kill ends it);
    # good flights between.
    jobs = [short_hover_job(tmp_path, "invalid", **{"trajectory.segment_time_s": 0.2, "route.waypoints[1][2]": 1.9}),
            short_hover_job(tmp_path, "slow", wall_limit_s=0.5), short_hover_job(tmp_path, "good"),
            short_hover_job(tmp_path, "killed", hold_s=30.0), short_hover_job(tmp_path, "hung", wall_limit_s=5.0, hold_s=30.0),
            short_hover_job(tmp_path, "after")]
    killed: list[int] = []
    stopped: list[int] = []

    def saboteur() -> None:
        _signal_worker_once_flying(tmp_path / "runs" / "killed" / "samples.csv", signal.SIGKILL, killed)
        _signal_worker_once_flying(tmp_path / "runs" / "hung" / "samples.csv", signal.SIGSTOP, stopped)

    thread = threading.Thread(target=saboteur)
    # Test
    with LocalPool(1, grace_s=0.5) as pool:
        thread.start()
        rows = {r["key"]: r for r in pool.run(jobs)}
        thread.join()
        # Assert
        assert rows["invalid"]["status"] == "invalid" and "infeasible" in rows["invalid"]["reason"]
        assert rows["slow"]["status"] == "timeout" and "wall-clock limit of 0.5 s" in rows["slow"]["reason"]
        assert rows["good"]["status"] == rows["after"]["status"] == "completed"
        assert len(killed) == len(stopped) == 2 and killed[0] != stopped[0]
        # The worker and this flight's emulator: nothing left over from the flight that timed out.
        assert killed[1] == 2
        assert rows["killed"]["status"] == "error"
        assert rows["killed"]["reason"] == f"worker {killed[0]} died mid-flight (killed by signal 9)"
        hung = rows["hung"]
        assert hung["status"] == "timeout" and f"worker {stopped[0]} and its emulator" in hung["reason"]
        assert 5.5 <= hung["wall_time_s"] < 9.0
        sessions = set(_sessions().values())
        assert killed[0] not in sessions and stopped[0] not in sessions, "a process of a killed worker's session survived"


# --- the command: interrupt, resume, exit status ----------------------------------------------

def _rows_in(path: Path) -> int:
    return max(0, len(path.read_text().splitlines()) - 1) if path.exists() else 0


def test_that_an_interrupted_sweep_resumes_to_the_uninterrupted_table(serial_sweep: Path, tmp_path: Path) -> None:
    # Fixture
    spec = _write(tmp_path)
    out = tmp_path / "out"
    # Started with SIGINT ignored (kept through exec), as a background job or nohup starts it:
    # Ctrl-C must still count
    ignoring = "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); os.execv(sys.argv[1], sys.argv[1:])"
    command = [sys.executable, "-c", ignoring, str(FLIGHT), "sweep", str(spec), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60.0
    while _rows_in(out / "results.csv") < 1 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    # Test
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    before = read_rows(out / "results.csv")
    stamps = {r["key"]: (out / "runs" / r["key"] / "summary.json").stat().st_mtime_ns for r in before}
    resumed = subprocess.run([str(FLIGHT), "sweep", str(spec), "--resume", str(out)], capture_output=True, text=True,
                             timeout=120, check=False)
    # Assert
    assert proc.returncode == 1
    assert "resume with: flight sweep" in err
    assert 1 <= len(before) < 4
    assert resumed.returncode == 0, resumed.stderr
    after = read_rows(out / "results.csv")
    assert len(after) == 4 and len({r["key"] for r in after}) == 4, "a flight flew twice"
    assert _comparable(after) == _comparable(read_rows(serial_sweep / "results.csv"))
    assert all((out / "runs" / k / "summary.json").stat().st_mtime_ns == t for k, t in stamps.items())
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(r["key"] for r in after)


def test_that_resuming_with_another_spec_is_refused(serial_sweep: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    # Fixture
    other = _write(tmp_path, SPEC.replace("[0, 1]", "[0, 1, 2]"))
    # Test
    status = main(["sweep", str(other), "--resume", str(serial_sweep)])
    # Assert
    assert status == 2
    err = capsys.readouterr().err
    assert "differs from the one" in err and str(serial_sweep / "spec.yaml") in err


def test_that_a_sweep_with_a_failed_flight_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Fixture: the second design point's trajectory is too fast for the vehicle (planning finds it)
    spec = _write(tmp_path, "name: f\nmissions: [short_hover.yaml]\n"
                            "grid: {trajectory.segment_time_s: [1.0, 0.15]}\nlimits: {flight_wall_s: 60}\n")
    # Test
    status = main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "1"])
    # Assert
    assert status == 1
    rows = {r["key"]: r for r in read_rows(tmp_path / "out" / "results.csv")}
    assert rows["p0000-short_hover"]["status"] == "completed"
    assert rows["p0001-short_hover"]["status"] == "invalid"
    assert "0/0/1" in capsys.readouterr().out


def test_that_the_fly_section_flies_the_emulators_flavour_on_its_estimate(tmp_path: Path) -> None:
    # Fixture: the tiny spec, flown as ArduCopter with the autopilot's estimate as pose
    path = _write(tmp_path, SPEC.replace("seeds: [0, 1]", "seeds: [0]") + "fly: {autopilot: ardupilot, pose_source: autopilot}\n")
    spec = load_spec(path)
    jobs = design(spec, tmp_path / "runs")
    assert {(j.fly.autopilot, j.fly.pose_source) for j in jobs} == {("ardupilot", "autopilot")}
    # Test
    row = run_job(jobs[0])
    # Assert: it flew, on ArduCopter's conventions, from LOCAL_POSITION_NED
    assert row["status"] == "completed", row
    summary = json.loads((Path(jobs[0].run_dir) / "summary.json").read_text(encoding="utf-8"))
    events = " ".join(str(e["event"]) for e in summary["events"])
    assert "(ardupilot)" in events and "LOCAL_POSITION_NED" in events


@pytest.mark.parametrize(("fly", "field"), [
    ("{autopilot: betaflight}", "fly.autopilot"),
    ("{pose: autopilot}", "fly.pose"),
    ("[px4]", "fly"),
])
def test_that_a_bad_fly_section_is_refused_naming_its_field(tmp_path: Path, fly: str, field: str) -> None:
    path = _write(tmp_path, SPEC + f"fly: {fly}\n")
    with pytest.raises(ConfigError) as caught:
        load_spec(path)
    assert caught.value.field == field and caught.value.fix
