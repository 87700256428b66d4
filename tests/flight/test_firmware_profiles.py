"""The bundled profiles of the two firmware simulators (``px4_sih``, ``arducopter_sitl``).

Each number in those files names a firmware parameter or source line; these tests recompute the
derived ones from the firmware's own figures, independently of the profile code.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from flight.files import bundled_vehicle_names, load_vehicle
from flight.mission import check_flight_volume, load_mission
from flight.vehicle import GRAVITY_M_S2, VehicleProfile, vehicle_from_mapping

VEHICLES = Path(__file__).resolve().parents[2] / "flight" / "vehicles"
MISSIONS = Path(__file__).resolve().parents[2] / "missions"

# Read back from the running firmware (PARAM_REQUEST_LIST), see the comments in the YAML files.
SIH_MASS, SIH_T_MAX, SIH_Q_MAX, SIH_L_ROLL = 1.0, 5.0, 0.1, 0.2
SIH_IXX, SIH_IYY, SIH_IZZ, SIH_KDV, SIH_T_TAU, MC_ROLL_P = 0.025, 0.025, 0.03, 1.0, 0.05, 4.0
# ArduPilot SITL quad model (SIM_Frame.h Model defaults) and its parameters.
AP_MASS, AP_DIAGONAL, MOT_THST_HOVER, ATC_ANG_RLL_P, ANGLE_MAX_CDEG = 3.0, 0.35, 0.39, 4.5, 3000
AP_GRAVITY = 9.80665  # ArduPilot's GRAVITY_MSS


@pytest.fixture
def sih() -> VehicleProfile:
    return load_vehicle("px4_sih")


@pytest.fixture
def sitl() -> VehicleProfile:
    return load_vehicle("arducopter_sitl")


def test_that_both_firmware_profiles_are_bundled() -> None:
    # Fixture / Test
    names = bundled_vehicle_names()

    # Assert
    assert {"px4_sih", "arducopter_sitl"} <= set(names)


@pytest.mark.parametrize("name", ["px4_sih", "arducopter_sitl"])
def test_that_a_firmware_profile_passes_the_schema_from_its_file(name: str) -> None:
    # Fixture: the file as a plain mapping, through the same validation a user's file gets
    data = yaml.safe_load((VEHICLES / f"{name}.yaml").read_text(encoding="utf-8"))

    # Test
    profile = vehicle_from_mapping(data, f"{name}.yaml")

    # Assert
    assert profile == load_vehicle(name)
    assert profile.name == name
    assert 0.0 < profile.hover_thrust < profile.limits.thrust_margin


def test_that_sih_hover_thrust_is_its_weight_over_four_rotors_of_t_max(sih: VehicleProfile) -> None:
    # Fixture: SIH's thrust is linear, T = T_MAX * sum(u): hover u = m g / (4 T_MAX)
    expected = SIH_MASS * GRAVITY_M_S2 / (4 * SIH_T_MAX)

    # Test
    hover = sih.hover_thrust

    # Assert
    assert hover == pytest.approx(expected, abs=1e-12)
    assert hover == pytest.approx(0.4905, abs=1e-12)
    assert sih.thrust_n(0.25) == pytest.approx(SIH_T_MAX)  # linear: a quarter command is one rotor's maximum


def test_that_sih_geometry_inertia_drag_and_lag_are_its_parameters(sih: VehicleProfile) -> None:
    # Fixture: the emulator's rotor offset along each axis is arm / sqrt(2); SIH's is SIH_L_ROLL

    # Test
    offset = sih.arm_length_m / math.sqrt(2.0)

    # Assert
    assert offset == pytest.approx(SIH_L_ROLL, abs=1e-4)
    assert sih.mass_kg == SIH_MASS
    assert sih.inertia_kg_m2 == (SIH_IXX, SIH_IYY, SIH_IZZ)
    assert sih.drag_coefficient_n_s_m == (SIH_KDV, SIH_KDV, SIH_KDV)
    assert sih.motor_time_constant_s == SIH_T_TAU
    assert sih.yaw_torque_per_thrust_m == pytest.approx(SIH_Q_MAX / SIH_T_MAX)
    assert sih.attitude_time_constant_s == pytest.approx(1.0 / MC_ROLL_P)


def test_that_sitl_hover_thrust_is_mot_thst_hover(sitl: VehicleProfile) -> None:
    # Fixture: SITL's maximum thrust is m g / hoverThrOut (ArduPilot's g), linear after its own expo
    #   inversion; the stack's g is 9.81, so the hover command differs from 0.39 by 9.81/9.80665
    expected = MOT_THST_HOVER * GRAVITY_M_S2 / AP_GRAVITY

    # Test
    hover = sitl.hover_thrust

    # Assert
    assert hover == pytest.approx(expected, rel=1e-4)
    assert sitl.max_thrust_n == pytest.approx(AP_MASS * AP_GRAVITY / MOT_THST_HOVER, abs=0.005)


def test_that_sitl_inertia_is_the_models_ring_estimate(sitl: VehicleProfile) -> None:
    # Fixture: Frame::init without an inertia: 50 % of the mass on a ring of radius d/2
    r2 = (AP_DIAGONAL / 2) ** 2

    # Test
    ixx, iyy, izz = sitl.inertia_kg_m2

    # Assert
    assert ixx == pytest.approx(AP_MASS * 0.25 * r2, abs=1e-5)
    assert iyy == ixx
    assert izz == pytest.approx(AP_MASS * 0.5 * r2, abs=1e-5)
    assert sitl.arm_length_m == AP_DIAGONAL / 2
    assert sitl.attitude_time_constant_s == pytest.approx(1.0 / ATC_ANG_RLL_P, abs=0.003)
    assert sitl.limits.max_tilt_deg == ANGLE_MAX_CDEG / 100


@pytest.mark.parametrize("name", ["px4_sih", "arducopter_sitl"])
def test_that_every_mission_fits_a_firmware_profiles_volume(name: str) -> None:
    # Fixture: the seed's missions were laid out for a 6 m lab; the firmware volumes are larger
    profile = load_vehicle(name)

    # Test / Assert: what `flight fly MISSION --vehicle NAME` checks before anything starts
    for path in sorted(MISSIONS.glob("*.yaml")):
        check_flight_volume(load_mission(path).with_vehicle(profile, name), source=str(path))
