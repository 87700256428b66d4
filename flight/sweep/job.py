"""One flight of a sweep or a tuning study: what to fly, and the row it leaves.

A :class:`FlightJob` is plain data (picklable, so it travels to a process pool
or a Ray worker unchanged): the mission document with the design point's
overrides already applied, where its run directory goes, and its wall-clock
limit.  :func:`run_job` flies it in lockstep against the bundled emulator and
returns one row of the results table; it never raises for a flight that goes
wrong (bad input, a failsafe, a hang, a crash): the row says what happened.

Overrides name mission fields by dotted path, with ``[i]`` for a list element::

    controller.kind                   pd | geometric
    controller.gains.kp[0]            one gain (the preset or the vehicle's controller is expanded first)
    controller.gains.kd               all three: [x, y, z]
    emulator.mocap.position_noise_m   any numeric mission field
    emulator.seed                     the emulator's noise seed
    emulator.true_mass_kg             a mass error
    vehicle                           a bundled profile name or a YAML file
"""

from __future__ import annotations

import copy
import itertools
import math
import re
import signal
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from flight.control.controllers import SEED_HARDWARE_GAINS, SEED_SIMULATION_GAINS
from flight.errors import ConfigError, FlightError, InfeasibleTrajectory, LinkTimeout, PlanningError
from flight.files import load_vehicle
from flight.mission import mission_from_mapping
from flight.offboard.result import SAMPLE_COLUMNS
from flight.runlog import read_samples
from flight.runner import Handoff, RunOptions, fly

__all__ = ["RESULT_COLUMNS", "FlightJob", "FlyOptions", "apply_overrides", "expand_controller", "fly_options", "get_path", "run_job"]

RESULT_COLUMNS = (
    "key", "status", "reason", "outcome", "mission", "wall_time_s", "flight_time_s",
    "pos_avg_x_m", "pos_avg_y_m", "pos_avg_z_m", "pos_avg_m",
    "pos_rms_x_m", "pos_rms_y_m", "pos_rms_z_m",
    "pos_max_x_m", "pos_max_y_m", "pos_max_z_m",
    "vel_avg_x_m_s", "vel_avg_y_m_s", "vel_avg_z_m_s",
    "peak_tilt_deg", "peak_thrust_ratio", "failsafes", "anomalies",
)
"""Columns every row has, before the design point's own parameters (``param.<path>``).

``status``: ``completed`` (flown, landed, disarmed), ``failsafe`` (flown, ended on
a failsafe: the outcome names it), ``invalid`` (the design point is not a valid
mission: nothing flew), ``timeout`` (the wall-clock limit), ``error`` (the flight
crashed: ``reason`` has the exception).  ``pos_avg_m`` is the mean of the three
Table I averages; ``peak_thrust_ratio`` the largest thrust command over the
vehicle's maximum.
"""

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")
_PRESETS = {"seed_hardware": SEED_HARDWARE_GAINS, "seed_simulation": SEED_SIMULATION_GAINS}


@dataclass(frozen=True, slots=True)
class FlyOptions:
    """A spec's ``fly:`` section: ``autopilot`` (``px4`` | ``ardupilot``, the emulator's flavour and
    the stack's conventions) and ``pose_source`` (``mocap`` | ``autopilot``: the estimate)."""

    autopilot: str = "px4"
    pose_source: str = "mocap"


FLY_CHOICES: Mapping[str, tuple[str, ...]] = MappingProxyType({"autopilot": ("px4", "ardupilot"),
                                                               "pose_source": ("mocap", "autopilot")})


def fly_options(source: str, data: Any) -> FlyOptions:
    """Validate a spec's ``fly:`` section (absent: PX4 flavour, mocap as pose).

    Raises
    ------
    ConfigError
        Naming ``source``, the field and the fix.
    """
    if data is None:
        return FlyOptions()
    if not isinstance(data, Mapping):
        raise ConfigError(source, "fly", f"expected a mapping, got {data!r}", "write fly: {autopilot: px4, pose_source: autopilot}")
    for key, value in data.items():
        if key not in FLY_CHOICES:
            raise ConfigError(source, f"fly.{key}", "unknown key", f"use one of: {', '.join(FLY_CHOICES)}")
        if value not in FLY_CHOICES[key]:
            raise ConfigError(source, f"fly.{key}", f"{value!r} is not one of {', '.join(FLY_CHOICES[key])}",
                              f"use one of {', '.join(FLY_CHOICES[key])}")
    return FlyOptions(**data)


