"""Unit tests of :mod:`flight.viewer.process`: the viewer binary, its environment and its start."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from flight.errors import ConfigError
from flight.viewer import process
from flight.viewer.process import ViewerProcess, viewer_environment, viewer_executable

# A stand-in for the viewer binary: listens on --port, and after EXIT_AFTER_S (if not negative)
# writes a panic such as rerun 0.46's headless viewer on OpenGL's software rasterizer, and exits.
FAKE_VIEWER = '''\
import socket, sys, time
port = int(sys.argv[sys.argv.index("--port") + 1])
server = socket.socket(); server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
server.bind(("127.0.0.1", port)); server.listen()
exit_after = {exit_after}
time.sleep(exit_after if exit_after >= 0 else 60)
sys.stderr.write("INFO listening\\nthread 'main' panicked at 'Failed to get render context'\\n  6: core::panicking\\n")
sys.exit(102)
'''


def _fake_viewer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, exit_after_s: float) -> None:
    script = tmp_path / "rerun"
    script.write_text(f"#!{sys.executable}\n" + FAKE_VIEWER.format(exit_after=exit_after_s), encoding="utf-8")
    script.chmod(0o755)
    monkeypatch.setattr(process, "viewer_executable", lambda: script)


def test_that_the_spawned_viewer_runs_with_analytics_off_and_is_the_binary_itself() -> None:
    # Fixture
    base = {"PATH": "/usr/bin"}
    # Test
    env = viewer_environment(base)
    # Assert
    assert env["CI"] and base == {"PATH": "/usr/bin"}
    assert viewer_executable().name in ("rerun", "rerun.exe")
    assert viewer_executable().parent.name == "rerun_cli"


def test_that_a_viewer_that_listens_then_panics_is_an_error_naming_the_panic_and_the_fix(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Fixture: the port opens, and 0.2 s later the viewer panics
    _fake_viewer(tmp_path, monkeypatch, 0.2)
    # Test / Assert
    with pytest.raises(ConfigError, match="panicked at 'Failed to get render context'.*mesa-vulkan-drivers"):
        ViewerProcess.start(alive_s=1.0)


def test_that_a_viewer_still_running_after_the_settle_is_started(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Fixture: a viewer that keeps running
    _fake_viewer(tmp_path, monkeypatch, -1.0)
    # Test
    viewer = ViewerProcess.start(alive_s=0.3)
    # Assert
    try:
        assert viewer.url.startswith("rerun+http://127.0.0.1:")
    finally:
        viewer.terminate()
