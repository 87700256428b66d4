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

Parity with a real autopilot (``--autopilot px4`` default, or ``ardupilot``):
MAV_CMD_SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM change the telemetry
rates (ArduPilot streams only HEARTBEAT until asked; it refuses ODOMETRY);
MAV_CMD_REQUEST_MESSAGE answers AUTOPILOT_VERSION (and 520 too); the
parameter protocol (PARAM_REQUEST_READ/LIST, PARAM_SET) serves the
autopilot's parameters; SET_MODE (11) works like DO_SET_MODE; STATUSTEXT
explains refusals; SYS_STATUS carries the PREARM_CHECK health bit.

Several peers at once, as PX4 SITL serves them.  The vehicle port
(``--listen``) is one link with one telemetry schedule: its first peer (with
a signing key, the first whose packet is correctly signed) is the link's
peer, and every other peer that speaks there (up to ``MAX_PEERS``) gets the
same telemetry datagrams.  An optional GCS link (``gcs_transport``, PX4
SITL's link to 14550) is a socket and a schedule of its own, at a ground
station's rates (ArduPilot: nothing but HEARTBEAT until asked); rate
requests change only the link they arrive on, as both autopilots keep rates
per link.  Commands and parameter requests are taken from any peer and
answered to that peer; STATUSTEXT goes to all.  SET_ATTITUDE_TARGET (the
offboard stream) is taken from one peer only, the first that sends one;
others' setpoints are counted (``ignored_setpoints``) and dropped.  In
lockstep only the time peer's TIMESYNC reply ends a tick's wait: the first
peer on the vehicle port to echo one (normally the link's first peer).
Other peers never hold a tick: their datagrams are handled as they come,
sends to them never wait (a full buffer drops the datagram), and the GCS
socket is read without waiting once per tick.

With a signing key every outgoing packet is signed and every unsigned or
wrongly signed incoming packet is rejected and counted; a peer counts only
once a packet of its is correctly signed, so an unsigned stranger cannot
take the link's peer slot.  Scheduled link outages drop all traffic both
ways on every link (fault injection for link-loss tests).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import LinkTimeout
from flight.frames import (
    enu_to_ned,
    euler_from_quaternion,
    quaternion_enu_flu_to_ned_frd,
    quaternion_ned_frd_to_enu_flu,
)
from flight.mavlink.link import split_frames
from flight.mavlink.signing import configure_signing
from flight.mavlink.transport import UdpTransport
from flight.mavlink.wire import FrameCodec
from flight.vehicle import VehicleProfile
from sim_vehicle.ardupilot import ArduCopterAutopilot
from sim_vehicle.autopilot import MAV_RESULT, AutopilotConfig, Px4Autopilot
from sim_vehicle.dynamics import Quadrotor, RigidBodyState
from sim_vehicle.mocap import MocapConfig, MocapModel, PoseSample

__all__ = ["GCS_RATES_HZ", "MAX_PEERS", "EmulatorConfig", "EmulatorServer", "EmulatorStats", "VehicleSim"]

log = logging.getLogger(__name__)

_MAV_TYPE_QUADROTOR = 2
# SYS_STATUS sensor bits: gyro, accel, mag, baro, vision position, attitude, z, xy control, motors, prearm.
_PREARM = 268435456
_SENSORS = 1 | 2 | 4 | 8 | 128 | 1024 | 2048 | 4096 | 32768 | _PREARM
_MESSAGE_IDS = {"HEARTBEAT": 0, "SYS_STATUS": 1, "ATTITUDE": 30, "ATTITUDE_QUATERNION": 31, "LOCAL_POSITION_NED": 32,
                "BATTERY_STATUS": 147, "EXTENDED_SYS_STATE": 245, "ODOMETRY": 331}
_MESSAGE_NAMES = {v: k for k, v in _MESSAGE_IDS.items()}
# REQUEST_DATA_STREAM (ArduPilot's stream groups, MAVProxy asks for them) -> our messages.
_DATA_STREAMS = {0: ("SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "LOCAL_POSITION_NED"), 1: ("SYS_STATUS",),
                 2: ("SYS_STATUS", "EXTENDED_SYS_STATE"), 6: ("LOCAL_POSITION_NED",), 10: ("ATTITUDE",)}
# AUTOPILOT_VERSION capabilities: PARAM_FLOAT 2, COMMAND_INT 8, SET_ATTITUDE_TARGET 64, MAVLINK2 8192.
_CAPABILITIES = 2 | 8 | 64 | 8192
_NO_ATTITUDE = (0.0, 0.0, 0.0, 0.0)  # SET_ATTITUDE_TARGET with an all-zero quaternion (rates only)
# Hot message ids of flight.mavlink.wire's tuple fast path: the commands and TIMESYNC in, the mocap
# pose, TIMESYNC and the default telemetry streams out.
_HOT_IDS = (82, 111, 138, 31, 32, 245, 1, 0)

_NOBODY = object()  # no offboard peer yet
_GCS_DATAGRAMS_PER_TICK = 64

MAX_PEERS = 8
"""Peers served on the vehicle port at once; later ones are counted (``peers_refused``) and ignored."""

GCS_RATES_HZ: tuple[tuple[str, float], ...] = (
    ("HEARTBEAT", 1.0),
    ("SYS_STATUS", 1.0),
    ("EXTENDED_SYS_STATE", 1.0),
    ("ATTITUDE", 15.0),
    ("LOCAL_POSITION_NED", 1.0),
)
"""The GCS link's telemetry before anyone asks, a ground station's modest rates (ArduPilot: HEARTBEAT
only).  PX4 SITL's own GCS link sends more: ATTITUDE and LOCAL_POSITION_NED at about 46 Hz of its time."""


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Everything that defines an emulator run.

    Attributes
    ----------
    vehicle:
        The true airframe (its mass may differ from what the offboard side believes).
    physics_rate_hz:
        Fixed integration rate, Hz (>= 500).
    mocap:
        Motion-capture model; its rate is also the communication tick rate.
    autopilot:
        PX4 parameters honoured.
    seed:
        Seed of every random draw (mocap noise and dropouts).
    start_position_m, start_yaw_rad:
        Where the vehicle rests at t = 0 (ENU).
    telemetry_rates_hz:
        Autopilot telemetry, PX4 onboard-link defaults.
    system_id, component_id:
        The autopilot's MAVLink ids.
    """

    vehicle: VehicleProfile
    physics_rate_hz: float = 1000.0
    mocap: MocapConfig = field(default_factory=MocapConfig)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    seed: int = 0
    start_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0
    telemetry_rates_hz: tuple[tuple[str, float], ...] = (
        ("HEARTBEAT", 1.0),
        ("SYS_STATUS", 5.0),
        ("EXTENDED_SYS_STATE", 5.0),
        ("ATTITUDE_QUATERNION", 50.0),
        ("LOCAL_POSITION_NED", 30.0),
    )
    system_id: int = 1
    component_id: int = 1
    flavour: str = "px4"
    signing_key: bytes | None = None
    link_outages: tuple[tuple[float, float], ...] = ()
    battery_pct: int = 95

    @property
    def streams(self) -> tuple[tuple[str, float], ...]:
        """The telemetry streamed before anyone asks: PX4's onboard defaults; ArduPilot only HEARTBEAT."""
        if self.flavour == "ardupilot":
            return (("HEARTBEAT", 1.0),)
        return self.telemetry_rates_hz

    @property
    def steps_per_tick(self) -> int:
        """Physics steps per communication tick (validated to be whole)."""
        ratio = self.physics_rate_hz / self.mocap.rate_hz
        steps = round(ratio)
        if steps < 1 or abs(ratio - steps) > 1e-9:
            raise ValueError(
                f"physics rate {self.physics_rate_hz} Hz must be a whole multiple of the mocap rate "
                f"{self.mocap.rate_hz} Hz (e.g. 1000 Hz with 100 or 200 Hz)"
            )
        if self.physics_rate_hz < 500:
            raise ValueError(f"physics rate must be >= 500 Hz, got {self.physics_rate_hz}")
        return steps

    @property
    def tick_s(self) -> float:
        """Communication period, s."""
        return self.steps_per_tick / self.physics_rate_hz


@dataclass(slots=True)
class EmulatorStats:
    """Counters of one emulator run (mutable, owned by the server)."""

    ticks: int = 0
    lockstep_timeouts: int = 0
    packets_received: int = 0
    bad_packets: int = 0
    foreign_packets: int = 0
    poses_sent: int = 0
    unsigned_rejected: int = 0
    bad_signatures: int = 0
    vision_received: int = 0
    outage_dropped: int = 0
    peers: int = 0
    """Peers seen: the vehicle port's (its first included) and the GCS link's."""
    peers_refused: int = 0
    """Packets from peers beyond :data:`MAX_PEERS`, ignored."""
    ignored_setpoints: int = 0
    """SET_ATTITUDE_TARGET from a peer other than the offboard one, ignored."""
    gcs_packets: int = 0
    """Packets received on the GCS link."""


class _Link:
    """One MAVLink link of the emulator: its packer (sequence, signing), outbox and telemetry schedule."""

    __slots__ = ("codec", "mav", "next_due", "next_send", "outbox", "periods", "streams")

    def __init__(self, config: EmulatorConfig, component_id: int, streams: tuple[tuple[str, float], ...]) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=config.system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.codec = FrameCodec(self.mav, _HOT_IDS)
        if config.signing_key is not None:
            # PX4 accepts an unsigned HEARTBEAT; everything else must be signed.
            configure_signing(self.mav, config.signing_key, allow_unsigned=lambda mav, msg_id: msg_id == 0)
        self.streams = streams
        self.outbox: list[bytes] = []
        self.next_send: dict[str, float] = {name: 0.0 for name, _ in streams}
        self.periods = {name: 1.0 / rate for name, rate in streams}
        self.next_due = min(self.next_send.values(), default=math.inf)  # the earliest of next_send


class VehicleSim:
    """The simulated vehicle: dynamics, autopilot and mocap, advanced tick by tick (no I/O)."""

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        self._tick_s = config.tick_s
        self._steps = config.steps_per_tick
        self.quad = Quadrotor(config.vehicle, physics_rate_hz=config.physics_rate_hz)
        self.state: RigidBodyState = self.quad.initial_state(config.start_position_m, config.start_yaw_rad)
        flavour = ArduCopterAutopilot if config.flavour == "ardupilot" else Px4Autopilot
        self.autopilot: Px4Autopilot = flavour(config.vehicle, config.autopilot)
        self.mocap = MocapModel(config.mocap, np.random.default_rng(config.seed))
        self.tick_index = 0

    @property
    def time_s(self) -> float:
        """Simulated time, s (exact multiple of the tick)."""
        return self.tick_index * self._tick_s

    def tick(self) -> None:
        """Advance one communication period: autopilot decides, physics integrates, mocap captures."""
        setpoint = self.autopilot.control(self.time_s, self.state)
        self.state = self.quad.advance_steps(self.state, setpoint, self._steps)
        self.tick_index += 1
        self.mocap.capture(self.time_s, self.state)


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
        self._transport = transport
        self._lockstep = lockstep
        self._speed = speed
        self._lockstep_timeout_s = lockstep_timeout_s
        self._duration_s = duration_s
        # The vehicle link, and the link whose traffic is being handled (its packer and outbox
        # in _mav, _codec and _outbox): the vehicle link but while a GCS link's is.
        self._main = _Link(config, config.component_id, config.streams)
        self._link = self._main
        self._mav = self._main.mav
        # The tuple fast path (flight.mavlink.wire): the commands and TIMESYNC in, the mocap
        # pose, TIMESYNC and the default telemetry streams out.
        self._codec = self._main.codec
        # ATT_POS_MOCAP carries the mocap model's own noise as its covariance (upper
        # triangle of the 6x6 pose covariance, row-major: x, y, z, roll, pitch, yaw).
        pv, av = config.mocap.position_noise_m ** 2, config.mocap.attitude_noise_rad ** 2
        covariance = [0.0] * 21
        for index, variance in zip((0, 6, 11, 15, 18, 20), (pv, pv, pv, av, av, av)):
            covariance[index] = variance
        self._mocap_covariance = tuple(covariance)
        self._peer_locked = config.signing_key is None
        self._mocap_transport = mocap_transport
        self._mocap_mav = mavlink2.MAVLink(None, srcSystem=config.system_id, srcComponent=197)
        self._outbox: list[bytes] = self._main.outbox
        # Other peers on the vehicle port (address -> packets), only with a transport that returns them.
        self._serves_others = bool(getattr(transport, "serves_others", False))
        self._others: dict[tuple[str, int], int] = {}
        self._peer_seen = False  # the vehicle port's peer is counted in stats.peers
        self._time_peer_known = False  # a TIMESYNC reply from the vehicle port's peer has been seen
        self._setpoint_source: object = _NOBODY  # the offboard peer: an address (None: the only one), or the GCS link
        self._gcs_transport = gcs_transport
        self._gcs: _Link | None = None
        if gcs_transport is not None:
            self._gcs = _Link(config, config.component_id,
                              (("HEARTBEAT", 1.0),) if config.flavour == "ardupilot" else GCS_RATES_HZ)
            self._gcs_spoke = False
        self._outages = tuple(config.link_outages)
        self._awaiting_ns: int | None = None
        self._peer_silent = False
        self.stats = EmulatorStats()
        self.stop_requested = False
        self.max_height_m = 0.0

    # ------------------------------------------------------------------ packets
    def _queue(self, msg: object) -> None:
        mav = self._mav
        self._outbox.append(bytes(msg.pack(mav)))  # type: ignore[attr-defined]
        mav.seq = (mav.seq + 1) % 256  # pack() leaves the sequence alone (mav.send() would advance it)

    def _queue_fast(self, msg_id: int, *values: Any) -> bool:
        """Queue a per-tick packet through :mod:`flight.mavlink.wire`; False when signing needs pymavlink."""
        packet = self._codec.pack(msg_id, *values)
        if packet is None:
            return False
        self._outbox.append(packet)
        return True

    def _use(self, link: _Link) -> None:
        """Pack, queue and schedule on ``link`` from now on (the vehicle link, or the GCS link for a moment)."""
        self._link, self._mav, self._codec, self._outbox = link, link.mav, link.codec, link.outbox

    def _flush(self) -> None:
        """Send the vehicle link's outbox: to its peer, and the same datagram to the port's other peers."""
        outbox = self._main.outbox
        if outbox:
            if self._outages and self._in_outage():
                self.stats.outage_dropped += len(outbox)
            else:
                datagram = b"".join(outbox)
                self._transport.send(datagram)
                if self._others:
                    send_to = self._transport.send_to
                    for address in self._others:
                        send_to(datagram, address)
            outbox.clear()

    def _in_outage(self) -> bool:
        """Whether a scheduled link outage holds now (callers skip the call when none is scheduled)."""
        t = self.sim.time_s
        return any(start <= t < start + duration for start, duration in self._outages)

    def _decode(self, data: bytes) -> list[Any]:
        """The packets of a datagram, in order: fast-path tuples (``Hot``) and pymavlink messages.

        Unsigned links cut the datagram and unpack the per-tick packets in one pass
        (:meth:`FrameCodec.parse`); with a key every frame goes through pymavlink,
        which checks the signature.
        """
        stats = self.stats
        mav = self._mav
        signing = mav.signing
        messages: list[Any] = []
        if signing.secret_key is None:
            items, garbage, bad_crc = self._codec.parse(data)
            stats.bad_packets += garbage + bad_crc
            for frame, hot in items:
                if hot is not None:
                    messages.append(hot)
                    continue
                try:
                    messages.append(mav.decode(bytearray(frame)))
                except Exception:  # noqa: BLE001 - pymavlink raises MAVError/struct errors on bad frames
                    stats.bad_packets += 1
            return messages
        frames, garbage = split_frames(data)
        stats.bad_packets += garbage
        for raw in frames:
            try:
                messages.append(mav.decode(raw))
            except Exception:  # noqa: BLE001 - pymavlink raises MAVError/struct errors on bad frames
                # pymavlink counts a wrong signature in both badsig_count and reject_count.
                if signing.reject_count > stats.unsigned_rejected + stats.bad_signatures:
                    stats.unsigned_rejected = signing.reject_count - signing.badsig_count
                    stats.bad_signatures = signing.badsig_count
                    continue
                stats.bad_packets += 1
        return messages

    def _handle_datagram(self, data: bytes, sender: tuple[str, int] | None = None) -> bool:
        """Apply every packet of a datagram from the vehicle port; True if it held the awaited tick reply.

        ``sender`` is None where the transport serves one peer only.
        """
        stats = self.stats
        if self._outages and self._in_outage():
            stats.outage_dropped += 1
            return False
        if sender is not None and self._peer_locked and sender != self._transport.peer:
            return self._handle_other(data, sender)
        messages = self._decode(data)
        if not self._peer_locked:
            # Signing: the first correctly signed packet chooses the peer.
            if any(m.get_signed() for m in messages):  # verified, or decode raised
                self._transport.lock_peer()
                self._peer_locked = True
            else:
                return False
        if not self._peer_seen and messages:
            self._peer_seen = True
            stats.peers += 1
        if not self._others:
            return self._apply(messages, sender)
        # Other peers get the link's datagrams: the peer's own answers go to it alone.
        answers: list[bytes] = []
        self._outbox = answers
        try:
            replied = self._apply(messages, sender)
        finally:
            self._outbox = self._main.outbox
        if answers:
            self._transport.send(b"".join(answers))
        return replied

    def _handle_other(self, data: bytes, sender: tuple[str, int]) -> bool:
        """A datagram from another peer on the vehicle port: answered to it alone.

        True only if it echoed the awaited tick and no peer had yet: it becomes the time peer.
        """
        stats = self.stats
        messages = self._decode(data)
        if sender not in self._others:
            if not messages or (self._main.mav.signing.secret_key is not None
                                and not any(m.get_signed() for m in messages)):
                return False  # garbage, or unsigned with a key: counted by _decode, no peer
            if len(self._others) + 1 >= MAX_PEERS:
                stats.peers_refused += len(messages)
                return False
            self._others[sender] = 0
            stats.peers += 1
            log.info("peer %s:%d on the vehicle port (%d peers)", *sender, len(self._others) + 1)
        self._others[sender] += len(messages)
        answers: list[bytes] = []
        self._outbox = answers
        try:
            echoed = self._apply(messages, sender)
        finally:
            self._outbox = self._main.outbox
        if answers:
            self._transport.send_to(b"".join(answers), sender)
        if not echoed or self._time_peer_known:
            return False
        # The first peer to echo a tick follows the emulator's time: it becomes the link's peer.
        previous = self._transport.peer
        self._transport.set_peer(sender)
        del self._others[sender]
        if previous is not None:
            self._others[previous] = 0
        log.info("time peer %s:%d (it answers the lockstep TIMESYNC)", *sender)
        return True

    def _apply(self, messages: list[Any], source: object) -> bool:
        """Apply decoded packets from ``source`` (an address, None, or the GCS link); True if one
        echoed the awaited tick."""
        stats = self.stats
        replied = False
        sim = self.sim
        now = sim.time_s
        own = self.config.system_id
        for msg in messages:
            if msg.__class__ is tuple:
                # The fast path: the tick's SET_ATTITUDE_TARGET and TIMESYNC reply (or a
                # telemetry-shaped packet from the peer, which is only counted).
                stats.packets_received += 1
                msg_id, _, _, v = msg
                if msg_id == 82:  # time_boot_ms, q[4], body rates[3], thrust, target system, component, type_mask
                    if v[9] != 0 and v[9] != own:
                        stats.foreign_packets += 1
                        continue
                    if source != self._setpoint_source and not self._offboard_source(source):
                        continue
                    q = (v[1], v[2], v[3], v[4])
                    sim.autopilot.on_attitude_target(
                        now, v[11], quaternion_ned_frd_to_enu_flu(q) if v[1] or v[2] or v[3] or v[4] else _NO_ATTITUDE, v[8])
                elif msg_id == 111:  # tc1, ts1
                    if v[0] != 0:
                        if v[1] == self._awaiting_ns:
                            replied = True
                    else:  # a peer's own request: answer like PX4
                        self._queue(self._mav.timesync_encode(int(now * 1e9), v[1]))
                continue
            replied = self._handle_message(msg, now, own, source) or replied
        if sim.autopilot.statustexts:
            self._queue_statustexts()
        return replied

    def _offboard_source(self, source: object) -> bool:
        """Whether ``source`` may stream setpoints: the first to send one becomes the offboard peer."""
        if self._setpoint_source is _NOBODY:
            self._setpoint_source = source
            return True
        self.stats.ignored_setpoints += 1
        return False

    def _handle_message(self, m: Any, now: float, own: int, source: object = None) -> bool:
        """Apply one pymavlink message; True if it was the awaited tick reply."""
        msg_id = m.get_msgId()
        if msg_id < 0:
            self.stats.bad_packets += 1
            return False
        self.stats.packets_received += 1
        sim = self.sim
        if msg_id == 82:  # SET_ATTITUDE_TARGET
            if m.target_system not in (0, own):
                self.stats.foreign_packets += 1
                return False
            if source != self._setpoint_source and not self._offboard_source(source):
                return False
            q = quaternion_ned_frd_to_enu_flu(tuple(m.q)) if any(m.q) else _NO_ATTITUDE
            sim.autopilot.on_attitude_target(now, m.type_mask, q, m.thrust)
        elif msg_id == 111:  # TIMESYNC
            if m.tc1 != 0 and self._awaiting_ns is not None and m.ts1 == self._awaiting_ns:
                return True
            if m.tc1 == 0:  # a peer's own timesync request: answer it like PX4
                self._queue(self._mav.timesync_encode(int(now * 1e9), m.ts1))
        elif msg_id == 76:  # COMMAND_LONG
            if m.target_system not in (0, own):
                self.stats.foreign_packets += 1
                return False
            params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            result = self._command(now, m.command, params)
            self._queue(self._mav.command_ack_encode(m.command, result))
            if m.command in (512, 520) and result == 0 and (m.command == 520 or int(params[0]) == 148):
                self._queue_autopilot_version()
        elif msg_id in (20, 21, 23):  # PARAM_REQUEST_READ, PARAM_REQUEST_LIST, PARAM_SET
            if m.target_system in (0, own):
                self._param_request(msg_id, m)
        elif msg_id == 11:  # SET_MODE (MAVProxy on ArduPilot, older tools)
            if m.target_system in (0, own) and m.base_mode & 1:
                self._set_mode_message(now, m.custom_mode)
        elif msg_id == 66:  # REQUEST_DATA_STREAM
            if m.target_system in (0, own):
                rate = m.req_message_rate if m.start_stop else 0
                for name in _DATA_STREAMS.get(m.req_stream_id, ()):
                    self._set_rate(name, float(rate))
        elif msg_id in (102, 331):  # VISION_POSITION_ESTIMATE, ODOMETRY into the estimator
            self.stats.vision_received += 1
        return False

    def _queue_statustexts(self) -> None:
        """The autopilot's STATUSTEXTs, to every link (whoever's command caused them)."""
        texts = self.sim.autopilot.statustexts
        links = (self._main,) if self._gcs is None else (self._main, self._gcs)
        for severity, text in texts:
            for link in links:
                mav = link.mav
                link.outbox.append(bytes(mav.statustext_encode(severity, text.encode()[:50]).pack(mav)))
                mav.seq = (mav.seq + 1) % 256
        texts.clear()

    def _command(self, now: float, command: int, params: tuple[float, ...]) -> int:
        if command == 511:  # MAV_CMD_SET_MESSAGE_INTERVAL
            name = _MESSAGE_NAMES.get(int(params[0]))
            if name is None:
                return MAV_RESULT["UNSUPPORTED"]
            if name == "ODOMETRY" and self.config.flavour == "ardupilot":
                return MAV_RESULT["DENIED"]  # as ArduCopter does: ODOMETRY is input only
            interval_us = params[1]
            if interval_us == 0:
                rate = dict(self._link.streams).get(name, 0.0)
            else:
                rate = 0.0 if interval_us < 0 else 1e6 / interval_us
            self._set_rate(name, rate)
            return MAV_RESULT["ACCEPTED"]
        if command in (512, 520):  # REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES
            if command == 520 or int(params[0]) == 148:
                return MAV_RESULT["ACCEPTED"]
            return MAV_RESULT["UNSUPPORTED"]
        return self.sim.autopilot.on_command(now, command, params)

    def _set_rate(self, name: str, rate_hz: float) -> None:
        """Change one stream's rate on the link the request came in on."""
        link = self._link
        if rate_hz <= 0:
            link.periods.pop(name, None)
            link.next_send.pop(name, None)
            link.next_due = min(link.next_send.values(), default=math.inf)
            return
        # Telemetry leaves with the ticks: no faster than the tick rate.
        link.periods[name] = max(1.0 / rate_hz, self.config.tick_s)
        link.next_send.setdefault(name, self.sim.time_s)
        link.next_due = min(link.next_send.values())

    def _set_mode_message(self, now: float, custom_mode: int) -> None:
        ap = self.sim.autopilot
        if isinstance(ap, ArduCopterAutopilot):
            ap.set_mode_number(now, custom_mode)
        else:
            ap.on_command(now, 176, (1.0, float((custom_mode >> 16) & 0xFF), float((custom_mode >> 24) & 0xFF)))

    def _queue_autopilot_version(self) -> None:
        self._queue(self._mav.autopilot_version_encode(
            _CAPABILITIES, 0x010F0000, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, self.config.system_id, b"\0" * 18))

    def _param_request(self, msg_id: int, m: object) -> None:
        ap = self.sim.autopilot
        names = list(ap.params)
        if msg_id == 21:
            for name in names:
                self._queue_param(name)
            return
        name = str(m.param_id)  # type: ignore[attr-defined]
        if msg_id == 20 and m.param_index >= 0:  # type: ignore[attr-defined]
            if m.param_index < len(names):  # type: ignore[attr-defined]
                self._queue_param(names[m.param_index])  # type: ignore[attr-defined]
            return
        if msg_id == 23:
            ap.set_param(name, m.param_value)  # type: ignore[attr-defined]
            if name == "COM_OF_LOSS_T":
                pass  # read live by the autopilot
        if name in ap.params:
            self._queue_param(name)
        # An unknown name gets no answer, as PX4 and ArduPilot do: the requester times out.

    def _queue_param(self, name: str) -> None:
        ap = self.sim.autopilot
        names = list(ap.params)
        self._queue(self._mav.param_value_encode(name.encode(), ap.params[name], ap.param_types[name],
                                                 len(names), names.index(name)))

    def _queue_tick_messages(self) -> None:
        sim = self.sim
        t = sim.time_s
        poses = sim.mocap.due(t)
        if poses:
            self._queue_poses(poses)
        if sim.autopilot.statustexts:
            self._queue_statustexts()
        if t + 1e-9 >= self._main.next_due:
            self._queue_due(self._main, t)

    def _queue_due(self, link: _Link, t: float) -> None:
        """Queue the streams of the current link (``link``) that are due at ``t``."""
        next_send, periods = link.next_send, link.periods
        for name, next_t in next_send.items():
            if t + 1e-9 >= next_t:
                next_send[name] = next_t + periods[name]
                self._queue_telemetry(name, t)
        link.next_due = min(next_send.values(), default=math.inf)

    def _queue_poses(self, poses: list[PoseSample]) -> None:
        covariance = self._mocap_covariance
        mocap_transport = self._mocap_transport
        mocap_out: list[bytes] = []
        for pose in poses:
            x, y, z = enu_to_ned(pose.position_m)
            stamp = round(pose.capture_time_s * 1e6)
            q = quaternion_enu_flu_to_ned_frd(pose.attitude)
            if mocap_transport is None:
                packet = self._codec.pack(138, stamp, *q, x, y, z, *covariance)
                if packet is not None:
                    self._outbox.append(packet)
                else:  # signing: pymavlink signs it
                    self._queue(self._mav.att_pos_mocap_encode(stamp, q, x, y, z, covariance))
            else:
                msg = self._mocap_mav.att_pos_mocap_encode(stamp, q, x, y, z, covariance)
                mocap_out.append(bytes(msg.pack(self._mocap_mav)))
                self._mocap_mav.seq = (self._mocap_mav.seq + 1) % 256
            self.stats.poses_sent += 1
        if mocap_out and mocap_transport is not None:
            # A separate mocap system: its own port, sent before the tick that follows it.
            mocap_transport.send(b"".join(mocap_out))

    def _queue_telemetry(self, name: str, t: float) -> None:
        ap, s = self.sim.autopilot, self.sim.state
        mav = self._mav
        boot_ms = int(t * 1000.0)
        # The default streams take the tuple fast path (values in wire order, see
        # flight.mavlink.wire); pymavlink packs them when signing, and packs the others.
        if name == "ATTITUDE_QUATERNION":
            p, q_, r = s.angular_velocity_rad_s
            qw, qx, qy, qz = quaternion_enu_flu_to_ned_frd(s.attitude)
            if not self._queue_fast(31, boot_ms, qw, qx, qy, qz, p, -q_, -r, 0.0, 0.0, 0.0, 0.0):
                self._queue(mav.attitude_quaternion_encode(boot_ms, qw, qx, qy, qz, p, -q_, -r))
        elif name == "LOCAL_POSITION_NED":
            x, y, z = enu_to_ned(s.position_m)
            vx, vy, vz = enu_to_ned(s.velocity_m_s)
            if not self._queue_fast(32, boot_ms, x, y, z, vx, vy, vz):
                self._queue(mav.local_position_ned_encode(boot_ms, x, y, z, vx, vy, vz))
        elif name == "EXTENDED_SYS_STATE":
            if not self._queue_fast(245, 0, ap.landed_state):
                self._queue(mav.extended_sys_state_encode(0, ap.landed_state))
        elif name == "SYS_STATUS":
            health = _SENSORS if ap.armable(t) else _SENSORS & ~_PREARM
            battery = self.config.battery_pct
            # present, enabled, health, load, voltage, current, drop rate, errors x5, remaining, extended x3
            if not self._queue_fast(1, _SENSORS, _SENSORS, health, 250, 16200, -1, 0, 0, 0, 0, 0, 0, battery, 0, 0, 0):
                self._queue(mav.sys_status_encode(_SENSORS, _SENSORS, health, 250, 16200, -1, battery, 0, 0, 0, 0, 0, 0))
        elif name == "HEARTBEAT":
            mode, base, status = ap.custom_mode, ap.base_mode, ap.system_status
            # custom_mode, type, autopilot, base_mode, system_status, mavlink_version
            if not self._queue_fast(0, mode, _MAV_TYPE_QUADROTOR, ap.mav_autopilot, base, status, 3):
                self._queue(mav.heartbeat_encode(_MAV_TYPE_QUADROTOR, ap.mav_autopilot, base, mode, status))
        elif name == "ATTITUDE":
            roll, pitch, yaw = euler_from_quaternion(quaternion_enu_flu_to_ned_frd(s.attitude))
            p, q_, r = s.angular_velocity_rad_s
            self._queue(mav.attitude_encode(boot_ms, roll, pitch, yaw, p, -q_, -r))
        elif name == "BATTERY_STATUS":
            self._queue(mav.battery_status_encode(0, 1, 1, 32767, [4050, 4050, 4050, 4050] + [65535] * 6, -1, -1, -1,
                                                  self.config.battery_pct))
        elif name == "ODOMETRY":
            x, y, z = enu_to_ned(s.position_m)
            vx, vy, vz = enu_to_ned(s.velocity_m_s)
            p, q_, r = s.angular_velocity_rad_s
            nan_cov = [float("nan")] + [0.0] * 20
            self._queue(mav.odometry_encode(int(t * 1e6), 1, 1, x, y, z, quaternion_enu_flu_to_ned_frd(s.attitude),
                                            vx, vy, vz, p, -q_, -r, nan_cov, nan_cov, 0, 8, 100))

    # --------------------------------------------------------------------- loop
    def run(self) -> EmulatorStats:
        """Serve until :attr:`stop_requested`, or until ``duration_s`` of simulated time."""
        transport = self._transport
        serves_others = self._serves_others
        # Wait for a peer on the vehicle port: in lockstep no reason for time to pass, in real
        # time nothing to serve (unless a GCS link is there: the vehicle runs, as PX4 SITL does).
        while not self.stop_requested and (self._lockstep or self._gcs is None):
            try:
                data = transport.receive(0.2)
            except LinkTimeout:
                continue
            self._handle_datagram(data, transport.last_sender if serves_others else None)
            if self._peer_locked:
                break
        wall_start = time.monotonic()
        sim = self.sim
        stats = self.stats
        tick_s = self.config.tick_s
        duration_s = self._duration_s
        pack = self._codec.pack
        outbox = self._outbox
        while not self.stop_requested:
            if duration_s is not None and sim.time_s >= duration_s:
                break
            sim.tick()
            stats.ticks += 1
            z = sim.state.position_m[2]
            self.max_height_m = max(self.max_height_m, z)
            self._queue_tick_messages()
            if self._gcs is not None:
                self._serve_gcs()
            if self._lockstep and self._outages and self._in_outage():
                outbox.clear()  # the radio is out: nothing leaves, nothing is awaited
                self._drain_outage()
            elif self._lockstep:
                awaiting = self._awaiting_ns = round(sim.time_s * 1e9)
                packet = pack(111, 0, awaiting)
                if packet is not None:
                    outbox.append(packet)
                else:  # signing: pymavlink signs it
                    self._queue(self._mav.timesync_encode(0, awaiting))
                self._flush()
                self._await_reply(wall_start, tick_s)
            else:
                # The tick's state belongs to simulated time t: serve the peer until
                # the wall clock reaches t, then let the tick's messages go.
                self._serve_until(wall_start + sim.time_s / (self._speed or 1.0))
                self._flush()
        self._flush()
        return stats

    def _drain_outage(self) -> None:
        while True:
            try:
                self._transport.receive(0.0)
            except LinkTimeout:
                return
            self.stats.outage_dropped += 1

    def _serve_gcs(self) -> None:
        """The GCS link's tick: read what it sent (without waiting), then send it what is due."""
        gcs, transport = self._gcs, self._gcs_transport
        assert gcs is not None and transport is not None
        stats = self.stats
        out = self._outages and self._in_outage()
        self._use(gcs)
        try:
            for _ in range(_GCS_DATAGRAMS_PER_TICK):  # a flood cannot hold the tick
                try:
                    data = transport.receive(0.0)
                except LinkTimeout:
                    break
                if out:
                    stats.outage_dropped += 1
                    continue
                messages = self._decode(data)
                if gcs.mav.signing.secret_key is not None and not any(m.get_signed() for m in messages):
                    continue  # counted by _decode
                if messages and not self._gcs_spoke:
                    self._gcs_spoke = True
                    stats.peers += 1
                    log.info("ground station on the GCS link")
                stats.gcs_packets += len(messages)
                self._apply(messages, gcs)  # a TIMESYNC echo from here never ends a tick
            t = self.sim.time_s
            if t + 1e-9 >= gcs.next_due:
                self._queue_due(gcs, t)
        finally:
            self._use(self._main)
        if gcs.outbox:
            if out:
                stats.outage_dropped += len(gcs.outbox)
            else:
                transport.send(b"".join(gcs.outbox))
            gcs.outbox.clear()

    def _serve_until(self, deadline: float) -> None:
        transport = self._transport
        serves_others = self._serves_others
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                data = transport.receive(remaining)
            except LinkTimeout:
                return
            self._handle_datagram(data, transport.last_sender if serves_others else None)
            self._flush()  # command acks go out at once in real time

    def _await_reply(self, wall_start: float, tick_s: float) -> None:
        # A silent peer gets one real-time tick per wait, so the vehicle's own
        # failsafes run at a human pace instead of freezing the simulation.
        limit = tick_s if self._peer_silent else self._lockstep_timeout_s
        deadline = time.monotonic() + limit
        # The first wait is the whole limit, the same every tick, so the transport
        # need not change its socket's timeout (a system call) for it.
        remaining = limit
        transport = self._transport
        serves_others = self._serves_others
        while remaining > 0:
            try:
                data = transport.receive(remaining)
            except LinkTimeout:
                pass
            else:
                if self._handle_datagram(data, transport.last_sender if serves_others else None):
                    self._peer_silent = False
                    self._time_peer_known = True
                    break
            remaining = deadline - time.monotonic()
        else:
            self.stats.lockstep_timeouts += 1
            self._peer_silent = True
        self._awaiting_ns = None
        if self._speed is not None:
            lag = wall_start + self.sim.time_s / self._speed - time.monotonic()
            if lag > 0:
                time.sleep(lag)
