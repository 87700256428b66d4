"""Ground-station helpers for the tests: a console read line by line, MAVProxy stopped cleanly, and
what it forwarded."""

from __future__ import annotations

import queue
import re
import socket
import subprocess
import threading
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["ConsoleLines", "Forwarded", "queued_mocap_frames", "stop_mavproxy"]


class ConsoleLines:
    """A process's output lines, read by a thread, waited for with a bounded watchdog."""

    def __init__(self, stream: Any) -> None:
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: Any) -> None:
        for line in stream:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def wait_for(self, pattern: str, timeout_s: float, what: str) -> str:
        """The first line (seen before or now) matching ``pattern``; fails after ``timeout_s``."""
        regex = re.compile(pattern)
        for line in self.lines:
            if regex.search(line):
                return line
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                got = self._queue.get(timeout=remaining)
            except queue.Empty:
                break
            if got is None:
                break
            self.lines.append(got)
            if regex.search(got):
                return got
        pytest.fail(f"{what}: no line matching {pattern!r} within {timeout_s:g} s; got:\n" + "\n".join(self.lines[-30:]))


def stop_mavproxy(proc: subprocess.Popen[str]) -> None:
    """Ask MAVProxy to exit (it closes its telemetry log), end it by force if it does not, and
    close its pipes.  Idempotent."""
    if proc.poll() is None and proc.stdin is not None and not proc.stdin.closed:
        try:
            proc.stdin.write("exit\n")
            proc.stdin.flush()
        except OSError:
            pass
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
    for pipe in (proc.stdin, proc.stdout):
        if pipe is not None and not pipe.closed:
            try:
                pipe.close()
            except OSError:
                pass


class Forwarded:
    """A UDP port MAVProxy forwards everything it receives to (``--out``), read by a thread as it
    comes (a ground station's full telemetry would overflow a socket buffer left unread).

    :attr:`states` keeps, in order, the vehicle's HEARTBEAT and EXTENDED_SYS_STATE.
    """

    def __init__(self, system_id: int = 1) -> None:
        self.system_id = system_id
        self.states: list[tuple[str, Any]] = []
        self.datagrams = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(0.1)
        self.port = int(self._sock.getsockname()[1])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self.datagrams += 1
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() in ("HEARTBEAT", "EXTENDED_SYS_STATE") and msg.get_srcSystem() == self.system_id \
                        and msg.get_srcComponent() == 1:
                    self.states.append((msg.get_type(), msg))

    def close(self) -> list[tuple[str, Any]]:
        """Stop reading (bounded) and return :attr:`states`."""
        self._stop.set()
        self._thread.join(timeout=5)
        self._sock.close()
        return self.states


def queued_mocap_frames(sock: socket.socket) -> list[Any]:
    """Every ATT_POS_MOCAP frame queued in the non-blocking UDP socket ``sock``, which is then closed."""
    parser = mavlink2.MAVLink(None)
    frames: list[Any] = []
    while True:
        try:
            data = sock.recv(2048)
        except BlockingIOError:
            break
        frames += [m for m in parser.parse_buffer(data) or [] if m.get_type() == "ATT_POS_MOCAP"]
    sock.close()
    return frames
