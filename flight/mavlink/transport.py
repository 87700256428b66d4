"""Datagram transports under the MAVLink link: UDP, and an in-memory pair for unit tests.

A transport moves whole datagrams.  It knows nothing of MAVLink; the link
(:mod:`flight.mavlink.link`) sits on top.  Address forms follow pymavlink's:

* ``udpin:HOST:PORT``  listen there; reply to whichever peer spoke last;
* ``udpout:HOST:PORT`` send there (from an ephemeral local port) and read replies;
* ``udp:HOST:PORT``    the same as ``udpin`` (pymavlink's meaning);
* ``HOST:PORT``        the same as ``udpout`` here: the common case of flying
  a vehicle or emulator that listens on a known port (PX4 SITL offers 14540);
* ``tcp:HOST:PORT``    connect to a TCP server (ArduPilot SITL serves 5760);
* ``tcpin:HOST:PORT``  wait for one TCP client;
* ``serial:DEVICE[:BAUD]`` or a bare ``/dev/...`` path (``/dev/ttyACM0:921600``):
  a serial port or USB telemetry radio (needs pyserial; 57600 baud by default).

TCP and serial are byte streams: their transports (:mod:`flight.mavlink.streams`) hand up
whole MAVLink frames only (a frame split across reads waits for its tail), so the link
above sees the same "datagrams" as on UDP.
"""

from __future__ import annotations

import collections
import math
import socket
import time
from typing import Any, Protocol

from flight.errors import ConfigError, LinkTimeout
from flight.mavlink.streams import SerialTransport, TcpTransport

__all__ = ["BUSY_POLL_AVAILABLE", "MemoryTransport", "Transport", "UdpTransport", "memory_pair", "open_transport", "parse_address"]

_MAX_DATAGRAM = 65535
_MSG_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)
_MAX_SPIN_BACKOFF = 1023
_BLOCKING = object()  # UdpTransport._timeout once the socket is in blocking mode for busy polling
BUSY_POLL_AVAILABLE = _MSG_DONTWAIT != 0
"""Whether :attr:`UdpTransport.busy_poll_s` can be used here (needs ``MSG_DONTWAIT``: Linux, macOS, BSD)."""


class Transport(Protocol):
    """Sends and receives whole datagrams."""

    def send(self, datagram: bytes) -> None:
        """Send one datagram (silently dropped if no peer is known yet)."""

    def receive(self, timeout_s: float) -> bytes:
        """Wait up to ``timeout_s`` for one datagram; raise :class:`LinkTimeout` if none came."""

    def close(self) -> None:
        """Release the socket."""

    def fileno(self) -> int:
        """The socket's file descriptor (for ``select``)."""


