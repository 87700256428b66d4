"""Watching flights in the Rerun viewer: the live sink, the layout, the scene and replays.

A flight goes to a Rerun recording through a :class:`rerun.RecordingStream`
that the caller opens (:func:`open_recording`) and passes in; nothing here
calls ``rr.init`` or touches Rerun's global recording, so two flights in one
process make two independent recordings.

Everything that moves is on the ``vehicle_time`` timeline: the flight clock,
that is simulated time in lockstep and the offboard side's clock in real
time (the ``t_s`` column of the samples table).  The entity tree::

    world/bounds            Boxes3D     flight volume (or the map's bounds), static
    world/obstacles         Boxes3D     the map's blocks, static
    world/path              LineStrips3D the planner's path, static
    world/waypoints         Points3D    the filtered waypoints, static
    world/trajectory        LineStrips3D the trajectory curve (plan.json samples), static
    world/flown_path        Points3D    estimated position, one point per tick
    world/vehicle           Transform3D estimated position, attitude from the commanded
                                        roll/pitch and the measured yaw, per tick; axes
    world/vehicle/body      LineStrips3D the X-frame arms, static
    position/{x,y,z}        Scalars     desired, actual (m)
    velocity/{x,y,z}        Scalars     desired, actual (m/s)
    position_error          Scalars     x, y, z, norm of actual - desired (m)
    command/thrust_n        Scalars     commanded collective thrust (N)
    command/thrust_norm     Scalars     normalized thrust sent to the autopilot (0..1)
    command/attitude_rad    Scalars     roll, pitch, yaw commanded; yaw desired, yaw measured
    link/pose_rate_hz       Scalars     poses received over the trailing second
    link/pose_age_s         Scalars     age of the pose the tick used (s)
    link/flags              Scalars     coasting, saturated, failsafe (0/1)
    events                  TextLog     phases, dropouts, failsafes, link counters

The samples table holds the measured yaw but not the measured roll and pitch,
so the posed body shows the commanded tilt (the onboard attitude loop tracks
it within a few tens of milliseconds).

The live sink never logs on the control loop's thread: :meth:`RerunSink.sample`
appends the row to a deque, and every ``period_s`` of wall time (0.1 s in real
time: a live view refreshed at 10 Hz; 0.5 s in lockstep, where a batch covers
however much flight time went by) it wakes a worker thread that sends what has gathered with
``send_columns``, starting just after the tick, in the gap before the next pose.
Between entities the worker sleeps briefly, which hands the interpreter lock
back to the control loop should a pose arrive.  The data do not depend on how
the rows were batched, so a replay of the run directory (:func:`replay_run`)
rebuilds the same recording.
"""

from __future__ import annotations

import argparse
import collections
import importlib.util
import json
import logging
import os
import socket
import subprocess
import tempfile
import threading
import time
import urllib.parse
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import yaml
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation  # type: ignore[import-untyped]

from flight.errors import ConfigError
from flight.offboard.machine import FLAG_COASTING, FLAG_FAILSAFE, FLAG_SATURATED, SAMPLE_COLUMNS

if TYPE_CHECKING:
    from flight.flightplan import FlightPlan
    from flight.mission import Mission
    from flight.offboard.machine import FlightResult

__all__ = [
    "APPLICATION_ID",
    "LOCKSTEP_PERIOD_S",
    "REALTIME_PERIOD_S",
    "TIMELINE",
    "FlightRecorder",
    "RerunSink",
    "RerunTargets",
    "ViewerControl",
    "ViewerProcess",
    "body_quaternions_xyzw",
    "check_viewer_reachable",
    "close_recording",
    "flight_blueprint",
    "follow_newest",
    "open_recording",
    "plan_blueprint",
    "plan_document",
    "replay_from_args",
    "replay_run",
    "show_plan_from_args",
    "sinks_from_args",
    "targets_from_args",
    "viewer_environment",
    "viewer_executable",
]

log = logging.getLogger(__name__)

