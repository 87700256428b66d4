"""The emulator's autopilot: PX4's offboard conventions as a pure state machine.

No sockets and no clock: the server (:mod:`sim_vehicle.server`) feeds it
commands and setpoints with their simulated arrival time and asks it, every
tick, what the onboard attitude loop should hold.

Behaviour copied from PX4 (see ``shared/mavlink-facts.md`` sections 1-2):

* modes by ``custom_mode = main << 16 | sub << 24``; boots in POSCTL (main 3);
* OFFBOARD (main 6) is entered only while attitude setpoints are streaming
  (the last one younger than ``offboard_loss_timeout_s``) and answered
  TEMPORARILY_REJECTED otherwise; the same rule holds for arming in OFFBOARD;
* SET_ATTITUDE_TARGET is honoured by ``type_mask``: bit 128 clear selects the
  attitude path; bit 64 (THROTTLE_IGNORE) set makes it no proof of life;
  only the OFFBOARD mode lets it reach the attitude loop;
* setpoint loss in OFFBOARD for ``offboard_loss_timeout_s`` (PX4's
  ``COM_OF_LOSS_T``) starts the failsafe: level attitude, hold yaw, descend at
  ``failsafe_descent_m_s``, land, disarm;
* AUTO.LAND (main 4, sub 6) does the same descent on request;
* disarm in the air is refused unless forced (param2 = 21196); a landed vehicle
  disarms itself after ``auto_disarm_s`` (PX4's ``COM_DISARM_LAND``);
* MAV_CMD_NAV_TAKEOFF (22) while armed climbs to param7 (or
  ``MIS_TAKEOFF_ALT``) in AUTO.TAKEOFF, then holds in AUTO.LOITER;
* parameters (``params``) answer the parameter protocol; ``COM_OF_LOSS_T``
  and ``MPC_THR_HOVER`` are live;
* ``deny_arming`` / ``deny_mode`` make arming / OFFBOARD fail with a
  STATUSTEXT reason, as a failing pre-arm check does (fault injection).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight.frames import Quaternion, euler_from_quaternion, quaternion_from_euler
from flight.vehicle import GRAVITY_M_S2, VehicleProfile
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

__all__ = ["MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "MAV_RESULT", "AutopilotConfig", "Px4Autopilot"]

MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9

MAV_RESULT = {"ACCEPTED": 0, "TEMPORARILY_REJECTED": 1, "DENIED": 2, "UNSUPPORTED": 3, "FAILED": 4}

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_LAND = 2, 3, 6
_FORCE_MAGIC = 21196
_HOLD_MODES = {MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_STABILIZED, MAIN_ACRO}

LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """PX4 parameters the emulator honours.

    Attributes
    ----------
    offboard_loss_timeout_s:
        ``COM_OF_LOSS_T``: setpoint age that ends OFFBOARD, s.
    failsafe_descent_m_s:
        Descent speed of the failsafe and of AUTO.LAND, m/s.
    auto_disarm_s:
        ``COM_DISARM_LAND``: time on the ground after a flight before disarming, s.
    preflight_disarm_s:
        ``COM_DISARM_PRFLT``: armed on the ground without taking off, s.
    """

    offboard_loss_timeout_s: float = 1.0
    failsafe_descent_m_s: float = 0.5
    auto_disarm_s: float = 2.0
    preflight_disarm_s: float = 10.0
    hover_thrust: float = 0.5
    deny_arming: str = ""
    deny_mode: str = ""
    estimator_ready_s: float = 0.0
    params: tuple[tuple[str, float], ...] = ()
    spool_delay_s: float = 0.0
    """ArduPilot flavour: after arming, the motors give no lift for this long, then spool up
    over ``spool_time_s`` (ArduCopter SITL lifts off 2.7 s after its arm command)."""
    spool_time_s: float = 0.0


class Px4Autopilot:
    """Modes, arming, setpoint handling and failsafes of a PX4 multicopter (mutable)."""

    mav_autopilot = 12
    name = "px4"

    def __init__(self, profile: VehicleProfile, config: AutopilotConfig | None = None) -> None:
        self._profile = profile
        self.config = config or AutopilotConfig()
        self.params: dict[str, float] = {}
        self.param_types: dict[str, int] = {}
        self._init_params()
        for name, value in self.config.params:
            if name not in self.params:
                raise ValueError(f"unknown parameter {name} (known: {', '.join(sorted(self.params))})")
            self.params[name] = value
        self.statustexts: list[tuple[int, str]] = []
        self._takeoff_alt_m: float | None = None
        self.armed = False
        self.main_mode = MAIN_POSCTL
        self.sub_mode = 0
        self.failsafe = False
        self.landed_state = LANDED_ON_GROUND
        self._setpoint: AttitudeSetpoint | None = None
        self._setpoint_time_s = -math.inf
        self._armed_time_s = 0.0
        self._ground_since_s: float | None = None
        self._has_flown = False
        # The attitude whose yaw is held when the autopilot flies by itself (the yaw is
        # worked out only when needed, not on every tick that tracks it).
        self._hold_attitude: Quaternion = (1.0, 0.0, 0.0, 0.0)
        self.events: list[tuple[float, str]] = []
        self.setpoints_received = 0
        self.setpoints_ignored = 0

    def _init_params(self) -> None:
        c = self.config
        for name, value, kind in (
            ("COM_OF_LOSS_T", c.offboard_loss_timeout_s, MAV_PARAM_TYPE_REAL32),
            ("MPC_THR_HOVER", c.hover_thrust, MAV_PARAM_TYPE_REAL32),
            ("COM_DISARM_LAND", c.auto_disarm_s, MAV_PARAM_TYPE_REAL32),
            ("COM_DISARM_PRFLT", c.preflight_disarm_s, MAV_PARAM_TYPE_REAL32),
            ("MIS_TAKEOFF_ALT", 2.5, MAV_PARAM_TYPE_REAL32),
            ("MAV_FWDEXTSP", 1, MAV_PARAM_TYPE_INT32),
        ):
            self.params[name] = float(value)
            self.param_types[name] = kind

    def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET: store a known parameter (ints as their float value); False if unknown."""
        if name not in self.params:
            return False
        self.params[name] = float(int(value)) if self.param_types[name] == MAV_PARAM_TYPE_INT32 else float(value)
        return True

    @property
    def _loss_timeout_s(self) -> float:
        return self.params["COM_OF_LOSS_T"]

    def armable(self, time_s: float) -> bool:
        """Pre-arm checks pass (the estimator has converged), as SYS_STATUS reports them.

        An injected ``deny_arming`` is a check only the arm command runs (as a
        real autopilot has): SYS_STATUS still says armable.
        """
        return time_s >= self.config.estimator_ready_s

    def _say(self, severity: int, text: str) -> None:
        self.statustexts.append((severity, text))

    # --------------------------------------------------------------- heartbeat
    @property
    def custom_mode(self) -> int:
        """PX4 ``custom_mode`` of the HEARTBEAT."""
        return (self.main_mode << 16) | (self.sub_mode << 24)

    @property
    def base_mode(self) -> int:
        """HEARTBEAT ``base_mode``: custom-mode enabled, armed, and the control flags of the mode."""
        mode = 1 | 16  # CUSTOM_MODE_ENABLED | STABILIZE_ENABLED
        if self.main_mode in (MAIN_AUTO, MAIN_OFFBOARD):
            mode |= 4 | 8  # GUIDED | AUTO
        if self.armed:
            mode |= 128
        return mode

    @property
    def system_status(self) -> int:
        """MAV_STATE: 3 STANDBY, 4 ACTIVE, 5 CRITICAL (armed in failsafe)."""
        if not self.armed:
            return 3
        return 5 if self.failsafe else 4

    @property
    def _hold_yaw_rad(self) -> float:
        """Yaw to hold, rad (ENU): that of the attitude at the last tick that tracked it."""
        return euler_from_quaternion(self._hold_attitude)[2]

    def offboard_signal_ok(self, time_s: float) -> bool:
        """Whether the attitude-setpoint stream is alive (PX4's offboardCheck)."""
        return time_s - self._setpoint_time_s < self._loss_timeout_s

    def _event(self, time_s: float, text: str) -> None:
        self.events.append((time_s, text))

    # ------------------------------------------------------------------ inputs
    def on_attitude_target(self, time_s: float, type_mask: int, attitude: Quaternion, thrust: float) -> None:
        """A SET_ATTITUDE_TARGET arrived (attitude already converted to FLU in ENU)."""
        if type_mask & 192:  # ATTITUDE_IGNORE 128, THROTTLE_IGNORE 64
            # Rate-only or thrust-less setpoints: not modelled; since PX4 PR 27627 a
            # thrust-less setpoint is no proof of life either.
            self.setpoints_ignored += 1
            return
        w, x, y, z = attitude
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not math.isfinite(norm) or norm < 1e-6 or not math.isfinite(thrust):
            self.setpoints_ignored += 1
            return
        self.setpoints_received += 1
        self._setpoint = AttitudeSetpoint(attitude, min(max(thrust, 0.0), 1.0))
        self._setpoint_time_s = time_s

    def on_command(self, time_s: float, command: int, params: tuple[float, ...]) -> int:
        """A COMMAND_LONG arrived; returns the MAV_RESULT to acknowledge with."""
        if command == 400:  # MAV_CMD_COMPONENT_ARM_DISARM
            return self._arm_disarm(time_s, params)
        if command == 176:  # MAV_CMD_DO_SET_MODE
            return self._set_mode(time_s, params)
        if command == 22:  # MAV_CMD_NAV_TAKEOFF
            return self._nav_takeoff(time_s, params)
        if command in (511, 512, 520):  # rates and requested messages: the server acts on them
            return MAV_RESULT["ACCEPTED"]
        return MAV_RESULT["UNSUPPORTED"]

    def _nav_takeoff(self, time_s: float, params: tuple[float, ...]) -> int:
        if not self.armed:
            self._say(4, "Takeoff denied: disarmed")
            return MAV_RESULT["TEMPORARILY_REJECTED"]
        alt = params[6]
        self._takeoff_alt_m = alt if math.isfinite(alt) and alt > 0 else self.params["MIS_TAKEOFF_ALT"]
        self.main_mode, self.sub_mode = MAIN_AUTO, SUB_AUTO_TAKEOFF
        self._event(time_s, f"takeoff to {self._takeoff_alt_m:g} m")
        return MAV_RESULT["ACCEPTED"]

    def _arm_disarm(self, time_s: float, params: tuple[float, ...]) -> int:
        arm, force = params[0], params[1] == _FORCE_MAGIC
        if arm == 1.0:
            if self.armed:
                return MAV_RESULT["ACCEPTED"]
            if not self.armable(time_s) or self.config.deny_arming:
                reason = self.config.deny_arming or "estimator not ready"
                self._event(time_s, f"arming denied: {reason}")
                self._say(3, f"Arming denied: {reason}")
                return MAV_RESULT["TEMPORARILY_REJECTED"]
            if self.main_mode == MAIN_OFFBOARD and not self.offboard_signal_ok(time_s):
                self._event(time_s, "arming denied: no offboard signal")
                self._say(3, "Arming denied: no offboard signal")
                return MAV_RESULT["TEMPORARILY_REJECTED"]
            return self._arm(time_s)
        if arm == 0.0:
            return self._disarm_command(time_s, force, refused=MAV_RESULT["TEMPORARILY_REJECTED"])
        return MAV_RESULT["DENIED"]

    def _arm(self, time_s: float) -> int:
        """Arm now (every check has passed); returns ACCEPTED."""
        self.armed, self.failsafe = True, False
        self._armed_time_s = time_s
        self._has_flown = False
        self._ground_since_s = None
        self._event(time_s, "armed")
        return MAV_RESULT["ACCEPTED"]

    def _disarm_command(self, time_s: float, force: bool, *, refused: int) -> int:
        """A disarm request: refused in the air unless forced (``refused`` is the autopilot's result)."""
        if not self.armed:
            return MAV_RESULT["ACCEPTED"]
        if self.landed_state != LANDED_ON_GROUND and not force:
            self._event(time_s, "disarm denied: not landed")
            return refused
        self._disarm(time_s, "disarmed by command")
        return MAV_RESULT["ACCEPTED"]

    def _set_mode(self, time_s: float, params: tuple[float, ...]) -> int:
        base, main, sub = int(params[0]), int(params[1]), int(params[2])
        if not base & 1:
            return MAV_RESULT["UNSUPPORTED"]
        if main == MAIN_OFFBOARD:
            if self.config.deny_mode:
                self._event(time_s, f"OFFBOARD rejected: {self.config.deny_mode}")
                self._say(3, f"Offboard unavailable: {self.config.deny_mode}")
                return MAV_RESULT["TEMPORARILY_REJECTED"]
            if not self.offboard_signal_ok(time_s):
                self._event(time_s, "OFFBOARD rejected: no setpoint stream")
                return MAV_RESULT["TEMPORARILY_REJECTED"]
            self.main_mode, self.sub_mode, self.failsafe = MAIN_OFFBOARD, 0, False
        elif main == MAIN_AUTO and sub in (SUB_AUTO_LAND, SUB_AUTO_LOITER):
            self.main_mode, self.sub_mode = MAIN_AUTO, sub
        elif main in _HOLD_MODES:
            self.main_mode, self.sub_mode = main, 0
        else:
            return MAV_RESULT["UNSUPPORTED"]
        self._event(time_s, f"mode {main}.{self.sub_mode}")
        return MAV_RESULT["ACCEPTED"]

    def _disarm(self, time_s: float, why: str) -> None:
        self.armed = False
        self.failsafe = False
        self._event(time_s, why)

    # ----------------------------------------------------------------- control
    def control(self, time_s: float, state: RigidBodyState) -> AttitudeSetpoint | None:
        """What the onboard attitude loop holds now; ``None`` means motors off."""
        self._update_landed(time_s, state)
        if not self.armed:
            self._hold_attitude = state.attitude
            return None
        if self.main_mode == MAIN_OFFBOARD and not self.failsafe:
            if self.offboard_signal_ok(time_s) and self._setpoint is not None:
                self._hold_attitude = state.attitude
                return self._setpoint
            self.failsafe = True
            self._event(time_s, "failsafe: offboard setpoints lost, descending to land")
        if self.failsafe or (self.main_mode == MAIN_AUTO and self.sub_mode == SUB_AUTO_LAND):
            return self._descend(state)
        if self.main_mode == MAIN_AUTO and self.sub_mode in (SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER) and self._takeoff_alt_m is not None:
            if self.sub_mode == SUB_AUTO_TAKEOFF and state.position_m[2] >= self._takeoff_alt_m - 0.1:
                self.sub_mode = SUB_AUTO_LOITER
            return self._hold_height(state, self._takeoff_alt_m)
        return self._hold_altitude(state)

    def _hold_height(self, state: RigidBodyState, height_m: float) -> AttitudeSetpoint:
        self._has_flown = self._has_flown or state.position_m[2] > 0.05
        climb = min(max(1.0 * (height_m - state.position_m[2]), -1.0), 1.0)
        return self._vertical(state, climb)

    def _vertical(self, state: RigidBodyState, climb_m_s: float) -> AttitudeSetpoint:
        # Level attitude at the held yaw; thrust from a velocity loop on the true state
        # (the real autopilot uses its own estimator, which the emulator has no need of).
        accel = 3.0 * (climb_m_s - state.velocity_m_s[2])
        thrust_n = self._profile.mass_kg * (GRAVITY_M_S2 + accel)
        level = quaternion_from_euler(0.0, 0.0, self._hold_yaw_rad)
        return AttitudeSetpoint(level, self._profile.normalized_thrust(thrust_n))

    def _descend(self, state: RigidBodyState) -> AttitudeSetpoint:
        if state.on_ground:
            return AttitudeSetpoint(quaternion_from_euler(0.0, 0.0, self._hold_yaw_rad), 0.0)
        return self._vertical(state, -self.config.failsafe_descent_m_s)

    def _hold_altitude(self, state: RigidBodyState) -> AttitudeSetpoint:
        if state.on_ground and not self._has_flown:
            return AttitudeSetpoint(quaternion_from_euler(0.0, 0.0, self._hold_yaw_rad), 0.0)
        return self._vertical(state, 0.0)

    def _descending(self) -> bool:
        return self.failsafe or (self.main_mode == MAIN_AUTO and self.sub_mode == SUB_AUTO_LAND)

    def _update_landed(self, time_s: float, state: RigidBodyState) -> None:
        descending = self._descending()
        if state.on_ground:
            self.landed_state = LANDED_ON_GROUND
            if self._ground_since_s is None:
                self._ground_since_s = time_s
        else:
            self._ground_since_s = None
            self._has_flown = self._has_flown or (self.armed and state.position_m[2] > 0.05)
            self.landed_state = LANDED_LANDING if descending else LANDED_IN_AIR
        if self.armed and self._ground_since_s is not None:
            on_ground_s = time_s - self._ground_since_s
            if self._has_flown and on_ground_s >= self.config.auto_disarm_s:
                self._disarm(time_s, "auto-disarm: landed")
                if self.main_mode == MAIN_OFFBOARD or descending:
                    self.failsafe = False
            elif not self._has_flown and time_s - self._armed_time_s >= self.config.preflight_disarm_s:
                self._disarm(time_s, "auto-disarm: no takeoff after arming")
