"""The fault matrix: each fault at a few severities, flown on the hover and the helix, in lockstep.

Run:  python -m benchmarks.faults [--quick] [--markdown] [--mission NAME ...]
      (about five minutes on 2 cores; --quick: one severity per fault, about two)

Every flight is an ordinary lockstep flight against the bundled emulator with
the fault asked of it through the emulator's options (``sim-vehicle --help``,
README "Fault injection"), one seed.  The table says, per fault and severity,
how the flight ended (completed, or which failsafe, and whether the vehicle
was then on the floor and disarmed), the average and largest position error
while tracking (Table I, norm over x, y, z, mm), the ratio of that average to
the same mission's fault-free flight in the same run (the reference), and what
the offboard side counted (its anomaly counters and events).

The target rows: the helix within 2x its fault-free average error at 20 %
independent packet loss, 10 ms +/- 5 ms jitter and 200 ms mocap dropouts
every 10 s.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight.errors import FlightError
from flight.mission import Mission, load_mission
from flight.runner import RunOptions, fly

MISSIONS = ("hover", "trajectory3_helix_slow")


@dataclass(frozen=True)
class Fault:
    """One row's fault: a kind, a severity in words, and the emulator options that make it."""

    kind: str
    severity: str
    args: tuple[str, ...]


def _every(period_s: float, duration_s: float, until_s: float = 120.0) -> tuple[str, ...]:
    out: list[str] = []
    t = period_s
    while t < until_s:
        out += ["--dropout", f"{t:g}:{duration_s:g}"]
        t += period_s
    return tuple(out)


def faults(mission: Mission, *, quick: bool) -> list[Fault]:
    """The matrix for ``mission`` (forces and masses scale with its vehicle)."""
    m = mission.vehicle.mass_kg
    weight = m * 9.81
    rows = [
        Fault("link loss", "5 %", ("--link-loss", "0.05")),
        Fault("link loss", "10 %", ("--link-loss", "0.1")),
        Fault("link loss", "20 %", ("--link-loss", "0.2")),
        Fault("link loss bursts", "1 %/datagram, mean 5", ("--link-burst", "0.01:5")),
        Fault("link loss bursts", "2 %/datagram, mean 20", ("--link-burst", "0.02:20")),
        Fault("link delay", "10 +/- 5 ms", ("--link-delay", "0.01", "--link-jitter", "0.005")),
        Fault("link delay", "30 +/- 15 ms", ("--link-delay", "0.03", "--link-jitter", "0.015")),
        Fault("link duplication", "10 %", ("--link-duplicate", "0.1")),
        Fault("link reordering", "10 %", ("--link-reorder", "0.1")),
        Fault("link corruption", "1 %", ("--link-corrupt", "0.01")),
        Fault("link corruption", "5 %", ("--link-corrupt", "0.05")),
        Fault("mocap dropouts", "200 ms every 10 s", _every(10.0, 0.2)),
        Fault("mocap dropouts", "400 ms every 10 s", _every(10.0, 0.4)),
        Fault("mocap dropouts", "random, 1 %/frame, mean 0.1 s", ("--dropout-probability", "0.01", "--dropout-mean", "0.1")),
        Fault("mocap outliers", "1 %, 0.3 m", ("--mocap-outliers", "0.01:0.3")),
        Fault("mocap outliers", "5 %, 0.5 m", ("--mocap-outliers", "0.05:0.5")),
        Fault("mocap frozen", "0.2 s at 10 s", ("--mocap-freeze", "10:0.2")),
        Fault("mocap frozen", "1 s at 10 s", ("--mocap-freeze", "10:1")),
        Fault("mocap jump", "5 cm at 10 s", ("--mocap-jump", "10:0.05,0,0")),
        Fault("mocap latency step", "10 -> 50 ms at 10 s", ("--mocap-latency-step", "10:0.05")),
        Fault("mocap rate step", "100 -> 30 Hz at 10 s", ("--mocap-rate-step", "10:30")),
        Fault("payload", f"+10 % ({0.1 * m:.3g} kg) at 10 s", ("--payload", f"10:{0.1 * m:.6g}")),
        Fault("payload", f"+25 % ({0.25 * m:.3g} kg) at 10 s", ("--payload", f"10:{0.25 * m:.6g}")),
        Fault("gust", f"0.2 g sideways ({0.2 * weight:.3g} N) for 1 s", ("--gust", f"10:1:{0.2 * weight:.6g},0,0")),
        Fault("gust", f"0.5 g sideways ({0.5 * weight:.3g} N) for 0.5 s", ("--gust", f"10:0.5:{0.5 * weight:.6g},0,0")),
        Fault("weak motor", "motor 0 at 90 %", ("--weak-motor", "0:0.9")),
        Fault("weak motor", "motor 0 at 80 %", ("--weak-motor", "0:0.8")),
        Fault("target", "20 % loss, 10 +/- 5 ms, 200 ms dropouts every 10 s",
              ("--link-loss", "0.2", "--link-delay", "0.01", "--link-jitter", "0.005", *_every(10.0, 0.2))),
    ]
    if quick:
        seen: set[str] = set()
        picked: list[Fault] = []
        for row in rows:
            if row.kind not in seen:
                seen.add(row.kind)
                picked.append(row)
        rows = picked
    return rows


