"""The table of phases: what each phase does on a tick, what it waits for and for how long,
what its timeout and an interrupt do (one :class:`PhaseRule` per phase).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

from flight.control.estimation import EstimatorConfig
from flight.errors import CommandRejected, ConfigError, LinkTimeout
from flight.mavlink.autopilots import AutopilotProfile, resolve_profile
from flight.mavlink.events import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE
from flight.mavlink.setup import SetupSequence
from flight.offboard.control_loop import ControlLoop
from flight.offboard.preflight import (
    PoseStreamStats,
    format_point,
    preflight_checks,
    rate_problem,
)
from flight.offboard.result import (
    Outcome,
    Phase,
)
from flight.offboard.state import (
    _COMMAND_NAMES,
    _MAV_RESULT_ACCEPTED,
    _MAV_RESULT_TEMPORARILY_REJECTED,
)
from flight.offboard.takeoff import takeoff_waypoints

__all__ = ["PhaseRule", "PhaseSteps"]

# Where the thrust command does not say how the vehicle accelerates (ArduPilot's climb-rate
# meaning of thrust): no input, and the process noise of a constant-velocity filter.
def _no_input_tuning(config: EstimatorConfig) -> EstimatorConfig:
    return dataclasses.replace(config, acceleration_noise_m_s2=2.0, bias_noise_m_s2_per_sqrt_s=0.0)


@dataclass(frozen=True, slots=True)
class PhaseRule:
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


class PhaseSteps(ControlLoop):
    """The phases' steps, timeouts and interrupt rules, and the table that names them."""

    @functools.cached_property
    def _rules(self) -> dict[Phase, PhaseRule]:
        cfg = self._config
        abort = self._abort_before_arming

        def const(value: float) -> Callable[[], float]:
            return lambda: value

        return {
            Phase.CONNECT: PhaseRule(self._connect, abort),
            Phase.SETUP: PhaseRule(self._run_setup, abort, lambda: "answers to the setup requests",
                                    const(cfg.setup_timeout_s)),
            Phase.PREFLIGHT: PhaseRule(self._preflight, abort, self._pose_wait_words, self._pose_wait_limit,
                                        self._pose_wait_timeout),
            Phase.READY: PhaseRule(self._ready, abort, lambda: "the autopilot's pre-arm checks to pass",
                                    const(cfg.armable_timeout_s)),
            Phase.STREAM: PhaseRule(self._stream, abort),
            Phase.OFFBOARD: PhaseRule(self._await_mode, abort, self._ack_words, self._ack_limit),
            Phase.ARM: PhaseRule(self._await_arm, self._abort_while_arming, self._ack_words, self._ack_limit),
            Phase.TAKEOFF: PhaseRule(self._fly_takeoff, self._land_from_here),
            Phase.TRACK: PhaseRule(self._fly_track, self._land_from_here),
            Phase.HOLD: PhaseRule(self._fly_hold, self._land_from_here),
            Phase.LAND: PhaseRule(self._land, self._interrupt_while_landing, lambda: "the vehicle to land",
                                   self._land_limit, self._land_timeout, self._landing_duration),
            Phase.DISARM: PhaseRule(self._disarm, self._ignore_interrupt, lambda: "the autopilot to disarm",
                                     const(cfg.disarm_timeout_s), self._disarm_timeout),
            Phase.FAILSAFE_LAND: PhaseRule(self._failsafe_land, self._ignore_interrupt,
                                            lambda: "the autopilot's land mode to land and disarm the vehicle",
                                            const(cfg.failsafe_land_timeout_s), self._failsafe_land_timeout),
            Phase.LINK_LOST: PhaseRule(self._link_lost, self._ignore_interrupt),
            Phase.DONE: PhaseRule(lambda now: None, self._ignore_interrupt),
        }

    def _timeout_before_arming(self, why: str) -> None:
        outcome = Outcome.REJECTED if self.phase in (Phase.OFFBOARD, Phase.ARM) else Outcome.PREFLIGHT_FAILED
        if outcome is Outcome.REJECTED and self._last_refusal:
            why += f"; last answer: {self._last_refusal}"
        if self.phase is Phase.ARM:
            self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))  # in case the last request went through
        self._finish(outcome, f"{self.phase.name.lower()} timed out: {why}{self._said()}; nothing flew")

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
            self._estimator.configure(_no_input_tuning(self._estimator.config))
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
            self._estimator = self._new_estimator()
            if self._climb_rate:
                self._estimator.configure(_no_input_tuning(self._estimator.config))
            self._poses = 0
            self._stats = PoseStreamStats(self._pose_window_s())
            return
        state = self._estimator.estimate(now)
        self._floor_z_m = state.position_m[2]
        why, passed = preflight_checks(
            state.position_m, self._stats, vehicle=self._vehicle, trajectory=self._trajectory, fence=self._fence,
            status=self._sys_status, expected_rate_hz=cfg.expected_pose_rate_hz,
            min_rate_fraction=cfg.min_pose_rate_fraction, max_jump_m=cfg.max_pose_jump_m,
            min_battery_pct=cfg.min_battery_pct,
            takeoff_m=takeoff_waypoints(state.position_m, self._trajectory.waypoints_m[0], self._floor_z_m),
            path_check=self._safety.path_check)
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
        if self._pending.result is None and self._heartbeat_shows_done():
            # Its COMMAND_ACK was lost (through a lossy proxy, no DO_SET_MODE ack from ArduCopter SITL
            # arrived in four tries), but the vehicle's HEARTBEAT already shows what was asked for.
            what = "the mode switch" if self.phase is Phase.OFFBOARD else "arming"
            self._event(f"{what} not acknowledged yet, but HEARTBEAT shows it done: taken as accepted")
            self._pending = None
            return True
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

    def _heartbeat_shows_done(self) -> bool:
        """The newest HEARTBEAT shows the offboard mode (in OFFBOARD) or the vehicle armed (in ARM)."""
        hb, profile = self._last_heartbeat, self._profile
        if hb is None or profile is None:
            return False
        if self.phase is Phase.OFFBOARD:
            return profile.in_offboard(hb.custom_mode)
        return self.phase is Phase.ARM and hb.armed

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
        self._failsafe_outcome = self._outcome_after_landing
        self._enter_failsafe_land(f"not landed {self._config.land_timeout_s:g} s after the descent")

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
        back = now - self._last_heard_s <= cfg.link_timeout_s and hb is not None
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
