"""The Ray executor on a Ray cluster this test starts: loopback only, one node with 2 CPUs.

Every flight is a real lockstep flight against the bundled emulator over
loopback UDP (a hover to 0.5 m with a 1 s hold), flown once through
:class:`SerialExecutor` in this process and once as Ray tasks, whose run
directories come back to this process as bytes.  Where ray is not installed
the tests skip, saying why; with ``CI=true`` they fail instead, so CI cannot
pass by skipping them (the ``test`` extra installs ray).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from flight.errors import ConfigError
from flight.sweep.executors import SerialExecutor
from flight.sweep.job import RESULT_COLUMNS, FlightJob
from tests.flight.sweep.ray_cluster import LocalCluster, start_local_cluster
from tests.flight.sweep.short_mission import short_hover_job

# Under pytest-xdist the module's tests share one worker, and so one cluster.
pytestmark = pytest.mark.xdist_group("ray")


def _ray_or_skip() -> None:
    try:
        import ray  # noqa: F401
    except ImportError as exc:
        if os.environ.get("CI", "") == "true":
            pytest.fail(f"the Ray executor's tests cannot run in CI: ray is not installed ({exc}); "
                        "the test extra installs it (pip install '.[test]')", pytrace=False)
        pytest.skip("ray is not installed: pip install '.[cluster]' (see tests/flight/sweep/test_ray_executor.py)")


@pytest.fixture(scope="module")
def cluster() -> Iterator[LocalCluster]:
    """A fresh loopback head with 2 CPUs; this process joins it as the driver."""
    _ray_or_skip()
    from ray._private import ray_constants

    # A short folder: Ray's Unix sockets live under it, at most 107 bytes a path, and a pytest-xdist
    # worker's basetemp (.../popen-gw1/) made them longer than that.
    folder = Path(tempfile.mkdtemp(prefix="ray-"))
    running = start_local_cluster(folder, cpus=2)
    with pytest.MonkeyPatch.context() as mp:
        for name, value in running.env.items():
            mp.setenv(name, value)
        # What the loopback switch does in a process that read it at import: the
        # driver takes 127.0.0.1 as its own address, not the machine's outward one.
        mp.setattr(ray_constants, "ENABLE_RAY_CLUSTER", False)
        try:
            yield running
        finally:
            running.stop()
            shutil.rmtree(folder, ignore_errors=True)
    assert running.pids() == [], "the cluster left processes behind"




def _jobs(folder: Path) -> list[FlightJob]:
    return [short_hover_job(folder, "seed0", **{"emulator.seed": 0}),
            short_hover_job(folder, "seed1", **{"emulator.seed": 1}),
            short_hover_job(folder, "kp6", **{"controller.gains.kp[2]": 6.0})]


def _summary(run_dir: Path) -> dict[str, Any]:
    """summary.json less what depends on the machine (wall time)."""
    summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    summary.pop("wall_time_s")
    return dict(summary)


def _emulators(cluster: LocalCluster) -> list[int]:
    """Emulators of the cluster's workers still alive."""
    out = []
    for pid in cluster.pids():
        with contextlib.suppress(OSError):
            if b"sim_vehicle" in (Path("/proc") / str(pid) / "cmdline").read_bytes():
                out.append(pid)
    return out


