"""The fault-injection section of a mission, ``emulator: faults:``, and its emulator options.

Parsed once, at the edge, into frozen dataclasses; a bad field raises
:class:`~flight.errors.ConfigError` naming the file, the field and the fix, and unknown
keys are rejected.  :func:`fault_options` turns the section into the ``sim-vehicle``
options of the same faults (an empty section gives none).  All of them are seeded by
``emulator.seed``; times are simulated seconds from the emulator's start::

    emulator:
      faults:
        link:                      # per datagram; up = offboard to vehicle, down = back
          loss: 0.1                # independent loss probability
          burst: [0.01, 5]         # Gilbert-Elliott: chance per datagram to start a burst, mean length
          delay_s: 0.01
          jitter_s: 0.005          # uniform in [-jitter, +jitter] on top of the delay (reorders)
          reorder: 0.0             # chance a datagram is held back behind the next
          duplicate: 0.0
          corrupt: 0.0             # one random byte changed
          direction: both          # both | up | down
        mocap:
          outliers: [0.01, 0.5]    # chance per frame, size in metres (random direction)
          jumps: [[12.0, 0.1, 0, 0]]          # from t on, every sample offset by dx, dy, dz (m, ENU)
          freezes: [[15.0, 0.3]]              # start, duration: the last pose repeated, fresh stamps
          latency_steps: [[20.0, 0.05]]       # t, latency_s from then on
          rate_steps: [[25.0, 50]]            # t, rate_hz from then on (at most emulator.mocap.rate_hz)
          body_offset_deg: [3.0, -1.5, 0.0]   # roll, pitch, yaw: the markers' frame set off the vehicle's
        vehicle:
          payloads: [[5.0, 0.05]]             # t, kg attached
          gusts: [[10.0, 1.0, 0.2, 0, 0]]     # start, duration, fx, fy, fz (N, world ENU)
          weak_motor: [2, 0.85]               # motor index 0-3, share of its thrust
          estimate_freezes: [[12.0, 5.0]]     # start, duration: the autopilot's horizontal estimate holds still
          estimate_resets: [[8.0, 0, 0, 0.5]] # t, dx, dy, dz: from t on its estimate moved that much (a reset)
          attitude_errors: [[0.0, 2.0, 0.0]]  # t, roll, pitch (deg, about world x and y): the autopilot's
                                              # attitude estimate tilted off the truth from t on
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from flight.errors import ConfigError

__all__ = [
    "LINK_DIRECTIONS",
    "FaultSpec",
    "LinkFaultSpec",
    "MocapFaultSpec",
    "VehicleFaultSpec",
    "fault_options",
    "faults_from_mapping",
]

LINK_DIRECTIONS = ("both", "up", "down")
"""Which way link faults act: both, up (offboard to vehicle), down (vehicle to offboard)."""

_MAX_DELAY_S = 10.0
"""Longest link delay, jitter or mocap latency accepted, s: beyond it nothing would fly."""


@dataclass(frozen=True, slots=True)
class LinkFaultSpec:
    """Faults of every datagram between the offboard side and the emulator (probabilities 0..1, s)."""

    loss: float = 0.0
    burst: tuple[float, float] | None = None
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder: float = 0.0
    duplicate: float = 0.0
    corrupt: float = 0.0
    direction: str = "both"


@dataclass(frozen=True, slots=True)
class MocapFaultSpec:
    """Faults of the motion capture: outliers ``(p, size_m)``, jumps ``(t, dx, dy, dz)``,
    freezes ``(start, duration)``, latency steps ``(t, s)``, rate steps ``(t, hz)``."""

    outliers: tuple[float, float] | None = None
    jumps: tuple[tuple[float, float, float, float], ...] = ()
    freezes: tuple[tuple[float, float], ...] = ()
    latency_steps: tuple[tuple[float, float], ...] = ()
    rate_steps: tuple[tuple[float, float], ...] = ()
    body_offset_deg: tuple[float, float, float] | None = None
    """``(roll, pitch, yaw)`` deg: every mocap attitude turned by this body-frame rotation."""


@dataclass(frozen=True, slots=True)
class VehicleFaultSpec:
    """Faults of the airframe: payloads ``(t, kg)``, gusts ``(start, duration, fx, fy, fz)``
    (N, world ENU), one weak motor ``(index, scale)``; and of its autopilot: windows
    ``(start, duration)`` in which its horizontal estimate (LOCAL_POSITION_NED) holds still."""

    payloads: tuple[tuple[float, float], ...] = ()
    gusts: tuple[tuple[float, float, float, float, float], ...] = ()
    weak_motor: tuple[int, float] | None = None
    estimate_freezes: tuple[tuple[float, float], ...] = ()
    estimate_resets: tuple[tuple[float, float, float, float], ...] = ()
    """``(t, dx, dy, dz)``: from ``t`` on the autopilot's estimate is moved that much more (ENU, m),
    in one step: its estimator's reset."""
    attitude_errors: tuple[tuple[float, float, float], ...] = ()
    """``(t, roll_deg, pitch_deg)``: from ``t`` on the autopilot's attitude estimate is tilted this
    much about the world's x and y; its loop holds the setpoint on it."""


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """Everything the emulator is asked to inject (all empty: a fault-free run)."""

    link: LinkFaultSpec = field(default_factory=LinkFaultSpec)
    mocap: MocapFaultSpec = field(default_factory=MocapFaultSpec)
    vehicle: VehicleFaultSpec = field(default_factory=VehicleFaultSpec)

    def options(self) -> list[str]:
        """The ``sim-vehicle`` options that inject these faults (:func:`fault_options`)."""
        return fault_options(self)


