"""The emulated vehicle's true state and the setpoint its onboard attitude loop holds.

Plain frozen values, shared by the physics (:mod:`sim_vehicle.dynamics`), the
autopilots, the mocap model and the fault schedule.  Frames and units: world ENU
(z up), body FLU, SI units, quaternions ``(w, x, y, z)`` rotating body vectors into
the world.
"""

from __future__ import annotations

from dataclasses import dataclass

from flight.frames import Quaternion, Vector3

__all__ = ["AttitudeSetpoint", "RigidBodyState"]


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """What the autopilot's onboard attitude loop is asked to hold.

    Attributes
    ----------
    attitude:
        Desired attitude, body FLU -> world ENU, ``(w, x, y, z)``.  Need not be of unit
        norm (it is normalized); must not be zero.
    thrust:
        Normalized collective thrust 0..1, mapped to newtons by the profile's thrust
        curve (``VehicleProfile.thrust_n``); values outside are clipped.
    yaw_rate_rad_s:
        Optional yaw-rate feed-forward about world +z, rad/s, added to the rate
        setpoint (PX4 ``yaw_sp_move_rate``).  The attitude's yaw is still held, so a
        caller that wants a rate-only yaw should also advance the setpoint's yaw.
    body_rate_rad_s:
        Optional body-rate feed-forward, body FLU, rad/s, added to the rate setpoint: the
        rate at which the attitude asked for is itself turning (ArduCopter's shaped
        target, :mod:`sim_vehicle.shaping`).
    """

    attitude: Quaternion
    thrust: float
    yaw_rate_rad_s: float | None = None
    body_rate_rad_s: Vector3 | None = None


@dataclass(frozen=True, slots=True)
class RigidBodyState:
    """The emulated vehicle's true state.

    Attributes
    ----------
    position_m:
        Position of the centre of mass, world ENU, m.
    velocity_m_s:
        Velocity, world ENU, m/s.
    attitude:
        Body FLU -> world ENU, unit quaternion ``(w, x, y, z)``.
    angular_velocity_rad_s:
        Body rates, body FLU, rad/s.
    rotor_thrust_n:
        Thrust of each rotor, N, in the order of :mod:`sim_vehicle.motors`
        (front-right, rear-left, front-left, rear-right).
    on_ground:
        Resting on the floor (``z = 0``), held by it.
    """

    position_m: Vector3
    velocity_m_s: Vector3
    attitude: Quaternion
    angular_velocity_rad_s: Vector3
    rotor_thrust_n: tuple[float, float, float, float]
    on_ground: bool

    @property
    def total_thrust_n(self) -> float:
        """Sum of the rotor thrusts, N."""
        f = self.rotor_thrust_n
        return f[0] + f[1] + f[2] + f[3]