@dataclass(frozen=True, slots=True)
class FlightJob:
    """One lockstep flight of a design point.

    Attributes
    ----------
    key:
        Unique within its sweep, stable across runs (resuming finds flights by it);
        also the run directory's name.
    mission:
        The mission document (as its YAML parses), overrides applied.
    source:
        The mission file, absolute: names it in errors and anchors its relative paths.
    run_dir:
        Where the flight's run directory goes (absolute).
    wall_limit_s:
        Wall-clock limit of the whole flight, emulator start included.
    params:
        The design point's parameters, by override path (copied into the row).
    handoff:
        Lockstep hand-off; ``None`` picks :func:`flight.runner.lockstep_handoff`'s
        choice for this process's cores (a worker pinned to one core shares it).
    fly:
        How the emulator is flown (:class:`FlyOptions`): its autopilot flavour and the pose.
    """

    key: str
    mission: Mapping[str, Any]
    source: str
    run_dir: str
    wall_limit_s: float = 600.0
    params: Mapping[str, Any] = field(default_factory=dict)
    handoff: Handoff | None = None
    fly: FlyOptions = field(default_factory=FlyOptions)


def apply_overrides(doc: Mapping[str, Any], overrides: Mapping[str, Any], source: Path) -> dict[str, Any]:
    """A deep copy of the mission document ``doc`` with ``overrides`` (path -> value) set.

    A path into ``controller`` first expands ``controller: vehicle`` (the
    profile's controller) and a gains preset name into plain mappings, so one
    gain can be set.  Raises :class:`ConfigError` naming the path for a path
    that does not fit the document (an index into a scalar, an index past a list).
    """
    out = copy.deepcopy(dict(doc))
    for path, value in overrides.items():
        if path.split(".", 1)[0].startswith("controller") and path != "controller":
            expand_controller(out, source)
        _set(out, path, copy.deepcopy(value), str(source))
    return out


def expand_controller(doc: dict[str, Any], source: Path) -> None:
    """Write out ``controller: vehicle`` (the profile's controller) and a gains preset in ``doc``, in place."""
    controller = doc.get("controller", {})
    if controller == "vehicle":
        profile = load_vehicle(str(doc.get("vehicle", "nano")), relative_to=source.parent)
        controller = copy.deepcopy(dict(profile.controller)) if profile.controller is not None else {"kind": "pd"}
    if not isinstance(controller, Mapping):
        return  # mission validation names it
    controller = dict(controller)
    gains = controller.get("gains", "seed_hardware")
    if isinstance(gains, str) and gains in _PRESETS:
        preset = _PRESETS[gains]
        controller["gains"] = {"kp": list(preset.kp), "kd": list(preset.kd)}
    doc["controller"] = controller


def _steps(path: str, source: str) -> list[str | int]:
    """``controller.gains.kp[0]`` as ``["controller", "gains", "kp", 0]``."""
    steps: list[str | int] = []
    for part in path.split("."):
        m = _STEP.fullmatch(part)
        if m is None:
            raise ConfigError(source, path, f"'{part}' is not a field name", "write a dotted path such as controller.gains.kp[0]")
        steps.append(m.group(1))
        steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return steps


def get_path(doc: Mapping[str, Any], path: str) -> Any:
    """The value at a dotted path (``controller.gains.kp[0]``) of a document, ``None`` where absent."""
    try:
        steps = _steps(path, "")
    except ConfigError:
        return None
    node: Any = doc
    for step in steps:
        if isinstance(step, int):
            if not isinstance(node, list) or step >= len(node):
                return None
        elif not isinstance(node, Mapping) or step not in node:
            return None
        node = node[step]
    return node


