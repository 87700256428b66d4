"""Position controllers: from a state estimate and a setpoint to an attitude command.

:class:`PDController` is the seed report's law, exactly:

* eq. (2)  ``a_c = a_des + k_d (v_des - v) + k_p (x_des - x)``, per axis;
* eq. (3)  ``F = m (g + a_c,z)`` in newtons (the report's ``/1000g`` converted
  to the KMel's grams; the mapping to normalized thrust is the vehicle
  profile's thrust curve, applied at the MAVLink boundary);
* eq. (7)  ``phi_des = (a_c,x sin(psi) - a_c,y cos(psi)) / g`` and
  ``theta_des = (a_c,x cos(psi) + a_c,y sin(psi)) / g`` with the *measured*
  yaw ``psi``;  the commanded yaw is the setpoint's ``psi_des``.

The small-angle law is kept exact so the seed's numbers can be reproduced; the
only additions are safety clamps (tilt, thrust), reported in the command so
the log shows when they bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight.estimation import EstimatedState
from flight.frames import Vector3
from flight.trajectory import Setpoint
from flight.vehicle import GRAVITY_M_S2

__all__ = ["SEED_HARDWARE_GAINS", "SEED_SIMULATION_GAINS", "AttitudeCommand", "Gains", "PDController"]


@dataclass(frozen=True, slots=True)
class Gains:
    """Per-axis (x, y, z) PD gains of eq. (2): ``kp`` in 1/s^2, ``kd`` in 1/s."""

    kp: Vector3
    kd: Vector3


SEED_HARDWARE_GAINS = Gains(kp=(11.0, 11.0, 11.0), kd=(6.0, 6.0, 6.0))
"""Table III, quadrotor row: the gains the seed flew the real vehicle with."""
SEED_SIMULATION_GAINS = Gains(kp=(22.0, 22.0, 200.0), kd=(10.0, 10.0, 50.0))
"""Table III, simulation row: found too stiff for the real vehicle."""


@dataclass(frozen=True, slots=True)
class AttitudeCommand:
    """Output of a position controller (ENU world, FLU body).

    Attributes
    ----------
    thrust_n:
        Collective thrust, N (after clamping to [0, max_thrust_n]).
    roll_rad, pitch_rad, yaw_rad:
        Desired attitude, Z-Y-X Euler angles in ENU/FLU, rad.
    saturated:
        Whether a tilt or thrust clamp changed the raw law's output.
    """

    thrust_n: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    saturated: bool = False


class PDController:
    """The seed's linearized PD position controller, eqs. (2), (3), (7).

    Parameters
    ----------
    gains:
        ``kp`` and ``kd`` per axis.
    mass_kg:
        The mass the controller *believes* (the seed had no scale).
    max_thrust_n:
        Upper thrust clamp, N.
    max_tilt_rad:
        Roll and pitch are each clamped to ``[-max_tilt_rad, max_tilt_rad]``.
    """

    def __init__(self, gains: Gains, *, mass_kg: float, max_thrust_n: float, max_tilt_rad: float) -> None:
        if mass_kg <= 0 or max_thrust_n <= 0 or not 0 < max_tilt_rad < math.pi / 2:
            raise ValueError("mass, max thrust must be positive and max tilt in (0, pi/2)")
        self.gains = gains
        self.mass_kg = mass_kg
        self.max_thrust_n = max_thrust_n
        self.max_tilt_rad = max_tilt_rad

    def commanded_acceleration(self, state: EstimatedState, reference: Setpoint) -> Vector3:
        """Eq. (2): commanded acceleration ``a_c`` in the ENU world, m/s^2."""
        kp, kd = self.gains.kp, self.gains.kd
        x, v = state.position_m, state.velocity_m_s
        xd, vd, ad = reference.position_m, reference.velocity_m_s, reference.acceleration_m_s2
        return (
            ad[0] + kd[0] * (vd[0] - v[0]) + kp[0] * (xd[0] - x[0]),
            ad[1] + kd[1] * (vd[1] - v[1]) + kp[1] * (xd[1] - x[1]),
            ad[2] + kd[2] * (vd[2] - v[2]) + kp[2] * (xd[2] - x[2]),
        )

    def update(self, state: EstimatedState, reference: Setpoint) -> AttitudeCommand:
        """One control step: eqs. (2), (3) and (7), then the safety clamps."""
        g = GRAVITY_M_S2
        acx, acy, acz = self.commanded_acceleration(state, reference)
        psi = state.yaw_rad
        s, c = math.sin(psi), math.cos(psi)
        thrust = self.mass_kg * (g + acz)
        roll = (acx * s - acy * c) / g
        pitch = (acx * c + acy * s) / g
        lim = self.max_tilt_rad
        clamped_roll = min(max(roll, -lim), lim)
        clamped_pitch = min(max(pitch, -lim), lim)
        clamped_thrust = min(max(thrust, 0.0), self.max_thrust_n)
        saturated = clamped_roll != roll or clamped_pitch != pitch or clamped_thrust != thrust
        return AttitudeCommand(clamped_thrust, clamped_roll, clamped_pitch, reference.yaw_rad, saturated)
