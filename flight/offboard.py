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

Failsafes: a pose older than ``pose_timeout_s`` (the estimator coasts until
then) switches the autopilot to AUTO.LAND and stops closing the loop; a
silent autopilot (no HEARTBEAT for ``link_timeout_s``) ends the flight with
``LINK_LOST``; an interrupt (Ctrl-C, SIGTERM) lands from where the vehicle is.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from flight.control import AttitudeCommand, PDController
from flight.errors import CommandRejected, LinkTimeout
from flight.estimation import EstimatedState, PoseEstimator
from flight.link import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    CommandAck,
    Heartbeat,
    LandedState,
    MavlinkLink,
    MocapPose,
    TickRequest,
)
from flight.sinks import FlightSink
from flight.trajectory import Setpoint, Trajectory, quintic
from flight.vehicle import VehicleProfile

__all__ = ["FlightConfig", "FlightResult", "OffboardFlight", "Outcome", "Phase", "SAMPLE_COLUMNS"]

log = logging.getLogger(__name__)

_PX4_OFFBOARD = (1.0, 6.0, 0.0)  # base_mode CUSTOM_MODE_ENABLED, main mode 6
_PX4_AUTO_LAND = (1.0, 4.0, 6.0)
_COMMAND_NAMES = {MAV_CMD_DO_SET_MODE: "MAV_CMD_DO_SET_MODE", MAV_CMD_COMPONENT_ARM_DISARM: "MAV_CMD_COMPONENT_ARM_DISARM"}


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