APPLICATION_ID = "flight-stack"
"""Rerun application id of every recording this package makes."""
TIMELINE = "vehicle_time"
"""The timeline of every sample and event: the flight clock, s (simulated time in lockstep)."""
REALTIME_PERIOD_S = 0.1
"""Wall time between two sends in a real-time flight: the live view refreshes at 10 Hz."""
LOCKSTEP_PERIOD_S = 0.5
"""Wall time between two sends in lockstep, where each send's fixed cost is paid out of the
flight's speed (about 11 % at 0.1 s, 3 % at 0.5 s on a 60 s hover at 200 Hz, 2 cores); a
flight twenty times faster than real time is not watched frame by frame anyway."""

_COL = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
_AXES = ("x", "y", "z")
_POSE_RATE_WINDOW_S = 1.0
_ARM_M = 0.15  # drawn arm length: the profiles carry no geometry, only a visual scale
_FLUSH_TIMEOUT_S = 10.0

_DESIRED = (90, 160, 255)
_ACTUAL = (255, 140, 40)


# ----------------------------------------------------------------- where the stream goes
@dataclass(frozen=True, slots=True)
class RerunTargets:
    """Where a recording goes; any combination, including none.

    Attributes
    ----------
    spawn_viewer:
        Start a local viewer (:class:`ViewerProcess`) and stream to it.
    connect_url:
        Stream to a viewer already running, ``rerun+http://HOST:PORT/proxy``.
    save_path:
        Write an ``.rrd`` file.
    """

    spawn_viewer: bool = False
    connect_url: str | None = None
    save_path: Path | None = None

    @property
    def enabled(self) -> bool:
        """Whether anything asked for a recording."""
        return self.spawn_viewer or self.connect_url is not None or self.save_path is not None


def viewer_executable() -> Path:
    """The native viewer binary shipped in the rerun-sdk wheel (``rerun_cli/rerun``).

    The ``rerun`` script on PATH is a Python wrapper that does not pass SIGTERM
    on to the binary, so we start the binary itself.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise ConfigError("--viewer", "", "rerun-sdk ships no rerun_cli package here", "reinstall rerun-sdk, or use --rerun-save")
    return Path(spec.origin).resolve().parent / ("rerun.exe" if os.name == "nt" else "rerun")


def viewer_environment(base: Mapping[str, str]) -> dict[str, str]:
    """``base`` with the viewer's usage analytics turned off.

    The viewer has no flag or variable of its own for this; its analytics
    pipeline stays off when ``CI`` is set (re_analytics, pipeline_native.rs),
    which keeps a spawned viewer from reaching beyond this machine.
    """
    env = dict(base)
    env.setdefault("CI", "1")
    return env


class ViewerProcess:
    """A native Rerun viewer as a child process, listening on a loopback port.

    It is started detached (its own session), so Ctrl-C in the terminal lands
    the vehicle but leaves the viewer open on the flight; :meth:`terminate`
    stops it.  No I/O happens in the constructor: use :meth:`start`.
    """

    def __init__(self, process: subprocess.Popen[bytes], port: int) -> None:
        self._process = process
        self.port = port

    @classmethod
    def start(cls, *, extra_args: Sequence[str] = (), ready_timeout_s: float = 15.0) -> ViewerProcess:
        """Start the viewer on a free loopback port and wait until it accepts connections.

        Raises
        ------
        ConfigError
            The binary is missing or exited, or the port never opened.
        """
        exe = viewer_executable()
        if not exe.is_file():
            raise ConfigError("--viewer", "", f"no viewer binary at {exe}", "reinstall rerun-sdk, or use --rerun-save")
        port = _free_loopback_port()
        args = [str(exe), "--port", str(port), "--bind", "127.0.0.1", "--expect-data-soon",
                "--memory-limit", "75%", *extra_args]
        # Its log goes to an unnamed file, not a pipe: a pipe nobody reads would
        # block the viewer, and a closed one would break its writes.
        with tempfile.TemporaryFile() as viewer_log:
            process = subprocess.Popen(args, env=viewer_environment(os.environ), stdin=subprocess.DEVNULL,
                                       stdout=subprocess.DEVNULL, stderr=viewer_log, start_new_session=True)
            viewer = cls(process, port)
            deadline = time.monotonic() + ready_timeout_s
            while time.monotonic() < deadline:
                if process.poll() is not None:
                    viewer_log.seek(0)
                    lines = viewer_log.read().decode(errors="replace").strip().splitlines()
                    raise ConfigError("--viewer", "", f"the viewer exited at start ({lines[-1] if lines else process.returncode})",
                                      "run it by hand to see why, or use --rerun-save FILE.rrd")
                try:
                    with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                        break
                except OSError:
                    time.sleep(0.05)
            else:
                viewer.terminate()
                raise ConfigError("--viewer", "", f"the viewer did not listen on port {port} within {ready_timeout_s:g} s",
                                  "use --rerun-save FILE.rrd and open it later")
        log.info("viewer pid %d on %s", process.pid, viewer.url)
        return viewer

    @property
    def url(self) -> str:
        """The viewer's gRPC proxy address."""
        return f"rerun+http://127.0.0.1:{self.port}/proxy"

    @property
    def pid(self) -> int:
        """Process id of the viewer binary."""
        return self._process.pid

    def terminate(self, timeout_s: float = 5.0) -> None:
        """Stop the viewer (SIGTERM, then SIGKILL after ``timeout_s``)."""
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ViewerControl(Protocol):
    """The part of :class:`rerun.Viewer` (a viewer's control API) used here."""

    def set_time(self, timeline: str, *, play_state: Literal["following"], recording: str) -> None:
        """Make ``timeline`` active in ``recording`` and set its play state."""


