"""The emulator's ArduCopter flavour (``sim-vehicle --autopilot ardupilot``).

Same contract as :class:`sim_vehicle.autopilot.Px4Autopilot` (pure, fed by the
server), with ArduCopter's conventions (``shared/mavlink-facts.md`` sections 1
and 8, ArduCopter GCS_MAVLink_Copter.cpp and mode_guided.cpp):

* HEARTBEAT autopilot 3 (ARDUPILOTMEGA), ``custom_mode`` = the mode number:
  STABILIZE 0 (boot), GUIDED 4, LAND 9, GUIDED_NOGPS 20; ``base_mode`` has
  CUSTOM_MODE_ENABLED, STABILIZE and MANUAL_INPUT set, GUIDED in GUIDED;
* arming fails (MAV_RESULT_FAILED, with a ``PreArm:`` STATUSTEXT) until the
  estimator has converged (``estimator_ready_s``), as the EKF takes time;
  armed on the ground without taking off it disarms after ``DISARM_DELAY``;
* SET_ATTITUDE_TARGET acts only in GUIDED or GUIDED_NOGPS; THROTTLE_IGNORE,
  a quaternion whose norm is not 1 +- 1e-3, or only some rate bits set are
  rejected and Guided re-initialises (level, zero climb);
* thrust is a climb rate (0.5 holds; ``(t - 0.5) * 2 * WPNAV_SPEED_UP`` up,
  toward ``WPNAV_SPEED_DN`` down) unless ``GUID_OPTIONS`` bit 3 is set, when
  it is thrust (clamped to -1..1, motors do not reverse);
* after ``GUID_TIMEOUT`` without setpoints it levels at its current yaw,
  holds zero climb and *stays armed* (no failsafe);
* LAND descends at ``LAND_SPEED`` and disarms on touchdown; GUIDED with
  MAV_CMD_NAV_TAKEOFF climbs to param7 and holds;
* the GCS failsafe (ArduCopter events.cpp ``failsafe_gcs_check``): a HEARTBEAT
  from system ``MAV_GCS_SYSID`` (Copter 4.7's name, as the SITL in
  ``shared/firmware`` reports; ``SYSID_MYGCS`` before it; 255 by default) is GCS
  contact.  With ``FS_GCS_ENABLE`` non-zero, once that GCS has been heard, and no
  HEARTBEAT from it for ``FS_GCS_TIMEOUT`` (5 s), an armed vehicle on the ground
  disarms and one in the air switches to LAND (which lands and disarms); disarmed,
  only the STATUSTEXT.  5 names LAND; the other values name RTL, SmartRTL or Brake,
  which the emulator does not fly: it lands, as ArduCopter does when it cannot
  enter them.  A HEARTBEAT from the GCS again clears the failsafe (the mode stays).
"""

from __future__ import annotations

import math

from flight.frames import Quaternion, quaternion_from_euler
from flight.vehicle import GRAVITY_M_S2
from sim_vehicle.autopilot import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    MAV_RESULT,
    Px4Autopilot,
)
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

__all__ = ["GUIDED", "GUIDED_NOGPS", "LAND", "STABILIZE", "ArduCopterAutopilot"]

STABILIZE, ALT_HOLD, GUIDED, LOITER, LAND, GUIDED_NOGPS = 0, 2, 4, 5, 9, 20
_MODES = {STABILIZE: "STABILIZE", ALT_HOLD: "ALT_HOLD", GUIDED: "GUIDED", LOITER: "LOITER", LAND: "LAND",
          GUIDED_NOGPS: "GUIDED_NOGPS"}
_FORCE_MAGIC = 21196
_THRUST_AS_THRUST = 8
# FS_GCS_ENABLE: the action its value names (ArduCopter's FS_GCS_ENABLED_*); 2 is the old "continue mission".
_GCS_FAILSAFE_ACTIONS = {1: "RTL", 2: "RTL", 3: "SmartRTL or RTL", 4: "SmartRTL or Land", 5: "Land",
                         6: "DO_LAND_START or RTL", 7: "Brake or Land"}


