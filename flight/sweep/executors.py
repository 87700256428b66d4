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

from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import Any, Protocol, Self

from flight.sweep.job import FlightJob, run_job

__all__ = ["Executor", "SerialExecutor"]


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
