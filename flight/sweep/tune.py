"""``flight tune``: Optuna over a controller's gains (or any numeric mission field).

The driver owns the study: its storage is a journal file in the output folder
(``study.journal``), which is what makes a study resumable and lets the
executor's workers stay stateless (they only fly :class:`FlightJob` s).  Trials
run in waves: each wave asks enough trials to give every worker a flight (one
trial of 30 flights keeps 2 workers busy; with one flight a trial, a wave is
``workers`` trials at once), flies their (mission x seed) flights through the
executor, and tells each trial when its last flight is in; the next wave is
asked once all are told, so the study does not depend on which flight ends first.

Objective: the mean of ``pos_avg_m`` (the mean of the three Table I averages)
over the trial's flights, in metres.  A trial with any failsafe, timeout,
error or invalid flight is told ``FAIL`` rather than a penalty value: a failed
flight's error is not comparable with a flown one's, and a made-up number
would rank among real ones and bend the Pareto front; the bounded search
ranges keep such trials rare, and each keeps its reason (``reason``).

A trial still flying when the driver stops (Ctrl-C, SIGTERM, a lost driver)
is marked ``FAIL`` with ``interrupted`` set, and its parameters are queued
again, so ``--resume`` flies it first under a new number; finished trials are
never flown again.  ``trials`` counts finished trials (not interrupted ones).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import shutil
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.storages.journal import JournalFileBackend
from optuna.trial import FrozenTrial, Trial, TrialState

from flight.errors import ConfigError
from flight.sweep.executors import Executor
from flight.sweep.job import FlightJob, apply_overrides
from flight.sweep.tune_spec import TuneSpec

__all__ = ["STUDY_FILE", "TrialScore", "TuneResult", "finished_trials", "open_study", "pareto_front", "run_tune",
           "score_rows"]

log = logging.getLogger(__name__)

STUDY_FILE = "study.journal"
STUDY_NAME = "tune"
_INTERRUPTED = "interrupted"


@dataclass(frozen=True, slots=True)
class TrialScore:
    """What one trial's flights add up to: the objective (m) or why it failed, and what the trial records."""

    objective_m: float | None
    reason: str
    attrs: Mapping[str, Any]


def score_rows(rows: Sequence[Mapping[str, Any]]) -> TrialScore:
    """Score a trial's result rows; the rows' order does not matter (they are sorted by key first)."""
    rows = sorted(rows, key=lambda r: str(r["key"]))
    bad = [r for r in rows if r["status"] != "completed"]
    per_mission: dict[str, dict[str, float]] = {}
    for name in sorted({str(r["mission"]) for r in rows}):
        mine = [r for r in rows if r["mission"] == name and r["status"] == "completed"]
        if mine:
            per_mission[name] = {k: float(np.mean([r[k] for r in mine]))
                                 for k in ("pos_avg_m", "pos_avg_x_m", "pos_avg_y_m", "pos_avg_z_m")}
    done = [r for r in rows if r["status"] == "completed"]
    attrs: dict[str, Any] = {
        "missions": per_mission,
        "peak_tilt_deg": max((float(r["peak_tilt_deg"]) for r in done), default=math.nan),
        "peak_thrust_ratio": max((float(r["peak_thrust_ratio"]) for r in done), default=math.nan),
        "flights": len(rows),
        "wall_time_s": float(sum(float(r["wall_time_s"] or 0.0) for r in rows)),
    }
    if bad:
        reason = f"{bad[0]['key']}: {bad[0]['status']}: {bad[0]['reason']}"
        if len(bad) > 1:
            reason += f" (and {len(bad) - 1} more)"
        attrs["reason"] = reason
        return TrialScore(None, reason, attrs)
    return TrialScore(float(np.mean([r["pos_avg_m"] for r in rows])), "", attrs)


def _sampler(spec: TuneSpec) -> optuna.samplers.BaseSampler:
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=spec.sampler_seed)
    return optuna.samplers.TPESampler(seed=spec.sampler_seed)


_FINGERPRINT = "spec_fingerprint"


