"""The offboard flight: phases, watchdogs and the control loop.

One :class:`OffboardFlight` flies one mission over one link, through these
phases (each change is logged as an event with its time)::

    CONNECT   wait for the autopilot's HEARTBEAT
    PREFLIGHT wait for a fresh, plausible pose stream inside the flight volume
    STREAM    stream level zero-thrust setpoints (PX4 wants >= 2 Hz before OFFBOARD)
    OFFBOARD  ask for OFFBOARD (MAV_CMD_DO_SET_MODE, main mode 6) and wait for the ACK
    ARM       arm (MAV_CMD_COMPONENT_ARM_DISARM) and wait for the ACK
    TAKEOFF   fly a quintic from where the vehicle stands to the first waypoint
    TRACK     fly the mission trajectory
    HOLD      hold the last waypoint
    LAND      descend to the floor, then idle until the vehicle reports landed
    DISARM    disarm and wait for the ACK (or the autopilot's own auto-disarm)

The loop is driven by poses.  In real time each ATT_POS_MOCAP is a control
tick (and a missing one still ticks after 1.5 periods, so the watchdogs run);
in lockstep each TIMESYNC request of the emulator is the tick, stamped with
simulated time.  Either way every tick sends exactly one SET_ATTITUDE_TARGET.

PREFLIGHT also sets the vehicle up before any check: it asks for the
telemetry it needs (MAV_CMD_SET_MESSAGE_INTERVAL), reads the hover thrust
parameter of the autopilot profile (:mod:`flight.autopilots`), and on
ArduPilot sets and verifies ``GUID_OPTIONS`` through the parameter protocol.
Every command and parameter request is retried (``command_timeout_s``,
``command_retries``) and its answer logged in words.  The checks then need:
the autopilot identified; the pose fresh, at no less than half the expected
rate, without jumps, inside the flight volume; the trajectory inside the
geofence; the battery above ``min_battery_pct`` where reported; and the
autopilot's pre-arm checks passing (waited for up to ``armable_timeout_s``,
with a countdown).  A dry run stops after STREAM and says what it would do.

Failsafes: a pose older than ``pose_timeout_s`` (the estimator coasts until
then) switches the autopilot to its land mode (PX4 AUTO.LAND, ArduPilot LAND)
and stops closing the loop; leaving the geofence lands from where the vehicle
is; a silent autopilot (no HEARTBEAT for ``link_timeout_s``) is ``LINK_LOST``
(the flight waits ``link_lost_wait_s`` for the link to return, then asks an
armed vehicle to land); an interrupt (Ctrl-C, SIGTERM) lands from where the
vehicle is.  Each event is logged with its time.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from flight.autopilots import AutopilotProfile, climb_rate_thrust, resolve_profile
from flight.control import AttitudeCommand, PDController
from flight.errors import CommandRejected, ConfigError, LinkTimeout
from flight.estimation import EstimatedState, EstimatorConfig, PoseEstimator
from flight.frames import Quaternion
from flight.link import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    AttitudeReport,
    CommandAck,
    Heartbeat,
    LandedState,
    LocalPosition,
    MavlinkLink,
    MocapPose,
    ParamValue,
    StatusText,
    SysStatus,
    TickRequest,
)
from flight.setup import SetupSequence
from flight.sinks import FlightSink
from flight.trajectory import Setpoint, Trajectory, quintic
from flight.vehicle import GRAVITY_M_S2, VehicleProfile

__all__ = ["SAMPLE_COLUMNS", "FlightConfig", "FlightResult", "OffboardFlight", "Outcome", "Phase", "SafetyOptions"]

log = logging.getLogger(__name__)

_COMMAND_NAMES = {MAV_CMD_DO_SET_MODE: "MAV_CMD_DO_SET_MODE", MAV_CMD_COMPONENT_ARM_DISARM: "MAV_CMD_COMPONENT_ARM_DISARM",
                  MAV_CMD_SET_MESSAGE_INTERVAL: "MAV_CMD_SET_MESSAGE_INTERVAL"}
_ON_FLOOR_M = 0.03  # this close to the floor a vehicle with less thrust than weight rests on it
# Where the thrust command does not say how the vehicle accelerates (ArduPilot's climb-rate
# meaning of thrust): no input, and the process noise of a constant-velocity filter.
_NO_INPUT_TUNING = EstimatorConfig(acceleration_noise_m_s2=2.0, bias_noise_m_s2_per_sqrt_s=0.0)


class Phase(enum.IntEnum):
    """Flight phases, in order (the value is logged in the samples table)."""

    CONNECT = 0
    PREFLIGHT = 1
    STREAM = 2
    OFFBOARD = 3
    ARM = 4
    TAKEOFF = 5
    TRACK = 6
    HOLD = 7
    LAND = 8
    DISARM = 9
    FAILSAFE_LAND = 10
    DONE = 11
    LINK_LOST = 12


class Outcome(enum.Enum):
    """How a flight ended; ``.value`` is the message shown to the user."""

    COMPLETED = "mission flown, landed and disarmed"
    INTERRUPTED = "interrupted: landed and disarmed"
    POSE_LOST = "pose lost: the autopilot was switched to LAND"
    LINK_LOST = "link lost: the autopilot stopped answering"
    REJECTED = "a command was refused by the vehicle; nothing flew"
    ABORTED_BEFORE_ARMING = "stopped before arming; nothing flew"
    PREFLIGHT_FAILED = "a preflight check failed; nothing armed"
    GEOFENCE = "geofence breach: landed from where the vehicle was and disarmed"
    DRY_RUN = "dry run: every check passed; nothing armed"

    @property
    def completed(self) -> bool:
        """Whether the mission was flown to its end."""
        return self is Outcome.COMPLETED


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """Timing and safety settings of the offboard loop (all times in s, on the flight clock)."""

    pose_timeout_s: float = 0.5
    link_timeout_s: float = 3.0
    connect_timeout_s: float = 10.0
    preflight_timeout_s: float = 10.0
    preflight_poses: int = 10
    stream_before_offboard_s: float = 0.5
    command_timeout_s: float = 0.5
    command_retries: int = 3
    hold_s: float = 2.0
    takeoff_speed_m_s: float = 0.5
    land_speed_m_s: float = 0.3
    landed_confirm_s: float = 0.3
    expected_pose_rate_hz: float = 100.0
    wall_silence_timeout_s: float = 5.0
    geofence_margin_m: float = 0.5
    min_battery_pct: float = 20.0
    armable_timeout_s: float = 60.0
    max_pose_jump_m: float = 0.2
    min_pose_rate_fraction: float = 0.5
    forward_rate_hz: float = 50.0
    link_lost_wait_s: float = 10.0
    climb_gain_1_s: float = 1.5
    status_rate_hz: float = 2.0
    land_timeout_s: float = 10.0


SAMPLE_COLUMNS = (
    "t_s", "phase", "mission_t_s",
    "x_des_m", "y_des_m", "z_des_m", "x_m", "y_m", "z_m",
    "vx_des_m_s", "vy_des_m_s", "vz_des_m_s", "vx_m_s", "vy_m_s", "vz_m_s",
    "ax_des_m_s2", "ay_des_m_s2", "az_des_m_s2",
    "yaw_des_rad", "yaw_rad",
    "thrust_n", "thrust_norm", "roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad",
    "pose_age_s", "flags",
)
"""Columns of the samples table, one row per control tick (ENU, SI)."""

FLAG_COASTING = 1
"""The pose was older than 1.5 sample periods: the estimate was predicted."""
FLAG_SATURATED = 2
"""A tilt or thrust clamp changed the controller's output."""
FLAG_FAILSAFE = 4
"""The loop was not closed (failsafe descent)."""


