"""The figures of a sweep: tracking error against each swept parameter, or per design point.

For every numeric parameter the design varies (the seed aside), one figure of
the mean Table I position error (cm) against it, a line per mission and
per value of the non-numeric swept parameters (controller, vehicle), with the spread across seeds and
the other parameters shaded (min to max).  When nothing numeric was swept, a
bar chart per design point.  matplotlib (the ``sweep`` extra) draws them with
its Agg backend; without it the plots are skipped.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from flight.sweep.results import format_summary, param_label, summarize
from flight.sweep.spec import SEED_PATH

__all__ = ["MATPLOTLIB_MISSING", "log_to_rerun", "save_plots"]

MATPLOTLIB_MISSING = 'plots skipped: matplotlib is not installed (pip install "flight-stack[sweep]")'


def _numeric_params(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    cols: dict[str, None] = {}
    for r in rows:
        cols.update(dict.fromkeys(c for c in r if c.startswith("param.")))
    out = []
    for c in cols:
        if c in (f"param.{SEED_PATH}", "param.mission_file"):
            continue
        values = [r.get(c) for r in rows]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values) and len(set(values)) > 1:
            out.append(c)
    return out


def _categorical_params(rows: Sequence[Mapping[str, Any]], numeric: Sequence[str]) -> list[str]:
    """The swept parameters that are not numbers (controller, vehicle, a choice of names)."""
    cols: dict[str, None] = {}
    for r in rows:
        cols.update(dict.fromkeys(c for c in r if c.startswith("param.")))
    skip = {f"param.{SEED_PATH}", "param.mission_file", *numeric}
    return [c for c in cols if c not in skip and len({param_label(r.get(c)) for r in rows}) > 1]


def _series_name(row: Mapping[str, Any], several_missions: bool, categorical: Sequence[str]) -> str:
    """What one line stands for: the mission (when there are several) and the other non-numeric choices."""
    parts = [str(row.get("mission"))] if several_missions else []
    parts += [param_label(row.get(c)) for c in categorical]
    return ", ".join(parts) or "all flights"


def save_plots(rows: Sequence[Mapping[str, Any]], folder: Path) -> list[Path]:
    """Draw the sweep's figures into ``folder`` (PNG); raises ImportError without matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    done = [r for r in rows if r.get("status") == "completed" and isinstance(r.get("pos_avg_m"), (int, float))]
    paths: list[Path] = []
    numeric = _numeric_params(done)
    categorical = _categorical_params(done, numeric)
    several = len({r.get("mission") for r in done}) > 1
    label = ", ".join((["mission"] if several else []) + [c[6:] for c in categorical]) or None
    for col in numeric:
        fig, ax = plt.subplots(figsize=(7.0, 4.5), layout="constrained")
        series: dict[str, dict[float, list[float]]] = {}
        for r in done:
            name = _series_name(r, several, categorical)
            series.setdefault(name, {}).setdefault(float(r[col]), []).append(100.0 * float(r["pos_avg_m"]))
        for name, by_x in sorted(series.items()):
            xs = sorted(by_x)
            means = [sum(by_x[x]) / len(by_x[x]) for x in xs]
            (line,) = ax.plot(xs, means, marker="o", label=f"{name} (mean)")
            ax.fill_between(xs, [min(by_x[x]) for x in xs], [max(by_x[x]) for x in xs], color=line.get_color(), alpha=0.2)
        path = col[6:]
        ax.set_xlabel(path)
        ax.set_ylabel("mean position error, Table I (cm)")
        ax.set_title(f"Tracking error against {path}\n(shaded: min to max over seeds and other parameters)")
        ax.grid(True, alpha=0.3)
        ax.legend(title=label, fontsize="small")
        out = folder / f"error_vs_{_safe(path)}.png"
        fig.savefig(out, dpi=110)
        plt.close(fig)
        paths.append(out)
    if not numeric:
        lines = [s for s in summarize(rows) if not math.isnan(s["pos_avg_cm"])]
        if lines:
            fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(lines) + 2.0), 4.5), layout="constrained")
            names = [f"#{i}" for i in range(1, len(lines) + 1)]
            means = [s["pos_avg_cm"] for s in lines]
            worst = [s["pos_worst_cm"] - s["pos_avg_cm"] for s in lines]
            ax.bar(names, means, yerr=[[0.0] * len(lines), worst], capsize=4, color="tab:blue")
            ax.set_xlabel("design point (numbers as in summary.txt)")
            ax.set_ylabel("mean position error, Table I (cm)")
            ax.set_title("Tracking error per design point (bar: mean over seeds; whisker: worst)")
            ax.grid(True, axis="y", alpha=0.3)
            out = folder / "error_per_point.png"
            fig.savefig(out, dpi=110)
            plt.close(fig)
            paths.append(out)
    return paths


def log_to_rerun(name: str, images: Sequence[Path], rows: Sequence[Mapping[str, Any]]) -> None:
    """``--viewer``: start a Rerun viewer and log the figures and the summary table to it."""
    import rerun as rr
    import rerun.blueprint as rrb

    from flight.viewer.process import ViewerProcess
    from flight.viewer.stream import RerunTargets, close_recording, open_recording

    viewer = ViewerProcess.start()
    views = [rrb.Spatial2DView(origin=f"plots/{p.stem}", name=p.stem) for p in images]
    blueprint = rrb.Blueprint(rrb.Horizontal(rrb.Grid(*views), rrb.TextDocumentView(origin="summary", name="summary")))
    rec = open_recording(f"sweep {name}", RerunTargets(spawn_viewer=True), blueprint, viewer=viewer, follow=False)
    for p in images:
        rec.log(f"plots/{p.stem}", rr.EncodedImage(path=p))
    rec.log("summary", rr.TextDocument("```\n" + format_summary(summarize(rows)) + "```", media_type=rr.MediaType.MARKDOWN))
    close_recording(rec)


def _safe(path: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", path).strip("_")
