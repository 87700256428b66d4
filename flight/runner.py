"""Running a mission: build its trajectory, reach the vehicle, fly, write the run directory.

This is the edge where processes and files live (with :mod:`flight.cli`):
it starts the bundled emulator as a child process when no address is given,
opens the UDP link, and writes::

    RUN_DIR/mission.yaml   the mission as flown (vehicle and emulator resolved)
    RUN_DIR/plan.json      world, planned path, waypoints, trajectory samples (``flight plan --json``)
    RUN_DIR/samples.csv    one row per control tick (columns: offboard.SAMPLE_COLUMNS), appended as it flies
    RUN_DIR/events.jsonl   one event per line ({"t_s", "event"}), appended as it flies
    RUN_DIR/traffic.tlog   every MAVLink packet both ways (pymavlink's mavlogdump.py reads it)
    RUN_DIR/summary.json   outcome, Tables I-II numbers, events, link counters (written last:
                           without it, flight.runlog.read_summary rebuilds one from the others)
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import os
import select
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Self

import yaml

from flight.control.controllers import GeometricController, PDController
from flight.errors import ConfigError, LinkTimeout
from flight.flightplan import FlightPlan, make_flight_plan
from flight.mavlink.link import MavlinkLink
from flight.mavlink.signing import load_signing_key
from flight.mavlink.tlog import TlogWriter
from flight.mavlink.transport import BUSY_POLL_AVAILABLE, Transport, UdpTransport, open_transport
from flight.metrics import tracking_errors
from flight.mission import Mission
from flight.offboard.clock import VehicleClock
from flight.offboard.config import FlightConfig, PathCheck, SafetyOptions
from flight.offboard.machine import OffboardFlight
from flight.offboard.result import SAMPLE_COLUMNS, FlightResult, Phase
from flight.offboard.sinks import FlightSink
from flight.runlog import RunLog, read_samples
from flight.trajectory.piecewise import Trajectory

__all__ = ["BUSY_POLL_S", "EmulatorProcess", "Handoff", "RunOptions", "flight_config", "fly", "lockstep_handoff",
           "new_run_dir"]


Handoff = Literal["plain", "shared-core", "busy-poll"]
"""How the offboard process and the emulator hand each lockstep tick to each other."""

BUSY_POLL_S = 0.001
"""Longest busy poll per receive in ``busy-poll`` hand-offs, s: well above either side's
turn (tens of microseconds), so a tick is picked up without a wake-up; a peer that
takes longer (a sink writing a file) is waited for asleep."""


def lockstep_handoff(lockstep: bool, speed: float | None) -> Handoff:
    """The fastest safe hand-over between the two processes of an embedded run.

    In lockstep the processes take turns and never compute at once, so what a
    tick costs beyond their Python is the hand-over itself.  Measured on the
    2-core reference machine (a bare UDP ping-pong of raw bytes, and a 200 Hz
    hover with ``benchmarks/bench_loop.py``):

    * ``busy-poll`` (lockstep as fast as possible, two or more cores): each
      process on its own core polls its socket while the other computes.
      5 us per ping-pong, and each side keeps its caches warm: 70-76 us per
      hover tick against 104-117 us sharing a core.
    * ``shared-core`` (lockstep at a set speed, or one core): both pinned to one
      core, where a hand-over is a plain context switch (6 us per ping-pong),
      while sleeping across two cores costs a wake-up (79 us).  No core is kept busy.
    * ``plain``: real time, where the emulator paces itself and nothing is gained.
    """
    if not lockstep:
        return "plain"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if speed is None and cores >= 2 and BUSY_POLL_AVAILABLE:
        return "busy-poll"
    return "shared-core" if hasattr(os, "sched_setaffinity") else "plain"


@dataclass(frozen=True, slots=True)
class RunOptions:
    """How to fly: where, how fast, and where the outputs go.

    Attributes
    ----------
    connect:
        Vehicle address (``udpout:HOST:PORT`` ...); ``None`` starts the bundled emulator.
    lockstep:
        Take time from the emulator's lockstep ticks.
    speed:
        ``None`` for as fast as possible (lockstep), else a real-time factor.
    run_dir:
        Output folder (created).
    connect_timeout_s:
        Wall-clock wait for the first HEARTBEAT.
    autopilot:
        ``auto``, ``px4`` or ``ardupilot`` (also the bundled emulator's flavour).
    signing_key:
        MAVLink 2 signing key file (also given to the bundled emulator).
    dry_run:
        Everything except mode switch and arming.
    pose_source:
        ``mocap``, ``mocap:ADDRESS`` (a mocap bridge's port) or ``autopilot``.
    forward_mocap:
        Forward mocap poses to the autopilot's estimator.
    ardupilot_thrust:
        ``thrust`` (GUID_OPTIONS bit 3) or ``climb_rate``.
    geofence_margin_m:
        Margin around the world's bounds (or the flight volume) before the fence trips.
    min_battery_pct:
        Preflight battery minimum where the vehicle reports one.
    emulator_args:
        Extra ``sim-vehicle`` options for the bundled emulator (tests inject faults this way).
    handoff:
        How the bundled emulator and this process pass lockstep ticks (see
        :func:`lockstep_handoff`); ``None`` picks the fastest for the mode and machine.
    """

    connect: str | None = None
    lockstep: bool = True
    speed: float | None = None
    run_dir: Path = Path("logs/run")
    connect_timeout_s: float = 10.0
    autopilot: str = "auto"
    signing_key: Path | None = None
    dry_run: bool = False
    pose_source: str = "mocap"
    forward_mocap: bool = False
    ardupilot_thrust: str = "thrust"
    geofence_margin_m: float = 0.5
    min_battery_pct: float = 20.0
    emulator_args: tuple[str, ...] = ()
    handoff: Handoff | None = None


def new_run_dir(mission: Mission, root: Path = Path("logs")) -> Path:
    """A fresh timestamped folder name under ``root`` (not created)."""
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    candidate = root / f"{stamp}-{mission.name}"
    n = 1
    while candidate.exists():
        n += 1
        candidate = root / f"{stamp}-{mission.name}-{n}"
    return candidate


class EmulatorProcess:
    """The bundled emulator as a child process on a free loopback port (a context manager)."""

    def __init__(self, args: list[str], *, handoff: Handoff = "plain") -> None:
        self._args = args + (["--busy-poll", repr(BUSY_POLL_S)] if handoff == "busy-poll" else [])
        self.handoff = handoff
        self._share_core = handoff == "shared-core" and hasattr(os, "sched_setaffinity")
        self._saved_affinity: set[int] | None = None
        self._proc: subprocess.Popen[str] | None = None
        self.address = ""
        self.banner = ""

    @classmethod
    def for_mission(cls, mission: Mission, plan: FlightPlan, *, lockstep: bool, speed: float | None,
                    handoff: Handoff = "plain") -> EmulatorProcess:
        """Emulator options from the mission's ``emulator`` section and vehicle."""
        em = mission.emulator
        vehicle_arg = mission.vehicle_ref
        candidate = (mission.source.parent / vehicle_arg) if not Path(vehicle_arg).is_absolute() else Path(vehicle_arg)
        if candidate.suffix in (".yaml", ".yml") and candidate.is_file():
            vehicle_arg = str(candidate.resolve())
        start = em.start_m
        if start is None:
            first = plan.waypoints_m[0]
            start = (float(first[0]), float(first[1]), 0.0)
        args = [
            "--listen", "127.0.0.1:0",
            "--vehicle", vehicle_arg,
            "--physics-rate", repr(em.physics_rate_hz),
            "--mocap-rate", repr(em.mocap.rate_hz),
            "--mocap-noise", repr(em.mocap.position_noise_m),
            "--mocap-attitude-noise", repr(em.mocap.attitude_noise_rad),
            "--mocap-latency", repr(em.mocap.latency_s),
            "--dropout-probability", repr(em.mocap.dropout_probability),
            "--dropout-mean", repr(em.mocap.dropout_mean_s),
            "--seed", str(em.seed),
            "--start=" + ",".join(repr(float(v)) for v in start),  # '=' keeps a leading minus a value
            "--setpoint-timeout", repr(em.setpoint_timeout_s),
        ]
        if mission.vehicle.name != "" and em.true_mass_kg is not None:
            args += ["--mass", repr(em.true_mass_kg)]
        for start_s, duration_s in em.mocap.scheduled_dropouts:
            args += ["--dropout", f"{start_s!r}:{duration_s!r}"]
        args += em.faults.options()  # none for a fault-free mission
        if lockstep:
            args += ["--lockstep", "--speed", "max" if speed is None else repr(speed)]
        else:
            args += ["--speed", repr(speed or 1.0)]
        return cls(args, handoff=handoff)

    @property
    def args(self) -> list[str]:
        """Command-line options passed to ``sim-vehicle``."""
        return list(self._args)

    def __enter__(self) -> Self:
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "sim_vehicle", *self._args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        assert self._proc.stdout is not None
        try:
            # The first start on a machine compiles the physics kernels (numba): allow a minute.
            ready, _, _ = select.select([self._proc.stdout], [], [], 60.0)
            line = self._proc.stdout.readline() if ready else ""
        except BaseException:
            # Interrupted while it starts (Ctrl-C, a sweep's wall-clock limit): __exit__ will not
            # run, and a lockstep emulator would wait for its peer for ever.
            self._proc.kill()
            self._proc.wait(timeout=10)
            raise
        if "listening on" not in line:
            self._proc.kill()
            self._proc.wait(timeout=10)
            err = self._proc.stderr.read() if self._proc.stderr else ""
            raise ConfigError("emulator", "", f"the bundled emulator did not start: {err.strip() or line.strip()}", "check the mission's emulator section")
        self.banner = line.strip()
        self.address = line.split("listening on ", 1)[1].split()[0]
        if self._share_core:
            # In lockstep the two processes take turns, never run at once; on one
            # core each hand-over is a plain context switch instead of a
            # cross-core wake-up (6 us against 79 us for a bare UDP ping-pong on
            # the 2-core reference machine).
            allowed = os.sched_getaffinity(0)
            core = {max(allowed)}
            self._saved_affinity = allowed
            os.sched_setaffinity(0, core)
            os.sched_setaffinity(self._proc.pid, core)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved_affinity is not None:
            os.sched_setaffinity(0, self._saved_affinity)
            self._saved_affinity = None
        if self._proc is None:
            return
        self._proc.terminate()
        try:
            self._proc.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.communicate()


def _controller(mission: Mission) -> PDController | GeometricController:
    v = mission.vehicle
    spec = mission.controller
    limits = {"mass_kg": v.mass_kg, "max_thrust_n": v.max_thrust_n, "max_tilt_rad": math.radians(v.limits.max_tilt_deg)}
    drag: tuple[float, float, float] = (0.0, 0.0, 0.0)
    if spec.drag_compensation:
        c = v.drag_coefficient_n_s_m
        drag = (c[0] / v.mass_kg, c[1] / v.mass_kg, c[2] / v.mass_kg)
    # An identification flight (an excitation) measures the autopilot's own loop from a quiet hover:
    # on the emulator's PX4 model, behind the lead the roll before the step swung 2 deg more and
    # moved the step's measured rise from 0.28 to 0.41 s, so it flies the law unled.
    lead = v.attitude_time_constant_s if spec.attitude_lead and mission.excitation is None else 0.0
    if spec.kind == "geometric":
        return GeometricController(spec.gains, integral=spec.integral, bias_compensation=spec.bias_compensation,
                                   drag_1_s=drag, attitude_lead_s=lead, **limits)
    return PDController(spec.gains, bias_compensation=spec.bias_compensation, drag_1_s=drag, attitude_lead_s=lead, **limits)


def fly(
    mission: Mission,
    options: RunOptions,
    *,
    on_tick: Callable[[Phase, float, float, float], None] | None = None,
    on_flight: Callable[[OffboardFlight], None] | None = None,
    plan: FlightPlan | None = None,
    sinks: Sequence[FlightSink] = (),
) -> dict[str, Any]:
    """Fly ``mission`` and write its run directory; returns the summary (also in summary.json).

    ``on_flight`` receives the flight object before it starts (the CLI uses
    it to route Ctrl-C to :attr:`OffboardFlight.interrupt_requested`);
    ``sinks`` receive the flight live (:mod:`flight.offboard.sinks`).

    Raises
    ------
    ConfigError, PlanningError, InfeasibleTrajectory
        The mission cannot be flown as written (raised before anything starts).
    LinkTimeout
        Nothing answered at the address.
    """
    if options.handoff not in (None, "plain") and not options.lockstep:
        raise ConfigError("options", "handoff", f"'{options.handoff}' is a lockstep hand-off; this run is in real time",
                          "leave handoff unset (or 'plain') for real time")
    if options.handoff == "busy-poll" and not BUSY_POLL_AVAILABLE:
        raise ConfigError("options", "handoff", "busy polling needs MSG_DONTWAIT, which this platform lacks",
                          "use 'shared-core', or leave handoff unset")
    plan = plan or make_flight_plan(mission)
    trajectory = plan.trajectory
    run_dir = options.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    emulator: EmulatorProcess | None = None
    if options.connect is None:
        handoff = options.handoff or lockstep_handoff(options.lockstep, options.speed)
        emulator = EmulatorProcess.for_mission(mission, plan, lockstep=options.lockstep, speed=options.speed)
        emulator = EmulatorProcess(emulator.args + _emulator_extras(options), handoff=handoff)
    fence = tuple(plan.world.bounds_m) if plan.world is not None else tuple(mission.vehicle.flight_volume_m)
    _write_mission(run_dir, mission, emulator)
    _write_plan(run_dir, mission, plan)
    # The run log writes samples.csv and events.jsonl as the flight goes, so that a process
    # killed mid-flight leaves them readable (flight.runlog); summary.json comes last.
    runlog = RunLog(run_dir)
    flight_sinks = (runlog, *sinks)
    for sink in flight_sinks:
        sink.start(mission, plan)
    wall_origin_us = int(time.time() * 1e6)
    try:
        with open(run_dir / "traffic.tlog", "wb") as tlog_file:
            if emulator is not None:
                with emulator:
                    udp = UdpTransport.connect(*_host_port(emulator.address))
                    if emulator.handoff == "busy-poll":
                        udp.busy_poll_s = BUSY_POLL_S
                    result = _fly_over(mission, trajectory, udp, options, tlog_file, wall_origin_us, on_tick, on_flight,
                                       flight_sinks, fence, plan.path_check())
            else:
                assert options.connect is not None
                transport = open_transport(options.connect)
                result = _fly_over(mission, trajectory, transport, options, tlog_file, wall_origin_us, on_tick, on_flight,
                                   flight_sinks, fence, plan.path_check())
        runlog.finish(result)
    finally:
        runlog.close()
    result.samples = read_samples(run_dir / "samples.csv")
    summary = _write_results(run_dir, mission, trajectory, result)
    for sink in sinks:
        sink.finish(result)
    return summary


def _host_port(address: str) -> tuple[str, int]:
    host, _, port = address.rpartition(":")
    return host, int(port)


def _emulator_extras(options: RunOptions) -> list[str]:
    extras = list(options.emulator_args)
    if options.autopilot == "ardupilot":
        extras += ["--autopilot", "ardupilot"]
    if options.signing_key is not None:
        extras += ["--signing-key", str(options.signing_key)]
    return extras


def flight_config(mission: Mission, options: RunOptions) -> FlightConfig:
    """The offboard loop's settings for ``mission`` flown with ``options``."""
    return FlightConfig(
        pose_timeout_s=mission.pose_timeout_s,
        hold_s=mission.hold_s,
        takeoff_speed_m_s=mission.takeoff_speed_m_s,
        land_speed_m_s=mission.land_speed_m_s,
        expected_pose_rate_hz=mission.emulator.mocap.rate_hz,
        connect_timeout_s=options.connect_timeout_s,
        geofence_margin_m=options.geofence_margin_m,
        min_battery_pct=options.min_battery_pct,
        excitation=mission.excitation,
        hold_heading=mission.trajectory.yaw_rad is None,
        attitude_offset_compensation=mission.controller.attitude_offset_compensation,
        # An identification flight hovers quietly, as for the lead (_controller): on the emulator's
        # PX4 model the fast bias busied the roll commands before the roll step and moved its fitted
        # delay and lag from 0.116 + 0.152 s to 0.106-0.112 + 0.158-0.168 s.
        estimate_bias_noise_m_s2_per_sqrt_s=(mission.controller.estimate_bias_noise_m_s2_per_sqrt_s
                                             if mission.excitation is None else None),
    )


def _fly_over(
    mission: Mission, trajectory: Trajectory, transport: Transport, options: RunOptions, tlog_file: Any,
    wall_origin_us: int, on_tick: Callable[[Phase, float, float, float], None] | None,
    on_flight: Callable[[OffboardFlight], None] | None, sinks: Sequence[FlightSink],
    fence: tuple[float, ...] | None = None, path_check: PathCheck | None = None,
) -> FlightResult:
    wall_start = time.monotonic()
    # Real time runs on the vehicle's clock (its telemetry's stamps), expected to
    # run at ``speed`` times the wall: a firmware simulation sped up, or slowed
    # by a busy machine, is flown on the time it lives in.
    clock = VehicleClock(options.speed or 1.0)
    flight: OffboardFlight | None = None

    def stamp() -> int:
        # Lockstep records carry simulated time on the wall clock's epoch.
        now = flight._now if (flight is not None and options.lockstep) else time.monotonic() - wall_start
        return wall_origin_us + int(now * 1e6)

    key = load_signing_key(options.signing_key) if options.signing_key is not None else None
    pose_transport = None
    source = options.pose_source
    if source.startswith("mocap:"):
        pose_transport = open_transport(source.split(":", 1)[1])
        source = "mocap"
    link = MavlinkLink(transport, tlog=TlogWriter(tlog_file, stamp), signing_key=key, pose_transport=pose_transport)
    safety = SafetyOptions(autopilot=options.autopilot, pose_source=source, forward_mocap=options.forward_mocap,
                           dry_run=options.dry_run, geofence_m=fence,  # type: ignore[arg-type]
                           ardupilot_thrust=options.ardupilot_thrust, path_check=path_check)
    config = flight_config(mission, options)
    # The run log (a sink) keeps the rows on disk; the flight keeps none, so a long flight's
    # memory stays flat. The samples are read back from the file once it has ended.
    flight = OffboardFlight(link, trajectory, _controller(mission), mission.vehicle, config,
                            lockstep=options.lockstep, clock=clock, on_tick=on_tick, sinks=sinks, safety=safety,
                            keep_samples=False)
    if on_flight is not None:
        on_flight(flight)
    try:
        result = flight.run()
    finally:
        link.close()
    stats = link.stats
    counters = (f"link: {stats.packets_received} packets in, {stats.packets_sent} out, "
                f"{stats.bad_packets} bad, {stats.unknown_packets} of unknown messages, {stats.foreign_packets} foreign")
    if key is not None:
        counters += f", signed; {stats.unsigned_rejected} unsigned and {stats.bad_signatures} wrongly signed rejected"
    result.events.append((round(result.sim_time_s, 6), counters))
    result.link_stats = dataclasses.asdict(stats)
    return result


def _write_mission(run_dir: Path, mission: Mission, emulator: EmulatorProcess | None) -> None:
    flown = dict(mission.raw)
    flown["name"] = mission.name
    flown["vehicle"] = mission.vehicle_ref
    doc = {"mission": flown, "source": str(mission.source), "vehicle_profile": dataclasses.asdict(mission.vehicle)}
    if emulator is not None:
        doc["emulator_args"] = emulator.args
    (run_dir / "mission.yaml").write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def _write_plan(run_dir: Path, mission: Mission, plan: FlightPlan) -> None:
    # Enough to redraw the scene later without the mission's files (replays, reports).
    samples = max(2, int(plan.trajectory.duration_s * 20.0) + 1)
    doc = plan.to_json(mission, samples)
    if plan.world is not None:
        doc["world"] = {"name": plan.world.name, "bounds_m": list(plan.world.bounds_m),
                        "blocks_m": plan.world.blocks_array().tolist()}
    (run_dir / "plan.json").write_text(json.dumps(doc) + "\n", encoding="utf-8")


def _write_results(run_dir: Path, mission: Mission, trajectory: Trajectory, result: FlightResult) -> dict[str, Any]:
    samples = result.samples
    errors = tracking_errors(samples.reshape(-1, len(SAMPLE_COLUMNS)), SAMPLE_COLUMNS)
    duration = float(samples[-1, 0] - samples[0, 0]) if len(samples) else 0.0
    summary: dict[str, Any] = {
        "mission": mission.name,
        "complete": True,
        "completed": result.outcome.completed,
        "outcome": result.outcome.name,
        "outcome_message": result.outcome.value,
        "trajectory_kind": trajectory.kind,
        "trajectory_duration_s": float(trajectory.duration_s),
        "vehicle": mission.vehicle.name,
        "duration_s": duration,
        "last_tick_s": float(samples[-1, 0]) if len(samples) else None,
        "samples": len(samples),
        "tracked_samples": errors["samples"],
        "wall_time_s": result.wall_time_s,
        "position_error": errors["position_error"],
        "velocity_error": errors["velocity_error"],
        "events": [{"t_s": t, "event": text} for t, text in result.events],
        "link": result.link_stats,
        "anomalies": result.anomalies,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def connect_error_message(exc: LinkTimeout, address: str) -> str:
    """Words for a vehicle that never answered."""
    return f"nothing answered at {address}: {exc}. Is the vehicle (or sim-vehicle) running and listening there?"
