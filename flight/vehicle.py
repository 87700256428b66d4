"""Vehicle profiles: what a quadrotor is, physically, and what it may be asked to do.

A profile is built from a mapping (:func:`vehicle_from_mapping`; :mod:`flight.files` reads the
YAML files, the bundled ones from ``flight/vehicles/``).  The
offboard side uses it for the mass it *believes*, the thrust curve that maps
newtons to the normalized thrust of SET_ATTITUDE_TARGET, and the limits a
trajectory must respect.  The emulator uses the same profile as the vehicle's
truth, optionally with a different true mass (the seed had no scale to weigh
its quadrotor).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flight.errors import ConfigError

__all__ = [
    "GRAVITY_M_S2",
    "VehicleLimits",
    "VehicleProfile",
    "vehicle_from_mapping",
]

GRAVITY_M_S2 = 9.81
"""Standard gravity used throughout the stack (the seed's g), m/s^2."""


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """What a trajectory may ask of the vehicle.

    Attributes
    ----------
    max_tilt_deg:
        Largest roll/pitch the controller may command, degrees.
    max_speed_m_s:
        Largest speed a trajectory may plan, m/s.
    thrust_margin:
        Fraction of ``max_thrust_n`` a trajectory may plan to use (0..1]; the
        rest is kept for the feedback loop.
    """

    max_tilt_deg: float = 35.0
    max_speed_m_s: float = 3.0
    thrust_margin: float = 0.8


@dataclass(frozen=True, slots=True)
class VehicleProfile:
    """A quadrotor airframe.  Units are SI; axes are body FLU.

    Attributes
    ----------
    name:
        Profile name (``nano``, ``px4_quad``, or the file stem).
    mass_kg:
        Mass, kg.
    inertia_kg_m2:
        Principal moments of inertia (Ixx, Iyy, Izz), kg m^2.
    arm_length_m:
        Centre-to-rotor distance, m (X configuration).
    max_thrust_n:
        Total thrust of all rotors at normalized command 1.0, N.
    thrust_model_factor:
        Curvature of the thrust curve, PX4's ``THR_MDL_FAC``:
        ``F = max_thrust_n * ((1 - k) u + k u^2)`` for normalized command ``u``.
    motor_time_constant_s:
        First-order lag of each rotor's thrust, s.
    yaw_torque_per_thrust_m:
        Reaction torque per newton of rotor thrust, N m / N.
    drag_coefficient_n_s_m:
        Linear aerodynamic drag per world axis, N per m/s.
    attitude_time_constant_s:
        Closed-loop time constant of the onboard attitude controller, s.
    limits:
        Planning limits.
    flight_volume_m:
        Allowed box ``[xmin, xmax, ymin, ymax, zmin, zmax]`` in the ENU world, m.
    controller:
        The position controller tuned for this airframe, in a mission's
        ``controller`` form (``kind``, ``gains``, ``integral``); a mission with
        ``controller: vehicle`` (the seed missions) flies it.  ``None``: the
        seed's hardware gains.  Validated where a mission resolves it.
    """

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    arm_length_m: float
    max_thrust_n: float
    thrust_model_factor: float
    motor_time_constant_s: float
    yaw_torque_per_thrust_m: float
    drag_coefficient_n_s_m: tuple[float, float, float]
    attitude_time_constant_s: float
    limits: VehicleLimits
    flight_volume_m: tuple[float, float, float, float, float, float]
    controller: Mapping[str, Any] | None = dataclasses.field(default=None, compare=False, hash=False)

    def thrust_n(self, normalized: float) -> float:
        """Total thrust in newtons produced by a normalized command ``u`` in [0, 1]."""
        u = min(max(normalized, 0.0), 1.0)
        k = self.thrust_model_factor
        return self.max_thrust_n * ((1.0 - k) * u + k * u * u)

    def normalized_thrust(self, thrust_n: float) -> float:
        """Normalized command in [0, 1] that produces ``thrust_n`` newtons (inverse curve).

        Thrust outside what the rotors can make is clipped to 0 or 1.
        """
        f = min(max(thrust_n / self.max_thrust_n, 0.0), 1.0)
        k = self.thrust_model_factor
        if k < 1e-9:
            return f
        b = 1.0 - k
        return (-b + math.sqrt(b * b + 4.0 * k * f)) / (2.0 * k)

    @property
    def hover_thrust(self) -> float:
        """Normalized command that holds the vehicle's mass against gravity."""
        return self.normalized_thrust(self.mass_kg * GRAVITY_M_S2)

    def with_mass(self, mass_kg: float) -> VehicleProfile:
        """The same airframe with another mass (for example, the emulator's truth)."""
        return dataclasses.replace(self, mass_kg=mass_kg)

    def contains(self, point_m: tuple[float, float, float] | Any) -> bool:
        """Whether an ENU point lies inside the flight volume (bounds included)."""
        x0, x1, y0, y1, z0, z1 = self.flight_volume_m
        x, y, z = (float(v) for v in point_m)
        return x0 <= x <= x1 and y0 <= y <= y1 and z0 <= z <= z1


_FIELDS = {f.name for f in dataclasses.fields(VehicleProfile)}
_LIMIT_FIELDS = {f.name for f in dataclasses.fields(VehicleLimits)}


def _number(source: str, field: str, value: Any, *, positive: bool = True, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, field, f"expected a number, got {value!r}", "write a plain number")
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(source, field, f"{value!r} is not finite", "write a finite number")
    if positive and (number < 0 or (number == 0 and not allow_zero)):
        raise ConfigError(source, field, f"must be {'>= 0' if allow_zero else '> 0'}, got {number}", "use a positive value")
    return number


def _vector(source: str, field: str, value: Any, length: int, *, positive: bool = True, allow_zero: bool = False) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ConfigError(source, field, f"expected a list of {length} numbers, got {value!r}", f"write [{', '.join(['...'] * length)}]")
    return tuple(_number(source, f"{field}[{i}]", v, positive=positive, allow_zero=allow_zero) for i, v in enumerate(value))


def _controller_mapping(source: str, value: Any) -> Mapping[str, Any] | None:
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise ConfigError(source, "controller", f"expected a mapping, got {value!r}",
                          "write controller: {kind: pd, gains: {kp: [x, y, z], kd: [x, y, z]}}")
    return dict(value)


def vehicle_from_mapping(data: Mapping[str, Any], source: str) -> VehicleProfile:
    """Build a profile from an already-parsed mapping; ``source`` names it in errors."""
    unknown = sorted(set(data) - _FIELDS)
    if unknown:
        raise ConfigError(source, unknown[0], "unknown field", f"remove it; known fields are {', '.join(sorted(_FIELDS))}")
    missing = sorted(_FIELDS - set(data) - {"limits", "name", "controller"})
    if missing:
        raise ConfigError(source, missing[0], "missing field", "add it (see flight/vehicles/nano.yaml)")
    limits_raw = data.get("limits", {}) or {}
    if not isinstance(limits_raw, Mapping):
        raise ConfigError(source, "limits", "expected a mapping", "write limits: {max_tilt_deg: 35, ...}")
    unknown = sorted(set(limits_raw) - _LIMIT_FIELDS)
    if unknown:
        raise ConfigError(source, f"limits.{unknown[0]}", "unknown field", f"known fields are {', '.join(sorted(_LIMIT_FIELDS))}")
    limits = VehicleLimits(**{k: _number(source, f"limits.{k}", v) for k, v in limits_raw.items()})
    if not 0 < limits.max_tilt_deg < 90:
        raise ConfigError(source, "limits.max_tilt_deg", f"must be between 0 and 90, got {limits.max_tilt_deg}", "use e.g. 35")
    if not 0 < limits.thrust_margin <= 1:
        raise ConfigError(source, "limits.thrust_margin", f"must be in (0, 1], got {limits.thrust_margin}", "use e.g. 0.8")
    volume = _vector(source, "flight_volume_m", data["flight_volume_m"], 6, positive=False)
    if not (volume[0] < volume[1] and volume[2] < volume[3] and volume[4] < volume[5]):
        raise ConfigError(source, "flight_volume_m", f"each min must be below its max, got {list(volume)}", "write [xmin, xmax, ymin, ymax, zmin, zmax]")
    name = data.get("name", _stem(source))
    if not isinstance(name, str) or not name:
        raise ConfigError(source, "name", f"expected a non-empty string, got {name!r}", "write name: my_quad")
    profile = VehicleProfile(
        name=name,
        mass_kg=_number(source, "mass_kg", data["mass_kg"]),
        inertia_kg_m2=_vector(source, "inertia_kg_m2", data["inertia_kg_m2"], 3),  # type: ignore[arg-type]
        arm_length_m=_number(source, "arm_length_m", data["arm_length_m"]),
        max_thrust_n=_number(source, "max_thrust_n", data["max_thrust_n"]),
        thrust_model_factor=_number(source, "thrust_model_factor", data["thrust_model_factor"], allow_zero=True),
        motor_time_constant_s=_number(source, "motor_time_constant_s", data["motor_time_constant_s"]),
        yaw_torque_per_thrust_m=_number(source, "yaw_torque_per_thrust_m", data["yaw_torque_per_thrust_m"]),
        drag_coefficient_n_s_m=_vector(source, "drag_coefficient_n_s_m", data["drag_coefficient_n_s_m"], 3, allow_zero=True),  # type: ignore[arg-type]
        attitude_time_constant_s=_number(source, "attitude_time_constant_s", data["attitude_time_constant_s"]),
        limits=limits,
        flight_volume_m=volume,  # type: ignore[arg-type]
        controller=_controller_mapping(source, data.get("controller")),
    )
    if profile.thrust_model_factor > 1:
        raise ConfigError(source, "thrust_model_factor", f"must be in [0, 1], got {profile.thrust_model_factor}", "use PX4's THR_MDL_FAC, e.g. 0.3")
    if profile.max_thrust_n <= profile.mass_kg * GRAVITY_M_S2:
        raise ConfigError(
            source,
            "max_thrust_n",
            f"{profile.max_thrust_n} N cannot lift {profile.mass_kg} kg ({profile.mass_kg * GRAVITY_M_S2:.2f} N needed)",
            "raise max_thrust_n or lower mass_kg",
        )
    return profile


def _stem(source: str) -> str:
    """A file name without folder and suffix (``a/b/quad.yaml`` -> ``quad``), on the text alone."""
    base = source.replace("\\", "/").rsplit("/", 1)[-1]
    head, dot, _ = base.rpartition(".")
    return head if dot and head else base
