"""Where a sweep's flights run: the interface every executor keeps, and the in-process one.

An executor takes :class:`~flight.sweep.job.FlightJob` s and yields each one's
results row (:func:`~flight.sweep.job.run_job`) as its flight ends, in any
order.  Every executor gives the same rows for the same jobs (lockstep flights
are deterministic), and the same files in each job's ``run_dir``: an executor
whose workers do not share the driver's file system ships the run directory
back and writes it there.

Each executor also keeps these promises:

* a job's ``wall_limit_s`` holds: past it (plus a grace for the flight's own
  limit to act) the worker is killed, its emulator with it, and the row says
  ``timeout``; a worker that dies gives an ``error`` row naming how;
* Ctrl-C or SIGTERM in the driver (``KeyboardInterrupt``) stops every worker
  and every emulator before it propagates; rows already yielded stay valid;
* workers sleep rather than spin while they wait, so that ``workers`` flights
  share the machine's cores.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self

from flight.errors import ConfigError
from flight.sweep.job import RESULT_COLUMNS, FlightJob, run_job

__all__ = ["DEFAULT_GRACE_S", "Executor", "LocalPool", "SerialExecutor", "usable_cores"]

log = logging.getLogger(__name__)

DEFAULT_GRACE_S = 10.0
"""How long past a job's ``wall_limit_s`` the pool waits for the flight's own limit
to end it (its emulator stops, its row comes back) before killing the worker, s."""


class Executor(Protocol):
    """The interface of :class:`SerialExecutor`, the local pool and the Ray executor."""

    workers: int
    """How many flights run at once."""

    def run(self, jobs: Iterable[FlightJob]) -> Iterator[dict[str, Any]]:
        """Fly ``jobs``; yield each results row as its flight ends."""
        ...

    def close(self) -> None:
        """Stop every worker (idempotent)."""
        ...

    def __enter__(self) -> Self: ...

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None: ...


class SerialExecutor:
    """One flight at a time in this process: the reference the others must match."""

    workers = 1

    def run(self, jobs: Iterable[FlightJob]) -> Iterator[dict[str, Any]]:
        for job in jobs:
            yield run_job(job)

    def close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def usable_cores() -> list[int]:
    """The cores this process may run on (its affinity), sorted."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def _worker_main(conn: Connection, core: int | None) -> None:
    """A pool worker: fly each job received on ``conn`` and send its row back, until EOF or ``None``."""
    # Its own session and process group: the pool kills the group, so the
    # emulator it starts dies with it, and a terminal's Ctrl-C reaches only the driver.
    os.setsid()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if core is not None and hasattr(os, "sched_setaffinity"):
        # One core each: lockstep_handoff then picks the shared-core hand-off, and the
        # emulator child is pinned to this same core (EmulatorProcess).
        os.sched_setaffinity(0, {core})
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        row = run_job(job)
        _kill_leftovers()
        conn.send(row)


def _kill_leftovers() -> None:
    """SIGKILL and reap whatever a finished flight left in this worker's process group.

    A wall-clock limit that strikes while the emulator is starting (after its
    process exists, before the flight holds it) leaves it running with no one
    to stop it; it is in this worker's group, so it is found here.
    """
    me = os.getpid()
    proc = Path("/proc")
    if not proc.is_dir():
        return
    for entry in proc.iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == me and fields[0] != "Z":  # fields: state, ppid, pgrp, session
            pid = int(entry.name)
            log.warning("killing process %d left behind by the last flight", pid)
            try:
                os.kill(pid, signal.SIGKILL)
                if int(fields[1]) == me:
                    os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass


@dataclass(slots=True)
class _Worker:
    process: BaseProcess
    conn: Connection
    core: int | None
    job: FlightJob | None = None
    started: float = 0.0


