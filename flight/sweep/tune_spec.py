"""The tune spec (``flight tune SPEC.yaml``): what to tune, over which flights, from where.

A spec, validated like a mission (every error names the file, the field and
the fix, and nothing flies on a bad one)::

    missions: [../hover.yaml, ../trajectory1.yaml]  # relative to the spec
    seeds: [0, 1, 2]                  # emulator.seed of every flight (default [0])
    set:                              # fixed overrides on every mission (dotted paths)
      controller.kind: geometric
    params:                           # name -> one value Optuna picks per trial
      kp_xy: {paths: [controller.gains.kp[0], controller.gains.kp[1]], low: 4, high: 40, log: true}
      kp_z:  {path: controller.gains.kp[2], low: 4, high: 40, log: true}
      hold:  {path: hold_s, low: 1, high: 3, int: true}
    start: {kp_xy: 11, kp_z: 11}      # trial 0 (default: what the missions fly now)
    trials: 40
    sampler: tpe                      # tpe | random
    sampler_seed: 0
    workers: 2                        # default: the machine's cores (on Ray: the cluster's CPUs)
    limits: {flight_wall_s: 300}
    fly: {autopilot: px4, pose_source: mocap}  # the emulator's flavour; autopilot: fly its estimate
    keep_runs: false                  # keep every flight's run directory (default: drop them once scored)
    profile_name: nano_tuned          # the name in the written vehicle profile
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from flight.errors import ConfigError
from flight.files import load_vehicle
from flight.mission import mission_from_mapping
from flight.sweep.job import FlyOptions, apply_overrides, expand_controller, fly_options, get_path

__all__ = ["SAMPLERS", "ParamSpec", "TuneSpec", "get_path", "load_tune_spec"]

SAMPLERS = ("tpe", "random")
_KEYS = {"missions", "seeds", "set", "params", "start", "trials", "sampler", "sampler_seed", "workers", "limits", "fly",
         "keep_runs", "profile_name"}
_PARAM_KEYS = {"path", "paths", "low", "high", "log", "int"}


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One tuned value: Optuna draws it in ``[low, high]`` and sets it at every path in ``paths``."""

    name: str
    paths: tuple[str, ...]
    low: float
    high: float
    log: bool = False
    integer: bool = False


@dataclass(frozen=True, slots=True)
class TuneSpec:
    """A validated tune spec (see the module docstring).

    ``missions`` are absolute paths, ``documents`` their parsed YAML with ``set``
    already applied (same order); ``start`` holds a value for every parameter.
    """

    source: Path
    missions: tuple[Path, ...]
    documents: tuple[Mapping[str, Any], ...]
    seeds: tuple[int, ...]
    fixed: Mapping[str, Any]
    params: tuple[ParamSpec, ...]
    start: Mapping[str, float]
    trials: int
    sampler: str
    sampler_seed: int
    workers: int | None
    flight_wall_s: float
    keep_runs: bool
    profile_name: str
    vehicle: str
    fly: FlyOptions = field(default_factory=FlyOptions)

    def overrides(self, values: Mapping[str, float]) -> dict[str, Any]:
        """The mission overrides (path -> value) of one set of parameter values."""
        out: dict[str, Any] = {}
        for p in self.params:
            for path in p.paths:
                out[path] = values[p.name]
        return out


