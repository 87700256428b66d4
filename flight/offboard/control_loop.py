"""The control loop of a flight: the reference (take-off, mission, landing), the controller,
the thrust mapping, the lift-off gate, the failsafe descent and the samples row.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from flight.control.controllers import AttitudeCommand
from flight.control.estimation import EstimatedState
from flight.frames import roll_pitch
from flight.mavlink.autopilots import climb_rate_thrust
from flight.mavlink.events import MAV_CMD_COMPONENT_ARM_DISARM
from flight.offboard.preflight import (
    format_fence,
    format_point,
    inside_fence,
)
from flight.offboard.result import (
    AIRBORNE,
    BEFORE_ARMING,
    FLAG_COASTING,
    FLAG_FAILSAFE,
    FLAG_SATURATED,
    FLYING,
    Outcome,
    Phase,
)
from flight.offboard.state import FlightState
from flight.offboard.takeoff import CLIMB_M, describe_takeoff, takeoff_waypoints
from flight.trajectory.piecewise import Setpoint
from flight.trajectory.polynomials import quintic
from flight.vehicle import GRAVITY_M_S2

__all__ = ["ControlLoop"]

_RESET_LANDS_M = 0.2
"""An autopilot estimate reset this large or larger, in the air, ends the mission with a landing from
where the vehicle is (smaller ones are followed and flown on)."""
_ON_FLOOR_M = 0.03  # this close to the floor a vehicle with less thrust than weight rests on it
_LANDED_WITHIN_M = 0.10  # a vehicle resting this close to its take-off floor, held up by it, has landed
_LIFTOFF_LEAD_M = 0.05  # before lift-off, the reference climbs at most this far above the vehicle
_TAKEOFF_YAW_RATE_RAD_S = 0.5  # the largest yaw rate of the take-off's turn to the mission heading
_TAKEOFF_YAW_STEP_RAD = 0.05  # smaller turns are taken as a step
_TRACKING = frozenset({Phase.TAKEOFF, Phase.TRACK, Phase.HOLD})  # phases that pursue a mission reference
_MISSION = frozenset({Phase.TRACK, Phase.HOLD})  # phases an excitation acts in
_WATCHED = _TRACKING | {Phase.LAND}  # phases the frozen-pose watch runs in (a mission ends only in _TRACKING)
_FROZEN_MOVE_M = 0.02  # a pose that moved less than this while the commands asked for 1 m/s or more is frozen


class ControlLoop(FlightState):
    """What a flight does on every tick once it streams: one SET_ATTITUDE_TARGET and one samples row."""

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
        mission_yaw = self._trajectory.sample(0.0).yaw_rad
        if self._config.hold_heading:
            self._heading_rad = mission_yaw = state.yaw_rad
        if self._config.attitude_offset_compensation and self._attitude_offset is None:
            self._event("attitude-offset compensation off: the pose's attitude is the autopilot's own estimate, "
                        "which it holds to its commands (nothing to learn)")
        # Turn from the heading the vehicle stands at to the mission's along the take-off, at most
        # _TAKEOFF_YAW_RATE: a step of 97 deg (ArduCopter SITL's boot heading) asked at once spun
        # the vehicle at 11 rad/s and the yaw mixing threw it 0.5 m up.
        turn = math.remainder(mission_yaw - state.yaw_rad, math.tau)
        climbs = first[2] - self._floor_z_m > CLIMB_M  # a take-off this high turns on the way up
        if abs(turn) < _TAKEOFF_YAW_STEP_RAD or not climbs:
            # A small step is no spin; and a take-off that stays on the floor (the seed's hover
            # starts at z = 0) must not idle there turning: PX4 disarms a vehicle armed on the
            # ground that does not lift off. On the floor a step in heading throws nothing.
            turn = 0.0
        corners = takeoff_waypoints(start, first, self._floor_z_m)
        speed = self._config.takeoff_speed_m_s
        legs = np.array([max(float(np.linalg.norm(b - a)) / speed, 1.0) for a, b in itertools.pairwise(corners)])
        turn_s = 1.875 * abs(turn) / _TAKEOFF_YAW_RATE_RAD_S
        if legs.sum() < turn_s:
            legs *= turn_s / legs.sum()
        self._takeoff = quintic(corners, legs, yaw_rad=mission_yaw)
        said = describe_takeoff(corners)
        if said:
            self._event(said)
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
        sample = self._trajectory.sample(t)
        if self._heading_rad is not None:
            sample = dataclasses.replace(sample, yaw_rad=self._heading_rad)
        excitation = self._config.excitation
        if excitation is not None and self._t0 is not None and phase in _MISSION:
            dz = excitation.height_offset_m(t)
            if dz:
                x, y, z = sample.position_m
                return dataclasses.replace(sample, position_m=(x, y, z + dz))
        return sample

    def _control(self, now: float, pose_arrived: bool) -> None:
        phase = self.phase
        link = self._link
        if phase in BEFORE_ARMING or phase is Phase.ARM or phase is Phase.DISARM:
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
            self._enter_failsafe_land(f"no pose for {state.age_s:.3f} s")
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
            if coasting:
                self._count("coasting_episodes")
        reference = self._reference(now)
        if phase is Phase.LAND and self._landed_since is not None:
            command = AttitudeCommand(0.0, 0.0, 0.0, reference.yaw_rad)
        else:
            command = self._controller.update(state, self._offset_cancelled(reference))
            excitation = self._config.excitation
            if excitation is not None and self._t0 is not None and phase in _MISSION:
                # Only while the mission runs: a landing begun early (geofence, failsafe,
                # interrupt) must not keep rolling the vehicle.
                roll = excitation.roll_rad(now - self._t0)
                if roll is not None:
                    # The roll step replaces the controller's roll; the thrust grows so that its
                    # vertical part stays what the controller asked for.
                    scale = math.cos(command.roll_rad) / math.cos(roll)
                    command = dataclasses.replace(command, roll_rad=roll, thrust_n=min(
                        command.thrust_n * scale, self._vehicle.max_thrust_n))
        if phase in _WATCHED and self._airborne:
            self._watch_saturation(now, state, reference, command.saturated)
            if self.phase is Phase.FAILSAFE_LAND:
                self._failsafe_descent(now, state)
                return
            if self.phase is not phase:
                # Landing from here: this tick already flies the landing's first reference.
                phase, reference = self.phase, self._reference(now)
                command = self._controller.update(state, self._offset_cancelled(reference))
        if self._climb_rate:
            climb = reference.velocity_m_s[2] + self._config.climb_gain_1_s * (reference.position_m[2] - state.position_m[2])
            thrust = 0.0 if command.thrust_n == 0.0 else climb_rate_thrust(climb, *self._climb_speeds())
        else:
            thrust = self._vehicle.normalized_thrust(command.thrust_n)
        link.queue_attitude_target(now, command.roll_rad, command.pitch_rad, command.yaw_rad, thrust)
        if self._attitude_offset is not None:
            self._learn_attitude_offset(now, state, command, coasting)
        if not coasting:
            # Through a dropout the input stays that of the last command made on a fresh
            # pose: commands made on the prediction would feed back into it.
            self._input_acceleration = self._expected_acceleration(command.thrust_n, state)
        flags = (FLAG_COASTING if coasting else 0) | (FLAG_SATURATED if command.saturated else 0)
        self._record(now, reference, state, command, thrust, flags)

    def _offset_cancelled(self, reference: Setpoint) -> Setpoint:
        """The reference the controller flies: with a learned attitude offset, its feed-forward less
        the acceleration the offset adds, so that the vehicle, flying command plus offset, flies the
        reference (:mod:`flight.control.attitude_offset`)."""
        observer = self._attitude_offset
        if observer is None or not self._airborne:
            return reference
        ox, oy, _ = observer.acceleration_m_s2(self._thrust_per_mass)
        ax, ay, az = reference.acceleration_m_s2
        return dataclasses.replace(reference, acceleration_m_s2=(ax - ox, ay - oy, az))

    def _learn_attitude_offset(self, now: float, state: EstimatedState, command: AttitudeCommand, coasting: bool) -> None:
        """Feed the attitude-offset observer the command just sent and the attitude measured: only in
        the air, on a fresh pose, while the mission's reference is flown (not on the floor, where the
        vehicle cannot tilt as asked, nor in a failsafe)."""
        observer = self._attitude_offset
        assert observer is not None
        last, self._attitude_offset_last_s = self._attitude_offset_last_s, now
        if not self._airborne or self._landed_since is not None or self.phase not in _WATCHED:
            observer.reset()
            return
        excitation = self._config.excitation
        excited = (excitation is not None and self._t0 is not None and self.phase in _MISSION
                   and excitation.roll_rad(now - self._t0) is not None)
        if coasting or last is None or excited:
            # A roll step asks for what the loop model answers least well (its delay, a 6 deg
            # step): learn nothing through it, keep what was learned.
            observer.restart()
            return
        observer.update(now - last, command.roll_rad, command.pitch_rad, command.yaw_rad, state.attitude)
        self._thrust_per_mass = command.thrust_n / self._vehicle.mass_kg
        size = math.degrees(math.hypot(*observer.offset))
        if size > self._attitude_offset_peak + 0.5:  # say it when it grows by half a degree
            self._attitude_offset_peak = size
            self._event(f"the autopilot holds its attitude {size:.1f} deg off the commands (learned from the mocap); "
                        "cancelling it")
        if observer.at_limit and not self._attitude_offset_limited:
            self._attitude_offset_limited = True
            self._count("attitude_offset_limit")

    def _estimate_reset(self, now: float, offset_m: tuple[float, float, float]) -> None:
        """The autopilot's estimate, the pose, reset by ``offset_m`` (ENU), farther than the vehicle
        flies, and the estimator followed it at once, its velocity kept: what the flight does.

        In the air, as for a jump of the mocap (:meth:`_pose_jumped`): whether the new frame or the
        old was the right one, nothing on board can tell. On PX4 SITL an EKF2 height reset of
        0.72 m, followed and flown on, took the vehicle down to the floor by the reset while its
        estimate stayed in the air. So the flight lands from where the vehicle is, closed loop in
        the new frame. On the floor before take-off a reset is the estimator settling (PX4 SITL's
        moves its height 0.6 m half a second after the stack connects): the flight starts from the
        new frame, the floor moved with it, and a preflight watching the pose starts its window
        again. A reset of less than ``_RESET_LANDS_M`` in the air (PX4 SITL's moved its height
        0.1 m at touchdown) and any reset while landing are followed and the flight goes on.
        """
        self._floor_z_m += offset_m[2]
        self._event(f"the autopilot's estimate reset by {format_point(offset_m)} m, farther than the vehicle flies; "
                    "the estimator followed it at once")
        if self.phase is Phase.PREFLIGHT or (self.phase in AIRBORNE and math.hypot(*offset_m) >= _RESET_LANDS_M):
            self._frame_moved(now)

    def _pose_jumped(self, now: float, offset_m: tuple[float, float, float]) -> None:
        """The estimator re-locked on a pose source that jumped by ``offset_m`` (ENU): what the flight does.

        A jump faster than the vehicle can fly is the source's frame moving (a
        re-calibration, a rigid body re-identified), or its old frame was the
        wrong one: which, nothing on board can tell.  Flying on to the mission
        in the new frame would move the vehicle by the jump, maybe into what the
        map says is clear; landing open loop would fly blind.  So the loop stays
        closed on the re-locked pose and lands from where the vehicle is, the
        floor moved with the frame (:meth:`_frame_moved`).
        """
        self._floor_z_m += offset_m[2]
        self._event(f"pose source jumped by {format_point(offset_m)} m; the estimator re-locked on it")
        self._frame_moved(now)

    def _frame_moved(self, now: float) -> None:
        """The pose's frame moved under the flight: before take-off the pose stream is checked anew
        (PREFLIGHT) or the flight stops before arming; an arm request is undone; in the air, the
        vehicle lands from where it is, closed loop on the moved pose."""
        phase = self.phase
        if phase is Phase.PREFLIGHT:
            self._stats = type(self._stats)(self._stats.window_s)
            self._event("preflight: watching the pose stream again")
            return
        if phase in BEFORE_ARMING:
            self._finish(Outcome.PREFLIGHT_FAILED, "preflight failed: the pose source jumped before arming; nothing armed")
            return
        if phase is Phase.ARM:
            self._event("the pose source jumped while arming: disarming")
            self._outcome_after_landing = Outcome.POSE_JUMPED
            self._enter(Phase.DISARM)
            self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))
            return
        if phase in FLYING:
            self._outcome_after_landing = Outcome.POSE_JUMPED
            p = self._estimator.estimate(now).position_m
            here = dataclasses.replace(self._reference(now), position_m=(p[0], p[1], max(p[2], self._floor_z_m)))
            self._event("landing from where the vehicle is, closed loop on the moved pose")
            self._start_landing(here)

    def _watch_saturation(self, now: float, state: EstimatedState, reference: Setpoint, saturated: bool) -> None:
        """Fail safe when the pose does not answer the commands, and end a mission the vehicle cannot follow.

        On PX4 SITL, EKF2 once held its horizontal estimate still for 6 s through a take-off's
        turn: the stack, seeing no motion, asked for ever more tilt and held the vehicle at its
        35 deg limit, and the vehicle went wherever that took it. While the commands sit at a
        limit, the speed they should have added (the expected acceleration, integrated) is held
        against the change in the pose's speed: after ``saturated_watch_s``, a pose whose speed
        changed by less than a tenth of at least 1 m/s asked is not the vehicle's (a wind
        stronger than the vehicle changes it too, backwards), and the flight fails safe
        as on a lost pose (level, descend, the autopilot's land mode). A pose that follows, but
        not far enough (wind beyond the vehicle, a failing motor), ends the mission after
        ``saturated_abort_s``: the vehicle lands from where its pose is. A wind that holds the
        vehicle exactly still at its limit looks, from here, like a frozen pose, and is treated
        as one. The frozen check also runs through the landing; in ArduPilot's climb-rate thrust
        mode no acceleration is expected of the commands, so it never fires there.
        """
        if not saturated:
            self._saturated_since = None
            return
        vx, vy, _ = state.velocity_m_s
        px, py, _ = state.position_m
        if self._saturated_since is None:
            self._saturated_since, self._saturated_last_s = now, now
            self._saturated_v0, self._saturated_dv = (vx, vy), (0.0, 0.0)
            self._saturated_p0 = (px, py)
            return
        ax, ay, _ = self._input_acceleration  # what the last command was expected to do
        dt, self._saturated_last_s = now - self._saturated_last_s, now
        dvx, dvy = self._saturated_dv[0] + ax * dt, self._saturated_dv[1] + ay * dt
        self._saturated_dv = (dvx, dvy)
        held = now - self._saturated_since
        asked = math.hypot(dvx, dvy)
        config = self._config
        if held >= config.saturated_watch_s and asked >= 1.0:
            # Any change counts, the wrong way too: a wind stronger than the vehicle pushes the pose
            # back. A pose frozen while the vehicle moved fast loses its speed (the filter's decays)
            # but stays where it was: that counts as frozen too.
            gained = math.hypot(vx - self._saturated_v0[0], vy - self._saturated_v0[1])
            moved = math.hypot(px - self._saturated_p0[0], py - self._saturated_p0[1])
            if gained < 0.1 * asked or moved < _FROZEN_MOVE_M:
                self._saturated_since = None
                self._enter_failsafe_land(
                    f"for {held:.1f} s the commands sat at the vehicle's limit asking {asked:.1f} m/s more speed and "
                    f"the pose's speed changed by {gained:.2f} m/s: it does not answer (a frozen estimate); levelling, descending")
                self._count("unanswered_commands")
                return
        p = state.position_m
        error = math.dist(p, reference.position_m)
        if self.phase not in _TRACKING or held < config.saturated_abort_s or error < config.saturated_abort_error_m:
            return
        self._event(f"failsafe: the commands sat at the vehicle's tilt or thrust limit for {held:.1f} s with the pose "
                    f"{error:.2f} m from the reference at {format_point(reference.position_m)}: the vehicle cannot "
                    "follow (wind, a weak motor); landing from where it is")
        self._count("cannot_follow")
        self._saturated_since = None
        self._outcome_after_landing = Outcome.CANNOT_FOLLOW
        self._start_landing(dataclasses.replace(reference, position_m=(p[0], p[1], max(p[2], self._floor_z_m))))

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
        """What a thrust command makes the vehicle do: thrust along the measured body axis, less gravity
        and, where the controller cancels drag, the drag it expects at the estimated velocity (ENU).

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
        d = self._controller.drag_1_s
        if d != (0.0, 0.0, 0.0):
            v = state.velocity_m_s
            ax, ay, az = ax - d[0] * v[0], ay - d[1] * v[1], az - d[2] * v[2]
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
            *roll_pitch(state.attitude),
        )
        if self._keep_samples:
            self._rows.append(row)
        self._recorded += 1
        for sink in self._sinks:
            sink.sample(row)
        if self._on_tick is not None:
            self._on_tick(self.phase, now, mission_t, math.dist(p, pd))
