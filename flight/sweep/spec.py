"""A sweep's SPEC.yaml: parsed and validated at the edge, then expanded into its flights.

A spec names missions and the design to fly them over::

    name: hover-gains
    missions: [../hover.yaml]          # relative to the spec file
    vehicles: [nano]                   # override path: vehicle
    controllers:                       # override path: controller
      - vehicle                        # the profile's own controller
      - {kind: geometric, gains: seed_simulation}
    seeds: {count: 5, start: 0}        # or a list; override path: emulator.seed
    grid:                              # the cartesian product of every list
      emulator.mocap.latency_s: [0.0, 0.01, 0.02]
    random:                            # `samples` draws, seeded, on top of the grid
      samples: 8
      seed: 1
      params:
        controller.gains.kp[0]: {uniform: [8, 16]}
        emulator.mocap.position_noise_m: {log_uniform: [0.0005, 0.005]}
    set: {hold_s: 5.0}                 # the same overrides on every flight
    limits: {flight_wall_s: 120}
    fly: {autopilot: px4, pose_source: mocap}   # the emulator's flavour; autopilot: fly its estimate

:func:`load_spec` refuses a bad spec with a :class:`~flight.errors.ConfigError`
naming the file, the field and the fix; it also applies every design point's
overrides to every mission and validates the result as a mission, so that a
point that makes an invalid mission is refused before anything flies.
:func:`design` is a pure function of the spec: the same spec always gives the
same jobs, with the same keys, in the same order (resuming relies on it).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flight.errors import ConfigError
from flight.mission import mission_from_mapping
from flight.sweep.job import FlightJob, FlyOptions, apply_overrides, fly_options

__all__ = ["SEED_PATH", "DesignPoint", "SweepSpec", "design", "load_spec", "spec_hash"]

SEED_PATH = "emulator.seed"
"""The override path of the emulator's noise seed (a flight's seed, not its design point)."""

_STEP = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])*")
_TOP = ("name", "description", "missions", "vehicles", "controllers", "seeds", "grid", "random", "set", "limits", "fly")
_DISTRIBUTIONS = ("uniform", "log_uniform", "choice", "int")
_CONTROLLER_PRESETS = {
    "vehicle": "vehicle",
    "seed_hardware": {"kind": "pd", "gains": "seed_hardware"},
    "seed_simulation": {"kind": "pd", "gains": "seed_simulation"},
}


@dataclass(frozen=True, slots=True)
class DesignPoint:
    """One combination of the design's parameters, flown on every mission and seed.

    ``index`` is its place in the design; ``overrides`` maps override paths to values.
    """

    index: int
    overrides: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """A validated SPEC.yaml.

    Attributes
    ----------
    name:
        The sweep's name (its output folder's prefix).
    source:
        The spec file, absolute.
    text:
        The file as given (copied to the output folder; its hash guards a resume).
    missions:
        ``(path as written, absolute path, parsed document)`` per mission.
    points:
        The design points, in order.
    seeds:
        The emulator seeds every point flies; empty keeps each mission's own.
    fixed:
        The ``set:`` overrides, applied before each point's.
    flight_wall_s:
        Wall-clock limit of one flight, s.
    """

    name: str
    source: Path
    text: str
    missions: tuple[tuple[str, Path, Mapping[str, Any]], ...]
    points: tuple[DesignPoint, ...]
    seeds: tuple[int, ...]
    fixed: Mapping[str, Any]
    flight_wall_s: float
    fly: FlyOptions = dataclasses.field(default_factory=FlyOptions)

    @property
    def param_paths(self) -> list[str]:
        """Every override path the design varies, in the order the spec names them (seed last)."""
        paths: dict[str, None] = {}
        for point in self.points:
            paths.update(dict.fromkeys(point.overrides))
        if self.seeds:
            paths[SEED_PATH] = None
        return list(paths)

    @property
    def flights(self) -> int:
        """How many flights the design holds."""
        return len(self.points) * len(self.missions) * max(1, len(self.seeds))


def spec_hash(text: str) -> str:
    """The SHA-256 of a spec's text (hex), which a resume must match."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a SPEC.yaml, and every mission it makes.

    Raises
    ------
    ConfigError
        The file, a field of it, a mission it names, or a mission that one of
        its design points makes is wrong (nothing has flown; nothing is written).
    """
    path = Path(path).resolve()
    src = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(src, "", f"cannot read the sweep spec ({exc.strerror})", "check the path") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(src, "", f"not valid YAML{where}", "fix the YAML syntax") from exc
    if not isinstance(data, Mapping):
        raise ConfigError(src, "", "a sweep spec must be a mapping", "see missions/sweeps/hover_gains.yaml")
    _known(src, "", data, _TOP)
    name = data.get("name")
    if not isinstance(name, str) or not name.strip() or any(c in name for c in "/\\ "):
        raise ConfigError(src, "name", f"expected a name without spaces or slashes, got {name!r}", "write e.g. name: hover-gains")
    missions = _missions(src, path.parent, data.get("missions"))
    fixed = _mapping(src, "set", data.get("set", {}))
    axes: list[list[tuple[str, Any]]] = []
    if "vehicles" in data:
        axes.append([("vehicle", v) for v in _vehicles(src, data["vehicles"])])
    if "controllers" in data:
        axes.append([("controller", c) for c in _controllers(src, data["controllers"])])
    for key, values in _mapping(src, "grid", data.get("grid", {})).items():
        field = f"grid.{key}"
        _override_path(src, field, key)
        if not isinstance(values, list) or not values:
            raise ConfigError(src, field, f"expected a non-empty list of values, got {values!r}", f"write {key}: [a, b, c]")
        axes.append([(key, v) for v in values])
    samples = _random(src, data.get("random"))
    points: list[DesignPoint] = []
    for combo in itertools.product(*axes):
        for sample in samples:
            points.append(DesignPoint(len(points), {**dict(combo), **sample}))
    seeds = _seeds(src, data.get("seeds"))
    limits = _mapping(src, "limits", data.get("limits", {}))
    _known(src, "limits.", limits, ("flight_wall_s",))
    wall = limits.get("flight_wall_s", 600.0)
    if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not math.isfinite(wall) or wall <= 0:
        raise ConfigError(src, "limits.flight_wall_s", f"expected a positive number of seconds, got {wall!r}", "write flight_wall_s: 120")
    spec = SweepSpec(name.strip(), path, text, missions, tuple(points), seeds, fixed, float(wall),
                     fly_options(src, data.get("fly")))
    _validate_design(spec)
    return spec


def design(spec: SweepSpec, runs_dir: Path) -> list[FlightJob]:
    """Every flight of ``spec``, run directories under ``runs_dir``: point, then mission, then seed.

    Keys are ``p<point>-<mission>-s<seed>`` (``-m<i>`` added when two missions share a name).
    """
    stems = [Path(written).stem for written, _, _ in spec.missions]
    jobs = []
    for point in spec.points:
        for m, (written, source, doc) in enumerate(spec.missions):
            stem = stems[m] if stems.count(stems[m]) == 1 else f"{stems[m]}-m{m}"
            for seed in spec.seeds or (None,):
                overrides = {**spec.fixed, **point.overrides}
                params = dict(point.overrides)
                if seed is not None:
                    overrides[SEED_PATH] = seed
                    params[SEED_PATH] = seed
                seed_tag = f"-s{seed}" if seed is not None else ""
                key = f"p{point.index:04d}-{stem}{seed_tag}"
                jobs.append(FlightJob(
                    key=key,
                    mission=apply_overrides(doc, overrides, source),
                    source=str(source),
                    run_dir=str((runs_dir / key).resolve()),
                    wall_limit_s=spec.flight_wall_s,
                    params={"mission_file": written, **params},
                    fly=spec.fly,
                ))
    return jobs


def _validate_design(spec: SweepSpec) -> None:
    """Apply every point's overrides to every mission and validate each as a mission."""
    seed = spec.seeds[0] if spec.seeds else None
    for point in spec.points:
        for written, source, doc in spec.missions:
            overrides = {**spec.fixed, **point.overrides}
            if seed is not None:
                overrides[SEED_PATH] = seed
            where = f"{spec.source} (design point {point.index}: {_label(point.overrides)}) on mission {written}"
            try:
                mission_from_mapping(apply_overrides(doc, overrides, source), source)
            except ConfigError as exc:
                raise ConfigError(where, exc.field, f"{exc.source}: {exc.problem}" if exc.source != str(source) else exc.problem,
                                  exc.fix + "; or change the sweep's values for it") from exc


