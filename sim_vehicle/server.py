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

With a signing key every outgoing packet is signed and every unsigned or
wrongly signed incoming packet is rejected and counted; the emulator then
locks onto the first peer whose packet is correctly signed, so an unsigned
stranger cannot take the one peer slot.  Scheduled link outages drop all
traffic both ways (fault injection for link-loss tests).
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
from flight.link import split_frames
from flight.signing import configure_signing
from flight.transport import UdpTransport
from flight.vehicle import VehicleProfile
from flight.wire import FrameCodec
from sim_vehicle.ardupilot import ArduCopterAutopilot
from sim_vehicle.autopilot import MAV_RESULT, AutopilotConfig, Px4Autopilot
from sim_vehicle.dynamics import Quadrotor, RigidBodyState
from sim_vehicle.mocap import MocapConfig, MocapModel, PoseSample

__all__ = ["EmulatorConfig", "EmulatorServer", "EmulatorStats", "VehicleSim"]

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
        A listening UDP transport (it answers the first peer that speaks).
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
    ) -> None:
        self.sim = VehicleSim(config)
        self.config = config
        self._transport = transport
        self._lockstep = lockstep
        self._speed = speed
        self._lockstep_timeout_s = lockstep_timeout_s
        self._duration_s = duration_s
        self._mav = mavlink2.MAVLink(None, srcSystem=config.system_id, srcComponent=config.component_id)
        self._mav.robust_parsing = True
        # The tuple fast path (flight.wire): the commands and TIMESYNC in, the mocap
        # pose, TIMESYNC and the default telemetry streams out.
        self._codec = FrameCodec(self._mav, (82, 111, 138, 31, 32, 245, 1, 0))
        # ATT_POS_MOCAP carries the mocap model's own noise as its covariance (upper
        # triangle of the 6x6 pose covariance, row-major: x, y, z, roll, pitch, yaw).
        pv, av = config.mocap.position_noise_m ** 2, config.mocap.attitude_noise_rad ** 2
        covariance = [0.0] * 21
        for index, variance in zip((0, 6, 11, 15, 18, 20), (pv, pv, pv, av, av, av)):
            covariance[index] = variance
        self._mocap_covariance = tuple(covariance)
        if config.signing_key is not None:
            # PX4 accepts an unsigned HEARTBEAT; everything else must be signed.
            configure_signing(self._mav, config.signing_key, allow_unsigned=lambda mav, msg_id: msg_id == 0)
        self._peer_locked = config.signing_key is None
        self._mocap_transport = mocap_transport
        self._mocap_mav = mavlink2.MAVLink(None, srcSystem=config.system_id, srcComponent=197)
        self._outbox: list[bytes] = []
        self._next_send: dict[str, float] = {name: 0.0 for name, _ in config.streams}
        self._periods = {name: 1.0 / rate for name, rate in config.streams}
        self._next_due = min(self._next_send.values(), default=math.inf)  # the earliest of _next_send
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
        """Queue a per-tick packet through :mod:`flight.wire`; False when signing needs pymavlink."""
        packet = self._codec.pack(msg_id, *values)
        if packet is None:
            return False
        self._outbox.append(packet)
        return True

    def _flush(self) -> None:
        if self._outbox:
            if self._outages and self._in_outage():
                self.stats.outage_dropped += len(self._outbox)
            else:
                self._transport.send(b"".join(self._outbox))
            self._outbox.clear()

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

    def _handle_datagram(self, data: bytes) -> bool:
        """Apply every packet of a datagram; True if it held the awaited tick reply."""
        stats = self.stats
        if self._outages and self._in_outage():
            stats.outage_dropped += 1
            return False
        messages = self._decode(data)
        if not self._peer_locked:
            # Signing: the first correctly signed packet chooses the peer.
            if any(m.get_signed() for m in messages):  # verified, or decode raised
                self._transport.lock_peer()
                self._peer_locked = True
            else:
                return False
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
            replied = self._handle_message(msg, now, own) or replied
        if sim.autopilot.statustexts:
            self._queue_statustexts()
        return replied

    def _handle_message(self, m: Any, now: float, own: int) -> bool:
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
        texts = self.sim.autopilot.statustexts
        for severity, text in texts:
            self._queue(self._mav.statustext_encode(severity, text.encode()[:50]))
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
                rate = dict(self.config.streams).get(name, 0.0)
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
        if rate_hz <= 0:
            self._periods.pop(name, None)
            self._next_send.pop(name, None)
            self._next_due = min(self._next_send.values(), default=math.inf)
            return
        # Telemetry leaves with the ticks: no faster than the tick rate.
        self._periods[name] = max(1.0 / rate_hz, self.config.tick_s)
        self._next_send.setdefault(name, self.sim.time_s)
        self._next_due = min(self._next_send.values())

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
        if t + 1e-9 >= self._next_due:
            next_send, periods = self._next_send, self._periods
            for name, next_t in next_send.items():
                if t + 1e-9 >= next_t:
                    next_send[name] = next_t + periods[name]
                    self._queue_telemetry(name, t)
            self._next_due = min(next_send.values(), default=math.inf)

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
        # flight.wire); pymavlink packs them when signing, and packs the others.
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
        # Wait for a peer: nothing to serve, and in lockstep no reason for time to pass.
        while not self.stop_requested:
            try:
                data = transport.receive(0.2)
            except LinkTimeout:
                continue
            self._handle_datagram(data)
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

    def _serve_until(self, deadline: float) -> None:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                data = self._transport.receive(remaining)
            except LinkTimeout:
                return
            self._handle_datagram(data)
            self._flush()  # command acks go out at once in real time

    def _await_reply(self, wall_start: float, tick_s: float) -> None:
        # A silent peer gets one real-time tick per wait, so the vehicle's own
        # failsafes run at a human pace instead of freezing the simulation.
        limit = tick_s if self._peer_silent else self._lockstep_timeout_s
        deadline = time.monotonic() + limit
        # The first wait is the whole limit, the same every tick, so the transport
        # need not change its socket's timeout (a system call) for it.
        remaining = limit
        while remaining > 0:
            try:
                data = self._transport.receive(remaining)
            except LinkTimeout:
                pass
            else:
                if self._handle_datagram(data):
                    self._peer_silent = False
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
