"""Frames and rotations: the one place where ENU/FLU meets NED/FRD.

Conventions used everywhere in the core:

* world frame ENU (x east, y north, z up), body frame FLU (x forward, y left, z up);
* quaternions are ``(w, x, y, z)`` tuples of floats and rotate *body* vectors into
  the *world*: ``v_world = R(q) v_body``;
* Euler angles are roll, pitch, yaw (Z-Y-X, the seed's eq. (5)), radians.

MAVLink speaks NED/FRD.  ``SET_ATTITUDE_TARGET.q`` and ``ATT_POS_MOCAP.q`` are the
body-FRD-to-local-NED rotation.  Converting a pose between the two conventions::

    position_ned = (y, x, -z)_enu                      (and back, the same swap)
    q_ned = q_enu_to_ned * q_enu * q_frd_to_flu         (Hamilton product)
          = (sqrt(2)/2) (w + z, x + y, x - y, w - z)    closed form
    roll_frd = roll_flu, pitch_frd = -pitch_flu, yaw_ned = pi/2 - yaw_enu

These functions are plain float math: they run on the control loop's hot path.
"""

from __future__ import annotations

import math

__all__ = [
    "Quaternion",
    "Vector3",
    "enu_to_ned",
    "euler_from_quaternion",
    "ned_to_enu",
    "quaternion_conjugate",
    "quaternion_enu_flu_to_ned_frd",
    "quaternion_from_euler",
    "quaternion_multiply",
    "quaternion_ned_frd_to_enu_flu",
    "quaternion_normalize",
    "roll_pitch",
    "rotate_vector",
    "rotation_matrix",
    "wrap_angle",
    "yaw_enu_to_ned",
    "yaw_ned_to_enu",
]

Quaternion = tuple[float, float, float, float]
"""Unit quaternion ``(w, x, y, z)``."""
Vector3 = tuple[float, float, float]
"""Three floats; units and frame are given by the name of the variable holding it."""

_H = math.sqrt(0.5)


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to ``[-pi, pi)``, radians."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def enu_to_ned(v: Vector3) -> Vector3:
    """A world vector (position, velocity, acceleration) from ENU to NED."""
    return (v[1], v[0], -v[2])


def ned_to_enu(v: Vector3) -> Vector3:
    """A world vector from NED to ENU (the same axis swap as :func:`enu_to_ned`)."""
    return (v[1], v[0], -v[2])


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading from ENU (counter-clockwise from east) to NED (clockwise from north)."""
    return wrap_angle(0.5 * math.pi - yaw_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Heading from NED to ENU; the map is its own inverse."""
    return wrap_angle(0.5 * math.pi - yaw_ned_rad)


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quaternion_conjugate(q: Quaternion) -> Quaternion:
    """Inverse rotation of a unit quaternion."""
    return (q[0], -q[1], -q[2], -q[3])


def quaternion_normalize(q: Quaternion) -> Quaternion:
    """Scale to unit norm, with the scalar part made non-negative.

    Raises
    ------
    ValueError
        The quaternion has (near) zero norm or is not finite.
    """
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not n > 1e-9 or not math.isfinite(n):
        raise ValueError(f"cannot normalize quaternion {q}")
    s = 1.0 / n if q[0] >= 0 else -1.0 / n
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quaternion:
    """Quaternion of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (the seed's eq. (5))."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q: Quaternion) -> Vector3:
    """Roll, pitch, yaw (Z-Y-X) of a unit quaternion, radians.

    Pitch is clamped to ``[-pi/2, pi/2]`` at the singularity.
    """
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def roll_pitch(q: Quaternion) -> tuple[float, float]:
    """Roll and pitch (Z-Y-X) of a unit quaternion, radians: :func:`euler_from_quaternion` without the yaw."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return roll, math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))


def rotation_matrix(q: Quaternion) -> tuple[Vector3, Vector3, Vector3]:
    """Rows of the 3x3 rotation matrix of a unit quaternion (body to world)."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def rotate_vector(q: Quaternion, v: Vector3) -> Vector3:
    """``R(q) v``: a body vector expressed in the world frame."""
    r0, r1, r2 = rotation_matrix(q)
    return (
        r0[0] * v[0] + r0[1] * v[1] + r0[2] * v[2],
        r1[0] * v[0] + r1[1] * v[1] + r1[2] * v[2],
        r2[0] * v[0] + r2[1] * v[1] + r2[2] * v[2],
    )


def quaternion_enu_flu_to_ned_frd(q_enu: Quaternion) -> Quaternion:
    """Attitude from the core's convention (FLU body in ENU) to MAVLink's (FRD body in NED).

    Closed form of ``q_enu_to_ned * q * q_frd_to_flu`` with
    ``q_enu_to_ned = (0, h, h, 0)`` and ``q_frd_to_flu = (0, 1, 0, 0)``, ``h = sqrt(2)/2``.
    """
    w, x, y, z = q_enu
    return quaternion_normalize((_H * (w + z), _H * (x + y), _H * (x - y), _H * (w - z)))


def quaternion_ned_frd_to_enu_flu(q_ned: Quaternion) -> Quaternion:
    """Attitude from MAVLink's convention (FRD body in NED) to the core's (FLU body in ENU).

    The conversion is an involution: the same closed form maps both ways.
    """
    w, x, y, z = q_ned
    return quaternion_normalize((_H * (w + z), _H * (x + y), _H * (x - y), _H * (w - z)))
