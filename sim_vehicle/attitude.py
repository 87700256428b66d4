"""The emulated autopilot's onboard attitude controller (PX4 mc_att_control + mc_rate_control).

Cascade, run at the physics rate with the command held over each step:

1. attitude loop: PX4's tilt-priority target ``q_t`` (the setpoint's thrust axis in
   full, only ``yaw_weight`` of its yaw), quaternion error ``q_e = conj(q) * q_t``
   (body frame), rate setpoint ``w_sp = 2 K_a sign(q_e.w) vec(q_e)`` (yaw gain divided
   by ``yaw_weight``) plus an optional yaw-rate feed-forward and an optional body-rate
   feed-forward (ArduCopter's shaped target rate, :mod:`sim_vehicle.shaping`), clipped
   per axis to the maximum rates (PX4 ``MC_*RATE_MAX``);
2. rate loop: angular acceleration ``K_r (w_sp - w) - K_d dw/dt``, times the inertia,
   gives the body torque the mixer (:mod:`sim_vehicle.motors`) is asked for.

The derivative ``dw/dt`` is the vehicle's true angular acceleration, computed from
the state (rotor thrusts are part of it), so the loop needs no memory and the
emulator stays a pure function of its state.

Tuning (:meth:`AttitudeGains.for_profile`): per axis, the linearised loop with the
rotor lag ``tau_m`` has the characteristic polynomial
``tau_m s^3 + (1 + K_d) s^2 + K_r s + K_r K_a``.  The gains place its three poles
together at ``-a`` (critically damped, no overshoot), with ``a`` chosen so the step
response reaches 63 % at the profile's ``attitude_time_constant_s`` (``a = 3.27 / T``
for a triple pole).  When the rotors are so fast that this needs ``K_d < 0``, ``K_d``
is set to 0 and the poles become ``-a, -a, -c`` with ``c = 1/tau_m - 2a > a``.  Yaw has
far less torque authority, so it is tuned for a time constant ``yaw_time_factor``
times slower (PX4's yaw gains are likewise about a third of roll/pitch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from flight.frames import Vector3
from flight.vehicle import VehicleProfile

__all__ = [
    "TRIPLE_POLE_RISE",
    "AttitudeGains",
    "axis_gains",
    "rate_setpoint",
    "torque_command",
]

TRIPLE_POLE_RISE = 3.2745
"""``a t`` at which the step response of ``a^3 / (s + a)^3`` reaches ``1 - 1/e``."""

_DEFAULT_MAX_RATE_RAD_S = (math.radians(220.0), math.radians(220.0), math.radians(200.0))


def axis_gains(time_constant_s: float, motor_time_constant_s: float) -> tuple[float, float, float]:
    """Gains ``(K_a, K_r, K_d)`` of one axis (1/s, 1/s, dimensionless).

    The closed loop from angle setpoint to angle then rises to 63 % in about
    ``time_constant_s`` with no overshoot (see the module docstring).

    Raises
    ------
    ValueError
        A time constant is not positive.
    """
    if not time_constant_s > 0 or not motor_time_constant_s > 0:
        raise ValueError(
            f"time constants must be > 0, got {time_constant_s} s and {motor_time_constant_s} s"
        )
    tau = motor_time_constant_s
    a = TRIPLE_POLE_RISE / time_constant_s
    if 3.0 * a * tau >= 1.0:
        # (s + a)^3 = s^3 + 3a s^2 + 3a^2 s + a^3, matched against the loop's polynomial / tau.
        return a / 3.0, 3.0 * a * a * tau, 3.0 * a * tau - 1.0
    # Fast rotors: no derivative needed; poles -a, -a, -c with 2a + c = 1/tau.
    c = 1.0 / tau - 2.0 * a
    k_r = tau * (a * a + 2.0 * a * c)
    return tau * a * a * c / k_r, k_r, 0.0


@dataclass(frozen=True, slots=True)
class AttitudeGains:
    """Gains of the onboard attitude controller, per body axis (x roll, y pitch, z yaw; FLU).

    Attributes
    ----------
    attitude_p_1_s:
        Rate setpoint per radian of attitude error, 1/s (PX4 ``MC_ROLL_P`` ...).
    rate_p_1_s:
        Commanded angular acceleration per rad/s of rate error, 1/s.
    rate_d:
        Commanded angular acceleration per unit of measured angular acceleration
        (dimensionless; subtracted).
    max_rate_rad_s:
        Largest rate setpoint, rad/s (PX4 ``MC_ROLLRATE_MAX`` ... defaults).
    yaw_weight:
        Share of a yaw error corrected together with the tilt, ``(0, 1]`` (PX4
        ``MC_YAW_WEIGHT``); the rest waits until the tilt is right.
    """

    attitude_p_1_s: Vector3
    rate_p_1_s: Vector3
    rate_d: Vector3
    max_rate_rad_s: Vector3 = _DEFAULT_MAX_RATE_RAD_S
    yaw_weight: float = 0.4

    def __post_init__(self) -> None:
        if not 0.0 < self.yaw_weight <= 1.0:
            raise ValueError(f"yaw_weight must be in (0, 1], got {self.yaw_weight}")

    @classmethod
    def for_profile(cls, profile: VehicleProfile, *, yaw_time_factor: float = 3.0) -> AttitudeGains:
        """Gains that give roll/pitch the profile's ``attitude_time_constant_s`` and yaw
        ``yaw_time_factor`` times that, given its ``motor_time_constant_s``."""
        if not yaw_time_factor > 0:
            raise ValueError(f"yaw_time_factor must be > 0, got {yaw_time_factor}")
        t = profile.attitude_time_constant_s
        rp = axis_gains(t, profile.motor_time_constant_s)
        yaw = axis_gains(t * yaw_time_factor, profile.motor_time_constant_s)
        return cls(
            attitude_p_1_s=(rp[0], rp[0], yaw[0]),
            rate_p_1_s=(rp[1], rp[1], yaw[1]),
            rate_d=(rp[2], rp[2], yaw[2]),
        )

    def as_array(self) -> np.ndarray:
        """The float64 array the kernels take.

        K_a, K_r, K_d, max rate (x, y, z each), then the yaw weight: 13 values.
        """
        return np.array(
            (
                *self.attitude_p_1_s,
                *self.rate_p_1_s,
                *self.rate_d,
                *self.max_rate_rad_s,
                self.yaw_weight,
            ),
            dtype=np.float64,
        )


@njit(cache=True)
def _multiply(
    aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
) -> tuple[float, float, float, float]:
    """Hamilton product ``a * b``."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@njit(cache=True)
