"""The short lockstep hover the sweep, Ray and tune tests fly (about a second of wall time), and a job of it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from flight.sweep.job import FlightJob, apply_overrides

__all__ = ["SHORT_HOVER", "short_hover_job"]

SHORT_HOVER: dict[str, Any] = {
    "name": "short_hover",
    "vehicle": "nano",
    "controller": "vehicle",
    "route": {"waypoints": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]]},
    "trajectory": {"kind": "quintic", "segment_time_s": 1.0},
    "hold_s": 0.3,
    "land_speed_m_s": 0.5,
}


def short_hover_job(folder: Path, key: str, wall_limit_s: float = 60.0, **overrides: Any) -> FlightJob:
    """A job flying :data:`SHORT_HOVER` with ``overrides`` (dotted path -> value; also the job's
    params), its run directory at ``folder/runs/key``."""
    folder.mkdir(parents=True, exist_ok=True)
    source = folder / "short_hover.yaml"
    source.write_text(yaml.safe_dump(SHORT_HOVER), encoding="utf-8")
    return FlightJob(key=key, mission=apply_overrides(SHORT_HOVER, overrides, source), source=str(source),
                     run_dir=str(folder / "runs" / key), wall_limit_s=wall_limit_s, params=dict(overrides))
