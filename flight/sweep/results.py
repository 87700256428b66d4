"""A sweep's results table: ``results.csv`` appended row by row, and the summary per design point.

The CSV is the crash-safe record (one row per finished flight, flushed at
once; a resume reads it back); ``results.parquet`` is written from it at the
end when pyarrow imports.  Numbers are written with ``repr`` so that reading
the table back gives the very floats that were written.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, Self

import numpy as np

from flight.errors import ConfigError
from flight.sweep.spec import SEED_PATH

__all__ = ["ResultsTable", "format_summary", "param_label", "point_of", "read_rows", "summarize", "write_parquet"]

_TEXT_COLUMNS = {"key", "status", "reason", "outcome", "mission"}


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (Mapping, list, tuple)):
        return json.dumps(value, sort_keys=True)
    return str(value)


def _parse(column: str, text: str) -> Any:
    if column in _TEXT_COLUMNS:
        return text
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    if text[:1] in "[{":
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            pass
    return text


class ResultsTable:
    """``results.csv`` of one sweep, opened for appending (a context manager).

    ``columns``: :data:`RESULT_COLUMNS`, then ``param.<path>`` for every path
    the design varies.  A table that exists must have the same header.
    """

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        self._file: IO[str] | None = None
        self._writer: Any = None

    def __enter__(self) -> Self:
        exists = self.path.exists() and self.path.stat().st_size > 0
        if exists:
            with open(self.path, newline="", encoding="utf-8") as f:
                header = next(csv.reader(f), [])
            if header != self.columns:
                raise ConfigError(str(self.path), "", "its columns are not the ones this sweep writes",
                                  "resume with the spec that made it, or start a new --out folder")
        self._file = open(self.path, "a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._file)
        if not exists:
            self._writer.writerow(self.columns)
            self._file.flush()
        return self

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one row and flush it to the file."""
        assert self._file is not None, "append inside `with ResultsTable(...)`"
        self._writer.writerow([_cell(row.get(c)) for c in self.columns])
        self._file.flush()

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``results.csv`` (values parsed back to numbers); a cut-off last line is dropped."""
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return []
        return [{c: _parse(c, v) for c, v in zip(header, cells, strict=True)} for cells in reader if len(cells) == len(header)]


def write_parquet(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], path: Path) -> bool:
    """Write ``results.parquet``; ``False`` (and nothing written) when pyarrow is not installed."""
    try:
        import pyarrow as pa  # type: ignore[import-untyped]
        import pyarrow.parquet as pq  # type: ignore[import-untyped]
    except ImportError:
        return False
    data: dict[str, list[Any]] = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        if any(isinstance(v, (Mapping, list, tuple)) for v in values):
            values = [None if v is None else _cell(v) for v in values]
        elif any(isinstance(v, str) for v in values) and c not in _TEXT_COLUMNS:
            values = [None if v is None else str(v) for v in values]
        data[c] = values
    pq.write_table(pa.table(data), path)
    return True


def point_of(row: Mapping[str, Any]) -> tuple[tuple[str, str], ...]:
    """A row's design point: its mission and every parameter but the seed."""
    items = [("mission", str(row.get("mission", "")))]
    items += [(c[6:], _cell(v)) for c, v in row.items() if c.startswith("param.") and c != f"param.{SEED_PATH}"
              and c != "param.mission_file"]
    return tuple(items)


def summarize(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One line per design point, best first: counts, and figures over its completed flights (cm, deg)."""
    groups: dict[tuple[tuple[str, str], ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault(point_of(row), []).append(row)
    out = []
    for point, members in groups.items():
        done = [r for r in members if r.get("status") == "completed"]
        status = [r.get("status") for r in members]

        def mean(col: str, rs: list[Mapping[str, Any]] = done) -> float:
            vals = [float(r[col]) for r in rs if isinstance(r.get(col), (int, float))]
            return float(np.mean(vals)) if vals else math.nan

        pos = [float(r["pos_avg_m"]) for r in done if isinstance(r.get("pos_avg_m"), (int, float))]
        tilt = [float(r["peak_tilt_deg"]) for r in done if isinstance(r.get("peak_tilt_deg"), (int, float))]
        out.append({
            "point": dict(point),
            "flights": len(members),
            "completed": len(done),
            "failsafes": status.count("failsafe"),
            "timeouts": status.count("timeout"),
            "errors": status.count("error") + status.count("invalid"),
            "pos_avg_cm": 100.0 * float(np.mean(pos)) if pos else math.nan,
            "pos_worst_cm": 100.0 * max(pos) if pos else math.nan,
            "x_cm": 100.0 * mean("pos_avg_x_m"), "y_cm": 100.0 * mean("pos_avg_y_m"), "z_cm": 100.0 * mean("pos_avg_z_m"),
            "peak_tilt_deg": max(tilt) if tilt else math.nan,
        })
    def rank(s: dict[str, Any]) -> tuple[int, float]:
        mean = float(s["pos_avg_cm"])
        return int(s["flights"]) - int(s["completed"]), math.inf if math.isnan(mean) else mean

    out.sort(key=rank)
    return out


def param_label(value: Any) -> str:
    """A parameter's value as a short label (a controller mapping as its kind and gains)."""
    if isinstance(value, str) and value[:1] == "{":
        value = _parse("param", value)
    if isinstance(value, Mapping):
        gains = value.get("gains", "seed_hardware")
        if isinstance(gains, Mapping):
            gains = " ".join(f"{k}={v}" for k, v in gains.items())
        return f"{value.get('kind', 'pd')} {gains}"
    return _cell(value)


def _short(point: Mapping[str, str]) -> str:
    parts = []
    for path, value in point.items():
        if path == "mission":
            continue
        name = path.rsplit(".", 1)[-1] if path.startswith(("emulator.", "trajectory.")) else path
        parts.append(f"{name}={param_label(value)}")
    return " ".join(parts) or "-"


def format_summary(lines: Sequence[Mapping[str, Any]]) -> str:
    """The summary as a fixed-width text table (``summary.txt``, and what ``flight sweep`` prints)."""
    head = ["#", "mission", "design point", "flights", "ok", "fs/to/err", "mean cm", "worst cm",
            "x cm", "y cm", "z cm", "tilt deg"]
    body = []
    for i, s in enumerate(lines, 1):
        def f(v: float) -> str:
            return "-" if math.isnan(v) else f"{v:.2f}"
        body.append([str(i), s["point"]["mission"], _short(s["point"]), str(s["flights"]), str(s["completed"]),
                     f"{s['failsafes']}/{s['timeouts']}/{s['errors']}", f(s["pos_avg_cm"]), f(s["pos_worst_cm"]),
                     f(s["x_cm"]), f(s["y_cm"]), f(s["z_cm"]), f"{s['peak_tilt_deg']:.1f}" if not math.isnan(s["peak_tilt_deg"]) else "-"])
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    left = {1, 2}
    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.ljust(w) if i in left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()
    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(head), rule, *(line(r) for r in body)]) + "\n"
