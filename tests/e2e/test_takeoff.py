"""Take-off from where the vehicle rests, not from under the first waypoint (flight.offboard.takeoff).

On firmware the vehicle rests where the simulator put it, which a planned mission's start need
not be above. Lockstep flights on the bundled emulator, its vehicle placed aside with
``emulator.start_m``, on the window world.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flight.files import load_world
from flight.offboard.result import SAMPLE_COLUMNS, Phase
from tests.box_geometry import point_box_distances

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
FlyFn = Callable[..., tuple[dict[str, Any], Path]]


def _window_mission(rest_xy: tuple[float, float]) -> dict[str, Any]:
    doc = yaml.safe_load((MISSIONS / "window_astar.yaml").read_text(encoding="utf-8"))
    doc["route"]["world"] = str(MISSIONS / "worlds" / "window.yaml")
    doc["emulator"] = {"start_m": [rest_xy[0], rest_xy[1], 0.0]}
    return doc


def _col(*names: str) -> list[int]:
    return [SAMPLE_COLUMNS.index(n) for n in names]


def test_that_a_vehicle_resting_aside_climbs_straight_up_before_it_moves(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: the vehicle rests 1.41 m from under the route's start [-2.0, -1.5, 1.0]
    path = write_mission(_window_mission((-1.0, -0.5)))
    # Test
    summary, run_dir = fly_lockstep(path)
    # Assert: the mission flew, and the take-off climbed where the vehicle rested
    assert summary["completed"], summary["events"]
    events = [e["event"] for e in summary["events"]]
    assert "take-off: the vehicle rests 1.41 m from under the first waypoint; climbing to z = 1.000 m before it moves sideways" in events
    assert "preflight: take-off path clear of the map's obstacles" in events
    samples = np.loadtxt(run_dir / "samples.csv", delimiter=",", skiprows=1)
    takeoff = samples[samples[:, SAMPLE_COLUMNS.index("phase")] == Phase.TAKEOFF]
    ref_xy, ref_z = takeoff[:, _col("x_des_m", "y_des_m")], takeoff[:, SAMPLE_COLUMNS.index("z_des_m")]
    low = takeoff[:, SAMPLE_COLUMNS.index("z_m")] < 0.9
    # Below the transit height the reference stays over the resting point, and nothing tilts much
    assert np.abs(ref_xy[low] - (-1.0, -0.5)).max() < 0.01
    tilt = np.abs(takeoff[low][:, _col("roll_cmd_rad", "pitch_cmd_rad")]).max()
    assert tilt < 0.1, f"tilted {tilt:.3f} rad on the way up"
    # It then reaches the first waypoint level, at the waypoint's height
    assert np.allclose(takeoff[-1, _col("x_des_m", "y_des_m", "z_des_m")], (-2.0, -1.5, 1.0), atol=0.01)
    moving = np.linalg.norm(ref_xy - (-1.0, -0.5), axis=1) > 0.01
    assert np.abs(ref_z[moving] - 1.0).max() < 1e-6
    # And nowhere near the wall
    world = load_world(MISSIONS / "worlds" / "window.yaml")
    flown = samples[:, _col("x_m", "y_m", "z_m")]
    assert point_box_distances(flown, world.blocks_array()).min() > 0.1


def test_that_a_take_off_through_an_obstacle_is_refused_before_arming(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: the vehicle rests on the far side of the wall from the route's start
    path = write_mission(_window_mission((1.0, -1.5)))
    # Test
    summary, _ = fly_lockstep(path)
    # Assert: refused with the reason and the fix, and nothing armed
    assert summary["outcome"] == "PREFLIGHT_FAILED", summary["events"]
    events = [e["event"] for e in summary["events"]]
    failure = next(e for e in events if e.startswith("preflight failed"))
    assert failure.startswith("preflight failed: the take-off from where the vehicle rests, [1.0")
    assert "to the first waypoint [-2.000, -1.500, 1.000] passes 0.00 m from an obstacle" in failure
    assert failure.endswith("place the vehicle on the floor under the first waypoint "
                            "(the mission's route.start or route.waypoints[0])")
    assert "phase ARM" not in events
