"""What the vehicle says, as the flight reads it: one frozen dataclass per kind of message (ENU, SI).

:class:`~flight.mavlink.link.MavlinkLink` makes them from MAVLink messages; above it nothing
else of MAVLink is seen.  Also the MAV_CMD numbers the flight sends.
"""

from __future__ import annotations

from dataclasses import dataclass

from flight.frames import (
    Quaternion,
    Vector3,
)

__all__ = ["MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_DO_SET_MODE", "MAV_CMD_REQUEST_MESSAGE", "MAV_CMD_SET_MESSAGE_INTERVAL", "AttitudeReport", "CommandAck", "Event", "Heartbeat", "LandedState", "LocalPosition", "MocapPose", "ParamValue", "StatusText", "SysStatus", "TickRequest"]

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT of the vehicle's autopilot."""

    system_id: int
    component_id: int
    vehicle_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        """MAV_MODE_FLAG_SAFETY_ARMED (128) is set."""
        return bool(self.base_mode & 128)

    @property
    def px4_main_mode(self) -> int:
        """PX4 main mode from ``custom_mode`` (6 = OFFBOARD)."""
        return (self.custom_mode >> 16) & 0xFF

    @property
    def px4_sub_mode(self) -> int:
        """PX4 sub-mode from ``custom_mode`` (AUTO: 6 = LAND)."""
        return (self.custom_mode >> 24) & 0xFF


@dataclass(frozen=True, slots=True)
class MocapPose:
    """ATT_POS_MOCAP, converted to ENU/FLU.  ``capture_time_s`` is on the sender's clock."""

    capture_time_s: float
    position_m: Vector3
    attitude: Quaternion


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK: ``command`` (MAV_CMD) answered with ``result`` (MAV_RESULT)."""

    command: int
    result: int


@dataclass(frozen=True, slots=True)
class TickRequest:
    """A TIMESYNC request (tc1 = 0) from the vehicle.

    From a lockstep emulator this is the clock edge: simulated time
    ``time_ns`` has been reached and the emulator waits for the reply.
    """

    time_ns: int


@dataclass(frozen=True, slots=True)
class LandedState:
    """EXTENDED_SYS_STATE.landed_state: 1 on ground, 2 in air, 3 taking off, 4 landing."""

    state: int


@dataclass(frozen=True, slots=True)
class SysStatus:
    """SYS_STATUS health and battery (voltage in V, remaining in %, -1 if unknown).

    ``sensors_present`` and ``sensors_health`` are MAV_SYS_STATUS_SENSOR
    bitmasks; bit 28 (268435456, PREARM_CHECK) healthy means "armable".
    """

    sensors_health: int
    battery_voltage_v: float
    battery_remaining_pct: int
    sensors_present: int = 0

    @property
    def reports_prearm(self) -> bool:
        """The autopilot reports its pre-arm checks (PX4 and ArduPilot do)."""
        return bool(self.sensors_present & _PREARM_CHECK)

    @property
    def armable(self) -> bool:
        """Pre-arm checks pass (True too if the autopilot does not report them)."""
        return not self.reports_prearm or bool(self.sensors_health & _PREARM_CHECK)


_PREARM_CHECK = 268435456


@dataclass(frozen=True, slots=True)
class ParamValue:
    """PARAM_VALUE: one parameter of the autopilot (``value`` as the float on the wire)."""

    name: str
    value: float
    param_type: int


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED, converted to ENU."""

    time_s: float
    position_m: Vector3
    velocity_m_s: Vector3


@dataclass(frozen=True, slots=True)
class AttitudeReport:
    """ATTITUDE_QUATERNION, converted to FLU body in ENU."""

    time_s: float
    attitude: Quaternion


@dataclass(frozen=True, slots=True)
class StatusText:
    """STATUSTEXT from the vehicle."""

    severity: int
    text: str


Event = (Heartbeat | MocapPose | CommandAck | TickRequest | LandedState | SysStatus | LocalPosition | AttitudeReport
         | StatusText | ParamValue)
