"""Writing a flight into a recording: the static scene, the samples rows and the events.

:class:`FlightRecorder` turns the run directory's own data (a ``plan.json``
document, rows of the samples table, time-stamped event texts) into the
entities of :mod:`.schema`.  The live sink and the replay both write through
it, so a flight and its replay give the same recording.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from flight.offboard.result import FLAG_COASTING, FLAG_FAILSAFE, FLAG_SATURATED, SAMPLE_COLUMNS
from flight.viewer.schema import AXES, TIMELINE

if TYPE_CHECKING:
    from flight.flightplan import FlightPlan
    from flight.mission import Mission

__all__ = ["FlightRecorder", "body_quaternions_xyzw", "plan_document"]

_COL = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
_POSE_RATE_WINDOW_S = 1.0
_ARM_M = 0.15  # drawn arm length: the profiles carry no geometry, only a visual scale

_DESIRED = (90, 160, 255)
_ACTUAL = (255, 140, 40)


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
        for a in AXES:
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
        for i, a in enumerate(AXES):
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

    ``R = Rz(yaw) Ry(pitch) Rx(roll)`` with the measured roll, pitch and yaw (the
    commanded roll and pitch for runs recorded without the measured ones): :func:`flight.frames.quaternion_from_euler`, for whole arrays
    (a per-row Python loop would hold the interpreter lock for milliseconds).
    """
    angles = rows[:, [_COL["yaw_rad"], _COL["pitch_rad"], _COL["roll_rad"]]]
    # Runs recorded before the measured roll and pitch were kept: draw the commanded ones.
    old = np.isnan(angles[:, 1]) | np.isnan(angles[:, 2])
    if old.any():
        angles[old] = rows[old][:, [_COL["yaw_rad"], _COL["pitch_cmd_rad"], _COL["roll_cmd_rad"]]]
    return np.asarray(Rotation.from_euler("ZYX", angles).as_quat(), dtype=float)


def _level(text: str) -> str:
    lowered = text.lower()
    if "failsafe" in lowered or "lost" in lowered or "refused" in lowered or "rejected" in lowered:
        return "ERROR"
    if "dropout" in lowered or "coast" in lowered or "retry" in lowered or "interrupt" in lowered:
        return "WARN"
    return "INFO"