class Outcome(enum.Enum):
    """How a flight ended; ``.value`` is the message shown to the user."""

    COMPLETED = "mission flown, landed and disarmed"
    INTERRUPTED = "interrupted: landed and disarmed"
    POSE_LOST = "pose lost: the autopilot was switched to LAND"
    LINK_LOST = "link lost: the autopilot stopped answering"
    REJECTED = "a command was refused by the vehicle; nothing flew"
    ABORTED_BEFORE_ARMING = "stopped before arming; nothing flew"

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
        self._last_acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.interrupt_requested = False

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
                        raise LinkTimeout(f"no MAVLink heartbeat within {cfg.connect_timeout_s:g} s") from None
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
                self._estimator.update(ev.capture_time_s, now, ev.position_m, ev.attitude)
                self._poses += 1
                pose_arrived = True
            elif isinstance(ev, Heartbeat):
                if self._last_heartbeat is not None and self._last_heartbeat.armed != ev.armed:
                    self._now = max(self._now, now)
                    self._event("vehicle reports " + ("armed" if ev.armed else "disarmed"))
                self._last_heartbeat = ev
                self._last_heartbeat_s = now
            elif isinstance(ev, CommandAck):
                if self._pending is not None and ev.command == self._pending.command:
                    self._pending.result = ev.result
            elif isinstance(ev, LandedState):
                self._landed_state = ev.state
        return pose_arrived

    # ------------------------------------------------------------------ tick
    def _tick(self, now: float, pose_arrived: bool) -> None:
        self._now = now
        link, cfg = self._link, self._config
        if now >= self._next_heartbeat_s:
            link.queue_heartbeat()
            self._next_heartbeat_s = now + 1.0
        if self.phase is not Phase.CONNECT and now - self._last_heartbeat_s > cfg.link_timeout_s:
            self._finish(Outcome.LINK_LOST, f"failsafe: no HEARTBEAT for {cfg.link_timeout_s:g} s")
            return
        if self.interrupt_requested:
            self.interrupt_requested = False
            self._interrupt()
        self._advance_phase(now)
        if self.phase is Phase.DONE:
            return
        self._control(now, pose_arrived)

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
            if self._last_heartbeat is not None:
                self._event(f"autopilot {self._last_heartbeat.autopilot} type {self._last_heartbeat.vehicle_type} "
                            f"system {self._last_heartbeat.system_id}")
                self._enter(Phase.PREFLIGHT)
        elif phase is Phase.PREFLIGHT:
            if self._poses >= cfg.preflight_poses and self._estimator.estimate(now).age_s < cfg.pose_timeout_s:
                state = self._estimator.estimate(now)
                x, y, z = state.position_m
                # Mocap noise puts a vehicle on the floor a few mm below z = 0: allow 5 cm.
                if not self._vehicle.contains((x, y, z + 0.05)) and not self._vehicle.contains((x, y, z - 0.05)):
                    self._finish(Outcome.ABORTED_BEFORE_ARMING, f"preflight: vehicle at {_fmt(state.position_m)} is outside the flight volume")
                    return
                self._event(f"preflight passed: pose at {_fmt(state.position_m)}")
                self._enter(Phase.STREAM)
            elif elapsed > cfg.preflight_timeout_s:
                self._finish(Outcome.ABORTED_BEFORE_ARMING, f"preflight: no fresh pose stream within {cfg.preflight_timeout_s:g} s ({self._poses} poses)")
        elif phase is Phase.STREAM:
            if elapsed >= cfg.stream_before_offboard_s:
                self._enter(Phase.OFFBOARD)
                self._send_command(MAV_CMD_DO_SET_MODE, _PX4_OFFBOARD)
        elif phase in (Phase.OFFBOARD, Phase.ARM):
            result = self._command_state()
            if result is None:
                return
            if result != 0:
                rejected = CommandRejected(self._pending.command if self._pending else 0, _COMMAND_NAMES.get(self._pending.command if self._pending else 0, "command"), result)
                self._finish(Outcome.REJECTED, str(rejected))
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
                self._finish(Outcome.POSE_LOST, "failsafe: vehicle landed and disarmed")
            elif self._pending is not None and self._pending.result is None:
                try:
                    self._command_state()
                except LinkTimeout:
                    self._event("AUTO.LAND never acknowledged; still commanding a level descent")
                    self._pending = None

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
            return
        state = self._estimator.estimate(now, self._last_acceleration)
        if phase is Phase.FAILSAFE_LAND:
            self._failsafe_descent(now, state)
            return
        if state.age_s > self._config.pose_timeout_s:
            self._event(f"failsafe: no pose for {state.age_s:.3f} s; switching the autopilot to AUTO.LAND")
            self._enter(Phase.FAILSAFE_LAND)
            self._send_command(MAV_CMD_DO_SET_MODE, _PX4_AUTO_LAND)
            self._failsafe_descent(now, state)
            return
        coasting = state.age_s > 1.5 * self._pose_period
        if coasting != self._coasting:
            self._coasting = coasting
            self._event("pose dropout: coasting on prediction" if coasting else "pose back")
        reference = self._reference(now)
        if phase is Phase.LAND and self._landed_since is not None:
            command = AttitudeCommand(0.0, 0.0, 0.0, reference.yaw_rad)
        else:
            command = self._controller.update(state, reference)
            # What the vehicle is asked to do now is the best guess of its motion
            # until the next pose (dead reckoning through dropouts).
            if state.age_s < 1.5 * self._pose_period:
                self._last_acceleration = self._controller.commanded_acceleration(state, reference)
        thrust = self._vehicle.normalized_thrust(command.thrust_n)
        link.queue_attitude_target(now, command.roll_rad, command.pitch_rad, command.yaw_rad, thrust)
        flags = (FLAG_COASTING if coasting else 0) | (FLAG_SATURATED if command.saturated else 0)
        self._record(now, reference, state, command, thrust, flags)

    def _failsafe_descent(self, now: float, state: EstimatedState) -> None:
        # Open loop, level, a little under hover thrust: a slow sink if the
        # autopilot did not take over.
        thrust_n = 0.9 * self._vehicle.mass_kg * 9.81
        thrust = self._vehicle.normalized_thrust(thrust_n)
        self._link.queue_attitude_target(now, 0.0, 0.0, state.yaw_rad, thrust)
        reference = self._reference(now)
        command = AttitudeCommand(thrust_n, 0.0, 0.0, state.yaw_rad)
        self._record(now, reference, state, command, thrust, FLAG_FAILSAFE | FLAG_COASTING)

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


def _fmt(p: tuple[float, float, float]) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in p) + "]"
