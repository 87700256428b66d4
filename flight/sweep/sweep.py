"""``flight sweep``: fly a spec's design on an executor into one output folder, resumably.

The folder holds ``spec.yaml`` (the spec as given, then a comment line with
its SHA-256), ``runs/<key>/`` (each flight's ordinary run directory),
``results.csv`` (one row per finished flight, flushed as it lands: the resume
source), ``results.parquet`` (at the end, with pyarrow), ``summary.txt`` and
``plots/*.png``.  A resume flies only the keys missing from ``results.csv``,
after deleting the half-written run directories of flights not in it.
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Self

from flight.errors import ConfigError
from flight.sweep.executors import Executor
from flight.sweep.job import RESULT_COLUMNS, FlightJob
from flight.sweep.plots import MATPLOTLIB_MISSING, log_to_rerun, save_plots
from flight.sweep.results import ResultsTable, format_summary, read_rows, summarize, write_parquet
from flight.sweep.spec import SweepSpec, design, spec_hash

__all__ = ["HASH_PREFIX", "Progress", "SweepOutcome", "columns_for", "prepare_folder", "run_sweep", "start_folder"]

HASH_PREFIX = "# flight sweep spec sha256: "
"""The last line of an output folder's ``spec.yaml``: the hash a resume must match."""


@dataclass(frozen=True, slots=True)
class SweepOutcome:
    """How a sweep ended: ``flown`` this time, ``total`` in the table, ``failed`` rows, ``interrupted``."""

    flown: int
    total: int
    failed: int
    interrupted: bool
    summary: str


def prepare_folder(spec: SweepSpec, out: Path, *, resume: bool) -> tuple[list[FlightJob], list[dict[str, Any]]]:
    """Check the output folder (nothing is written); the jobs still to fly and the rows already there.

    Raises
    ------
    ConfigError
        Resuming a folder that is not a sweep's, or whose spec hash differs;
        or starting a new sweep in a folder that already holds one.
    """
    digest = spec_hash(spec.text)
    copy = out / "spec.yaml"
    if resume:
        if not copy.exists():
            raise ConfigError(str(out), "", "is not a sweep's output folder (no spec.yaml)",
                              "give the folder a previous `flight sweep` wrote, or drop --resume")
        lines = copy.read_text(encoding="utf-8").rstrip("\n").splitlines()
        old = lines[-1][len(HASH_PREFIX):] if lines and lines[-1].startswith(HASH_PREFIX) else "(none)"
        if old != digest:
            raise ConfigError(str(spec.source), "", f"its hash {digest[:12]} differs from the one {copy} was made with ({old[:12]})",
                              f"resume with the spec as it was (the copy in {copy}), or start a new --out folder")
    elif copy.exists():
        raise ConfigError(str(out), "", "already holds a sweep", "add --resume to finish it, or give another --out folder")
    jobs = design(spec, out / "runs")
    rows = read_rows(out / "results.csv") if resume else []
    done = {r["key"] for r in rows}
    todo = [j for j in jobs if j.key not in done]
    return todo, rows


def start_folder(spec: SweepSpec, out: Path, todo: Sequence[FlightJob], *, resume: bool) -> None:
    """Write a new folder's ``spec.yaml``; resuming, delete the half-written run directories of ``todo``."""
    if resume:
        for job in todo:  # half-written by a flight that never made it into the table
            shutil.rmtree(job.run_dir, ignore_errors=True)
        return
    (out / "runs").mkdir(parents=True, exist_ok=True)
    text = spec.text if spec.text.endswith("\n") else spec.text + "\n"
    (out / "spec.yaml").write_text(text + HASH_PREFIX + spec_hash(spec.text) + "\n", encoding="utf-8")


def columns_for(spec: SweepSpec) -> list[str]:
    """The results table's header for ``spec``."""
    return [*RESULT_COLUMNS, "param.mission_file", *(f"param.{p}" for p in spec.param_paths)]


