"""Who the emulator serves: the vehicle port's peers and the GCS link, as PX4 SITL serves them.

The vehicle port (``--listen``, :class:`VehiclePort`) is one link with one
telemetry schedule: its first peer (with a signing key, the first whose
packet is correctly signed) is the link's peer, and every other peer that
speaks there (up to :data:`sim_vehicle.emulator.MAX_PEERS`) gets the same
telemetry datagrams.  Commands and parameter requests are answered to the
peer that sent them; STATUSTEXT goes to all.  In lockstep only the time
peer's TIMESYNC reply ends a tick's wait: the first peer on the vehicle port
to echo one (normally the link's first peer).  Other peers never hold a
tick: sends to them never wait (a full buffer drops the datagram).

The GCS link (:class:`GcsPort`, PX4 SITL's link to 14550) is a socket and a
schedule of its own, read without waiting once per tick.

With a signing key a peer counts only once a packet of its is correctly
signed, so an unsigned stranger cannot take the link's peer slot.  During a
scheduled link outage all traffic is dropped both ways.

Link faults (:mod:`sim_vehicle.faults`, ``config.link_faults``) act on the vehicle
port's traffic, one model per direction, on the port's clock (see
:meth:`VehiclePort.set_clock`).  In real time they act on whole datagrams.  In
lockstep the TIMESYNC tick exchange is the simulation's clock, not the radio: the
tick request and every TIMESYNC from the peer always pass, first in their datagram,
and the faults act on each of the other MAVLink frames (telemetry, poses, acks in;
setpoints and commands out), delayed ones leaving or applying at a later tick.  The
GCS link has no faults.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from flight.errors import LinkTimeout
from flight.mavlink.wire import split_frames
from sim_vehicle.emulator import MAX_PEERS
from sim_vehicle.faults import LinkFaults, link_rng

if TYPE_CHECKING:
    from flight.mavlink.transport import UdpTransport
    from sim_vehicle.emulator import EmulatorStats, VehicleSim
    from sim_vehicle.inbound import Inbound
    from sim_vehicle.telemetry import Link, Telemetry

__all__ = ["GcsPort", "VehiclePort"]

log = logging.getLogger(__name__)

_GCS_DATAGRAMS_PER_TICK = 64
_TIMESYNC = 111

# Where a datagram goes once the down faults release it: to the link's peer and the
# port's other peers (None), to the link's peer alone, or to one address.
_EVERYONE = None
_PEER = "peer"
Destination = tuple[str, int] | str | None


def _msg_id(frame: bytes | bytearray) -> int:
    """The message id of a whole frame (MAVLink 2 or 1)."""
    if frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5]


class VehiclePort:
    """The vehicle port: its peers, what each datagram from them does, and the link's sends.

    Parameters
    ----------
    transport:
        A listening UDP transport (it answers the first peer that speaks; with
        ``serve_others`` the other peers that speak there are served too).
    link:
        The vehicle link (codec, outbox, schedule).
    inbound:
        Applies the packets.
    sim, stats:
        The simulated vehicle (its time decides outages) and the run's counters.
    """

    def __init__(self, transport: UdpTransport, link: Link, inbound: Inbound, sim: VehicleSim,
                 stats: EmulatorStats) -> None:
        self.transport = transport
        self.link = link
        self._inbound = inbound
        self._sim = sim
        self._stats = stats
        self._outages = bool(sim.config.link_outages)
        self.locked = sim.config.signing_key is None
        """Whether the link's peer is chosen (with a key: once a packet is correctly signed)."""
        # Other peers on the vehicle port (address -> packets), only with a transport that returns them.
        self._serves_others = bool(getattr(transport, "serves_others", False))
        self._others: dict[tuple[str, int], int] = {}
        self._peer_seen = False  # the link's peer is counted in stats.peers
        self._time_peer_known = False  # a TIMESYNC reply from the vehicle port has been seen
        faults = sim.config.link_faults
        seed = sim.config.seed
        self._up: LinkFaults[tuple[str, int] | None] | None = None
        self._down: LinkFaults[Destination] | None = None
        if faults.acts_on("up"):
            self._up = LinkFaults(faults, link_rng(seed, "up"))
            self._up.counts = stats.link_up
        if faults.acts_on("down"):
            self._down = LinkFaults(faults, link_rng(seed, "down"))
            self._down.counts = stats.link_down
        self._frames = False  # lockstep: faults act on frames, the tick exchange passes
        self._clock: Callable[[], float] = lambda: sim.time_s

    @property
    def faulty(self) -> bool:
        """Whether link faults act on this port."""
        return self._up is not None or self._down is not None

    def set_clock(self, clock: Callable[[], float], *, lockstep: bool) -> None:
        """The link faults' clock, s, and the mode: in lockstep they act on frames, else on datagrams."""
        self._clock = clock
        self._frames = lockstep

    def clock_s(self) -> float:
        """The link faults' clock now, s."""
        return self._clock()

    @property
    def next_due_s(self) -> float:
        """When a delayed datagram is next due, on the port's clock, s (``inf``: none waits)."""
        due = math.inf
        if self._up is not None:
            due = self._up.next_due_s
        if self._down is not None:
            due = min(due, self._down.next_due_s)
        return due

    def in_outage(self) -> bool:
        """Whether a scheduled link outage holds now."""
        return self._outages and self._sim.config.in_outage(self._sim.time_s)

    def handle(self, data: bytes) -> bool:
        """Apply every packet of a datagram just received; True if it held the awaited tick reply."""
        stats = self._stats
        if self._outages and self.in_outage():
            stats.outage_dropped += 1
            return False
        transport = self.transport
        sender = transport.last_sender if self._serves_others else None  # None: one peer only
        if self._up is not None:
            return self._handle_faulty(data, sender)
        return self._dispatch(data, sender)

    def _dispatch(self, data: bytes, sender: tuple[str, int] | None) -> bool:
        transport = self.transport
        if sender is not None and self.locked and sender != transport.peer:
            replied = self._handle_other(data, sender)
        else:
            replied = self._handle_peer(data, sender)
        if replied:
            self._time_peer_known = True
        return replied

    def flush(self, tick: bytes | None = None) -> None:
        """Send the link's outbox: to its peer, and the same datagram to the port's other peers.

        ``tick``: the lockstep TIMESYNC request, sent with the outbox (after it; first with link faults).
        """
        outbox = self.link.outbox
        if tick is not None:
            if self._down is not None:
                self._flush_faulty(tick)
                return
            outbox.append(tick)
        elif self._down is not None:
            self._flush_faulty(None)
            return
        if outbox:
            if self._outages and self.in_outage():
                self._stats.outage_dropped += len(outbox)
            else:
                self._send(b"".join(outbox), _EVERYONE)
            outbox.clear()

    def release(self) -> bool:
        """Send and apply what the link faults hold that is due now; True if it held the awaited tick reply."""
        now = self._clock()
        replied = False
        if self._up is not None:
            for data, sender in self._up.pop_due(now):
                replied = self._dispatch(data, sender) or replied
        if self._down is not None:
            for data, destination in self._down.pop_due(now):
                self._send(data, destination)
        return replied

    def _send(self, datagram: bytes, destination: Destination) -> None:
        transport = self.transport
        if destination is _EVERYONE:
            transport.send(datagram)
            if self._others:
                send_to = transport.send_to
                for address in self._others:
                    send_to(datagram, address)
        elif destination == _PEER:
            transport.send(datagram)
        elif isinstance(destination, tuple):
            transport.send_to(datagram, destination)

    def _send_down(self, datagram: bytes, destination: Destination) -> None:
        """An answer sent at once: through the down faults if there are any."""
        down = self._down
        if down is None:
            self._send(datagram, destination)
            return
        now = self._clock()
        if self._frames:
            frames, _ = split_frames(datagram)
            for frame in frames:
                down.push(bytes(frame), destination, now)
        else:
            down.push(datagram, destination, now)
        for data, where in down.pop_due(now):
            self._send(data, where)

    def _flush_faulty(self, tick: bytes | None) -> None:
        """The outbox through the down faults (and the tick, which always passes, first)."""
        down = self._down
        assert down is not None
        outbox = self.link.outbox
        if self._outages and self.in_outage():
            self._stats.outage_dropped += len(outbox) + (tick is not None)
            outbox.clear()
            return
        now = self._clock()
        if self._frames:
            for frame in outbox:
                down.push(frame, _EVERYONE, now)
            outbox.clear()
            released = down.pop_due(now)
            datagram = [tick] if tick is not None else []
            for data, destination in released:
                if destination is _EVERYONE:
                    datagram.append(data)
                else:
                    self._send(data, destination)
            if datagram:
                self._send(b"".join(datagram), _EVERYONE)
            return
        if tick is not None:
            outbox.append(tick)
        if outbox:
            down.push(b"".join(outbox), _EVERYONE, now)
            outbox.clear()
        for data, destination in down.pop_due(now):
            self._send(data, destination)

    def _handle_faulty(self, data: bytes, sender: tuple[str, int] | None) -> bool:
        """A datagram through the up faults (lockstep: frame by frame, the TIMESYNC ones passing first)."""
        up = self._up
        assert up is not None
        now = self._clock()
        if not self._frames:
            up.push(data, sender, now)
            return self.release()
        frames, garbage = split_frames(data)
        self._stats.bad_packets += garbage
        ticks: list[bytes] = []
        for frame in frames:
            if _msg_id(frame) == _TIMESYNC:
                ticks.append(bytes(frame))
            else:
                up.push(bytes(frame), sender, now)
        replied = self._dispatch(b"".join(ticks), sender) if ticks else False
        return self.release() or replied

    def drain(self) -> None:
        """Drop whatever waits on the port (the radio is out)."""
        while True:
            try:
                self.transport.receive(0.0)
            except LinkTimeout:
                return
            self._stats.outage_dropped += 1

    def _handle_peer(self, data: bytes, sender: tuple[str, int] | None) -> bool:
        stats = self._stats
        link = self.link
        packets, signed = link.codec.decode(data, stats)
        if not self.locked:
            # Signing: the first correctly signed packet chooses the peer.
            if not signed:
                return False
            self.transport.lock_peer()
            self.locked = True
        if not self._peer_seen and packets:
            self._peer_seen = True
            stats.peers += 1
        if not self._others:
            return self._inbound.apply(packets, sender, link, link.outbox)
        # Other peers get the link's datagrams: the peer's own answers go to it alone.
        answers: list[bytes] = []
        replied = self._inbound.apply(packets, sender, link, answers)
        if answers:
            self._send_down(b"".join(answers), _PEER)
        return replied

    def _handle_other(self, data: bytes, sender: tuple[str, int]) -> bool:
        """A datagram from another peer on the vehicle port: answered to it alone.

        True only if it echoed the awaited tick and no peer had yet: it becomes the time peer.
        """
        stats = self._stats
        link = self.link
        packets, signed = link.codec.decode(data, stats)
        others = self._others
        if sender not in others:
            if not packets or (link.codec.mav.signing.secret_key is not None and not signed):
                return False  # garbage, or unsigned with a key: counted by decode, no peer
            if len(others) + 1 >= MAX_PEERS:
                stats.peers_refused += len(packets)
                return False
            others[sender] = 0
            stats.peers += 1
            log.info("peer %s:%d on the vehicle port (%d peers)", *sender, len(others) + 1)
        others[sender] += len(packets)
        answers: list[bytes] = []
        echoed = self._inbound.apply(packets, sender, link, answers)
        transport = self.transport
        if answers:
            self._send_down(b"".join(answers), sender)
        if not echoed or self._time_peer_known:
            return False
        # The first peer to echo a tick follows the emulator's time: it becomes the link's peer.
        previous = transport.peer
        transport.set_peer(sender)
        del others[sender]
        if previous is not None:
            others[previous] = 0
        log.info("time peer %s:%d (it answers the lockstep TIMESYNC)", *sender)
        return True


