"""Rigid-body dynamics of the emulated quadrotor: the physics core of ``sim_vehicle``.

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
the first step in which the rotors' total thrust exceeds its weight.  When an
airborne vehicle reaches ``z < 0`` it is put back on the floor and its downward
velocity is removed; if its thrust is then below its weight it comes to rest
(levelled, stopped: the legs and friction take the load).

Frames and units: world ENU (z up), body FLU, SI units, quaternions ``(w, x, y, z)``
rotating body vectors into the world.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from flight.frames import Quaternion, Vector3
from flight.vehicle import GRAVITY_M_S2, VehicleProfile
from sim_vehicle import attitude, motors
from sim_vehicle.attitude import AttitudeGains, rate_setpoint, torque_command
from sim_vehicle.motors import body_torque, decay_factor, mix, rotor_thrust_after

__all__ = [
    "MIN_PHYSICS_RATE_HZ",
    "AttitudeSetpoint",
    "Quadrotor",
    "RigidBodyState",
    "compile_kernels",
]

MIN_PHYSICS_RATE_HZ = 500.0
"""Slowest physics rate accepted, Hz (the floor the attitude loop is tuned for)."""

# Layout of the parameter array handed to the kernel.
# mass, gravity, inertia xyz, drag xyz, wind xyz, rotor offset d, yaw torque per thrust,
# f_max per rotor, dt, rotor lag decay over dt/2 and over dt, external force xyz (world),
# each rotor's share of its commanded thrust (a weak motor).
(_MASS, _G, _JX, _JY, _JZ, _DX, _DY, _DZ, _WX, _WY, _WZ) = range(11)
(_ARM, _KYAW, _FMAX, _DT, _EH, _EF) = range(11, 17)
(_FX, _FY, _FZ, _S0, _S1, _S2, _S3) = range(17, 24)
_PARAMS = 24
# Layout of the state tuple the kernel takes and returns: position 0-2, velocity 3-5,
# quaternion 6-9, rates 10-12, rotor thrusts 13-16, on_ground 17 (0.0 or 1.0).
_STATE = 18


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
    """

    attitude: Quaternion
    thrust: float
    yaw_rate_rad_s: float | None = None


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


def _state_builder() -> Callable[[tuple[float, ...]], RigidBodyState]:
    """A function making the :class:`RigidBodyState` of a kernel state tuple (layout ``_STATE``).

    It writes the slots through their descriptors instead of calling the
    dataclass ``__init__``, which sets each field with ``object.__setattr__``
    (twice the time on the emulator's hot path).  The result is the same
    frozen object.
    """
    new = object.__new__
    cls = RigidBodyState
    fields = ("position_m", "velocity_m_s", "attitude", "angular_velocity_rad_s", "rotor_thrust_n", "on_ground")
    set_position, set_velocity, set_attitude, set_rates, set_rotors, set_ground = (
        cls.__dict__[name].__set__ for name in fields
    )

    def build(v: tuple[float, ...]) -> RigidBodyState:
        state = new(cls)
        set_position(state, (v[0], v[1], v[2]))
        set_velocity(state, (v[3], v[4], v[5]))
        set_attitude(state, (v[6], v[7], v[8], v[9]))
        set_rates(state, (v[10], v[11], v[12]))
        set_rotors(state, (v[13], v[14], v[15], v[16]))
        set_ground(state, v[17] != 0.0)
        return state

    return build


_state_from_tuple = _state_builder()