def _set(doc: dict[str, Any], path: str, value: Any, source: str) -> None:
    steps = _steps(path, source)
    node: Any = doc
    for here, nxt in itertools.pairwise(steps):
        if isinstance(here, int):
            if not isinstance(node, list) or here >= len(node):
                raise ConfigError(source, path, f"index [{here}] is past the list", "index an existing element")
            node = node[here]
            continue
        if not isinstance(node, dict):
            raise ConfigError(source, path, f"'{here}' sits under a value, not a section", "check the path")
        if here not in node or node[here] is None:
            node[here] = [] if isinstance(nxt, int) else {}
        elif isinstance(nxt, int) and not isinstance(node[here], list):
            raise ConfigError(source, path, f"'{here}' is not a list", f"drop the [{nxt}]")
        node = node[here]
    last = steps[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ConfigError(source, path, f"index [{last}] is past the list", "index an existing element")
        node[last] = value
    elif not isinstance(node, dict):
        raise ConfigError(source, path, f"'{last}' sits under a value, not a section", "check the path")
    else:
        node[last] = value


class WallLimitExceeded(FlightError):
    """The flight ran past its job's wall-clock limit."""


@contextmanager
def _wall_limit(limit_s: float) -> Iterator[None]:
    """Raise :class:`WallLimitExceeded` in this thread after ``limit_s`` of wall time.

    Only the main thread can take a signal; elsewhere the executor's own limit
    (it kills the worker) is the only one.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def expire(signum: int, frame: object) -> None:
        raise WallLimitExceeded(f"the flight ran past its wall-clock limit of {limit_s:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, limit_s)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def run_job(job: FlightJob) -> dict[str, Any]:
    """Fly ``job`` and return its results row (:data:`RESULT_COLUMNS`, then ``param.<path>``).

    Never raises for the flight's own failures; the row's ``status`` and
    ``reason`` say what happened.  ``KeyboardInterrupt`` passes through.
    """
    start = time.perf_counter()
    row: dict[str, Any] = {c: None for c in RESULT_COLUMNS}
    row.update(key=job.key, mission=str(job.mission.get("name", Path(job.source).stem)), failsafes=0, anomalies=0)
    try:
        with _wall_limit(job.wall_limit_s):
            mission = mission_from_mapping(job.mission, Path(job.source))
            row["mission"] = mission.name
            options = RunOptions(lockstep=True, speed=None, run_dir=Path(job.run_dir), handoff=job.handoff,
                                 autopilot=job.fly.autopilot, pose_source=job.fly.pose_source)
            summary = fly(mission, options)
        row.update(_summary_figures(summary, Path(job.run_dir), mission.vehicle.max_thrust_n))
        row["status"] = "completed" if summary["completed"] else "failsafe"
        row["reason"] = "" if summary["completed"] else summary["outcome_message"]
    except (ConfigError, PlanningError, InfeasibleTrajectory) as exc:
        row.update(status="invalid", reason=str(exc))
    except WallLimitExceeded as exc:
        row.update(status="timeout", reason=str(exc))
    except LinkTimeout as exc:
        row.update(status="error", reason=f"the bundled emulator never answered: {exc}")
    except Exception as exc:  # noqa: BLE001 - a sweep goes on past a crashed flight; the row keeps the reason
        row.update(status="error", reason=f"{type(exc).__name__}: {exc}")
    row["wall_time_s"] = time.perf_counter() - start
    for path, value in job.params.items():
        row[f"param.{path}"] = value
    return row


def _summary_figures(summary: Mapping[str, Any], run_dir: Path, max_thrust_n: float) -> dict[str, Any]:
    pos, vel = summary["position_error"], summary["velocity_error"]
    out: dict[str, Any] = {"outcome": summary["outcome"], "flight_time_s": summary["duration_s"]}
    for i, axis in enumerate("xyz"):
        out[f"pos_avg_{axis}_m"] = pos["average"][i]
        out[f"pos_rms_{axis}_m"] = pos["rms"][i]
        out[f"pos_max_{axis}_m"] = pos["max"][i]
        out[f"vel_avg_{axis}_m_s"] = vel["average"][i]
    out["pos_avg_m"] = float(np.mean(pos["average"]))
    out["failsafes"] = 0 if summary["completed"] else 1
    out["anomalies"] = int(sum(v for v in summary.get("anomalies", {}).values() if isinstance(v, (int, float))))
    samples = read_samples(run_dir / "samples.csv")
    out["peak_tilt_deg"], out["peak_thrust_ratio"] = _peaks(samples, max_thrust_n)
    return out


def _peaks(samples: np.ndarray, max_thrust_n: float) -> tuple[float, float]:
    """Largest commanded tilt (deg) and thrust ratio over the airborne samples."""
    if len(samples) == 0:
        return math.nan, math.nan
    col = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
    rows = samples.reshape(-1, len(SAMPLE_COLUMNS))
    airborne = rows[rows[:, col["thrust_n"]] > 0.0]
    if len(airborne) == 0:
        return 0.0, 0.0
    roll, pitch = airborne[:, col["roll_cmd_rad"]], airborne[:, col["pitch_cmd_rad"]]
    tilt = np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))
    return float(tilt.max()), float(airborne[:, col["thrust_n"]].max() / max_thrust_n)
