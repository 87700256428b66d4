"""The native Rerun viewer: finding its binary, starting it, and checking one is reachable.

:class:`ViewerProcess` is the viewer that ``--viewer`` starts, a child process
on a free loopback port; :func:`check_viewer_reachable` is the early check of
a ``--rerun-connect`` address, so a flight never takes off towards a viewer
that is not there.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import socket
import subprocess
import tempfile
import time
import urllib.parse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

from flight.errors import ConfigError

__all__ = ["ViewerProcess", "check_viewer_reachable", "viewer_environment", "viewer_executable"]

log = logging.getLogger(__name__)


def viewer_executable() -> Path:
    """The native viewer binary shipped in the rerun-sdk wheel (``rerun_cli/rerun``).

    The ``rerun`` script on PATH is a Python wrapper that does not pass SIGTERM
    on to the binary, so we start the binary itself.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise ConfigError("--viewer", "", "rerun-sdk ships no rerun_cli package here", "reinstall rerun-sdk, or use --rerun-save")
    return Path(spec.origin).resolve().parent / ("rerun.exe" if os.name == "nt" else "rerun")


def viewer_environment(base: Mapping[str, str]) -> dict[str, str]:
    """``base`` with the viewer's usage analytics turned off.

    The viewer has no flag or variable of its own for this; its analytics
    pipeline stays off when ``CI`` is set (re_analytics, pipeline_native.rs),
    which keeps a spawned viewer from reaching beyond this machine.
    """
    env = dict(base)
    env.setdefault("CI", "1")
    return env


class ViewerProcess:
    """A native Rerun viewer as a child process, listening on a loopback port.

    It is started detached (its own session), so Ctrl-C in the terminal lands
    the vehicle but leaves the viewer open on the flight; :meth:`terminate`
    stops it.  No I/O happens in the constructor: use :meth:`start`.
    """

    def __init__(self, process: subprocess.Popen[bytes], port: int) -> None:
        self._process = process
        self.port = port

    @classmethod
    def start(cls, *, extra_args: Sequence[str] = (), ready_timeout_s: float = 15.0,
              alive_s: float = 1.0) -> ViewerProcess:
        """Start the viewer on a free loopback port and wait until it accepts connections and is
        still running ``alive_s`` later (a headless viewer on a machine with OpenGL's software
        rasterizer and no Vulkan driver listens, then panics at its first frame: "Failed to get
        render context").

        Raises
        ------
        ConfigError
            The binary is missing or exited, or the port never opened.
        """
        exe = viewer_executable()
        if not exe.is_file():
            raise ConfigError("--viewer", "", f"no viewer binary at {exe}", "reinstall rerun-sdk, or use --rerun-save")
        port = _free_loopback_port()
        args = [str(exe), "--port", str(port), "--bind", "127.0.0.1", "--expect-data-soon",
                "--memory-limit", "75%", *extra_args]
        # Its log goes to an unnamed file, not a pipe: a pipe nobody reads would
        # block the viewer, and a closed one would break its writes.
        with tempfile.TemporaryFile() as viewer_log:
            process = subprocess.Popen(args, env=viewer_environment(os.environ), stdin=subprocess.DEVNULL,
                                       stdout=subprocess.DEVNULL, stderr=viewer_log, start_new_session=True)
            viewer = cls(process, port)
            deadline = time.monotonic() + ready_timeout_s
            listening_since: float | None = None
            while time.monotonic() < deadline:
                if process.poll() is not None:
                    raise _exited_at_start(process, viewer_log)
                if listening_since is not None:
                    if time.monotonic() - listening_since >= alive_s:
                        break
                    time.sleep(0.05)
                    continue
                try:
                    with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                        listening_since = time.monotonic()
                except OSError:
                    time.sleep(0.05)
            else:
                viewer.terminate()
                raise ConfigError("--viewer", "", f"the viewer did not listen on port {port} within {ready_timeout_s:g} s",
                                  "use --rerun-save FILE.rrd and open it later")
        log.info("viewer pid %d on %s", process.pid, viewer.url)
        return viewer

    @property
    def url(self) -> str:
        """The viewer's gRPC proxy address."""
        return f"rerun+http://127.0.0.1:{self.port}/proxy"

    @property
    def pid(self) -> int:
        """Process id of the viewer binary."""
        return self._process.pid

    def terminate(self, timeout_s: float = 5.0) -> None:
        """Stop the viewer (SIGTERM, then SIGKILL after ``timeout_s``)."""
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()


def _exited_at_start(process: subprocess.Popen[bytes], viewer_log: IO[bytes]) -> ConfigError:
    """The error for a viewer that exited while starting: its panic or last log line, and the fix."""
    viewer_log.seek(0)
    lines = viewer_log.read().decode(errors="replace").strip().splitlines()
    panic = next((line.strip() for line in lines if "panicked at" in line), None)
    why = panic or (lines[-1].strip() if lines else f"exit status {process.returncode}")
    fix = "run it by hand to see why, or use --rerun-save FILE.rrd"
    if "render context" in why:
        fix = ("it found no graphics adapter it can render with: install a Vulkan driver (Debian, Ubuntu: "
               "mesa-vulkan-drivers), or use --rerun-save FILE.rrd and open it on another machine")
    return ConfigError("--viewer", "", f"the viewer exited at start ({why})", fix)


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def check_viewer_reachable(url: str, timeout_s: float = 2.0) -> None:
    """Raise :class:`ConfigError` unless something accepts connections at ``url``'s host and port."""
    parts = urllib.parse.urlsplit(url)
    host = parts.hostname or "127.0.0.1"
    port = parts.port or 9876
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConfigError("--rerun-connect", "", f"nothing accepts connections at {host}:{port} ({exc.strerror or exc})",
                          "start the viewer first (rerun), or use --viewer or --rerun-save") from exc
