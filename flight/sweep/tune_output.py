"""What ``flight tune`` leaves behind: trials.csv, the Pareto plot, the tuned vehicle profile, and its tables.

The profile is the base vehicle's profile with its ``controller:`` section
replaced by the best trial's controller, so every mission that says
``controller: vehicle`` (all the seed missions but the two
``trajectory4_zigzag_fast_*`` ones, which name their own) flies the tuned
gains with ``flight fly MISSION --vehicle tuned.yaml``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from optuna.trial import FrozenTrial, TrialState

from flight.sweep.job import apply_overrides
from flight.sweep.tune_spec import TuneSpec, expanded

__all__ = ["best_controller", "format_best", "format_pareto", "write_pareto_png", "write_profile", "write_trials_csv"]


def write_trials_csv(path: Path, spec: TuneSpec, trials: Sequence[FrozenTrial]) -> None:
    """One row per finished trial: number, state, objective (m), parameters, peaks, per-mission means (m), reason."""
    missions = sorted({m for t in trials for m in t.user_attrs.get("missions", {})})
    header = ["trial", "state", "objective_m", *(p.name for p in spec.params), "peak_tilt_deg", "peak_thrust_ratio",
              *(f"{m}.pos_avg_m" for m in missions), "wall_time_s", "reason"]
    with path.open("w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow(header)
        for t in trials:
            per = t.user_attrs.get("missions", {})
            out.writerow([t.number, t.state.name, t.values[0] if t.state == TrialState.COMPLETE else "",
                          *(t.params.get(p.name, "") for p in spec.params),
                          t.user_attrs.get("peak_tilt_deg", ""), t.user_attrs.get("peak_thrust_ratio", ""),
                          *(per.get(m, {}).get("pos_avg_m", "") for m in missions),
                          t.user_attrs.get("wall_time_s", ""), t.user_attrs.get("reason", "")])


def best_controller(spec: TuneSpec, best: FrozenTrial) -> dict[str, Any]:
    """The controller section the best trial flew (the spec's ``set`` and the tuned values applied)."""
    overrides = spec.overrides({p.name: float(best.params[p.name]) for p in spec.params})
    doc = expanded(apply_overrides(spec.documents[0], overrides, spec.missions[0]), spec.missions[0])
    controller = doc["controller"]
    return dict(controller) if isinstance(controller, Mapping) else {"kind": "pd"}


def _base_profile(spec: TuneSpec) -> dict[str, Any]:
    ref = spec.vehicle
    path = Path(ref) if Path(ref).is_absolute() else spec.missions[0].parent / ref
    if path.suffix in (".yaml", ".yml") and path.is_file():
        text = path.read_text(encoding="utf-8")
    else:
        text = (resources.files("flight") / "vehicles" / f"{ref}.yaml").read_text(encoding="utf-8")
    data = yaml.safe_load(text)
    return dict(data)


def write_profile(path: Path, spec: TuneSpec, best: FrozenTrial, command: str, finished: int) -> None:
    """The base vehicle profile with the best controller, and a header saying where every number came from."""
    profile = _base_profile(spec)
    profile["name"] = spec.profile_name
    profile["controller"] = best_controller(spec, best)
    per = best.user_attrs.get("missions", {})
    lines = [
        f"# {spec.profile_name}: the {spec.vehicle} profile with its controller tuned by flight tune.",
        f"# Spec: {spec.source.name}; command: {command}",
        (f"# Best of {finished} finished trials: trial {best.number}, objective {1000 * float(best.values[0]):.3f} mm "
        f"(mean Table I average over {len(spec.missions)} missions x seeds {list(spec.seeds)})."),
        *(f"#   {m}: {1000 * float(v['pos_avg_m']):.3f} mm" for m, v in sorted(per.items())),
        f"# Tuned values: {', '.join(f'{k} = {float(v):.6g}' for k, v in best.params.items())}.",
        "# Flies every mission that says `controller: vehicle`: flight fly MISSION --vehicle THIS_FILE",
    ]
    body = yaml.safe_dump(profile, sort_keys=False, default_flow_style=None)
    path.write_text("\n".join(lines) + "\n" + body, encoding="utf-8")


def format_best(spec: TuneSpec, best: FrozenTrial | None, start: FrozenTrial | None) -> str:
    """The best gains and what they score against trial 0 (the starting gains)."""
    if best is None:
        return "no trial completed: no best gains\n"
    out = [f"best: trial {best.number}, mean position error {1000 * float(best.values[0]):.3f} mm"]
    if start is not None and start.state == TrialState.COMPLETE:
        out[0] += f" (start, trial {start.number}: {1000 * float(start.values[0]):.3f} mm)"
    for p in spec.params:
        was = f"  (start {spec.start[p.name]:.6g})"
        out.append(f"  {p.name:<14} {float(best.params[p.name]):10.5g}{was}  -> {', '.join(p.paths)}")
    not_controller = [p.name for p in spec.params if not all(x.startswith("controller.") for x in p.paths)]
    if not_controller:
        out.append(f"  not in the profile (mission fields): {', '.join(not_controller)}")
    return "\n".join(out) + "\n"


def format_pareto(trials: Sequence[FrozenTrial], front: Sequence[FrozenTrial], attr: str, label: str) -> str:
    """A table of one Pareto front: trial, error (mm), the other figure, the parameters."""
    names = sorted({k for t in trials for k in t.params})
    head = f"{'trial':>5}  {'error mm':>9}  {label:>12}  " + "  ".join(f"{n:>10}" for n in names)
    rows = [f"{t.number:5d}  {1000 * float(t.values[0]):9.3f}  {float(t.user_attrs[attr]):12.3f}  "
            + "  ".join(f"{float(t.params.get(n, math.nan)):10.4g}" for n in names) for t in front]
    return "\n".join([f"Pareto front: tracking error against {label}", head, *rows]) + "\n"


def write_pareto_png(path: Path, trials: Sequence[FrozenTrial], fronts: Mapping[str, Sequence[FrozenTrial]]) -> None:
    """Error against peak tilt and against peak thrust: every completed trial, the front joined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {"peak_tilt_deg": "peak commanded tilt, deg", "peak_thrust_ratio": "peak thrust / max thrust"}
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    fig, axes = plt.subplots(1, len(fronts), figsize=(6 * len(fronts), 4.5))
    for ax, (attr, front) in zip(list(axes), fronts.items()):
        ax.scatter([float(t.user_attrs[attr]) for t in complete], [1000 * float(t.values[0]) for t in complete],
                   s=14, color="0.6", label="trials")
        ax.plot([float(t.user_attrs[attr]) for t in front], [1000 * float(t.values[0]) for t in front],
                "o-", color="tab:red", label="Pareto front")
        ax.set_xlabel(labels.get(attr, attr))
        ax.set_ylabel("mean position error, mm")
        ax.ticklabel_format(axis="x", useOffset=False)
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
