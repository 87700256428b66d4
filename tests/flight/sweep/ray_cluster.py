"""A throwaway single-machine Ray cluster on loopback, for the Ray executor's tests.

:func:`start_local_cluster` runs ``ray start --head --block`` in a session of
its own, bound to 127.0.0.1 (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` makes Ray
take the loopback address instead of the machine's outward one), with its
temporary directory, its ports and its authentication token all its own, so
that it meets no other cluster on the machine.  :meth:`LocalCluster.stop`
ends it by its own process and then every process it started: never ``ray stop``,
which would stop every cluster on the machine.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

RAY = Path(sys.executable).with_name("ray")
START_TIMEOUT_S = 90.0
"""Wall-clock bound on the head's start (about 5 s on the 2-core reference machine)."""


@dataclass
class LocalCluster:
    """A running head node: its GCS address, Ray Client address and environment."""

    address: str
    """``127.0.0.1:PORT``, the GCS address (``RayExecutor(address)`` from this machine)."""
    client_address: str
    """``ray://127.0.0.1:PORT``, the Ray Client server."""
    env: dict[str, str]
    """The variables a driver needs (the token file, the loopback switch)."""
    process: subprocess.Popen[bytes]
    start_s: float
    """Wall time from ``ray start`` to a ready head, s."""

    marker: str
    """``FLIGHT_TEST_RAY_CLUSTER=<id>``, in the environment of every process the cluster started."""

    def pids(self) -> list[int]:
        """Every live process the cluster started (head, raylet, workers, their emulators, orphans too).

        Found by the marker in their environment, which every descendant
        inherits: Ray gives its daemons and workers sessions of their own, and
        an orphan's parent is no longer its worker.
        """
        needle = self.marker.encode()
        out = []
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit() and int(entry.name) != os.getpid():
                with contextlib.suppress(OSError):
                    if needle in (entry / "environ").read_bytes().split(b"\0"):
                        out.append(int(entry.name))
        return out

    def stop(self) -> None:
        """SIGTERM to ``ray start --block`` (it stops its node), then SIGKILL to anything it left."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while (left := self.pids()) and time.monotonic() < deadline:
            for pid in left:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, signal.SIGKILL)
            time.sleep(0.1)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_local_cluster(folder: Path, cpus: int = 2) -> LocalCluster:
    """A head with ``cpus`` CPUs on 127.0.0.1, its files under ``folder``; raises RuntimeError if it does not start."""
    folder.mkdir(parents=True, exist_ok=True)
    token = folder / "auth_token"
    token.write_text(secrets.token_hex(32), encoding="utf-8")
    # Ray's Unix sockets live under its temp dir, and a socket path has at most 107 bytes.
    temp_dir = folder / "r"
    env = {"RAY_AUTH_TOKEN_PATH": str(token), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    marker = f"FLIGHT_TEST_RAY_CLUSTER={secrets.token_hex(8)}"
    port, client_port = _free_port(), _free_port()
    args = [str(RAY), "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(port),
            "--ray-client-server-port", str(client_port), "--num-cpus", str(cpus), "--temp-dir", str(temp_dir),
            "--include-dashboard", "false", "--disable-usage-stats"]
    log = folder / "ray-start.log"
    begin = time.monotonic()
    with log.open("wb") as out:  # a file, not a pipe: nothing blocks the head when nobody reads
        proc = subprocess.Popen(args, env={**os.environ, **env, marker.split("=")[0]: marker.split("=")[1]}, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    cluster = LocalCluster(f"127.0.0.1:{port}", f"ray://127.0.0.1:{client_port}", env, proc, 0.0, marker)
    while "Ray runtime started" not in (text := log.read_text(errors="replace")):
        if proc.poll() is not None or time.monotonic() - begin > START_TIMEOUT_S:
            cluster.stop()
            raise RuntimeError(f"`ray start --head` did not start within {START_TIMEOUT_S:g} s "
                               f"(exit {proc.poll()}): {text[-2000:]}")
        time.sleep(0.1)  # polling a log file: ray start says nothing else when it is ready
    cluster.start_s = time.monotonic() - begin
    return cluster
