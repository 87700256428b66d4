"""Which lockstep hand-over the runner picks for the mode and the machine."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from flight import runner
from flight.errors import ConfigError
from flight.mission import load_mission
from flight.runner import RunOptions, fly, lockstep_handoff

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def test_that_real_time_uses_no_special_hand_off() -> None:
    # Test / Assert
    assert lockstep_handoff(False, 1.0) == "plain"
    assert lockstep_handoff(False, None) == "plain"


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="core pinning is Linux-only")
def test_that_lockstep_at_a_set_speed_shares_one_core_and_keeps_none_busy() -> None:
    # Test / Assert: waiting out a paced tick by polling would burn a core for nothing.
    assert lockstep_handoff(True, 1.0) == "shared-core"
    assert lockstep_handoff(True, 10.0) == "shared-core"


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="core pinning is Linux-only")
def test_that_lockstep_as_fast_as_possible_polls_only_with_a_core_to_spare(monkeypatch: pytest.MonkeyPatch) -> None:
    # Fixture
    monkeypatch.setattr(runner, "BUSY_POLL_AVAILABLE", True)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    # Test / Assert
    assert lockstep_handoff(True, None) == "busy-poll"
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3})
    assert lockstep_handoff(True, None) == "shared-core"
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(runner, "BUSY_POLL_AVAILABLE", False)
    assert lockstep_handoff(True, None) == "shared-core"


@pytest.mark.parametrize("handoff", ["busy-poll", "shared-core"])
def test_that_a_lockstep_hand_off_for_a_real_time_run_is_refused_before_anything_starts(handoff: str, tmp_path: Path) -> None:
    # Fixture
    mission = load_mission(MISSIONS / "hover.yaml")
    # Test / Assert: a clear error naming the option, and no run directory made
    with pytest.raises(ConfigError, match="lockstep hand-off"):
        fly(mission, RunOptions(lockstep=False, speed=1.0, run_dir=tmp_path / "run", handoff=handoff))  # type: ignore[arg-type]
    assert not (tmp_path / "run").exists()
