"""Reading the stack's input files: vehicle profiles and world maps.

The core (:mod:`flight.vehicle`, :mod:`flight.planning.world`) builds its
objects from mappings and never touches a file; this module finds and reads
the files (a bundled profile by name, or a path; a world in YAML or RotorPy
JSON) and hands the parsed mappings on.  Every error names the file, the
field and the fix.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Collection, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from flight.errors import ConfigError
from flight.planning.world import World, world_from_mapping
from flight.vehicle import VehicleProfile, vehicle_from_mapping

__all__ = ["bundled_vehicle_names", "check_number_options", "load_vehicle", "load_world"]


def bundled_vehicle_names() -> list[str]:
    """Names of the profiles shipped in ``flight/vehicles``."""
    folder = resources.files("flight") / "vehicles"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def load_vehicle(name_or_path: str | Path, *, relative_to: Path | None = None) -> VehicleProfile:
    """Load a vehicle profile by bundled name (``nano``) or by YAML file path.

    Raises
    ------
    ConfigError
        The name is unknown, the file cannot be read, or a field is wrong.
    """
    text_name = str(name_or_path)
    candidates: list[Path] = []
    path = Path(text_name)
    if relative_to is not None and not path.is_absolute():
        candidates.append(relative_to / path)
    candidates.append(path)
    for candidate in candidates:
        if candidate.suffix in (".yaml", ".yml") and candidate.is_file():
            return _load_file(candidate)
    if text_name in bundled_vehicle_names():
        resource = resources.files("flight") / "vehicles" / f"{text_name}.yaml"
        return _parse(resource.read_text(encoding="utf-8"), f"vehicle profile '{text_name}'")
    raise ConfigError(
        text_name,
        "vehicle",
        "no such vehicle profile or file",
        f"use one of {', '.join(bundled_vehicle_names())} or a path to a profile YAML file",
    )


def _load_file(path: Path) -> VehicleProfile:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read the file ({exc.strerror})", "check the path") from exc
    return _parse(text, str(path))


def _parse(text: str, source: str) -> VehicleProfile:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(source, "", f"not valid YAML{_yaml_problem(exc)}", "fix the YAML syntax") from exc
    if not isinstance(data, Mapping):
        raise ConfigError(source, "", "the file must hold a mapping of fields", "see flight/vehicles/nano.yaml")
    return vehicle_from_mapping(data, source)


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """Where and what, on one line: `` at line 3, column 5: found character '\\t'...``."""
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = " ".join(str(getattr(exc, "problem", None) or "").split())
    return f"{where}: {problem}" if problem else where


def load_world(path: str | Path) -> World:
    """Read a world file: our YAML form (``.yaml``/``.yml``) or the RotorPy JSON form (``.json``).

    Raises
    ------
    ConfigError
        The file cannot be read or parsed, or a field is wrong; the message names
        the file, the field and the fix.
    """
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(source, "", f"cannot read the world file ({exc.strerror})", "check the path") from exc
    data: Any
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(source, "", f"not valid JSON ({exc})", "fix the JSON syntax") from exc
    else:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(source, "", f"not valid YAML{_yaml_problem(exc)}", "fix the YAML syntax") from exc
    if not isinstance(data, Mapping):
        raise ConfigError(
            source, "", "a world file must hold a mapping", "see missions/worlds/window.yaml for the form"
        )
    return world_from_mapping(data, source, default_name=path.stem)


def check_number_options(parser: argparse.ArgumentParser, args: argparse.Namespace, *,
                         may_be_negative: Collection[str] = ()) -> None:
    """Every number a command line took (each ``float`` or ``int`` option of ``parser``) must be
    finite, and not negative unless its ``dest`` is in ``may_be_negative`` (a yaw, say).

    argparse reads ``nan``, ``inf`` and ``1e999`` as floats; no option of the stack means them,
    and a NaN slips through every ``<`` check after it.  Walking the parser covers every option,
    including ones added later.

    Raises
    ------
    ConfigError
        Naming the option, its value and what to give instead.
    """
    for action in parser._actions:
        if action.type not in (float, int) or not action.option_strings:
            continue
        value = getattr(args, action.dest, None)
        option = action.option_strings[-1]
        example = f"e.g. {option} {action.default}" if isinstance(action.default, (int, float)) else "a plain number"
        for number in value if isinstance(value, list) else [value]:
            if number is None:
                continue
            if not math.isfinite(number):
                raise ConfigError(option, action.dest, f"{number} is not a finite number", f"give {example}")
            if number < 0 and action.dest not in may_be_negative:
                raise ConfigError(option, action.dest, f"must not be negative, got {number:g}", f"give {example}")