def _label(overrides: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={json.dumps(v, sort_keys=True)}" for k, v in overrides.items()) or "the missions as written"


def _known(src: str, prefix: str, data: Mapping[str, Any], known: Sequence[str]) -> None:
    for key in data:
        if key not in known:
            raise ConfigError(src, f"{prefix}{key}", "unknown key", f"use one of: {', '.join(known)}")


def _mapping(src: str, field: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise ConfigError(src, field, f"expected a mapping of override paths, got {value!r}", f"write {field}: {{hold_s: 5.0}}")
    for key in value:
        _override_path(src, f"{field}.{key}", key)
    return dict(value)


def _override_path(src: str, field: str, path: str) -> None:
    if path == SEED_PATH and not field.startswith("set"):
        raise ConfigError(src, field, "the seed has its own section", "list the seeds under seeds: instead")
    for part in path.split("."):
        if _STEP.fullmatch(part) is None:
            raise ConfigError(src, field, f"'{part}' is not a field name", "write a dotted path such as controller.gains.kp[0]")


def _missions(src: str, base: Path, value: Any) -> tuple[tuple[str, Path, Mapping[str, Any]], ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(src, "missions", f"expected a list of mission files, got {value!r}", "write missions: [../hover.yaml]")
    out = []
    for i, written in enumerate(value):
        path = (base / written).resolve()
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(src, f"missions[{i}]", f"cannot read {path} ({exc.strerror})",
                              "give the path relative to the spec file") from exc
        except yaml.YAMLError as exc:
            raise ConfigError(src, f"missions[{i}]", f"{path} is not valid YAML", "fix the mission's YAML syntax") from exc
        if not isinstance(doc, Mapping):
            raise ConfigError(src, f"missions[{i}]", f"{path} is not a mapping of sections", "see missions/hover.yaml")
        mission_from_mapping(doc, path)  # the mission as written must be valid too; its own error names it
        out.append((written, path, doc))
    return tuple(out)


def _vehicles(src: str, value: Any) -> list[str]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(src, "vehicles", f"expected a list of profile names or files, got {value!r}", "write vehicles: [nano, x500]")
    return list(value)


def _controllers(src: str, value: Any) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise ConfigError(src, "controllers", f"expected a list of controllers, got {value!r}",
                          "write controllers: [vehicle, {kind: geometric, gains: seed_simulation}]")
    out: list[Any] = []
    for i, c in enumerate(value):
        if isinstance(c, str):
            if c not in _CONTROLLER_PRESETS:
                raise ConfigError(src, f"controllers[{i}]", f"unknown preset '{c}'",
                                  f"use one of {', '.join(_CONTROLLER_PRESETS)}, or a mapping {{kind, gains, integral}}")
            out.append(_CONTROLLER_PRESETS[c])
        elif isinstance(c, Mapping):
            out.append(dict(c))  # its fields are checked with the missions it makes
        else:
            raise ConfigError(src, f"controllers[{i}]", f"expected a preset name or a mapping, got {c!r}",
                              "write {kind: pd, gains: {kp: [11, 11, 11], kd: [6, 6, 6]}}")
    return out


def _seeds(src: str, value: Any) -> tuple[int, ...]:
    if value is None:
        return ()
    if isinstance(value, Mapping):
        _known(src, "seeds.", value, ("count", "start"))
        count, start = value.get("count"), value.get("start", 0)
        for field, v, lo in (("count", count, 1), ("start", start, 0)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(src, f"seeds.{field}", f"expected an integer of at least {lo}, got {v!r}", "write seeds: {count: 5, start: 0}")
        assert isinstance(count, int) and isinstance(start, int)
        return tuple(range(start, start + count))
    if not isinstance(value, list) or not value:
        raise ConfigError(src, "seeds", f"expected a list of seeds or {{count, start}}, got {value!r}", "write seeds: [0, 1, 2]")
    for i, s in enumerate(value):
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ConfigError(src, f"seeds[{i}]", f"expected a non-negative integer, got {s!r}", "write seeds: [0, 1, 2]")
    if len(set(value)) != len(value):
        raise ConfigError(src, "seeds", f"{value} repeats a seed", "list each seed once")
    return tuple(value)


def _random(src: str, value: Any) -> list[dict[str, Any]]:
    """The random design's samples (``[{}]`` without one): a pure function of its seed."""
    if value is None:
        return [{}]
    if not isinstance(value, Mapping):
        raise ConfigError(src, "random", f"expected a mapping, got {value!r}", "write random: {samples: 8, seed: 0, params: {...}}")
    _known(src, "random.", value, ("samples", "seed", "params"))
    samples, seed = value.get("samples"), value.get("seed", 0)
    for field, v, lo in (("samples", samples, 1), ("seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ConfigError(src, f"random.{field}", f"expected an integer of at least {lo}, got {v!r}", "write random: {samples: 8, seed: 0, ...}")
    params = value.get("params")
    if not isinstance(params, Mapping) or not params:
        raise ConfigError(src, "random.params", f"expected a mapping of override paths to distributions, got {params!r}",
                          "write params: {controller.gains.kp[0]: {uniform: [8, 16]}}")
    dists = {}
    for key, dist in params.items():
        field = f"random.params.{key}"
        _override_path(src, field, str(key))
        dists[str(key)] = _distribution(src, field, dist)
    assert isinstance(samples, int) and isinstance(seed, int)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(samples):
        out.append({key: draw(rng) for key, draw in dists.items()})
    return out


def _distribution(src: str, field: str, dist: Any) -> Any:
    fix = "write one of {uniform: [lo, hi]}, {log_uniform: [lo, hi]}, {int: [lo, hi]}, {choice: [a, b, ...]}"
    if not isinstance(dist, Mapping) or len(dist) != 1 or next(iter(dist)) not in _DISTRIBUTIONS:
        raise ConfigError(src, field, f"expected one distribution, got {dist!r}", fix)
    kind, args = next(iter(dist.items()))
    if kind == "choice":
        if not isinstance(args, list) or not args:
            raise ConfigError(src, f"{field}.choice", f"expected a non-empty list, got {args!r}", "write {choice: [a, b]}")
        choices = list(args)
        return lambda rng: choices[int(rng.integers(len(choices)))]
    ok = (isinstance(args, list) and len(args) == 2
          and all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in args))
    if not ok or args[0] > args[1]:
        raise ConfigError(src, f"{field}.{kind}", f"expected [lo, hi] with lo <= hi, got {args!r}", f"write {{{kind}: [1, 10]}}")
    lo, hi = args
    if kind == "int":
        if not all(isinstance(a, int) for a in args):
            raise ConfigError(src, f"{field}.int", f"expected integer bounds, got {args!r}", "write {int: [1, 10]}")
        return lambda rng: int(rng.integers(lo, hi + 1))
    if kind == "log_uniform":
        if lo <= 0:
            raise ConfigError(src, f"{field}.log_uniform", f"needs lo > 0, got {lo!r}", "write {log_uniform: [0.001, 0.1]}")
        return lambda rng: float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return lambda rng: float(rng.uniform(lo, hi))
