"""Identification steps: the ``excitation:`` section, its errors, and what it asks of the flight."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from flight.errors import ConfigError
from flight.excitation import excitation_from_mapping
from flight.flightplan import make_flight_plan
from flight.mission import load_mission

ROLL = {"kind": "roll_step", "start_s": 7.0, "duration_s": 0.8, "amplitude_deg": 6.0}


def test_that_a_roll_doublet_asks_plus_then_minus_and_nothing_outside_it() -> None:
    # Fixture
    spec = excitation_from_mapping("m.yaml", ROLL)
    assert spec is not None
    # Test / Assert
    assert spec.roll_rad(6.99) is None
    assert spec.roll_rad(7.0) == pytest.approx(math.radians(6.0))
    assert spec.roll_rad(7.79) == pytest.approx(math.radians(6.0))
    assert spec.roll_rad(7.81) == pytest.approx(-math.radians(6.0))
    assert spec.roll_rad(8.6) is None
    assert spec.end_s == pytest.approx(8.6)
    assert spec.height_offset_m(7.5) == 0.0


def test_that_a_climb_step_lifts_the_reference_for_its_duration_only() -> None:
    spec = excitation_from_mapping("m.yaml", {"kind": "climb_step", "start_s": 6.0, "duration_s": 4.0, "amplitude_m": 0.5})
    assert spec is not None
    assert [spec.height_offset_m(t) for t in (5.9, 6.0, 9.99, 10.0)] == [0.0, 0.5, 0.5, 0.0]
    assert spec.roll_rad(7.0) is None


@pytest.mark.parametrize(("change", "field", "words"), [
    ({"kind": "pitch_step"}, "excitation.kind", "not one of"),
    ({"amplitude_deg": 45.0}, "excitation.amplitude_deg", "<= 20"),
    ({"amplitude_deg": 0.0}, "excitation.amplitude_deg", "no step"),
    ({"duration_s": 0.0}, "excitation.duration_s", "> 0"),
    ({"start_s": None}, "excitation.start_s", "missing"),
    ({"amplitude_m": 0.5}, "excitation.amplitude_m", "does not apply"),
    ({"wobble": 1}, "excitation.wobble", "unknown key"),
    ({"doublet": "yes"}, "excitation.doublet", "true or false"),
    ({"duration_s": 2.0}, "excitation.duration_s", "<= 1.5"),
    ({"start_s": 0.2}, "excitation.start_s", ">= 0.5"),
])
def test_that_a_bad_excitation_names_its_field_and_a_fix(change: dict[str, Any], field: str, words: str) -> None:
    data = {**ROLL, **change}
    if data.get("start_s") is None:
        data.pop("start_s", None)
    with pytest.raises(ConfigError) as caught:
        excitation_from_mapping("m.yaml", data)
    assert caught.value.field == field and words in str(caught.value) and caught.value.fix


def test_that_a_step_outlasting_the_mission_is_refused_before_anything_flies(tmp_path: Path) -> None:
    # Fixture: the roll step mission, landing at 4 + 2 s, its doublet ending at 8.6 s
    raw = yaml.safe_load((Path(__file__).resolve().parents[2] / "missions/identification/roll_step.yaml").read_text())
    raw["hold_s"] = 2.0
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(raw))
    # Test / Assert
    with pytest.raises(ConfigError) as caught:
        make_flight_plan(load_mission(path))
    assert caught.value.field == "excitation.start_s" and "after it lands at 6 s" in str(caught.value)


def test_that_a_climb_step_out_of_the_flight_volume_is_refused_before_anything_flies(tmp_path: Path) -> None:
    # Fixture: the climb step mission (hover at 1.0 m), stepped down 0.9 m: 0.1 m above the floor
    raw = yaml.safe_load((Path(__file__).resolve().parents[2] / "missions/identification/climb_step.yaml").read_text())
    raw["excitation"]["amplitude_m"] = -0.9
    path = tmp_path / "low.yaml"
    path.write_text(yaml.safe_dump(raw))
    # Test / Assert
    with pytest.raises(ConfigError) as caught:
        make_flight_plan(load_mission(path))
    assert caught.value.field == "excitation.amplitude_m" and "z = 0.10 m" in str(caught.value)
