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
is; a silent autopilot (nothing from it for ``link_timeout_s``) is ``LINK_LOST``
(the flight waits ``link_lost_wait_s`` for the link to return, then asks an
armed vehicle to land); an interrupt lands from where the vehicle is.
"""

from __future__ import annotations

import time

import numpy as np

from flight.control.estimation import PoseVerdict
from flight.errors import LinkTimeout
from flight.frames import Quaternion
from flight.mavlink.events import (
    AttitudeReport,
    CommandAck,
    Event,
    Heartbeat,
    LandedState,
    LocalPosition,
    MocapPose,
    ParamValue,
    StatusText,
    SysStatus,
    TickRequest,
)
from flight.offboard.phases import PhaseRule, PhaseSteps
from flight.offboard.result import (
    BEFORE_ARMING,
    FLYING,
    FlightResult,
    Outcome,
    Phase,
)
from flight.offboard.state import log

__all__ = ["OffboardFlight"]

_VERDICT_KINDS = {PoseVerdict.STALE: "stale_poses", PoseVerdict.FROZEN: "frozen_poses",
                  PoseVerdict.OUTLIER: "outliers_rejected", PoseVerdict.RELOCKED: "relocks",
                  PoseVerdict.RESET: "estimate_resets"}


class OffboardFlight(PhaseSteps):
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
        Live consumers of every samples row and event (see :mod:`flight.offboard.sinks`).
    safety:
        How to treat the vehicle (autopilot family, pose source, fence, dry run).
    keep_samples:
        Keep every samples row in memory for :attr:`FlightResult.samples`; without it
        the rows go only to the sinks (the runner's run log writes them to disk), so
        memory stays flat however long the flight.
    """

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
                        if pose_arrived and self._recorded:
                            self._result.latencies_s.append(time.monotonic() - wall)
                        last_tick_wall = wall
                    elif self.interrupt_requested and self.phase in BEFORE_ARMING:
                        self._tick(now, pose_arrived)  # at once, not at the next pose
                link.flush()
        finally:
            self._link_anomalies()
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
            if self.interrupt_requested and self.phase in BEFORE_ARMING:
                self._tick(self._now, False)
            return
        if self._last_tick_ns is not None and tick_ns <= self._last_tick_ns:
            # A duplicated or reordered tick: time never runs back, and a tick gets one setpoint.
            # Echo it all the same (the emulator ignores an echo it no longer waits for).
            self._count("stale_ticks")
            self._absorb(events, self._now)
            self._link.queue_tick_reply(tick_ns)
            return
        self._last_tick_ns = tick_ns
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
        heard = False
        for ev in events:
            # Any message of the autopilot proves the link (telemetry comes at tens of Hz, its
            # HEARTBEAT at 1 Hz: three lost heartbeats in a row are likely on a lossy link).
            # Mocap may come from another system, the lockstep tick from the simulation itself.
            heard = heard or not isinstance(ev, (MocapPose, TickRequest))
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
                else:
                    # A duplicate, or the answer to an attempt or command already settled: nothing waits for it.
                    self._now = max(self._now, now)
                    self._count("unexpected_acks")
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
        if heard:
            self._last_heard_s = now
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
        if profile is not None and self.phase in FLYING and not hb.armed and self._seen_armed:
            if self.phase is Phase.LAND:  # its own auto-disarm after touchdown (PX4 COM_DISARM_LAND)
                self._finish(self._outcome_after_landing, "landed; disarmed by the autopilot")
                return
            # Its land detector or a failsafe disarmed it mid-mission (PX4 disarms a vehicle it
            # believes landed after COM_DISARM_LAND): the mission is over, whatever the setpoints say.
            self._finish(Outcome.DISARMED_IN_FLIGHT, f"failsafe: the autopilot disarmed the vehicle in {self.phase.name}"
                         f"{self._said()}; the mission is over")
            return
        if hb.armed and self.phase in FLYING:
            self._seen_armed = True
        if profile is not None and self.phase in FLYING and hb.armed:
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
        verdict = self._estimator.update(capture_s, now, position_m, attitude, self._input_acceleration)
        kind = _VERDICT_KINDS.get(verdict)
        if kind is not None:
            self._now = max(self._now, now)
            self._count(kind)
            if verdict is PoseVerdict.RESET:
                self._estimate_reset(now, self._estimator.last_reset_offset_m)
            elif verdict is not PoseVerdict.RELOCKED:
                return  # not fused: for the loop, as if it never came
            else:
                self._pose_jumped(now, self._estimator.last_relock_offset_m)
        self._poses += 1
        if self.phase is Phase.PREFLIGHT:
            self._stats.add(now, position_m)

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
        after = self._current_phase()  # the step may have moved on
        if after is phase and rule.limit_s is not None:
            self._watch_wait(now, rule)
        if self._current_phase() not in (Phase.DONE, Phase.LINK_LOST):
            self._control(now, pose_arrived)

    def _current_phase(self) -> Phase:
        """The phase now: a read that type narrowing cannot carry over a step that changed it."""
        return self.phase

    def _watch_wait(self, now: float, rule: PhaseRule) -> None:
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

    def _link_watchdog(self, now: float) -> bool:
        """True (and the phase changed) when the autopilot has been silent too long."""
        cfg = self._config
        gap, self._link_gap = self._link_gap, False
        if self.phase is Phase.CONNECT or not (gap or now - self._last_heard_s > cfg.link_timeout_s):
            return False
        silent = f"nothing from the autopilot (no HEARTBEAT, no telemetry) for {cfg.link_timeout_s:g} s"
        if self.phase in BEFORE_ARMING:
            self._finish(Outcome.LINK_LOST, f"failsafe: {silent} (before arming)")
            return True
        self._event(f"failsafe: {silent}; link lost, waiting up to {cfg.link_lost_wait_s:g} s for it to return")
        self._enter(Phase.LINK_LOST)
        self._pending = None
        return True
