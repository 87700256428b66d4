"""A sweep's flights on a Ray cluster: one Ray task per flight (``flight sweep --ray ADDRESS``).

:class:`RayExecutor` keeps the promises of :mod:`flight.sweep.executors`:

* the same rows and the same files as :class:`~flight.sweep.executors.SerialExecutor`.
  A worker on another node does not share the driver's disk, so every task
  flies into a temporary directory of its own node and returns the run
  directory as gzip-compressed tar bytes with its row; the driver writes
  them at the job's ``run_dir``.  A local cluster takes the same path.
* At most ``workers`` tasks are in flight at once (the next is submitted as
  one ends), so a 1000-flight sweep holds ``workers`` run directories in the
  driver's memory, not 1000.
* Each task asks Ray for one CPU and pins the worker's flying thread to one
  core of its node for the flight, so the lockstep hand-off is
  ``shared-core`` (:func:`flight.runner.lockstep_handoff` sees one core) and
  the emulator shares that core: two tasks on a 2-core node use one core each.
  Tasks on one machine (several Ray nodes on it included) claim distinct
  cores through lock files in the machine's temporary directory.
* Ray runs a task in its worker's main thread, so the job's own wall-clock
  limit (:func:`~flight.sweep.job.run_job`, SIGALRM) ends a hung flight with
  a ``timeout`` row.  Past ``wall_limit_s + grace_s`` the driver cancels the
  task by force: Ray kills the worker process, and with it its process group,
  the emulator included (Ray puts each worker in a process group of its own
  and kills the group when the worker dies: ``RAY_process_group_cleanup_enabled``,
  on by default).
* A worker that dies or a node that is lost gives an ``error`` row with Ray's
  reason; the other flights go on (``max_retries=0``: a flight is not flown
  twice behind the driver's back; ``flight sweep --resume`` flies it again).
* Ctrl-C (``KeyboardInterrupt``) in the driver cancels every outstanding
  task by force before it propagates.

Workers import ``flight`` from their own Python environment: every node needs
this package installed at the driver's commit (``pip install ".[cluster]"``).
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import logging
import os
import shutil
import signal
import socket
import tarfile
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import ray
import ray.exceptions

from flight.errors import ConfigError
from flight.sweep.job import RESULT_COLUMNS, FlightJob, run_job

__all__ = ["RayExecutor"]

_log = logging.getLogger(__name__)

_CORE_LOCKS = "flight-sweep-core-{}.lock"
"""Lock file per core, in the node's temporary directory: one flight per core."""

_START_HINT = ("start a head with `ray start --head` (and `ray start --address HEAD:6379` on each "
               "worker node), or pass --ray ray://HEAD:10001 for a remote head")


@dataclass(frozen=True, slots=True)
class _Shipped:
    """What a task returns: the row, and the run directory as gzip'd tar bytes."""

    row: dict[str, Any]
    run_dir_tar_gz: bytes
    node: str


def _claim_core() -> tuple[int, int | None]:
    """One core of this machine for this flight: (core, lock fd to close when done).

    Tries each core's lock file without waiting; when every core is taken
    (a node that advertises more CPUs than it has) shares one by process id.
    """
    allowed = sorted(os.sched_getaffinity(0))
    for core in allowed:
        fd = os.open(os.path.join(tempfile.gettempdir(), _CORE_LOCKS.format(core)), os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return core, fd
    return allowed[os.getpid() % len(allowed)], None


def _pack(run_dir: Path) -> bytes:
    buf = io.BytesIO()
    # Level 1: the samples and the tlog compress 3-4x at a fraction of the default's time.
    with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=1) as tar:
        if run_dir.is_dir():
            for path in sorted(run_dir.rglob("*")):
                tar.add(path, arcname=str(path.relative_to(run_dir)), recursive=False)
    return buf.getvalue()


def _unpack(data: bytes, run_dir: Path) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        tar.extractall(run_dir, filter="data")


def _children() -> set[int]:
    """This process's live children (Linux: /proc; elsewhere none are known)."""
    out: set[int] = set()
    with contextlib.suppress(OSError):
        for task in Path("/proc/self/task").iterdir():
            with contextlib.suppress(OSError):
                out.update(int(pid) for pid in (task / "children").read_text().split())
    return out


def _kill(pids: set[int]) -> None:
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)


def fly_on_node(job: FlightJob) -> _Shipped:
    """The Ray task: fly ``job`` on this node, return its row and run directory.

    Runs in the Ray worker's main thread (so :func:`run_job`'s SIGALRM limit
    acts), pinned to one claimed core for the flight.  A child the flight
    left behind (an emulator whose start the wall-clock limit interrupted)
    is killed before the task returns: the worker lives on for other flights.
    """
    core, lock_fd = _claim_core()
    saved = os.sched_getaffinity(0)
    before = _children()
    scratch = Path(tempfile.mkdtemp(prefix="flight-ray-"))
    try:
        os.sched_setaffinity(0, {core})
        row = run_job(replace(job, run_dir=str(scratch / "run")))
        return _Shipped(row=row, run_dir_tar_gz=_pack(scratch / "run"), node=socket.gethostname())
    finally:
        _kill(_children() - before)
        os.sched_setaffinity(0, saved)
        shutil.rmtree(scratch, ignore_errors=True)
        if lock_fd is not None:
            os.close(lock_fd)


def _failed_row(job: FlightJob, status: str, reason: str, wall_time_s: float) -> dict[str, Any]:
    """A row for a flight that left no row of its own (killed, lost with its node)."""
    row: dict[str, Any] = {c: None for c in RESULT_COLUMNS}
    row.update(key=job.key, status=status, reason=reason, mission=str(job.mission.get("name", Path(job.source).stem)),
               failsafes=0, anomalies=0, wall_time_s=wall_time_s)
    for path, value in job.params.items():
        row[f"param.{path}"] = value
    return row


