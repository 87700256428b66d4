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
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from flight.errors import LinkTimeout
from sim_vehicle.emulator import MAX_PEERS

if TYPE_CHECKING:
    from flight.mavlink.transport import UdpTransport
    from sim_vehicle.emulator import EmulatorStats, VehicleSim
    from sim_vehicle.inbound import Inbound
    from sim_vehicle.telemetry import Link, Telemetry

__all__ = ["GcsPort", "VehiclePort"]

log = logging.getLogger(__name__)

_GCS_DATAGRAMS_PER_TICK = 64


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
        if sender is not None and self.locked and sender != transport.peer:
            replied = self._handle_other(data, sender)
        else:
            replied = self._handle_peer(data, sender)
        if replied:
            self._time_peer_known = True
        return replied

    def flush(self) -> None:
        """Send the link's outbox: to its peer, and the same datagram to the port's other peers."""
        outbox = self.link.outbox
        if outbox:
            if self._outages and self.in_outage():
                self._stats.outage_dropped += len(outbox)
            else:
                datagram = b"".join(outbox)
                self.transport.send(datagram)
                if self._others:
                    send_to = self.transport.send_to
                    for address in self._others:
                        send_to(datagram, address)
            outbox.clear()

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
            self.transport.send(b"".join(answers))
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
            transport.send_to(b"".join(answers), sender)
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