class ArduCopterAutopilot(Px4Autopilot):
    """Modes, arming, guided attitude control and timeouts of ArduCopter (mutable)."""

    mav_autopilot = 3
    name = "ardupilot"

    def _init_params(self) -> None:
        c = self.config
        for name, value, kind in (
            ("GUID_OPTIONS", 0, MAV_PARAM_TYPE_INT32),
            ("GUID_TIMEOUT", 3.0, MAV_PARAM_TYPE_REAL32),
            ("MOT_THST_HOVER", c.hover_thrust, MAV_PARAM_TYPE_REAL32),
            ("WPNAV_SPEED_UP", 250.0, MAV_PARAM_TYPE_REAL32),
            ("WPNAV_SPEED_DN", 150.0, MAV_PARAM_TYPE_REAL32),
            ("LAND_SPEED", 50.0, MAV_PARAM_TYPE_REAL32),
            ("DISARM_DELAY", 10, MAV_PARAM_TYPE_INT32),
            ("MOT_HOVER_LEARN", 2, MAV_PARAM_TYPE_INT32),
            ("FS_GCS_ENABLE", 0, MAV_PARAM_TYPE_INT32),
            ("FS_GCS_TIMEOUT", 5.0, MAV_PARAM_TYPE_REAL32),
            ("MAV_GCS_SYSID", 255, MAV_PARAM_TYPE_INT32),
        ):
            self.params[name] = float(value)
            self.param_types[name] = kind
        self.mode = STABILIZE
        self._guided_fresh = False
        self._gcs_seen_s: float | None = None  # the last HEARTBEAT from MAV_GCS_SYSID (None: never heard)
        self._gcs_failsafe = False

    def on_heartbeat(self, time_s: float, system_id: int) -> bool:
        """A HEARTBEAT from ``system_id``; True if it is GCS contact (from ``MAV_GCS_SYSID``)."""
        if system_id != int(self.params["MAV_GCS_SYSID"]):
            return False
        self._gcs_seen_s = time_s
        return True

    # --------------------------------------------------------------- heartbeat
    @property
    def custom_mode(self) -> int:
        """ArduCopter ``custom_mode``: the mode number."""
        return self.mode

    @property
    def base_mode(self) -> int:
        """CUSTOM_MODE_ENABLED | STABILIZE | MANUAL_INPUT, GUIDED in GUIDED, SAFETY_ARMED when armed."""
        mode = 1 | 16 | 64
        if self.mode == GUIDED:
            mode |= 8
        if self.armed:
            mode |= 128
        return mode

    def offboard_signal_ok(self, time_s: float) -> bool:
        """Whether attitude targets are younger than ``GUID_TIMEOUT``."""
        return time_s - self._setpoint_time_s < self.params["GUID_TIMEOUT"]

    # ------------------------------------------------------------------ inputs
    def on_attitude_target(self, time_s: float, type_mask: int, attitude: Quaternion, thrust: float) -> None:
        """SET_ATTITUDE_TARGET, ArduCopter's checks (attitude already FLU in ENU)."""
        if self.mode not in (GUIDED, GUIDED_NOGPS):
            self.setpoints_ignored += 1
            return
        w, x, y, z = attitude
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        rate_bits = type_mask & 7
        if type_mask & 64 or abs(norm - 1.0) > 1e-3 or rate_bits not in (0, 7) or type_mask & 128 or not math.isfinite(thrust):
            # Rejected: Guided re-initialises (level, zero climb).
            self.setpoints_ignored += 1
            self._setpoint = None
            self._setpoint_time_s = -math.inf
            return
        self.setpoints_received += 1
        self._setpoint = AttitudeSetpoint(attitude, min(max(thrust, -1.0), 1.0))
        self._setpoint_time_s = time_s
        self._guided_fresh = True

    def on_command(self, time_s: float, command: int, params: tuple[float, ...]) -> int:
        """A COMMAND_LONG; returns the MAV_RESULT (ArduPilot answers FAILED where PX4 says TEMPORARILY_REJECTED)."""
        if command == 400:
            return self._arm_disarm_ap(time_s, params)
        if command == 176:
            if not int(params[0]) & 1:
                return MAV_RESULT["UNSUPPORTED"]
            return self.set_mode_number(time_s, int(params[1]))
        if command == 22:
            if not self.armed or self.mode != GUIDED:
                self._say(4, "Takeoff: requires GUIDED mode and armed")
                return MAV_RESULT["FAILED"]
            alt = params[6]
            self._takeoff_alt_m = alt if math.isfinite(alt) and alt > 0 else 1.0
            self._event(time_s, f"takeoff to {self._takeoff_alt_m:g} m")
            return MAV_RESULT["ACCEPTED"]
        return MAV_RESULT["UNSUPPORTED"]

    def set_mode_number(self, time_s: float, mode: int) -> int:
        """Switch to ArduCopter mode ``mode`` (DO_SET_MODE or SET_MODE)."""
        if mode not in _MODES:
            return MAV_RESULT["UNSUPPORTED"]
        if self.config.deny_mode and mode in (GUIDED, GUIDED_NOGPS):
            self._say(3, f"Mode {_MODES[mode]} failed: {self.config.deny_mode}")
            self._event(time_s, f"mode {_MODES[mode]} rejected: {self.config.deny_mode}")
            return MAV_RESULT["FAILED"]
        self.mode = mode
        self._setpoint, self._setpoint_time_s, self._guided_fresh = None, -math.inf, False
        if mode != GUIDED:
            self._takeoff_alt_m = None
        self._event(time_s, f"mode {_MODES[mode]}")
        return MAV_RESULT["ACCEPTED"]

    def _arm_disarm_ap(self, time_s: float, params: tuple[float, ...]) -> int:
        arm, force = params[0], params[1] == _FORCE_MAGIC
        if arm == 1.0:
            if self.armed:
                return MAV_RESULT["ACCEPTED"]
            if (not self.armable(time_s) or self.config.deny_arming) and not force:
                reason = self.config.deny_arming or "EKF3 still initialising"
                self._say(3, f"PreArm: {reason}")
                self._event(time_s, f"arming denied: {reason}")
                return MAV_RESULT["FAILED"]
            return self._arm(time_s)
        if arm == 0.0:
            return self._disarm_command(time_s, force, refused=MAV_RESULT["FAILED"])
        return MAV_RESULT["DENIED"]

    # ----------------------------------------------------------------- control
    def _descending(self) -> bool:
        return self.mode == LAND

    def _check_gcs(self, time_s: float, state: RigidBodyState) -> None:
        """ArduCopter's ``failsafe_gcs_check``: the GCS failsafe's start and end."""
        action = int(self.params["FS_GCS_ENABLE"])
        if action == 0 or self._gcs_seen_s is None:
            return
        lost = time_s - self._gcs_seen_s > self.params["FS_GCS_TIMEOUT"]
        if not lost:
            if self._gcs_failsafe:
                self._gcs_failsafe = False
                self._say(6, "GCS Failsafe Cleared")
                self._event(time_s, "GCS failsafe cleared")
            return
        if self._gcs_failsafe:
            return
        self._gcs_failsafe = True
        if not self.armed:
            self._say(4, "GCS Failsafe")
            return
        if state.on_ground:
            self._say(4, "GCS Failsafe - Disarming")
            self._disarm(time_s, "failsafe: GCS lost on the ground, disarmed")
            return
        named = _GCS_FAILSAFE_ACTIONS.get(action, "RTL")
        self._say(4, "GCS Failsafe")
        self.failsafe = True  # MAV_STATE_CRITICAL until disarmed
        if self.mode != LAND:
            self.set_mode_number(time_s, LAND)
        self._event(time_s, f"failsafe: GCS lost for FS_GCS_TIMEOUT ({self.params['FS_GCS_TIMEOUT']:g} s), "
                            f"FS_GCS_ENABLE {action} ({named}): landing")

    def control(self, time_s: float, state: RigidBodyState) -> AttitudeSetpoint | None:
        """What the attitude loop holds now; ``None`` means motors off."""
        self._check_gcs(time_s, state)
        self._update_landed(time_s, state)
        if self.armed and self.mode == LAND and state.on_ground and self._has_flown:
            self._disarm(time_s, "disarmed: landed in LAND")
        if self.armed and not self._has_flown and time_s - self._armed_time_s >= self.params["DISARM_DELAY"] \
                and state.on_ground and not self._guided_climbing(time_s):
            self._disarm(time_s, "auto-disarm: DISARM_DELAY on the ground")
        if not self.armed:
            self._hold_attitude = state.attitude
            return None
        if self.mode == LAND:
            if state.on_ground:
                return AttitudeSetpoint(quaternion_from_euler(0.0, 0.0, self._hold_yaw_rad), 0.0)
            return self._vertical(state, -self.params["LAND_SPEED"] / 100.0)
        if self.mode == GUIDED and self._takeoff_alt_m is not None and self._setpoint is None:
            return self._hold_height(state, self._takeoff_alt_m)
        if self.mode in (GUIDED, GUIDED_NOGPS):
            if self._setpoint is not None and self.offboard_signal_ok(time_s):
                self._hold_attitude = state.attitude
                return self._spooled(time_s, self._guided(state, self._setpoint))
            if self._guided_fresh:
                self._guided_fresh = False
                self._event(time_s, "GUID_TIMEOUT: levelling and holding altitude (still armed)")
            if state.on_ground and not self._has_flown:
                return AttitudeSetpoint(quaternion_from_euler(0.0, 0.0, self._hold_yaw_rad), 0.0)
            return self._vertical(state, 0.0)
        return self._hold_altitude(state)

    def _spooled(self, time_s: float, sp: AttitudeSetpoint) -> AttitudeSetpoint:
        """``sp`` with its thrust cut to what motors still spooling up after arming give."""
        config = self.config
        since = time_s - self._armed_time_s - config.spool_delay_s
        if self._has_flown or since >= config.spool_time_s:
            return sp
        share = 0.0 if since <= 0.0 else since / config.spool_time_s
        return AttitudeSetpoint(sp.attitude, sp.thrust * share)

    def _guided_climbing(self, time_s: float) -> bool:
        sp = self._setpoint
        return sp is not None and self.offboard_signal_ok(time_s) and sp.thrust > 0.5

    def _guided(self, state: RigidBodyState, sp: AttitudeSetpoint) -> AttitudeSetpoint:
        if int(self.params["GUID_OPTIONS"]) & _THRUST_AS_THRUST:
            return AttitudeSetpoint(sp.attitude, max(sp.thrust, 0.0))
        t = min(max(sp.thrust, 0.0), 1.0)
        if t >= 0.5:
            climb = (t - 0.5) * 2.0 * self.params["WPNAV_SPEED_UP"] / 100.0
        else:
            climb = (t - 0.5) * 2.0 * self.params["WPNAV_SPEED_DN"] / 100.0
        if state.on_ground and climb <= 0.0:
            return AttitudeSetpoint(sp.attitude, 0.0)
        w, x, y, _ = sp.attitude
        cos_tilt = max(1.0 - 2.0 * (x * x + y * y), 0.5)
        accel = 3.0 * (climb - state.velocity_m_s[2])
        thrust_n = self._profile.mass_kg * (GRAVITY_M_S2 + accel) / cos_tilt
        del w
        return AttitudeSetpoint(sp.attitude, self._profile.normalized_thrust(thrust_n))