class GcsPort:
    """The GCS link: a transport connected to a ground station, served once per tick.

    Parameters
    ----------
    transport:
        Connected to the ground station's address; served whether or not it has spoken.
    link:
        The GCS link (codec, outbox, its own schedule).
    inbound, telemetry:
        Apply its packets; queue its streams.
    sim, stats:
        The simulated vehicle and the run's counters.
    """

    def __init__(self, transport: UdpTransport, link: Link, inbound: Inbound, telemetry: Telemetry,
                 sim: VehicleSim, stats: EmulatorStats) -> None:
        self._transport = transport
        self.link = link
        self._inbound = inbound
        self._telemetry = telemetry
        self._sim = sim
        self._stats = stats
        self._outages = bool(sim.config.link_outages)
        self._spoke = False

    def serve(self) -> None:
        """The GCS link's tick: read what it sent (without waiting), then send it what is due."""
        link, transport, stats = self.link, self._transport, self._stats
        out = self._outages and self._sim.config.in_outage(self._sim.time_s)
        signing = link.codec.mav.signing.secret_key is not None
        for _ in range(_GCS_DATAGRAMS_PER_TICK):  # a flood cannot hold the tick
            try:
                data = transport.receive(0.0)
            except LinkTimeout:
                break
            if out:
                stats.outage_dropped += 1
                continue
            packets, signed = link.codec.decode(data, stats)
            if signing and not signed:
                continue  # counted by decode
            if packets and not self._spoke:
                self._spoke = True
                stats.peers += 1
                log.info("ground station on the GCS link")
            stats.gcs_packets += len(packets)
            self._inbound.apply(packets, link, link, link.outbox)  # a TIMESYNC echo from here never ends a tick
        t = self._sim.time_s
        if t + 1e-9 >= link.next_due:
            self._telemetry.queue_due(link, t)
        if link.outbox:
            if out:
                stats.outage_dropped += len(link.outbox)
            else:
                transport.send(b"".join(link.outbox))
            link.outbox.clear()
