"""``flight tune``: the spec is checked before anything flies, a short study beats its poor starting
gains and writes a profile ``flight fly --vehicle`` flies, and an interrupted study resumes.

Every flight is a real lockstep flight against the bundled emulator over loopback UDP.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Self

import pytest
import yaml
from optuna.trial import TrialState

from flight.cli import main
from flight.errors import ConfigError
from flight.sweep.executors import SerialExecutor
from flight.sweep.job import FlightJob
from flight.sweep.tune import finished_trials, open_study, run_tune
from flight.sweep.tune_spec import load_tune_spec

# A short lockstep hop: up 1 m and across 0.6 m in 1.5 s segments, a 1 s hold (about 0.3 s of wall).
HOP = {
    "name": "hop",
    "vehicle": "nano",
    "controller": "vehicle",
    "route": {"waypoints": [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.6, 0.3, 1.0]]},
    "trajectory": {"kind": "quintic", "segment_time_s": 1.5},
    "hold_s": 1.0,
}

GAINS = {
    "kp_xy": {"paths": ["controller.gains.kp[0]", "controller.gains.kp[1]"], "low": 2.0, "high": 40.0, "log": True},
    "kp_z": {"path": "controller.gains.kp[2]", "low": 2.0, "high": 40.0, "log": True},
    "kd_xy": {"paths": ["controller.gains.kd[0]", "controller.gains.kd[1]"], "low": 1.0, "high": 15.0, "log": True},
    "kd_z": {"path": "controller.gains.kd[2]", "low": 1.0, "high": 15.0, "log": True},
}
POOR = {"kp_xy": 3.0, "kp_z": 3.0, "kd_xy": 1.0, "kd_z": 1.0}


def _write_spec(folder: Path, **fields: Any) -> Path:
    (folder / "hop.yaml").write_text(yaml.safe_dump(HOP), encoding="utf-8")
    spec = {"missions": ["hop.yaml"], "seeds": [0], "params": GAINS, "start": POOR, "trials": 20,
            "sampler_seed": 0, "workers": 2, "limits": {"flight_wall_s": 60}, "profile_name": "hop_tuned"}
    spec.update(fields)
    path = folder / "tune.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


@pytest.mark.parametrize(("fields", "field", "fix"), [
    ({"trails": 3}, "trails", "use only"),
    ({"missions": ["nowhere.yaml"]}, "missions[0]", "give a mission file"),
    ({"params": {"kp": {"path": "controller.gains.kq[0]", "low": 1, "high": 5}}, "start": {}}, "start.kp", "give start"),
    ({"params": {"kp": {"path": "controller.gains.kp[0]", "low": 20, "high": 5}}, "start": {}}, "params.kp.high", "low < high"),
    ({"start": {**POOR, "kp_z": 100.0}}, "start.kp_z", "widen params low/high"),
    ({"params": {"t": {"path": "trajectory.segment_time_s", "low": -2, "high": 3}}, "start": {}}, "params.t", ""),
    ({"sampler": "grid"}, "sampler", "use one of tpe, random"),
    ({"seeds": [0, 0]}, "seeds", "each seed once"),
])
def test_that_a_bad_spec_names_file_field_and_fix(tmp_path: Path, fields: dict[str, Any], field: str, fix: str) -> None:
    # Fixture
    spec = _write_spec(tmp_path, **fields)
    # Test
    with pytest.raises(ConfigError) as caught:
        load_tune_spec(spec)
    # Assert
    assert caught.value.source == str(spec)
    assert caught.value.field == field
    assert fix in caught.value.fix


def test_that_flight_tune_exits_2_on_a_bad_spec_before_anything_flies(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Fixture
    spec = _write_spec(tmp_path, params={"kp": {"path": "controller.gains.kp[7]", "low": 1, "high": 5}}, start={})
    out = tmp_path / "out"
    # Test
    status = main(["tune", str(spec), "--out", str(out)])
    # Assert
    assert status == 2
    err = capsys.readouterr().err
    assert str(spec) in err and "start.kp" in err and "Fix:" in err
    assert not out.exists()


def test_that_a_20_trial_tune_beats_its_poor_start_and_its_profile_flies_the_tuned_gains(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Fixture
    spec = _write_spec(tmp_path)
    out = tmp_path / "out"
    # Test
    status = main(["tune", str(spec), "--out", str(out), "--workers", "2"])
    printed = capsys.readouterr().out
    # Assert: trial 0 is the start, the best is well below it
    assert status == 0, printed
    rows = (out / "trials.csv").read_text(encoding="utf-8").splitlines()
    assert len(rows) == 1 + 20  # the header and one row a trial
    study = open_study(load_tune_spec(spec), out, resume=True)
    trials = finished_trials(study)
    start = trials[0]
    assert start.params == POOR and start.user_attrs["start"] is True
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    best = min(complete, key=lambda t: t.values[0])
    assert best.values[0] < 0.6 * start.values[0], (best.values, start.values)
    assert "Pareto front: tracking error against peak tilt" in printed
    assert (out / "pareto.png").stat().st_size > 0
    # Assert: the written profile flies the best trial's gains
    profile = out / "hop_tuned.yaml"
    run_dir = tmp_path / "fly"
    assert main(["fly", str(tmp_path / "hop.yaml"), "--speed", "max", "--vehicle", str(profile),
                 "--run-dir", str(run_dir)]) == 0
    flown = yaml.safe_load((run_dir / "mission.yaml").read_text(encoding="utf-8"))["vehicle_profile"]["controller"]
    p = best.params
    assert flown["gains"]["kp"] == pytest.approx([p["kp_xy"], p["kp_xy"], p["kp_z"]])
    assert flown["gains"]["kd"] == pytest.approx([p["kd_xy"], p["kd_xy"], p["kd_z"]])


class _StopAfter:
    """SerialExecutor that raises KeyboardInterrupt (as Ctrl-C would) after ``rows`` flights; counts the jobs flown."""

    workers = 1

    def __init__(self, rows: int | None = None) -> None:
        self.rows = rows
        self.flown: list[str] = []

    def run(self, jobs: Iterable[FlightJob]) -> Iterator[dict[str, Any]]:
        for row in SerialExecutor().run(jobs):
            self.flown.append(str(row["key"]))
            yield row
            if self.rows is not None and len(self.flown) >= self.rows:
                raise KeyboardInterrupt

    def close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def test_that_an_interrupted_study_resumes_without_reflying_a_finished_trial(tmp_path: Path) -> None:
    # Fixture: two seeds, so a trial is two flights; Ctrl-C after 3 flights (trial 0 and half of trial 1)
    spec = load_tune_spec(_write_spec(tmp_path, seeds=[0, 1]))
    out = tmp_path / "out"
    first = _StopAfter(rows=3)
    with pytest.raises(KeyboardInterrupt):
        run_tune(spec, out, open_study(spec, out, resume=False), first, trials=2)
    before = finished_trials(open_study(spec, out, resume=True))
    # Test
    second = _StopAfter()
    result = run_tune(spec, out, open_study(spec, out, resume=True), second, trials=2)
    # Assert: trial 0 stays as it was and is not flown again; the cut trial is flown again, as trial 2
    assert [t.number for t in before] == [0]
    assert [t.number for t in result.trials] == [0, 2]
    assert (result.trials[0].params, result.trials[0].values) == (before[0].params, before[0].values)
    assert [k.split("-")[0] for k in first.flown] == ["t0000", "t0000", "t0001"]
    assert [k.split("-")[0] for k in second.flown] == ["t0002", "t0002"]
    interrupted = next(t for t in open_study(spec, out, resume=True).get_trials() if t.user_attrs.get("interrupted"))
    assert interrupted.number == 1
    assert result.trials[1].params == interrupted.params
    assert not (out / "runs" / "t0001").exists()


def test_that_a_fresh_study_refuses_an_existing_one_and_resume_needs_one(tmp_path: Path) -> None:
    # Fixture
    spec = load_tune_spec(_write_spec(tmp_path))
    out = tmp_path / "out"
    # Test / Assert
    with pytest.raises(ConfigError, match="--resume"):
        open_study(spec, out, resume=True)
    open_study(spec, out, resume=False)
    with pytest.raises(ConfigError, match="already holds a study"):
        open_study(spec, out, resume=False)


def test_that_a_resume_refuses_a_spec_that_changed_what_a_trial_flies_but_takes_more_trials(tmp_path: Path) -> None:
    # Fixture: a study begun with the spec as written
    path = _write_spec(tmp_path)
    out = tmp_path / "out"
    open_study(load_tune_spec(path), out, resume=False)
    # Test / Assert: more trials and workers are the same study
    _write_spec(tmp_path, trials=40, workers=1)
    open_study(load_tune_spec(path), out, resume=True)
    # ... another seed is not: its trials would score other flights
    _write_spec(tmp_path, seeds=[0, 1])
    with pytest.raises(ConfigError) as caught:
        open_study(load_tune_spec(path), out, resume=True)
    text = str(caught.value)
    assert text.startswith(f"{path}: ") and "no longer describes the study" in text
    assert "resume with the spec as it was" in text
