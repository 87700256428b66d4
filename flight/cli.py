"""``flight``: fly missions, plan them, and report on runs.

Only this module prints.  Exit status: 0 success, 1 the flight ended on a
failsafe or was interrupted, 2 bad input (nothing armed), 3 the vehicle could
not be reached.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from flight.errors import ConfigError, FlightError, InfeasibleTrajectory, LinkTimeout, PlanningError
from flight.files import bundled_vehicle_names, check_number_options, load_vehicle, load_world
from flight.flightplan import FlightPlan, make_flight_plan
from flight.mavlink.signing import load_signing_key
from flight.mavlink.transport import parse_address
from flight.metrics import format_tables
from flight.mission import Mission, check_flight_volume, load_mission, mission_from_mapping
from flight.offboard.machine import OffboardFlight
from flight.offboard.result import Phase
from flight.runlog import read_summary
from flight.runner import RunOptions, connect_error_message, fly, new_run_dir
from flight.sweep.command import add_sweep_parser, sweep_main
from flight.sweep.tune_command import add_tune_parser, tune_main
from flight.vehicle import VehicleProfile

__all__ = ["build_parser", "main"]

_KIND_LETTER = {"quintic": "Q", "cubic": "C", "minsnap": "M"}


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default only when it says something (not None, not a bare flag's False)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or action.default is False:
            return action.help or ""
        return super()._get_help_string(action) or ""


def build_parser() -> argparse.ArgumentParser:
    """The ``flight`` argument parser."""
    parser = argparse.ArgumentParser(prog="flight", description="Offboard quadrotor flight stack over MAVLink.")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    sub = parser.add_subparsers(dest="command", required=True)

    fly_p = sub.add_parser("fly", help="fly a mission (against the bundled emulator unless --connect is given)",
                           formatter_class=_DefaultsFormatter)
    fly_p.add_argument("mission", type=Path, help="mission YAML file")
    fly_p.add_argument("--connect", metavar="URL", default=None,
                       help="vehicle address: udpout:HOST:PORT, udpin:HOST:PORT, HOST:PORT, tcp:HOST:PORT, "
                            "tcpin:HOST:PORT or serial:DEVICE[:BAUD]; "
                            "default: start the bundled emulator on a free loopback port")
    fly_p.add_argument("--speed", default="1", metavar="FACTOR|max",
                       help="'max' flies the bundled emulator in lockstep as fast as possible; "
                            "a number flies in real time scaled by that factor")
    fly_p.add_argument("--lockstep", action="store_true",
                       help="with --connect: the peer is a lockstep sim-vehicle (take time from its ticks)")
    fly_p.add_argument("--vehicle", metavar="NAME|FILE", default=None,
                       help=f"fly another vehicle profile ({', '.join(bundled_vehicle_names())} or a YAML file)")
    fly_p.add_argument("--run-dir", type=Path, default=None, help="output folder (default: a new one under logs/)")
    fly_p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                       help="how long to wait for the vehicle's first HEARTBEAT")
    fly_p.add_argument("--autopilot", default="auto", choices=["auto", "px4", "ardupilot"],
                       help="autopilot family; auto reads HEARTBEAT.autopilot (also the bundled emulator's flavour)")
    fly_p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                       help="MAVLink 2 signing key (32 raw bytes, 64 hex digits, or a passphrase); unsigned packets are rejected")
    fly_p.add_argument("--dry-run", action="store_true",
                       help="connect, set up and run every preflight check, stream setpoints, then stop: no mode switch, no arming")
    fly_p.add_argument("--pose-source", default="mocap", metavar="mocap|mocap:URL|autopilot",
                       help="mocap: ATT_POS_MOCAP/ODOMETRY on the vehicle link; mocap:URL: from a mocap bridge on another port "
                            "(e.g. mocap:udpin:0.0.0.0:14600); autopilot: the vehicle's LOCAL_POSITION_NED + ATTITUDE_QUATERNION")
    fly_p.add_argument("--forward-mocap", action="store_true",
                       help="forward mocap poses to the autopilot's estimator (PX4: ODOMETRY, vision; ArduPilot: VISION_POSITION_ESTIMATE)")
    fly_p.add_argument("--ardupilot-thrust", default="thrust", choices=["thrust", "climb_rate"],
                       help="ArduPilot: set GUID_OPTIONS bit 3 (thrust is thrust) or keep its climb-rate meaning and map to it")
    fly_p.add_argument("--geofence-margin", type=float, default=0.5, metavar="M",
                       help="geofence: the world's bounds (or the vehicle's flight volume) plus this margin")
    fly_p.add_argument("--min-battery", type=float, default=20.0, metavar="PCT",
                       help="preflight: lowest battery charge to arm with, where the vehicle reports one")

    plan_p = sub.add_parser(
        "plan", help="plan a mission (or a world from start to goal) without flying",
        description="Plan without flying: path cost, waypoints, nodes expanded, planning time and the trajectory. "
                    "Give a MISSION, or --world with --start and --goal.",
        formatter_class=_DefaultsFormatter)
    plan_p.add_argument("mission", type=Path, nargs="?", default=None, help="mission YAML file")
    plan_p.add_argument("--world", type=Path, default=None, help="world file (our YAML, or MEAM 620 / RotorPy JSON)")
    plan_p.add_argument("--start", type=_point, default=None, metavar="X,Y,Z", help="start point, m (with --world)")
    plan_p.add_argument("--goal", type=_point, default=None, metavar="X,Y,Z", help="goal point, m (with --world)")
    plan_p.add_argument("--resolution", type=float, default=0.1, metavar="M", help="grid resolution (with --world)")
    plan_p.add_argument("--margin", type=float, default=0.2, metavar="M", help="safety margin around obstacles (with --world)")
    plan_p.add_argument("--kind", default="quintic", choices=["quintic", "cubic", "minsnap"], help="trajectory kind (with --world)")
    plan_p.add_argument("--planner", default=None, choices=["astar", "dijkstra"], help="override the mission's planner")
    plan_p.add_argument("--vehicle", metavar="NAME|FILE", default=None, help="vehicle profile for the trajectory limits")
    plan_p.add_argument("--json", action="store_true", help="print the plan as JSON")
    plan_p.add_argument("--samples", type=int, default=None, metavar="N", help="with --json: N uniform trajectory samples")

    report_p = sub.add_parser("report", help="print Tables I and II of one or more run directories")
    report_p.add_argument("run_dirs", type=Path, nargs="+", metavar="RUN_DIR")
    report_p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    for p in (fly_p, plan_p, report_p):
        _add_rerun_options(p)
    add_sweep_parser(sub, _DefaultsFormatter)
    add_tune_parser(sub, _DefaultsFormatter)
    return parser


def _add_rerun_options(parser: argparse.ArgumentParser) -> None:
    """``--viewer``, ``--rerun-connect URL``, ``--rerun-save FILE.rrd`` (see :mod:`flight.viewer`)."""
    group = parser.add_argument_group("Rerun viewer (any combination)")
    group.add_argument("--viewer", action="store_true", help="start a local Rerun viewer and stream to it")
    group.add_argument("--rerun-connect", metavar="URL", default=None,
                       help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    group.add_argument("--rerun-save", metavar="FILE.rrd", type=Path, default=None, help="write a Rerun recording file")


def _point(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got '{text}'") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers X,Y,Z, got '{text}'")
    return values


def _glue_negative_points(argv: list[str]) -> list[str]:
    """``--start -1,2,3`` as ``--start=-1,2,3`` (argparse reads a leading minus as an option)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in ("--start", "--goal") and i + 1 < len(argv) and argv[i + 1][:1] == "-" and "," in argv[i + 1]:
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``flight``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(_glue_negative_points(list(sys.argv[1:] if argv is None else argv)))
    logging.basicConfig(level=args.log_level, format="%(name)s: %(message)s")
    try:
        check_number_options(_subparser(parser, args.command), args)
        if getattr(args, "rerun_save", None) is not None:
            _output_path("--rerun-save", args.rerun_save, folder=False)
        if args.command == "fly":
            return _fly(args)
        if args.command == "report":
            return _report(args)
        if args.command == "plan":
            return _plan(args)
        if args.command == "sweep":
            return sweep_main(args)
        if args.command == "tune":
            return tune_main(args)
    except ConfigError as exc:
        print(f"flight: error: {exc}", file=sys.stderr)
        return 2
    except (PlanningError, InfeasibleTrajectory) as exc:
        where = f"{args.mission}: " if getattr(args, "mission", None) and str(args.mission) not in str(exc) else ""
        print(f"flight: error: {where}{exc}", file=sys.stderr)
        return 2
    except FlightError as exc:
        print(f"flight: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # Output piped into `head` and closed: not an error of ours.
        sys.stderr.close()
        return 0
    parser.error(f"unknown command {args.command}")
    return 2


def _subparser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser:
    """The parser of one ``flight`` command (``fly``, ``plan``, ``report``)."""
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    sub: argparse.ArgumentParser = action.choices[command]
    return sub


def _option_vehicle(name_or_path: str) -> VehicleProfile:
    """``--vehicle``: a bad profile is the option's error, with the profile's own field."""
    try:
        return load_vehicle(name_or_path)
    except ConfigError as exc:
        inner = f"{exc.source}: {exc.field}" if exc.field and exc.field != "vehicle" else exc.source
        raise ConfigError("--vehicle", "vehicle", f"{inner}: {exc.problem}", exc.fix) from exc


def _check_address(option: str, url: str) -> None:
    """The form of a link address, checked before the run directory exists (opening it comes later)."""
    scheme, _, rest = url.partition(":")
    if scheme == "serial" or url.startswith("/dev/") or url.upper().startswith("COM"):
        return
    try:
        parse_address(f"udp:{rest}" if scheme in ("tcp", "tcpin") else url, source=option)
    except ConfigError as exc:
        raise ConfigError(option, exc.field, exc.problem.replace(f"udp:{rest}", url), exc.fix) from exc


def _output_path(option: str, path: Path, *, folder: bool) -> None:
    """An output path must be creatable: refuse one below a regular file, before anything starts."""
    target = path if folder else path.parent
    for parent in (target, *target.parents):
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(option, option.lstrip("-").replace("-", "_"), f"{parent} is a file, not a folder",
                                  "give a path in a folder you can write to")
            return


def _load(args: argparse.Namespace) -> Mission:
    mission = load_mission(args.mission)
    if args.vehicle is not None:
        vehicle = _option_vehicle(args.vehicle)
        mission = mission.with_vehicle(vehicle, str(Path(args.vehicle).resolve()) if Path(args.vehicle).is_file() else args.vehicle)
        check_flight_volume(mission, source=f"{args.mission} flown with --vehicle {args.vehicle}")
    return mission


class _Status:
    """Live status line on a terminal (phase, mission time / total, position error, pose rate);
    phase changes as plain lines otherwise.  A flight sink: it sees every samples row."""

    _T, _PHASE, _MISSION_T, _AGE = 0, 1, 2, 25  # columns of offboard.SAMPLE_COLUMNS

    def __init__(self, total_s: float) -> None:
        self._tty = sys.stderr.isatty()
        self._total_s = total_s
        self._phase: float | None = None
        self._last_wall = 0.0
        self._fresh: collections.deque[float] = collections.deque()

    def start(self, mission: Mission, plan: FlightPlan) -> None:
        """Nothing to prepare."""

    def event(self, time_s: float, text: str) -> None:
        """Events reach the run directory; the status line shows phases from the rows."""

    def finish(self, result: object) -> None:
        """Nothing to close (see :meth:`close`)."""

    def sample(self, row: tuple[float, ...]) -> None:
        now, phase = row[self._T], row[self._PHASE]
        if row[self._AGE] == 0.0:
            fresh = self._fresh
            fresh.append(now)
            while fresh and fresh[0] < now - 1.0:
                fresh.popleft()
        if phase != self._phase:
            self._phase = phase
            if not self._tty:
                print(f"t={now:8.3f} s  {Phase(int(phase)).name}", file=sys.stderr, flush=True)
        if self._tty:
            wall = time.monotonic()
            if wall - self._last_wall >= 0.1:
                self._last_wall = wall
                error_m = math.dist(row[3:6], row[6:9])
                shown = max(row[self._MISSION_T], 0.0)
                print(f"\r{Phase(int(phase)).name:<13} t {shown:6.1f}/{self._total_s:.1f} s  "
                      f"error {error_m * 100:5.1f} cm  pose {len(self._fresh):3d} Hz ",
                      end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._tty:
            print(file=sys.stderr)


def _fly(args: argparse.Namespace) -> int:
    mission = _load(args)
    if args.speed == "max":
        speed, lockstep = None, True
        if args.connect is not None and not args.lockstep:
            raise ConfigError("--speed", "speed", "'max' needs a lockstep peer", "add --lockstep (sim-vehicle --lockstep) or give a factor")
    else:
        try:
            speed = float(args.speed)
        except ValueError:
            raise ConfigError("--speed", "speed", f"'{args.speed}' is not a number", "give 'max' or a factor such as 1") from None
        if not (math.isfinite(speed) and speed > 0):
            raise ConfigError("--speed", "speed", f"must be a finite number > 0, got {speed}", "give 'max' or a factor such as 1")
        lockstep = bool(args.lockstep)
    plan = make_flight_plan(mission)
    run_dir = args.run_dir or new_run_dir(mission)
    _output_path("--run-dir", run_dir, folder=True)
    if args.pose_source not in ("mocap", "autopilot") and not args.pose_source.startswith("mocap:"):
        raise ConfigError("--pose-source", "pose_source", f"unknown source '{args.pose_source}'",
                          "use mocap, mocap:udpin:HOST:PORT or autopilot")
    if args.connect is not None:
        _check_address("--connect", args.connect)
    if args.pose_source.startswith("mocap:"):
        _check_address("--pose-source", args.pose_source.split(":", 1)[1])
    if args.forward_mocap and args.pose_source == "autopilot":
        raise ConfigError("--forward-mocap", "forward_mocap", "there is no mocap to forward with --pose-source autopilot",
                          "drop --forward-mocap or use a mocap pose source")
    if args.signing_key is not None:
        load_signing_key(args.signing_key)  # a bad key file is an input error, before anything starts
    options = RunOptions(connect=args.connect, lockstep=lockstep, speed=speed, run_dir=run_dir,
                         connect_timeout_s=args.connect_timeout, autopilot=args.autopilot,
                         signing_key=args.signing_key, dry_run=args.dry_run, pose_source=args.pose_source,
                         forward_mocap=args.forward_mocap, ardupilot_thrust=args.ardupilot_thrust,
                         geofence_margin_m=args.geofence_margin, min_battery_pct=args.min_battery)
    status = _Status(plan.trajectory.duration_s + mission.hold_s)
    flights: list[OffboardFlight] = []

    def interrupt(signum: int, frame: FrameType | None) -> None:
        for f in flights:
            f.interrupt_requested = True
        if not flights:
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        summary = fly(mission, options, on_flight=flights.append, plan=plan,
                      sinks=[status, *_rerun_sinks(args, mission.name)])
    except LinkTimeout as exc:
        status.close()
        print(f"flight: error: {connect_error_message(exc, args.connect or 'the bundled emulator')}", file=sys.stderr)
        return 3
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    status.close()
    _print_run(summary)
    print(run_dir)
    return 0 if summary["completed"] or summary["outcome"] == "DRY_RUN" else 1


def _rerun_sinks(args: argparse.Namespace, name: str) -> list[Any]:
    if args.viewer or args.rerun_connect or args.rerun_save:
        from flight import viewer  # rerun loads only when asked for

        return viewer.sinks_from_args(args, name)
    return []


def _print_run(summary: dict[str, Any]) -> None:
    print(f"{summary['mission']}: {summary['outcome_message']} "
          f"({summary['duration_s']:.1f} s flown in {summary['wall_time_s']:.2f} s wall, {summary['samples']} samples)")
    print(format_tables([(summary["mission"], _KIND_LETTER.get(summary.get("trajectory_kind", ""), "?"), summary)]), end="")


def _report(args: argparse.Namespace) -> int:
    runs = []
    for run_dir in args.run_dirs:
        # A run without summary.json (its offboard process was killed) is rebuilt from its samples.
        summary = read_summary(run_dir)
        name = str(summary.get("mission", run_dir.name))
        if not summary.get("complete", True):
            name += " (INCOMPLETE)"
        runs.append((name, _KIND_LETTER.get(summary.get("trajectory_kind", ""), "?"), summary))
    if args.viewer or args.rerun_connect or args.rerun_save:
        from flight import viewer

        viewer.replay_from_args(args, args.run_dirs)
    if args.json:
        print(json.dumps([{"run_dir": str(d), "mission": s["mission"], "type": k,
                           "complete": bool(s.get("complete", True)), "outcome": s.get("outcome"),
                           "outcome_message": s.get("outcome_message"), "last_tick_s": s.get("last_tick_s"),
                           "samples": s.get("samples"), "duration_s": s.get("duration_s"),
                           "position_error": s["position_error"], "velocity_error": s["velocity_error"]}
                          for d, (_, k, s) in zip(args.run_dirs, runs)], indent=2))
    else:
        print(format_tables(runs), end="")
        for run_dir, (_, _, s) in zip(args.run_dirs, runs):
            if not s.get("complete", True):
                last = s.get("last_tick_s")
                when = "no control tick was logged" if last is None else f"last tick at t = {last:.3f} s"
                print(f"{run_dir}: {s['outcome_message']}; {when} ({s.get('samples', 0)} samples, "
                      f"{s.get('tracked_samples', 0)} in TRACK/HOLD)")
    return 0


def _plan_mission(args: argparse.Namespace) -> Mission:
    if args.mission is not None:
        if args.world is not None or args.start is not None or args.goal is not None:
            raise ConfigError("flight plan", "--world", "give a MISSION or --world/--start/--goal, not both", "drop one of them")
        return _load(args)
    if args.world is None or args.start is None or args.goal is None:
        raise ConfigError("flight plan", "--world", "needs a MISSION, or all of --world, --start and --goal", "e.g. flight plan --world map.json --start 0,0,1 --goal 5,5,1")
    try:
        world = load_world(args.world)
    except ConfigError as exc:
        raise ConfigError(f"--world {exc.source}", exc.field, exc.problem, exc.fix) from exc
    vehicle = _option_vehicle(args.vehicle or "nano")
    # Plan on the map's own bounds: a map is not bound to one lab's flight volume.
    vehicle = dataclasses.replace(vehicle, flight_volume_m=world.bounds_m)
    data = {
        "name": Path(args.world).stem,
        "vehicle": args.vehicle or "nano",
        "route": {"world": str(Path(args.world).resolve()), "start": list(args.start), "goal": list(args.goal),
                  "resolution_m": args.resolution, "margin_m": args.margin},
        "filter": {"method": "line_of_sight"},
        "trajectory": {"kind": args.kind, "allocation": "limits", "time_scaling": "auto"},
    }
    try:
        return mission_from_mapping(data, Path(args.world), vehicle=vehicle)
    except ConfigError as exc:
        # The mission is made of options here: name the option, not the field they filled.
        options = {"route.resolution_m": "--resolution", "route.margin_m": "--margin", "route.start": "--start",
                   "route.goal": "--goal", "trajectory.kind": "--kind"}
        option = next((o for f, o in options.items() if exc.field.startswith(f)), None)
        if option is None:
            raise
        raise ConfigError(option, option[2:], exc.problem, f"give {option} a valid value ({exc.fix})") from exc


def _plan(args: argparse.Namespace) -> int:
    mission = _plan_mission(args)
    if args.samples is not None and args.samples < 2:
        raise ConfigError("--samples", "samples", f"needs at least 2, got {args.samples}", "give e.g. --samples 200")
    plan = make_flight_plan(mission, planner=args.planner)
    doc = plan.to_json(mission, args.samples)
    if args.viewer or args.rerun_connect or args.rerun_save:
        from flight import viewer

        viewer.show_plan_from_args(args, mission, plan)
    if args.json:
        print(json.dumps(doc))
        return 0
    _print_plan(mission, plan, doc)
    return 0


def _print_plan(mission: Mission, plan: FlightPlan, doc: dict[str, Any]) -> None:
    if plan.route is not None:
        r = plan.route
        print(f"plan: {mission.name} ({r.plan.planner}, {r.plan.connectivity}-connected, "
              f"{r.grid.resolution_m:g} m grid, {r.grid.margin_m:g} m margin, grid {'x'.join(map(str, r.grid.shape))})")
    else:
        print(f"plan: {mission.name} (explicit waypoints, filter {mission.filter.method})")
    print(f"  path cost        {doc['cost_m']:.3f} m ({len(doc['path'])} points)")
    print(f"  waypoints        {len(doc['waypoints'])}" + (f" ({plan.repairs} added to keep the curve clear)" if plan.repairs else ""))
    print(f"  nodes expanded   {doc['nodes_expanded']}")
    print(f"  planning time    {doc['planning_time_s']:.4f} s" + (f" (grid build {doc['grid_build_time_s']:.3f} s)" if "grid_build_time_s" in doc else ""))
    print(f"  trajectory       {plan.trajectory.kind}, {doc['trajectory_duration_s']:.2f} s; peaks: speed "
          f"{doc['peak_speed_m_s']:.2f} m/s, acceleration {doc['peak_acceleration_m_s2']:.2f} m/s^2, "
          f"tilt {doc['peak_tilt_deg']:.1f} deg, thrust {100 * doc['peak_thrust_ratio']:.0f} % of available")
    for i, (p, t) in enumerate(zip(doc["waypoints"], doc["knots_s"])):
        print(f"    {i:3d}  t={t:7.2f} s  [{p[0]:7.3f}, {p[1]:7.3f}, {p[2]:7.3f}]")
