"""``sim-fault-proxy``: the emulator's link faults between ``flight`` and any MAVLink endpoint.

It sits between a ground side (``--listen``, where ``flight --connect`` points) and a
vehicle side (``--to``: the emulator, PX4 SITL, ArduCopter SITL, a radio's UDP
bridge), in real time, and applies the same seeded link faults as ``sim-vehicle``
(:mod:`sim_vehicle.faults`, ``--link-*``): up is ground to vehicle, down is vehicle
to ground.

* **UDP** (``--listen udpin:HOST:PORT --to udpout:HOST:PORT``): faults act on whole
  datagrams.  The ground side is whoever last spoke to the listening port.  A vehicle
  that sends first to a known port (PX4 SITL's offboard link sends to 14540) is
  reached with ``--to udpin:HOST:PORT``: the proxy listens there and answers whoever
  spoke last.
* **TCP** (``--listen tcpin:HOST:PORT --to tcp:HOST:PORT``, as for ArduCopter SITL on
  5760): the streams are cut into whole MAVLink frames (checked against the dialect's
  CRC, so the cut resynchronises after garbage) and the
  faults act on each frame, or on each run of garbage between frames: a frame is
  delivered whole or not at all, and corruption spares its first three bytes (magic,
  length, flags), so the stream's framing survives.  UDP and TCP sides mix freely.

Every wait is bounded: the ground side must speak (UDP) or connect (TCP), and a TCP
vehicle must accept, within ``--wait`` seconds (a countdown line every few seconds,
then exit status 1 naming what never came).  Counters are printed every
``--report-every`` seconds and at the end; SIGTERM and Ctrl-C end it cleanly (exit
status 0), as does either TCP side closing.  Bad options: exit status 2.
"""

from __future__ import annotations

import argparse
import math
import select
import signal
import socket
import sys
import time
from collections.abc import Sequence
from types import FrameType

from pymavlink.dialects.v20 import ardupilotmega as dialect

from flight.errors import ConfigError
from sim_vehicle.faults import (
    LinkFaultConfig,
    LinkFaults,
    add_link_options,
    link_config_from_args,
    link_rng,
)

try:
    from fastcrc import crc16 as _crc16

    def _x25(data: bytes | bytearray | memoryview) -> int:
        return int(_crc16.mcrf4xx(bytes(data)))
except ImportError:  # pragma: no cover - fastcrc is a declared dependency

    def _x25(data: bytes | bytearray | memoryview) -> int:
        return int(dialect.x25crc(bytearray(data)).crc)


__all__ = ["FrameCutter", "build_parser", "main"]

_MAX_DATAGRAM = 65535
_CRC_EXTRA = {msg_id: cls.crc_extra for msg_id, cls in dialect.mavlink_map.items()}
_HEADER_KEPT = 3  # a stream frame's magic, length and flags: never corrupted
# Longest sleep in select: a signal's handler runs at once, but select resumes its wait
# (PEP 475), so the stop flag is looked at least this often.
_POLL_S = 0.1


class FrameCutter:
    """Cuts a MAVLink byte stream into whole frames and the garbage between them.

    :meth:`feed` returns ``(chunk, is_frame)`` in stream order; an incomplete frame at
    the end waits for the next call.  A frame must be of a message the dialect
    (ArduPilot's, a superset of common) knows and pass its CRC, else its first byte
    counts as garbage and the cut resynchronises: a frame of an unknown message travels
    as one run of garbage (whole, unless it is split across reads).
    """

    def __init__(self) -> None:
        self._buffer = bytearray()

    @property
    def waiting(self) -> int:
        """Bytes held back: the start of a frame whose tail has not come yet."""
        return len(self._buffer)

    def feed(self, data: bytes) -> list[tuple[bytes, bool]]:
        """Append ``data`` to the stream; the whole frames and garbage runs now complete."""
        buf = self._buffer
        buf += data
        out: list[tuple[bytes, bool]] = []
        i, n = 0, len(buf)
        garbage_start = -1
        while i < n:
            magic = buf[i]
            size = _frame_size(buf, i)
            if size is None:
                if magic in (0xFD, 0xFE) and n - i < 3:
                    break  # a header still arriving
                if garbage_start < 0:
                    garbage_start = i
                i += 1
                continue
            if n - i < size:
                break
            if not _crc_ok(buf, i, size):
                if garbage_start < 0:
                    garbage_start = i
                i += 1
                continue
            if garbage_start >= 0:
                out.append((bytes(buf[garbage_start:i]), False))
                garbage_start = -1
            out.append((bytes(buf[i : i + size]), True))
            i += size
        if garbage_start >= 0:
            out.append((bytes(buf[garbage_start:i]), False))
        del buf[:i]
        return out


