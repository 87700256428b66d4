"""The emulated quadrotor with its onboard attitude loop, as a pure step function.

:class:`Quadrotor` checks its arguments, keeps the kernel's parameters (the airframe,
wind, a weak motor, a payload, a gust) and steps the compiled kernel
(:mod:`sim_vehicle.physics_kernel`, where the physics step itself is described: attitude
loop, mixer, rotor lag, RK4, ground contact).  The state and setpoint types live in
:mod:`sim_vehicle.vehicle_state`.

Frames and units: world ENU (z up), body FLU, SI units, quaternions ``(w, x, y, z)``
rotating body vectors into the world.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from flight.frames import Vector3
from flight.vehicle import VehicleProfile
from sim_vehicle.attitude import AttitudeGains
from sim_vehicle.physics_kernel import (
    STATE_SIZE,
    integrate,
    kernel_params,
    set_load,
)
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

__all__ = ["MIN_PHYSICS_RATE_HZ", "Quadrotor"]

MIN_PHYSICS_RATE_HZ = 500.0
"""Slowest physics rate accepted, Hz (the floor the attitude loop is tuned for)."""


def _state_builder() -> Callable[[tuple[float, ...]], RigidBodyState]:
    """A function making the :class:`RigidBodyState` of a kernel state tuple (layout :data:`~sim_vehicle.physics_kernel.STATE_SIZE`).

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
    :func:`~sim_vehicle.physics_kernel.compile_kernels` at start-up to pay that cost up front.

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
    liftoff_speed_m_s:
        A vehicle lifting off stays on the floor until its climb rate reaches this
        (ArduPilot SITL's ground contact, :mod:`sim_vehicle.physics_kernel`); 0: it
        leaves in the first step its thrust exceeds its weight.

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
        liftoff_speed_m_s: float = 0.0,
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
        if not (math.isfinite(liftoff_speed_m_s) and liftoff_speed_m_s >= 0.0):
            raise ValueError(f"liftoff_speed_m_s must be a finite speed >= 0, got {liftoff_speed_m_s!r}")
        self.motor_scale: tuple[float, float, float, float] = (scale[0], scale[1], scale[2], scale[3])
        self.profile = profile
        self.physics_rate_hz = float(physics_rate_hz)
        self.wind_m_s: Vector3 = wind
        self.gains = gains if gains is not None else AttitudeGains.for_profile(profile)
        self._params = kernel_params(profile, wind, self.motor_scale, 1.0 / self.physics_rate_hz, liftoff_speed_m_s)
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
            ffx = ffy = ffz = 0.0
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
            if setpoint.body_rate_rad_s is None:
                ffx = ffy = ffz = 0.0
            else:
                ffx, ffy, ffz = (float(w) for w in setpoint.body_rate_rad_s)
                if not (math.isfinite(ffx) and math.isfinite(ffy) and math.isfinite(ffz)):
                    raise ValueError(f"setpoint body rates must be finite, got {setpoint.body_rate_rad_s}")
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
            if len(x) != STATE_SIZE:
                raise ValueError("state has fields of the wrong length")
            x = tuple([float(c) for c in x])
        out = integrate(
            x, self._params, self._gains, sw, sx, sy, sz, thrust_n, yaw_rate, ffx, ffy, ffz, armed, steps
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
        set_load(self._params, self.profile, payload_kg, (fx, fy, fz))
        self._load = (float(payload_kg), (fx, fy, fz))
