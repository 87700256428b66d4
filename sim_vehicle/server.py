"""The emulator as a MAVLink endpoint: simulation ticks, telemetry, and the two time modes.

:class:`VehicleSim` is the simulated vehicle (dynamics, autopilot, mocap) with
no I/O: :meth:`VehicleSim.tick` advances it by one communication period.
:class:`EmulatorServer` puts it behind a UDP socket:

* **real time**: ticks follow the monotonic clock (scaled by ``speed``);
  incoming packets are handled as they arrive;
* **lockstep**: the emulator is the time master.  After each tick it sends
  its telemetry, then a TIMESYNC request carrying the simulated time
  (``tc1 = 0``, ``ts1`` = time in ns), and waits, bounded by
  ``lockstep_timeout_s`` of wall time, for the TIMESYNC reply echoing that
  ``ts1``; everything the peer sent before the reply is applied at that
  simulated time.  Only standard MAVLink messages are used.  If the peer
  falls silent the emulator paces itself in real time until it answers again,
  so its failsafes still run.

Outgoing packets of one tick leave in one datagram, as PX4 batches them.

The server composes the parts, each in its module: the run and the simulated
vehicle (:mod:`sim_vehicle.emulator`), the codec of every message
(:mod:`sim_vehicle.messages`), what each incoming message does
(:mod:`sim_vehicle.inbound`), the telemetry (:mod:`sim_vehicle.telemetry`),
and the peers of the vehicle port and the GCS link (:mod:`sim_vehicle.peers`).
Scheduled link outages drop all traffic both ways on every link (fault
injection for link-loss tests).  Link faults (loss, bursts, delay, jitter,
reordering, duplication, corruption: :mod:`sim_vehicle.faults`) act on the
vehicle port (:mod:`sim_vehicle.peers`): in lockstep on simulated time and
never on the tick exchange, in real time on the emulator's clock.
"""

from __future__ import annotations

import time

from flight.errors import LinkTimeout
from flight.mavlink.transport import UdpTransport
from sim_vehicle.emulator import GCS_RATES_HZ, MAX_PEERS, EmulatorConfig, EmulatorStats, VehicleSim
from sim_vehicle.inbound import MESSAGE_IDS as INBOUND_IDS
from sim_vehicle.inbound import Inbound
from sim_vehicle.peers import GcsPort, VehiclePort
from sim_vehicle.telemetry import STREAM_IDS, Link, Telemetry

__all__ = ["GCS_RATES_HZ", "MAX_PEERS", "EmulatorConfig", "EmulatorServer", "EmulatorStats", "VehicleSim"]

_MESSAGE_TABLE = tuple(sorted(set(INBOUND_IDS) | set(STREAM_IDS)))
"""The messages every link reads and writes as wire-order tuples (:mod:`sim_vehicle.messages`)."""


