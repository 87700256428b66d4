"""The ``flight sweep`` command line: its options, and the run that prints.

Exit status: 0 every flight completed, 1 some failed (failsafe, timeout,
error, invalid) or the sweep was interrupted, 2 bad input (nothing flew).
"""

from __future__ import annotations

import argparse
import importlib
import shlex
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

from flight.errors import ConfigError
from flight.sweep.executors import Executor, LocalPool, usable_cores
from flight.sweep.spec import load_spec
from flight.sweep.sweep import run_sweep

__all__ = ["add_sweep_parser", "sweep_main"]


def add_sweep_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser],
                     formatter: type[argparse.HelpFormatter]) -> argparse.ArgumentParser:
    """Add ``sweep`` to the ``flight`` subcommands."""
    p = sub.add_parser(
        "sweep", help="fly a grid or random design of lockstep flights in parallel",
        description="Fly a SPEC.yaml's design (missions x vehicles x controllers x overrides x seeds) in lockstep "
                    "against the bundled emulator, on a local process pool or a Ray cluster. Writes results.csv, "
                    "results.parquet, summary.txt, plots/ and runs/<key>/ to the output folder.",
        formatter_class=formatter)
    p.add_argument("spec", type=Path, help="sweep spec YAML file (see missions/sweeps/)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="flights at once (default: the cores this process may use)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: logs/sweeps/<name>-<stamp>)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="DIR",
                   help="finish an interrupted sweep in DIR (or in --out): flies only what results.csv lacks")
    p.add_argument("--viewer", action="store_true", help="also show the figures in a Rerun viewer")
    p.add_argument("--ray", metavar="ADDRESS", default=None, help="fly on a Ray cluster (ray://HOST:PORT or auto)")
    return p


def _ray_executor_class() -> type[Executor]:
    try:  # ray loads only when asked for
        module = importlib.import_module("flight.sweep.ray_executor")
    except ImportError as exc:
        raise ConfigError("--ray", "", f"the Ray executor cannot load ({exc})",
                          'install the cluster extra: pip install ".[cluster]"') from exc
    cls: type[Executor] = module.RayExecutor
    return cls


def _executor_factory(workers: int | None, ray: str | None) -> Executor:
    if ray is not None:
        make: Any = _ray_executor_class()  # RayExecutor(address, workers)
        return make(ray, workers)  # type: ignore[no-any-return]
    return LocalPool(workers)


def sweep_main(args: argparse.Namespace) -> int:
    """Run ``flight sweep``; raises :class:`ConfigError` for bad input before anything flies."""
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", "workers", f"needs at least one worker, got {args.workers}", "give --workers 1 or more")
    spec = load_spec(args.spec)
    resume = args.resume is not None
    if isinstance(args.resume, str):
        if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
            raise ConfigError("--resume", "resume", f"names {args.resume} and --out names {args.out}", "give the folder once")
        out = Path(args.resume)
    elif resume:
        if args.out is None:
            raise ConfigError("--resume", "resume", "which sweep to resume is not said", "give --resume DIR (or --out DIR --resume)")
        out = Path(args.out)
    else:
        out = args.out or Path("logs") / "sweeps" / f"{spec.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "out", f"{out} is a file, not a folder", "give a folder")
    workers = args.workers if args.workers is not None else len(usable_cores())
    if args.ray is not None:
        _ray_executor_class()  # a missing extra fails before the folder is made
    where = f"Ray cluster {args.ray}" if args.ray is not None else f"{workers} local worker{'s' * (workers != 1)}"
    print(f"sweep {spec.name}: {spec.flights} flights on {where}, into {out}", file=sys.stderr)

    def terminate(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    # Ctrl-C even when started with SIGINT ignored (a background job, nohup): Python then installs
    # no KeyboardInterrupt handler of its own.
    previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, terminate),
                signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler)}
    try:
        outcome = run_sweep(spec, out, lambda: _executor_factory(args.workers if args.ray else workers, args.ray), resume=resume, viewer=args.viewer)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    print(outcome.summary, end="")
    if outcome.interrupted:
        again = ["flight", "sweep", str(args.spec), "--resume", str(out)]
        if args.workers is not None:
            again += ["--workers", str(args.workers)]
        print(f"sweep interrupted: {outcome.flown} flew this time, {outcome.total} of {spec.flights} are in "
              f"{out / 'results.csv'}; resume with: {shlex.join(again)}", file=sys.stderr)
        return 1
    print(f"sweep {spec.name}: {outcome.total} flights, {outcome.failed} failed; {out / 'summary.txt'}", file=sys.stderr)
    return 1 if outcome.failed else 0