@dataclass(slots=True)
class FlightResult:
    """What one flight produced (filled by the loop; read by the CLI and the run log)."""

    outcome: Outcome = Outcome.ABORTED_BEFORE_ARMING
    samples: np.ndarray = field(default_factory=lambda: np.zeros((0, len(SAMPLE_COLUMNS))))
    events: list[tuple[float, str]] = field(default_factory=list)
    trajectory: Trajectory | None = None
    wall_time_s: float = 0.0
    sim_time_s: float = 0.0
    latencies_s: list[float] = field(default_factory=list)
    link_stats: dict[str, int] = field(default_factory=dict)


@dataclass(slots=True)
class _Pending:
    command: int
    params: tuple[float, ...]
    sent_at: float
    attempts: int = 1
    result: int | None = None


@dataclass(frozen=True, slots=True)
class SafetyOptions:
    """How to treat the vehicle: autopilot family, pose source, fence, dry run.

    Attributes
    ----------
    autopilot:
        ``auto`` (from HEARTBEAT.autopilot), ``px4`` or ``ardupilot``.
    pose_source:
        ``mocap`` (ATT_POS_MOCAP/ODOMETRY on the link or the pose port) or
        ``autopilot`` (LOCAL_POSITION_NED + ATTITUDE_QUATERNION of the vehicle).
    forward_mocap:
        Forward each mocap pose to the autopilot's estimator (PX4 ODOMETRY
        with estimator VISION; ArduPilot VISION_POSITION_ESTIMATE).
    dry_run:
        Do everything except switching mode and arming; say what would happen.
    geofence_m:
        ``(x0, x1, y0, y1, z0, z1)`` ENU bounds the fence is built from (the
        world's bounds or the vehicle's flight volume); ``None`` disables it.
    ardupilot_thrust:
        ``thrust`` (set GUID_OPTIONS bit 3) or ``climb_rate`` (keep
        ArduPilot's default meaning and map to it).
    """

    autopilot: str = "auto"
    pose_source: str = "mocap"
    forward_mocap: bool = False
    dry_run: bool = False
    geofence_m: tuple[float, float, float, float, float, float] | None = None
    ardupilot_thrust: str = "thrust"