def open_recording(name: str, targets: RerunTargets, blueprint: rrb.Blueprint, *,
                   viewer: ViewerProcess | None = None, follow: bool = True,
                   connect_viewer: Callable[[str], ViewerControl] = rr.Viewer.connect) -> rr.RecordingStream:
    """A fresh recording (its own id) streaming to every target at once.

    ``viewer`` is the spawned viewer when ``targets.spawn_viewer`` is set.  With
    ``follow``, every live viewer (spawned or ``--rerun-connect``) is then told
    to follow the newest tick of ``vehicle_time`` (:func:`follow_newest`);
    ``connect_viewer`` opens the control connection (a stand-in in tests).
    """
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    live_urls: list[str] = []
    if viewer is not None:
        live_urls.append(viewer.url)
    if targets.connect_url is not None:
        live_urls.append(targets.connect_url)
    sinks: list[rr.GrpcSink | rr.FileSink] = [rr.GrpcSink(url) for url in live_urls]
    if targets.save_path is not None:
        targets.save_path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(targets.save_path)))
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    rec.send_recording_name(name)
    if follow and live_urls:
        follow_newest(rec, live_urls, connect_viewer=connect_viewer)
    return rec


def follow_newest(rec: rr.RecordingStream, urls: Sequence[str], *,
                  connect_viewer: Callable[[str], ViewerControl] = rr.Viewer.connect,
                  open_wait_s: float = 2.0, answer_timeout_s: float = 5.0) -> bool:
    """Tell each live viewer at ``urls`` to follow the newest tick of this recording on ``vehicle_time``.

    Since Rerun 0.46 the play state is no longer part of a blueprint
    (``rrb.TimePanel`` has no ``play_state``, and a viewer ignores one in an
    older blueprint); a running viewer takes it through its control API,
    ``rerun.Viewer.set_time(..., play_state="following")``.  A 0.46 viewer also
    follows a live stream by default; this says so rather than relying on it.

    What has been logged is flushed first, so the viewer knows the recording
    (one that has not opened it yet is asked again for up to ``open_wait_s``).
    Each viewer gets ``answer_timeout_s`` in all: the call runs on a daemon
    thread, because a listener that accepts connections but never answers
    would block it indefinitely.  A viewer that refuses (another Rerun version)
    or does not answer is logged and never fails the flight.  Returns whether
    every viewer took it.
    """
    store_id = f"Recording:{APPLICATION_ID}:{rec.get_recording_id()}"
    try:
        rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
    except RuntimeError as exc:
        log.warning("Rerun: %s; the viewer may not follow the newest tick", exc)
        return False
    ok = True
    for url in urls:
        outcome: list[Exception | None] = []
        worker = threading.Thread(target=lambda u=url, out=outcome: out.append(_set_following(connect_viewer, u, store_id, open_wait_s)),
                                  name="rerun-follow", daemon=True)
        worker.start()
        worker.join(answer_timeout_s)
        if outcome and outcome[0] is None:
            continue
        ok = False
        error = outcome[0] if outcome else None
        if error is not None:
            reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        else:
            reason = f"no answer within {answer_timeout_s:g} s"
        log.warning("Rerun: the viewer at %s did not take the play state 'following' (%s); it shows "
                    "the flight anyway. This is rerun-sdk %s: the viewer must match.", url, reason, rr.__version__)
    return ok