def spec_fingerprint(spec: TuneSpec) -> str:
    """The SHA-256 of what a trial's score depends on: the missions (as read), seeds, fixed values,
    params, start, sampler and its seed, vehicle and fly options. Not trials, workers, limits or
    keep_runs: a study resumed with more trials, or on more workers, is the same study."""
    what = {
        "missions": [str(m) for m in spec.missions], "documents": list(spec.documents), "seeds": list(spec.seeds),
        "fixed": dict(spec.fixed), "params": [repr(p) for p in spec.params], "start": dict(spec.start),
        "sampler": [spec.sampler, spec.sampler_seed], "vehicle": spec.vehicle, "fly": repr(spec.fly),
    }
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode("utf-8")).hexdigest()


def open_study(spec: TuneSpec, out_dir: Path, *, resume: bool) -> optuna.Study:
    """Create the study in ``out_dir`` (trial 0 queued at the spec's ``start``), or load it with ``resume``.

    Raises :class:`ConfigError` for a fresh study over an existing one, or a
    resume without one, or a resume with a spec whose trials would score other flights than the
    study's (:func:`spec_fingerprint`).  On resume, trials a stopped driver left running are
    marked interrupted and queued again.
    """
    journal = out_dir / STUDY_FILE
    if journal.exists() and not resume:
        raise ConfigError("--out", "out", f"{out_dir} already holds a study", "add --resume to continue it, or give another --out")
    if resume and not journal.exists():
        raise ConfigError("--resume", "resume", f"{out_dir} holds no study ({STUDY_FILE})", "drop --resume, or give the --out of the study")
    out_dir.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = optuna.storages.JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.create_study(study_name=STUDY_NAME, storage=storage, sampler=_sampler(spec),
                                direction="minimize", load_if_exists=resume)
    if not resume:
        study.set_user_attr("spec", str(spec.source))
        study.set_user_attr(_FINGERPRINT, spec_fingerprint(spec))
        study.enqueue_trial(dict(spec.start), user_attrs={"start": True})
        return study
    made_with = study.user_attrs.get(_FINGERPRINT)
    if made_with is not None and made_with != spec_fingerprint(spec):
        raise ConfigError(str(spec.source), "", f"it no longer describes the study in {out_dir}: its missions, seeds, "
                          "fixed values, params, start, sampler, vehicle or fly section changed since the study began "
                          f"(from {study.user_attrs.get('spec', '?')}), so old and new trials would score different flights",
                          "resume with the spec as it was (only trials, workers, limits and keep_runs may change), "
                          "or give another --out")
    names = {p.name for p in spec.params}
    for t in study.get_trials(deepcopy=False):
        if set(t.params) - names:
            raise ConfigError("--resume", "resume", f"the study in {out_dir} tunes {sorted(t.params)}, the spec {sorted(names)}",
                              "resume with the spec the study was made with, or give another --out")
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        _interrupt(study, t, dict(t.params), dict(t.user_attrs))
    return study


def _interrupt(study: optuna.Study, trial: Trial | FrozenTrial, params: Mapping[str, Any], attrs: Mapping[str, Any]) -> None:
    # A trial left RUNNING by a stopped driver has no Trial object here: its
    # user attribute goes through the storage (Optuna has no public call for it).
    study._storage.set_trial_user_attr(trial._trial_id, _INTERRUPTED, True)
    study.tell(trial.number, state=TrialState.FAIL)
    if len(params) > 0:
        study.enqueue_trial(dict(params), user_attrs={k: v for k, v in attrs.items() if k == "start"}, skip_if_exists=False)


def finished_trials(study: optuna.Study) -> list[FrozenTrial]:
    """Trials that flew to the end (complete or failed), not interrupted ones, by number."""
    return [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL))
            if not t.user_attrs.get(_INTERRUPTED)]


@dataclass(slots=True)
class _Pending:
    trial: Trial
    expected: int
    rows: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class TuneResult:
    """The study after a run: its finished trials and the best one (``None`` when none completed)."""

    study: optuna.Study
    trials: list[FrozenTrial]
    best: FrozenTrial | None
    flown: int


Progress = Callable[[int, int, "FrozenTrial | None", float], None]
"""Called after each told trial: (finished, target, best so far, ETA in s)."""


