"""Vehicle profiles: the thrust curve and its inverse, the bundled files, validation."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from flight.errors import ConfigError
from flight.files import bundled_vehicle_names, load_vehicle
from flight.vehicle import GRAVITY_M_S2, VehicleLimits, VehicleProfile, vehicle_from_mapping

NANO_FILE = Path(__file__).resolve().parents[2] / "flight" / "vehicles" / "nano.yaml"


@pytest.fixture
def nano() -> VehicleProfile:
    return load_vehicle("nano")


@pytest.fixture(params=["nano", "px4_quad"])
def profile(request: pytest.FixtureRequest) -> VehicleProfile:
    return load_vehicle(request.param)


def nano_mapping(**changes: Any) -> dict[str, Any]:
    data = yaml.safe_load(NANO_FILE.read_text(encoding="utf-8"))
    for key, value in changes.items():
        if value is ...:
            del data[key]
        else:
            data[key] = value
    return data


# --- thrust curve -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("u", "thrust_n"),
    [
        (0.0, 0.0),
        (1.0, 4.9),
        (0.5, 2.0825),  # 4.9 * (0.7 * 0.5 + 0.3 * 0.25) = 4.9 * 0.425
        (0.2, 0.7448),  # 4.9 * (0.14 + 0.012) = 4.9 * 0.152
        (1.5, 4.9),  # clipped to u = 1
        (-0.3, 0.0),  # clipped to u = 0
    ],
)
def test_that_the_thrust_curve_is_px4s_thr_mdl_fac_model(nano: VehicleProfile, u: float, thrust_n: float) -> None:
    # Fixture: nano, F_max = 4.9 N, k = 0.3

    # Test
    result = nano.thrust_n(u)

    # Assert
    assert result == pytest.approx(thrust_n)


@pytest.mark.parametrize(
    ("thrust_n", "u"),
    [(2.0825, 0.5), (0.7448, 0.2), (4.9, 1.0), (0.0, 0.0), (10.0, 1.0), (-1.0, 0.0)],
)
def test_that_the_inverse_curve_gives_the_hand_values_and_clips(nano: VehicleProfile, thrust_n: float, u: float) -> None:
    # Fixture: the same points as above, and thrust the rotors cannot make

    # Test
    result = nano.normalized_thrust(thrust_n)

    # Assert
    assert result == pytest.approx(u, abs=1e-12)


def test_that_the_nano_hover_thrust_solves_the_quadratic_by_hand(nano: VehicleProfile) -> None:
    # Fixture: 0.3 u^2 + 0.7 u = 0.2 * 9.81 / 4.9 = 0.4004082
    #   u = (-0.7 + sqrt(0.49 + 1.2 * 0.4004082)) / 0.6 = (-0.7 + 0.9851346) / 0.6 = 0.4752244

    # Test
    hover = nano.hover_thrust

    # Assert
    assert hover == pytest.approx(0.4752244, abs=1e-6)


def test_that_hover_thrust_maps_back_to_m_g(profile: VehicleProfile) -> None:
    # Fixture / Test
    thrust = profile.thrust_n(profile.hover_thrust)

    # Assert
    assert thrust == pytest.approx(profile.mass_kg * GRAVITY_M_S2, rel=1e-12)
    assert 0.0 < profile.hover_thrust < 1.0


# Curvatures PX4 users set: 0 (linear) or from 0.001 up.  Between 1e-9 and ~1e-4 the
# textbook root (-b + sqrt(b^2 + 4 k f)) / 2k loses digits to cancellation (1e-8 relative
# at k = 1e-9); harmless for real THR_MDL_FAC values, so not asserted here.
CURVATURES = st.one_of(st.just(0.0), st.floats(1e-3, 1.0))


@given(st.floats(0.0, 1.0), CURVATURES)
def test_that_the_curve_and_its_inverse_round_trip(u: float, k: float) -> None:
    # Fixture: any practical curvature in [0, 1]
    p = dataclasses.replace(load_vehicle("nano"), thrust_model_factor=k)

    # Test
    back = p.normalized_thrust(p.thrust_n(u))

    # Assert
    assert back == pytest.approx(u, abs=1e-7)


@given(st.floats(0.0, 4.9), CURVATURES)
def test_that_the_inverse_and_the_curve_round_trip_in_newtons(thrust_n: float, k: float) -> None:
    # Fixture
    p = dataclasses.replace(load_vehicle("nano"), thrust_model_factor=k)

    # Test
    back = p.thrust_n(p.normalized_thrust(thrust_n))

    # Assert
    assert back == pytest.approx(thrust_n, abs=1e-9)


@pytest.mark.parametrize(("k", "u"), [(0.0, 0.25), (1.0, 0.5)])
def test_that_the_curve_is_linear_at_k_0_and_square_at_k_1(nano: VehicleProfile, k: float, u: float) -> None:
    # Fixture: a quarter of max thrust: u = 0.25 when linear, sqrt(0.25) = 0.5 when square
    p = dataclasses.replace(nano, thrust_model_factor=k)

    # Test
    result = p.normalized_thrust(0.25 * 4.9)

    # Assert
    assert result == pytest.approx(u)


def test_that_with_mass_changes_only_the_mass_and_the_hover_point(nano: VehicleProfile) -> None:
    # Fixture / Test
    heavy = nano.with_mass(0.3)

    # Assert: hover now solves 0.3 u^2 + 0.7 u = 0.3 * 9.81 / 4.9
    assert heavy.mass_kg == 0.3
    assert dataclasses.replace(heavy, mass_kg=0.2) == nano
    assert heavy.thrust_n(heavy.hover_thrust) == pytest.approx(0.3 * 9.81)


@pytest.mark.parametrize(
    ("point", "inside"),
    [((0, 0, 1), True), ((3, -3, 0), True), ((3, 3, 3), True), ((3.01, 0, 1), False), ((0, 0, -0.01), False), ((0, -3.5, 1), False)],
)
def test_that_contains_checks_the_flight_volume_with_bounds_included(nano: VehicleProfile, point: tuple[float, ...], inside: bool) -> None:
    # Fixture: nano's volume is x, y in [-3, 3], z in [0, 3]

    # Test / Assert
    assert nano.contains(point) is inside


# --- bundled profiles -------------------------------------------------------------------


def test_that_the_bundled_profiles_are_listed() -> None:
    # Fixture / Test
    names = bundled_vehicle_names()

    # Assert
    assert {"nano", "px4_quad"} <= set(names)
    assert names == sorted(names)


def test_that_the_nano_profile_loads_with_the_values_of_its_file(nano: VehicleProfile) -> None:
    # Fixture: flight/vehicles/nano.yaml

    # Assert
    assert nano.name == "nano"
    assert nano.mass_kg == 0.2
    assert nano.inertia_kg_m2 == (1.2e-4, 1.2e-4, 2.2e-4)
    assert nano.max_thrust_n == 4.9
    assert nano.thrust_model_factor == 0.3
    assert nano.limits == VehicleLimits(max_tilt_deg=35.0, max_speed_m_s=3.0, thrust_margin=0.8)
    assert nano.flight_volume_m == (-3.0, 3.0, -3.0, 3.0, 0.0, 3.0)


def test_that_every_bundled_profile_can_lift_itself() -> None:
    # Fixture / Test
    for name in bundled_vehicle_names():
        p = load_vehicle(name)

        # Assert: thrust-to-weight above 1 (both ship 2.5)
        assert p.max_thrust_n > p.mass_kg * GRAVITY_M_S2, name


def test_that_a_profile_loads_from_a_path_and_relative_to_a_folder(tmp_path: Path) -> None:
    # Fixture: a file without a name field takes its stem
    data = nano_mapping(name=...)
    (tmp_path / "lab_quad.yaml").write_text(yaml.safe_dump(data))

    # Test
    by_path = load_vehicle(tmp_path / "lab_quad.yaml")
    relative = load_vehicle("lab_quad.yaml", relative_to=tmp_path)

    # Assert
    assert by_path.name == "lab_quad"
    assert relative == by_path
    assert by_path.mass_kg == 0.2


def test_that_limits_default_when_left_out() -> None:
    # Fixture
    data = nano_mapping(limits=...)

    # Test
    p = vehicle_from_mapping(data, "x.yaml")

    # Assert
    assert p.limits == VehicleLimits()


# --- validation -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "field", "match"),
    [
        ({"mass": 0.2}, "mass", "unknown field"),
        ({"mass_kg": ...}, "mass_kg", "missing field"),
        ({"flight_volume_m": ...}, "flight_volume_m", "missing field"),
        ({"mass_kg": "heavy"}, "mass_kg", "expected a number"),
        ({"mass_kg": True}, "mass_kg", "expected a number"),
        ({"mass_kg": 0.0}, "mass_kg", "must be > 0"),
        ({"mass_kg": -0.2}, "mass_kg", "must be > 0"),
        ({"mass_kg": math.nan}, "mass_kg", "not finite"),
        ({"arm_length_m": math.inf}, "arm_length_m", "not finite"),
        ({"inertia_kg_m2": [1e-4, 1e-4]}, "inertia_kg_m2", "list of 3"),
        ({"inertia_kg_m2": [1e-4, -1e-4, 2e-4]}, "inertia_kg_m2[1]", "must be > 0"),
        ({"drag_coefficient_n_s_m": [0.0, 0.0, -0.1]}, "drag_coefficient_n_s_m[2]", "must be >= 0"),
        ({"thrust_model_factor": 1.2}, "thrust_model_factor", "[0, 1]"),
        ({"thrust_model_factor": -0.1}, "thrust_model_factor", ">= 0"),
        ({"max_thrust_n": 1.9}, "max_thrust_n", "cannot lift"),
        ({"limits": {"max_tilt": 35}}, "limits.max_tilt", "unknown field"),
        ({"limits": {"max_tilt_deg": 90}}, "limits.max_tilt_deg", "between 0 and 90"),
        ({"limits": {"thrust_margin": 1.1}}, "limits.thrust_margin", "(0, 1]"),
        ({"limits": {"max_speed_m_s": -1}}, "limits.max_speed_m_s", "must be > 0"),
        ({"limits": [35]}, "limits", "expected a mapping"),
        ({"flight_volume_m": [-3, 3, 3, -3, 0, 3]}, "flight_volume_m", "min must be below its max"),
        ({"flight_volume_m": [-3, 3, -3, 3, 0]}, "flight_volume_m", "list of 6"),
        ({"name": ""}, "name", "non-empty string"),
    ],
)
def test_that_bad_profile_fields_are_named(changes: dict[str, Any], field: str, match: str) -> None:
    # Fixture
    data = nano_mapping(**changes)

    # Test
    with pytest.raises(ConfigError) as info:
        vehicle_from_mapping(data, "my_quad.yaml")

    # Assert
    assert info.value.source == "my_quad.yaml"
    assert info.value.field == field
    assert match in str(info.value), str(info.value)


def test_that_a_max_thrust_of_exactly_the_weight_is_refused() -> None:
    # Fixture: 0.2 kg * 9.81 = 1.962 N, no margin at all
    data = nano_mapping(max_thrust_n=1.962)

    # Test / Assert
    with pytest.raises(ConfigError, match="cannot lift"):
        vehicle_from_mapping(data, "x.yaml")


def test_that_an_unknown_vehicle_name_lists_the_bundled_ones() -> None:
    # Fixture / Test
    with pytest.raises(ConfigError) as info:
        load_vehicle("blimp")

    # Assert
    assert info.value.field == "vehicle"
    assert "nano" in info.value.fix and "px4_quad" in info.value.fix


@pytest.mark.parametrize(("text", "match"), [("mass_kg: [\n", "not valid YAML"), ("- 1\n- 2\n", "mapping of fields")])
def test_that_a_profile_file_that_is_not_a_yaml_mapping_is_refused(tmp_path: Path, text: str, match: str) -> None:
    # Fixture
    path = tmp_path / "broken.yaml"
    path.write_text(text)

    # Test / Assert
    with pytest.raises(ConfigError, match=match) as info:
        load_vehicle(path)
    assert info.value.source == str(path)
