"""Unit tests of :mod:`flight.viewer.process`: the viewer binary and its environment."""

from __future__ import annotations

from flight.viewer.process import viewer_environment, viewer_executable


def test_that_the_spawned_viewer_runs_with_analytics_off_and_is_the_binary_itself() -> None:
    # Fixture
    base = {"PATH": "/usr/bin"}
    # Test
    env = viewer_environment(base)
    # Assert
    assert env["CI"] and base == {"PATH": "/usr/bin"}
    assert viewer_executable().name in ("rerun", "rerun.exe")
    assert viewer_executable().parent.name == "rerun_cli"
