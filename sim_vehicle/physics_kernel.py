"""The compiled physics kernel of the emulated quadrotor (numba): many steps in one call.

:class:`sim_vehicle.dynamics.Quadrotor` builds the kernel's parameter array
(:func:`kernel_params`, :func:`set_load`) and hands it the state as a flat tuple
(layout below); :func:`integrate` returns the state ``steps`` physics steps later.

One physics step (period ``dt = 1 / physics_rate_hz``), everything held over the step:

1. the onboard attitude controller (:mod:`sim_vehicle.attitude`) turns the attitude
   setpoint and the current state into a body torque command;
2. the mixer (:mod:`sim_vehicle.motors`) turns collective thrust + torque into four
   rotor thrust commands in ``[0, max_thrust_n / 4]`` (roll/pitch before thrust before yaw);
3. each rotor's thrust lags its command (first order, exact under the held command);
4. the 6-DOF rigid body is integrated with classic RK4: gravity, thrust along body +z,
   linear drag per world axis against the air velocity ``v - wind``, rotor torques, the
   gyroscopic term ``-w x J w`` and yaw reaction torques.  The rotor thrust inside the
   step is the exact lag solution at each RK4 stage time;
5. the quaternion is renormalized; ground contact at ``z = 0`` is applied.

Why RK4 rather than semi-implicit Euler: the step is compiled (numba), where a
derivative evaluation costs tens of nanoseconds against the microseconds of the
Python boundary, so RK4's four evaluations are nearly free in wall time.  What it
buys is accuracy: semi-implicit Euler has an O(dt) global error (free fall at 1 kHz
is 4.9 mm off after 1 s, and the attitude loop's fast poles, near 55 rad/s on the
nano, are integrated with a few per cent phase error), while RK4 is exact for free
fall and constant tilt and has O(dt^4) error elsewhere.  The controller still runs
once per step with its output held, like a real autopilot's rate loop.

Ground contact: while ``on_ground`` the vehicle is held on the floor, level, at its
yaw, with zero velocity; its rotors keep following their commands.  It lifts off in
the first step in which the rotors' total thrust exceeds its weight; or, given a
lift-off speed (ArduPilot SITL's contact, :mod:`sim_vehicle.firmware_models`), it
stays held while the excess thrust builds an upward velocity (never a downward
one), and leaves once that reaches the lift-off speed.  When an airborne vehicle
reaches ``z < 0`` it is put back on the floor and its downward velocity is
removed; if its thrust is then below its weight it comes to rest (levelled,
stopped: the legs and friction take the load).

Frames and units: world ENU (z up), body FLU, SI units, quaternions ``(w, x, y, z)``
rotating body vectors into the world.

numba's on-disk cache (``cache=True``) is keyed by this file: the helpers compiled in
from other modules (:mod:`sim_vehicle.attitude`, :mod:`sim_vehicle.motors`) are tied
to the key through a fingerprint of their source (:func:`_helper_fingerprint`).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from flight.frames import Vector3
from flight.vehicle import GRAVITY_M_S2, VehicleProfile
from sim_vehicle import attitude, motors
from sim_vehicle.attitude import rate_setpoint, torque_command
from sim_vehicle.motors import body_torque, decay_factor, mix, rotor_thrust_after

__all__ = ["STATE_SIZE", "compile_kernels", "integrate", "kernel_params", "set_load"]

# Layout of the parameter array handed to the kernel.
# mass, gravity, inertia xyz, drag xyz, wind xyz, rotor offset d, yaw torque per thrust,
# f_max per rotor, dt, rotor lag decay over dt/2 and over dt, external force xyz (world),
# each rotor's share of its commanded thrust (a weak motor), the speed a lifting vehicle leaves the
# floor at (0: at once).
(_MASS, _G, _JX, _JY, _JZ, _DX, _DY, _DZ, _WX, _WY, _WZ) = range(11)
(_ARM, _KYAW, _FMAX, _DT, _EH, _EF) = range(11, 17)
(_FX, _FY, _FZ, _S0, _S1, _S2, _S3) = range(17, 24)
_LIFTOFF = 24
_PARAMS = 25

STATE_SIZE = 18
"""Length of the state tuple the kernel takes and returns: position 0-2, velocity 3-5,
quaternion 6-9, rates 10-12, rotor thrusts 13-16, on_ground 17 (0.0 or 1.0)."""


def kernel_params(profile: VehicleProfile, wind_m_s: Vector3, motor_scale: tuple[float, float, float, float],
                  dt: float, liftoff_speed_m_s: float = 0.0) -> np.ndarray:
    """The kernel's parameter array for ``profile`` with no payload and no external force.

    ``wind_m_s`` world ENU, m/s; ``motor_scale`` each rotor's share of its command;
    ``dt`` the physics step, s; ``liftoff_speed_m_s`` the climb rate at which a vehicle
    lifting off leaves the floor (0: in the first step its thrust exceeds its weight).
    Shape ``(25,)``.
    """
    params = np.zeros(_PARAMS)
    params[_MASS] = profile.mass_kg
    params[_G] = GRAVITY_M_S2
    params[_JX : _JZ + 1] = profile.inertia_kg_m2
    params[_DX : _DZ + 1] = profile.drag_coefficient_n_s_m
    params[_WX : _WZ + 1] = wind_m_s
    params[_ARM] = profile.arm_length_m / math.sqrt(2.0)
    params[_KYAW] = profile.yaw_torque_per_thrust_m
    params[_FMAX] = profile.max_thrust_n / 4.0
    params[_DT] = dt
    params[_EH] = decay_factor(0.5 * dt, profile.motor_time_constant_s)
    params[_EF] = decay_factor(dt, profile.motor_time_constant_s)
    params[_S0 : _S3 + 1] = motor_scale
    params[_LIFTOFF] = liftoff_speed_m_s
    return params


def set_load(params: np.ndarray, profile: VehicleProfile, payload_kg: float, force_n: Vector3) -> None:
    """Write a payload (kg, at the centre of mass, inertia grown in proportion) and an external
    force (N, world ENU) into ``params``; both already checked finite."""
    mass = profile.mass_kg + payload_kg
    params[_MASS] = mass
    ratio = mass / profile.mass_kg
    params[_JX : _JZ + 1] = [j * ratio for j in profile.inertia_kg_m2]
    params[_FX : _FZ + 1] = force_n


def compile_kernels() -> None:
    """Compile (or load from numba's on-disk cache) the physics kernels now.

    Otherwise the first :meth:`sim_vehicle.dynamics.Quadrotor.advance` of the process pays it: 2-4 s with
    a cold cache, 0.3-0.7 s from the on-disk cache on the 2-core reference machine
    (plus about 0.3-0.5 s to import numba).
    """
    params = np.zeros(_PARAMS)
    params[_MASS] = 1.0
    params[_JX : _JZ + 1] = 1.0
    params[_ARM] = params[_KYAW] = params[_FMAX] = params[_DT] = 1e-3
    params[_S0 : _S3 + 1] = 1.0
    x = (0.0,) * 6 + (1.0,) + (0.0,) * 10 + (1.0,)
    integrate(x, params, np.ones(13), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, 1)


@njit(cache=True)
def _derivative(
    vx: float,
    vy: float,
    vz: float,
    qw: float,
    qx: float,
    qy: float,
    qz: float,
    wx: float,
    wy: float,
    wz: float,
    thrust_n: float,
    tx: float,
    ty: float,
    tz: float,
    p: np.ndarray,
) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """Time derivatives of velocity (world), quaternion and body rates."""
    m = p[_MASS]
    # Body +z in the world: the third column of R(q).
    bx = 2.0 * (qx * qz + qw * qy)
    by = 2.0 * (qy * qz - qw * qx)
    bz = 1.0 - 2.0 * (qx * qx + qy * qy)
    ax = (thrust_n * bx - p[_DX] * (vx - p[_WX]) + p[_FX]) / m
    ay = (thrust_n * by - p[_DY] * (vy - p[_WY]) + p[_FY]) / m
    az = (thrust_n * bz - p[_DZ] * (vz - p[_WZ]) + p[_FZ]) / m - p[_G]
    dqw = -0.5 * (qx * wx + qy * wy + qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    jx = p[_JX]
    jy = p[_JY]
    jz = p[_JZ]
    # Euler's equations: J dw/dt = tau - w x (J w).
    dwx = (tx - (jz - jy) * wy * wz) / jx
    dwy = (ty - (jx - jz) * wz * wx) / jy
    dwz = (tz - (jy - jx) * wx * wy) / jz
    return ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz


def _helper_fingerprint() -> int:
    """A hash of the source of the kernel's helper modules (motors, attitude).

    numba's on-disk cache notices edits to this file only; helpers from other modules
    are compiled into ``_advance`` and a stale copy would be loaded after editing them
    (numba issue #1833).  The cache key does include closure variables, so the kernel
    closes over this fingerprint.
    """
    digest = hashlib.sha256()
    for module in (attitude, motors):
        try:
            digest.update(Path(str(module.__file__)).read_bytes())
        except (OSError, TypeError):
            digest.update(module.__name__.encode())
    return int.from_bytes(digest.digest()[:7], "little")


def _make_advance(fingerprint: int) -> Any:
    """The compiled multi-step kernel (a closure over ``fingerprint``, see above)."""

    @njit(cache=True)
    def _advance(
        x0: tuple[float, ...],
        p: np.ndarray,
        gains: np.ndarray,
        sw: float,
        sx: float,
        sy: float,
        sz: float,
        thrust_n: float,
        yaw_rate: float,
        ffx: float,
        ffy: float,
        ffz: float,
        armed: bool,
        steps: int,
    ) -> tuple[float, ...]:
        """``steps`` physics steps from the state tuple ``x0`` (layout :data:`STATE_SIZE`), as a new tuple."""
        if fingerprint < 0:  # never true: ties numba's cache key to the helper modules
            return x0
        px, py, pz = x0[0], x0[1], x0[2]
        vx, vy, vz = x0[3], x0[4], x0[5]
        qw, qx, qy, qz = x0[6], x0[7], x0[8], x0[9]
        wx, wy, wz = x0[10], x0[11], x0[12]
        f0, f1, f2, f3 = x0[13], x0[14], x0[15], x0[16]
        grounded = x0[17] != 0.0
        dt = p[_DT]
        eh = p[_EH]
        ef = p[_EF]
        arm = p[_ARM]
        kyaw = p[_KYAW]
        fmax = p[_FMAX]
        # Net upward force on a level vehicle at rest, less its thrust.
        rest_force = -p[_MASS] * p[_G] + p[_DZ] * p[_WZ] + p[_FZ]
        s0, s1, s2, s3 = p[_S0], p[_S1], p[_S2], p[_S3]
        for _ in range(steps):
            thrust0 = f0 + f1 + f2 + f3
            t0x, t0y, t0z = body_torque(f0, f1, f2, f3, arm, kyaw)
            if armed:
                if grounded:
                    alx = aly = alz = 0.0
                else:
                    d = _derivative(
                        vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, thrust0, t0x, t0y, t0z, p
                    )
                    alx, aly, alz = d[7], d[8], d[9]
                rx, ry, rz = rate_setpoint(qw, qx, qy, qz, sw, sx, sy, sz, yaw_rate, ffx, ffy, ffz, gains)
                cx, cy, cz = torque_command(
                    wx, wy, wz, rx, ry, rz, alx, aly, alz, gains, p[_JX], p[_JY], p[_JZ]
                )
                c0, c1, c2, c3 = mix(thrust_n, cx, cy, cz, arm, kyaw, fmax)
                # A weak rotor gives only its share of what it is asked (1.0 when healthy: exact).
                c0 *= s0
                c1 *= s1
                c2 *= s2
                c3 *= s3
            else:
                c0 = c1 = c2 = c3 = 0.0
            n0 = rotor_thrust_after(f0, c0, ef)
            n1 = rotor_thrust_after(f1, c1, ef)
            n2 = rotor_thrust_after(f2, c2, ef)
            n3 = rotor_thrust_after(f3, c3, ef)
            if grounded:
                net = n0 + n1 + n2 + n3 + rest_force
                if p[_LIFTOFF] > 0.0:
                    # Held on the floor while the climb rate builds (ArduPilot SITL's contact),
                    # never a downward one: it leaves once it reaches the lift-off speed.
                    vz = max(vz + net / p[_MASS] * dt, 0.0)
                    if vz < p[_LIFTOFF]:
                        f0, f1, f2, f3 = n0, n1, n2, n3
                        continue
                elif net <= 0.0:
                    f0, f1, f2, f3 = n0, n1, n2, n3
                    continue
                grounded = False
            # Rotor thrust and torque at the RK4 stage times (exact lag under the held command).
            thrust_c = c0 + c1 + c2 + c3
            tcx, tcy, tcz = body_torque(c0, c1, c2, c3, arm, kyaw)
            thrust_h = thrust_c + (thrust0 - thrust_c) * eh
            thx = tcx + (t0x - tcx) * eh
            thy = tcy + (t0y - tcy) * eh
            thz = tcz + (t0z - tcz) * eh
            thrust1 = n0 + n1 + n2 + n3
            t1x, t1y, t1z = body_torque(n0, n1, n2, n3, arm, kyaw)

            k1 = _derivative(vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, thrust0, t0x, t0y, t0z, p)
            h = 0.5 * dt
            v2x, v2y, v2z = vx + h * k1[0], vy + h * k1[1], vz + h * k1[2]
            k2 = _derivative(
                v2x, v2y, v2z,
                qw + h * k1[3], qx + h * k1[4], qy + h * k1[5], qz + h * k1[6],
                wx + h * k1[7], wy + h * k1[8], wz + h * k1[9],
                thrust_h, thx, thy, thz, p,
            )  # fmt: skip
            v3x, v3y, v3z = vx + h * k2[0], vy + h * k2[1], vz + h * k2[2]
            k3 = _derivative(
                v3x, v3y, v3z,
                qw + h * k2[3], qx + h * k2[4], qy + h * k2[5], qz + h * k2[6],
                wx + h * k2[7], wy + h * k2[8], wz + h * k2[9],
                thrust_h, thx, thy, thz, p,
            )  # fmt: skip
            v4x, v4y, v4z = vx + dt * k3[0], vy + dt * k3[1], vz + dt * k3[2]
            k4 = _derivative(
                v4x, v4y, v4z,
                qw + dt * k3[3], qx + dt * k3[4], qy + dt * k3[5], qz + dt * k3[6],
                wx + dt * k3[7], wy + dt * k3[8], wz + dt * k3[9],
                thrust1, t1x, t1y, t1z, p,
            )  # fmt: skip
            s = dt / 6.0
            px += s * (vx + 2.0 * v2x + 2.0 * v3x + v4x)
            py += s * (vy + 2.0 * v2y + 2.0 * v3y + v4y)
            pz += s * (vz + 2.0 * v2z + 2.0 * v3z + v4z)
            vx += s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            vy += s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            vz += s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            qw += s * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
            qx += s * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
            qy += s * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
            qz += s * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])
            wx += s * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7])
            wy += s * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8])
            wz += s * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9])
            inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw *= inv
            qx *= inv
            qy *= inv
            qz *= inv
            f0, f1, f2, f3 = n0, n1, n2, n3
            if pz < 0.0:
                pz = 0.0
                vz = max(vz, 0.0)
                if thrust1 + rest_force <= 0.0:
                    # Touch-down: the legs take the load; level the vehicle at its yaw and stop it.
                    grounded = True
                    vx = vy = vz = 0.0
                    wx = wy = wz = 0.0
                    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
                    qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        # A tuple, not an array: boxing 18 floats costs less than an array and its .tolist().
        return (
            px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, f0, f1, f2, f3,
            1.0 if grounded else 0.0,
        )  # fmt: skip

    return _advance


integrate = _make_advance(_helper_fingerprint())
"""``integrate(x0, params, gains, sw, sx, sy, sz, thrust_n, yaw_rate, ffx, ffy, ffz, armed, steps)``: the
state tuple ``steps`` physics steps after ``x0`` (both of :data:`STATE_SIZE`), attitude setpoint
``(sw, sx, sy, sz)`` (unit), collective thrust ``thrust_n`` (N), yaw-rate feed-forward (rad/s, world z),
body-rate feed-forward ``ff`` (rad/s, FLU); ``armed`` False: rotors off."""
