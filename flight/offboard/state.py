"""The state of one flight, and the helpers every part of it uses: events, phase changes,
commands and their acknowledgements.

:class:`FlightState` is the base of :class:`flight.offboard.machine.OffboardFlight`; the
control loop (:mod:`.control_loop`), the phase steps (:mod:`.phases`) and the loop that
feeds them (:mod:`.machine`) build on it, each in its own module.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from flight.control.attitude_offset import AttitudeOffsetObserver
from flight.control.controllers import Controller
from flight.control.estimation import EstimatorConfig, PoseEstimator
from flight.errors import LinkTimeout
from flight.frames import Quaternion
from flight.mavlink.autopilots import AutopilotProfile
from flight.mavlink.events import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    Heartbeat,
    SysStatus,
)
from flight.mavlink.link import MavlinkLink
from flight.mavlink.setup import SetupSequence
from flight.offboard.clock import Clock, MonotonicClock
from flight.offboard.config import FlightConfig, SafetyOptions
from flight.offboard.preflight import (
    Fence,
    PoseStreamStats,
)
from flight.offboard.result import (
    ANOMALY_KINDS,
    FlightResult,
    Outcome,
    Phase,
)
from flight.offboard.sinks import FlightSink
from flight.trajectory.piecewise import Trajectory
from flight.vehicle import GRAVITY_M_S2, VehicleProfile

__all__ = ["FlightState"]

log = logging.getLogger("flight.offboard")

_COMMAND_NAMES = {MAV_CMD_DO_SET_MODE: "MAV_CMD_DO_SET_MODE", MAV_CMD_COMPONENT_ARM_DISARM: "MAV_CMD_COMPONENT_ARM_DISARM",
                  MAV_CMD_SET_MESSAGE_INTERVAL: "MAV_CMD_SET_MESSAGE_INTERVAL"}

_MAV_RESULT_ACCEPTED = 0
_MAV_RESULT_TEMPORARILY_REJECTED = 1
_MAV_RESULT_IN_PROGRESS = 5


@dataclass(slots=True)
class _Pending:
    command: int
    params: tuple[float, ...]
    sent_at: float
    attempts: int = 1
    result: int | None = None


class FlightState:
    """The mutable state of one flight (one instance per flight; see :class:`~flight.offboard.machine.OffboardFlight`)."""

    def __init__(
        self,
        link: MavlinkLink,
        trajectory: Trajectory,
        controller: Controller,
        vehicle: VehicleProfile,
        config: FlightConfig,
        *,
        lockstep: bool,
        clock: Clock | None = None,
        on_tick: Callable[[Phase, float, float, float], None] | None = None,
        sinks: Sequence[FlightSink] = (),
        safety: SafetyOptions | None = None,
        keep_samples: bool = True,
    ) -> None:
        self._link = link
        # Without it the rows live only in the sinks (the run log on disk): memory stays flat
        # however long the flight, and FlightResult.samples is left for the caller to fill.
        self._keep_samples = keep_samples
        self._recorded = 0
        self._trajectory = trajectory
        self._controller = controller
        self._vehicle = vehicle
        self._config = config
        self._lockstep = lockstep
        self._clock: Clock = clock if clock is not None else MonotonicClock()
        self._on_tick = on_tick
        self._sinks = tuple(sinks)
        self.phase = Phase.CONNECT
        self._phase_start = 0.0
        self._now = 0.0
        self._t0: float | None = None
        self._last_heartbeat: Heartbeat | None = None
        self._last_heartbeat_s = -math.inf
        self._last_heard_s = -math.inf  # any message of the autopilot (the link watchdog's)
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
        self._safety = safety = safety if safety is not None else SafetyOptions()
        self._profile: AutopilotProfile | None = None
        self._setup: SetupSequence | None = None
        self._sys_status: SysStatus | None = None
        self._last_text = ""
        self._from_autopilot = safety.pose_source == "autopilot"
        self._autopilot_attitude: Quaternion | None = None
        self._estimator = self._new_estimator()
        self._stats = PoseStreamStats()
        self._next_countdown_s = 0.0
        self._retry_at_s = math.inf  # a TEMPORARILY_REJECTED mode or arm is asked again then
        self._disarm_backoff_s = 0.5
        self._disarm_refusals = 0
        self._last_refusal = ""
        self._airborne = False
        self._saturated_since: float | None = None  # when the commands last became pinned at a limit
        self._heading_rad: float | None = None  # the take-off heading, flown where the mission names none
        self._saturated_last_s = 0.0
        self._saturated_v0: tuple[float, float] = (0.0, 0.0)  # horizontal velocity then, m/s
        self._saturated_p0: tuple[float, float] = (0.0, 0.0)  # horizontal position then, m
        self._saturated_dv: tuple[float, float] = (0.0, 0.0)  # speed the commands asked for since, m/s
        self._takeoff_yaw = (0.0, 0.0)  # heading at the start of the take-off, and the turn to the mission's
        self._seen_offboard = False
        self._seen_armed = False
        self._pose_wait_problem = ""
        self._liftoff_wait_s = 0.0
        self._last_control_s: float | None = None
        self._forward_next_s = -math.inf
        self._forward_period_s = 1.0 / config.forward_rate_hz
        self._climb_rate = False
        # The tilt the autopilot holds off its commands, learned from the mocap's attitude; the
        # autopilot's own attitude estimate has none to show (flight.control.attitude_offset).
        self._attitude_offset: AttitudeOffsetObserver | None = None
        if config.attitude_offset_compensation and not self._from_autopilot:
            self._attitude_offset = AttitudeOffsetObserver(vehicle.attitude_time_constant_s)
        self._attitude_offset_last_s: float | None = None
        self._attitude_offset_peak = 0.0  # the largest offset said in an event, deg
        self._attitude_offset_limited = False
        self._thrust_per_mass = GRAVITY_M_S2  # of the last command, m/s^2: what the offset tilts
        fence = safety.geofence_m
        if fence is not None:
            m = config.geofence_margin_m
            fence = (fence[0] - m, fence[1] + m, fence[2] - m, fence[3] + m, fence[4] - m, fence[5] + m)
        self._fence: Fence | None = fence
        self._last_custom_mode: int | None = None
        self._failsafe_outcome = Outcome.POSE_LOST
        self._link_gap = False
        self._last_tick_ns: int | None = None  # the newest lockstep tick answered

    def _new_estimator(self) -> PoseEstimator:
        """An estimator for this flight's pose source.

        Mocap poses are gated against the filter's prediction and against the
        profile's speed (twice the fastest a trajectory may plan, so tracking
        never trips it), and a pose that exactly repeats the one before is a
        stuck tracker.  The autopilot's estimate is neither: its own filter has
        gated its sensors, its resets are deliberate (followed at once, not
        read as motion; in the air the flight then lands), and it may publish one
        solution twice.
        """
        max_speed = 2.0 * self._vehicle.limits.max_speed_m_s
        if self._from_autopilot:
            config = EstimatorConfig(gate_sigmas=math.inf, reject_repeats=False, follow_resets=True,
                                     max_speed_m_s=max_speed)
            bias_noise = self._config.estimate_bias_noise_m_s2_per_sqrt_s
            if bias_noise is not None:
                config = replace(config, bias_noise_m_s2_per_sqrt_s=bias_noise)
            return PoseEstimator(config)
        return PoseEstimator(EstimatorConfig(max_speed_m_s=max_speed))

    def _count(self, kind: str, times: int = 1) -> None:
        """Count an anomaly; the first of each kind is an event too (the end of the flight gives the totals)."""
        counts = self._result.anomalies
        first = counts.get(kind, 0) == 0 and times > 0
        counts[kind] = counts.get(kind, 0) + times
        if first:
            self._event(f"anomaly: {ANOMALY_KINDS[kind]} (the first; counted from here)")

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

    def _enter_failsafe_land(self, reason: str) -> None:
        """Hand the vehicle to the autopilot's land mode: says why (``reason``, ending where the sentence
        goes on), enters FAILSAFE_LAND and asks for the mode; the loop then levels and descends."""
        assert self._profile is not None
        self._event(f"failsafe: {reason}; switching the autopilot to {self._profile.land_mode_name}")
        self._enter(Phase.FAILSAFE_LAND)
        self._send_command(MAV_CMD_DO_SET_MODE, self._profile.land_mode)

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

    def _link_anomalies(self) -> None:
        """The link's counts of bad and unknown packets join the flight's."""
        counts = self._result.anomalies
        stats = self._link.stats
        counts["bad_packets"] = stats.bad_packets
        counts["unknown_packets"] = stats.unknown_packets

    def _finish(self, outcome: Outcome, why: str) -> None:
        # Every count in one line, just before the line that says how the flight ended.
        self._link_anomalies()
        words = ", ".join(f"{n} {kind.replace('_', ' ')}" for kind, n in self._result.anomalies.items() if n)
        self._event(f"anomalies: {words or 'none'}")
        self._result.outcome = outcome
        self._event(why)
        self.phase = Phase.DONE
