"""Tests for flight.planning.world: both file forms, the bundled worlds, and errors that name file, field and fix."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flight.errors import ConfigError
from flight.files import load_vehicle, load_world
from flight.planning.world import Block, World, world_from_mapping

WORLDS_DIR = Path(__file__).resolve().parents[3] / "missions" / "worlds"


def test_that_our_yaml_form_loads_bounds_blocks_and_colours(tmp_path: Path) -> None:
    # Fixture
    path = tmp_path / "room.yaml"
    path.write_text(
        "description: a test room\n"
        "bounds_m: [-1, 1, -2, 2, 0, 3]\n"
        "blocks:\n"
        "  - extents_m: [0, 0.5, 0, 0.5, 0, 1]\n"
        "    color: [1, 0, 0]\n"
        "  - [-0.5, 0, -0.5, 0, 0, 2]\n",
        encoding="utf-8",
    )

    # Test
    world = load_world(path)

    # Assert
    assert world.name == "room"
    assert world.description == "a test room"
    assert world.bounds_m == (-1.0, 1.0, -2.0, 2.0, 0.0, 3.0)
    assert world.blocks == (
        Block((0.0, 0.5, 0.0, 0.5, 0.0, 1.0), (1.0, 0.0, 0.0)),
        Block((-0.5, 0.0, -0.5, 0.0, 0.0, 2.0), None),
    )


def test_that_the_rotorpy_json_form_loads_unchanged_with_its_extra_keys(tmp_path: Path) -> None:
    # Fixture: the README's example, plus keys other tools put in MEAM 620 maps.
    data = {
        "bounds": {"extents": [0, 10, -5, 5, 0, 10]},
        "blocks": [{"extents": [0, 1, -3, 2, 0, 10], "color": [0, 1, 0]}],
        "start": [0.5, 4, 1],
        "goal": [9, -4, 1],
        "resolution": [0.25, 0.25, 0.25],
        "margin": 0.3,
        "features": {"mode": "regular", "feature_spacing": 0.2},
    }
    path = tmp_path / "field_map.json"
    path.write_text(json.dumps(data), encoding="utf-8")

    # Test
    world = load_world(path)

    # Assert
    assert world.name == "field_map"
    assert world.bounds_m == (0.0, 10.0, -5.0, 5.0, 0.0, 10.0)
    assert world.blocks == (Block((0.0, 1.0, -3.0, 2.0, 0.0, 10.0), (0.0, 1.0, 0.0)),)


def test_that_a_world_round_trips_through_the_rotorpy_form(tmp_path: Path) -> None:
    # Fixture
    world = load_world(WORLDS_DIR / "window.yaml")
    path = tmp_path / "window.json"
    path.write_text(json.dumps(world.to_rotorpy_dict()), encoding="utf-8")

    # Test
    again = load_world(path)

    # Assert
    assert again.bounds_m == world.bounds_m
    assert again.blocks == world.blocks


@pytest.mark.parametrize("name", ["maze", "forest", "window", "over_under"])
def test_that_every_bundled_world_loads_inside_the_nano_flight_volume(name: str) -> None:
    # Fixture
    volume = load_vehicle("nano").flight_volume_m

    # Test
    world = load_world(WORLDS_DIR / f"{name}.yaml")

    # Assert
    assert world.name == name
    assert len(world.blocks) >= 2
    lo, hi = np.array(world.bounds_m[0::2]), np.array(world.bounds_m[1::2])
    assert np.all(lo >= np.array(volume[0::2])) and np.all(hi <= np.array(volume[1::2]))


def test_that_distance_to_blocks_is_zero_inside_and_euclidean_outside() -> None:
    # Fixture
    world = World((0, 4, 0, 4, 0, 4), (Block((1, 2, 1, 2, 1, 2)),))
    points = np.array([[1.5, 1.5, 1.5], [3.0, 1.5, 1.5], [3.0, 3.0, 3.0], [0.0, 1.5, 2.0]])

    # Test
    distances = world.distance_to_blocks_m(points)

    # Assert
    np.testing.assert_allclose(distances, [0.0, 1.0, np.sqrt(3.0), 1.0])


def test_that_contains_includes_the_faces_and_excludes_outside_points() -> None:
    # Fixture
    world = World.empty((0, 1, 0, 1, 0, 1))

    # Test
    inside = world.contains(np.array([[0, 0, 0], [1, 1, 1], [0.5, 0.5, 1.01]]))

    # Assert
    assert inside.tolist() == [True, True, False]


BAD_YAML = [
    ("bounds_m: [0, 1, 0, 1, 0, 1]\nobstacles: []\n", "obstacles", "unknown field"),
    ("blocks: []\n", "bounds_m", "missing field"),
    ("bounds_m: [0, 1, 0, 1, 0]\n", "bounds_m", "expected 6 numbers"),
    ("bounds_m: [0, 1, 2, 1, 0, 1]\n", "bounds_m", "ymin 2.0 is not below ymax 1.0"),
    ("bounds_m: [0, 1, 0, one, 0, 1]\n", r"bounds_m\[3\]", "expected a number"),
    ("bounds_m: [0, 1, 0, 1, 0, .inf]\n", r"bounds_m\[5\]", "not finite"),
    ("bounds_m: [0, 1, 0, 1, 0, 1]\nblocks: {a: 1}\n", "blocks", "expected a list"),
    ("bounds_m: [0, 1, 0, 1, 0, 1]\nblocks:\n  - {color: [1, 0, 0]}\n", r"blocks\[0\].extents_m", "missing field"),
    ("bounds_m: [0, 1, 0, 1, 0, 1]\nblocks:\n  - {extents_m: [0, 1, 0, 1, 0, 1], colour: [1, 0, 0]}\n",
     r"blocks\[0\].colour", "unknown field"),
    ("bounds_m: [0, 1, 0, 1, 0, 1]\nblocks:\n  - {extents_m: [0, 1, 0, 1, 0, 1], color: [255, 0, 0]}\n",
     r"blocks\[0\].color", r"must be in \[0, 1\]"),
    ("bounds_m: [0, 1, 0, 1, 0, 1]\nname: ''\n", "name", "non-empty string"),
    ("- just\n- a list\n", "", "must hold a mapping"),
    ("bounds_m: [0, 1\n", "", "not valid YAML"),
]


@pytest.mark.parametrize(("text", "field", "problem"), BAD_YAML)
def test_that_a_bad_yaml_world_raises_a_config_error_naming_file_field_and_fix(
    tmp_path: Path, text: str, field: str, problem: str
) -> None:
    # Fixture
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")

    # Test
    with pytest.raises(ConfigError, match=f"(?s){field}.*{problem}.*Fix: ") as caught:
        load_world(path)

    # Assert
    assert caught.value.source == str(path)
    assert caught.value.fix


BAD_JSON = [
    ('{"bounds": [0, 1, 0, 1, 0, 1]}', "bounds", "expected"),
    ('{"bounds": {"extents": [0, 1, 0, 1, 1, 0]}}', r"bounds\.extents", "zmin 1.0 is not below zmax 0.0"),
    ('{"bounds": {"extents": [0, 1, 0, 1, 0, 1]}, "blocks": [[0, 1, 0, 1, 0, 1]]}', r"blocks\[0\]", "expected"),
    ('{"bounds": {"extents": [0, 1, 0, 1, 0, 1]}, "blocks": [{"extents": [0, 1, 0, 1, 0, "x"]}]}',
     r"blocks\[0\]\.extents\[5\]", "expected a number"),
    ('{"bounds": {"extents": [0, 1, 0, 1, 0, 1]}', "", "not valid JSON"),
]


@pytest.mark.parametrize(("text", "field", "problem"), BAD_JSON)
def test_that_a_bad_rotorpy_world_raises_a_config_error_naming_the_field(
    tmp_path: Path, text: str, field: str, problem: str
) -> None:
    # Fixture
    path = tmp_path / "bad.json"
    path.write_text(text, encoding="utf-8")

    # Test / Assert
    with pytest.raises(ConfigError, match=f"(?s){field}.*{problem}.*Fix: "):
        load_world(path)


def test_that_a_missing_world_file_raises_a_config_error(tmp_path: Path) -> None:
    # Fixture
    path = tmp_path / "nowhere.yaml"

    # Test / Assert
    with pytest.raises(ConfigError, match="nowhere.yaml: cannot read the world file"):
        load_world(path)


def test_that_world_from_mapping_names_the_given_source() -> None:
    # Fixture
    data = {"bounds_m": [0, 1, 0, 1, 0, 1], "blocks": [[0, 1, 0, 1]]}

    # Test / Assert
    with pytest.raises(ConfigError, match=r"^mission.yaml: blocks\[0\]: expected 6 numbers"):
        world_from_mapping(data, "mission.yaml")
