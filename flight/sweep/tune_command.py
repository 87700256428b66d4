"""``flight tune SPEC.yaml``: the command's options and what it prints (the CLI side of :mod:`flight.sweep.tune`).

Exit status: 0 the study reached its trials, 1 interrupted (the study stays
resumable: the resume command is printed), 2 bad input (nothing flew).
"""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from flight.errors import ConfigError
from flight.sweep.tune_spec import load_tune_spec

if TYPE_CHECKING:
    from flight.sweep.executors import Executor

__all__ = ["add_tune_parser", "tune_main"]

_FRONTS = {"peak_tilt_deg": "peak tilt deg", "peak_thrust_ratio": "peak thrust"}


def add_tune_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser],
                    formatter: type[argparse.HelpFormatter]) -> argparse.ArgumentParser:
    """Add ``tune`` to the ``flight`` subcommands."""
    p = sub.add_parser("tune", help="tune controller gains (or any numeric mission field) with Optuna",
                       description="Optuna over a tune spec's parameters; every trial flies each (mission x seed) "
                                   "in lockstep against the bundled emulator. Writes study.journal, trials.csv, "
                                   "pareto.png and a tuned vehicle profile to --out.",
                       formatter_class=formatter)
    p.add_argument("spec", type=Path, help="tune spec YAML file (see missions/tuning/)")
    p.add_argument("--trials", type=int, default=None, metavar="N", help="finished trials to reach (default: the spec's)")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="flights at once (default: the spec's, else the cores)")
    p.add_argument("--ray", metavar="ADDRESS", default=None, help="fly on a Ray cluster (ray://HOST:PORT or auto)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="output folder (default: logs/tune/<spec name>)")
    p.add_argument("--resume", action="store_true", help="continue the study in --out (never re-flies a finished trial)")
    return p


def _executor(workers: int | None, ray: str | None) -> Executor:
    """``--ray``: a Ray cluster (``workers`` None: the cluster's CPUs); else the local pool, or in process for 1."""
    from flight.sweep.executors import LocalPool, SerialExecutor

    if ray is not None:
        from flight.sweep.ray_executor import RayExecutor  # ray loads only when asked for

        return RayExecutor(ray, workers)
    workers = workers or os.cpu_count() or 1
    return SerialExecutor() if workers == 1 else LocalPool(workers)


def tune_main(args: argparse.Namespace) -> int:
    """Run ``flight tune``; raises :class:`ConfigError` for bad input before anything flies."""
    try:  # optuna is the `sweep` extra: every other command runs without it
        import optuna  # noqa: F401
    except ImportError:
        raise ConfigError("flight tune", "optuna", "Optuna is not installed", 'pip install ".[sweep]"') from None
    from flight.sweep.tune import finished_trials, open_study, pareto_front, run_tune
    from flight.sweep.tune_output import (
        format_best,
        format_pareto,
        write_pareto_png,
        write_profile,
        write_trials_csv,
    )

    spec = load_tune_spec(args.spec)
    trials = spec.trials if args.trials is None else args.trials
    workers = spec.workers if args.workers is None else args.workers
    for option, value in (("--trials", trials), ("--workers", workers)):
        if value is not None and value < 1:
            raise ConfigError(option, option[2:], f"needs at least 1, got {value}", f"give e.g. {option} 2")
    out = args.out or Path("logs") / "tune" / args.spec.stem
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "out", f"{out} is a file, not a folder", "give a folder")
    study = open_study(spec, out, resume=args.resume)
    command = shlex.join(["flight", "tune", str(args.spec), "--out", str(out), "--trials", str(trials)]
                         + (["--ray", args.ray] if args.ray else []))

    def progress(done: int, target: int, best: object, eta_s: float) -> None:
        from optuna.trial import FrozenTrial

        shown = f"{1000 * float(best.values[0]):.3f} mm (trial {best.number})" if isinstance(best, FrozenTrial) else "none yet"
        print(f"trial {done}/{target}  best {shown}  ETA {_clock(eta_s)}", file=sys.stderr, flush=True)

    def terminate(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    # Ctrl-C even when started with SIGINT ignored (a background job, nohup), as `flight sweep`.
    previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, terminate),
                signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler)}
    try:
        with _executor(workers, args.ray) as executor:
            result = run_tune(spec, out, study, executor, trials=trials, progress=progress)
    except KeyboardInterrupt:
        write_trials_csv(out / "trials.csv", spec, finished_trials(study))
        print(f"flight tune: interrupted after {len(finished_trials(study))} finished trials; the study is kept in {out}",
              file=sys.stderr)
        print(f"resume with: {command} --resume", file=sys.stderr)
        return 1
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    trials_done = result.trials
    write_trials_csv(out / "trials.csv", spec, trials_done)
    start = next((t for t in trials_done if t.user_attrs.get("start")), None)
    print(f"{len(trials_done)} trials ({result.flown} flown now), "
          f"{sum(1 for t in trials_done if t.state.name == 'FAIL')} failed")
    print(format_best(spec, result.best, start), end="")
    if result.best is None:
        return 1
    fronts = {attr: pareto_front(trials_done, attr) for attr in _FRONTS}
    for attr, front in fronts.items():
        print(format_pareto(trials_done, front, attr, _FRONTS[attr]), end="")
    write_pareto_png(out / "pareto.png", trials_done, fronts)
    profile = out / f"{spec.profile_name}.yaml"
    write_profile(profile, spec, result.best, command, len(trials_done))
    own = [m.name for m in spec.missions if _names_own_controller(m)]
    print(f"wrote {out / 'trials.csv'}, {out / 'pareto.png'} and {profile}")
    print(f"fly it: flight fly MISSION --vehicle {profile}  (missions with `controller: vehicle`)")
    if own:
        print(f"note: {', '.join(own)} name their own controller: --vehicle does not change their gains")
    return 0


def _names_own_controller(mission: Path) -> bool:
    """Whether the mission file names its own controller (the profile's then does not reach it)."""
    import yaml

    doc = yaml.safe_load(mission.read_text(encoding="utf-8"))
    return isinstance(doc, dict) and doc.get("controller") != "vehicle"


def _clock(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