def _set_following(connect_viewer: Callable[[str], ViewerControl], url: str, store_id: str,
                   open_wait_s: float) -> Exception | None:
    """``set_time(following)`` on the viewer at ``url``; ``None`` once it took it, else the last error."""
    deadline = time.monotonic() + open_wait_s
    while True:
        try:
            connect_viewer(url).set_time(TIMELINE, play_state="following", recording=store_id)
            return None
        except (OSError, RuntimeError, ValueError) as exc:
            if "is not open" not in str(exc) or time.monotonic() >= deadline:
                return exc
            time.sleep(0.05)


def close_recording(rec: rr.RecordingStream) -> bool:
    """Flush what is buffered to every sink (bounded wait) and finish the file.

    Returns ``False`` (and logs a warning) when a viewer did not take
    everything in time; the run directory is written by then, so a viewer that
    went away never fails a flight.
    """
    try:
        rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
    except RuntimeError as exc:
        log.warning("Rerun: %s; the recording may be incomplete in the viewer", exc)
        rec.disconnect()
        return False
    rec.disconnect()
    return True


def check_viewer_reachable(url: str, timeout_s: float = 2.0) -> None:
    """Raise :class:`ConfigError` unless something accepts connections at ``url``'s host and port."""
    parts = urllib.parse.urlsplit(url)
    host = parts.hostname or "127.0.0.1"
    port = parts.port or 9876
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConfigError("--rerun-connect", "", f"nothing accepts connections at {host}:{port} ({exc.strerror or exc})",
                          "start the viewer first (rerun), or use --viewer or --rerun-save") from exc


# ----------------------------------------------------------------- layout
def flight_blueprint() -> rrb.Blueprint:
    """The opening layout: 3-D scene and events on the left, the plots on the right."""
    def axis_views(kind: str, unit: str) -> list[rrb.TimeSeriesView]:
        return [rrb.TimeSeriesView(origin=f"{kind}/{a}", name=f"{a} {kind} ({unit})") for a in _AXES]

    everything_so_far = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                             end=rrb.TimeRangeBoundary.cursor_relative())
    scene = rrb.Spatial3DView(origin="world", name="scene", time_ranges=everything_so_far)
    link = rrb.Tabs(
        rrb.TextLogView(origin="events", name="events"),
        rrb.TimeSeriesView(origin="link/pose_rate_hz", name="pose rate (Hz)"),
        rrb.TimeSeriesView(origin="link/pose_age_s", name="pose age (s)"),
        rrb.TimeSeriesView(origin="link/flags", name="flags"),
    )
    plots = rrb.Vertical(
        rrb.Horizontal(*axis_views("position", "m")),
        rrb.Horizontal(*axis_views("velocity", "m/s")),
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="position_error", name="position error (m)"),
            rrb.TimeSeriesView(origin="command/thrust_n", name="thrust (N)"),
            rrb.TimeSeriesView(origin="command/thrust_norm", name="thrust (normalized)"),
            rrb.TimeSeriesView(origin="command/attitude_rad", name="attitude (rad)"),
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(scene, link, row_shares=[3, 1]), plots, column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # The play state is not part of a blueprint since Rerun 0.46: open_recording tells a live
        # viewer to follow the newest tick (follow_newest); a file plays from its start.
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
        auto_views=False,
    )


