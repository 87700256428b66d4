"""``kill -9`` of the offboard process mid-flight: the vehicle's failsafe lands it, and the run
directory is readable up to the last flush.

A real-time ``sim-vehicle`` runs as a process of its own (it survives the flight's death) with a
GCS link (``--gcs-to``) that a plain pymavlink reader watches; ``flight fly --connect`` flies the
seed's hover against it and is killed with SIGKILL in TRACK, half-way up the climb.  Then:

* the emulator's setpoint-loss failsafe (PX4's ``COM_OF_LOSS_T``) levels, descends, lands and
  disarms: its GCS link says disarmed and on the ground within a bound; its ArduPilot flavour,
  whose ``GUID_TIMEOUT`` only levels and holds, lands on the GCS failsafe the stack's SETUP pointed
  at it (``FS_GCS_ENABLE`` 5, ``MAV_GCS_SYSID`` 1) ``FS_GCS_TIMEOUT`` (5 s) after the last HEARTBEAT;
* ``flight report`` rebuilds the summary from ``samples.csv`` and ``events.jsonl``, marks the run
  INCOMPLETE, and its last tick is within a second of the kill;
* a power cut (kill -9 of both processes) loses at most the last second of the samples.

Real time by nature (two processes and a kill): the waits are bounded and the time of the kill is
taken from the file as it grows (its last row's flight time, plus the wall time since it was seen).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from flight.offboard.result import SAMPLE_COLUMNS, Phase
from tests.ground_station import Forwarded

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "missions" / "hover.yaml"
_T, _PHASE, _Z = SAMPLE_COLUMNS.index("t_s"), SAMPLE_COLUMNS.index("phase"), SAMPLE_COLUMNS.index("z_m")
_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_ON_GROUND = 1  # MAV_LANDED_STATE_ON_GROUND
_ARDUCOPTER_LAND = 9  # ArduCopter's custom_mode of LAND
_KILL_HEIGHT_M = 1.0  # in TRACK, half-way up the hover's climb to 1.9 m
_POLL_S = 0.02
_SEEN_LATE_S = 0.1
"""How much later than written a flush may be seen (the poll, a busy machine): the kill's time as
seen from the file is early by up to that, and an event's flush may have written rows up to the kill."""


@dataclass
class Emulator:
    """A standalone real-time ``sim-vehicle`` and its GCS link's reader."""

    proc: subprocess.Popen[str]
    address: str
    gcs: Forwarded

    def stop(self) -> list[str]:
        """SIGTERM (it prints its final state), then its output lines."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self.gcs.close()
        return out.splitlines()


@contextlib.contextmanager
def emulator(*args: str) -> Iterator[Emulator]:
    """``sim-vehicle --listen 127.0.0.1:0 --gcs-to`` a reader's port (and ``args``), in real time; always stopped."""
    gcs = Forwarded(system_id=1)
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--listen", "127.0.0.1:0",
                             "--gcs-to", f"127.0.0.1:{gcs.port}", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 60.0)
    line = proc.stdout.readline() if ready else ""
    em = Emulator(proc, line.split("listening on ", 1)[1].split()[0] if "listening on" in line else "", gcs)
    try:
        assert em.address, f"sim-vehicle did not start: {line!r}"
        yield em
    finally:
        em.stop()


@contextlib.contextmanager
def offboard(address: str, run_dir: Path, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """``flight fly missions/hover.yaml --connect udpout:ADDRESS`` in real time; killed if still running."""
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "flight", "fly", str(HOVER), "--connect", f"udpout:{address}",
                                 "--run-dir", str(run_dir)], stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def _last_rows(path: Path) -> list[list[float]]:
    """The last complete rows of a samples.csv being written (a last line without its newline is
    left out); only the file's tail is read."""
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - 16384))
            tail = f.read().decode("utf-8")
    except FileNotFoundError:
        return []
    lines = tail.split("\n")[1:-1]  # the first piece may be a partial line (or the header)
    return [[float(v) for v in line.split(",")] for line in lines if not line.startswith("t_s")]


@dataclass(frozen=True)
class Seen:
    """A flush seen in the file: its last row's flight time, and the wall time it was first seen."""

    t_s: float
    wall_s: float


def wait_for_track(samples: Path, proc: subprocess.Popen[bytes], log: Path, flushes: int = 1,
                   timeout_s: float = 90.0) -> list[Seen]:
    """Poll ``samples`` until a TRACK row at or above the kill height is in it, then for the next
    ``flushes`` flushes; returns them as seen."""
    deadline = time.monotonic() + timeout_s
    armed_for_kill = False
    last_t = -math.inf
    seen: list[Seen] = []
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"flight fly ended early ({proc.returncode}):\n{log.read_text()[-2000:]}"
        rows = _last_rows(samples)
        if rows and rows[-1][_T] > last_t:
            last_t = rows[-1][_T]
            if armed_for_kill:
                seen.append(Seen(last_t, time.monotonic()))
                if len(seen) == flushes:
                    return seen
            armed_for_kill = armed_for_kill or any(r[_PHASE] == Phase.TRACK and r[_Z] >= _KILL_HEIGHT_M for r in rows)
        time.sleep(_POLL_S)
    pytest.fail(f"no TRACK row at z >= {_KILL_HEIGHT_M} m and {flushes} flushes after it in {samples} "
                f"within {timeout_s:g} s:\n{log.read_text()[-2000:]}")


