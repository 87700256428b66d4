"""Fixtures for end-to-end flights: real emulator processes over real loopback UDP, in lockstep."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from flight.mission import Mission, load_mission
from flight.runner import RunOptions, fly

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


@pytest.fixture
def write_mission(tmp_path: Path) -> Callable[[dict[str, Any], str], Path]:
    """Write a mission mapping to a YAML file in the test's folder."""

    def write(data: dict[str, Any], name: str = "mission") -> Path:
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(data), encoding="utf-8")
        return path

    return write


@pytest.fixture
def fly_lockstep(tmp_path: Path) -> Callable[..., tuple[dict[str, Any], Path]]:
    """Fly a mission (path or Mission) against the bundled emulator in lockstep; returns (summary, run_dir)."""
    counter = {"n": 0}

    def run(mission: Path | Mission, **kwargs: Any) -> tuple[dict[str, Any], Path]:
        counter["n"] += 1
        loaded = load_mission(mission) if isinstance(mission, Path) else mission
        run_dir = tmp_path / f"run{counter['n']}"
        summary = fly(loaded, RunOptions(lockstep=True, speed=None, run_dir=run_dir, **kwargs))
        return summary, run_dir

    return run