class UdpTransport:
    """A UDP socket with a single peer.

    Use :meth:`listen` (wait for a peer, answer it) or :meth:`connect`
    (talk to a known address).  Construction does no I/O; the classmethods do.

    ``busy_poll_s`` (0 by default) makes :meth:`receive` poll the socket in a
    tight loop for up to that long before it sleeps in the kernel.  Lockstep
    runs as fast as possible use it on both ends, each on its own core: the
    peer's answer is then picked up within a microsecond instead of after a
    wake-up from sleep (tens of microseconds across cores), at the price of
    a core kept busy while waiting.  A poll that comes up empty (the peer is
    slow, or has no core to run on because the machine is busy; counted in
    ``busy_poll_misses``) is followed by waits asleep: after each miss the
    number of them doubles (plus one, up to 1023), after each hit it halves,
    so a loaded machine degrades to plain sleeping waits.  Setting it raises
    ``ValueError`` where :data:`BUSY_POLL_AVAILABLE` is false.
    """

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None, *, fixed_peer: bool) -> None:
        self._sock = sock
        self._peer = peer
        self._fixed_peer = fixed_peer
        self._busy_poll_s = 0.0
        self._spin_backoff = 0
        self._spins_skipped = 0
        self.busy_poll_misses = 0
        self._timeout: object = None  # the timeout last applied to the socket; None: none yet
        self._keep_first_peer = False
        self._serves_others = False
        self.dropped_foreign = 0
        self.last_sender: tuple[str, int] | None = None

    @classmethod
    def listen(cls, host: str, port: int, *, keep_first_peer: bool = False, serve_others: bool = False) -> UdpTransport:
        """Bind ``host:port`` (port 0 picks a free one) and answer whoever speaks.

        With ``keep_first_peer`` the first sender becomes the peer :meth:`send`
        sends to; datagrams from anyone else are dropped (counted in
        ``dropped_foreign``), unless ``serve_others``: then they are returned
        too, and the caller tells them apart by :attr:`last_sender` and answers
        them with :meth:`send_to` (an emulator serving several peers at once).
        """
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((host, port))
        transport = cls(sock, None, fixed_peer=False)
        transport._keep_first_peer = keep_first_peer
        transport._serves_others = serve_others
        return transport

    @property
    def serves_others(self) -> bool:
        """Whether datagrams from senders other than the peer are returned (see :meth:`listen`)."""
        return self._serves_others

    @classmethod
    def connect(cls, host: str, port: int) -> UdpTransport:
        """Talk to ``host:port`` from an ephemeral local port."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1" if host.startswith("127.") or host == "localhost" else "0.0.0.0", 0))
        return cls(sock, (socket.gethostbyname(host), port), fixed_peer=True)

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound ``(host, port)``."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where datagrams go, once known."""
        return self._peer

    def fileno(self) -> int:
        """The socket's descriptor (for ``select``)."""
        return self._sock.fileno()

    def lock_peer(self) -> None:
        """Keep the last sender as the only peer from now on; strangers are dropped.

        A signing emulator calls this on the first correctly signed packet, so
        an unsigned stranger cannot take the one peer slot first.
        """
        if self.last_sender is not None:
            self._peer = self.last_sender
            self._keep_first_peer = True

    def set_peer(self, address: tuple[str, int]) -> None:
        """Make ``address`` the peer from now on (as :meth:`lock_peer` does for the last sender)."""
        self._peer = (address[0], address[1])
        self._keep_first_peer = True

    def send(self, datagram: bytes) -> None:
        if self._peer is None:
            return
        try:
            self._sock.sendto(datagram, self._peer)
        except OSError:
            # A peer that went away (ICMP port unreachable) must not crash the
            # sender; the watchdogs upstream notice the silence.
            pass

    def send_to(self, datagram: bytes, address: tuple[str, int]) -> bool:
        """Send one datagram to ``address`` without ever waiting; False if it was not sent.

        For peers other than :attr:`peer`: a full socket buffer drops the
        datagram instead of blocking the caller, as an unreachable peer does.
        """
        try:
            self._sock.sendto(datagram, _MSG_DONTWAIT, address)
        except OSError:
            return False
        return True

    @property
    def busy_poll_s(self) -> float:
        """Longest busy poll per :meth:`receive`, s (0: always sleep in the kernel)."""
        return self._busy_poll_s

    @busy_poll_s.setter
    def busy_poll_s(self, value: float) -> None:
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"busy_poll_s must be a finite number of seconds >= 0, got {value}")
        if value and not BUSY_POLL_AVAILABLE:
            raise ValueError("busy polling needs MSG_DONTWAIT, which this platform lacks")
        self._busy_poll_s = float(value)

    def receive(self, timeout_s: float) -> bytes:
        wait = max(timeout_s, 0.0)
        start = time.monotonic()
        if self._busy_poll_s > 0.0 and wait > 0.0:
            if self._spins_skipped < self._spin_backoff:
                self._spins_skipped += 1
            else:
                data = self._spin(start + min(self._busy_poll_s, wait))
                if data is not None:
                    self._spin_backoff //= 2
                    return data
                # Nothing within the budget: the peer is slow, or has no core to
                # run on (the machine is busy), where spinning only takes the core
                # from it.  Sleep through the next waits, more of them after each miss.
                self.busy_poll_misses += 1
                self._spin_backoff = min(2 * self._spin_backoff + 1, _MAX_SPIN_BACKOFF)
                self._spins_skipped = 0
                wait = max(start + wait - time.monotonic(), 0.0)
        while True:
            if wait != self._timeout:
                self._sock.settimeout(wait)  # 0 makes the socket non-blocking
                self._timeout = wait
            try:
                data, address = self._sock.recvfrom(_MAX_DATAGRAM)
            except (TimeoutError, BlockingIOError):
                raise LinkTimeout(f"no datagram within {max(timeout_s, 0.0):.3f} s") from None
            except ConnectionRefusedError:
                pass  # ICMP from an earlier send to a closed port
            else:
                if self._accept(address):
                    return data
            # ICMP, or a stranger's datagram: wait out the rest of the caller's timeout only.
            wait = max(start + max(timeout_s, 0.0) - time.monotonic(), 0.0)

    def _spin(self, until: float) -> bytes | None:
        """Busy-poll the socket until the wall-clock time ``until``; the datagram, or None."""
        if self._timeout is not _BLOCKING:
            self._sock.settimeout(None)  # blocking mode: MSG_DONTWAIT alone makes each try non-blocking
            self._timeout = _BLOCKING
        recvfrom, clock = self._sock.recvfrom, time.monotonic
        while True:
            try:
                data, address = recvfrom(_MAX_DATAGRAM, _MSG_DONTWAIT)
            except (BlockingIOError, ConnectionRefusedError):  # nothing yet; or ICMP from an earlier send
                pass
            else:
                if self._accept(address):
                    return data
            if clock() >= until:  # also bounds a flood of strangers' datagrams
                return None

    def _accept(self, address: Any) -> bool:
        """Note the sender; False for a stranger on a link that has its peer (the datagram is dropped)."""
        sender = (address[0], address[1])
        self.last_sender = sender
        if self._peer is None or not (self._fixed_peer or self._keep_first_peer):
            self._peer = sender
            return True
        if sender != self._peer:
            if self._serves_others:
                return True
            self.dropped_foreign += 1
            return False
        return True

    def close(self) -> None:
        self._sock.close()


