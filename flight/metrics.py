"""Tracking errors as the seed reports them (Tables I and II), and more.

"Total errors were found by subtracting the desired from the actual x, y, and
z positions and velocities and taking the absolute sum of all differences.
The average errors were found by taking the average of all of the
differences."  We compute exactly that per axis, over the samples of the
TRACK and HOLD phases, plus RMS and maximum.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["SEED_TABLE_I", "axis_errors", "format_tables", "tracking_errors"]

SEED_TABLE_I: dict[str, tuple[float, float, float]] = {
    "hover": (0.0649, 0.0691, 0.0879),
    "go2waypoint": (0.0897, 0.0547, 0.0857),
    "trajectory1": (0.0570, 0.0494, 0.0199),
    "trajectory2": (0.0381, 0.0553, 0.0583),
    "trajectory3_helix_slow": (0.0136, 0.0293, 0.0527),
    "trajectory3_helix_fast": (0.0110, 0.0299, 0.0538),
    "trajectory4_zigzag_cubic": (0.0182, 0.0384, 0.0552),
    "trajectory4_zigzag_quintic": (0.0149, 0.0443, 0.0560),
}
"""The seed's Table I: average x / y / z position error (m) per mission, the rows to beat."""

_TRACKED_PHASES = (6.0, 7.0)  # Phase.TRACK, Phase.HOLD


def axis_errors(actual: np.ndarray, desired: np.ndarray) -> dict[str, list[float]]:
    """Per-axis ``total``, ``average``, ``rms`` and ``max`` of ``|actual - desired|``.

    Parameters
    ----------
    actual, desired:
        ``(N, 3)`` arrays, same units.
    """
    if len(actual) == 0:
        nan = [float("nan")] * 3
        return {"total": nan, "average": nan, "rms": nan, "max": nan}
    diff = np.abs(np.asarray(actual, dtype=float) - np.asarray(desired, dtype=float))
    return {
        "total": [float(v) for v in diff.sum(axis=0)],
        "average": [float(v) for v in diff.mean(axis=0)],
        "rms": [float(v) for v in np.sqrt((diff * diff).mean(axis=0))],
        "max": [float(v) for v in diff.max(axis=0)],
    }


def tracking_errors(samples: np.ndarray, columns: Sequence[str]) -> dict[str, Any]:
    """Position and velocity errors over the tracked phases of a samples table."""
    index = {name: i for i, name in enumerate(columns)}
    if len(samples) == 0:
        rows = samples
    else:
        rows = samples[np.isin(samples[:, index["phase"]], _TRACKED_PHASES)]

    def cols(*names: str) -> np.ndarray:
        return rows[:, [index[n] for n in names]] if len(rows) else np.zeros((0, 3))

    return {
        "samples": len(rows),
        "position_error": axis_errors(cols("x_m", "y_m", "z_m"), cols("x_des_m", "y_des_m", "z_des_m")),
        "velocity_error": axis_errors(cols("vx_m_s", "vy_m_s", "vz_m_s"), cols("vx_des_m_s", "vy_des_m_s", "vz_des_m_s")),
    }


def format_tables(runs: Sequence[tuple[str, str, dict[str, Any]]]) -> str:
    """Tables I (position) and II (velocity) laid out as the seed does, one row per run.

    Parameters
    ----------
    runs:
        ``(path, type, summary)`` per run: the mission name, the trajectory
        kind's letter (Q quintic, C cubic, M min-snap), and its ``summary.json``.
    """
    lines: list[str] = []
    for title, key, unit, label in (
        ("TABLE I: Position Errors.", "position_error", "m", "pos"),
        ("TABLE II: Velocity Errors.", "velocity_error", "m/s", "lin vel"),
    ):
        lines.append(title)
        header = ["Path", "Type"] + [f"{a} {label} Tot error, {unit} (Avg error, {unit})" for a in "XYZ"]
        rows = []
        for path, kind, summary in runs:
            err = summary[key]
            rows.append([path, kind] + [f"{err['total'][i]:.4f} ({err['average'][i]:.4f})" for i in range(3)])
        widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]
        for row in [header, *rows]:
            lines.append("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