def _frame_size(buf: bytearray, i: int) -> int | None:
    """The size of the frame starting at ``i`` from its header, or None if no frame starts there."""
    n = len(buf)
    magic = buf[i]
    if magic == 0xFD and n - i >= 3:
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
    if magic == 0xFE and n - i >= 2:
        return 8 + buf[i + 1]
    return None


def _crc_ok(buf: bytearray, i: int, size: int) -> bool:
    """Whether the frame at ``i`` is of a message the dialect knows and passes its CRC."""
    if buf[i] == 0xFD:
        msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
        end = i + 10 + buf[i + 1]
    else:
        msg_id = buf[i + 5]
        end = i + 6 + buf[i + 1]
    extra = _CRC_EXTRA.get(msg_id)
    if extra is None:
        return False  # not a message of the dialect: more likely a magic byte inside garbage
    crc = _x25(bytes(buf[i + 1 : end]) + bytes((extra,)))
    return crc == buf[end] | (buf[end + 1] << 8)


class _Side:
    """One side of the proxy: a socket, and how it turns bytes into items and back."""

    def __init__(self, name: str, url: str, sock: socket.socket, *, stream: bool, fixed_peer: tuple[str, int] | None,
                 listening: bool) -> None:
        self.name = name
        self.url = url
        self.sock = sock
        self.stream = stream
        self.peer = fixed_peer
        self._fixed = fixed_peer is not None
        self.listening = listening  # TCP: still to accept its one client
        self.cutter = FrameCutter()
        self.closed = False
        self.unsendable = 0  # datagrams for a UDP side that has not spoken yet

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self) -> list[tuple[bytes, bool]]:
        """What came, as items ``(bytes, is_frame)`` (UDP: whole datagrams, never frames)."""
        if self.stream:
            try:
                data = self.sock.recv(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return []
            except OSError:
                data = b""
            if not data:
                self.closed = True
                return []
            return self.cutter.feed(data)
        items: list[tuple[bytes, bool]] = []
        while True:
            try:
                data, sender = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return items
            except OSError:  # e.g. ICMP port unreachable from an earlier send: nothing to read
                return items
            if self._fixed:
                if sender != self.peer:
                    continue
            else:
                self.peer = sender  # answer whoever spoke last
            items.append((data, False))

    def send(self, data: bytes) -> None:
        """Send an item on (UDP: to the peer, if known; TCP: onto the stream)."""
        try:
            if self.stream:
                self.sock.sendall(data)
            elif self.peer is not None:
                self.sock.sendto(data, self.peer)
            else:
                self.unsendable += 1
        except BlockingIOError:
            self.unsendable += 1
        except OSError:
            if self.stream:
                self.closed = True
            else:
                self.unsendable += 1


def _address(url: str, option: str, schemes: tuple[str, ...]) -> tuple[str, str, int]:
    scheme, _, rest = url.partition(":")
    host, _, port_text = rest.rpartition(":")
    if scheme not in schemes or not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        forms = " or ".join(f"{s}:HOST:PORT" for s in schemes)
        raise ConfigError(option, option.lstrip("-"), f"cannot use '{url}'",
                          f"write {forms}, e.g. {schemes[0]}:127.0.0.1:{14560 if option == '--listen' else 14540}")
    return scheme, host, int(port_text)


def _open_listen(url: str) -> _Side:
    scheme, host, port = _address(url, "--listen", ("udpin", "tcpin"))
    if scheme == "udpin":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((host, port))
        sock.setblocking(False)
        return _Side("ground", url, sock, stream=False, fixed_peer=None, listening=False)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(1)
    return _Side("ground", url, sock, stream=True, fixed_peer=None, listening=True)


def _open_to(url: str) -> tuple[str, str, int]:
    return _address(url, "--to", ("udpout", "udpin", "tcp"))


def build_parser() -> argparse.ArgumentParser:
    """The ``sim-fault-proxy`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="sim-fault-proxy",
        description=(
            "Seeded MAVLink link faults between a ground side (flight) and a vehicle (the emulator, PX4 or "
            "ArduCopter SITL, a radio bridge), in real time: loss, bursts, delay, jitter, reordering, duplication, "
            "corruption. UDP: whole datagrams. TCP: whole MAVLink frames cut from the stream."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--listen", required=True, metavar="udpin:HOST:PORT|tcpin:HOST:PORT",
                        help="where the ground side (flight --connect) talks to the proxy (port 0: a free one, printed)")
    parser.add_argument("--to", required=True, metavar="udpout:HOST:PORT|udpin:HOST:PORT|tcp:HOST:PORT",
                        help="the vehicle: send there (udpout), listen there for it (udpin), or connect (tcp)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every fault draw (same seed, same draws)")
    parser.add_argument("--wait", type=float, default=60.0, metavar="S",
                        help="longest wait for the ground side to speak or connect, and for a TCP vehicle to accept")
    parser.add_argument("--report-every", type=float, default=5.0, metavar="S", help="print the counters this often")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after this long")
    add_link_options(parser)
    return parser


class _Proxy:
    """The loop: read both sides, pass each item through its direction's faults, send what is due."""

    def __init__(self, ground: _Side, config: LinkFaultConfig, seed: int) -> None:
        self.ground = ground
        self.vehicle: _Side | None = None
        self.config = config
        self.up: LinkFaults[None] | None = LinkFaults(config, link_rng(seed, "up")) if config.acts_on("up") else None
        self.down: LinkFaults[None] | None = (LinkFaults(config, link_rng(seed, "down"))
                                              if config.acts_on("down") else None)
        self.passed_up = 0
        self.passed_down = 0
        self.stop_requested = False
        self.pending: list[tuple[bytes, bool]] = []  # what the ground side sent first
        self._start = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._start

    def counters(self) -> str:
        up = self.up.counts.describe() if self.up is not None else f"no faults, {self.passed_up} passed"
        down = self.down.counts.describe() if self.down is not None else f"no faults, {self.passed_down} passed"
        unsent = [f"{side.unsendable} unsent to the {side.name} side (it has not spoken yet, or its buffer was full)"
                  for side in (self.vehicle, self.ground) if side is not None and side.unsendable]
        return f"up {up}; down {down}" + "".join(f"; {text}" for text in unsent)

    def wait_for_ground(self, wait_s: float, report_s: float) -> str | None:
        """Wait, bounded, for the ground side: the first datagram (UDP) or its connection (TCP).

        Returns None once it came, else what never came.
        """
        ground = self.ground
        deadline = time.monotonic() + wait_s
        next_line = time.monotonic() + min(report_s, wait_s)
        what = "no TCP connection from the ground side" if ground.listening else "no datagram from the ground side"
        while not self.stop_requested:
            now = time.monotonic()
            if now >= deadline:
                return f"{what} on {ground.url} within {wait_s:g} s (is flight --connect pointed at it?)"
            if now >= next_line:
                print(f"sim-fault-proxy: waiting for the ground side on {ground.url}: {deadline - now:.0f} s left",
                      flush=True)
                next_line = now + report_s
            ready, _, _ = select.select([ground.sock], [], [], max(0.0, min(deadline, next_line, now + _POLL_S) - now))
            if not ready:
                continue
            if ground.listening:
                client, _ = ground.sock.accept()
                ground.sock.close()
                client.setblocking(False)
                ground.sock = client
                ground.listening = False
                return None
            items = ground.receive()
            if items:
                self.pending = items
                return None
        return None

    def connect_vehicle(self, url: str, wait_s: float) -> str | None:
        """Open the vehicle side; None once open, else what failed."""
        scheme, host, port = _open_to(url)
        if scheme == "udpout":
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            target = (socket.gethostbyname(host), port)
            sock.bind(("127.0.0.1" if target[0].startswith("127.") else "0.0.0.0", 0))
            sock.setblocking(False)
            self.vehicle = _Side("vehicle", url, sock, stream=False, fixed_peer=target, listening=False)
            return None
        if scheme == "udpin":
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((host, port))
            sock.setblocking(False)
            self.vehicle = _Side("vehicle", url, sock, stream=False, fixed_peer=None, listening=False)
            return None
        deadline = time.monotonic() + wait_s
        last_error = ""
        while not self.stop_requested:
            try:
                sock = socket.create_connection((host, port), timeout=max(0.1, min(2.0, deadline - time.monotonic())))
            except OSError as exc:
                last_error = exc.strerror or str(exc)
                if time.monotonic() >= deadline:
                    return f"the vehicle at {url} did not accept within {wait_s:g} s ({last_error})"
                time.sleep(0.2)  # the vehicle (e.g. SITL) may still be starting: try again
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            self.vehicle = _Side("vehicle", url, sock, stream=True, fixed_peer=None, listening=False)
            return None
        return None

    def run(self, report_s: float, duration_s: float | None) -> None:
        ground, vehicle = self.ground, self.vehicle
        assert vehicle is not None
        if ground.stream:
            ground.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._offer(self.up, vehicle, self.pending, up=True)
        next_report = time.monotonic() + report_s
        end = math.inf if duration_s is None else time.monotonic() + duration_s
        while not self.stop_requested and not ground.closed and not vehicle.closed:
            wall = time.monotonic()
            if wall >= end:
                break
            if wall >= next_report:
                print(f"sim-fault-proxy t={self.now():.1f} s: {self.counters()}", flush=True)
                next_report = wall + report_s
            due = min(self.up.next_due_s if self.up is not None else math.inf,
                      self.down.next_due_s if self.down is not None else math.inf)
            timeout = max(0.0, min(next_report, end, wall + _POLL_S) - wall)
            if due < math.inf:
                timeout = max(0.0, min(timeout, due - self.now()))
            try:
                ready, _, _ = select.select([ground.sock, vehicle.sock], [], [], timeout)
            except InterruptedError:
                continue
            if ground.sock in ready:
                self._offer(self.up, vehicle, ground.receive(), up=True)
            if vehicle.sock in ready:
                self._offer(self.down, ground, vehicle.receive(), up=False)
            self._release()

    def _offer(self, faults: LinkFaults[None] | None, to: _Side, items: list[tuple[bytes, bool]], *,
               up: bool) -> None:
        if faults is None:
            for data, _ in items:
                to.send(data)
            if up:
                self.passed_up += len(items)
            else:
                self.passed_down += len(items)
            return
        now = self.now()
        for data, is_frame in items:
            faults.push(data, None, now, corrupt_from=_HEADER_KEPT if is_frame else 0)
        self._release()

    def _release(self) -> None:
        now = self.now()
        vehicle = self.vehicle
        assert vehicle is not None
        if self.up is not None:
            for data, _ in self.up.pop_due(now):
                vehicle.send(data)
        if self.down is not None:
            for data, _ in self.down.pop_due(now):
                self.ground.send(data)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sim-fault-proxy``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        config = link_config_from_args(args)
        for option, value in (("--wait", args.wait), ("--report-every", args.report_every)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(option, option.lstrip("-"), f"must be > 0 s, got {value}", f"give e.g. {option} 5")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ConfigError("--duration", "duration", f"must be > 0 s, got {args.duration}", "give e.g. 60")
        _open_to(args.to)  # validates the form before anything opens
        ground = _open_listen(args.listen)
    except ConfigError as exc:
        print(f"sim-fault-proxy: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sim-fault-proxy: error: cannot listen on {args.listen}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    proxy = _Proxy(ground, config, args.seed)

    def stop(signum: int, frame: FrameType | None) -> None:
        proxy.stop_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    host, port = ground.sock.getsockname()[:2]
    scheme = args.listen.partition(":")[0]
    print(f"sim-fault-proxy listening on {scheme}:{host}:{port} -> {args.to} (link faults {config.describe()}, "
          f"seed {args.seed})", flush=True)
    status = 0
    try:
        missing = proxy.wait_for_ground(args.wait, args.report_every)
        if missing is None and not proxy.stop_requested:
            missing = proxy.connect_vehicle(args.to, args.wait)
        if missing is not None:
            print(f"sim-fault-proxy: error: {missing}", file=sys.stderr, flush=True)
            status = 1
        elif not proxy.stop_requested:
            proxy.run(args.report_every, args.duration)
            for side in (proxy.ground, proxy.vehicle):
                if side is not None and side.closed:
                    print(f"sim-fault-proxy: the {side.name} side ({side.url}) closed the connection", flush=True)
    except OSError as exc:
        print(f"sim-fault-proxy: error: {exc.strerror or exc}", file=sys.stderr, flush=True)
        status = 1
    finally:
        for side in (proxy.ground, proxy.vehicle):
            if side is not None:
                side.sock.close()
    print(f"sim-fault-proxy stopped at t={proxy.now():.1f} s: {proxy.counters()}", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
