"""The seed's gains against the tuned nano profiles, on every seed mission, seeds 0-4.

Run:  python -m benchmarks.tuned_vs_seed [--workers N] [--seeds 0,1,2,3,4] [--markdown]
      (6 missions x 5 seeds x 3 controllers = 90 lockstep flights; a few minutes on 2 cores)

Every flight is an ordinary lockstep flight against the bundled emulator at its
default noise (the missions as they are, each seed its ``emulator.seed``):

* ``seed``: the missions as shipped (``controller: vehicle`` on ``nano``: the
  seed's PD law, kp 11 / kd 6 on every axis, Table III);
* ``tuned PD`` / ``tuned geometric``: the same missions flown with
  ``--vehicle flight/vehicles/nano_tuned_pd.yaml`` / ``nano_tuned_geometric.yaml``
  (written by ``flight tune missions/tuning/nano_pd.yaml`` and ``nano_geometric.yaml``).

The table gives, per mission and controller, the mean over the seeds of the
Table I averages (cm): the norm-free mean of x, y, z (what ``flight tune``
minimises) and each axis; ``beats seed`` says whether a tuned profile is below
the seed's gains on every mission.  Exit status 1 when one is not.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight.sweep.executors import Executor, LocalPool, SerialExecutor
from flight.sweep.job import FlightJob

MISSIONS = ("hover", "go2waypoint", "trajectory1", "trajectory2", "trajectory3_helix_slow", "trajectory4_zigzag_quintic")
PROFILES = {"seed": None,
            "tuned PD": ROOT / "flight" / "vehicles" / "nano_tuned_pd.yaml",
            "tuned geometric": ROOT / "flight" / "vehicles" / "nano_tuned_geometric.yaml"}
AXES = ("pos_avg_m", "pos_avg_x_m", "pos_avg_y_m", "pos_avg_z_m")


def jobs(seeds: Sequence[int], run_root: Path) -> list[FlightJob]:
    """One job per (controller, mission, seed)."""
    out = []
    for label, profile in PROFILES.items():
        for name in MISSIONS:
            source = ROOT / "missions" / f"{name}.yaml"
            doc = yaml.safe_load(source.read_text(encoding="utf-8"))
            if profile is not None:
                doc["vehicle"] = str(profile)
            for seed in seeds:
                doc = {**doc, "emulator": {**doc.get("emulator", {}), "seed": seed}}
                key = f"{label.replace(' ', '_')}-{name}-s{seed}"
                out.append(FlightJob(key=key, mission=doc, source=str(source), run_dir=str(run_root / key),
                                     wall_limit_s=300.0, params={"controller": label}))
    return out


def executor(workers: int) -> Executor:
    return SerialExecutor() if workers == 1 else LocalPool(workers)


def table(rows: Sequence[dict[str, Any]], markdown: bool) -> tuple[str, bool]:
    """The comparison (cm) and whether every tuned profile beats the seed's gains on every mission."""
    means: dict[tuple[str, str], list[float]] = {}
    for label in PROFILES:
        for name in MISSIONS:
            mine = [r for r in rows if r["param.controller"] == label and r["mission"] == name]
            bad = [r for r in mine if r["status"] != "completed"]
            if bad:
                raise SystemExit(f"{bad[0]['key']}: {bad[0]['status']}: {bad[0]['reason']}")
            means[(label, name)] = [100 * float(np.mean([r[a] for r in mine])) for a in AXES]
    head = ["mission", *(f"{label} (x / y / z)" for label in PROFILES)]
    lines = []
    all_beat = True
    for name in MISSIONS:
        seed = means[("seed", name)][0]
        cells = []
        for label in PROFILES:
            m = means[(label, name)]
            mark = "" if label == "seed" else (" *" if m[0] < seed else " (no)")
            all_beat &= label == "seed" or m[0] < seed
            cells.append(f"{m[0]:.3f}{mark} ({m[1]:.3f} / {m[2]:.3f} / {m[3]:.3f})")
        lines.append([name, *cells])
    if markdown:
        text = "| " + " | ".join(head) + " |\n|" + "---|" * len(head) + "\n"
        text += "".join("| " + " | ".join(r) + " |\n" for r in lines)
    else:
        widths = [max(len(str(r[i])) for r in [head, *lines]) for i in range(len(head))]
        text = "".join("  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip() + "\n" for r in [head, *lines])
    return text, all_beat


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--markdown", action="store_true")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    for profile in PROFILES.values():
        if profile is not None and not profile.is_file():
            raise SystemExit(f"{profile}: missing; run flight tune first (see missions/tuning/)")
    with tempfile.TemporaryDirectory() as tmp, executor(args.workers) as ex:
        rows = list(ex.run(jobs(seeds, Path(tmp))))
    text, all_beat = table(rows, args.markdown)
    print(f"Mean Table I average position error over seeds {seeds}, cm: mean of x, y, z (x / y / z); "
          "* = below the seed's gains")
    print(text, end="")
    print("every tuned profile beats the seed's gains on every mission" if all_beat
          else "a tuned profile does NOT beat the seed's gains on every mission")
    return 0 if all_beat else 1


if __name__ == "__main__":
    raise SystemExit(main())
