"""Mission files: YAML parsed once, at the edge, into frozen dataclasses.

Every field is checked before anything arms; a bad one raises
:class:`~flight.errors.ConfigError` naming the file, the field and the fix.
Unknown keys are rejected (a typo must not silently fall back to a default).

A mission, with every section and its defaults (see ``missions/*.yaml``)::

    name: trajectory1             # default: the file name
    description: ...              # free text
    vehicle: nano                 # bundled profile name, or a profile YAML path
    controller:                   # or controller: vehicle, the one tuned in the vehicle profile
      kind: pd                    # pd: the seed's law, eqs. (2), (3), (7); geometric: exact
                                  # thrust vector + attitude, with integral action
      gains: seed_hardware        # seed_hardware | seed_simulation | {kp: [..], kd: [..]}
      integral: {ki: [0, 0, 4], limit_m_s2: 2.0}   # geometric only
      bias_compensation: false    # true: cancel the acceleration bias the estimator learns
                                  # (hover thrust, mass, drag); false: the seed's law exactly
      drag_compensation: false    # true: cancel the vehicle profile's drag at the reference speed
      attitude_offset_compensation: false  # true: with a mocap pose, learn the tilt the autopilot
                                  # holds off its commands (its attitude estimate's error) and cancel it
      attitude_lead: false        # true: lead the autopilot's attitude loop (the vehicle profile's
                                  # attitude_time_constant_s) so its tilt follows as a 0.05 s loop would
      estimate_bias_noise_m_s2_per_sqrt_s: null  # with the autopilot's estimate as pose: how fast
                                  # the learned bias may change, m/s^2 per sqrt(s) (null: the
                                  # estimator's 0.1); needs bias_compensation
    route:
      waypoints: [[x, y, z], ...] # ENU, m, at least two (optionally with a world to check against)
      # or: world: worlds/maze.yaml, start: [x, y, z], goal: [x, y, z],
      #     planner: astar | dijkstra, resolution_m: 0.1, margin_m: 0.2
    filter:
      method: chord               # chord (keeps curves, drops straight runs) | seed (Section III)
                                  # | line_of_sight (planned routes) | none
      tolerance_m: 0.02           # chord: largest deviation of a dropped point from the chord
      epsilon: 0.01               # seed: second-difference threshold
    trajectory:
      kind: quintic               # quintic | cubic | minsnap
      speed_m_s: 0.5              # average speed; or segment_time_s, or segment_times_s,
      allocation: speed           #   or allocation: limits (trapezoid from the vehicle's limits)
      time_scaling: off           # off: refuse an infeasible trajectory; auto: stretch time
      yaw_rad: 0.0                # default: hold the heading the vehicle stands at on take-off
    takeoff_speed_m_s: 0.5
    hold_s: 2.0                   # hold the last waypoint before landing
    land_speed_m_s: 0.3
    pose_timeout_s: 0.5           # coast on prediction this long, then fail safe
    excitation:                   # optional identification input (flight/excitation.py)
      kind: roll_step             # roll_step (amplitude_deg, doublet) | climb_step (amplitude_m)
      start_s: 4.0                # mission time of the step
      duration_s: 0.8
      amplitude_deg: 6.0
    emulator:                     # only used when flight starts the bundled emulator
      seed: 0
      true_mass_kg: null          # the vehicle's real mass, if unlike the profile's
      physics_rate_hz: 1000
      mocap: {rate_hz: 100, position_noise_m: 0.002, attitude_noise_rad: 0.002,
              latency_s: 0.01, dropout_probability: 0.0, dropout_mean_s: 0.1,
              scheduled_dropouts: [[28.0, 0.4]]}
      setpoint_timeout_s: 1.0
      start_m: null               # default: below the first waypoint, on the floor
      faults: {link: {...}, mocap: {...}, vehicle: {...}}   # fault injection: see flight/faults.py
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from flight.control.controllers import (
    LEAD_RESPONSE_S,
    SEED_HARDWARE_GAINS,
    SEED_SIMULATION_GAINS,
    Gains,
    IntegralGains,
)
from flight.errors import ConfigError
from flight.excitation import ExcitationSpec, excitation_from_mapping
from flight.faults import FaultSpec, faults_from_mapping
from flight.files import load_vehicle
from flight.frames import Vector3
from flight.vehicle import VehicleProfile

__all__ = [
    "ControllerSpec",
    "EmulatorSpec",
    "FilterSpec",
    "Mission",
    "MocapSpec",
    "RouteSpec",
    "TrajectorySpec",
    "load_mission",
    "mission_from_mapping",
    "vehicle_controller",
]

TRAJECTORY_KINDS = ("quintic", "cubic", "minsnap")
FILTER_METHODS = ("chord", "seed", "line_of_sight", "none")
ALLOCATIONS = ("speed", "limits")
TIME_SCALINGS = ("off", "auto")
PLANNERS = ("astar", "dijkstra")


@dataclass(frozen=True, slots=True)
class ControllerSpec:
    """Which position controller (``pd``: the seed's law; ``geometric``: nonlinear with
    integral action), with which gains."""

    kind: str
    gains: Gains
    integral: IntegralGains = field(default_factory=IntegralGains)
    bias_compensation: bool = False
    drag_compensation: bool = False
    attitude_offset_compensation: bool = False
    """With a mocap pose: learn the tilt the autopilot holds off its commands and cancel it
    (:mod:`flight.control.attitude_offset`)."""
    attitude_lead: bool = False
    """Lead the autopilot's attitude loop, whose time constant is the vehicle profile's
    (:class:`flight.control.controllers.AttitudeLead`); not on a flight with an excitation, which
    measures the autopilot's loop from a quiet hover."""
    estimate_bias_noise_m_s2_per_sqrt_s: float | None = None
    """With the autopilot's estimate as pose, how fast the learned bias may change (the
    estimator's random walk, :attr:`flight.control.estimation.EstimatorConfig.bias_noise_m_s2_per_sqrt_s`);
    None: the estimator's default.  Needs ``bias_compensation``."""