def _ended(summary: dict[str, Any]) -> str:
    """How the flight ended, in a word or two, and whether it was then landed and disarmed."""
    outcome = summary["outcome"]
    if outcome == "COMPLETED":
        return "completed"
    texts = [e["event"] for e in summary.get("events", [])]
    disarmed = any("disarmed" in t for t in texts)
    return f"{outcome.lower()}, " + ("landed, disarmed" if disarmed else "NOT disarmed")


def _norm(v: Sequence[float]) -> float:
    return math.sqrt(sum(x * x for x in v))


def _anomalies(summary: dict[str, Any]) -> str:
    counts = {k: v for k, v in summary.get("anomalies", {}).items() if v}
    link = summary.get("link", {})
    for key in ("bad_packets", "unknown_packets"):
        if link.get(key):
            counts[key] = link[key]
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "-"


def fly_one(mission: Mission, args: tuple[str, ...], run_dir: Path) -> dict[str, Any]:
    """One lockstep flight with these emulator options; its summary, or why it could not fly."""
    try:
        return fly(mission, RunOptions(lockstep=True, speed=None, run_dir=run_dir, emulator_args=args))
    except FlightError as exc:
        return {"error": str(exc)}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.faults", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="one severity per fault kind, plus the target row")
    parser.add_argument("--markdown", action="store_true", help="print the table as Markdown (the README's)")
    parser.add_argument("--mission", action="append", default=None, help=f"missions to fly (default: {', '.join(MISSIONS)})")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write every row as JSON")
    args = parser.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="bench-faults-"))
    rows: list[dict[str, Any]] = []
    header = ("fault", "severity", "mission", "ended", "avg mm", "max mm", "x fault-free", "counted")
    if args.markdown:
        print("| " + " | ".join(header) + " |")
        print("|" + "---|" * len(header))
    else:
        print(f"{header[0]:<20}{header[1]:<54}{header[2]:<24}{header[3]:<32}{header[4]:>8}{header[5]:>8}{header[6]:>14}  {header[7]}")
    status = 0
    for name in args.mission or MISSIONS:
        mission = load_mission(ROOT / "missions" / f"{name}.yaml")
        base = fly_one(mission, (), out / f"{name}-none")
        base_avg = _norm(base["position_error"]["average"]) if "position_error" in base else math.nan
        for fault in [Fault("none", "", ()), *faults(mission, quick=args.quick)]:
            summary = base if fault.kind == "none" else fly_one(mission, fault.args, out / f"{name}-{len(rows)}")
            row: dict[str, Any] = {"fault": fault.kind, "severity": fault.severity, "mission": name, "args": list(fault.args)}
            if "error" in summary:
                row.update(ended="could not fly: " + summary["error"].splitlines()[0][:60], avg_mm=math.nan, max_mm=math.nan,
                           ratio=math.nan, counted="-")
                status = 1
            else:
                err = summary["position_error"]
                avg = _norm(err["average"]) if summary["tracked_samples"] else math.nan
                row.update(ended=_ended(summary), avg_mm=avg * 1e3, max_mm=_norm(err["max"]) * 1e3,
                           ratio=avg / base_avg if base_avg > 0 else math.nan, counted=_anomalies(summary))
                if "NOT disarmed" in row["ended"]:
                    status = 1
            rows.append(row)
            cells = (row["fault"], row["severity"], name, row["ended"], f"{row['avg_mm']:.1f}", f"{row['max_mm']:.1f}",
                     f"{row['ratio']:.2f}", row["counted"])
            if args.markdown:
                print("| " + " | ".join(cells) + " |", flush=True)
            else:
                print(f"{cells[0]:<20}{cells[1]:<54}{cells[2]:<24}{cells[3]:<32}{cells[4]:>8}{cells[5]:>8}{cells[6]:>14}  {cells[7]}",
                      flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    target = [r for r in rows if r["fault"] == "target" and r["mission"].startswith("trajectory3")]
    for r in target:
        ok = r["ended"] == "completed" and r["ratio"] <= 2.0
        print(f"\ntarget (helix within 2x its fault-free average error): ratio {r['ratio']:.2f}, {r['ended']}: "
              f"{'met' if ok else 'MISSED'}")
    print(f"run directories: {out}")
    return status


if __name__ == "__main__":
    sys.exit(main())