class LocalPool:
    """Persistent worker processes on this machine, each pinned to one core.

    Workers start once (``spawn``: no fork of a threaded driver) and fly job
    after job, so a flight costs only its pickle both ways.  Each worker runs
    in its own session: past a job's ``wall_limit_s`` plus ``grace_s`` the
    whole process group (worker and emulator) is killed, the row says
    ``timeout``, and a fresh worker takes the core.  A worker that dies gives
    an ``error`` row.
    """

    def __init__(self, workers: int | None = None, *, grace_s: float = DEFAULT_GRACE_S, pin: bool = True) -> None:
        cores = usable_cores()
        if workers is None:
            workers = len(cores)
        if workers < 1:
            raise ConfigError("--workers", "", f"needs at least one worker, got {workers}", "give --workers 1 or more")
        self.workers = workers
        self._cores: list[int | None] = [cores[i % len(cores)] if pin else None for i in range(workers)]
        self._grace_s = grace_s
        self._ctx = multiprocessing.get_context("spawn")
        self._pool: list[_Worker] = []

    def _start(self, core: int | None) -> _Worker:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, args=(child, core), daemon=True,
                                 name=f"sweep-worker-{core}")
        proc.start()
        child.close()
        return _Worker(proc, parent, core)

    def run(self, jobs: Iterable[FlightJob]) -> Iterator[dict[str, Any]]:
        """Fly ``jobs`` on the workers; yield each row as its flight ends (any order)."""
        pending = deque(jobs)
        wanted = max(1, min(self.workers, len(pending)))
        self._pool += [self._start(core) for core in self._cores[len(self._pool):wanted]]
        try:
            while pending or any(w.job is not None for w in self._pool):
                for i, w in enumerate(self._pool):
                    if w.job is None and pending:
                        job = pending.popleft()
                        try:
                            w.conn.send(job)
                        except OSError:  # it died while idle: a fresh one takes the job
                            _kill_group(w)
                            w = self._pool[i] = self._start(w.core)
                            w.conn.send(job)
                        w.job, w.started = job, time.monotonic()
                busy = [w for w in self._pool if w.job is not None]
                now = time.monotonic()
                deadline = min(w.started + w.job.wall_limit_s + self._grace_s for w in busy if w.job is not None)
                ready = wait([w.conn for w in busy], timeout=max(0.0, deadline - now))
                for w in busy:
                    if w.conn in ready:
                        yield self._collect(w)
                now = time.monotonic()
                for w in busy:
                    if w.job is not None and now >= w.started + w.job.wall_limit_s + self._grace_s:
                        yield self._replace(w, "timeout",
                                            f"killed past the wall-clock limit of {w.job.wall_limit_s:g} s "
                                            f"(+{self._grace_s:g} s grace): worker {w.process.pid} and its emulator")
        except BaseException:
            self.close()
            raise

    def _collect(self, w: _Worker) -> dict[str, Any]:
        assert w.job is not None
        try:
            row: dict[str, Any] = w.conn.recv()
        except (EOFError, OSError):
            w.process.join(timeout=5.0)
            code = w.process.exitcode
            how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit status {code}"
            return self._replace(w, "error", f"worker {w.process.pid} died mid-flight ({how})")
        w.job = None
        return row

    def _replace(self, w: _Worker, status: str, reason: str) -> dict[str, Any]:
        """Kill ``w``'s process group, start a fresh worker on its core, and give the job's row."""
        job = w.job
        assert job is not None
        log.warning("flight %s: %s", job.key, reason)
        _kill_group(w)
        fresh = self._start(w.core)
        self._pool[self._pool.index(w)] = fresh
        row: dict[str, Any] = {c: None for c in RESULT_COLUMNS}
        row.update(key=job.key, status=status, reason=reason, mission=str(job.mission.get("name", "")),
                   failsafes=0, anomalies=0, wall_time_s=time.monotonic() - w.started)
        for path, value in job.params.items():
            row[f"param.{path}"] = value
        return row

    def close(self) -> None:
        """Stop every worker: idle ones asked to leave, busy ones killed with their emulators."""
        pool, self._pool = self._pool, []
        for w in pool:
            if w.job is None and w.process.is_alive():
                try:
                    w.conn.send(None)
                except OSError:
                    pass
            else:
                _kill_group(w)
        for w in pool:
            w.process.join(timeout=2.0)
            if w.process.is_alive():
                _kill_group(w)
            w.conn.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


_GROUP_GONE_S = 5.0
"""Longest wait for a killed worker's group to leave the process table, s."""


def _kill_group(w: _Worker) -> None:
    """SIGKILL the worker's process group (the worker and its emulator), then the worker itself,
    and return once the group is gone.

    The emulator, orphaned by its worker's death, is reaped by init, which on some machines does
    so only every couple of seconds (1.3-1.9 s measured here); until then it is still in the
    process table, in the worker's group and session.
    """
    pid = w.process.pid
    if pid is None:
        return
    for kill in (os.killpg, os.kill):  # the group is not there yet if the worker never reached setsid()
        try:
            kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    w.process.join(timeout=5.0)
    w.conn.close()
    deadline = time.monotonic() + _GROUP_GONE_S
    while time.monotonic() < deadline:
        try:
            os.killpg(pid, 0)
        except (ProcessLookupError, PermissionError):
            return
        time.sleep(0.01)
    log.warning("worker %d's process group is still there %g s after it was killed", pid, _GROUP_GONE_S)
