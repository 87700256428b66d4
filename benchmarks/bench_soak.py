"""Soak: a 30-minute simulated hover in lockstep under 10 % packet loss, jitter and mocap dropouts.

Run:  python benchmarks/bench_soak.py [--minutes M]   (30 simulated minutes: a few minutes on 2 cores)

One flight: the seed's hover held for ``M`` minutes, against the bundled
emulator with 10 % independent packet loss both ways, 5 ms +/- 5 ms of delay,
random mocap dropouts (0.2 % of frames start one, mean 0.05 s: longer ones, past the 0.5 s pose
timeout, end the flight in its failsafe, as they should) and a 200 ms
dropout every minute.  Every simulated second the benchmark notes the tracking
error, the wall time and the resident memory of both processes (this one, and
the emulator it started).  It prints them per window of 5 simulated minutes,
and the last window against the first (the reference, measured in the same
run): error drift, wall time per tick (latency), memory growth.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight.mission import mission_from_mapping
from flight.offboard.result import Phase
from flight.runner import RunOptions, fly

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_mb(pid: int) -> float:
    """Resident memory of ``pid`` in MB (Linux /proc), NaN where unreadable."""
    try:
        with open(f"/proc/{pid}/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * _PAGE / 1e6
    except (OSError, ValueError, IndexError):
        return math.nan


def children(pid: int) -> list[int]:
    """Direct child processes of ``pid`` (Linux /proc)."""
    out: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children", encoding="ascii") as f:
                out += [int(v) for v in f.read().split()]
    except OSError:
        pass
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="simulated minutes of hover (default 30)")
    parser.add_argument("--window", type=float, default=5.0, help="minutes per reported window (default 5)")
    parser.add_argument("--faults", default=None, metavar="'OPTIONS'",
                        help="sim-vehicle fault options instead of the default set (one quoted string)")
    args = parser.parse_args()
    path = ROOT / "missions" / "hover.yaml"
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    data["hold_s"] = args.minutes * 60.0
    mission = mission_from_mapping(data, path)
    dropouts: list[str] = []
    for k in range(1, int(args.minutes) + 1):
        dropouts += ["--dropout", f"{60.0 * k:g}:0.2"]
    faults = tuple(args.faults.split()) if args.faults is not None else (
        "--link-loss", "0.1", "--link-delay", "0.005", "--link-jitter", "0.005",
        "--dropout-probability", "0.002", "--dropout-mean", "0.05", *dropouts)
    span = args.window * 60.0
    # Per window (held ticks only): [error sum, ticks, max error, first tick's wall and sim time,
    # last tick's wall and sim time, memory here and in the emulator at its last second mark].
    windows: dict[int, list[float]] = {}
    me = os.getpid()
    next_mark = [0.0]
    hold_start: list[float] = []

    def on_tick(phase: Phase, t: float, mission_t: float, error: float) -> None:
        if phase is not Phase.HOLD:
            return
        if not hold_start:
            hold_start.append(t)
        wall = time.perf_counter()
        k = int((t - hold_start[0]) // span)
        w = windows.get(k)
        if w is None:
            w = windows[k] = [0.0, 0.0, 0.0, wall, t, wall, t, math.nan, math.nan]
        w[0] += error
        w[1] += 1
        w[2] = max(w[2], error)
        w[5], w[6] = wall, t
        if t >= next_mark[0]:
            next_mark[0] = t + 1.0
            w[7] = rss_mb(me)
            w[8] = sum(rss_mb(c) for c in children(me)) or math.nan

    run_dir = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    shown = " ".join(faults) if args.faults is not None else " ".join(faults[:10]) + " + a 200 ms dropout every minute"
    print(f"soak: hover held {args.minutes:g} simulated min, faults: {shown}")
    summary = fly(mission, RunOptions(lockstep=True, speed=None, run_dir=run_dir, emulator_args=faults), on_tick=on_tick)
    print(f"outcome {summary['outcome']}; {summary['samples']} ticks in {summary['wall_time_s']:.1f} s wall; run {run_dir}")
    full = [windows[k] for k in sorted(windows) if windows[k][1] > 100]
    if len(full) < 2:
        print("too short to compare windows")
        return 1
    print(f"\n{'window (sim min)':<18}{'avg err mm':>11}{'max err mm':>11}{'us/tick':>9}{'RSS here MB':>13}{'RSS emulator MB':>17}")
    rows = []
    for w in full:
        per_tick_us = (w[5] - w[3]) / max(w[1] - 1, 1) * 1e6
        row = (w[0] / w[1] * 1e3, w[2] * 1e3, per_tick_us, w[7], w[8])
        rows.append(row)
        print(f"{(w[4] - hold_start[0]) / 60:6.1f} - {(w[6] - hold_start[0]) / 60:6.1f}   "
              f"{row[0]:11.2f}{row[1]:11.2f}{row[2]:9.1f}{row[3]:13.1f}{row[4]:17.1f}")
    first, last = rows[0], rows[-1]
    print(f"\nlast window / first (the reference): error {last[0] / first[0]:.2f}, us/tick {last[2] / first[2]:.2f}, "
          f"memory here +{last[3] - first[3]:.1f} MB, emulator +{last[4] - first[4]:.1f} MB")
    return 0 if summary["completed"] else 1


if __name__ == "__main__":
    sys.exit(main())