@dataclass(frozen=True, slots=True)
class RouteSpec:
    """Either explicit waypoints, or a world with a start and a goal to plan between."""

    waypoints_m: tuple[Vector3, ...] | None
    world: Path | None = None
    start_m: Vector3 | None = None
    goal_m: Vector3 | None = None
    planner: str = "astar"
    resolution_m: float = 0.1
    margin_m: float = 0.2


@dataclass(frozen=True, slots=True)
class FilterSpec:
    """Waypoint filter: chord tolerance ``tolerance_m`` (m), the seed's rule with ``epsilon`` (m),
    line of sight on the grid (planned routes), or none."""

    method: str = "chord"
    epsilon: float = 0.01
    tolerance_m: float = 0.02


@dataclass(frozen=True, slots=True)
class TrajectorySpec:
    """Trajectory kind and timing: average speed (m/s), one segment time, or one per segment (s)."""

    kind: str = "quintic"
    speed_m_s: float | None = 0.5
    segment_times_s: tuple[float, ...] | None = None
    segment_time_s: float | None = None
    yaw_rad: float | None = None
    """The heading flown, ENU rad; None (not given): the heading the vehicle stands at when it takes off."""
    allocation: str = "speed"
    time_scaling: Literal["auto", "off"] = "off"


@dataclass(frozen=True, slots=True)
class MocapSpec:
    """Motion-capture model of the bundled emulator (see ``sim-vehicle --help``)."""

    rate_hz: float = 100.0
    position_noise_m: float = 0.002
    attitude_noise_rad: float = 0.002
    latency_s: float = 0.010
    dropout_probability: float = 0.0
    dropout_mean_s: float = 0.1
    scheduled_dropouts: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True, slots=True)
class EmulatorSpec:
    """How the bundled emulator is started for this mission."""

    seed: int = 0
    true_mass_kg: float | None = None
    physics_rate_hz: float = 1000.0
    mocap: MocapSpec = MocapSpec()
    setpoint_timeout_s: float = 1.0
    start_m: Vector3 | None = None
    faults: FaultSpec = field(default_factory=FaultSpec)