def plan_blueprint() -> rrb.Blueprint:
    """The layout of ``flight plan --viewer``: the 3-D scene alone."""
    return rrb.Blueprint(rrb.Spatial3DView(origin="world", name="plan"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed"), auto_views=False)


# ----------------------------------------------------------------- the data
def plan_document(mission: Mission, plan: FlightPlan) -> dict[str, Any]:
    """The plan as the run directory's ``plan.json`` holds it, plus the flight volume.

    Same sampling as :mod:`flight.runner` (20 trajectory samples per second),
    so a live recording and a replay draw the same curve.
    """
    samples = max(2, int(plan.trajectory.duration_s * 20.0) + 1)
    doc = plan.to_json(mission, samples)
    if plan.world is not None:
        doc["world"] = {"name": plan.world.name, "bounds_m": list(plan.world.bounds_m),
                        "blocks_m": plan.world.blocks_array().tolist()}
    doc["flight_volume_m"] = list(mission.vehicle.flight_volume_m)
    return doc


class FlightRecorder:
    """Writes a flight into a recording: the scene, samples rows, events.

    Rows may come in batches of any size, in order; the result does not depend
    on the batching (the pose-rate window carries over between batches).
    """

    def __init__(self, rec: rr.RecordingStream) -> None:
        self._rec = rec
        self._pose_times: collections.deque[float] = collections.deque()
        self._last_t: float | None = None
        self._last_age: float | None = None

    def log_scene(self, doc: Mapping[str, Any]) -> None:
        """The static world from a ``plan.json`` document (see :func:`plan_document`)."""
        rec = self._rec
        world = doc.get("world")
        bounds = world["bounds_m"] if world else doc.get("flight_volume_m")
        if bounds is not None:
            lo = np.array(bounds[0::2], dtype=float)
            hi = np.array(bounds[1::2], dtype=float)
            rec.log("world/bounds", rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[(160, 160, 160)],
                                               fill_mode=rr.components.FillMode.MajorWireframe), static=True)
        if world and world.get("blocks_m"):
            blocks = np.asarray(world["blocks_m"], dtype=float).reshape(-1, 6)
            rec.log("world/obstacles", rr.Boxes3D(mins=blocks[:, 0::2], sizes=blocks[:, 1::2] - blocks[:, 0::2],
                                                  colors=[(200, 70, 70, 160)], fill_mode=rr.components.FillMode.Solid), static=True)
        rec.log("world/path", rr.LineStrips3D([np.asarray(doc["path"], dtype=float)], colors=[(150, 150, 150)],
                                              radii=[0.006]), static=True)
        waypoints = np.asarray(doc["waypoints"], dtype=float)
        rec.log("world/waypoints", rr.Points3D(waypoints, colors=[(255, 220, 0)], radii=[0.035],
                                               labels=[str(i) for i in range(len(waypoints))]), static=True)
        samples = doc.get("samples")
        if samples:
            rec.log("world/trajectory", rr.LineStrips3D([np.asarray(samples["position"], dtype=float)],
                                                        colors=[_DESIRED], radii=[0.008]), static=True)

    def log_styles(self) -> None:
        """Static parts of a flight: series names and colours, the drawn body and its axes."""
        rec = self._rec
        rec.log("world/flown_path", rr.Points3D.from_fields(colors=[_ACTUAL], radii=[0.015]), static=True)
        rec.log("world/vehicle", rr.TransformAxes3D(axis_length=0.3), static=True)
        arms = [np.array([[0.0, 0.0, 0.0], [c * _ARM_M, s * _ARM_M, 0.0]])
                for c, s in ((0.7071, 0.7071), (-0.7071, 0.7071), (-0.7071, -0.7071), (0.7071, -0.7071))]
        rec.log("world/vehicle/body", rr.LineStrips3D(arms, colors=[(40, 40, 40)], radii=[0.008]), static=True)
        for a in _AXES:
            for kind in ("position", "velocity"):
                rec.log(f"{kind}/{a}", rr.SeriesLines(names=["desired", "actual"], colors=[_DESIRED, _ACTUAL]), static=True)
        rec.log("position_error", rr.SeriesLines(names=["x", "y", "z", "norm"]), static=True)
        rec.log("command/thrust_n", rr.SeriesLines(names=["thrust N"]), static=True)
        rec.log("command/thrust_norm", rr.SeriesLines(names=["thrust 0..1"]), static=True)
        rec.log("command/attitude_rad", rr.SeriesLines(
            names=["roll cmd", "pitch cmd", "yaw cmd", "yaw desired", "yaw measured"]), static=True)
        rec.log("link/pose_rate_hz", rr.SeriesLines(names=["pose rate"]), static=True)
        rec.log("link/pose_age_s", rr.SeriesLines(names=["pose age"]), static=True)
        rec.log("link/flags", rr.SeriesLines(names=["coasting", "saturated", "failsafe"]), static=True)

    def log_samples(self, rows: NDArray[np.float64], *, pause_s: float = 0.0) -> None:
        """``(N, len(SAMPLE_COLUMNS))`` rows, in time order; ``pause_s`` is slept between entities."""
        if len(rows) == 0:
            return
        rec = self._rec
        c = _COL
        t = rows[:, c["t_s"]]
        index = [rr.TimeColumn(TIMELINE, duration=t)]

        def scalars(entity: str, values: NDArray[np.float64]) -> None:
            rec.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=values))
            if pause_s:
                time.sleep(pause_s)

        pos = rows[:, [c["x_m"], c["y_m"], c["z_m"]]]
        pos_des = rows[:, [c["x_des_m"], c["y_des_m"], c["z_des_m"]]]
        vel = rows[:, [c["vx_m_s"], c["vy_m_s"], c["vz_m_s"]]]
        vel_des = rows[:, [c["vx_des_m_s"], c["vy_des_m_s"], c["vz_des_m_s"]]]
        for i, a in enumerate(_AXES):
            scalars(f"position/{a}", np.column_stack([pos_des[:, i], pos[:, i]]))
            scalars(f"velocity/{a}", np.column_stack([vel_des[:, i], vel[:, i]]))
        err = pos - pos_des
        scalars("position_error", np.column_stack([err, np.linalg.norm(err, axis=1)]))
        scalars("command/thrust_n", rows[:, c["thrust_n"]])
        scalars("command/thrust_norm", rows[:, c["thrust_norm"]])
        scalars("command/attitude_rad", rows[:, [c["roll_cmd_rad"], c["pitch_cmd_rad"], c["yaw_cmd_rad"],
                                                  c["yaw_des_rad"], c["yaw_rad"]]])
        scalars("link/pose_rate_hz", self._pose_rate(t, rows[:, c["pose_age_s"]]))
        scalars("link/pose_age_s", rows[:, c["pose_age_s"]])
        flags = rows[:, c["flags"]].astype(np.int64)
        scalars("link/flags", np.column_stack([(flags & f) != 0 for f in (FLAG_COASTING, FLAG_SATURATED, FLAG_FAILSAFE)]).astype(float))
        one_each = [1] * len(rows)
        rec.send_columns("world/flown_path", indexes=index, columns=rr.Points3D.columns(positions=pos).partition(one_each))
        if pause_s:
            time.sleep(pause_s)
        rec.send_columns("world/vehicle", indexes=index,
                         columns=rr.Transform3D.columns(translation=pos, quaternion=body_quaternions_xyzw(rows)))

    def _pose_rate(self, t: NDArray[np.float64], age: NDArray[np.float64]) -> NDArray[np.float64]:
        # A new pose shows as an age that did not grow with the clock.
        prev_t = np.concatenate([[self._last_t if self._last_t is not None else -np.inf], t[:-1]])
        prev_age = np.concatenate([[self._last_age if self._last_age is not None else np.inf], age[:-1]])
        arrived = age < prev_age + 0.5 * (t - prev_t)
        self._last_t, self._last_age = float(t[-1]), float(age[-1])
        times = np.concatenate([np.fromiter(self._pose_times, float), t[arrived]])
        # Arrivals fall on ticks: a microsecond off the window's open end keeps the count
        # the same for times read back from samples.csv (9 significant digits).
        start = t - _POSE_RATE_WINDOW_S + 1e-6
        counts = np.searchsorted(times, t, side="right") - np.searchsorted(times, start, side="right")
        horizon = start[-1]
        self._pose_times = collections.deque(float(x) for x in times if x > horizon)
        return counts / _POSE_RATE_WINDOW_S

    def log_events(self, events: Sequence[tuple[float, str]]) -> None:
        """Time-stamped event texts (phases, dropouts, failsafes, link counters)."""
        if not events:
            return
        times = np.array([e[0] for e in events], dtype=float)
        texts = [e[1] for e in events]
        self._rec.send_columns("events", indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                               columns=rr.TextLog.columns(text=texts, level=[_level(s) for s in texts]))