def _resolve(address: str) -> str | None:
    """The ``HOST:PORT`` that ``address`` names, or None where Ray alone can tell.

    ``auto`` is the ``RAY_ADDRESS`` variable's or the address file that ``ray
    start`` left on this machine (Ray's own lookup); an absent one is left to
    ``ray.init``, which says so at once.
    """
    if address != "auto":
        return address
    with contextlib.suppress(Exception):  # Ray's private lookup: dies (SystemExit, ConnectionError) on none
        from ray._private.services import canonicalize_bootstrap_address

        found = canonicalize_bootstrap_address("auto")
        return str(found) if found else None
    return None


def _reachable(address: str, timeout_s: float) -> str | None:
    """None if ``HOST:PORT`` (after any ``ray://``) takes a TCP connection, else why not."""
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return f"'{address}' is not HOST:PORT"
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return None
    except OSError as exc:
        return f"nothing answers at {hostport} ({exc.strerror or exc})"


class RayExecutor:
    """Flights as Ray tasks on the cluster at ``address`` (see the module docstring).

    Parameters
    ----------
    address:
        ``auto`` (the cluster this machine belongs to: ``ray start`` was run
        here, or ``RAY_ADDRESS`` names it), ``ray://HOST:PORT`` (Ray Client,
        port 10001 by default) or ``HOST:PORT`` (the head's GCS port, 6379 by
        default, from a machine of the cluster).
    workers:
        Flights at once; ``None``: the cluster's CPUs.
    grace_s:
        Past a job's ``wall_limit_s`` plus this (s of wall time, counted from
        its submission), the driver kills its task.
    connect_timeout_s:
        Wall-clock bound on reaching the cluster.

    Raises
    ------
    ConfigError
        (on construction) When no cluster answers at ``address``, naming it
        and how to start one; when ``workers`` is below 1.
    """

    def __init__(self, address: str, workers: int | None = None, *, grace_s: float = 30.0,
                 connect_timeout_s: float = 30.0) -> None:
        if workers is not None and workers < 1:
            raise ConfigError("--workers", "", f"{workers} workers cannot fly anything", "give 1 or more")
        self.address = address
        self.grace_s = grace_s
        self._owns_ray = False
        self._pending: dict[Any, tuple[FlightJob, float]] = {}
        target = _resolve(address)
        if target is not None:
            why = _reachable(target, min(connect_timeout_s, 10.0))
            if why is not None:
                raise ConfigError("--ray", address, f"no Ray cluster: {why}", _START_HINT)
        if not ray.is_initialized():
            try:
                ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING,
                         configure_logging=False)
            except (ConnectionError, TimeoutError, RuntimeError, ValueError) as exc:
                raise ConfigError("--ray", address, f"could not join the Ray cluster: {exc}", _START_HINT) from exc
            self._owns_ray = True
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if workers is None and cpus < 1:
            self.close()
            raise ConfigError("--ray", address, "the cluster has no CPUs for flights",
                              "start a worker node with `ray start --address HEAD:6379`, or give the head CPUs")
        self.workers = workers if workers is not None else cpus
        self._task = ray.remote(num_cpus=1, max_retries=0)(fly_on_node)

    def run(self, jobs: Iterable[FlightJob]) -> Iterator[dict[str, Any]]:
        """Fly ``jobs``, at most :attr:`workers` at once; yield each row as its flight ends."""
        queue = iter(jobs)
        try:
            exhausted = False
            while True:
                while not exhausted and len(self._pending) < self.workers:
                    job = next(queue, None)
                    if job is None:
                        exhausted = True
                        break
                    self._pending[self._task.remote(job)] = (job, time.monotonic())
                if not self._pending:
                    return
                ready, _ = ray.wait(list(self._pending), num_returns=1, timeout=self._next_deadline_in())
                for ref in ready:
                    yield self._collect(ref)
                if not ready:
                    yield from self._kill_overdue()
        except BaseException:
            self._cancel_all()
            raise

    def _next_deadline_in(self) -> float:
        now = time.monotonic()
        soonest = min(start + job.wall_limit_s + self.grace_s for job, start in self._pending.values())
        return max(0.05, soonest - now)

    def _kill_overdue(self) -> Iterator[dict[str, Any]]:
        now = time.monotonic()
        for ref, (job, start) in list(self._pending.items()):
            if now - start < job.wall_limit_s + self.grace_s:
                continue
            ray.cancel(ref, force=True)
            del self._pending[ref]
            yield _failed_row(job, "timeout", f"the flight ran past its wall-clock limit of {job.wall_limit_s:g} s "
                              f"and {self.grace_s:g} s of grace: its Ray task was killed", now - start)

    def _collect(self, ref: Any) -> dict[str, Any]:
        job, start = self._pending.pop(ref)
        try:
            shipped: _Shipped = ray.get(ref)
        except ray.exceptions.RayError as exc:  # a dead worker, a lost node, a task that raised
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            return _failed_row(job, "error", f"{type(exc).__name__}: {reason}", time.monotonic() - start)
        _unpack(shipped.run_dir_tar_gz, Path(job.run_dir))
        return shipped.row

    def _cancel_all(self) -> None:
        for ref in list(self._pending):
            with contextlib.suppress(Exception):  # an already finished task, a gone cluster
                ray.cancel(ref, force=True)
        self._pending.clear()

    def close(self) -> None:
        """Cancel what is still in flight and leave the cluster (idempotent)."""
        self._cancel_all()
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()
        self._owns_ray = False

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