@dataclass(frozen=True, slots=True)
class Mission:
    """A validated mission.  ``source`` is the file it came from (for messages)."""

    name: str
    description: str
    source: Path
    vehicle: VehicleProfile
    vehicle_ref: str
    controller: ControllerSpec
    route: RouteSpec
    filter: FilterSpec
    trajectory: TrajectorySpec
    takeoff_speed_m_s: float
    hold_s: float
    land_speed_m_s: float
    pose_timeout_s: float
    emulator: EmulatorSpec
    raw: Mapping[str, Any]
    excitation: ExcitationSpec | None = None

    def with_vehicle(self, vehicle: VehicleProfile, ref: str) -> Mission:
        """The same mission flown on another airframe (``--vehicle``), with its
        controller where the mission says ``controller: vehicle``."""
        import dataclasses

        controller = self.controller
        if self.raw.get("controller") == "vehicle":
            controller = vehicle_controller(vehicle, ref)
        else:
            check_controller_fits(controller, vehicle, f"{self.source} with vehicle {ref}")
        return dataclasses.replace(self, vehicle=vehicle, vehicle_ref=ref, controller=controller)


class _Reader:
    """Typed access to one mapping of the file, with the error text built in."""

    def __init__(self, source: str, data: Mapping[str, Any], prefix: str, known: set[str]) -> None:
        self.source, self.data, self.prefix = source, data, prefix
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise ConfigError(source, self.field(unknown[0]), "unknown key", f"remove it or use one of: {', '.join(sorted(known))}")

    def field(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    def number(self, key: str, default: float | None, *, minimum: float = 0.0, strict: bool = True, maximum: float = math.inf) -> float:
        if not self.has(key):
            if default is None:
                raise ConfigError(self.source, self.field(key), "missing", "add it")
            return default
        return _number(self.source, self.field(key), self.data[key], minimum=minimum, strict=strict, maximum=maximum)

    def text(self, key: str, default: str, choices: tuple[str, ...] | None = None) -> str:
        value = self.data.get(key, default)
        if not isinstance(value, str):
            raise ConfigError(self.source, self.field(key), f"expected text, got {value!r}", f"write {key}: {default}")
        if choices is not None and value not in choices:
            raise ConfigError(self.source, self.field(key), f"'{value}' is not one of {', '.join(choices)}", f"use one of {', '.join(choices)}")
        return value

    def mapping(self, key: str) -> Mapping[str, Any]:
        value = self.data.get(key)
        if value is None:
            return {}
        if not isinstance(value, Mapping):
            raise ConfigError(self.source, self.field(key), f"expected a mapping, got {value!r}", f"write {key}: {{...}} or an indented block")
        return value


def _number(source: str, field: str, value: Any, *, minimum: float = 0.0, strict: bool = True, maximum: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, field, f"expected a number, got {value!r}", "write a plain number")
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(source, field, f"{value!r} is not finite", "write a finite number")
    if number < minimum or (strict and number == minimum) or number > maximum:
        bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
        if maximum < math.inf:
            bound += f" and <= {maximum:g}"
        raise ConfigError(source, field, f"must be {bound}, got {number:g}", f"use a value {bound}")
    return number


def _point(source: str, field: str, value: Any) -> Vector3:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(source, field, f"expected [x, y, z] in metres, got {value!r}", "write three numbers, e.g. [0.0, 0.0, 1.0]")
    return tuple(_number(source, f"{field}[{i}]", v, minimum=-math.inf) for i, v in enumerate(value))  # type: ignore[return-value]


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file.

    Raises
    ------
    ConfigError
        The file is missing, is not YAML, or any field is wrong.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read the mission file ({exc.strerror})", "check the path") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(str(path), "", f"not valid YAML{where}", "fix the YAML syntax") from exc
    if not isinstance(data, Mapping):
        raise ConfigError(str(path), "", "a mission must be a mapping of sections", "see missions/hover.yaml")
    return mission_from_mapping(data, path)


_TOP = {"name", "description", "vehicle", "controller", "route", "filter", "trajectory", "takeoff_speed_m_s",
        "hold_s", "land_speed_m_s", "pose_timeout_s", "emulator", "excitation"}


def mission_from_mapping(data: Mapping[str, Any], path: Path, *, vehicle: VehicleProfile | None = None) -> Mission:
    """Validate an already-parsed mission; ``path`` names it in errors and anchors relative paths.

    ``vehicle`` replaces the profile the mission names (``flight plan --world``
    plans on a map's own bounds).
    """
    src = str(path)
    top = _Reader(src, data, "", _TOP)
    vehicle_ref = top.text("vehicle", "nano")
    if vehicle is None:
        try:
            vehicle = load_vehicle(vehicle_ref, relative_to=path.parent)
        except ConfigError as exc:
            inner = f"{exc.source}: {exc.field}" if exc.field and exc.field != "vehicle" else exc.source
            raise ConfigError(src, "vehicle", f"{inner}: {exc.problem}", exc.fix) from exc
    if data.get("controller") == "vehicle":
        controller = vehicle_controller(vehicle, vehicle_ref)
    else:
        controller = _controller(src, top.mapping("controller"))
        check_controller_fits(controller, vehicle, src)
    route = _route(src, top.mapping("route"), path.parent)
    filt = _filter(src, top.mapping("filter"))
    trajectory = _trajectory(src, top.mapping("trajectory"), route)
    emulator = _emulator(src, top.mapping("emulator"))
    mission = Mission(
        name=top.text("name", path.stem),
        description=top.text("description", ""),
        source=path,
        vehicle=vehicle,
        vehicle_ref=vehicle_ref,
        controller=controller,
        route=route,
        filter=filt,
        trajectory=trajectory,
        takeoff_speed_m_s=top.number("takeoff_speed_m_s", 0.5),
        hold_s=top.number("hold_s", 2.0, strict=False),
        land_speed_m_s=top.number("land_speed_m_s", 0.3),
        pose_timeout_s=top.number("pose_timeout_s", 0.5, maximum=10.0),  # longer blind coasting is no failsafe
        emulator=emulator,
        raw=data,
        excitation=excitation_from_mapping(src, data.get("excitation")),
    )
    check_flight_volume(mission)
    return mission


def check_flight_volume(mission: Mission, source: str | None = None) -> None:
    """Every waypoint (and the start and goal) must lie inside the vehicle's flight volume."""
    src = source or str(mission.source)
    x0, x1, y0, y1, z0, z1 = mission.vehicle.flight_volume_m
    points: list[tuple[str, Vector3]] = []
    if mission.route.waypoints_m is not None:
        points += [(f"route.waypoints[{i}]", p) for i, p in enumerate(mission.route.waypoints_m)]
    for key in ("start_m", "goal_m"):
        value = getattr(mission.route, key)
        if value is not None:
            points.append((f"route.{key[:-2]}", value))
    for where, p in points:
        if not mission.vehicle.contains(p):
            raise ConfigError(
                src,
                where,
                f"{list(p)} is outside the flight volume of vehicle '{mission.vehicle.name}' "
                f"(x {x0:g}..{x1:g}, y {y0:g}..{y1:g}, z {z0:g}..{z1:g} m)",
                "move the point inside, or fly a vehicle profile with a larger flight_volume_m",
            )


def vehicle_controller(vehicle: VehicleProfile, ref: str) -> ControllerSpec:
    """The controller tuned for ``vehicle`` (its profile's ``controller``), else the seed's hardware PD."""
    if vehicle.controller is None:
        return ControllerSpec("pd", SEED_HARDWARE_GAINS)
    src = f"vehicle profile {ref}"
    spec = _controller(src, vehicle.controller)
    check_controller_fits(spec, vehicle, src)
    return spec


def check_controller_fits(spec: ControllerSpec, vehicle: VehicleProfile, src: str) -> None:
    """Refuse a controller the vehicle cannot fly as asked: an attitude lead on an attitude loop
    already as fast as the lead would make it (``src`` names where the controller came from)."""
    if spec.attitude_lead and vehicle.attitude_time_constant_s <= LEAD_RESPONSE_S:
        raise ConfigError(src, "controller.attitude_lead",
                          f"vehicle {vehicle.name}'s attitude loop ({vehicle.attitude_time_constant_s:g} s) is already "
                          f"as fast as the lead would make it ({LEAD_RESPONSE_S:g} s)",
                          "set attitude_lead: false, or fly a vehicle profile whose attitude_time_constant_s is the "
                          "autopilot's")


def _controller(src: str, data: Mapping[str, Any]) -> ControllerSpec:
    r = _Reader(src, data, "controller.", {"kind", "gains", "integral", "bias_compensation", "drag_compensation",
                                           "attitude_offset_compensation", "attitude_lead",
                                           "estimate_bias_noise_m_s2_per_sqrt_s"})
    switches = {
        "bias_compensation": "cancel what the estimator learns the thrust model misses",
        "drag_compensation": "cancel the vehicle profile's drag_coefficient_n_s_m",
        "attitude_offset_compensation": "with a mocap pose, cancel the tilt the autopilot holds off its commands",
        "attitude_lead": "lead the autopilot's attitude loop (the profile's attitude_time_constant_s)",
    }
    for key, what in switches.items():
        value = data.get(key, False)
        if not isinstance(value, bool):
            raise ConfigError(src, f"controller.{key}", f"expected true or false, got {value!r}",
                              f"write {key}: true ({what}) or false")
    bias = data.get("bias_compensation", False)
    drag = data.get("drag_compensation", False)
    attitude = data.get("attitude_offset_compensation", False)
    lead = data.get("attitude_lead", False)
    bias_noise = (r.number("estimate_bias_noise_m_s2_per_sqrt_s", None, strict=False, maximum=20.0)
                  if r.has("estimate_bias_noise_m_s2_per_sqrt_s") else None)
    if bias_noise is not None and not bias:
        raise ConfigError(src, "controller.estimate_bias_noise_m_s2_per_sqrt_s",
                          "sets how fast the learned bias follows, but bias_compensation is off: nothing would use it",
                          "add bias_compensation: true, or remove estimate_bias_noise_m_s2_per_sqrt_s")
    if attitude and not bias:
        # A mocap body frame set a few degrees off the vehicle's reads as an attitude offset too:
        # the observer cancels it, and only the learned bias (whose input is thrust along that same
        # measured axis) takes it back. Without the bias the cancelled offset would stand.
        raise ConfigError(src, "controller.attitude_offset_compensation",
                          "needs bias_compensation: true (the learned bias takes back what a misaligned mocap "
                          "body frame would make the observer cancel)",
                          "add bias_compensation: true, or set attitude_offset_compensation: false")
    kind = r.text("kind", "pd", ("pd", "geometric"))
    integral = _integral(src, r.mapping("integral")) if r.has("integral") else IntegralGains()
    if r.has("integral") and kind != "geometric":
        raise ConfigError(src, "controller.integral", "only the geometric controller has integral action", "remove it, or set controller.kind: geometric")
    gains_raw = data.get("gains", "seed_hardware")
    if isinstance(gains_raw, str):
        presets = {"seed_hardware": SEED_HARDWARE_GAINS, "seed_simulation": SEED_SIMULATION_GAINS}
        if gains_raw not in presets:
            raise ConfigError(src, "controller.gains", f"unknown preset '{gains_raw}'", "use seed_hardware, seed_simulation or {kp: [x, y, z], kd: [x, y, z]}")
        return ControllerSpec(kind, presets[gains_raw], integral, bias, drag, attitude, lead, bias_noise)
    if not isinstance(gains_raw, Mapping):
        raise ConfigError(src, "controller.gains", f"expected a preset name or a mapping, got {gains_raw!r}", "write gains: {kp: [11, 11, 11], kd: [6, 6, 6]}")
    g = _Reader(src, gains_raw, "controller.gains.", {"kp", "kd"})
    vectors = []
    for key in ("kp", "kd"):
        if not g.has(key):
            raise ConfigError(src, g.field(key), "missing", "give three gains [x, y, z]")
        value = gains_raw[key]
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise ConfigError(src, g.field(key), f"expected [x, y, z], got {value!r}", "give three gains")
        vectors.append(tuple(_number(src, f"{g.field(key)}[{i}]", v) for i, v in enumerate(value)))
    return ControllerSpec(kind, Gains(kp=vectors[0], kd=vectors[1]), integral, bias, drag, attitude, lead,  # type: ignore[arg-type]
                          bias_noise)


def _integral(src: str, data: Mapping[str, Any]) -> IntegralGains:
    r = _Reader(src, data, "controller.integral.", {"ki", "limit_m_s2"})
    ki = IntegralGains().ki
    if r.has("ki"):
        value = data["ki"]
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise ConfigError(src, "controller.integral.ki", f"expected [x, y, z], got {value!r}", "give three gains, e.g. [0, 0, 4]")
        ki = tuple(_number(src, f"controller.integral.ki[{i}]", v, strict=False) for i, v in enumerate(value))  # type: ignore[assignment]
    return IntegralGains(ki=ki, limit_m_s2=r.number("limit_m_s2", 2.0))


def _route(src: str, data: Mapping[str, Any], base: Path) -> RouteSpec:
    r = _Reader(src, data, "route.", {"waypoints", "world", "start", "goal", "planner", "resolution_m", "margin_m"})
    world: Path | None = None
    if r.has("world"):
        world = Path(r.text("world", ""))
        if not world.is_absolute():
            world = base / world
        if not world.is_file():
            raise ConfigError(src, "route.world", f"no world file at {world}", "check the path (relative paths start at the mission's folder)")
    if r.has("waypoints"):
        if r.has("start") or r.has("goal"):
            raise ConfigError(src, "route", "give either waypoints or start + goal, not both", "remove one of them")
        raw = data["waypoints"]
        if not isinstance(raw, (list, tuple)):
            raise ConfigError(src, "route.waypoints", f"expected a list of [x, y, z], got {raw!r}", "write - [x, y, z] lines")
        points = tuple(_point(src, f"route.waypoints[{i}]", p) for i, p in enumerate(raw))
        if len(points) < 2:
            raise ConfigError(src, "route.waypoints", f"needs at least two waypoints, got {len(points)}", "add the point to fly to")
        return RouteSpec(
            waypoints_m=points,
            world=world,
            resolution_m=r.number("resolution_m", 0.1),
            margin_m=r.number("margin_m", 0.2, strict=False),
        )
    if world is None:
        raise ConfigError(src, "route", "has neither waypoints nor a world", "give route.waypoints, or route.world with route.start and route.goal")
    for key in ("start", "goal"):
        if not r.has(key):
            raise ConfigError(src, f"route.{key}", "missing", f"give the {key} point [x, y, z] in metres")
    return RouteSpec(
        waypoints_m=None,
        world=world,
        start_m=_point(src, "route.start", data["start"]),
        goal_m=_point(src, "route.goal", data["goal"]),
        planner=r.text("planner", "astar", PLANNERS),
        resolution_m=r.number("resolution_m", 0.1),
        margin_m=r.number("margin_m", 0.2, strict=False),
    )


def _filter(src: str, data: Mapping[str, Any]) -> FilterSpec:
    r = _Reader(src, data, "filter.", {"method", "epsilon", "tolerance_m"})
    return FilterSpec(
        method=r.text("method", "chord", FILTER_METHODS),
        epsilon=r.number("epsilon", 0.01, strict=False),
        tolerance_m=r.number("tolerance_m", 0.02),
    )


def _trajectory(src: str, data: Mapping[str, Any], route: RouteSpec) -> TrajectorySpec:
    r = _Reader(src, data, "trajectory.", {"kind", "speed_m_s", "segment_time_s", "segment_times_s", "yaw_rad",
                                           "allocation", "time_scaling"})
    allocation = r.text("allocation", "speed", ALLOCATIONS)
    timing = [k for k in ("speed_m_s", "segment_time_s", "segment_times_s") if r.has(k)]
    if allocation == "limits" and timing:
        raise ConfigError(src, f"trajectory.{timing[0]}", "conflicts with allocation: limits", "remove one of them")
    if len(timing) > 1:
        raise ConfigError(src, f"trajectory.{timing[1]}", f"conflicts with trajectory.{timing[0]}", "give only one of speed_m_s, segment_time_s, segment_times_s")
    times: tuple[float, ...] | None = None
    if r.has("segment_times_s"):
        raw = data["segment_times_s"]
        if not isinstance(raw, (list, tuple)) or not raw:
            raise ConfigError(src, "trajectory.segment_times_s", f"expected a list of seconds, got {raw!r}", "write [3.0, 3.0, ...], one per segment")
        times = tuple(_number(src, f"trajectory.segment_times_s[{i}]", t) for i, t in enumerate(raw))
        if route.waypoints_m is not None and len(times) != len(route.waypoints_m) - 1:
            raise ConfigError(
                src, "trajectory.segment_times_s",
                f"has {len(times)} times for {len(route.waypoints_m) - 1} segments",
                "give one time per pair of consecutive waypoints (the times apply before filtering)",
            )
    yaw = r.number("yaw_rad", 0.0, minimum=-math.inf) if r.has("yaw_rad") else None
    # YAML 1.1 reads a bare ``off`` as False: accept it as the word it was meant to be.
    scaling = "off" if data.get("time_scaling") is False else r.text("time_scaling", "off", TIME_SCALINGS)
    return TrajectorySpec(
        kind=r.text("kind", "quintic", TRAJECTORY_KINDS),
        speed_m_s=r.number("speed_m_s", 0.5) if allocation == "speed" and (not timing or timing[0] == "speed_m_s") else None,
        segment_times_s=times,
        segment_time_s=r.number("segment_time_s", None) if r.has("segment_time_s") else None,
        yaw_rad=yaw,
        allocation=allocation,
        time_scaling="auto" if scaling == "auto" else "off",
    )


def _emulator(src: str, data: Mapping[str, Any]) -> EmulatorSpec:
    r = _Reader(src, data, "emulator.", {"seed", "true_mass_kg", "physics_rate_hz", "mocap", "setpoint_timeout_s", "start_m",
                                         "faults"})
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(src, "emulator.seed", f"expected a non-negative integer, got {seed!r}", "write seed: 0")
    m = _Reader(src, r.mapping("mocap"), "emulator.mocap.", set(MocapSpec.__dataclass_fields__) )
    raw_windows = m.data.get("scheduled_dropouts") or []
    if not isinstance(raw_windows, (list, tuple)):
        raise ConfigError(src, "emulator.mocap.scheduled_dropouts", "expected a list of [start_s, duration_s]", "write [[28.0, 0.4], [43.0, 0.4]]")
    windows = []
    for i, w in enumerate(raw_windows):
        field = f"emulator.mocap.scheduled_dropouts[{i}]"
        if not isinstance(w, (list, tuple)) or len(w) != 2:
            raise ConfigError(src, field, f"expected [start_s, duration_s], got {w!r}", "write e.g. [28.0, 0.4]")
        windows.append((_number(src, field + "[0]", w[0], strict=False), _number(src, field + "[1]", w[1])))
    mocap = MocapSpec(
        rate_hz=m.number("rate_hz", 100.0, maximum=500.0),
        position_noise_m=m.number("position_noise_m", 0.002, strict=False),
        attitude_noise_rad=m.number("attitude_noise_rad", 0.002, strict=False),
        latency_s=m.number("latency_s", 0.010, strict=False),
        dropout_probability=m.number("dropout_probability", 0.0, strict=False, maximum=1.0),
        dropout_mean_s=m.number("dropout_mean_s", 0.1),
        scheduled_dropouts=tuple(windows),
    )
    return EmulatorSpec(
        seed=seed,
        true_mass_kg=r.number("true_mass_kg", None) if r.has("true_mass_kg") else None,
        physics_rate_hz=r.number("physics_rate_hz", 1000.0, minimum=500.0, strict=False, maximum=100_000.0),
        mocap=mocap,
        setpoint_timeout_s=r.number("setpoint_timeout_s", 1.0),
        start_m=_point(src, "emulator.start_m", data["start_m"]) if r.has("start_m") else None,
        faults=faults_from_mapping(src, data.get("faults"), mocap_rate_hz=mocap.rate_hz),
    )