class MemoryTransport:
    """One end of an in-memory datagram pipe (see :func:`memory_pair`); never blocks."""

    def __init__(self, inbox: collections.deque[bytes], outbox: collections.deque[bytes]) -> None:
        self._inbox = inbox
        self._outbox = outbox

    def send(self, datagram: bytes) -> None:
        self._outbox.append(datagram)

    def receive(self, timeout_s: float) -> bytes:
        if not self._inbox:
            raise LinkTimeout("no datagram queued")
        return self._inbox.popleft()

    def close(self) -> None:
        self._inbox.clear()


def memory_pair() -> tuple[MemoryTransport, MemoryTransport]:
    """Two transports joined back to back, for unit tests of code above the link."""
    a: collections.deque[bytes] = collections.deque()
    b: collections.deque[bytes] = collections.deque()
    return MemoryTransport(a, b), MemoryTransport(b, a)


def parse_address(url: str, *, source: str = "--connect") -> tuple[str, str, int]:
    """Split an address into ``(mode, host, port)`` with mode ``"in"`` or ``"out"``.

    Raises
    ------
    ConfigError
        The form is not one of those this module accepts.
    """
    scheme, _, rest = url.partition(":")
    if scheme in ("udpin", "udp", "udpout"):
        mode = "out" if scheme == "udpout" else "in"
        hostport = rest
    elif url.count(":") == 1:
        mode, hostport = "out", url
    else:
        raise ConfigError(
            source,
            "address",
            f"cannot use '{url}'",
            "write udpin:HOST:PORT, udpout:HOST:PORT, HOST:PORT (e.g. 127.0.0.1:14540), tcp:HOST:PORT, "
            "tcpin:HOST:PORT or serial:/dev/ttyACM0:57600",
        )
    host, _, port_text = hostport.rpartition(":")
    if not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ConfigError(source, "address", f"'{url}' has no valid HOST:PORT", "write e.g. udpout:127.0.0.1:14540")
    return mode, host, int(port_text)


def open_transport(url: str) -> UdpTransport | TcpTransport | SerialTransport:
    """Open a transport from an address string (see the module docstring)."""
    scheme, _, rest = url.partition(":")
    if scheme == "serial" or url.startswith("/dev/") or url.upper().startswith("COM"):
        path = rest if scheme == "serial" else url
        device, _, baud_text = path.partition(":") if not path.upper().startswith("COM") or ":" in path else (path, "", "")
        if baud_text and not baud_text.isdigit():
            raise ConfigError("--connect", "address", f"'{url}': baud rate '{baud_text}' is not a number", "write e.g. serial:/dev/ttyACM0:921600")
        return SerialTransport.open(device, int(baud_text or 57600))
    if scheme in ("tcp", "tcpin"):
        host, _, port_text = rest.rpartition(":")
        if not host or not port_text.isdigit():
            raise ConfigError("--connect", "address", f"'{url}' has no valid HOST:PORT", "write e.g. tcp:127.0.0.1:5760")
        try:
            if scheme == "tcp":
                return TcpTransport.connect(host, int(port_text))
            return TcpTransport.accept(host, int(port_text))
        except OSError as exc:
            raise ConfigError("--connect", "address", f"cannot open '{url}' ({exc.strerror or exc})",
                              "check that the vehicle (or SITL) serves TCP there") from exc
    mode, host, port = parse_address(url)
    try:
        if mode == "in":
            return UdpTransport.listen(host, port)
        return UdpTransport.connect(host, port)
    except OSError as exc:
        raise ConfigError("--connect", "address", f"cannot open '{url}' ({exc.strerror or exc})", "check the host and port") from exc
