"""The architecture's rules (pyproject.toml, ``[tool.importlinter]``) hold, and would catch a breach.

``lint-imports`` checks the layers of ``flight``, the purity of the core, that ``flight`` never
imports the emulator, what the emulator may use, and that no package's modules import in a cycle.
Each rule is then broken on purpose, in a copy of the tree, to show the check fails.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("lint-imports")
    command = [str(exe)] if exe.exists() else [sys.executable, "-c", "from importlinter.cli import lint_imports_command as c; c()"]
    env = {**os.environ, "PYTHONPATH": str(cwd)}  # the copy's packages, not the installed ones
    return subprocess.run([*command, "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True, timeout=300, check=False)


def test_that_the_tree_keeps_every_contract() -> None:
    done = _lint_imports(ROOT)

    assert done.returncode == 0, done.stdout + done.stderr
    assert "6 kept, 0 broken" in done.stdout


BREACHES = {
    # where, the import added, the contract that must break
    "core imports MAVLink": ("flight/control/controllers.py", "import flight.mavlink.link", "the core is pure"),
    "core reads a clock": ("flight/trajectory/polynomials.py", "import time", "the core is pure"),
    "core opens files": ("flight/vehicle.py", "import pathlib", "the core is pure"),
    "flight imports the emulator": ("flight/mission.py", "import sim_vehicle.dynamics", "flight never imports the emulator"),
    "a layer imports one above it": ("flight/offboard/phases.py", "import flight.runner", "each layer imports only"),
    "the emulator imports the flight": ("sim_vehicle/dynamics.py", "import flight.offboard.machine", "the emulator uses"),
    "two modules import each other": ("flight/planning/world.py", "import flight.planning.search", "no cycles"),
    "ray outside its executor": ("flight/sweep/job.py", "import ray", "ray is an optional extra"),
}


@pytest.mark.parametrize("breach", list(BREACHES))
def test_that_a_wrong_import_breaks_its_contract(breach: str, tmp_path: Path) -> None:
    # Arrange: a copy of the tree with one import that breaks one rule.
    where, statement, contract = BREACHES[breach]
    for package in ("flight", "sim_vehicle"):
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / where
    text = target.read_text(encoding="utf-8")
    anchor = "from __future__ import annotations\n"
    assert anchor in text
    target.write_text(text.replace(anchor, f"{anchor}\n{statement}  # the breach\n", 1), encoding="utf-8")

    # Act
    done = _lint_imports(tmp_path)

    # Assert: it fails, names the broken contract, and the module that broke it.
    assert done.returncode == 1, done.stdout + done.stderr
    assert "Broken contracts" in done.stdout
    report = done.stdout.split("Broken contracts", 1)[1]
    assert contract in report
    module = where.removesuffix(".py").replace("/", ".")
    assert module in report or "." + module.rsplit(".", 1)[1] + " -> " in report  # a cycle is named relatively
