"""ArduCopter's input shaping of the attitude asked for, with its rate feed-forward.

ArduCopter does not hand the attitude a SET_ATTITUDE_TARGET asks for to its angle loop.
``AC_AttitudeControl::input_quaternion`` (with ``ATC_RATE_FF_ENAB`` 1, the default) keeps
an attitude *target* that moves toward the one asked for:

* the error from the target to the attitude asked for, as a rotation vector in the
  target's body axes, gives each axis a rate by ``sqrt_controller`` (gain
  ``1 / ATC_INPUT_TC``; beyond ``accel / gain^2`` the rate of a constant deceleration
  ``accel``, so the target stops on the attitude asked for);
* the rate changes by at most ``ATC_ACCEL_R_MAX`` / ``_P_MAX`` / ``_Y_MAX`` per second;
* the target turns at that rate, and the rate is fed forward to the rate loop, which the
  angle loop (``ATC_ANG_RLL_P``) only corrects.

For small errors that is a first-order lag of ``ATC_INPUT_TC`` (0.15 s by default) whose
rate the vehicle follows without waiting for an angle error: a step rises like the lag,
a smooth command is followed ``ATC_INPUT_TC`` late, not the angle loop's time on top.

:class:`InputShaper` runs it at ArduCopter's 400 Hz loop rate inside each of the
emulator's ticks, and hands the attitude loop the target at the middle of the tick with
the mean rate as the body-rate feed-forward (:class:`sim_vehicle.vehicle_state.AttitudeSetpoint`).
Not modelled: the feed-forward's fade-out beyond a 30 deg thrust error
(``AC_ATTITUDE_THRUST_ERROR_ANGLE``), and the rates of SET_ATTITUDE_TARGET itself
(the stack sends none).
"""

from __future__ import annotations

import dataclasses
import math

from flight.frames import (
    Quaternion,
    Vector3,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_normalize,
)
from sim_vehicle.vehicle_state import AttitudeSetpoint

__all__ = ["InputShaper", "sqrt_controller"]

LOOP_RATE_HZ = 400.0
"""ArduCopter's main loop rate (``SCHED_LOOP_RATE`` default), at which the target moves."""


def sqrt_controller(error: float, p: float, second_order_limit: float, dt: float) -> float:
    """ArduPilot's ``sqrt_controller``: ``error * p`` near zero, the rate of a constant
    deceleration ``second_order_limit`` farther out, never more than ``|error| / dt``."""
    if second_order_limit <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_order_limit * abs(error)), error)
    else:
        linear = second_order_limit / (p * p)
        if abs(error) > linear:
            rate = math.copysign(math.sqrt(2.0 * second_order_limit * (abs(error) - 0.5 * linear)), error)
        else:
            rate = error * p
    if dt > 0.0:
        limit = abs(error) / dt
        rate = min(max(rate, -limit), limit)
    return rate


def _shaped_rate(error: float, rate: float, p: float, accel: float, dt: float) -> float:
    """One axis's new target rate: ``sqrt_controller``'s, reached from ``rate`` at no more than
    ``accel`` (0: at once) over ``dt``."""
    want = sqrt_controller(error, p, accel, dt)
    if accel > 0.0:
        want = min(max(want, rate - accel * dt), rate + accel * dt)
    return want


def _rotation_vector(q: Quaternion) -> Vector3:
    """The rotation of unit ``q`` as axis times angle (rad), the shorter way round."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def _turned(q: Quaternion, rate: Vector3, dt: float) -> Quaternion:
    """``q`` turned by the body rate ``rate`` (rad/s) for ``dt`` seconds, normalized."""
    rx, ry, rz = rate[0] * dt, rate[1] * dt, rate[2] * dt
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return q
    s = math.sin(0.5 * angle) / angle
    return quaternion_normalize(quaternion_multiply(q, (math.cos(0.5 * angle), s * rx, s * ry, s * rz)))


class InputShaper:
    """The attitude target ArduCopter's angle loop holds, moved toward what is asked (mutable).

    Parameters
    ----------
    time_constant_s:
        ``ATC_INPUT_TC``, s (> 0).
    accel_max_rad_s2:
        ``ATC_ACCEL_R_MAX``, ``_P_MAX``, ``_Y_MAX`` in rad/s^2, body x, y, z (0: no limit).
    tick_s:
        The emulator's tick, s: :meth:`shape` is called once per tick.
    """

    __slots__ = ("_accel", "_p", "_rate", "_substep_s", "_substeps", "_target", "time_constant_s")

    def __init__(self, time_constant_s: float, accel_max_rad_s2: Vector3, tick_s: float) -> None:
        if not (math.isfinite(time_constant_s) and time_constant_s > 0.0):
            raise ValueError(f"input shaping time constant must be a finite time > 0 s, got {time_constant_s!r}")
        accel = tuple(float(a) for a in accel_max_rad_s2)
        if len(accel) != 3 or not all(math.isfinite(a) and a >= 0.0 for a in accel):
            raise ValueError(f"accel_max_rad_s2 must be three finite accelerations >= 0, got {accel_max_rad_s2!r}")
        if not (math.isfinite(tick_s) and tick_s > 0.0):
            raise ValueError(f"tick_s must be a finite time > 0 s, got {tick_s!r}")
        self.time_constant_s = float(time_constant_s)
        self._p = 1.0 / self.time_constant_s
        self._accel: Vector3 = (accel[0], accel[1], accel[2])
        self._substeps = max(1, round(tick_s * LOOP_RATE_HZ))
        self._substep_s = tick_s / self._substeps
        self._target: Quaternion | None = None
        self._rate: Vector3 = (0.0, 0.0, 0.0)

    @property
    def target(self) -> Quaternion | None:
        """The attitude target now (body FLU -> world ENU); None while nothing is asked."""
        return self._target

    def shape(self, setpoint: AttitudeSetpoint | None, attitude: Quaternion) -> AttitudeSetpoint | None:
        """What the attitude loop holds over the next tick, given what is asked and the vehicle's ``attitude``.

        None (disarmed, or nothing to hold) passes through and resets the target: the next
        setpoint starts it from the vehicle's attitude at rest, as ArduCopter's
        ``reset_target_and_rate`` does on the ground.
        """
        if setpoint is None:
            self._target = None
            self._rate = (0.0, 0.0, 0.0)
            return None
        target = attitude if self._target is None else self._target
        asked = quaternion_normalize(setpoint.attitude)
        dt, p, accel = self._substep_s, self._p, self._accel
        rate = self._rate
        n_sub = self._substeps
        mid = target
        sx = sy = sz = 0.0
        for i in range(n_sub):
            if 2 * i == n_sub:  # the middle of the tick falls between two substeps
                mid = target
            error = _rotation_vector(quaternion_multiply(quaternion_conjugate(target), asked))
            rate = (_shaped_rate(error[0], rate[0], p, accel[0], dt), _shaped_rate(error[1], rate[1], p, accel[1], dt),
                    _shaped_rate(error[2], rate[2], p, accel[2], dt))
            sx += rate[0]
            sy += rate[1]
            sz += rate[2]
            if 2 * i + 1 == n_sub:  # ... or inside this one
                mid = _turned(target, rate, 0.5 * dt)
            target = _turned(target, rate, dt)
        self._target = target
        self._rate = rate
        k = 1.0 / n_sub
        return dataclasses.replace(setpoint, attitude=mid, body_rate_rad_s=(k * sx, k * sy, k * sz))
