"""The command line's Rerun options (``--viewer``, ``--rerun-connect``, ``--rerun-save``).

The glue between :mod:`flight.cli` and this package: each entry point reads the
parsed options, starts the viewer when asked, opens the recording with its
layout and hands it to the sink, the plan's scene or the replay.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from flight.errors import ConfigError
from flight.viewer.layout import flight_blueprint, plan_blueprint
from flight.viewer.process import ViewerProcess, check_viewer_reachable
from flight.viewer.recorder import FlightRecorder, plan_document
from flight.viewer.replay import replay_run
from flight.viewer.sink import LOCKSTEP_PERIOD_S, REALTIME_PERIOD_S, RerunSink
from flight.viewer.stream import RerunTargets, close_recording, open_recording

if TYPE_CHECKING:
    from flight.flightplan import FlightPlan
    from flight.mission import Mission

__all__ = ["replay_from_args", "show_plan_from_args", "sinks_from_args", "targets_from_args"]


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