def rate_setpoint(
    qw: float,
    qx: float,
    qy: float,
    qz: float,
    sw: float,
    sx: float,
    sy: float,
    sz: float,
    yaw_rate_rad_s: float,
    ffx: float,
    ffy: float,
    ffz: float,
    gains: np.ndarray,
) -> tuple[float, float, float]:
    """Body rate setpoint (rad/s, FLU) holding attitude ``q`` toward unit setpoint ``s``.

    Both quaternions are body FLU -> world ENU, ``(w, x, y, z)``.  ``yaw_rate_rad_s``
    is a world-z rate feed-forward, ``ff`` a body-rate feed-forward (FLU, rad/s; zeros
    for none).  ``gains`` is
    :meth:`AttitudeGains.as_array`.  Follows PX4's ``AttitudeControl::update``: the
    thrust-axis (tilt) correction is taken in full and only a ``yaw_weight`` share of
    the yaw correction is mixed in, so a large yaw error never bends the path of
    the tilt; the yaw gain is divided by ``yaw_weight`` so small errors see ``K_a``.
    """
    # Body +z of the vehicle and of the setpoint, in the world: third columns of R.
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    dx = 2.0 * (sx * sz + sw * sy)
    dy = 2.0 * (sy * sz - sw * sx)
    dz = 1.0 - 2.0 * (sx * sx + sy * sy)
    # Shortest world-frame rotation taking the thrust axis z to d (half-way quaternion).
    rw = 1.0 + zx * dx + zy * dy + zz * dz
    rx = zy * dz - zz * dy
    ry = zz * dx - zx * dz
    rz = zx * dy - zy * dx
    n = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    yaw_weight = gains[12]
    if n < 1e-9 or abs(rx / n) > 1.0 - 1e-5 or abs(ry / n) > 1.0 - 1e-5:
        # Thrust axis (nearly) upside down relative to the setpoint: full attitude control.
        tw, tx, ty, tz = sw, sx, sy, sz
    else:
        # Reduced setpoint: the vehicle tilted onto the desired thrust axis, yaw unchanged.
        rw, rx, ry, rz = _multiply(rw / n, rx / n, ry / n, rz / n, qw, qx, qy, qz)
        # The remaining rotation to the full setpoint is a pure yaw about the reduced body z.
        mw, _, _, mz = _multiply(rw, -rx, -ry, -rz, sw, sx, sy, sz)
        if mw < 0.0:
            mw, mz = -mw, -mz
        mw = min(max(mw, -1.0), 1.0)
        mz = min(max(mz, -1.0), 1.0)
        half_w = yaw_weight * math.acos(mw)
        half_z = yaw_weight * math.asin(mz)
        tw, tx, ty, tz = _multiply(rw, rx, ry, rz, math.cos(half_w), 0.0, 0.0, math.sin(half_z))
    # q_e = conj(q) * t: the rotation from the current body to the target, in body axes.
    ew, ex, ey, ez = _multiply(qw, -qx, -qy, -qz, tw, tx, ty, tz)
    # The shorter way round: q and -q are the same attitude.
    k = 2.0 if ew >= 0.0 else -2.0
    wx = k * gains[0] * ex
    wy = k * gains[1] * ey
    wz = k * gains[2] / yaw_weight * ez
    if yaw_rate_rad_s != 0.0:
        # World +z expressed in body axes: the third row of R(q).
        wx += yaw_rate_rad_s * 2.0 * (qx * qz - qw * qy)
        wy += yaw_rate_rad_s * 2.0 * (qy * qz + qw * qx)
        wz += yaw_rate_rad_s * zz
    wx += ffx
    wy += ffy
    wz += ffz
    wx = min(max(wx, -gains[9]), gains[9])
    wy = min(max(wy, -gains[10]), gains[10])
    wz = min(max(wz, -gains[11]), gains[11])
    return wx, wy, wz


@njit(cache=True)
def torque_command(
    wx: float,
    wy: float,
    wz: float,
    spx: float,
    spy: float,
    spz: float,
    alpha_x: float,
    alpha_y: float,
    alpha_z: float,
    gains: np.ndarray,
    jx: float,
    jy: float,
    jz: float,
) -> tuple[float, float, float]:
    """Body torque command (N m, FLU) of the rate loop.

    ``w`` is the body rate, ``sp`` its setpoint (rad/s), ``alpha`` the body angular
    acceleration (rad/s^2), ``j`` the principal inertia (kg m^2).
    """
    tx = jx * (gains[3] * (spx - wx) - gains[6] * alpha_x)
    ty = jy * (gains[4] * (spy - wy) - gains[7] * alpha_y)
    tz = jz * (gains[5] * (spz - wz) - gains[8] * alpha_z)
    return tx, ty, tz
