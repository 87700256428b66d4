"""The emulator run without I/O: its configuration, its counters, and the simulated vehicle.

:class:`EmulatorConfig` is everything that defines a run; :class:`VehicleSim`
is the vehicle it defines (dynamics, autopilot, mocap), advanced one
communication period at a time by the server (:mod:`sim_vehicle.server`);
:class:`EmulatorStats` are the counters the server keeps while it serves.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from flight.frames import (
    Quaternion,
    quaternion_conjugate,
    quaternion_from_euler,
    quaternion_multiply,
)
from flight.vehicle import VehicleProfile
from sim_vehicle.ardupilot import ArduCopterAutopilot
from sim_vehicle.attitude import AttitudeGains
from sim_vehicle.autopilot import AutopilotConfig, Px4Autopilot
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.estimate import EstimateError, EstimateErrorConfig, FrozenEstimate
from sim_vehicle.faults import LinkFaultConfig, LinkFaultCounts
from sim_vehicle.mocap import MocapConfig, MocapModel
from sim_vehicle.shaping import InputShaper
from sim_vehicle.smoothing import SensorSmoothing
from sim_vehicle.vehicle_faults import FaultSchedule, VehicleFaults
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

__all__ = ["GCS_RATES_HZ", "MAX_PEERS", "EmulatorConfig", "EmulatorStats", "VehicleSim"]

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
    link_faults: LinkFaultConfig = field(default_factory=LinkFaultConfig)
    """Seeded loss, bursts, delay, jitter, reordering, duplication and corruption on the vehicle port."""
    battery_pct: int = 95
    vehicle_faults: VehicleFaults = field(default_factory=VehicleFaults)
    """Payloads, gusts and a weak motor (the mocap's faults are in ``mocap``)."""
    estimate: EstimateErrorConfig = field(default_factory=EstimateErrorConfig)
    """The error of the autopilot's estimate (LOCAL_POSITION_NED, ODOMETRY) against the truth."""
    liftoff_speed_m_s: float = 0.0
    """A vehicle lifting off stays on the floor until its climb rate reaches this (0: it leaves in
    the first physics step its thrust exceeds its weight), as in ArduPilot SITL's ground contact."""
    sensor_smoothing_s: float = 0.0
    """Time constant of the tracker the sensors and the mocap see the physics through
    (:mod:`sim_vehicle.smoothing`, ArduPilot SITL's 0.1 s; 0: the physics as it is)."""
    input_shaping_s: float = 0.0
    """ArduCopter's shaping of the attitude asked for, its time constant (:mod:`sim_vehicle.shaping`;
    0: the loop holds what is asked)."""
    input_accel_max_rad_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The shaped target's largest angular acceleration, body x, y, z (0: no limit)."""
    attitude_gains: AttitudeGains | None = None
    """The attitude loop's gains (None: tuned from the vehicle profile)."""
    control_delay_s: float = 0.0
    """Time between the autopilot deciding what its attitude loop holds and the loop acting on it
    (whole ticks): a firmware's sensing, estimation and scheduling delays."""
    thrust_delayed: bool = True
    lost_acks: tuple[int, ...] = ()
    """Fault injection: the COMMAND_ACKs of these MAV_CMD ids are never sent (a link that loses
    them); the commands still act, and HEARTBEAT shows what they did."""
    """Whether the thrust waits ``control_delay_s`` as the attitude does (False: the thrust asked
    acts at once, the attitude's delay being its estimate's and its angle loop's)."""
    attitude_errors: tuple[tuple[float, float, float], ...] = ()
    """Fault injection: ``(t_s, roll_rad, pitch_rad)``, from ``t_s`` on (until the next) the
    autopilot's attitude estimate is tilted by these angles about the world's x and y against the
    truth, as PX4's EKF2 trades its accelerometer bias against its tilt.  Its loop holds the
    setpoint on that estimate, so the vehicle holds the setpoint less the error; ATTITUDE,
    ATTITUDE_QUATERNION and ODOMETRY report the estimate, the mocap the truth."""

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

    def in_outage(self, time_s: float) -> bool:
        """Whether a scheduled link outage holds at ``time_s`` of simulated time, s."""
        return any(start <= time_s < start + duration for start, duration in self.link_outages)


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
    unknown_packets: int = 0
    """Whole frames (CRC unchecked) of message ids the dialect does not define, ignored."""
    unhandled_packets: int = 0
    """Well-formed packets of messages the emulator does not act on (a peer's HEARTBEAT...), ignored."""
    rejected_attitudes: int = 0
    """SET_ATTITUDE_TARGET with a NaN, infinite or non-unit quaternion, ignored: the last good setpoint holds."""
    rejected_thrusts: int = 0
    """SET_ATTITUDE_TARGET with a NaN, infinite or out-of-range (outside -1..1) thrust, ignored likewise."""
    rejected_commands: int = 0
    acks_lost: int = 0
    """COMMAND_ACKs not sent (``EmulatorConfig.lost_acks``)."""
    """COMMAND_LONG with a NaN, infinite or out-of-range parameter where one is read, answered DENIED."""
    rejected_params: int = 0
    """PARAM_SET of an unknown name, or a NaN, infinite or out-of-range value, ignored (the held value is echoed)."""
    link_up: LinkFaultCounts = field(default_factory=LinkFaultCounts)
    """What the link faults did to the vehicle port's traffic in (offboard to vehicle)."""
    link_down: LinkFaultCounts = field(default_factory=LinkFaultCounts)
    """What the link faults did to the vehicle port's traffic out (vehicle to offboard)."""
    mocap_outliers: int = 0
    """Mocap frames with an outlier position (this and the fields below: see :meth:`VehicleSim.count_faults`)."""
    mocap_jumped: int = 0
    """Mocap frames offset by a jump."""
    mocap_frozen: int = 0
    """Mocap frames repeating the last pose (a stuck tracker)."""
    mocap_latency_stepped: int = 0
    """Mocap frames delivered with a stepped latency."""
    mocap_rate_skipped: int = 0
    """Ticks without a mocap frame because a rate step lowered the rate."""
    mocap_dropped: int = 0
    """Mocap frames lost in scheduled or random dropouts."""
    payloads_attached: int = 0
    """Payloads attached so far."""
    gust_steps: int = 0
    """Physics steps with a gust acting."""


class VehicleSim:
    """The simulated vehicle: dynamics, autopilot and mocap, advanced tick by tick (no I/O)."""

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        self._tick_s = config.tick_s
        self._steps = config.steps_per_tick
        faults = config.vehicle_faults
        self.quad = Quadrotor(config.vehicle, physics_rate_hz=config.physics_rate_hz, motor_scale=faults.motor_scale,
                              liftoff_speed_m_s=config.liftoff_speed_m_s, gains=config.attitude_gains)
        self.faults = FaultSchedule(faults, self.quad) if faults.scheduled else None
        self.state: RigidBodyState = self.quad.initial_state(config.start_position_m, config.start_yaw_rad)
        self._smoothing = SensorSmoothing(config.sensor_smoothing_s, self.state) if config.sensor_smoothing_s > 0.0 else None
        self.sensed_state: RigidBodyState = self.state
        """The state the autopilot's sensors and the mocap see (:mod:`sim_vehicle.smoothing`): the
        physics' own unless smoothed."""
        flavour = ArduCopterAutopilot if config.flavour == "ardupilot" else Px4Autopilot
        self.autopilot: Px4Autopilot = flavour(config.vehicle, config.autopilot)
        self.mocap = MocapModel(config.mocap, np.random.default_rng(config.seed))
        self.estimate = EstimateError(config.estimate, config.seed) if config.estimate.active else None
        self.frozen_estimate = FrozenEstimate()
        self._delay_ticks = round(config.control_delay_s / self._tick_s)
        self._shaper = (InputShaper(config.input_shaping_s, config.input_accel_max_rad_s2, self._tick_s)
                        if config.input_shaping_s > 0.0 else None)
        self._delayed: deque[AttitudeSetpoint | None] = deque()
        self.tick_index = 0
        for t, roll, pitch in config.attitude_errors:
            if not (math.isfinite(t) and t >= 0.0 and abs(roll) < 0.5 and abs(pitch) < 0.5):
                raise ValueError(f"an attitude error is (t_s >= 0, roll, pitch within 0.5 rad), got {(t, roll, pitch)}")
        self._attitude_errors = tuple(sorted((t, quaternion_from_euler(roll, pitch, 0.0))
                                             for t, roll, pitch in config.attitude_errors))

    def attitude_error(self, time_s: float) -> Quaternion | None:
        """The tilt of the autopilot's attitude estimate against the truth at ``time_s`` (None: none)."""
        error = None
        for t, q in self._attitude_errors:
            if t > time_s:
                break
            error = q
        return error

    def reported_attitude(self) -> Quaternion:
        """The attitude the autopilot reports: its estimate, the truth tilted by the injected error."""
        error = self.attitude_error(self.time_s) if self._attitude_errors else None
        attitude = self.state.attitude
        return attitude if error is None else quaternion_multiply(error, attitude)

    @property
    def time_s(self) -> float:
        """Simulated time, s (exact multiple of the tick)."""
        return self.tick_index * self._tick_s

    def tick(self) -> None:
        """Advance one communication period: autopilot decides, physics integrates, mocap captures."""
        setpoint = self.autopilot.control(self.time_s, self.state)
        if self._delay_ticks:
            delayed = self._delayed
            delayed.append(setpoint)
            late = delayed.popleft() if len(delayed) > self._delay_ticks else None
            if late is not None and setpoint is not None and not self.config.thrust_delayed:
                late = dataclasses.replace(late, thrust=setpoint.thrust)
            setpoint = late
        if self._shaper is not None:
            setpoint = self._shaper.shape(setpoint, self.reported_attitude())
        if self._attitude_errors and setpoint is not None:
            error = self.attitude_error(self.time_s)
            if error is not None:  # the loop brings its estimate, error times truth, to the setpoint
                setpoint = dataclasses.replace(
                    setpoint, attitude=quaternion_multiply(quaternion_conjugate(error), setpoint.attitude))
        if self.faults is None:
            self.state = self.quad.advance_steps(self.state, setpoint, self._steps)
        else:
            self.state = self.faults.advance(self.state, setpoint, self.tick_index * self._steps, self._steps)
        self.tick_index += 1
        smoothing = self._smoothing
        if smoothing is None:
            self.sensed_state = self.state
        else:
            smoothing.advance(self._tick_s, self.state)
            self.sensed_state = smoothing.sensed(self.state)
        self.mocap.capture(self.time_s, self.sensed_state)
        if self.estimate is not None:
            self.estimate.advance(self.time_s, airborne=not self.state.on_ground)

    def count_faults(self, stats: EmulatorStats) -> None:
        """Copy what the injected faults did so far (mocap and airframe) into ``stats``."""
        mocap = self.mocap.counts
        stats.mocap_outliers = mocap.outliers
        stats.mocap_jumped = mocap.jumped
        stats.mocap_frozen = mocap.frozen
        stats.mocap_latency_stepped = mocap.latency_stepped
        stats.mocap_rate_skipped = mocap.rate_skipped
        stats.mocap_dropped = mocap.scheduled_dropped + mocap.random_dropped
        if self.faults is not None:
            stats.payloads_attached = self.faults.counts.payloads_attached
            stats.gust_steps = self.faults.counts.gust_steps
