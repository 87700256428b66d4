"""Rotors of an X-configuration quadrotor: geometry, mixing with saturation priority, lag.

Rotor order and geometry follow PX4's ``Quadrotor X`` airframe, expressed in
body FLU (x forward, y left, z up), with ``d = arm_length_m / sqrt(2)``:

====  ===========  ===========  ===============  =====================
 #     position     (x, y)       spin (from top)  reaction yaw torque
====  ===========  ===========  ===============  =====================
 0     front-right  (+d, -d)     CCW              ``-k F`` (about +z)
 1     rear-left    (-d, +d)     CCW              ``-k F``
 2     front-left   (+d, +d)     CW               ``+k F``
 3     rear-right   (-d, -d)     CW               ``+k F``
====  ===========  ===========  ===============  =====================

(PX4 numbers them 1..4.)  Every rotor pushes along body +z with thrust ``F``
newtons; ``k`` is the profile's ``yaw_torque_per_thrust_m``.  A rotor at
``(x, y, 0)`` makes the torque ``(y F, -x F, s k F)``.

The mixer turns a collective thrust and a body torque into four rotor thrust
commands within ``[0, f_max]``.  When they cannot all be met it gives up, in
this order, yaw first, then collective thrust (reduced only, never raised,
as PX4's mixer does with airmode off), and roll/pitch last.  Roll and pitch
keep the direction of the requested torque when even they must be scaled.

Each rotor's thrust follows its command through a first-order lag with the
profile's ``motor_time_constant_s``; between physics steps the command is held,
so the lag is integrated exactly (:func:`rotor_thrust_after`).

The functions here are numba-compiled kernels on plain floats; they are
called from Python too (the tests do), just more slowly.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = [
    "ROTOR_COUNT",
    "ROTOR_POSITION_SIGNS",
    "ROTOR_YAW_SIGNS",
    "body_torque",
    "decay_factor",
    "mix",
    "rotor_thrust_after",
]

ROTOR_COUNT = 4
"""Number of rotors."""
ROTOR_POSITION_SIGNS = ((1.0, -1.0), (-1.0, 1.0), (1.0, 1.0), (-1.0, -1.0))
"""Signs of each rotor's (x, y) position in body FLU, in units of ``arm_length_m / sqrt(2)``."""
ROTOR_YAW_SIGNS = (-1.0, -1.0, 1.0, 1.0)
"""Sign of each rotor's reaction torque about body +z (CCW rotors push the body CW)."""


@njit(cache=True)
def body_torque(
    f0: float, f1: float, f2: float, f3: float, d: float, k_yaw: float
) -> tuple[float, float, float]:
    """Body torque (N m, FLU) made by rotor thrusts ``f0..f3`` (N).

    ``d`` is the rotor offset along each body axis (``arm_length_m / sqrt(2)``), m;
    ``k_yaw`` the reaction torque per newton of thrust, m.
    """
    tx = d * (-f0 + f1 + f2 - f3)
    ty = d * (-f0 + f1 - f2 + f3)
    tz = k_yaw * (-f0 - f1 + f2 + f3)
    return tx, ty, tz


@njit(cache=True)
def mix(
    thrust_n: float,
    torque_x: float,
    torque_y: float,
    torque_z: float,
    d: float,
    k_yaw: float,
    f_max: float,
) -> tuple[float, float, float, float]:
    """Rotor thrust commands (N, rotor order of the module docstring) for a collective
    thrust ``thrust_n`` (N, total) and a body torque (N m, FLU).

    Every command lies in ``[0, f_max]`` (``f_max`` per rotor).  Priority when
    saturated: roll/pitch first, then collective (only ever reduced), then yaw.
    """
    # Roll/pitch part of each rotor: the inverse of body_torque's rows (they are orthogonal).
    a = torque_x / (4.0 * d)
    b = torque_y / (4.0 * d)
    r0 = -a - b
    r1 = a + b
    r2 = a - b
    r3 = -a + b
    hi = max(max(r0, r1), max(r2, r3))
    lo = min(min(r0, r1), min(r2, r3))
    spread = hi - lo
    if spread > f_max:
        # Even a perfect collective cannot fit this torque: keep its direction, scale it down.
        s = f_max / spread
        r0 *= s
        r1 *= s
        r2 *= s
        r3 *= s
        hi *= s
        lo *= s
    c = 0.25 * max(thrust_n, 0.0)
    if c + hi > f_max:
        # Give up collective thrust (never add it) so roll/pitch stays achievable.
        c = f_max - hi
    u0 = c + r0
    u1 = c + r1
    u2 = c + r2
    u3 = c + r3
    # Yaw gets the largest share g in [0, 1] that keeps every rotor within bounds.
    y = torque_z / (4.0 * k_yaw)
    g = 1.0
    if y != 0.0:
        for u, sign in ((u0, -1.0), (u1, -1.0), (u2, 1.0), (u3, 1.0)):
            dy = sign * y
            if dy > 0.0:
                room = max(f_max - u, 0.0)
            else:
                room = max(u, 0.0)
            if room < g * abs(dy):
                g = room / abs(dy)
    yg = g * y
    u0 = min(max(u0 - yg, 0.0), f_max)
    u1 = min(max(u1 - yg, 0.0), f_max)
    u2 = min(max(u2 + yg, 0.0), f_max)
    u3 = min(max(u3 + yg, 0.0), f_max)
    return u0, u1, u2, u3


@njit(cache=True)
def rotor_thrust_after(thrust_n: float, command_n: float, decay: float) -> float:
    """A rotor's thrust (N) one interval after ``thrust_n`` with ``command_n`` held.

    ``decay`` is ``exp(-interval / motor_time_constant_s)``: the exact solution of
    the first-order lag under a held command.
    """
    return command_n + (thrust_n - command_n) * decay


def decay_factor(interval_s: float, time_constant_s: float) -> float:
    """``exp(-interval_s / time_constant_s)``, the per-interval decay of the rotor lag."""
    return math.exp(-interval_s / time_constant_s)