# One number's rule: (lowest, highest, whether the lowest itself is allowed, what it is).
_Rule = tuple[float, float, bool, str]
_ANY: _Rule = (-math.inf, math.inf, True, "any finite number")
_TIME: _Rule = (0.0, math.inf, True, "a time >= 0 s")
_DURATION: _Rule = (0.0, math.inf, False, "a duration > 0 s")
_PROBABILITY: _Rule = (0.0, 1.0, True, "a probability in [0, 1]")
_DELAY: _Rule = (0.0, _MAX_DELAY_S, True, f"seconds in [0, {_MAX_DELAY_S:g}]")
_TILT_DEG: _Rule = (-20.0, 20.0, True, "degrees in [-20, 20]")


def _number(src: str, name: str, value: Any, rule: _Rule) -> float:
    low, high, closed, what = rule
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(src, name, f"expected a number, got {value!r}", f"write {what}")
    number = float(value)
    if not math.isfinite(number) or number > high or number < low or (number == low and not closed):
        raise ConfigError(src, name, f"{value!r} is out of range", f"write {what}")
    return number


def _row(src: str, name: str, value: Any, rules: Sequence[_Rule], shape: str, example: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != len(rules):
        raise ConfigError(src, name, f"expected {shape}, got {value!r}", f"write e.g. {example}")
    return tuple(_number(src, f"{name}[{i}]", v, rule) for i, (v, rule) in enumerate(zip(value, rules, strict=True)))


def _rows(src: str, name: str, value: Any, rules: Sequence[_Rule], shape: str, example: str) -> tuple[tuple[float, ...], ...]:
    if value is None:
        return ()
    if not isinstance(value, (list, tuple)):
        raise ConfigError(src, name, f"expected a list of {shape}, got {value!r}", f"write e.g. [{example}]")
    return tuple(_row(src, f"{name}[{i}]", v, rules, shape, example) for i, v in enumerate(value))


def _section(src: str, data: Mapping[str, Any], key: str, prefix: str, known: tuple[str, ...]) -> Mapping[str, Any]:
    value = data.get(key)
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(src, prefix.rstrip("."), f"expected a mapping, got {value!r}", f"write {key}: {{...}} or an indented block")
    unknown = sorted(str(k) for k in value if k not in known)
    if unknown:
        raise ConfigError(src, prefix + unknown[0], "unknown key", f"remove it or use one of: {', '.join(known)}")
    return value


def faults_from_mapping(src: str, data: Mapping[str, Any] | None, *, mocap_rate_hz: float) -> FaultSpec:
    """Validate ``emulator.faults`` (``data``, ``None`` when absent) of the mission file ``src``.

    ``mocap_rate_hz`` is the mission's base mocap rate, the ceiling of a rate step.

    Raises
    ------
    ConfigError
        A field is of the wrong type, out of range or unknown.
    """
    if data is None:
        return FaultSpec()
    root = "emulator.faults"
    if not isinstance(data, Mapping):
        raise ConfigError(src, root, f"expected a mapping, got {data!r}", "write faults: with link:, mocap: or vehicle: beneath")
    unknown = sorted(str(k) for k in data if k not in ("link", "mocap", "vehicle"))
    if unknown:
        raise ConfigError(src, f"{root}.{unknown[0]}", "unknown key", "remove it or use one of: link, mocap, vehicle")
    return FaultSpec(
        link=_link(src, _section(src, data, "link", f"{root}.link.", tuple(LinkFaultSpec.__dataclass_fields__))),
        mocap=_mocap(src, _section(src, data, "mocap", f"{root}.mocap.", tuple(MocapFaultSpec.__dataclass_fields__)),
                     mocap_rate_hz),
        vehicle=_vehicle(src, _section(src, data, "vehicle", f"{root}.vehicle.", tuple(VehicleFaultSpec.__dataclass_fields__))),
    )


def _link(src: str, data: Mapping[str, Any]) -> LinkFaultSpec:
    p = "emulator.faults.link."

    def get(key: str, rule: _Rule) -> float:
        return 0.0 if data.get(key) is None else _number(src, p + key, data[key], rule)

    burst = None
    if data.get("burst") is not None:
        enter, mean = _row(src, p + "burst", data["burst"], (_PROBABILITY, (1.0, math.inf, True, "a mean length >= 1 datagram")),
                           "[enter, mean]", "[0.01, 5]")
        burst = (enter, mean)
    direction = data.get("direction", "both")
    if direction not in LINK_DIRECTIONS:
        raise ConfigError(src, p + "direction", f"{direction!r} is not one of {', '.join(LINK_DIRECTIONS)}",
                          "write direction: both, up (offboard to vehicle) or down (vehicle to offboard)")
    return LinkFaultSpec(loss=get("loss", _PROBABILITY), burst=burst, delay_s=get("delay_s", _DELAY),
                         jitter_s=get("jitter_s", _DELAY), reorder=get("reorder", _PROBABILITY),
                         duplicate=get("duplicate", _PROBABILITY), corrupt=get("corrupt", _PROBABILITY),
                         direction=str(direction))


def _mocap(src: str, data: Mapping[str, Any], rate_hz: float) -> MocapFaultSpec:
    p = "emulator.faults.mocap."
    outliers = None
    if data.get("outliers") is not None:
        prob, size = _row(src, p + "outliers", data["outliers"], (_PROBABILITY, (0.0, 100.0, False, "a size in (0, 100] m")),
                          "[p, size_m]", "[0.01, 0.5]")
        outliers = (prob, size)
    rate: _Rule = (1.0, rate_hz, True, f"a rate in [1, {rate_hz:g}] Hz (emulator.mocap.rate_hz, the tick rate, is the ceiling)")
    return MocapFaultSpec(
        outliers=outliers,
        jumps=_rows(src, p + "jumps", data.get("jumps"), (_TIME, _ANY, _ANY, _ANY), "[t, dx, dy, dz]", "[12.0, 0.1, 0.0, 0.0]"),  # type: ignore[arg-type]
        freezes=_rows(src, p + "freezes", data.get("freezes"), (_TIME, _DURATION), "[start, duration]", "[15.0, 0.3]"),  # type: ignore[arg-type]
        latency_steps=_rows(src, p + "latency_steps", data.get("latency_steps"), (_TIME, _DELAY), "[t, latency_s]", "[20.0, 0.05]"),  # type: ignore[arg-type]
        rate_steps=_rows(src, p + "rate_steps", data.get("rate_steps"), (_TIME, rate), "[t, rate_hz]", "[25.0, 50]"),  # type: ignore[arg-type]
        body_offset_deg=None if data.get("body_offset_deg") is None else _row(  # type: ignore[arg-type]
            src, p + "body_offset_deg", data["body_offset_deg"], (_TILT_DEG, _TILT_DEG, _TILT_DEG),
            "[roll_deg, pitch_deg, yaw_deg]", "[3.0, -1.5, 0.0]"),
    )


def _vehicle(src: str, data: Mapping[str, Any]) -> VehicleFaultSpec:
    p = "emulator.faults.vehicle."
    weak = None
    if data.get("weak_motor") is not None:
        raw = data["weak_motor"]
        index = raw[0] if isinstance(raw, (list, tuple)) and len(raw) == 2 else None
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index <= 3:
            raise ConfigError(src, p + "weak_motor", f"expected [index, scale] with index 0, 1, 2 or 3, got {raw!r}",
                              "write e.g. [2, 0.85] (0 front-right, 1 rear-left, 2 front-left, 3 rear-right)")
        weak = (index, _number(src, p + "weak_motor[1]", raw[1], (0.0, 1.0, False, "a share of thrust in (0, 1]")))
    return VehicleFaultSpec(
        payloads=_rows(src, p + "payloads", data.get("payloads"),  # type: ignore[arg-type]
                       (_TIME, (0.0, math.inf, False, "a mass > 0 kg")), "[t, kg]", "[5.0, 0.05]"),
        gusts=_rows(src, p + "gusts", data.get("gusts"), (_TIME, _DURATION, _ANY, _ANY, _ANY),  # type: ignore[arg-type]
                    "[start, duration, fx, fy, fz]", "[10.0, 1.0, 0.2, 0.0, 0.0]"),
        weak_motor=weak,
        estimate_freezes=_rows(src, p + "estimate_freezes", data.get("estimate_freezes"), (_TIME, _DURATION),  # type: ignore[arg-type]
                               "[start, duration]", "[12.0, 5.0]"),
        estimate_resets=_rows(src, p + "estimate_resets", data.get("estimate_resets"),  # type: ignore[arg-type]
                              (_TIME, _ANY, _ANY, _ANY), "[t, dx, dy, dz]", "[8.0, 0.0, 0.0, 0.5]"),
        attitude_errors=_rows(src, p + "attitude_errors", data.get("attitude_errors"),  # type: ignore[arg-type]
                              (_TIME, _TILT_DEG, _TILT_DEG), "[t, roll_deg, pitch_deg]", "[0.0, 2.0, 0.0]"),
    )


def fault_options(spec: FaultSpec) -> list[str]:
    """The ``sim-vehicle`` options that inject ``spec`` (none for a fault-free spec)."""
    args: list[str] = []
    link = spec.link
    for option, value in (("--link-loss", link.loss), ("--link-delay", link.delay_s), ("--link-jitter", link.jitter_s),
                          ("--link-reorder", link.reorder), ("--link-duplicate", link.duplicate),
                          ("--link-corrupt", link.corrupt)):  # fmt: skip
        if value:
            args += [option, repr(value)]
    if link.burst is not None:
        args += ["--link-burst", f"{link.burst[0]!r}:{link.burst[1]!r}"]
    if link.direction != "both":
        args += ["--link-direction", link.direction]
    mocap = spec.mocap
    if mocap.outliers is not None:
        args += ["--mocap-outliers", f"{mocap.outliers[0]!r}:{mocap.outliers[1]!r}"]
    if mocap.body_offset_deg is not None:
        args.append("--mocap-body-offset=" + ",".join(repr(a) for a in mocap.body_offset_deg))
    for t, dx, dy, dz in mocap.jumps:
        args.append(f"--mocap-jump={t!r}:{dx!r},{dy!r},{dz!r}")  # '=' keeps a leading minus a value
    for option, rows in (("--mocap-freeze", mocap.freezes), ("--mocap-latency-step", mocap.latency_steps),
                         ("--mocap-rate-step", mocap.rate_steps), ("--payload", spec.vehicle.payloads),
                         ("--estimate-freeze", spec.vehicle.estimate_freezes)):  # fmt: skip
        for a, b in rows:
            args += [option, f"{a!r}:{b!r}"]
    for t, dx, dy, dz in spec.vehicle.estimate_resets:
        args.append(f"--estimate-reset={t!r}:{dx!r},{dy!r},{dz!r}")
    for t, roll, pitch in spec.vehicle.attitude_errors:
        args.append(f"--attitude-error={t!r}:{roll!r},{pitch!r}")
    for start, duration, fx, fy, fz in spec.vehicle.gusts:
        args.append(f"--gust={start!r}:{duration!r}:{fx!r},{fy!r},{fz!r}")
    if spec.vehicle.weak_motor is not None:
        args += ["--weak-motor", f"{spec.vehicle.weak_motor[0]}:{spec.vehicle.weak_motor[1]!r}"]
    return args