def test_that_ray_gives_the_serial_rows_and_files(cluster: LocalCluster, tmp_path: Path) -> None:
    # Fixture
    from flight.sweep.ray_executor import RayExecutor

    with SerialExecutor() as serial:
        expected = {row["key"]: row for row in serial.run(_jobs(tmp_path / "serial"))}

    # Test
    begin = time.monotonic()
    with RayExecutor(cluster.address) as executor:
        workers = executor.workers
        got = {row["key"]: row for row in executor.run([*_jobs(tmp_path / "ray"),
                                                        short_hover_job(tmp_path / "ray", "tiny_limit", wall_limit_s=0.3)])}
    ray_wall_s = time.monotonic() - begin

    # Assert
    assert workers == 2
    assert sorted(got) == sorted([*expected, "tiny_limit"])
    for key, row in expected.items():
        assert list(got[key]) == list(row), key  # the same columns, in the same order
        assert {c: v for c, v in got[key].items() if c != "wall_time_s"} == \
               {c: v for c, v in row.items() if c != "wall_time_s"}, key
    assert list(got["tiny_limit"]) == list(RESULT_COLUMNS)
    assert got["tiny_limit"]["status"] == "timeout"
    assert "wall-clock limit of 0.3 s" in got["tiny_limit"]["reason"]
    for key in ("seed0", "seed1", "kp6"):
        assert got[key]["status"] == "completed", got[key]["reason"]
        ours, theirs = tmp_path / "ray" / "runs" / key, tmp_path / "serial" / "runs" / key
        assert sorted(p.name for p in ours.iterdir()) == sorted(p.name for p in theirs.iterdir())
        assert (ours / "samples.csv").read_bytes() == (theirs / "samples.csv").read_bytes(), key
        assert _summary(ours) == _summary(theirs), key
    assert got["seed0"]["pos_avg_m"] != got["seed1"]["pos_avg_m"]  # the seeds did reach the emulator
    assert _emulators(cluster) == []
    print(f"\nray head started in {cluster.start_s:.1f} s; 4 flights on 2 Ray workers in {ray_wall_s:.1f} s; "
          f"serial flight wall times {[round(r['wall_time_s'], 2) for r in expected.values()]}")


def _freeze_worker_once_flying(cluster: LocalCluster, frozen: list[int]) -> None:
    """SIGSTOP the Ray worker whose emulator appears first: a hang that no signal handler ends."""
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        for pid in _emulators(cluster):
            with contextlib.suppress(OSError, IndexError, ValueError):
                ppid = int((Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[1])
                os.kill(ppid, signal.SIGSTOP)
                frozen.append(ppid)
                return
        time.sleep(0.05)


def test_that_a_hung_task_is_killed_with_its_emulator(cluster: LocalCluster, tmp_path: Path) -> None:
    # Fixture: the first flight's worker is frozen once its emulator runs, so its
    # own limit (SIGALRM) cannot act; the driver kills it at 6 s + 2 s of grace.
    from flight.sweep.ray_executor import RayExecutor

    jobs = [short_hover_job(tmp_path, "hung", wall_limit_s=6.0, hold_s=30.0), short_hover_job(tmp_path, "after")]
    frozen: list[int] = []
    freezer = threading.Thread(target=_freeze_worker_once_flying, args=(cluster, frozen), daemon=True)

    # Test
    with RayExecutor(cluster.address, workers=1, grace_s=2.0) as executor:
        freezer.start()
        rows = {row["key"]: row for row in executor.run(jobs)}
    freezer.join(timeout=5)

    # Assert
    assert frozen, "no emulator of a Ray worker was seen"
    assert rows["hung"]["status"] == "timeout"
    assert "its Ray task was killed" in rows["hung"]["reason"]
    assert rows["after"]["status"] == "completed", rows["after"]["reason"]
    assert list(rows["hung"]) == [*RESULT_COLUMNS, "param.hold_s"]
    assert not (tmp_path / "runs" / "hung").exists()  # nothing came back from the killed task
    deadline = time.monotonic() + 15.0  # Ray kills a dead worker's process group within seconds
    while _emulators(cluster) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _emulators(cluster) == []


def test_that_no_cluster_is_a_clear_error(tmp_path: Path) -> None:
    # Fixture
    _ray_or_skip()
    from flight.sweep.ray_executor import RayExecutor
    from tests.flight.sweep.ray_cluster import _free_port

    address = f"ray://127.0.0.1:{_free_port()}"

    # Test
    begin = time.monotonic()
    with pytest.raises(ConfigError) as err:
        RayExecutor(address)

    # Assert
    assert time.monotonic() - begin < 15.0
    assert address in str(err.value) and "ray start --head" in str(err.value)


def test_that_the_rows_have_the_contract_columns() -> None:
    _ray_or_skip()
    from flight.sweep.ray_executor import _failed_row

    row = _failed_row(FlightJob(key="k", mission={"name": "m"}, source="/x/m.yaml", run_dir="/x/k",
                                params={"emulator.seed": 3}), "error", "lost", 1.0)
    assert list(row) == [*RESULT_COLUMNS, "param.emulator.seed"]
    assert (row["status"], row["reason"], row["mission"]) == ("error", "lost", "m")
