"""Autopilot profiles: what differs between flying PX4 and ArduPilot offboard.

Pure data and pure functions (no I/O).  :mod:`flight.offboard.machine` asks the
profile which mode to request, how to read the hover thrust, which telemetry
to ask for and what the thrust field of SET_ATTITUDE_TARGET means.

PX4 (HEARTBEAT.autopilot 12; ``shared/mavlink-facts.md`` section 2):

* OFFBOARD is ``MAV_CMD_DO_SET_MODE(1, 6, 0)``; setpoints must stream at
  >= 2 Hz before the switch and keep streaming (``COM_OF_LOSS_T``);
* thrust is normalized collective thrust; the hover value is the vehicle's
  ``MPC_THR_HOVER`` where set, else the airframe profile's;
* on loss of pose the offboard side asks for AUTO.LAND ``(1, 4, 6)``.

ArduCopter (HEARTBEAT.autopilot 3; sections 1 and 8):

* GUIDED_NOGPS is ``MAV_CMD_DO_SET_MODE(1, 20)``; attitude targets need a
  unit quaternion and must not set THROTTLE_IGNORE;
* thrust is a *climb rate* (0.5 holds altitude) unless ``GUID_OPTIONS`` bit 3
  (value 8) is set, when it is thrust; the stack sets and verifies that bit
  through the parameter protocol (``thrust``) or maps to the climb-rate
  meaning on purpose (``climb_rate``); hover thrust from ``MOT_THST_HOVER``;
* after ``GUID_TIMEOUT`` without setpoints it only levels and holds, still
  armed, so the offboard side owns loss-of-pose (switch to LAND, mode 9);
* it streams almost nothing unless asked; it never sends ODOMETRY.
"""

from __future__ import annotations

from dataclasses import dataclass

from flight.errors import ConfigError

__all__ = [
    "ARDUPILOT",
    "AUTOPILOT_NAMES",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_AUTOPILOT_PX4",
    "PX4",
    "AutopilotProfile",
    "climb_rate_thrust",
    "resolve_profile",
]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
GUID_OPTIONS_THRUST_AS_THRUST = 8

# Telemetry ids the offboard side asks for (MAV_CMD_SET_MESSAGE_INTERVAL).
MSG_SYS_STATUS, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED, MSG_EXTENDED_SYS_STATE = 1, 31, 32, 245
MESSAGE_NAMES = {1: "SYS_STATUS", 31: "ATTITUDE_QUATERNION", 32: "LOCAL_POSITION_NED", 245: "EXTENDED_SYS_STATE",
                 331: "ODOMETRY", 147: "BATTERY_STATUS"}


@dataclass(frozen=True, slots=True)
class AutopilotProfile:
    """How to fly one autopilot family offboard.

    Attributes
    ----------
    name:
        ``"px4"`` or ``"ardupilot"``.
    mav_autopilot:
        HEARTBEAT.autopilot of the family (MAV_AUTOPILOT).
    offboard_mode, land_mode:
        DO_SET_MODE params (base_mode, custom main mode, sub-mode).
    offboard_mode_name, land_mode_name:
        The modes in words.
    hover_thrust_param:
        Parameter holding the vehicle's hover thrust (0..1).
    setpoint_timeout_param:
        Parameter of the autopilot's setpoint-loss timeout, s.
    forward_message:
        How mocap poses are forwarded to the estimator (``"ODOMETRY"`` or
        ``"VISION_POSITION_ESTIMATE"``).
    """

    name: str
    mav_autopilot: int
    offboard_mode: tuple[float, float, float]
    offboard_mode_name: str
    land_mode: tuple[float, float, float]
    land_mode_name: str
    hover_thrust_param: str
    setpoint_timeout_param: str
    forward_message: str

    def in_offboard(self, custom_mode: int) -> bool:
        """Whether a HEARTBEAT ``custom_mode`` is this profile's offboard mode."""
        if self.name == "px4":
            return (custom_mode >> 16) & 0xFF == int(self.offboard_mode[1])
        return custom_mode == int(self.offboard_mode[1])


PX4 = AutopilotProfile(
    name="px4", mav_autopilot=MAV_AUTOPILOT_PX4,
    offboard_mode=(1.0, 6.0, 0.0), offboard_mode_name="OFFBOARD",
    land_mode=(1.0, 4.0, 6.0), land_mode_name="AUTO.LAND",
    hover_thrust_param="MPC_THR_HOVER", setpoint_timeout_param="COM_OF_LOSS_T",
    forward_message="ODOMETRY",
)
ARDUPILOT = AutopilotProfile(
    name="ardupilot", mav_autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    offboard_mode=(1.0, 20.0, 0.0), offboard_mode_name="GUIDED_NOGPS",
    land_mode=(1.0, 9.0, 0.0), land_mode_name="LAND",
    hover_thrust_param="MOT_THST_HOVER", setpoint_timeout_param="GUID_TIMEOUT",
    forward_message="VISION_POSITION_ESTIMATE",
)
AUTOPILOT_NAMES = ("auto", "px4", "ardupilot")
_BY_ID = {MAV_AUTOPILOT_PX4: PX4, MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}
_ID_NAMES = {0: "GENERIC", 3: "ArduPilot", 12: "PX4"}


def resolve_profile(requested: str, heartbeat_autopilot: int) -> AutopilotProfile:
    """The profile for ``--autopilot requested`` given what the vehicle's HEARTBEAT says.

    Raises
    ------
    ConfigError
        ``auto`` met an autopilot that is neither PX4 nor ArduPilot, or the
        requested family contradicts the HEARTBEAT.
    """
    seen = _BY_ID.get(heartbeat_autopilot)
    said = f"{_ID_NAMES.get(heartbeat_autopilot, 'unknown')} (HEARTBEAT.autopilot {heartbeat_autopilot})"
    if requested == "auto":
        if seen is None:
            raise ConfigError("--autopilot", "autopilot", f"the vehicle reports {said}, neither PX4 (12) nor ArduPilot (3)",
                              "pass --autopilot px4 or --autopilot ardupilot if it speaks one of their dialects")
        return seen
    wanted = {"px4": PX4, "ardupilot": ARDUPILOT}.get(requested)
    if wanted is None:
        raise ConfigError("--autopilot", "autopilot", f"unknown autopilot '{requested}'", "use auto, px4 or ardupilot")
    if seen is not None and seen is not wanted:
        raise ConfigError("--autopilot", "autopilot", f"--autopilot {requested} was given but the vehicle reports {said}",
                          f"pass --autopilot {seen.name} or --autopilot auto")
    return wanted


def climb_rate_thrust(climb_m_s: float, speed_up_m_s: float, speed_down_m_s: float) -> float:
    """ArduCopter's climb-rate "thrust" (GUID_OPTIONS bit 3 clear) for a wanted climb rate.

    0.5 holds altitude; 1.0 climbs at ``speed_up_m_s`` (WPNAV_SPEED_UP),
    0.0 descends at ``speed_down_m_s`` (WPNAV_SPEED_DN); linear in between,
    clamped to 0..1 (the inverse of ArduPilot's GCS_MAVLink_Copter mapping).
    """
    if climb_m_s >= 0.0:
        t = 0.5 + climb_m_s / (2.0 * speed_up_m_s)
    else:
        t = 0.5 + climb_m_s / (2.0 * speed_down_m_s)
    return min(max(t, 0.0), 1.0)
