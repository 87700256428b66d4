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
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import LinkTimeout
from flight.frames import (
    enu_to_ned,
    quaternion_enu_flu_to_ned_frd,
    quaternion_ned_frd_to_enu_flu,
)
from flight.link import split_frames
from flight.transport import UdpTransport
from flight.vehicle import VehicleProfile
from sim_vehicle.autopilot import AutopilotConfig, Px4Autopilot
from sim_vehicle.dynamics import Quadrotor, RigidBodyState
from sim_vehicle.mocap import MocapConfig, MocapModel

__all__ = ["EmulatorConfig", "EmulatorServer", "EmulatorStats", "VehicleSim"]

log = logging.getLogger(__name__)

_MAV_TYPE_QUADROTOR = 2
_MAV_AUTOPILOT_PX4 = 12
# SYS_STATUS sensor bits: gyro, accel, mag, baro, vision position, attitude, z, xy control, motors, prearm.
_SENSORS = 1 | 2 | 4 | 8 | 128 | 1024 | 2048 | 4096 | 32768 | 268435456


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


class VehicleSim:
    """The simulated vehicle: dynamics, autopilot and mocap, advanced tick by tick (no I/O)."""

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        self._tick_s = config.tick_s
        self._steps = config.steps_per_tick
        self.quad = Quadrotor(config.vehicle, physics_rate_hz=config.physics_rate_hz)
        self.state: RigidBodyState = self.quad.initial_state(config.start_position_m, config.start_yaw_rad)
        self.autopilot = Px4Autopilot(config.vehicle, config.autopilot)
        self.mocap = MocapModel(config.mocap, np.random.default_rng(config.seed))
        self.tick_index = 0

    @property
    def time_s(self) -> float:
        """Simulated time, s (exact multiple of the tick)."""
        return self.tick_index * self._tick_s

    def tick(self) -> None:
        """Advance one communication period: autopilot decides, physics integrates, mocap captures."""
        setpoint = self.autopilot.control(self.time_s, self.state)
        self.state = self.quad.advance(self.state, setpoint, self._tick_s)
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
        self._outbox: list[bytes] = []
        self._next_send: dict[str, float] = {name: 0.0 for name, _ in config.telemetry_rates_hz}
        self._periods = {name: 1.0 / rate for name, rate in config.telemetry_rates_hz}
        self._awaiting_ns: int | None = None
        self._peer_silent = False
        self.stats = EmulatorStats()
        self.stop_requested = False

    # ------------------------------------------------------------------ packets
    def _queue(self, msg: object) -> None:
        self._outbox.append(bytes(msg.pack(self._mav)))  # type: ignore[attr-defined]

    def _flush(self) -> None:
        if self._outbox:
            self._transport.send(b"".join(self._outbox))
            self._outbox.clear()

    def _handle_datagram(self, data: bytes) -> bool:
        """Apply every packet of a datagram; True if it held the awaited tick reply."""
        frames, garbage = split_frames(data)
        self.stats.bad_packets += garbage
        messages = []
        for frame in frames:
            try:
                messages.append(self._mav.decode(frame))
            except Exception:  # noqa: BLE001 - pymavlink raises MAVError/struct errors on bad frames
                self.stats.bad_packets += 1
        replied = False
        sim = self.sim
        now = sim.time_s
        own = self.config.system_id
        for msg in messages:
            msg_id = msg.get_msgId()
            if msg_id < 0:
                self.stats.bad_packets += 1
                continue
            self.stats.packets_received += 1
            m = msg
            if msg_id == 82:  # SET_ATTITUDE_TARGET
                if m.target_system not in (0, own):  # type: ignore[attr-defined]
                    self.stats.foreign_packets += 1
                    continue
                q = quaternion_ned_frd_to_enu_flu(tuple(m.q)) if any(m.q) else (0.0, 0.0, 0.0, 0.0)  # type: ignore[attr-defined]
                sim.autopilot.on_attitude_target(now, m.type_mask, q, m.thrust)  # type: ignore[attr-defined]
            elif msg_id == 111:  # TIMESYNC
                if m.tc1 != 0 and self._awaiting_ns is not None and m.ts1 == self._awaiting_ns:  # type: ignore[attr-defined]
                    replied = True
                elif m.tc1 == 0:  # a peer's own timesync request: answer it like PX4
                    self._queue(self._mav.timesync_encode(int(now * 1e9), m.ts1))  # type: ignore[attr-defined]
            elif msg_id == 76:  # COMMAND_LONG
                if m.target_system not in (0, own):  # type: ignore[attr-defined]
                    self.stats.foreign_packets += 1
                    continue
                params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)  # type: ignore[attr-defined]
                result = sim.autopilot.on_command(now, m.command, params)  # type: ignore[attr-defined]
                self._queue(self._mav.command_ack_encode(m.command, result))  # type: ignore[attr-defined]
        return replied

    def _queue_tick_messages(self) -> None:
        sim = self.sim
        t = sim.time_s
        for pose in sim.mocap.due(t):
            x, y, z = enu_to_ned(pose.position_m)
            self._queue(
                self._mav.att_pos_mocap_encode(
                    int(round(pose.capture_time_s * 1e6)), quaternion_enu_flu_to_ned_frd(pose.attitude), x, y, z
                )
            )
            self.stats.poses_sent += 1
        for name, next_t in self._next_send.items():
            if t + 1e-9 >= next_t:
                self._next_send[name] = next_t + self._periods[name]
                self._queue_telemetry(name, t)

    def _queue_telemetry(self, name: str, t: float) -> None:
        ap, s = self.sim.autopilot, self.sim.state
        mav = self._mav
        boot_ms = int(t * 1000.0)
        if name == "HEARTBEAT":
            self._queue(mav.heartbeat_encode(_MAV_TYPE_QUADROTOR, _MAV_AUTOPILOT_PX4, ap.base_mode, ap.custom_mode, ap.system_status))
        elif name == "SYS_STATUS":
            self._queue(mav.sys_status_encode(_SENSORS, _SENSORS, _SENSORS, 250, 16200, -1, 95, 0, 0, 0, 0, 0, 0))
        elif name == "EXTENDED_SYS_STATE":
            self._queue(mav.extended_sys_state_encode(0, ap.landed_state))
        elif name == "ATTITUDE_QUATERNION":
            p, q_, r = s.angular_velocity_rad_s
            self._queue(mav.attitude_quaternion_encode(boot_ms, *quaternion_enu_flu_to_ned_frd(s.attitude), p, -q_, -r))
        elif name == "LOCAL_POSITION_NED":
            x, y, z = enu_to_ned(s.position_m)
            vx, vy, vz = enu_to_ned(s.velocity_m_s)
            self._queue(mav.local_position_ned_encode(boot_ms, x, y, z, vx, vy, vz))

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
            break
        wall_start = time.monotonic()
        sim = self.sim
        tick_s = self.config.tick_s
        while not self.stop_requested:
            if self._duration_s is not None and sim.time_s >= self._duration_s:
                break
            sim.tick()
            self.stats.ticks += 1
            self._queue_tick_messages()
            if self._lockstep:
                self._awaiting_ns = int(round(sim.time_s * 1e9))
                self._queue(self._mav.timesync_encode(0, self._awaiting_ns))
                self._flush()
                self._await_reply(wall_start, tick_s)
            else:
                # The tick's state belongs to simulated time t: serve the peer until
                # the wall clock reaches t, then let the tick's messages go.
                self._serve_until(wall_start + sim.time_s / (self._speed or 1.0))
                self._flush()
        self._flush()
        return self.stats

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
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.stats.lockstep_timeouts += 1
                self._peer_silent = True
                break
            try:
                data = self._transport.receive(remaining)
            except LinkTimeout:
                continue
            if self._handle_datagram(data):
                self._peer_silent = False
                break
        self._awaiting_ns = None
        if self._speed is not None:
            lag = wall_start + self.sim.time_s / self._speed - time.monotonic()
            if lag > 0:
                time.sleep(lag)
