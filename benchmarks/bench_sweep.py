"""Sweep throughput: the local pool with 1 and 2 workers against one busy-polling flight at a time.

N lockstep hovers of about 10 s of flight time each (seeds 0..N-1), flown
three ways in this run:

* ``serial busy-poll``: one flight at a time in this process, the two
  processes of a flight polling on two cores (what ``flight fly --speed max``
  does today): the reference;
* ``pool 1 worker``: one worker pinned to one core (shared-core hand-off);
* ``pool 2 workers``: one worker per core, each flight sharing its worker's core.

Printed: flights per minute for each, the ratios 2w/1w (target >= 1.8) and
2w/serial (target > 1), and the pool's overhead per flight (time per flight
seen by the driver minus the flight's own wall time inside the worker)
against the flight's wall time (target < 5 %).  The pools are warmed by one
flight per worker first: workers persist across a sweep, so their start is
paid once, not per flight.

    python benchmarks/bench_sweep.py [--flights N]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from flight.sweep.executors import Executor, LocalPool, SerialExecutor
from flight.sweep.job import FlightJob, apply_overrides

HOVER = Path(__file__).resolve().parent.parent / "missions" / "hover.yaml"
TEN_SECONDS = {"hold_s": 1.0, "trajectory.segment_time_s": 1.5}  # take-off, hold, land: 10 s of flight time


def _jobs(root: Path, tag: str, seeds: range) -> list[FlightJob]:
    doc = yaml.safe_load(HOVER.read_text(encoding="utf-8"))
    return [FlightJob(key=f"{tag}-s{s}", mission=apply_overrides(doc, {**TEN_SECONDS, "emulator.seed": s}, HOVER),
                      source=str(HOVER), run_dir=str(root / tag / f"s{s}"), wall_limit_s=300.0) for s in seeds]


def _fly(executor: Executor, jobs: list[FlightJob]) -> tuple[float, list[dict[str, Any]]]:
    start = time.perf_counter()
    rows = list(executor.run(jobs))
    elapsed = time.perf_counter() - start
    bad = [r for r in rows if r["status"] != "completed"]
    if bad:
        raise SystemExit(f"bench_sweep: a flight did not complete: {bad[0]['key']}: {bad[0]['status']} {bad[0]['reason']}")
    return elapsed, rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--flights", type=int, default=24, help="hovers per configuration (with fewer, each worker's first flight, which pays its imports, weighs too much)")
    n = parser.parse_args().flights
    if len(os.sched_getaffinity(0)) < 2:
        print("bench_sweep: needs two cores", file=sys.stderr)
        return 2
    results: dict[str, tuple[float, list[dict[str, Any]]]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_sweep-") as tmp:
        root = Path(tmp)
        with SerialExecutor() as serial:
            _fly(serial, _jobs(root, "serial-warm", range(1000, 1001)))
            results["serial busy-poll"] = _fly(serial, _jobs(root, "serial", range(n)))
        for workers in (1, 2):
            with LocalPool(workers) as pool:
                _fly(pool, _jobs(root, f"pool{workers}-warm", range(1000, 1000 + workers)))
                results[f"pool {workers} worker{'s' * (workers > 1)}"] = _fly(pool, _jobs(root, f"pool{workers}", range(n)))
    print(f"{n} lockstep hovers of {results['serial busy-poll'][1][0]['flight_time_s']:.1f} s flight time each "
          f"(load average before the last run: {os.getloadavg()[0]:.2f})")
    print(f"{'':<18} {'wall s':>8} {'flights/min':>12} {'flight wall s (mean)':>21}")
    rate = {}
    for name, (elapsed, rows) in results.items():
        own = sum(r["wall_time_s"] for r in rows) / len(rows)
        rate[name] = 60.0 * len(rows) / elapsed
        print(f"{name:<18} {elapsed:8.2f} {rate[name]:12.1f} {own:21.3f}")
    # One worker flies the jobs back to back: what the driver sees per flight beyond the
    # flight's own wall time in the worker is the pool's cost (pickles, pipe, scheduling).
    elapsed, rows = results["pool 1 worker"]
    own = sum(r["wall_time_s"] for r in rows) / len(rows)
    overhead = elapsed / len(rows) - own
    print(f"pool overhead per flight: {overhead * 1000:.1f} ms, {100 * overhead / own:.2f} % of a "
          f"{rows[0]['flight_time_s']:.1f} s lockstep hover's {own:.2f} s wall time (target < 5 %)")
    print(f"2 workers / 1 worker (same shared-core hand-off): {rate['pool 2 workers'] / rate['pool 1 worker']:.2f}x "
          "(target >= 1.8)")
    print(f"2 workers / serial busy-poll: {rate['pool 2 workers'] / rate['serial busy-poll']:.2f}x (target > 1)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
