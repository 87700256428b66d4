"""Byte-stream transports: TCP and serial, handing up whole MAVLink frames only.

A frame split across reads waits for its tail (:func:`complete_frames`), so the link above
sees the same "datagrams" as on UDP (:mod:`flight.mavlink.transport`).
"""

from __future__ import annotations

import socket
from typing import Any

from flight.errors import ConfigError, LinkTimeout

__all__ = ["SerialTransport", "StreamTransport", "TcpTransport", "complete_frames"]

_MAX_READ = 65535  # bytes asked of the socket per read


def complete_frames(buffer: bytearray) -> int:
    """Length of the longest prefix of ``buffer`` that ends on a MAVLink frame boundary.

    Bytes that cannot start a frame count as complete (the link skips them as
    garbage); a frame whose tail has not arrived yet is left for later.
    """
    i, n, end = 0, len(buffer), 0
    while i < n:
        magic = buffer[i]
        if magic == 0xFD:
            if i + 3 > n:
                break
            size = 12 + buffer[i + 1] + (13 if buffer[i + 2] & 1 else 0)
        elif magic == 0xFE:
            if i + 2 > n:
                break
            size = 8 + buffer[i + 1]
        else:
            i += 1
            end = i
            continue
        if i + size > n:
            break
        i += size
        end = i
    return end


class StreamTransport:
    """Whole MAVLink frames over a byte stream (base of TCP and serial; see :func:`complete_frames`)."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    def _read(self, timeout_s: float) -> bytes:
        raise NotImplementedError

    def receive(self, timeout_s: float) -> bytes:
        while True:
            data = self._read(timeout_s)
            self._buffer += data
            end = complete_frames(self._buffer)
            if end:
                out = bytes(self._buffer[:end])
                del self._buffer[:end]
                return out
            if len(self._buffer) > 4 * _MAX_FRAME:  # no frame start in sight: drop the noise
                self._buffer.clear()


_MAX_FRAME = 280


class TcpTransport(StreamTransport):
    """A TCP connection (``tcp:`` connects, ``tcpin:`` accepts one client)."""

    def __init__(self, sock: socket.socket) -> None:
        super().__init__()
        self._sock = sock
        self._timeout: float | None = None

    @classmethod
    def connect(cls, host: str, port: int, *, timeout_s: float = 5.0) -> TcpTransport:
        """Connect to ``host:port``."""
        sock = socket.create_connection((host, port), timeout=timeout_s)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return cls(sock)

    @classmethod
    def accept(cls, host: str, port: int, *, timeout_s: float = 30.0) -> TcpTransport:
        """Listen on ``host:port`` and accept one client."""
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((host, port))
        server.listen(1)
        server.settimeout(timeout_s)
        try:
            sock, _ = server.accept()
        except TimeoutError:
            raise LinkTimeout(f"no TCP client on {host}:{port} within {timeout_s:g} s") from None
        finally:
            server.close()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return cls(sock)

    def fileno(self) -> int:
        """The socket's descriptor (for ``select``)."""
        return self._sock.fileno()

    def _read(self, timeout_s: float) -> bytes:
        if timeout_s != self._timeout:
            self._sock.settimeout(max(timeout_s, 0.0))
            self._timeout = timeout_s
        try:
            data = self._sock.recv(_MAX_READ)
        except (TimeoutError, BlockingIOError):
            raise LinkTimeout(f"no data within {timeout_s:.3f} s") from None
        except OSError as exc:
            raise LinkTimeout(f"the TCP connection failed ({exc.strerror or exc})") from None
        if not data:
            raise LinkTimeout("the TCP peer closed the connection")
        return data

    def send(self, datagram: bytes) -> None:
        try:
            self._sock.sendall(datagram)
        except OSError:
            pass  # a closed peer: the heartbeat watchdog upstream notices

    def close(self) -> None:
        self._sock.close()


class SerialTransport(StreamTransport):
    """A serial port (USB, telemetry radio) through pyserial, raw 8N1."""

    def __init__(self, port: Any) -> None:
        super().__init__()
        self._port = port

    @classmethod
    def open(cls, device: str, baud: int) -> SerialTransport:
        """Open ``device`` at ``baud``.

        Raises
        ------
        ConfigError
            pyserial is missing or the device cannot be opened.
        """
        try:
            import serial  # type: ignore[import-untyped]  # optional: only serial links need it
        except ImportError:
            raise ConfigError("--connect", "address", f"'{device}' is a serial port but pyserial is not installed",
                              "pip install pyserial") from None
        try:
            port = serial.Serial(device, baudrate=baud, timeout=0)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise ConfigError("--connect", "address", f"cannot open serial port '{device}' ({exc})",
                              "check the device path, its permissions (dialout group) and the baud rate") from exc
        return cls(port)

    def fileno(self) -> int:
        """The port's descriptor (for ``select``)."""
        return int(self._port.fileno())

    def _read(self, timeout_s: float) -> bytes:
        import select as _select

        waiting = self._port.in_waiting
        if not waiting:
            ready, _, _ = _select.select([self._port.fileno()], [], [], max(timeout_s, 0.0))
            if not ready:
                raise LinkTimeout(f"no data within {timeout_s:.3f} s")
            waiting = max(self._port.in_waiting, 1)
        return bytes(self._port.read(waiting))

    def send(self, datagram: bytes) -> None:
        try:
            self._port.write(datagram)
        except OSError:
            pass

    def close(self) -> None:
        self._port.close()
