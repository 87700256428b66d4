"""The offboard flight: a table of phases, watchdogs and the control loop.

One :class:`OffboardFlight` flies one mission over one link, through these
phases (each change is logged as an event with its time)::

    CONNECT   wait for the autopilot's HEARTBEAT
    SETUP     ask for the telemetry the loop needs, read and set parameters
    PREFLIGHT wait for a fresh, plausible pose stream; check it, the fence, the battery
    READY     wait for the autopilot's own pre-arm checks (estimator, sensors)
    STREAM    stream level zero-thrust setpoints (PX4 wants >= 2 Hz before OFFBOARD)
    OFFBOARD  ask for the offboard mode (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS), wait for the ACK
    ARM       arm (MAV_CMD_COMPONENT_ARM_DISARM) and wait for the ACK
    TAKEOFF   fly a quintic from where the vehicle stands to the first waypoint
    TRACK     fly the mission trajectory
    HOLD      hold the last waypoint
    LAND      descend to the floor, then idle until the vehicle reports landed
    DISARM    disarm and wait for the ACK (retries back off while the autopilot refuses)

plus FAILSAFE_LAND (the autopilot's land mode has the vehicle) and
LINK_LOST (its own failsafe has it).  Each phase is one row of a table
(:class:`_PhaseRule`): what it does on a tick, what it waits for, how long it
may wait, what a timeout and an interrupt do.  Every wait therefore ends, and
says what did not come: a wait longer than a few seconds prints a countdown
line with the autopilot's last message (its STATUSTEXT), and its timeout
names what it waited for.  Ctrl-C or SIGTERM (:attr:`OffboardFlight.interrupt_requested`)
ends a phase before arming at once, and lands from where the vehicle is
once it is armed.  No phase waits for something only a later one asks for:
the telemetry is asked for in SETUP, right after the first HEARTBEAT.

Ticks (one source per time mode): in lockstep each TIMESYNC request of the
emulator is a tick, stamped with simulated time; in real time each pose is a
tick, and 1.5 pose periods without one tick all the same, in every phase,
so the watchdogs, timeouts and interrupts run whatever the vehicle sends.
Either way every tick sends exactly one SET_ATTITUDE_TARGET.  Real-time
time comes from the clock handed in (:mod:`flight.offboard.clock`: the vehicle's own
``time_boot_ms`` stamps for a firmware simulation running faster than real
time), which sees every stamped message of the autopilot.

Failsafes: a pose older than ``pose_timeout_s`` (the estimator coasts until
then) switches the autopilot to its land mode (PX4 AUTO.LAND, ArduPilot LAND)
and stops closing the loop; leaving the geofence lands from where the vehicle
is; a silent autopilot (no HEARTBEAT for ``link_timeout_s``) is ``LINK_LOST``
(the flight waits ``link_lost_wait_s`` for the link to return, then asks an
armed vehicle to land); an interrupt lands from where the vehicle is.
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

from flight.control.controllers import AttitudeCommand, PDController
from flight.control.estimation import EstimatedState, EstimatorConfig, PoseEstimator
from flight.errors import CommandRejected, ConfigError, LinkTimeout
from flight.frames import Quaternion
from flight.mavlink.autopilots import AutopilotProfile, climb_rate_thrust, resolve_profile
from flight.mavlink.link import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    AttitudeReport,
    CommandAck,
    Event,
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
from flight.mavlink.setup import SetupSequence
from flight.offboard.clock import Clock, MonotonicClock
from flight.offboard.preflight import (
    Fence,
    PoseStreamStats,
    format_fence,
    format_point,
    inside_fence,
    preflight_checks,
    rate_problem,
)
from flight.sinks import FlightSink
from flight.trajectory.polynomials import Setpoint, Trajectory, quintic
from flight.vehicle import GRAVITY_M_S2, VehicleProfile

__all__ = ["SAMPLE_COLUMNS", "FlightConfig", "FlightResult", "OffboardFlight", "Outcome", "Phase", "SafetyOptions"]

log = logging.getLogger(__name__)

_COMMAND_NAMES = {MAV_CMD_DO_SET_MODE: "MAV_CMD_DO_SET_MODE", MAV_CMD_COMPONENT_ARM_DISARM: "MAV_CMD_COMPONENT_ARM_DISARM",
                  MAV_CMD_SET_MESSAGE_INTERVAL: "MAV_CMD_SET_MESSAGE_INTERVAL"}
_ON_FLOOR_M = 0.03  # this close to the floor a vehicle with less thrust than weight rests on it
_LANDED_WITHIN_M = 0.10  # a vehicle resting this close to its take-off floor, held up by it, has landed
_LIFTOFF_LEAD_M = 0.05
_TAKEOFF_YAW_RATE_RAD_S = 0.5  # the largest yaw rate of the take-off's turn to the mission heading
_TAKEOFF_YAW_STEP_RAD = 0.05  # smaller turns are taken as a step
_TAKEOFF_CLIMB_M = 0.3  # a take-off to a first waypoint this far above the floor turns on the way up  # before lift-off, the reference climbs at most this far above the vehicle
# Where the thrust command does not say how the vehicle accelerates (ArduPilot's climb-rate
# meaning of thrust): no input, and the process noise of a constant-velocity filter.
_NO_INPUT_TUNING = EstimatorConfig(acceleration_noise_m_s2=2.0, bias_noise_m_s2_per_sqrt_s=0.0)


class Phase(enum.IntEnum):
    """Flight phases (the value is logged in the samples table; values never change meaning)."""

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
    SETUP = 13
    READY = 14


_BEFORE_ARMING = frozenset({Phase.CONNECT, Phase.SETUP, Phase.PREFLIGHT, Phase.READY, Phase.STREAM, Phase.OFFBOARD})
_AIRBORNE = frozenset({Phase.TAKEOFF, Phase.TRACK, Phase.HOLD})
_FLYING = _AIRBORNE | {Phase.LAND}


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
    NOT_DISARMED = "landed, but the vehicle refused to disarm: disarm it by hand"
    NO_LIFTOFF = "the vehicle never left the floor: landed and disarmed"
    DISARMED_IN_FLIGHT = "the autopilot disarmed the vehicle before the mission ended (its land detector or a failsafe)"
    TAKEN_OVER = "the autopilot left the offboard mode in flight (pilot, ground station or its failsafe); it landed and disarmed"

    @property
    def completed(self) -> bool:
        """Whether the mission was flown to its end."""
        return self is Outcome.COMPLETED


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """Timing and safety settings of the offboard loop (all times in s, on the flight clock).

    ``connect_timeout_s`` is on the wall clock.  ``preflight_timeout_s`` bounds
    the wait for mocap poses, ``autopilot_pose_timeout_s`` the wait for the
    autopilot's estimate to appear (ArduPilot's EKF takes 20-40 s from a cold
    start), ``armable_timeout_s`` the wait for its pre-arm checks and for a
    mode or arm answered TEMPORARILY_REJECTED (asked again every
    ``rejected_retry_s``).  A DISARM refused while the autopilot's land
    detector catches up is asked again after 0.5, 1, 2, 4 ... s, for up to
    ``disarm_timeout_s``.
    """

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
    setup_timeout_s: float = 30.0
    max_floor_offset_m: float = 1.0
    preflight_window_s: float = 0.5
    settled_window_s: float = 1.0
    settled_spread_m: float = 0.03
    autopilot_pose_timeout_s: float = 90.0
    disarm_timeout_s: float = 30.0
    failsafe_land_timeout_s: float = 120.0
    liftoff_timeout_s: float = 10.0
    rejected_retry_s: float = 1.0
    countdown_after_s: float = 2.0
    countdown_every_s: float = 5.0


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


_MAV_RESULT_ACCEPTED = 0
_MAV_RESULT_TEMPORARILY_REJECTED = 1
_MAV_RESULT_IN_PROGRESS = 5


@dataclass(frozen=True, slots=True)
class _PhaseRule:
    """One row of the phase table.

    Attributes
    ----------
    step:
        What the phase does on a tick (may change the phase).
    waits_for:
        What the phase waits for, in words, for the countdown and the timeout
        (``None``: it waits for nothing, or is bounded by what it flies).
    limit_s:
        The longest the phase may last, on the flight clock (``None``: unbounded here).
    on_timeout:
        What a timeout does; by default the flight ends saying what did not come.
    on_interrupt:
        What Ctrl-C or SIGTERM does in this phase.
    """

    step: Callable[[float], None]
    on_interrupt: Callable[[], None]
    waits_for: Callable[[], str] | None = None
    limit_s: Callable[[], float] | None = None
    on_timeout: Callable[[float], None] | None = None
    quiet_s: Callable[[], float] | None = None
    """How long the phase goes before its countdown starts (default ``countdown_after_s``)."""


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
        Real-time clock (ignored in lockstep): sees the autopilot's timestamps
        (:meth:`flight.offboard.clock.Clock.observe`) and gives the flight time.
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
        clock: Clock | None = None,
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
        self._clock: Clock = clock if clock is not None else MonotonicClock()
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
        self._outcome_after_landing = Outcome.COMPLETED
        self._rows: list[tuple[float, ...]] = []
        self._result = FlightResult(trajectory=trajectory)
        self._pose_period = 1.0 / config.expected_pose_rate_hz
        self._coasting = False
        # The acceleration the last thrust command makes: the estimator's input.
        self._input_acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._floor_z_m = 0.0  # the height the vehicle rested at in preflight
        # With the autopilot's estimate as pose, the height its estimate rests at
        # on the ground is the floor (a barometer's offset is no height).
        self._datum_z_m = 0.0
        self._datum_taken = False
        self.interrupt_requested = False
        self._safety = safety
        self._profile: AutopilotProfile | None = None
        self._setup: SetupSequence | None = None
        self._sys_status: SysStatus | None = None
        self._last_text = ""
        self._from_autopilot = safety.pose_source == "autopilot"
        self._autopilot_attitude: Quaternion | None = None
        self._stats = PoseStreamStats()
        self._next_countdown_s = 0.0
        self._retry_at_s = math.inf  # a TEMPORARILY_REJECTED mode or arm is asked again then
        self._disarm_backoff_s = 0.5
        self._disarm_refusals = 0
        self._last_refusal = ""
        self._airborne = False
        self._takeoff_yaw = (0.0, 0.0)  # heading at the start of the take-off, and the turn to the mission's
        self._seen_offboard = False
        self._seen_armed = False
        self._pose_wait_problem = ""
        self._liftoff_wait_s = 0.0
        self._last_control_s: float | None = None
        self._forward_next_s = -math.inf
        self._forward_period_s = 1.0 / config.forward_rate_hz
        self._climb_rate = False
        fence = safety.geofence_m
        if fence is not None:
            m = config.geofence_margin_m
            fence = (fence[0] - m, fence[1] + m, fence[2] - m, fence[3] + m, fence[4] - m, fence[5] + m)
        self._fence: Fence | None = fence
        self._last_custom_mode: int | None = None
        self._failsafe_outcome = Outcome.POSE_LOST
        self._link_gap = False
        self._rules = self._phase_table()

    # ------------------------------------------------------------ the table
    def _phase_table(self) -> dict[Phase, _PhaseRule]:
        cfg = self._config
        abort = self._abort_before_arming

        def const(value: float) -> Callable[[], float]:
            return lambda: value

        return {
            Phase.CONNECT: _PhaseRule(self._connect, abort),
            Phase.SETUP: _PhaseRule(self._run_setup, abort, lambda: "answers to the setup requests",
                                    const(cfg.setup_timeout_s)),
            Phase.PREFLIGHT: _PhaseRule(self._preflight, abort, self._pose_wait_words, self._pose_wait_limit,
                                        self._pose_wait_timeout),
            Phase.READY: _PhaseRule(self._ready, abort, lambda: "the autopilot's pre-arm checks to pass",
                                    const(cfg.armable_timeout_s)),
            Phase.STREAM: _PhaseRule(self._stream, abort),
            Phase.OFFBOARD: _PhaseRule(self._await_mode, abort, self._ack_words, self._ack_limit),
            Phase.ARM: _PhaseRule(self._await_arm, self._abort_while_arming, self._ack_words, self._ack_limit),
            Phase.TAKEOFF: _PhaseRule(self._fly_takeoff, self._land_from_here),
            Phase.TRACK: _PhaseRule(self._fly_track, self._land_from_here),
            Phase.HOLD: _PhaseRule(self._fly_hold, self._land_from_here),
            Phase.LAND: _PhaseRule(self._land, self._interrupt_while_landing, lambda: "the vehicle to land",
                                   self._land_limit, self._land_timeout, self._landing_duration),
            Phase.DISARM: _PhaseRule(self._disarm, self._ignore_interrupt, lambda: "the autopilot to disarm",
                                     const(cfg.disarm_timeout_s), self._disarm_timeout),
            Phase.FAILSAFE_LAND: _PhaseRule(self._failsafe_land, self._ignore_interrupt,
                                            lambda: "the autopilot's land mode to land and disarm the vehicle",
                                            const(cfg.failsafe_land_timeout_s), self._failsafe_land_timeout),
            Phase.LINK_LOST: _PhaseRule(self._link_lost, self._ignore_interrupt),
            Phase.DONE: _PhaseRule(lambda now: None, self._ignore_interrupt),
        }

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
        self._next_countdown_s = self._now + self._config.countdown_after_s
        self._event(f"phase {phase.name}")

    def _send_command(self, command: int, params: tuple[float, ...]) -> None:
        self._pending = _Pending(command, params, self._now)
        self._link.queue_command(command, params)

    def _command_state(self) -> int | None:
        """The pending command's MAV_RESULT once acknowledged (IN_PROGRESS waits on); resends on timeout.

        Raises
        ------
        LinkTimeout
            No ACK after all retries.
        """
        p = self._pending
        assert p is not None
        if p.result is not None and p.result != _MAV_RESULT_IN_PROGRESS:
            return p.result
        if self._now - p.sent_at >= self._config.command_timeout_s and p.result is None:
            if p.attempts > self._config.command_retries:
                raise LinkTimeout(f"{_COMMAND_NAMES.get(p.command, p.command)} was never acknowledged")
            self._link.queue_command(p.command, p.params, confirmation=p.attempts)
            p.attempts += 1
            p.sent_at = self._now
        return None

    def _said(self) -> str:
        return f" (the vehicle said: '{self._last_text}')" if self._last_text else ""

    def _finish(self, outcome: Outcome, why: str) -> None:
        self._result.outcome = outcome
        self._event(why)
        self.phase = Phase.DONE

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
                if self._lockstep:
                    wait = 1.0 if self.phase is Phase.CONNECT else cfg.wall_silence_timeout_s
                else:
                    wait = max(0.0, last_tick_wall + self._pose_period * 1.5 - time.monotonic())
                try:
                    events = link.poll(wait)
                except LinkTimeout:
                    events = []
                wall = time.monotonic()
                if events:
                    last_datagram_wall = wall
                if self.phase is Phase.CONNECT and self._last_heartbeat is None:
                    self._check_connect_timeout(wall - wall_start)
                if self._lockstep:
                    self._lockstep_step(events, wall - last_datagram_wall)
                else:
                    now = self._realtime_now(events)
                    pose_arrived = self._absorb(events, now)
                    if pose_arrived or wall - last_tick_wall >= self._pose_period * 1.5:
                        self._tick(now, pose_arrived)
                        if pose_arrived and self._rows:
                            self._result.latencies_s.append(time.monotonic() - wall)
                        last_tick_wall = wall
                    elif self.interrupt_requested and self.phase in _BEFORE_ARMING:
                        self._tick(now, pose_arrived)  # at once, not at the next pose
                link.flush()
        finally:
            self._result.wall_time_s = time.monotonic() - wall_start
            self._result.sim_time_s = self._now
            if self._rows:
                self._result.samples = np.asarray(self._rows, dtype=float)
        return self._result

    def _check_connect_timeout(self, waited_s: float) -> None:
        cfg = self._config
        if waited_s <= cfg.connect_timeout_s:
            return
        stats = self._link.stats
        rejected = stats.unsigned_rejected + stats.bad_signatures
        hint = (f" ({rejected} packets rejected for missing or wrong signatures: does the vehicle sign "
                "with the same key?)") if rejected else ""
        if not hint and stats.packets_received:
            hint = f" ({stats.packets_received} packets came, none a vehicle's HEARTBEAT)"
        raise LinkTimeout(f"no MAVLink heartbeat within {cfg.connect_timeout_s:g} s{hint}")

    def _lockstep_step(self, events: list[Event], silent_s: float) -> None:
        """Lockstep: the emulator's TIMESYNC request is the tick; silence past the limit is a lost link."""
        cfg = self._config
        tick_ns = None
        for ev in events:
            if isinstance(ev, TickRequest):
                tick_ns = ev.time_ns
        if tick_ns is None:
            if not events:
                if silent_s > cfg.wall_silence_timeout_s and self.phase is not Phase.CONNECT:
                    self._now += silent_s
                    self._finish(Outcome.LINK_LOST, "link lost: the emulator stopped ticking")
                elif self.phase is Phase.CONNECT:
                    self._link.queue_heartbeat()  # the emulator learns where to send from this
            self._absorb(events, self._now)
            if self.interrupt_requested and self.phase in _BEFORE_ARMING:
                self._tick(self._now, False)
            return
        now = tick_ns * 1e-9
        if now - self._now > cfg.link_timeout_s and self.phase is not Phase.CONNECT:
            # Nothing came for longer than the link timeout (in simulated time):
            # the link was out even if this very datagram carries a HEARTBEAT.
            self._link_gap = True
        pose_arrived = self._absorb(events, now)
        self._tick(now, pose_arrived)
        self._link.queue_tick_reply(tick_ns)

    def _realtime_now(self, events: list[Event]) -> float:
        """Real time: the clock, after it has seen the autopilot's stamps in ``events``."""
        clock = self._clock
        for ev in events:
            if isinstance(ev, (LocalPosition, AttitudeReport)):
                clock.observe(ev.time_s)
        return max(self._now, clock.now())

    def _absorb(self, events: list[Event], now: float) -> bool:
        pose_arrived = False
        for ev in events:
            if isinstance(ev, MocapPose):
                if self._from_autopilot:
                    continue
                self._pose(ev.capture_time_s, now, ev.position_m, ev.attitude)
                pose_arrived = True
                self._forward(ev, now)
            elif isinstance(ev, LocalPosition):
                if self._from_autopilot and self._autopilot_attitude is not None:
                    x, y, z = ev.position_m
                    self._pose(ev.time_s, now, (x, y, z - self._datum_z_m), self._autopilot_attitude)
                    pose_arrived = True
            elif isinstance(ev, AttitudeReport):
                self._autopilot_attitude = ev.attitude
            elif isinstance(ev, Heartbeat):
                self._heartbeat(ev, now)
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

    def _forward(self, pose: MocapPose, now: float) -> None:
        if self._safety.forward_mocap and now >= self._forward_next_s and self._profile is not None:
            self._forward_next_s = now + self._forward_period_s
            if self._profile.forward_message == "ODOMETRY":
                self._link.queue_vision_odometry(pose.capture_time_s, pose.position_m, pose.attitude)
            else:
                self._link.queue_vision_position_estimate(pose.capture_time_s, pose.position_m, pose.attitude)

    def _heartbeat(self, hb: Heartbeat, now: float) -> None:
        if self._last_heartbeat is not None and self._last_heartbeat.armed != hb.armed:
            self._now = max(self._now, now)
            self._event("vehicle reports " + ("armed" if hb.armed else "disarmed"))
        if hb.custom_mode != self._last_custom_mode and self._last_custom_mode is not None:
            self._now = max(self._now, now)
            self._event(f"vehicle mode now custom_mode {hb.custom_mode}")
        self._last_custom_mode = hb.custom_mode
        self._last_heartbeat = hb
        self._last_heartbeat_s = now
        profile = self._profile
        if profile is not None and self.phase in _FLYING and not hb.armed and self._seen_armed:
            if self.phase is Phase.LAND:  # its own auto-disarm after touchdown (PX4 COM_DISARM_LAND)
                self._finish(self._outcome_after_landing, "landed; disarmed by the autopilot")
                return
            # Its land detector or a failsafe disarmed it mid-mission (PX4 disarms a vehicle it
            # believes landed after COM_DISARM_LAND): the mission is over, whatever the setpoints say.
            self._finish(Outcome.DISARMED_IN_FLIGHT, f"failsafe: the autopilot disarmed the vehicle in {self.phase.name}"
                         f"{self._said()}; the mission is over")
            return
        if hb.armed and self.phase in _FLYING:
            self._seen_armed = True
        if profile is not None and self.phase in _FLYING and hb.armed:
            if profile.in_offboard(hb.custom_mode):
                self._seen_offboard = True
            elif self._seen_offboard:
                self._taken_over(hb.custom_mode)

    def _taken_over(self, custom_mode: int) -> None:
        """The autopilot left the offboard mode in flight: a pilot, a ground station or its own failsafe
        (ArduCopter's GCS failsafe RTL, PX4's RC override) has the vehicle now."""
        assert self._profile is not None
        self._event(f"failsafe: the autopilot left {self._profile.offboard_mode_name} (custom_mode {custom_mode}) in "
                    "flight: someone or its own failsafe has the vehicle; waiting for it to land and disarm")
        self._failsafe_outcome = Outcome.TAKEN_OVER
        self._pending = None
        self._enter(Phase.FAILSAFE_LAND)

    def _pose(self, capture_s: float, now: float, position_m: tuple[float, float, float], attitude: Quaternion) -> None:
        self._estimator.update(capture_s, now, position_m, attitude, self._input_acceleration)
        self._poses += 1
        if self.phase is Phase.PREFLIGHT:
            self._stats.add(now, position_m)

    # ------------------------------------------------------------------ tick
    def _tick(self, now: float, pose_arrived: bool) -> None:
        self._now = now
        if now >= self._next_heartbeat_s:
            self._link.queue_heartbeat()
            self._next_heartbeat_s = now + 1.0
        if self.phase is not Phase.LINK_LOST and self._link_watchdog(now):
            return
        if self.interrupt_requested:
            self.interrupt_requested = False
            self._rules[self.phase].on_interrupt()
        if self.phase is Phase.DONE:
            return
        phase = self.phase
        rule = self._rules[phase]
        rule.step(now)
        if self.phase is phase and rule.limit_s is not None:
            self._watch_wait(now, rule)
        if self.phase is not Phase.DONE and self.phase is not Phase.LINK_LOST:
            self._control(now, pose_arrived)

    def _watch_wait(self, now: float, rule: _PhaseRule) -> None:
        """The phase's time limit and, while it waits, a countdown line."""
        assert rule.limit_s is not None
        limit = rule.limit_s()
        elapsed = now - self._phase_start
        what = rule.waits_for() if rule.waits_for is not None else "the phase to end"
        if elapsed > limit:
            if rule.on_timeout is not None:
                rule.on_timeout(now)
            else:
                self._timeout_before_arming(f"waited {limit:g} s for {what}")
            return
        quiet = rule.quiet_s() if rule.quiet_s is not None else self._config.countdown_after_s
        if now >= self._next_countdown_s and elapsed >= quiet:
            self._next_countdown_s = now + self._config.countdown_every_s
            text = f"{self.phase.name}: waiting for {what}: {limit - elapsed:.0f} s left{self._said()}"
            self._event(text)
            log.warning("%s", text)

    def _timeout_before_arming(self, why: str) -> None:
        outcome = Outcome.REJECTED if self.phase in (Phase.OFFBOARD, Phase.ARM) else Outcome.PREFLIGHT_FAILED
        if outcome is Outcome.REJECTED and self._last_refusal:
            why += f"; last answer: {self._last_refusal}"
        if self.phase is Phase.ARM:
            self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))  # in case the last request went through
        self._finish(outcome, f"{self.phase.name.lower()} timed out: {why}{self._said()}; nothing flew")

    def _link_watchdog(self, now: float) -> bool:
        """True (and the phase changed) when the autopilot has been silent too long."""
        cfg = self._config
        gap, self._link_gap = self._link_gap, False
        if self.phase is Phase.CONNECT or not (gap or now - self._last_heartbeat_s > cfg.link_timeout_s):
            return False
        if self.phase in _BEFORE_ARMING:
            self._finish(Outcome.LINK_LOST, f"failsafe: no HEARTBEAT for {cfg.link_timeout_s:g} s (before arming)")
            return True
        self._event(f"failsafe: no HEARTBEAT for {cfg.link_timeout_s:g} s; link lost, waiting up to "
                    f"{cfg.link_lost_wait_s:g} s for it to return")
        self._enter(Phase.LINK_LOST)
        self._pending = None
        return True

    # ------------------------------------------------------- interrupt rules
    def _abort_before_arming(self) -> None:
        self._event("interrupt before arming")
        self._finish(Outcome.ABORTED_BEFORE_ARMING, "stopped before arming")

    def _abort_while_arming(self) -> None:
        # The arm request may have gone through: disarm before leaving.
        self._event("interrupt while arming: disarming")
        self._outcome_after_landing = Outcome.ABORTED_BEFORE_ARMING
        self._enter(Phase.DISARM)
        self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))

    def _land_from_here(self) -> None:
        self._event("interrupt: landing from the current position")
        self._outcome_after_landing = Outcome.INTERRUPTED
        self._start_landing(self._reference(self._now))

    def _interrupt_while_landing(self) -> None:
        self._event("interrupt while landing: landing goes on")
        self._outcome_after_landing = Outcome.INTERRUPTED

    def _ignore_interrupt(self) -> None:
        self._event(f"interrupt in {self.phase.name}: the vehicle is already on its way down or the autopilot has it")

    # ---------------------------------------------------------------- phases
    def _connect(self, now: float) -> None:
        hb = self._last_heartbeat
        if hb is None:
            return
        try:
            self._profile = resolve_profile(self._safety.autopilot, hb.autopilot)
        except ConfigError as exc:
            self._finish(Outcome.ABORTED_BEFORE_ARMING, f"connect: {exc}")
            return
        self._event(f"connect: autopilot {hb.autopilot} ({self._profile.name}) type {hb.vehicle_type} "
                    f"system {hb.system_id} component {hb.component_id}")
        self._enter(Phase.SETUP)
        self._start_setup(self._profile)

    def _start_setup(self, profile: AutopilotProfile) -> None:
        cfg = self._config
        self._climb_rate = profile.name == "ardupilot" and self._safety.ardupilot_thrust == "climb_rate"
        if self._climb_rate:
            self._estimator.configure(_NO_INPUT_TUNING)
        self._setup = SetupSequence(
            self._link, profile, self._vehicle, climb_rate=self._climb_rate,
            pose_rate_hz=cfg.expected_pose_rate_hz if self._from_autopilot else None, status_rate_hz=cfg.status_rate_hz,
            command_timeout_s=cfg.command_timeout_s, command_retries=cfg.command_retries, event=self._event)

    def _run_setup(self, now: float) -> None:
        setup = self._setup
        assert setup is not None
        done, why = setup.advance(now)
        if why is not None:
            self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: {why}")
        elif done:
            self._vehicle = setup.vehicle  # with the hover thrust the autopilot reported
            self._stats = PoseStreamStats(self._pose_window_s())
            self._enter(Phase.PREFLIGHT)

    def _pose_window_s(self) -> float:
        """How long the preflight watches the poses: longer for an autopilot's estimate, which must be still."""
        cfg = self._config
        return cfg.settled_window_s if self._from_autopilot else cfg.preflight_window_s

    def _pose_wait_words(self) -> str:
        stats = self._stats
        if self._from_autopilot:
            settle = (f", still within {self._config.settled_spread_m * 100:g} cm for {self._config.settled_window_s:g} s"
                      f" (moved {stats.spread_m * 100:.1f} cm)" if stats.count else "")
            return f"a fresh pose stream from the autopilot's estimate (LOCAL_POSITION_NED){settle}; {stats.count} poses so far"
        problem = f"; now: {self._pose_wait_problem}" if self._pose_wait_problem else ""
        return f"a fresh pose stream from the {self._safety.pose_source} ({stats.count} poses so far{problem})"

    def _pose_wait_limit(self) -> float:
        cfg = self._config
        return cfg.autopilot_pose_timeout_s if self._from_autopilot else cfg.preflight_timeout_s

    def _pose_wait_timeout(self, now: float) -> None:
        if self._pose_wait_problem:
            self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: {self._pose_wait_problem} after "
                         f"{self._pose_wait_limit():g} s{self._said()}")
            return
        self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: no fresh pose stream within "
                     f"{self._pose_wait_limit():g} s ({self._poses} poses from the {self._safety.pose_source}){self._said()}")

    def _preflight(self, now: float) -> None:
        cfg = self._config
        stats = self._stats
        if (self._poses < cfg.preflight_poses or stats.span_s < 0.95 * stats.window_s
                or self._estimator.estimate(now).age_s >= cfg.pose_timeout_s):
            return
        if self._from_autopilot and stats.spread_m > cfg.settled_spread_m:
            return  # the autopilot's estimate is still converging (PX4's swings for a few seconds)
        slow = rate_problem(stats, cfg.expected_pose_rate_hz, cfg.min_pose_rate_fraction)
        if slow is not None:
            # A stream still ramping up (an autopilot or bridge asked for a faster rate just
            # now): wait for it, up to the phase's limit, which then names the rate.
            self._pose_wait_problem = slow
            return
        self._pose_wait_problem = ""
        if self._from_autopilot and not self._datum_taken:
            self._datum_taken = True
            # The estimate's height on the ground is the floor: re-read the poses from it.
            self._datum_z_m = self._stats.resting_z_m
            if abs(self._datum_z_m) > 0.005:
                self._event(f"preflight: the autopilot's estimate rests at z = {self._datum_z_m:.3f} m; "
                            "taking that height as the floor")
            if abs(self._datum_z_m) > cfg.max_floor_offset_m:
                self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: the autopilot's estimate rests at z = "
                             f"{self._datum_z_m:.3f} m, more than {cfg.max_floor_offset_m:g} m from the floor: "
                             "is its estimator converged?")
                return
            self._estimator = PoseEstimator()
            if self._climb_rate:
                self._estimator.configure(_NO_INPUT_TUNING)
            self._poses = 0
            self._stats = PoseStreamStats(self._pose_window_s())
            return
        state = self._estimator.estimate(now)
        self._floor_z_m = state.position_m[2]
        why, passed = preflight_checks(
            state.position_m, self._stats, vehicle=self._vehicle, trajectory=self._trajectory, fence=self._fence,
            status=self._sys_status, expected_rate_hz=cfg.expected_pose_rate_hz,
            min_rate_fraction=cfg.min_pose_rate_fraction, max_jump_m=cfg.max_pose_jump_m,
            min_battery_pct=cfg.min_battery_pct)
        for text in passed:
            self._event(text)
        if why is not None:
            self._finish(Outcome.PREFLIGHT_FAILED, f"preflight failed: {why}")
            return
        self._enter(Phase.READY)
        self._ready(now)

    def _ready(self, now: float) -> None:
        status = self._sys_status
        if status is None or status.armable:
            if now > self._phase_start:
                self._event("preflight: the autopilot is armable")
            self._event("preflight passed")
            self._enter(Phase.STREAM)

    def _stream(self, now: float) -> None:
        if now - self._phase_start < self._config.stream_before_offboard_s:
            return
        assert self._profile is not None
        if self._safety.dry_run:
            self._finish(Outcome.DRY_RUN, self._dry_run_summary(now))
            return
        self._enter(Phase.OFFBOARD)
        self._send_command(MAV_CMD_DO_SET_MODE, self._profile.offboard_mode)

    def _ack_words(self) -> str:
        what = "the mode switch" if self.phase is Phase.OFFBOARD else "arming"
        return f"the autopilot to accept {what}"

    def _ack_limit(self) -> float:
        return self._config.armable_timeout_s

    def _await_mode(self, now: float) -> None:
        if self._answered(now):
            assert self._profile is not None
            self._enter(Phase.ARM)
            self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))

    def _await_arm(self, now: float) -> None:
        if self._answered(now):
            self._start_takeoff(now)

    def _answered(self, now: float) -> bool:
        """True once the pending mode or arm request is accepted; a refusal ends the flight,
        TEMPORARILY_REJECTED asks again every ``rejected_retry_s`` (the phase's limit ends that)."""
        if self._pending is None:
            if now >= self._retry_at_s:
                self._retry_at_s = math.inf
                assert self._profile is not None
                if self.phase is Phase.OFFBOARD:
                    self._send_command(MAV_CMD_DO_SET_MODE, self._profile.offboard_mode)
                else:
                    self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
            return False
        try:
            result = self._command_state()
        except LinkTimeout as exc:
            self._pending = None
            self._finish(Outcome.REJECTED, f"{exc}{self._said()}; stopping before anything flies")
            return False
        if result is None:
            return False
        command = self._pending.command
        self._pending = None
        if result == _MAV_RESULT_ACCEPTED:
            return True
        rejected = CommandRejected(command, _COMMAND_NAMES.get(command, "command"), result)
        what = f"{self._profile.offboard_mode_name} " if self.phase is Phase.OFFBOARD and self._profile else ""
        if result == _MAV_RESULT_TEMPORARILY_REJECTED:
            # Not ready yet (PX4's estimator, a pre-arm check): ask again until the phase's limit.
            self._last_refusal = f"{what}{rejected}"
            self._event(f"{what}{rejected}{self._said()}; asking again in {self._config.rejected_retry_s:g} s")
            self._retry_at_s = now + self._config.rejected_retry_s
            return False
        self._finish(Outcome.REJECTED, f"{what}{rejected}{self._said()}; stopping before anything flies")
        return False

    def _fly_takeoff(self, now: float) -> None:
        assert self._takeoff is not None
        if now - self._phase_start >= self._takeoff.duration_s:
            self._t0 = now
            self._enter(Phase.TRACK)

    def _fly_track(self, now: float) -> None:
        if self._t0 is not None and now - self._t0 >= self._trajectory.duration_s:
            self._enter(Phase.HOLD)

    def _fly_hold(self, now: float) -> None:
        if now - self._phase_start >= self._config.hold_s:
            self._start_landing(self._reference(now))

    def _landing_duration(self) -> float:
        assert self._landing is not None
        return self._landing.duration_s

    def _land_limit(self) -> float:
        return self._landing_duration() + self._config.land_timeout_s

    def _land_timeout(self, now: float) -> None:
        # Still in the air long after the descent should have ended (a true mass far
        # from the believed one, ground effect, a land detector that disagrees): let
        # the autopilot land.
        assert self._profile is not None
        self._event(f"failsafe: not landed {self._config.land_timeout_s:g} s after the descent; switching the "
                    f"autopilot to {self._profile.land_mode_name}")
        self._failsafe_outcome = self._outcome_after_landing
        self._enter(Phase.FAILSAFE_LAND)
        self._send_command(MAV_CMD_DO_SET_MODE, self._profile.land_mode)

    def _land(self, now: float) -> None:
        if self._landed_state == 1 or self._looks_landed(now):
            if self._landed_since is None:
                self._landed_since = now
            if now - self._landed_since >= self._config.landed_confirm_s:
                self._event("landed")
                self._enter(Phase.DISARM)
                self._disarm_backoff_s = 0.5
                self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))
        else:
            self._landed_since = None

    def _disarm(self, now: float) -> None:
        if self._last_heartbeat is not None and not self._last_heartbeat.armed:
            self._finish(self._outcome_after_landing, "disarmed")
            return
        if self._pending is None:
            if now >= self._retry_at_s:
                self._retry_at_s = math.inf
                self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))
            return
        try:
            result = self._command_state()
        except LinkTimeout:
            self._pending = None
            self._event("disarm was never acknowledged; asking again")
            self._retry_at_s = now + self._disarm_backoff_s
            return
        if result is None:
            return
        command = self._pending.command
        self._pending = None
        if command == MAV_CMD_DO_SET_MODE:  # the land mode asked for below
            self._event(f"land mode: {CommandRejected.RESULT_NAMES.get(result, result)}")
            self._retry_at_s = now + self._disarm_backoff_s
            return
        if result == _MAV_RESULT_ACCEPTED:
            self._finish(self._outcome_after_landing, "disarmed")
            return
        # The autopilot's land detector has not agreed yet: ask again, less and less often.
        self._disarm_refusals += 1
        self._event(f"disarm refused ({CommandRejected.RESULT_NAMES.get(result, result)}){self._said()}; "
                    f"asking again in {self._disarm_backoff_s:g} s")
        self._retry_at_s = now + self._disarm_backoff_s
        self._disarm_backoff_s = min(2.0 * self._disarm_backoff_s, 8.0)
        if self._disarm_refusals == 3 and self._profile is not None and self._outcome_after_landing is not Outcome.ABORTED_BEFORE_ARMING:
            # ArduCopter in GUIDED_NOGPS may never see itself landed at zero thrust; its land
            # mode (and PX4's) disarms on touchdown by itself.
            self._event(f"disarm refused 3 times: asking for {self._profile.land_mode_name}, which disarms on touchdown")
            self._send_command(MAV_CMD_DO_SET_MODE, self._profile.land_mode)

    def _disarm_timeout(self, now: float) -> None:
        outcome = self._outcome_after_landing
        if outcome is Outcome.ABORTED_BEFORE_ARMING:
            self._finish(outcome, f"interrupted while arming; the vehicle did not confirm disarming within "
                         f"{self._config.disarm_timeout_s:g} s{self._said()}: check it")
            return
        self._finish(Outcome.NOT_DISARMED, f"the vehicle still reports armed {self._config.disarm_timeout_s:g} s after "
                     f"landing{self._said()}: disarm it by hand")

    def _failsafe_land(self, now: float) -> None:
        if self._last_heartbeat is not None and not self._last_heartbeat.armed:
            self._finish(self._failsafe_outcome, "failsafe: vehicle landed and disarmed")
        elif self._pending is not None and self._pending.result is None:
            try:
                self._command_state()
            except LinkTimeout:
                self._event("the land mode was never acknowledged; still commanding a level descent")
                self._pending = None
        elif self._pending is not None and self._pending.result is not None:
            if self._pending.result != _MAV_RESULT_ACCEPTED:
                self._event(f"land mode refused ({CommandRejected.RESULT_NAMES.get(self._pending.result, self._pending.result)}); "
                            "still commanding a level descent")
            self._pending = None

    def _failsafe_land_timeout(self, now: float) -> None:
        self._finish(self._failsafe_outcome, f"failsafe: the vehicle still reports armed "
                     f"{self._config.failsafe_land_timeout_s:g} s after the land mode was asked for{self._said()}: check it")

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

    def _dry_run_summary(self, now: float) -> str:
        profile = self._profile
        assert profile is not None
        start = self._estimator.estimate(now).position_m
        first = self._trajectory.waypoints_m[0]
        mode = ", ".join(f"{v:g}" for v in profile.offboard_mode)
        return (f"dry run: every check passed. Would switch to {profile.offboard_mode_name} (MAV_CMD_DO_SET_MODE {mode}), "
                f"arm, take off from {format_point(start)} to {format_point(tuple(first))}, fly the {self._trajectory.kind} trajectory "
                f"for {self._trajectory.duration_s:.1f} s, hold {self._config.hold_s:g} s, land at "
                f"{self._config.land_speed_m_s:g} m/s and disarm; nothing was armed")

    def _looks_landed(self, now: float) -> bool:
        """On the floor: close to where the vehicle rested before take-off, no longer sinking, and held
        up by it (the landing reference below the vehicle).  The floor after a landing need not be the
        floor before take-off to the millimetre (ArduCopter SITL's settles 3 cm higher)."""
        state = self._estimator.estimate(now)
        z = state.position_m[2]
        if abs(state.velocity_m_s[2]) >= 0.1 or z >= self._floor_z_m + _LANDED_WITHIN_M:
            return False
        return z < self._floor_z_m + _ON_FLOOR_M or self._reference(now).position_m[2] < z - _ON_FLOOR_M

    def _start_takeoff(self, now: float) -> None:
        state = self._estimator.estimate(now)
        start = state.position_m
        first = self._trajectory.waypoints_m[0]
        distance = math.dist(start, first)
        mission_yaw = self._trajectory.sample(0.0).yaw_rad
        # Turn from the heading the vehicle stands at to the mission's along the take-off, at most
        # _TAKEOFF_YAW_RATE: a step of 97 deg (ArduCopter SITL's boot heading) asked at once spun
        # the vehicle at 11 rad/s and the yaw mixing threw it 0.5 m up.
        turn = math.remainder(mission_yaw - state.yaw_rad, math.tau)
        climbs = first[2] - self._floor_z_m > _TAKEOFF_CLIMB_M
        if abs(turn) < _TAKEOFF_YAW_STEP_RAD or not climbs:
            # A small step is no spin; and a take-off that stays on the floor (the seed's hover
            # starts at z = 0) must not idle there turning: PX4 disarms a vehicle armed on the
            # ground that does not lift off. On the floor a step in heading throws nothing.
            turn = 0.0
        duration = max(distance / self._config.takeoff_speed_m_s, 1.0, 1.875 * abs(turn) / _TAKEOFF_YAW_RATE_RAD_S)
        self._takeoff = quintic(np.array([start, first]), [duration], yaw_rad=mission_yaw)
        self._takeoff_yaw = (state.yaw_rad, turn)
        self._enter(Phase.TAKEOFF)

    def _start_landing(self, reference: Setpoint) -> None:
        x, y, z = reference.position_m
        duration = max((z - self._floor_z_m) / self._config.land_speed_m_s, 1.0)
        # Aim 5 cm below the floor so the vehicle settles with reduced thrust.
        floor = self._floor_z_m
        self._landing = quintic(np.array([[x, y, z], [x, y, floor - 0.05]]), [duration], yaw_rad=reference.yaw_rad)
        self._landed_since = None
        self._enter(Phase.LAND)

    def _reference(self, now: float) -> Setpoint:
        phase = self.phase
        if phase is Phase.TAKEOFF and self._takeoff is not None:
            t = now - self._phase_start
            sample = self._takeoff.sample(t)
            yaw0, turn = self._takeoff_yaw
            if turn == 0.0:
                return sample
            u = min(max(t / self._takeoff.duration_s, 0.0), 1.0)
            blend = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))  # smoothstep: zero rate at both ends
            rate = turn * 30.0 * u * u * (1.0 - u) * (1.0 - u) / self._takeoff.duration_s
            return dataclasses.replace(sample, yaw_rad=math.remainder(yaw0 + turn * blend, math.tau), yaw_rate_rad_s=rate)
        if phase is Phase.LAND and self._landing is not None:
            return self._landing.sample(now - self._phase_start)
        t = 0.0 if self._t0 is None else now - self._t0
        return self._trajectory.sample(t)

    # --------------------------------------------------------------- control
    def _control(self, now: float, pose_arrived: bool) -> None:
        phase = self.phase
        link = self._link
        if phase in _BEFORE_ARMING or phase is Phase.ARM or phase is Phase.DISARM:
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
            if not inside_fence(fence, p):
                self._event(f"failsafe: geofence breach at {format_point(p)} (fence {format_fence(fence)}); landing from here")
                self._outcome_after_landing = Outcome.GEOFENCE
                here = self._reference(now)
                self._start_landing(dataclasses.replace(here, position_m=(p[0], p[1], max(p[2], 0.0))))
                phase = self.phase
        if phase is Phase.TAKEOFF or phase is Phase.TRACK:
            self._wait_for_liftoff(now, state)
            if self.phase is not phase:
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

    def _wait_for_liftoff(self, now: float, state: EstimatedState) -> None:
        """Until the vehicle leaves the floor, the reference waits for it.

        An autopilot spools its motors up after arming (ArduCopter's
        MOT_SPOOL_TIME, its land detector): a reference that climbs away
        meanwhile winds the loop up and the vehicle leaps when released.  So
        while the vehicle still rests on the floor and the reference is more
        than ``_LIFTOFF_LEAD_M`` above it, mission time stands still, and the
        estimator is told nothing accelerates (the floor takes the thrust).
        """
        last, self._last_control_s = self._last_control_s, now
        if self._airborne:
            return
        if state.position_m[2] > self._floor_z_m + _ON_FLOOR_M:
            self._airborne = True
            if self._liftoff_wait_s > 0.0:
                self._event(f"lifted off after waiting {self._liftoff_wait_s:.2f} s for the motors")
            return
        reference = self._reference(now)
        if reference.position_m[2] - state.position_m[2] <= _LIFTOFF_LEAD_M or last is None:
            return
        dt = now - last
        if self._liftoff_wait_s == 0.0:
            self._event("waiting for lift-off: the reference holds until the vehicle leaves the floor")
        self._liftoff_wait_s += dt
        if self.phase is Phase.TAKEOFF:
            self._phase_start += dt
        elif self._t0 is not None:
            self._t0 += dt
        if self._liftoff_wait_s > self._config.liftoff_timeout_s:
            self._event(f"failsafe: no lift-off {self._config.liftoff_timeout_s:g} s after the climb began; "
                        "landing and disarming")
            self._outcome_after_landing = Outcome.NO_LIFTOFF
            self._start_landing(dataclasses.replace(reference, position_m=state.position_m))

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

        While the reference waits for a vehicle that does not lift off (its motors
        still spooling up) the floor takes the thrust, and on the floor (within
        3 cm of the height it rested at in preflight) any net downward force, so
        nothing moves.  Nothing either
        where thrust means a climb rate (ArduPilot's own loop flies it).
        """
        if self._climb_rate or (not self._airborne and self._liftoff_wait_s > 0.0):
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

