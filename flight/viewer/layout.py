"""The viewer's layouts: which views show which entities of :mod:`.schema`.

A layout travels as the default blueprint of a recording (:func:`.stream.open_recording`),
so a file opened later shows the same arrangement as the live view.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from flight.viewer.schema import AXES, TIMELINE

__all__ = ["flight_blueprint", "plan_blueprint"]


def flight_blueprint() -> rrb.Blueprint:
    """The opening layout: 3-D scene and events on the left, the plots on the right."""
    def axis_views(kind: str, unit: str) -> list[rrb.TimeSeriesView]:
        return [rrb.TimeSeriesView(origin=f"{kind}/{a}", name=f"{a} {kind} ({unit})") for a in AXES]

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