class Quadrotor:
    """An X-configuration quadrotor with its onboard attitude loop: a pure step function.

    ``advance(state, setpoint, duration_s)`` returns the state ``duration_s`` later; it
    reads no clock and the result depends on the arguments alone, so the same inputs
    always give the same output.  (The one thing kept between calls is the kernel's
    form of the last state returned, so that a caller stepping on from it, as the
    emulator does every tick, skips converting it back.)  The first ``advance`` of a
    process compiles (or loads from the on-disk cache) the numba kernels; call
    :func:`compile_kernels` at start-up to pay that cost up front.

    Parameters
    ----------
    profile:
        The airframe, taken as the truth (use ``profile.with_mass`` for a true mass that
        differs from the offboard side's belief).
    physics_rate_hz:
        Fixed integration rate, Hz, at least :data:`MIN_PHYSICS_RATE_HZ`.
    wind_m_s:
        Constant wind, world ENU, m/s; drag acts on the velocity relative to it.
    gains:
        Attitude controller gains; by default tuned from the profile
        (:meth:`AttitudeGains.for_profile`).
    motor_scale:
        Share of its commanded thrust each rotor gives (rotor order of
        :mod:`sim_vehicle.motors`), in ``(0, 1]``: a weak motor.  The attitude loop
        does not know it (it mixes for healthy rotors), as on a real vehicle.

    A payload and an external force (a gust) are arguments of :meth:`advance_steps`:
    the payload's mass is added at the centre of mass, spread like the airframe's, so
    the inertia grows in proportion; the force acts at the centre of mass, world ENU.
    """

    __slots__ = ("_gains", "_last", "_load", "_params", "gains", "motor_scale", "physics_rate_hz", "profile",
                 "wind_m_s")  # fmt: skip

    def __init__(
        self,
        profile: VehicleProfile,
        *,
        physics_rate_hz: float = 1000.0,
        wind_m_s: Vector3 = (0.0, 0.0, 0.0),
        gains: AttitudeGains | None = None,
        motor_scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0),
    ) -> None:
        if not (math.isfinite(physics_rate_hz) and physics_rate_hz >= MIN_PHYSICS_RATE_HZ):
            raise ValueError(
                f"physics_rate_hz must be a finite rate >= {MIN_PHYSICS_RATE_HZ:g} Hz, "
                f"got {physics_rate_hz}"
            )
        wind = tuple(float(w) for w in wind_m_s)
        if len(wind) != 3 or not all(math.isfinite(w) for w in wind):
            raise ValueError(f"wind_m_s must be three finite numbers (ENU, m/s), got {wind_m_s!r}")
        scale = tuple(float(v) for v in motor_scale)
        if len(scale) != 4 or not all(math.isfinite(v) and 0.0 < v <= 1.0 for v in scale):
            raise ValueError(f"motor_scale must be four shares in (0, 1], got {motor_scale!r}")
        self.motor_scale: tuple[float, float, float, float] = (scale[0], scale[1], scale[2], scale[3])
        self.profile = profile
        self.physics_rate_hz = float(physics_rate_hz)
        self.wind_m_s: Vector3 = wind
        self.gains = gains if gains is not None else AttitudeGains.for_profile(profile)
        dt = 1.0 / self.physics_rate_hz
        params = np.zeros(_PARAMS)
        params[_MASS] = profile.mass_kg
        params[_G] = GRAVITY_M_S2
        params[_JX : _JZ + 1] = profile.inertia_kg_m2
        params[_DX : _DZ + 1] = profile.drag_coefficient_n_s_m
        params[_WX : _WZ + 1] = wind
        params[_ARM] = profile.arm_length_m / math.sqrt(2.0)
        params[_KYAW] = profile.yaw_torque_per_thrust_m
        params[_FMAX] = profile.max_thrust_n / 4.0
        params[_DT] = dt
        params[_EH] = decay_factor(0.5 * dt, profile.motor_time_constant_s)
        params[_EF] = decay_factor(dt, profile.motor_time_constant_s)
        params[_S0 : _S3 + 1] = scale
        self._params = params
        # The payload (kg) and external force (N, ENU) the parameters hold now.
        self._load: tuple[float, Vector3] = (0.0, (0.0, 0.0, 0.0))
        self._gains = self.gains.as_array()
        # The last state returned and the kernel tuple it was made from (see the class docstring).
        self._last: tuple[RigidBodyState, tuple[float, ...]] | None = None

    @property
    def physics_dt_s(self) -> float:
        """Length of one physics step, s."""
        return 1.0 / self.physics_rate_hz

    def steps(self, duration_s: float) -> int:
        """Number of whole physics steps ``advance`` takes for ``duration_s``.

        ``round(duration_s * physics_rate_hz)`` (halves to even): each call rounds on
        its own, with no remainder carried to the next, so a caller keeping simulated
        time should add ``steps(d) * physics_dt_s``.  Durations that are multiples of
        the step (the intended use) are exact.
        """
        if not duration_s >= 0.0 or not math.isfinite(duration_s):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s}")
        return round(duration_s * self.physics_rate_hz)

    def initial_state(
        self, position_m: Vector3 = (0.0, 0.0, 0.0), yaw_rad: float = 0.0
    ) -> RigidBodyState:
        """The vehicle at rest, level, with yaw ``yaw_rad`` (ENU, from east) and motors stopped.

        At ``z = 0`` it rests on the ground; a higher ``z`` gives a vehicle at rest in
        the air (it will fall unless given thrust).

        Raises
        ------
        ValueError
            The position is below the floor or not finite.
        """
        x, y, z = (float(v) for v in position_m)
        if not all(math.isfinite(v) for v in (x, y, z, yaw_rad)):
            raise ValueError(
                f"initial position and yaw must be finite, got {position_m!r}, {yaw_rad!r}"
            )
        if z < 0.0:
            raise ValueError(f"initial position is below the floor (z = {z} m < 0)")
        half = 0.5 * float(yaw_rad)
        return RigidBodyState(
            position_m=(x, y, z),
            velocity_m_s=(0.0, 0.0, 0.0),
            attitude=(math.cos(half), 0.0, 0.0, math.sin(half)),
            angular_velocity_rad_s=(0.0, 0.0, 0.0),
            rotor_thrust_n=(0.0, 0.0, 0.0, 0.0),
            on_ground=z == 0.0,
        )

    def advance(
        self, state: RigidBodyState, setpoint: AttitudeSetpoint | None, duration_s: float
    ) -> RigidBodyState:
        """The state ``duration_s`` seconds after ``state`` with ``setpoint`` held.

        Integrates :meth:`steps` whole physics steps.  ``setpoint=None`` means disarmed:
        every rotor is commanded to zero thrust (and spins down through its lag).
        When the duration is not a multiple of the physics step (200 Hz control on
        500 Hz physics), keep simulated time as a whole number of steps and use
        :meth:`advance_steps`, so the rounding never accumulates.

        Raises
        ------
        ValueError
            Negative or non-finite duration, zero or non-finite setpoint quaternion,
            non-finite thrust.
        """
        return self.advance_steps(state, setpoint, self.steps(duration_s))

    def advance_steps(
        self,
        state: RigidBodyState,
        setpoint: AttitudeSetpoint | None,
        steps: int,
        *,
        payload_kg: float = 0.0,
        force_n: Vector3 = (0.0, 0.0, 0.0),
    ) -> RigidBodyState:
        """The state ``steps`` physics steps (each :attr:`physics_dt_s`) after ``state``.

        ``payload_kg`` (kg, >= 0) is carried and the external force ``force_n`` (N,
        world ENU) acts throughout these steps (a fault schedule splits its calls
        where they change).

        Raises
        ------
        ValueError
            Negative step count, a bad setpoint as for :meth:`advance`, a negative or
            non-finite payload, a non-finite force.
        """
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        if steps == 0:
            return state
        if payload_kg != self._load[0] or force_n != self._load[1]:
            self._set_load(payload_kg, force_n)
        if setpoint is None:
            armed = False
            sw, sx, sy, sz, thrust_n, yaw_rate = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
        else:
            armed = True
            sw, sx, sy, sz = setpoint.attitude
            norm = math.sqrt(sw * sw + sx * sx + sy * sy + sz * sz)
            if not (norm > 1e-9 and math.isfinite(norm)):
                raise ValueError(f"setpoint attitude {setpoint.attitude} cannot be normalized")
            sw, sx, sy, sz = sw / norm, sx / norm, sy / norm, sz / norm
            if not math.isfinite(setpoint.thrust):
                raise ValueError(f"setpoint thrust must be finite, got {setpoint.thrust}")
            thrust_n = self.profile.thrust_n(setpoint.thrust)
            yaw_rate = 0.0 if setpoint.yaw_rate_rad_s is None else float(setpoint.yaw_rate_rad_s)
            if not math.isfinite(yaw_rate):
                raise ValueError(f"setpoint yaw rate must be finite, got {yaw_rate}")
        last = self._last
        if last is not None and last[0] is state:
            x = last[1]  # the state came from the previous call: its kernel form is at hand
        else:
            x = (
                *state.position_m,
                *state.velocity_m_s,
                *state.attitude,
                *state.angular_velocity_rad_s,
                *state.rotor_thrust_n,
                1.0 if state.on_ground else 0.0,
            )
            if len(x) != _STATE:
                raise ValueError("state has fields of the wrong length")
            x = tuple([float(c) for c in x])
        out = _advance(
            x, self._params, self._gains, sw, sx, sy, sz, thrust_n, yaw_rate, armed, steps
        )
        result = _state_from_tuple(out)
        self._last = (result, out)
        return result

    def _set_load(self, payload_kg: float, force_n: Vector3) -> None:
        """Write a payload (kg) and an external force (N, ENU) into the kernel's parameters."""
        fx, fy, fz = (float(f) for f in force_n)
        if not (math.isfinite(payload_kg) and payload_kg >= 0.0):
            raise ValueError(f"payload_kg must be finite and >= 0, got {payload_kg}")
        if not all(math.isfinite(f) for f in (fx, fy, fz)):
            raise ValueError(f"force_n must be three finite numbers (ENU, N), got {force_n!r}")
        profile, params = self.profile, self._params
        mass = profile.mass_kg + payload_kg
        params[_MASS] = mass
        ratio = mass / profile.mass_kg
        params[_JX : _JZ + 1] = [j * ratio for j in profile.inertia_kg_m2]
        params[_FX : _FZ + 1] = (fx, fy, fz)
        self._load = (float(payload_kg), (fx, fy, fz))


def compile_kernels() -> None:
    """Compile (or load from numba's on-disk cache) the physics kernels now.

    Otherwise the first :meth:`Quadrotor.advance` of the process pays it: 2-4 s with
    a cold cache, 0.3-0.7 s from the on-disk cache on the 2-core reference machine
    (plus about 0.3-0.5 s to import numba).
    """
    params = np.zeros(_PARAMS)
    params[_MASS] = 1.0
    params[_JX : _JZ + 1] = 1.0
    params[_ARM] = params[_KYAW] = params[_FMAX] = params[_DT] = 1e-3
    params[_S0 : _S3 + 1] = 1.0
    x = (0.0,) * 6 + (1.0,) + (0.0,) * 10 + (1.0,)
    _advance(x, params, np.ones(13), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, 1)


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
        armed: bool,
        steps: int,
    ) -> tuple[float, ...]:
        """``steps`` physics steps from the state tuple ``x0`` (layout ``_STATE``), as a new tuple."""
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
                rx, ry, rz = rate_setpoint(qw, qx, qy, qz, sw, sx, sy, sz, yaw_rate, gains)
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
                if n0 + n1 + n2 + n3 + rest_force <= 0.0:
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


_advance = _make_advance(_helper_fingerprint())