class EmulatorServer:
    """A :class:`VehicleSim` served over UDP (see the module docstring for the time modes).

    Parameters
    ----------
    transport:
        A listening UDP transport (it answers the first peer that speaks; with
        ``serve_others`` the other peers that speak there are served too).
    config:
        The emulator run.
    lockstep:
        Lockstep (True) or real time (False).
    speed:
        Real-time factor: 1.0 is real time; in lockstep ``None`` runs as fast as possible.
    lockstep_timeout_s:
        Longest wall-clock wait for the peer's reply to one tick, s.
    duration_s:
        Stop after this much simulated time (``None``: run until stopped).
    mocap_transport:
        Where ATT_POS_MOCAP goes instead of the vehicle link (a separate mocap system).
    gcs_transport:
        A GCS link: a transport connected to a ground station's address (PX4
        SITL's 14550), served from the first tick whether or not it has spoken.
    """

    def __init__(
        self,
        transport: UdpTransport,
        config: EmulatorConfig,
        *,
        lockstep: bool,
        speed: float | None = 1.0,
        lockstep_timeout_s: float = 0.5,
        duration_s: float | None = None,
        mocap_transport: UdpTransport | None = None,
        gcs_transport: UdpTransport | None = None,
    ) -> None:
        self.sim = VehicleSim(config)
        self.config = config
        self.stats = EmulatorStats()
        self._lockstep = lockstep
        self._speed = speed
        self._lockstep_timeout_s = lockstep_timeout_s
        self._duration_s = duration_s
        main = Link(config, config.component_id, config.streams, _MESSAGE_TABLE)
        gcs = None if gcs_transport is None else Link(
            config, config.component_id, (("HEARTBEAT", 1.0),) if config.flavour == "ardupilot" else GCS_RATES_HZ,
            _MESSAGE_TABLE)
        self._telemetry = Telemetry(self.sim, (main,) if gcs is None else (main, gcs), self.stats, mocap_transport)
        self._inbound = Inbound(self.sim, self.stats, self._telemetry)
        self._port = VehiclePort(transport, main, self._inbound, self.sim, self.stats)
        self._gcs = None if gcs is None or gcs_transport is None else GcsPort(
            gcs_transport, gcs, self._inbound, self._telemetry, self.sim, self.stats)
        if lockstep:
            self._port.set_clock(lambda: self.sim.time_s, lockstep=True)
        self._peer_silent = False
        self.stop_requested = False
        self.max_height_m = 0.0

    @property
    def awaiting_ns(self) -> int | None:
        """The simulated time, ns, whose TIMESYNC reply the lockstep tick waits for (None: none)."""
        return self._inbound.awaiting_ns

    def run(self) -> EmulatorStats:
        """Serve until :attr:`stop_requested`, or until ``duration_s`` of simulated time."""
        port = self._port
        transport = port.transport
        if not self._lockstep and port.faulty:
            # Real time: the link faults keep the emulator's clock, s of simulated time.
            epoch, scale = time.monotonic(), self._speed or 1.0
            port.set_clock(lambda: (time.monotonic() - epoch) * scale, lockstep=False)
        # Wait for a peer on the vehicle port: in lockstep no reason for time to pass, in real
        # time nothing to serve (unless a GCS link is there: the vehicle runs, as PX4 SITL does).
        while not self.stop_requested and (self._lockstep or self._gcs is None):
            try:
                data = transport.receive(0.2)
            except LinkTimeout:
                continue
            port.handle(data)
            if port.locked:
                break
        wall_start = time.monotonic()
        sim = self.sim
        stats = self.stats
        tick_s = self.config.tick_s
        duration_s = self._duration_s
        outages = bool(self.config.link_outages)
        telemetry, inbound, gcs = self._telemetry, self._inbound, self._gcs
        outbox = port.link.outbox
        pack = port.link.codec.pack
        while not self.stop_requested:
            if duration_s is not None and sim.time_s >= duration_s:
                break
            sim.tick()
            stats.ticks += 1
            z = sim.state.position_m[2]
            self.max_height_m = max(self.max_height_m, z)
            telemetry.queue_tick()
            if gcs is not None:
                gcs.serve()
            if self._lockstep and outages and port.in_outage():
                outbox.clear()  # the radio is out: nothing leaves, nothing is awaited
                port.drain()
            elif self._lockstep:
                awaiting = inbound.awaiting_ns = round(sim.time_s * 1e9)
                port.flush(pack(111, 0, awaiting))  # TIMESYNC tc1 = 0, ts1 = the simulated time
                self._await_reply(wall_start, tick_s)
            else:
                # The tick's state belongs to simulated time t: serve the peer until
                # the wall clock reaches t, then let the tick's messages go.
                deadline = wall_start + sim.time_s / (self._speed or 1.0)
                if port.faulty:
                    self._serve_faulty_until(deadline)
                else:
                    self._serve_until(deadline)
                port.flush()
        port.flush()
        return stats

    def _serve_until(self, deadline: float) -> None:
        port = self._port
        transport = port.transport
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                data = transport.receive(remaining)
            except LinkTimeout:
                return
            port.handle(data)
            port.flush()  # command acks go out at once in real time

    def _serve_faulty_until(self, deadline: float) -> None:
        """Real time with link faults: as :meth:`_serve_until`, also releasing what they delayed."""
        port = self._port
        transport = port.transport
        scale = self._speed or 1.0
        while True:
            port.release()
            port.flush()
            now = time.monotonic()
            remaining = deadline - now
            if remaining <= 0:
                return
            # The next release, in wall seconds from now (the port's clock runs at ``scale``).
            due_in = (port.next_due_s - port.clock_s()) / scale
            try:
                data = transport.receive(max(0.0, min(remaining, due_in)))
            except LinkTimeout:
                continue
            port.handle(data)

    def _await_reply(self, wall_start: float, tick_s: float) -> None:
        # A silent peer gets one real-time tick per wait, so the vehicle's own
        # failsafes run at a human pace instead of freezing the simulation.
        limit = tick_s if self._peer_silent else self._lockstep_timeout_s
        deadline = time.monotonic() + limit
        # The first wait is the whole limit, the same every tick, so the transport
        # need not change its socket's timeout (a system call) for it.
        remaining = limit
        port = self._port
        transport = port.transport
        while remaining > 0:
            try:
                data = transport.receive(remaining)
            except LinkTimeout:
                pass
            else:
                if port.handle(data):
                    self._peer_silent = False
                    break
            remaining = deadline - time.monotonic()
        else:
            self.stats.lockstep_timeouts += 1
            self._peer_silent = True
        self._inbound.awaiting_ns = None
        if self._speed is not None:
            lag = wall_start + self.sim.time_s / self._speed - time.monotonic()
            if lag > 0:
                time.sleep(lag)