def run_tune(spec: TuneSpec, out_dir: Path, study: optuna.Study, executor: Executor, *, trials: int,
             progress: Progress | None = None) -> TuneResult:
    """Fly trials through ``executor`` until the study has ``trials`` finished trials.

    ``KeyboardInterrupt`` (after the executor has stopped its workers) marks
    the trials in flight interrupted and queues them again, then propagates.
    """
    pending: dict[int, _Pending] = {}
    start_done = len(finished_trials(study))
    to_ask = max(trials - start_done, 0)
    per_trial = len(spec.missions) * len(spec.seeds)
    wave_size = max(1, -(-executor.workers // per_trial))  # enough trials to give every worker a flight
    runs = out_dir / "runs"
    started = time.perf_counter()
    told = 0

    def ask() -> Iterator[FlightJob]:
        trial = study.ask()
        values: dict[str, float] = {}
        for p in spec.params:
            values[p.name] = (float(trial.suggest_int(p.name, int(p.low), int(p.high), log=p.log)) if p.integer
                              else trial.suggest_float(p.name, p.low, p.high, log=p.log))
        overrides = spec.overrides(values)
        pending[trial.number] = _Pending(trial, per_trial)
        for mission, doc in zip(spec.missions, spec.documents):
            for seed in spec.seeds:
                key = f"t{trial.number:04d}-{mission.stem}-s{seed}"
                yield FlightJob(key=key, mission=_flight_doc(doc, overrides, seed, mission), source=str(mission),
                                run_dir=str(runs / f"t{trial.number:04d}" / f"{mission.stem}-s{seed}"),
                                wall_limit_s=spec.flight_wall_s, params={"trial": trial.number, **values},
                                fly=spec.fly)

    try:
        while told < to_ask:
            # A wave: the trials asked together, all told before the next ask.  The
            # sampler so sees the same history whatever order the flights end in
            # (the study is reproducible from its sampler seed), and any executor
            # works, one that takes all its jobs at once included.  Its cost: at the
            # end of a wave a worker may wait for the last flight.
            wave = [job for _ in range(min(wave_size, to_ask - told)) for job in ask()]
            for row in executor.run(wave):
                number = int(row["param.trial"])
                entry = pending[number]
                entry.rows.append(row)
                if len(entry.rows) < entry.expected:
                    continue
                del pending[number]
                _tell(study, entry, spec, runs)
                told += 1
                if progress is not None:
                    elapsed = time.perf_counter() - started
                    progress(start_done + told, trials, _best(study), elapsed / told * (to_ask - told))
    except BaseException:
        for number, entry in sorted(pending.items()):
            _interrupt(study, entry.trial, dict(entry.trial.params), dict(entry.trial.user_attrs))
            if not spec.keep_runs:
                shutil.rmtree(runs / f"t{number:04d}", ignore_errors=True)
        raise
    done = finished_trials(study)
    return TuneResult(study, done, _best(study), told)


def _flight_doc(doc: Mapping[str, Any], overrides: Mapping[str, Any], seed: int, mission: Path) -> dict[str, Any]:
    return apply_overrides(doc, {**overrides, "emulator.seed": seed}, mission)


def _tell(study: optuna.Study, entry: _Pending, spec: TuneSpec, runs: Path) -> None:
    score = score_rows(entry.rows)
    for key, value in score.attrs.items():
        entry.trial.set_user_attr(key, value)
    if score.objective_m is None:
        study.tell(entry.trial, state=TrialState.FAIL)
    else:
        study.tell(entry.trial, score.objective_m)
    if not spec.keep_runs:
        shutil.rmtree(runs / f"t{entry.trial.number:04d}", ignore_errors=True)


def _best(study: optuna.Study) -> FrozenTrial | None:
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return min(complete, key=lambda t: (float(t.values[0]), t.number)) if complete else None


def pareto_front(trials: Sequence[FrozenTrial], attr: str) -> list[FrozenTrial]:
    """The completed trials no other completed trial beats on both the objective and ``attr`` (lower is better)."""
    points = [(t, float(t.values[0]), float(t.user_attrs[attr])) for t in trials
              if t.state == TrialState.COMPLETE and math.isfinite(float(t.user_attrs.get(attr, math.nan)))]
    front = [t for t, e, a in points
             if not any((e2 <= e and a2 <= a) and (e2 < e or a2 < a) for _, e2, a2 in points)]
    return sorted(front, key=lambda t: (float(t.values[0]), t.number))