def kill_just_before_the_next_flush(proc: subprocess.Popen[bytes], seen: Seen, *others: subprocess.Popen[str]) -> float:
    """SIGKILL, 0.45 s of flight after a flush (the worst moment: the next one is due at 0.5 s);
    returns the flight time of the kill as seen from the file."""
    time.sleep(max(0.0, seen.wall_s + 0.45 - time.monotonic()))
    for p in (proc, *others):
        p.send_signal(signal.SIGKILL)
    killed_wall = time.monotonic()
    proc.wait(timeout=10)
    for p in others:
        p.wait(timeout=10)
    # The emulator runs at speed 1, and the flight's clock is the vehicle's.
    return seen.t_s + (killed_wall - seen.wall_s)


def _report(run_dir: Path, *options: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "flight", "report", str(run_dir), *options], check=False,
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.parametrize("flavour, failsafe", [("px4", "failsafe: offboard setpoints lost"),
                                               ("ardupilot", "failsafe: GCS lost for FS_GCS_TIMEOUT")])
def test_that_a_killed_offboard_process_leaves_the_emulator_landing_and_a_readable_run(tmp_path: Path, flavour: str,
                                                                                        failsafe: str) -> None:
    # Fixture
    run_dir = tmp_path / "run"
    with emulator("--autopilot", flavour) as em:
        with offboard(em.address, run_dir, tmp_path / "flight.log") as proc:
            seen = wait_for_track(run_dir / "samples.csv", proc, tmp_path / "flight.log")
            # Test
            killed_t_s = kill_just_before_the_next_flush(proc, seen[-1])
            assert proc.returncode == -signal.SIGKILL
            since_kill = len(em.gcs.states)
        # Assert: the emulator's failsafe lands and disarms it (its GCS link says so).
        deadline = time.monotonic() + 30.0
        landed = disarmed = False
        while time.monotonic() < deadline and not (landed and disarmed):
            after = em.gcs.states[since_kill:]
            disarmed = any(kind == "HEARTBEAT" and not msg.base_mode & _ARMED for kind, msg in after)
            landed = any(kind == "EXTENDED_SYS_STATE" and msg.landed_state == _ON_GROUND for kind, msg in after)
            # ArduPilot's GCS link streams only HEARTBEAT unasked; its LAND disarms on touchdown only.
            landed = landed or (flavour == "ardupilot" and any(
                kind == "HEARTBEAT" and not msg.base_mode & _ARMED and msg.custom_mode == _ARDUCOPTER_LAND
                for kind, msg in after))
            time.sleep(0.1)
        lines = em.stop()
    assert landed and disarmed, f"within 30 s of the kill: landed {landed}, disarmed {disarmed}\n" + "\n".join(lines[-20:])
    final = next(line for line in lines if line.startswith("sim-vehicle final state"))
    assert final.startswith("sim-vehicle final state: disarmed, on the ground"), final
    assert float(final.split("max z=")[1].split()[0].rstrip("m")) >= _KILL_HEIGHT_M  # it was in the air
    assert any(failsafe in line for line in lines)
    assert not (run_dir / "summary.json").exists()
    # The run directory reports, marked incomplete.
    table = _report(run_dir)
    assert table.returncode == 0, table.stderr
    assert "hover (INCOMPLETE)" in table.stdout and "INCOMPLETE: the offboard process ended" in table.stdout
    as_json = _report(run_dir, "--json")
    assert as_json.returncode == 0, as_json.stderr
    report = json.loads(as_json.stdout)[0]
    assert report["complete"] is False and report["outcome"] == "INCOMPLETE"
    numbers = [v for key in ("position_error", "velocity_error") for stat in report[key].values() for v in stat]
    assert numbers and all(math.isfinite(v) for v in numbers)
    assert report["samples"] > 0
    assert -_SEEN_LATE_S <= killed_t_s - report["last_tick_s"] <= 1.0, (killed_t_s, report["last_tick_s"])


def test_that_a_power_cut_loses_at_most_the_last_second_of_samples(tmp_path: Path) -> None:
    # Fixture
    run_dir = tmp_path / "run"
    with emulator() as em, offboard(em.address, run_dir, tmp_path / "flight.log") as proc:
        seen = wait_for_track(run_dir / "samples.csv", proc, tmp_path / "flight.log", flushes=6)
        # Test: both processes at once.
        killed_t_s = kill_just_before_the_next_flush(proc, seen[-1], em.proc)
    # Assert: the file grew at least every 0.5 s of flight (give or take a tick and a late poll),
    # and the cut lost less than a second.
    gaps = [b.t_s - a.t_s for a, b in itertools.pairwise(seen)]
    assert max(gaps) <= 0.5 + _SEEN_LATE_S, gaps
    rows = _last_rows(run_dir / "samples.csv")
    assert rows, "no samples survived"
    lost_s = killed_t_s - rows[-1][_T]
    assert -_SEEN_LATE_S <= lost_s <= 1.0, (killed_t_s, rows[-1][_T])
    events = (run_dir / "events.jsonl").read_text(encoding="utf-8").splitlines()
    assert any(json.loads(e)["event"] == "phase TRACK" for e in events)
    report = _report(run_dir, "--json")
    assert report.returncode == 0, report.stderr
    assert json.loads(report.stdout)[0]["last_tick_s"] == rows[-1][_T]