def load_tune_spec(path: Path) -> TuneSpec:
    """Read and validate the tune spec at ``path``; raises :class:`ConfigError`."""
    src = str(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(src, "", f"cannot read the file ({exc.strerror})", "give the path of a tune spec YAML file") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(src, "", f"not valid YAML ({exc})", "fix the YAML syntax") from exc
    if not isinstance(data, Mapping):
        raise ConfigError(src, "", "the file must hold a mapping of fields", "see missions/tuning/nano_pd.yaml")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ConfigError(src, unknown[0], "unknown field", f"use only {', '.join(sorted(_KEYS))}")
    missions = _missions(src, path, data.get("missions"))
    seeds = _seeds(src, data.get("seeds", [0]))
    fixed = data.get("set", {}) or {}
    if not isinstance(fixed, Mapping) or not all(isinstance(k, str) for k in fixed):
        raise ConfigError(src, "set", f"expected a mapping of dotted paths to values, got {fixed!r}", "write e.g. set: {hold_s: 2}")
    params = _params(src, data.get("params"))
    documents = tuple(_document(src, m, fixed) for m in missions)
    start = _start(src, data.get("start"), params, documents[0], missions[0])
    trials = _int(src, "trials", data.get("trials", 20), 1)
    sampler = data.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise ConfigError(src, "sampler", f"unknown sampler {sampler!r}", f"use one of {', '.join(SAMPLERS)}")
    limits = data.get("limits", {}) or {}
    if not isinstance(limits, Mapping) or set(limits) - {"flight_wall_s"}:
        raise ConfigError(src, "limits", f"expected {{flight_wall_s: S}}, got {limits!r}", "write limits: {flight_wall_s: 300}")
    wall = limits.get("flight_wall_s", 600.0)
    if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not (math.isfinite(wall) and wall > 0):
        raise ConfigError(src, "limits.flight_wall_s", f"expected a number of seconds > 0, got {wall!r}", "write e.g. flight_wall_s: 300")
    keep = data.get("keep_runs", False)
    if not isinstance(keep, bool):
        raise ConfigError(src, "keep_runs", f"expected true or false, got {keep!r}", "write keep_runs: true or false")
    vehicle = str(documents[0].get("vehicle", "nano"))
    for m, doc in zip(missions, documents):
        if str(doc.get("vehicle", "nano")) != vehicle:
            raise ConfigError(src, "missions", f"{m.name} flies vehicle {doc.get('vehicle')!r}, the first mission {vehicle!r}",
                              "tune missions of one vehicle (or set: {vehicle: NAME})")
    name = data.get("profile_name", f"{Path(vehicle).stem}_tuned")
    if not isinstance(name, str) or not name:
        raise ConfigError(src, "profile_name", f"expected a name, got {name!r}", "write e.g. profile_name: nano_tuned")
    spec = TuneSpec(source=path.resolve(), missions=missions, documents=documents, seeds=seeds, fixed=dict(fixed),
                    params=params, start=start, trials=trials, sampler=str(sampler),
                    sampler_seed=_int(src, "sampler_seed", data.get("sampler_seed", 0), 0),
                    workers=None if data.get("workers") is None else _int(src, "workers", data["workers"], 1),
                    flight_wall_s=float(wall), keep_runs=keep, profile_name=name, vehicle=vehicle,
                    fly=fly_options(src, data.get("fly")))
    _check_points(spec)
    return spec


def _missions(src: str, spec_path: Path, value: Any) -> tuple[Path, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(src, "missions", f"expected a non-empty list of mission files, got {value!r}",
                          "write missions: [../hover.yaml] (paths relative to the spec)")
    out = []
    for i, text in enumerate(value):
        mission = (spec_path.parent / text).resolve()
        if not mission.is_file():
            raise ConfigError(src, f"missions[{i}]", f"no such file {mission}", "give a mission file, relative to the spec")
        out.append(mission)
    return tuple(out)


def _seeds(src: str, value: Any) -> tuple[int, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
        raise ConfigError(src, "seeds", f"expected a non-empty list of integers >= 0, got {value!r}", "write e.g. seeds: [0, 1, 2, 3, 4]")
    if len(set(value)) != len(value):
        raise ConfigError(src, "seeds", f"a seed is listed twice in {value}", "list each seed once")
    return tuple(value)


def _int(src: str, key: str, value: Any, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ConfigError(src, key, f"expected an integer >= {least}, got {value!r}", f"write e.g. {key}: {max(least, 1)}")
    return value


def _number(src: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(src, key, f"expected a finite number, got {value!r}", "give a number")
    return float(value)


def _params(src: str, value: Any) -> tuple[ParamSpec, ...]:
    if not isinstance(value, Mapping) or not value:
        raise ConfigError(src, "params", f"expected a mapping of parameter names, got {value!r}",
                          "write e.g. params: {kp_z: {path: controller.gains.kp[2], low: 4, high: 40}}")
    out = []
    seen: dict[str, str] = {}
    for name, p in value.items():
        where = f"params.{name}"
        if not isinstance(p, Mapping):
            raise ConfigError(src, where, f"expected {{path, low, high}}, got {p!r}", "write {path: controller.gains.kp[2], low: 4, high: 40}")
        unknown = sorted(set(p) - _PARAM_KEYS)
        if unknown:
            raise ConfigError(src, f"{where}.{unknown[0]}", "unknown field", f"use only {', '.join(sorted(_PARAM_KEYS))}")
        if ("path" in p) == ("paths" in p):
            raise ConfigError(src, where, "needs exactly one of path or paths", "write path: A, or paths: [A, B] to tie several fields to one value")
        paths = [p["path"]] if "path" in p else p["paths"]
        if not isinstance(paths, list) or not paths or not all(isinstance(x, str) and x for x in paths):
            raise ConfigError(src, f"{where}.paths", f"expected a list of dotted paths, got {paths!r}", "write paths: [controller.gains.kp[0], controller.gains.kp[1]]")
        for x in paths:
            if x in seen:
                raise ConfigError(src, where, f"{x} is already tuned by {seen[x]}", "tune each field in one parameter")
            seen[x] = str(name)
        for key in ("low", "high"):
            if key not in p:
                raise ConfigError(src, f"{where}.{key}", "missing", "give the search range as low and high")
        low, high = _number(src, f"{where}.low", p["low"]), _number(src, f"{where}.high", p["high"])
        if not low < high:
            raise ConfigError(src, f"{where}.high", f"must be above low ({low:g}), got {high:g}", "give low < high")
        log, integer = p.get("log", False), p.get("int", False)
        for key, flag in (("log", log), ("int", integer)):
            if not isinstance(flag, bool):
                raise ConfigError(src, f"{where}.{key}", f"expected true or false, got {flag!r}", f"write {key}: true or false")
        if log and low <= 0:
            raise ConfigError(src, f"{where}.low", f"a log range must start above 0, got {low:g}", "give low > 0 or log: false")
        if integer and (low != int(low) or high != int(high)):
            raise ConfigError(src, where, f"an integer range needs whole bounds, got {low:g}..{high:g}", "give whole numbers")
        out.append(ParamSpec(str(name), tuple(paths), low, high, bool(log), bool(integer)))
    return tuple(out)


def _document(src: str, mission: Path, fixed: Mapping[str, Any]) -> dict[str, Any]:
    try:
        doc = yaml.safe_load(mission.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(src, "missions", f"cannot read {mission} ({exc})", "give a readable mission YAML file") from exc
    if not isinstance(doc, Mapping):
        raise ConfigError(src, "missions", f"{mission} does not hold a mission mapping", "give a mission YAML file")
    try:
        return apply_overrides(doc, fixed, mission)
    except ConfigError as exc:
        raise ConfigError(src, f"set.{exc.field}", f"{mission.name}: {exc.problem}", exc.fix) from exc


def expanded(doc: Mapping[str, Any], source: Path) -> dict[str, Any]:
    """A copy of ``doc`` with ``controller: vehicle`` and a gains preset written out."""
    out = apply_overrides(doc, {}, source)
    expand_controller(out, source)
    return out


def _start(src: str, value: Any, params: Sequence[ParamSpec], doc: Mapping[str, Any], mission: Path) -> dict[str, float]:
    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        raise ConfigError(src, "start", f"expected a mapping of parameter names to values, got {value!r}", "write e.g. start: {kp_z: 11}")
    names = {p.name for p in params}
    for key in value:
        if key not in names:
            raise ConfigError(src, f"start.{key}", "not a parameter of params", f"use one of {', '.join(sorted(names))}")
    full = expanded(doc, mission)
    out: dict[str, float] = {}
    for p in params:
        if p.name in value:
            v = _number(src, f"start.{p.name}", value[p.name])
        else:
            current = get_path(full, p.paths[0])
            if isinstance(current, bool) or not isinstance(current, (int, float)):
                raise ConfigError(src, f"start.{p.name}", f"{mission.name} has no number at {p.paths[0]} to start from",
                                  f"give start: {{{p.name}: VALUE}}")
            v = float(current)
        if not p.low <= v <= p.high:
            raise ConfigError(src, f"start.{p.name}", f"{v:g} is outside the search range {p.low:g}..{p.high:g}",
                              "widen params low/high or change the start value")
        out[p.name] = float(int(v)) if p.integer else v
    return out


def _check_points(spec: TuneSpec) -> None:
    """Every mission must be valid at the start and at both ends of every range: nothing flies otherwise."""
    points = [dict(spec.start), {p.name: p.low for p in spec.params}, {p.name: p.high for p in spec.params}]
    for mission, doc in zip(spec.missions, spec.documents):
        for values in points:
            try:
                mission_from_mapping(apply_overrides(doc, spec.overrides(values), mission), mission)
            except ConfigError as exc:
                tuned = next((p.name for p in spec.params if exc.field in p.paths), None)
                field = f"params.{tuned}" if tuned else (f"set.{exc.field}" if exc.field in spec.fixed else "params")
                raise ConfigError(str(spec.source), field, f"{mission.name} at {values}: {exc.field}: {exc.problem}", exc.fix) from exc
    load_vehicle(spec.vehicle, relative_to=spec.missions[0].parent)
