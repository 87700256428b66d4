"""Recordings for the viewer's tests: a samples table, a recording to a file, and its data read back.

Every recording goes to a file in the test's folder and is read back with
Rerun's own reader; nothing here opens a socket.  Import from test modules as
``from tests.flight.viewer.recordings import ...``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

from flight.offboard.result import FLAG_COASTING, SAMPLE_COLUMNS
from flight.viewer.layout import flight_blueprint
from flight.viewer.schema import TIMELINE
from flight.viewer.stream import RerunTargets, open_recording

__all__ = ["COL", "file_recording", "read_temporal", "sample_rows"]

COL = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
"""Column index of each name of the samples table."""


def sample_rows(n: int, rate_hz: float = 200.0, pose_every: int = 2) -> np.ndarray:
    """A samples table flying a circle: a pose every ``pose_every`` ticks (age grows in between)."""
    rows = np.zeros((n, len(SAMPLE_COLUMNS)))
    t = 1.0 + np.arange(n) / rate_hz
    rows[:, COL["t_s"]] = t
    rows[:, COL["x_des_m"]] = np.cos(t)
    rows[:, COL["y_des_m"]] = np.sin(t)
    rows[:, COL["z_des_m"]] = 1.5
    rows[:, COL["x_m"]] = np.cos(t) + 0.01
    rows[:, COL["y_m"]] = np.sin(t) - 0.02
    rows[:, COL["z_m"]] = 1.5
    rows[:, COL["thrust_n"]] = 0.3
    rows[:, COL["roll_cmd_rad"]] = 0.05
    rows[:, COL["roll_rad"]] = 0.05
    rows[:, COL["yaw_rad"]] = 0.2
    rows[:, COL["pose_age_s"]] = 0.004 + (np.arange(n) % pose_every) / rate_hz
    rows[::7, COL["flags"]] = FLAG_COASTING
    return rows


def file_recording(path: Path) -> rr.RecordingStream:
    """A flight's recording (with the flight layout) going to the file ``path`` alone."""
    return open_recording("test", RerunTargets(save_path=path), flight_blueprint())


def read_temporal(path: Path) -> dict[str, list[tuple[int, tuple[Any, ...]]]]:
    """Temporal data per entity: sorted ``(time_ns, values)`` pairs."""
    out: dict[str, list[tuple[int, tuple[Any, ...]]]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        times = batch.column(TIMELINE).cast("int64").to_pylist()
        data = [batch.column(name).to_pylist() for name in batch.schema.names if ":" in name]
        out.setdefault(str(chunk.entity_path), []).extend(zip(times, zip(*data)))
    return {k: sorted(v, key=repr) for k, v in out.items()}