class OffboardFlight:
    """Flies one trajectory over one link (mutable; one instance per flight).

    Parameters
    ----------
    link:
        An open MAVLink link to the vehicle.
    trajectory:
        The mission trajectory (ENU), starting at its first waypoint.
    controller:
        Position controller.
    vehicle:
        The profile the offboard side believes (mass, thrust curve, flight volume).
    config:
        Timing and safety settings.
    lockstep:
        Take time from the vehicle's TIMESYNC ticks (emulator lockstep) instead of ``clock``.
    clock:
        Real-time clock (ignored in lockstep).
    on_tick:
        Called after every control tick with the phase, flight time and the
        current position error norm (the CLI's status line); must be cheap.
    sinks:
        Live consumers of every samples row and event (see :mod:`flight.sinks`).
    """

    def __init__(
        self,
        link: MavlinkLink,
        trajectory: Trajectory,
        controller: PDController,
        vehicle: VehicleProfile,
        config: FlightConfig,
        *,
        lockstep: bool,
        clock: Callable[[], float] = time.monotonic,
        on_tick: Callable[[Phase, float, float, float], None] | None = None,
        sinks: Sequence[FlightSink] = (),
        safety: SafetyOptions = SafetyOptions(),
    ) -> None:
        self._link = link
        self._trajectory = trajectory
        self._controller = controller
        self._vehicle = vehicle
        self._config = config
        self._lockstep = lockstep
        self._clock = clock
        self._on_tick = on_tick
        self._sinks = tuple(sinks)
        self._estimator = PoseEstimator()
        self.phase = Phase.CONNECT
        self._phase_start = 0.0
        self._now = 0.0
        self._t0: float | None = None
        self._last_heartbeat: Heartbeat | None = None
        self._last_heartbeat_s = -math.inf
        self._next_heartbeat_s = 0.0
        self._landed_state = 0
        self._landed_since: float | None = None
        self._poses = 0
        self._pending: _Pending | None = None
        self._takeoff: Trajectory | None = None
        self._landing: Trajectory | None = None
        self._land_from: Setpoint | None = None
        self._outcome_after_landing = Outcome.COMPLETED
        self._rows: list[tuple[float, ...]] = []
        self._result = FlightResult(trajectory=trajectory)
        self._pose_period = 1.0 / config.expected_pose_rate_hz
        self._coasting = False
        # The acceleration the last thrust command makes: the estimator's input.
        self._input_acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._floor_z_m = 0.0  # the height the vehicle rested at in preflight
        self.interrupt_requested = False
        self._safety = safety
        self._profile: AutopilotProfile | None = None
        self._setup: SetupSequence | None = None
        self._sys_status: SysStatus | None = None
        self._last_text = ""
        self._from_autopilot = safety.pose_source == "autopilot"
        self._autopilot_attitude: Quaternion | None = None
        self._preflight_first_s: float | None = None
        self._preflight_last_s = 0.0
        self._preflight_count = 0
        self._preflight_prev: tuple[float, float, float] | None = None
        self._max_jump_m = 0.0
        self._checks_passed = False
        self._armable_since: float | None = None
        self._next_countdown_s = 0.0
        self._forward_next_s = -math.inf
        self._forward_period_s = 1.0 / config.forward_rate_hz
        self._climb_rate = False
        fence = safety.geofence_m
        if fence is not None:
            m = config.geofence_margin_m
            fence = (fence[0] - m, fence[1] + m, fence[2] - m, fence[3] + m, fence[4] - m, fence[5] + m)
        self._fence = fence
        self._last_custom_mode: int | None = None
        self._failsafe_outcome = Outcome.POSE_LOST
        self._link_gap = False

    # ---------------------------------------------------------------- helpers
    def _event(self, text: str) -> None:
        t = round(self._now, 6)
        self._result.events.append((t, text))
        log.info("t=%.3f %s", self._now, text)
        for sink in self._sinks:
            sink.event(t, text)

    def _enter(self, phase: Phase) -> None:
        self.phase = phase
        self._phase_start = self._now
        self._event(f"phase {phase.name}")

    def _send_command(self, command: int, params: tuple[float, ...]) -> None:
        self._pending = _Pending(command, params, self._now)
        self._link.queue_command(command, params)

    def _command_state(self) -> int | None:
        """The pending command's MAV_RESULT once acknowledged; resends on timeout.

        Raises
        ------
        LinkTimeout
            No ACK after all retries.
        """
        p = self._pending
        assert p is not None
        if p.result is not None:
            return p.result
        if self._now - p.sent_at >= self._config.command_timeout_s:
            if p.attempts > self._config.command_retries:
                raise LinkTimeout(f"{_COMMAND_NAMES.get(p.command, p.command)} was never acknowledged")
            self._link.queue_command(p.command, p.params, confirmation=p.attempts)
            p.attempts += 1
            p.sent_at = self._now
        return None

    # ------------------------------------------------------------------ loop
    def run(self) -> FlightResult:
        """Fly until landed and disarmed, or a failsafe ends the flight.

        Raises
        ------
        LinkTimeout
            Nothing answered at the address (connect timeout).
        """
        wall_start = time.monotonic()
        link = self._link
        cfg = self._config
        link.queue_heartbeat()
        link.flush()
        last_datagram_wall = wall_start
        last_tick_wall = wall_start
        try:
            while self.phase is not Phase.DONE:
                wait = cfg.wall_silence_timeout_s if self._lockstep else self._pose_period * 1.5
                try:
                    events = link.poll(wait)
                except LinkTimeout:
                    events = None
                wall = time.monotonic()
                if events is None:
                    silent_s = wall - last_datagram_wall
                    if self.phase is Phase.CONNECT and silent_s > cfg.connect_timeout_s:
                        rejected = link.stats.unsigned_rejected + link.stats.bad_signatures
                        hint = (f" ({rejected} packets rejected for missing or wrong signatures: does the vehicle sign "
                                "with the same key?)") if rejected else ""
                        raise LinkTimeout(f"no MAVLink heartbeat within {cfg.connect_timeout_s:g} s{hint}") from None
                    if self._lockstep:
                        if silent_s > cfg.wall_silence_timeout_s and self.phase is not Phase.CONNECT:
                            self._now += silent_s
                            self._finish(Outcome.LINK_LOST, "link lost: the emulator stopped ticking")
                        if self.phase is Phase.CONNECT:
                            link.queue_heartbeat()
                            link.flush()
                        continue
                    if self.phase is Phase.CONNECT:
                        if wall - last_tick_wall > 1.0:
                            link.queue_heartbeat()
                            link.flush()
                            last_tick_wall = wall
                        continue
                    self._tick(self._clock(), pose_arrived=False)
                    link.flush()
                    last_tick_wall = wall
                    continue
                last_datagram_wall = wall
                tick_ns = None
                if self._lockstep:
                    for ev in events:
                        if isinstance(ev, TickRequest):
                            tick_ns = ev.time_ns
                    if tick_ns is None:
                        now = self._now
                    else:
                        now = tick_ns * 1e-9
                else:
                    now = self._clock()
                if tick_ns is not None and now - self._now > cfg.link_timeout_s and self.phase is not Phase.CONNECT:
                    # Nothing came for longer than the link timeout (in simulated time):
                    # the link was out even if this very datagram carries a HEARTBEAT.
                    self._link_gap = True
                pose_arrived = self._absorb(events, now)
                if self._lockstep:
                    if tick_ns is not None:
                        self._tick(now, pose_arrived)
                        link.queue_tick_reply(tick_ns)
                        link.flush()
                elif pose_arrived or (self.phase is not Phase.CONNECT and wall - last_tick_wall > self._pose_period * 1.5):
                    self._tick(now, pose_arrived)
                    link.flush()
                    if pose_arrived and self._rows:
                        self._result.latencies_s.append(time.monotonic() - wall)
                    last_tick_wall = wall
        finally:
            self._result.wall_time_s = time.monotonic() - wall_start
            self._result.sim_time_s = self._now
            if self._rows:
                self._result.samples = np.asarray(self._rows, dtype=float)
        return self._result

    def _absorb(self, events: list[object], now: float) -> bool:
        pose_arrived = False
        for ev in events:
            if isinstance(ev, MocapPose):
                if self._from_autopilot:
                    continue
                self._pose(ev.capture_time_s, now, ev.position_m, ev.attitude)
                pose_arrived = True
                if self._safety.forward_mocap and now >= self._forward_next_s and self._profile is not None:
                    self._forward_next_s = now + self._forward_period_s
                    if self._profile.forward_message == "ODOMETRY":
                        self._link.queue_vision_odometry(ev.capture_time_s, ev.position_m, ev.attitude)
                    else:
                        self._link.queue_vision_position_estimate(ev.capture_time_s, ev.position_m, ev.attitude)
            elif isinstance(ev, LocalPosition):
                if self._from_autopilot and self._autopilot_attitude is not None:
                    self._pose(ev.time_s, now, ev.position_m, self._autopilot_attitude)
                    pose_arrived = True
            elif isinstance(ev, AttitudeReport):
                self._autopilot_attitude = ev.attitude
            elif isinstance(ev, Heartbeat):
                if self._last_heartbeat is not None and self._last_heartbeat.armed != ev.armed:
                    self._now = max(self._now, now)
                    self._event("vehicle reports " + ("armed" if ev.armed else "disarmed"))
                if ev.custom_mode != self._last_custom_mode and self._last_custom_mode is not None:
                    self._now = max(self._now, now)
                    self._event(f"vehicle mode now custom_mode {ev.custom_mode}")
                self._last_custom_mode = ev.custom_mode
                self._last_heartbeat = ev
                self._last_heartbeat_s = now
            elif isinstance(ev, CommandAck):
                if self._setup is not None and self._setup.offer(ev):
                    pass
                elif self._pending is not None and ev.command == self._pending.command:
                    self._pending.result = ev.result
            elif isinstance(ev, LandedState):
                self._landed_state = ev.state
            elif isinstance(ev, SysStatus):
                self._sys_status = ev
            elif isinstance(ev, ParamValue):
                if self._setup is not None:
                    self._setup.offer(ev)
            elif isinstance(ev, StatusText):
                self._now = max(self._now, now)
                self._last_text = ev.text
                self._event(f"vehicle says: {ev.text}")
        return pose_arrived

    def _pose(self, capture_s: float, now: float, position_m: tuple[float, float, float], attitude: Quaternion) -> None:
        self._estimator.update(capture_s, now, position_m, attitude, self._input_acceleration)
        self._poses += 1
        if self.phase is Phase.PREFLIGHT:
            if self._preflight_first_s is None:
                self._preflight_first_s = now
            self._preflight_last_s = now
            self._preflight_count += 1
            prev = self._preflight_prev
            if prev is not None:
                self._max_jump_m = max(self._max_jump_m, math.dist(prev, position_m))
            self._preflight_prev = position_m

    # ------------------------------------------------------------------ tick
    def _tick(self, now: float, pose_arrived: bool) -> None:
        self._now = now
        link, cfg = self._link, self._config
        if now >= self._next_heartbeat_s:
            link.queue_heartbeat()
            self._next_heartbeat_s = now + 1.0
        if self.phase is Phase.LINK_LOST:
            self._link_lost(now)
            return
        gap, self._link_gap = self._link_gap, False
        if self.phase is not Phase.CONNECT and (gap or now - self._last_heartbeat_s > cfg.link_timeout_s):
            if self.phase in (Phase.CONNECT, Phase.PREFLIGHT, Phase.STREAM, Phase.OFFBOARD):
                self._finish(Outcome.LINK_LOST, f"failsafe: no HEARTBEAT for {cfg.link_timeout_s:g} s (before arming)")
                return
            self._event(f"failsafe: no HEARTBEAT for {cfg.link_timeout_s:g} s; link lost, waiting up to "
                        f"{cfg.link_lost_wait_s:g} s for it to return")
            self._enter(Phase.LINK_LOST)
            self._pending = None
            return
        if self.interrupt_requested:
            self.interrupt_requested = False
            self._interrupt()
        self._advance_phase(now)
        if self.phase is Phase.DONE:
            return
        self._control(now, pose_arrived)

    def _link_lost(self, now: float) -> None:
        # Setpoints stop: the autopilot's own setpoint-loss failsafe owns the
        # vehicle now (PX4 lands; ArduPilot levels and holds, so a returning
        # link is used to ask it to land).
        cfg = self._config
        hb = self._last_heartbeat
        back = now - self._last_heartbeat_s <= cfg.link_timeout_s and hb is not None
        if back and hb is not None:
            if not hb.armed:
                self._finish(Outcome.LINK_LOST, "link back: the vehicle is disarmed")
                return
            if self._pending is None:
                assert self._profile is not None
                self._event(f"link back with the vehicle armed: asking for {self._profile.land_mode_name}")
                self._send_command(MAV_CMD_DO_SET_MODE, self._profile.land_mode)
            else:
                try:
                    self._command_state()
                except LinkTimeout:
                    self._pending = None
        if now - self._phase_start > cfg.link_lost_wait_s + (60.0 if back else 0.0):
            self._finish(Outcome.LINK_LOST, "link lost: the autopilot's own failsafe has the vehicle")

    def _interrupt(self) -> None:
        if self.phase in (Phase.TAKEOFF, Phase.TRACK, Phase.HOLD):
            self._event("interrupt: landing from the current position")
            self._outcome_after_landing = Outcome.INTERRUPTED
            self._start_landing(self._reference(self._now))
        elif self.phase <= Phase.ARM:
            self._event("interrupt before arming")
            self._finish(Outcome.ABORTED_BEFORE_ARMING, "stopped before arming")
        elif self.phase is Phase.LAND:
            self._outcome_after_landing = Outcome.INTERRUPTED

    def _finish(self, outcome: Outcome, why: str) -> None:
        self._result.outcome = outcome
        self._event(why)
        self.phase = Phase.DONE

    def _advance_phase(self, now: float) -> None:
        cfg = self._config
        phase = self.phase
        elapsed = now - self._phase_start
        if phase is Phase.CONNECT:
            hb = self._last_heartbeat
            if hb is not None:
                try:
                    self._profile = resolve_profile(self._safety.autopilot, hb.autopilot)
                except ConfigError as exc:
                    self._finish(Outcome.ABORTED_BEFORE_ARMING, f"connect: {exc}")
                    return
                self._event(f"connect: autopilot {hb.autopilot} ({self._profile.name}) type {hb.vehicle_type} "
                            f"system {hb.system_id} component {hb.component_id}")
                self._enter(Phase.PREFLIGHT)
                self._start_setup(self._profile)
        elif phase is Phase.PREFLIGHT:
            if not self._setup_done(now):
                return
            if not self._checks_passed:
                if self._poses >= cfg.preflight_poses and self._estimator.estimate(now).age_s < cfg.pose_timeout_s:
                    why = self._preflight_checks(now)
                    if why is not None:
                        self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: {why}")
                        return
                    self._checks_passed = True
                elif elapsed > cfg.preflight_timeout_s:
                    self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: no fresh pose stream within {cfg.preflight_timeout_s:g} s "
                                 f"({self._poses} poses from the {self._safety.pose_source})")
                    return
                else:
                    return
            if self._wait_armable(now):
                self._event("preflight passed")
                self._enter(Phase.STREAM)
        elif phase is Phase.STREAM:
            if elapsed >= cfg.stream_before_offboard_s:
                assert self._profile is not None
                if self._safety.dry_run:
                    self._finish(Outcome.DRY_RUN, self._dry_run_summary(now))
                    return
                self._enter(Phase.OFFBOARD)
                self._send_command(MAV_CMD_DO_SET_MODE, self._profile.offboard_mode)
        elif phase in (Phase.OFFBOARD, Phase.ARM):
            result = self._command_state()
            if result is None:
                return
            if result != 0:
                command = self._pending.command if self._pending else 0
                rejected = CommandRejected(command, _COMMAND_NAMES.get(command, "command"), result)
                said = f" (the vehicle said: '{self._last_text}')" if self._last_text else ""
                what = f"{self._profile.offboard_mode_name} " if phase is Phase.OFFBOARD and self._profile else ""
                self._finish(Outcome.REJECTED, f"{what}{rejected}{said}; stopping before anything flies")
                return
            self._pending = None
            if phase is Phase.OFFBOARD:
                self._enter(Phase.ARM)
                self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
            else:
                self._start_takeoff(now)
        elif phase is Phase.TAKEOFF:
            assert self._takeoff is not None
            if elapsed >= self._takeoff.duration_s:
                self._t0 = now
                self._enter(Phase.TRACK)
        elif phase is Phase.TRACK:
            if self._t0 is not None and now - self._t0 >= self._trajectory.duration_s:
                self._enter(Phase.HOLD)
        elif phase is Phase.HOLD:
            if elapsed >= cfg.hold_s:
                self._start_landing(self._reference(now))
        elif phase is Phase.LAND:
            assert self._landing is not None
            if elapsed > self._landing.duration_s + cfg.land_timeout_s and self._profile is not None:
                # Still in the air long after the descent should have ended (a true
                # mass far from the believed one, ground effect...): let the autopilot land.
                self._event(f"failsafe: not landed {cfg.land_timeout_s:g} s after the descent; switching the "
                            f"autopilot to {self._profile.land_mode_name}")
                self._failsafe_outcome = self._outcome_after_landing
                self._enter(Phase.FAILSAFE_LAND)
                self._send_command(MAV_CMD_DO_SET_MODE, self._profile.land_mode)
                return
            if self._landed_state == 1 or self._looks_landed(now):
                if self._landed_since is None:
                    self._landed_since = now
                if now - self._landed_since >= cfg.landed_confirm_s:
                    self._event("landed")
                    self._enter(Phase.DISARM)
                    self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))
            else:
                self._landed_since = None
        elif phase is Phase.DISARM:
            heartbeat_disarmed = self._last_heartbeat is not None and not self._last_heartbeat.armed
            result = self._command_state()
            if result == 0 or heartbeat_disarmed:
                self._finish(self._outcome_after_landing, "disarmed")
            elif result is not None:
                self._event(f"disarm refused (result {result}); idling until the autopilot disarms")
                self._pending = None
                self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))
        elif phase is Phase.FAILSAFE_LAND:
            if self._last_heartbeat is not None and not self._last_heartbeat.armed:
                self._finish(self._failsafe_outcome, "failsafe: vehicle landed and disarmed")
            elif self._pending is not None and self._pending.result is None:
                try:
                    self._command_state()
                except LinkTimeout:
                    self._event("the land mode was never acknowledged; still commanding a level descent")
                    self._pending = None
            elif self._pending is not None and self._pending.result is not None:
                if self._pending.result != 0:
                    self._event(f"land mode refused ({CommandRejected.RESULT_NAMES.get(self._pending.result, self._pending.result)}); "
                                "still commanding a level descent")
                self._pending = None

    # -------------------------------------------------------------- preflight
    def _start_setup(self, profile: AutopilotProfile) -> None:
        cfg = self._config
        self._climb_rate = profile.name == "ardupilot" and self._safety.ardupilot_thrust == "climb_rate"
        if self._climb_rate:
            self._estimator.configure(_NO_INPUT_TUNING)
        self._setup = SetupSequence(
            self._link, profile, self._vehicle, climb_rate=self._climb_rate,
            pose_rate_hz=cfg.expected_pose_rate_hz if self._from_autopilot else None, status_rate_hz=cfg.status_rate_hz,
            command_timeout_s=cfg.command_timeout_s, command_retries=cfg.command_retries, event=self._event)

    def _setup_done(self, now: float) -> bool:
        """Advance the setup requests; True once all are answered (or given up)."""
        setup = self._setup
        assert setup is not None
        done, why = setup.advance(now)
        if why is not None:
            self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: {why}")
            return False
        if done:
            self._vehicle = setup.vehicle  # with the hover thrust the autopilot reported
        return done

    def _preflight_checks(self, now: float) -> str | None:
        """Every check before arming; the reason of the first failure, or None."""
        cfg = self._config
        state = self._estimator.estimate(now)
        x, y, z = state.position_m
        self._floor_z_m = z
        span = self._preflight_last_s - (self._preflight_first_s or self._preflight_last_s)
        if self._preflight_count >= 2 and span > 0:
            rate = (self._preflight_count - 1) / span
            self._event(f"preflight: pose rate {rate:.1f} Hz (expected {cfg.expected_pose_rate_hz:g})")
            if rate < cfg.min_pose_rate_fraction * cfg.expected_pose_rate_hz:
                return (f"pose rate {rate:.1f} Hz is below {cfg.min_pose_rate_fraction:g} x the expected "
                        f"{cfg.expected_pose_rate_hz:g} Hz")
        if self._max_jump_m > cfg.max_pose_jump_m:
            return f"the pose jumped {self._max_jump_m:.3f} m between two samples on the ground (limit {cfg.max_pose_jump_m:g} m)"
        # Mocap noise puts a vehicle on the floor a few mm below z = 0: allow 5 cm.
        if not self._vehicle.contains((x, y, z + 0.05)) and not self._vehicle.contains((x, y, z - 0.05)):
            return f"vehicle at {_fmt(state.position_m)} is outside the flight volume"
        self._event(f"preflight: pose at {_fmt(state.position_m)}, no jumps (largest step {self._max_jump_m:.3f} m)")
        if self._fence is not None:
            if not self._inside_fence(state.position_m):
                return f"vehicle at {_fmt(state.position_m)} is outside the geofence {_fmt6(self._fence)}"
            n = max(2, int(self._trajectory.duration_s * 20.0) + 1)
            for i in range(n):
                p = self._trajectory.sample(self._trajectory.duration_s * i / (n - 1)).position_m
                if not self._inside_fence(p):
                    return f"the trajectory leaves the geofence {_fmt6(self._fence)} at {_fmt(p)}"
            self._event(f"preflight: trajectory inside the geofence {_fmt6(self._fence)}")
        status = self._sys_status
        if status is not None and status.battery_remaining_pct >= 0:
            if status.battery_remaining_pct < cfg.min_battery_pct:
                return f"battery at {status.battery_remaining_pct} % (minimum {cfg.min_battery_pct:g} %)"
            self._event(f"preflight: battery {status.battery_remaining_pct} %, {status.battery_voltage_v:.2f} V")
        else:
            self._event("preflight: battery not reported")
        return None

    def _wait_armable(self, now: float) -> bool:
        status = self._sys_status
        if status is None or status.armable:
            if self._armable_since is not None:
                self._event("preflight: the autopilot is armable")
            return True
        cfg = self._config
        if self._armable_since is None:
            self._armable_since = now
            self._next_countdown_s = now
        left = cfg.armable_timeout_s - (now - self._armable_since)
        said = f" (last message: '{self._last_text}')" if self._last_text else ""
        if left <= 0:
            self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: the autopilot did not become armable within "
                         f"{cfg.armable_timeout_s:g} s{said}")
            return False
        if now >= self._next_countdown_s:
            self._next_countdown_s = now + 5.0
            text = f"waiting for the autopilot to become armable (pre-arm checks failing): {left:.0f} s left{said}"
            self._event(text)
            log.warning("%s", text)
        return False

    def _dry_run_summary(self, now: float) -> str:
        profile = self._profile
        assert profile is not None
        start = self._estimator.estimate(now).position_m
        first = self._trajectory.waypoints_m[0]
        mode = ", ".join(f"{v:g}" for v in profile.offboard_mode)
        return (f"dry run: every check passed. Would switch to {profile.offboard_mode_name} (MAV_CMD_DO_SET_MODE {mode}), "
                f"arm, take off from {_fmt(start)} to {_fmt(tuple(first))}, fly the {self._trajectory.kind} trajectory "
                f"for {self._trajectory.duration_s:.1f} s, hold {self._config.hold_s:g} s, land at "
                f"{self._config.land_speed_m_s:g} m/s and disarm; nothing was armed")

    def _inside_fence(self, p: tuple[float, float, float] | Sequence[float]) -> bool:
        f = self._fence
        assert f is not None
        return f[0] <= p[0] <= f[1] and f[2] <= p[1] <= f[3] and f[4] <= p[2] <= f[5]

    def _looks_landed(self, now: float) -> bool:
        state = self._estimator.estimate(now)
        return state.position_m[2] < 0.03 and abs(state.velocity_m_s[2]) < 0.1

    def _start_takeoff(self, now: float) -> None:
        start = self._estimator.estimate(now).position_m
        first = self._trajectory.waypoints_m[0]
        distance = math.dist(start, first)
        duration = max(distance / self._config.takeoff_speed_m_s, 1.0)
        self._takeoff = quintic(np.array([start, first]), [duration], yaw_rad=self._trajectory.sample(0.0).yaw_rad)
        self._enter(Phase.TAKEOFF)

    def _start_landing(self, reference: Setpoint) -> None:
        x, y, z = reference.position_m
        duration = max(z / self._config.land_speed_m_s, 1.0)
        # Aim 5 cm below the floor so the vehicle settles with reduced thrust.
        self._landing = quintic(np.array([[x, y, z], [x, y, -0.05]]), [duration], yaw_rad=reference.yaw_rad)
        self._landed_since = None
        self._enter(Phase.LAND)

    def _reference(self, now: float) -> Setpoint:
        phase = self.phase
        if phase is Phase.TAKEOFF and self._takeoff is not None:
            return self._takeoff.sample(now - self._phase_start)
        if phase is Phase.LAND and self._landing is not None:
            return self._landing.sample(now - self._phase_start)
        t = 0.0 if self._t0 is None else now - self._t0
        return self._trajectory.sample(t)

    # --------------------------------------------------------------- control
    def _control(self, now: float, pose_arrived: bool) -> None:
        phase = self.phase
        link = self._link
        if phase < Phase.TAKEOFF or phase is Phase.DISARM:
            # Proof of life before OFFBOARD and after landing: level, zero thrust.
            yaw = self._estimator.estimate(now).yaw_rad if self._estimator.initialized else 0.0
            link.queue_attitude_target(now, 0.0, 0.0, yaw, 0.0)
            self._input_acceleration = (0.0, 0.0, 0.0)  # no thrust asked: the vehicle rests where it is
            return
        state = self._estimator.estimate(now, self._input_acceleration)
        if phase is Phase.FAILSAFE_LAND:
            self._failsafe_descent(now, state)
            return
        if state.age_s > self._config.pose_timeout_s:
            assert self._profile is not None
            self._event(f"failsafe: no pose for {state.age_s:.3f} s; switching the autopilot to {self._profile.land_mode_name}")
            self._enter(Phase.FAILSAFE_LAND)
            self._send_command(MAV_CMD_DO_SET_MODE, self._profile.land_mode)
            self._failsafe_descent(now, state)
            return
        fence = self._fence
        if fence is not None and phase is not Phase.LAND:
            p = state.position_m
            if not (fence[0] <= p[0] <= fence[1] and fence[2] <= p[1] <= fence[3] and fence[4] <= p[2] <= fence[5]):
                self._event(f"failsafe: geofence breach at {_fmt(p)} (fence {_fmt6(fence)}); landing from here")
                self._outcome_after_landing = Outcome.GEOFENCE
                here = self._reference(now)
                self._start_landing(dataclasses.replace(here, position_m=(p[0], p[1], max(p[2], 0.0))))
                phase = self.phase
        coasting = state.age_s > 1.5 * self._pose_period
        if coasting != self._coasting:
            self._coasting = coasting
            self._event("pose dropout: coasting on prediction" if coasting else "pose back")
        reference = self._reference(now)
        if phase is Phase.LAND and self._landed_since is not None:
            command = AttitudeCommand(0.0, 0.0, 0.0, reference.yaw_rad)
        else:
            command = self._controller.update(state, reference)
        if self._climb_rate:
            climb = reference.velocity_m_s[2] + self._config.climb_gain_1_s * (reference.position_m[2] - state.position_m[2])
            thrust = 0.0 if command.thrust_n == 0.0 else climb_rate_thrust(climb, *self._climb_speeds())
        else:
            thrust = self._vehicle.normalized_thrust(command.thrust_n)
        link.queue_attitude_target(now, command.roll_rad, command.pitch_rad, command.yaw_rad, thrust)
        if not coasting:
            # Through a dropout the input stays that of the last command made on a fresh
            # pose: commands made on the prediction would feed back into it.
            self._input_acceleration = self._expected_acceleration(command.thrust_n, state)
        flags = (FLAG_COASTING if coasting else 0) | (FLAG_SATURATED if command.saturated else 0)
        self._record(now, reference, state, command, thrust, flags)

    def _failsafe_descent(self, now: float, state: EstimatedState) -> None:
        # Open loop, level, a little under hover thrust: a slow sink if the
        # autopilot did not take over.
        thrust_n = 0.9 * self._vehicle.mass_kg * 9.81
        if self._climb_rate:
            thrust = climb_rate_thrust(-self._config.land_speed_m_s, *self._climb_speeds())
        else:
            thrust = self._vehicle.normalized_thrust(thrust_n)
        self._link.queue_attitude_target(now, 0.0, 0.0, state.yaw_rad, thrust)
        # The autopilot's own land mode has the vehicle (a steady descent): no input.
        self._input_acceleration = (0.0, 0.0, 0.0)
        reference = self._reference(now)
        command = AttitudeCommand(thrust_n, 0.0, 0.0, state.yaw_rad)
        self._record(now, reference, state, command, thrust, FLAG_FAILSAFE | FLAG_COASTING)

    def _climb_speeds(self) -> tuple[float, float]:
        """ArduPilot's WPNAV_SPEED_UP/DN in m/s: the scale of the climb-rate meaning of thrust."""
        assert self._setup is not None
        return self._setup.speed_up_m_s, self._setup.speed_dn_m_s

    def _expected_acceleration(self, thrust_n: float, state: EstimatedState) -> tuple[float, float, float]:
        """What a thrust command makes the vehicle do: thrust along the measured body axis, less gravity (ENU).

        On the floor (within 3 cm of the height it rested at in preflight) the
        floor takes any net downward force, so nothing moves.  Nothing either
        where thrust means a climb rate (ArduPilot's own loop flies it).
        """
        if self._climb_rate:
            return (0.0, 0.0, 0.0)
        w, x, y, z = state.attitude
        a = thrust_n / self._vehicle.mass_kg
        ax = a * 2.0 * (x * z + w * y)
        ay = a * 2.0 * (y * z - w * x)
        az = a * (1.0 - 2.0 * (x * x + y * y)) - GRAVITY_M_S2
        if az <= 0.0 and state.position_m[2] < self._floor_z_m + _ON_FLOOR_M:
            return (0.0, 0.0, 0.0)
        return (ax, ay, az)

    def _record(self, now: float, ref: Setpoint, state: EstimatedState, cmd: AttitudeCommand, thrust: float, flags: int) -> None:
        mission_t = now - self._t0 if self._t0 is not None else -1.0
        p, v = state.position_m, state.velocity_m_s
        pd, vd, ad = ref.position_m, ref.velocity_m_s, ref.acceleration_m_s2
        row = (
            now, float(self.phase), mission_t,
            pd[0], pd[1], pd[2], p[0], p[1], p[2],
            vd[0], vd[1], vd[2], v[0], v[1], v[2],
            ad[0], ad[1], ad[2],
            ref.yaw_rad, state.yaw_rad,
            cmd.thrust_n, thrust, cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad,
            state.age_s, float(flags),
        )
        self._rows.append(row)
        for sink in self._sinks:
            sink.sample(row)
        if self._on_tick is not None:
            self._on_tick(self.phase, now, mission_t, math.dist(p, pd))


def _fmt(p: tuple[float, ...] | Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in p) + "]"


def _fmt6(f: tuple[float, ...]) -> str:
    return f"x {f[0]:g}..{f[1]:g}, y {f[2]:g}..{f[3]:g}, z {f[4]:g}..{f[5]:g} m"
