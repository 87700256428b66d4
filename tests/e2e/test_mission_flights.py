"""End-to-end flights of the planned worlds (issue 3) and the seed's trajectories 3-4 (issue 4).

Lockstep, real loopback UDP, the emulator's default noise and the seed's gains.
The flown positions are checked against the world's boxes themselves.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flight.files import load_world
from flight.offboard.result import SAMPLE_COLUMNS
from tests.box_geometry import point_box_distances

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
FlyFn = Callable[..., tuple[dict[str, Any], Path]]

# Seed Table I average position errors (m) per axis: the rows to beat.
SEED_ROWS = {
    "trajectory3_helix_slow": (0.0136, 0.0293, 0.0527),
    "trajectory3_helix_fast": (0.0110, 0.0299, 0.0538),
    "trajectory4_zigzag_cubic": (0.0182, 0.0384, 0.0552),
    "trajectory4_zigzag_quintic": (0.0149, 0.0443, 0.0560),
    # The seed flew no min-snap: beat the better of its two zig-zag rows on every axis.
    "trajectory4_zigzag_minsnap": (0.0149, 0.0384, 0.0552),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["maze_astar", "forest_astar", "window_astar", "over_under_astar"])
def test_that_planned_missions_fly_clear_of_every_obstacle(fly_lockstep: FlyFn, name: str) -> None:
    # Fixture / Test
    summary, run_dir = fly_lockstep(MISSIONS / f"{name}.yaml")
    # Assert
    assert summary["completed"], summary["events"]
    samples = np.loadtxt(run_dir / "samples.csv", delimiter=",", skiprows=1)
    xyz = [SAMPLE_COLUMNS.index(c) for c in ("x_m", "y_m", "z_m")]
    flown = samples[:, xyz]
    world = load_world(MISSIONS / "worlds" / f"{name.removesuffix('_astar')}.yaml")
    clearance = point_box_distances(flown, world.blocks_array()).min()
    assert clearance > 0.1, f"flew within {clearance:.3f} m of a block"
    assert max(summary["position_error"]["max"]) < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SEED_ROWS))
def test_that_the_seed_trajectories_are_tracked_better_than_table_i(fly_lockstep: FlyFn, name: str) -> None:
    # Fixture / Test
    summary, _ = fly_lockstep(MISSIONS / f"{name}.yaml")
    # Assert
    assert summary["completed"], summary["events"]
    for axis, (ours, seed) in enumerate(zip(summary["position_error"]["average"], SEED_ROWS[name])):
        assert ours < seed, f"axis {'xyz'[axis]}: {ours:.4f} not below the seed's {seed}"
    if "helix" in name:
        expected = 41.0 if name.endswith("slow") else 26.0
        assert summary["trajectory_duration_s"] == pytest.approx(expected, rel=0.03)


@pytest.mark.slow
def test_that_the_geometric_controller_holds_height_through_fast_turns_where_pd_sags(fly_lockstep: FlyFn) -> None:
    # Fixture / Test: the same fast zig-zag (27 degree peak tilt) with both controllers.
    pd, _ = fly_lockstep(MISSIONS / "trajectory4_zigzag_fast_pd.yaml")
    geometric, _ = fly_lockstep(MISSIONS / "trajectory4_zigzag_fast_geometric.yaml")
    # Assert
    assert pd["completed"] and geometric["completed"]
    z_pd, z_geo = pd["position_error"]["average"][2], geometric["position_error"]["average"][2]
    assert z_geo < z_pd / 3, (z_pd, z_geo)
    assert max(geometric["position_error"]["average"]) <= max(pd["position_error"]["average"])


@pytest.mark.slow
def test_that_drag_compensation_halves_the_lag_of_a_draggy_airframe(fly_lockstep: FlyFn) -> None:
    # Fixture: trajectory1 (1.3 m/s peak) on the px4_sih airframe, whose drag (SIH_KDV, 1 N per m/s on
    # 1 kg) lagged the reference by 13-16 cm at speed; its profile cancels it, the copy without does not.
    import dataclasses

    from flight.files import load_vehicle
    from flight.mission import load_mission

    vehicle = load_vehicle("px4_sih")
    mission = load_mission(MISSIONS / "trajectory1.yaml").with_vehicle(vehicle, "px4_sih")
    assert mission.controller.drag_compensation
    without = dataclasses.replace(mission, controller=dataclasses.replace(mission.controller, drag_compensation=False))
    # Test: the airframe alone (--firmware-model off). With PX4's firmware model too (its 50 ms of
    # delay, MPC_THR_HOVER 0.5) the x lag falls 4.7 -> 3.4 cm, x0.72, as it did on PX4 SITL: x0.70.
    on, _ = fly_lockstep(mission, emulator_args=("--firmware-model", "off"))
    off, _ = fly_lockstep(without, emulator_args=("--firmware-model", "off"))
    # Assert: measured 2.5 / 2.9 cm against 4.6 / 5.3 cm in x / y
    assert on["completed"] and off["completed"]
    for axis in (0, 1):
        assert on["position_error"]["average"][axis] < 0.6 * off["position_error"]["average"][axis], (on, off)
        assert on["position_error"]["max"][axis] < off["position_error"]["max"][axis]


@pytest.mark.slow
def test_that_the_attitude_lead_cuts_the_horizontal_error_behind_px4s_slow_angle_loop(fly_lockstep: FlyFn) -> None:
    # Fixture: the slow helix on the px4_sih profile, flown on the emulator's PX4 SIH model (its
    # 0.25 s angle loop, its estimate's wander as pose); the profile leads the loop, the copy without
    # does not.
    import dataclasses

    from flight.files import load_vehicle
    from flight.mission import load_mission

    mission = load_mission(MISSIONS / "trajectory3_helix_slow.yaml").with_vehicle(load_vehicle("px4_sih"), "px4_sih")
    assert mission.controller.attitude_lead
    without = dataclasses.replace(mission, controller=dataclasses.replace(mission.controller, attitude_lead=False))
    # Test
    on, _ = fly_lockstep(mission, autopilot="px4", pose_source="autopilot")
    off, _ = fly_lockstep(without, autopilot="px4", pose_source="autopilot")
    # Assert: measured 2.2 / 1.0 cm against 3.1 / 1.8 cm in x / y (on PX4 SITL 1.8-1.9 / 1.4 against
    # 2.8 / 2.5 cm); the height is not what the lead moves
    assert on["completed"] and off["completed"]
    for axis in (0, 1):
        assert on["position_error"]["average"][axis] < 0.8 * off["position_error"]["average"][axis], (on, off)
    assert on["position_error"]["average"][2] < 1.1 * off["position_error"]["average"][2]


@pytest.mark.slow
def test_that_a_bias_learned_fast_from_px4s_estimate_cuts_the_helixs_error(fly_lockstep: FlyFn) -> None:
    # Fixture: the slow helix on the px4_sih profile, flown on the emulator's PX4 SIH model with its
    # estimate as pose; the profile learns the bias at 8 m/s^2 per sqrt(s), the copy at the default 0.1
    import dataclasses

    from flight.files import load_vehicle
    from flight.mission import load_mission

    mission = load_mission(MISSIONS / "trajectory3_helix_slow.yaml").with_vehicle(load_vehicle("px4_sih"), "px4_sih")
    assert mission.controller.estimate_bias_noise_m_s2_per_sqrt_s == 8.0
    slow = dataclasses.replace(mission, controller=dataclasses.replace(
        mission.controller, estimate_bias_noise_m_s2_per_sqrt_s=None))
    # Test
    fast_bias, _ = fly_lockstep(mission, autopilot="px4", pose_source="autopilot")
    slow_bias, _ = fly_lockstep(slow, autopilot="px4", pose_source="autopilot")
    # Assert: measured 1.4 / 0.7 / 0.6 cm against 2.4 / 1.1 / 1.5 cm (on PX4 SITL 1.2-1.3 / 1.0 / 0.7
    # against 1.9 / 1.3 / 1.4 cm)
    assert fast_bias["completed"] and slow_bias["completed"]
    for axis in range(3):
        assert (fast_bias["position_error"]["average"][axis]
                < 0.8 * slow_bias["position_error"]["average"][axis]), (fast_bias, slow_bias)


@pytest.mark.slow
def test_that_integral_action_absorbs_an_unknown_mass(fly_lockstep: FlyFn, write_mission: Callable[..., Path]) -> None:
    # Fixture: believed 0.2 kg, true 0.22 kg (the seed had no scale); PD sags ~9 cm here.
    path = write_mission({
        "controller": {"kind": "geometric", "gains": "seed_hardware"},
        "route": {"waypoints": [[0, 0, 1.0], [0, 0, 1.0]]},
        "trajectory": {"segment_time_s": 3.0},
        "hold_s": 4.0,
        "emulator": {"true_mass_kg": 0.22},
    })
    # Test
    summary, run_dir = fly_lockstep(path)
    # Assert: the height error dies out during the hold.
    assert summary["completed"], summary["events"]
    samples = np.loadtxt(run_dir / "samples.csv", delimiter=",", skiprows=1)
    hold = samples[samples[:, SAMPLE_COLUMNS.index("phase")] == 7]
    z = hold[:, SAMPLE_COLUMNS.index("z_m")]
    assert abs(1.0 - z[-100:].mean()) < 0.005