class Progress:
    """The progress line: done/total, failures, flights per minute and an ETA.

    On a terminal, one line rewritten in place every second; otherwise a line
    every ``every_s`` seconds, from a thread that sleeps between them, so
    the sweep is never silent for long even while no flight ends.
    """

    def __init__(self, total: int, done: int, stream: IO[str], *, every_s: float | None = None) -> None:
        self.total, self.done, self.failed = total, done, 0
        self._start_done = done
        self._stream = stream
        self._tty = stream.isatty()
        self._every_s = every_s if every_s is not None else (1.0 if self._tty else 5.0)
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, name="sweep-progress", daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._print()
        if self._tty:
            self._stream.write("\n")
            self._stream.flush()

    def add(self, row: dict[str, Any]) -> None:
        """Count one finished flight."""
        with self._lock:
            self.done += 1
            if row.get("status") != "completed":
                self.failed += 1

    def line(self) -> str:
        """The progress line as it reads now."""
        with self._lock:
            elapsed = time.monotonic() - self._t0
            flown = self.done - self._start_done
            rate = 60.0 * flown / elapsed if elapsed > 0 and flown else 0.0
            left = self.total - self.done
            eta = f"{left / rate * 60.0:.0f} s" if rate > 0 else "-"
            return (f"sweep: {self.done}/{self.total} flights, {self.failed} failed, "
                    f"{rate:.1f} flights/min, ETA {eta}")

    def _print(self) -> None:
        text = self.line()
        self._stream.write(f"\r{text}\x1b[K" if self._tty else text + "\n")
        self._stream.flush()

    def _loop(self) -> None:
        while not self._stop.wait(self._every_s):
            self._print()


def run_sweep(spec: SweepSpec, out: Path, executor_factory: Callable[[], Executor], *, resume: bool = False,
              viewer: bool = False, stream: IO[str] = sys.stderr, on_note: Callable[[str], None] | None = None,
              progress_every_s: float | None = None) -> SweepOutcome:
    """Fly what is missing of ``spec`` into ``out``; rows land in results.csv as flights end.

    ``KeyboardInterrupt`` (Ctrl-C; SIGTERM where the caller maps it) stops the
    executor and returns an outcome with ``interrupted`` set; the table keeps
    every row that landed.  Raises :class:`ConfigError` (nothing flown) for a
    folder that does not fit (:func:`prepare_folder`).
    """
    note = on_note or (lambda text: print(text, file=stream))
    todo, old_rows = prepare_folder(spec, out, resume=resume)
    columns = columns_for(spec)
    flown = 0
    interrupted = False
    total = len(todo) + len(old_rows)
    executor = executor_factory() if todo else None  # an executor that cannot start fails before the folder is made
    start_folder(spec, out, todo, resume=resume)
    with ResultsTable(out / "results.csv", columns) as table, Progress(total, len(old_rows), stream,
                                                                        every_s=progress_every_s) as progress:
        if executor is not None:
            try:
                with executor:
                    for row in executor.run(todo):
                        table.append(row)
                        progress.add(row)
                        flown += 1
            except KeyboardInterrupt:
                interrupted = True
    rows = read_rows(out / "results.csv")
    text = format_summary(summarize(rows))
    (out / "summary.txt").write_text(text, encoding="utf-8")
    failed = sum(1 for r in rows if r.get("status") != "completed")
    if not interrupted:
        if write_parquet(rows, columns, out / "results.parquet"):
            note(f"results: {out / 'results.parquet'} and {out / 'results.csv'}")
        else:
            note(f"results: {out / 'results.csv'} (install pyarrow for results.parquet)")
        _plots(spec, out, rows, viewer, note)
    return SweepOutcome(flown, len(rows), failed, interrupted, text)


def _plots(spec: SweepSpec, out: Path, rows: Sequence[dict[str, Any]], viewer: bool, note: Callable[[str], None]) -> None:
    try:
        images = save_plots(rows, out / "plots")
    except ImportError:
        note(MATPLOTLIB_MISSING)
        return
    if images:
        note(f"plots: {', '.join(str(p) for p in images)}")
    if viewer:
        log_to_rerun(spec.name, images, rows)