def body_quaternions_xyzw(rows: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(N, 4)`` attitude of the drawn body, ``(x, y, z, w)`` as Rerun orders it.

    ``R = Rz(yaw) Ry(pitch) Rx(roll)`` with the commanded roll and pitch and the
    measured yaw: :func:`flight.frames.quaternion_from_euler`, for whole arrays
    (a per-row Python loop would hold the interpreter lock for milliseconds).
    """
    angles = rows[:, [_COL["yaw_rad"], _COL["pitch_cmd_rad"], _COL["roll_cmd_rad"]]]
    return np.asarray(Rotation.from_euler("ZYX", angles).as_quat(), dtype=float)


def _level(text: str) -> str:
    lowered = text.lower()
    if "failsafe" in lowered or "lost" in lowered or "refused" in lowered or "rejected" in lowered:
        return "ERROR"
    if "dropout" in lowered or "coast" in lowered or "retry" in lowered or "interrupt" in lowered:
        return "WARN"
    return "INFO"


# ----------------------------------------------------------------- live
class RerunSink:
    """A :class:`flight.sinks.FlightSink` streaming the flight into a recording.

    :meth:`sample` and :meth:`event` only append to deques (thread-safe, no
    lock).  Once ``period_s`` of wall time has gone by, :meth:`sample` also
    wakes the worker thread started by :meth:`start`; the worker waits
    ``settle_s`` (the tick sends its command meanwhile), then sends what has
    gathered, so a batch falls in the gap before the next pose.  :meth:`finish`
    sends the rest and, with ``close``, flushes and disconnects the stream.
    """

    def __init__(self, rec: rr.RecordingStream, *, period_s: float = REALTIME_PERIOD_S, settle_s: float = 0.0003,
                 pause_s: float = 0.0001, close: bool = False,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self._rec = rec
        self._recorder = FlightRecorder(rec)
        self._period_s = period_s
        self._settle_s = settle_s
        self._pause_s = pause_s
        self._close = close
        self._wall_clock = wall_clock
        self._next_send_wall = 0.0
        self._rows: collections.deque[tuple[float, ...]] = collections.deque()
        self._events: collections.deque[tuple[float, str]] = collections.deque()
        self._events_seen = 0
        self._due = threading.Event()
        self._stopping = False
        self._worker: threading.Thread | None = None

    @property
    def recording(self) -> rr.RecordingStream:
        """The stream this sink writes to."""
        return self._rec

    def start(self, mission: Mission, plan: FlightPlan) -> None:
        """Log the scene and start the sending thread."""
        self._recorder.log_scene(plan_document(mission, plan))
        self._recorder.log_styles()
        self._next_send_wall = self._wall_clock() + self._period_s
        self._worker = threading.Thread(target=self._run, name="rerun-sink", daemon=True)
        self._worker.start()

    def sample(self, row: tuple[float, ...]) -> None:
        """Queue one samples row (hot path: an append and a clock read)."""
        self._rows.append(row)
        now = self._wall_clock()
        if now >= self._next_send_wall:
            self._next_send_wall = now + self._period_s
            self._due.set()

    def event(self, time_s: float, text: str) -> None:
        """Queue one event."""
        self._events.append((time_s, text))
        self._events_seen += 1

    def finish(self, result: FlightResult) -> None:
        """Send what is left, plus the events added after the loop (link counters)."""
        self._stopping = True
        self._due.set()
        if self._worker is not None:
            self._worker.join()
        self._drain(pause_s=0.0)
        self._recorder.log_events(result.events[self._events_seen:])
        if self._close:
            close_recording(self._rec)

    def _run(self) -> None:
        while True:
            self._due.wait()
            self._due.clear()
            if self._stopping:
                return
            time.sleep(self._settle_s)
            self._drain(pause_s=self._pause_s)

    def _drain(self, *, pause_s: float) -> None:
        n = len(self._rows)
        if n:
            rows = np.array([self._rows.popleft() for _ in range(n)], dtype=float)
            self._recorder.log_samples(rows, pause_s=pause_s)
        m = len(self._events)
        if m:
            self._recorder.log_events([self._events.popleft() for _ in range(m)])


# ----------------------------------------------------------------- replays
def replay_run(run_dir: Path, rec: rr.RecordingStream) -> int:
    """Rebuild a flight's recording from its run directory; returns the number of rows.

    Raises
    ------
    ConfigError
        A file of the run directory is missing or unreadable.
    """
    doc = _read_json(run_dir / "plan.json")
    summary = _read_json(run_dir / "summary.json")
    mission_file = run_dir / "mission.yaml"
    if "flight_volume_m" not in doc and mission_file.is_file():
        flown = yaml.safe_load(mission_file.read_text(encoding="utf-8")) or {}
        volume = (flown.get("vehicle_profile") or {}).get("flight_volume_m")
        if volume is not None:
            doc["flight_volume_m"] = volume
    path = run_dir / "samples.csv"
    try:
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read ({exc})", "give a run directory written by 'flight fly'") from exc
    if rows.size and rows.shape[1] != len(SAMPLE_COLUMNS):
        raise ConfigError(str(path), "", f"{rows.shape[1]} columns, expected {len(SAMPLE_COLUMNS)}",
                          "give a run directory written by this version of 'flight fly'")
    recorder = FlightRecorder(rec)
    recorder.log_scene(doc)
    recorder.log_styles()
    recorder.log_samples(rows.reshape(-1, len(SAMPLE_COLUMNS)))
    recorder.log_events([(float(e["t_s"]), str(e["event"])) for e in summary.get("events", [])])
    return len(rows)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read ({exc.strerror})", "give a run directory written by 'flight fly'") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(str(path), "", f"not valid JSON ({exc.msg})", "give a run directory written by 'flight fly'") from exc
    if not isinstance(doc, dict):
        raise ConfigError(str(path), "", "not a JSON object", "give a run directory written by 'flight fly'")
    return doc


# ----------------------------------------------------------------- command-line glue (flight.cli)
def targets_from_args(args: argparse.Namespace) -> RerunTargets:
    """The Rerun options of a parsed command line."""
    url = args.rerun_connect
    if url is not None and not url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise ConfigError("--rerun-connect", "", f"'{url}' is not a Rerun gRPC address",
                          "give e.g. rerun+http://127.0.0.1:9876/proxy")
    if url is not None:
        check_viewer_reachable(url)
    return RerunTargets(spawn_viewer=bool(args.viewer), connect_url=url, save_path=args.rerun_save)


def sinks_from_args(args: argparse.Namespace, name: str) -> list[RerunSink]:
    """``[RerunSink]`` for ``flight fly`` when a Rerun option is given (spawning the viewer), else ``[]``."""
    targets = targets_from_args(args)
    if not targets.enabled:
        return []
    viewer = ViewerProcess.start() if targets.spawn_viewer else None
    lockstep = args.speed == "max" or bool(getattr(args, "lockstep", False))
    period_s = LOCKSTEP_PERIOD_S if lockstep else REALTIME_PERIOD_S
    return [RerunSink(open_recording(name, targets, flight_blueprint(), viewer=viewer), period_s=period_s, close=True)]


def show_plan_from_args(args: argparse.Namespace, mission: Mission, plan: FlightPlan) -> None:
    """``flight plan --viewer / --rerun-save``: the world, path, waypoints and trajectory."""
    targets = targets_from_args(args)
    if not targets.enabled:
        return
    viewer = ViewerProcess.start() if targets.spawn_viewer else None
    rec = open_recording(f"plan {mission.name}", targets, plan_blueprint(), viewer=viewer, follow=False)
    FlightRecorder(rec).log_scene(plan_document(mission, plan))
    close_recording(rec)


def replay_from_args(args: argparse.Namespace, run_dirs: Sequence[Path]) -> None:
    """``flight report RUN_DIR --viewer / --rerun-save``: one recording per run directory."""
    targets = targets_from_args(args)
    if not targets.enabled:
        return
    if targets.save_path is not None and len(run_dirs) != 1:
        raise ConfigError("--rerun-save", "", f"one file per run, and {len(run_dirs)} run directories were given",
                          "replay one RUN_DIR per --rerun-save, or use --viewer")
    viewer = ViewerProcess.start() if targets.spawn_viewer else None
    for run_dir in run_dirs:
        rec = open_recording(f"replay {run_dir.name}", targets, flight_blueprint(), viewer=viewer)
        replay_run(run_dir, rec)
        close_recording(rec)
