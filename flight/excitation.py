"""Identification inputs: a step put on top of a mission, to measure how the vehicle answers.

A mission's ``excitation:`` section (optional) asks the flight, once the mission runs, for one of:

* ``roll_step``: the roll the position controller asks for is replaced by ``amplitude_deg`` for
  ``duration_s``, then (``doublet: true``, the default) by ``-amplitude_deg`` for as long, so that
  the vehicle ends about where it was going; the collective thrust is raised by ``1 / cos`` of
  the extra tilt so that height holds. What is measured is the autopilot's attitude loop: the
  roll it reaches against the roll it was asked for.
* ``climb_step``: the reference height jumps by ``amplitude_m`` for ``duration_s`` and back, with
  no velocity or acceleration feed-forward. What is measured is the whole vertical loop: the
  stack's gains, the thrust path, the motors and the pose the stack flies on.

``start_s`` counts from the start of the mission (``mission_t_s`` in the samples), so a hover
mission with a long ``hold_s`` gives the step a still vehicle to start from. Both are pure
functions of the mission time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from flight.errors import ConfigError

__all__ = ["EXCITATION_KINDS", "ExcitationSpec", "excitation_from_mapping"]

EXCITATION_KINDS = ("roll_step", "climb_step")

_KEYS = {"kind", "start_s", "duration_s", "amplitude_deg", "amplitude_m", "doublet"}
_MAX_ROLL_DEG = 20.0
_MAX_CLIMB_M = 1.0
_MAX_ROLL_S = 1.5


@dataclass(frozen=True, slots=True)
class ExcitationSpec:
    """A validated ``excitation:`` section (see the module docstring)."""

    kind: Literal["roll_step", "climb_step"]
    start_s: float
    duration_s: float
    amplitude: float
    """Roll in radians (``roll_step``) or height in metres (``climb_step``)."""
    doublet: bool = True

    @property
    def end_s(self) -> float:
        """Mission time at which the input is over."""
        return self.start_s + self.duration_s * (2.0 if self.kind == "roll_step" and self.doublet else 1.0)

    def roll_rad(self, mission_t_s: float) -> float | None:
        """The roll to ask for at ``mission_t_s`` instead of the controller's, or None."""
        if self.kind != "roll_step":
            return None
        t = mission_t_s - self.start_s
        if t < 0.0 or mission_t_s >= self.end_s:
            return None
        return self.amplitude if t < self.duration_s else -self.amplitude

    def height_offset_m(self, mission_t_s: float) -> float:
        """What to add to the reference height at ``mission_t_s``."""
        if self.kind != "climb_step":
            return 0.0
        return self.amplitude if self.start_s <= mission_t_s < self.end_s else 0.0


def excitation_from_mapping(source: str, data: Any) -> ExcitationSpec | None:
    """Validate an ``excitation:`` section (None or absent: no excitation).

    Raises
    ------
    ConfigError
        Naming ``source``, the field and the fix.
    """
    if data is None:
        return None
    if not isinstance(data, Mapping):
        raise ConfigError(source, "excitation", f"expected a mapping, got {data!r}",
                          "write excitation: {kind: roll_step, start_s: 3, duration_s: 0.8, amplitude_deg: 6}")
    unknown = sorted(str(k) for k in data if k not in _KEYS)
    if unknown:
        raise ConfigError(source, f"excitation.{unknown[0]}", "unknown key", f"remove it or use one of: {', '.join(sorted(_KEYS))}")
    kind = data.get("kind")
    if kind not in EXCITATION_KINDS:
        raise ConfigError(source, "excitation.kind", f"{kind!r} is not one of {', '.join(EXCITATION_KINDS)}",
                          f"use one of {', '.join(EXCITATION_KINDS)}")
    amplitude_key, other_key = ("amplitude_deg", "amplitude_m") if kind == "roll_step" else ("amplitude_m", "amplitude_deg")
    if other_key in data:
        raise ConfigError(source, f"excitation.{other_key}", f"does not apply to {kind}", f"give {amplitude_key} instead")
    # The level a step starts from is read off the half second before it.
    start = _number(source, "excitation.start_s", data.get("start_s"), minimum=0.5, strict=False)
    # A roll step pushes the vehicle sideways open loop (6 deg: 1 m/s^2): 1.5 s of 20 deg moves it 4 m.
    longest = _MAX_ROLL_S if kind == "roll_step" else 30.0
    duration = _number(source, "excitation.duration_s", data.get("duration_s"), minimum=0.0, strict=True, maximum=longest)
    limit = _MAX_ROLL_DEG if kind == "roll_step" else _MAX_CLIMB_M
    amplitude = _number(source, f"excitation.{amplitude_key}", data.get(amplitude_key), minimum=-limit, strict=False,
                        maximum=limit)
    if amplitude == 0.0:
        raise ConfigError(source, f"excitation.{amplitude_key}", "is 0: no step", "give a step other than 0")
    doublet = data.get("doublet", True)
    if not isinstance(doublet, bool):
        raise ConfigError(source, "excitation.doublet", f"expected true or false, got {doublet!r}", "write doublet: true")
    if kind == "climb_step" and "doublet" in data:
        raise ConfigError(source, "excitation.doublet", "applies to roll_step only (a climb step returns by itself)",
                          "remove it")
    return ExcitationSpec(
        kind=kind,
        start_s=start,
        duration_s=duration,
        amplitude=math.radians(amplitude) if kind == "roll_step" else amplitude,
        doublet=doublet,
    )


def _number(source: str, field: str, value: Any, *, minimum: float, strict: bool, maximum: float = math.inf) -> float:
    if value is None:
        raise ConfigError(source, field, "missing", "add it")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, field, f"expected a number, got {value!r}", "write a plain number")
    number = float(value)
    if not math.isfinite(number) or number < minimum or (strict and number == minimum) or number > maximum:
        bound = f"{'>' if strict else '>='} {minimum:g} and <= {maximum:g}"
        raise ConfigError(source, field, f"must be {bound}, got {value!r}", f"use a value {bound}")
    return number
