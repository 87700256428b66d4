"""Datagram transports under the MAVLink link: UDP, and an in-memory pair for unit tests.

A transport moves whole datagrams.  It knows nothing of MAVLink; the link
(:mod:`flight.link`) sits on top.  Address forms follow pymavlink's:

* ``udpin:HOST:PORT``  listen there; reply to whichever peer spoke last;
* ``udpout:HOST:PORT`` send there (from an ephemeral local port) and read replies;
* ``udp:HOST:PORT``    the same as ``udpin`` (pymavlink's meaning);
* ``HOST:PORT``        the same as ``udpout`` here: the common case of flying
  a vehicle or emulator that listens on a known port (PX4 SITL offers 14540).
"""

from __future__ import annotations

import collections
import socket
from typing import Protocol

from flight.errors import ConfigError, LinkTimeout

__all__ = ["MemoryTransport", "Transport", "UdpTransport", "memory_pair", "open_transport", "parse_address"]

_MAX_DATAGRAM = 65535


class Transport(Protocol):
    """Sends and receives whole datagrams."""

    def send(self, datagram: bytes) -> None:
        """Send one datagram (silently dropped if no peer is known yet)."""

    def receive(self, timeout_s: float) -> bytes:
        """Wait up to ``timeout_s`` for one datagram; raise :class:`LinkTimeout` if none came."""

    def close(self) -> None:
        """Release the socket."""


class UdpTransport:
    """A UDP socket with a single peer.

    Use :meth:`listen` (wait for a peer, answer it) or :meth:`connect`
    (talk to a known address).  Construction does no I/O; the classmethods do.
    """

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None, *, fixed_peer: bool) -> None:
        self._sock = sock
        self._peer = peer
        self._fixed_peer = fixed_peer
        self._timeout: float | None = None  # no timeout applied yet (any float differs)
        self._keep_first_peer = False
        self.dropped_foreign = 0

    @classmethod
    def listen(cls, host: str, port: int, *, keep_first_peer: bool = False) -> UdpTransport:
        """Bind ``host:port`` (port 0 picks a free one) and answer whoever speaks.

        With ``keep_first_peer`` the first sender becomes the only peer and
        datagrams from anyone else are dropped (an emulator serves one client).
        """
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((host, port))
        transport = cls(sock, None, fixed_peer=False)
        transport._keep_first_peer = keep_first_peer
        return transport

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

    def send(self, datagram: bytes) -> None:
        if self._peer is None:
            return
        try:
            self._sock.sendto(datagram, self._peer)
        except OSError:
            # A peer that went away (ICMP port unreachable) must not crash the
            # sender; the watchdogs upstream notice the silence.
            pass

    def receive(self, timeout_s: float) -> bytes:
        if timeout_s != self._timeout:
            self._sock.settimeout(max(timeout_s, 0.0))
            self._timeout = timeout_s
        while True:
            try:
                data, address = self._sock.recvfrom(_MAX_DATAGRAM)
            except (TimeoutError, BlockingIOError):  # timeout <= 0 makes the socket non-blocking
                raise LinkTimeout(f"no datagram within {timeout_s:.3f} s") from None
            except ConnectionRefusedError:
                continue  # ICMP from an earlier send to a closed port; keep waiting
            sender = (address[0], address[1])
            if self._peer is None or not (self._fixed_peer or self._keep_first_peer):
                self._peer = sender
            elif sender != self._peer:
                self.dropped_foreign += 1
                continue  # a stranger on a link that has its peer: ignore
            return data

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
            "write udpin:HOST:PORT, udpout:HOST:PORT or HOST:PORT (e.g. 127.0.0.1:14540)",
        )
    host, _, port_text = hostport.rpartition(":")
    if not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ConfigError(source, "address", f"'{url}' has no valid HOST:PORT", "write e.g. udpout:127.0.0.1:14540")
    return mode, host, int(port_text)


def open_transport(url: str) -> UdpTransport:
    """Open a UDP transport from an address string (see the module docstring)."""
    mode, host, port = parse_address(url)
    try:
        if mode == "in":
            return UdpTransport.listen(host, port)
        return UdpTransport.connect(host, port)
    except OSError as exc:
        raise ConfigError("--connect", "address", f"cannot open '{url}' ({exc.strerror or exc})", "check the host and port") from exc
