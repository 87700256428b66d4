"""Does the emulator predict the firmware? The same missions and gains on both, side by side.

For each firmware in ``../shared/firmware`` (PX4 SITL SIH, ArduCopter SITL) and its emulator
flavour (``sim-vehicle --autopilot px4 --vehicle px4_sih`` / ``ardupilot`` ``arducopter_sitl``,
with its firmware model, ``sim_vehicle/firmware_models.py``):

* **missions**: every seed mission at its own speed and ``--faster`` times faster, with the
  autopilot's estimate as pose: Table I (average position error) and Table II (average velocity
  error) per axis, the firmware's from one flight from a fresh start, the emulator's the mean over
  ``--seeds`` seeds, and the ratio emulator / firmware of each. A mission flown for less than 15 s
  is flown ``--short-flights`` times on the firmware, each from a fresh start (on PX4 each a
  further 20 s of simulated time after it: SIH's noise is the same from every start), and on
  ``--short-flights`` times as many seeds on the emulator;
* **steps**: ``missions/identification/roll_step.yaml`` (on the autopilot's estimate) and
  ``climb_step.yaml`` (mocap in the loop: the firmware's ground truth through ``sim-mocap-bridge``,
  so that PX4's estimator wander does not blur the response): rise time and overshoot on both, and
  a plot of both responses (``OUT/steps_FIRMWARE.png``).

``--record`` adds the firmware's step responses to ``tests/e2e/fidelity_firmware.json`` (each
figure the mean of the last five runs), which ``tests/e2e/test_fidelity.py`` pins the emulator to.

    python -m benchmarks.fidelity                      # both firmware, everything (about 20 min)
    python -m benchmarks.fidelity --only steps --record
    python -m benchmarks.fidelity --firmware px4 --only missions --seeds 3
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flight.flightplan import make_flight_plan
from flight.identification import delay_and_lag_of_samples, step_of_samples
from flight.mission import load_mission
from flight.offboard.result import SAMPLE_COLUMNS
from flight.runlog import read_samples
from tests.firmware.firmware import (
    FIRMWARE,
    Firmware,
    find_firmware_dir,
    fly,
    mocap_bridge,
    start_firmware,
)

SEED_MISSIONS = ("hover", "go2waypoint", "trajectory1", "trajectory2", "trajectory3_helix_slow", "trajectory4_zigzag_quintic")
STEPS = {"roll_step": "estimate", "climb_step": "mocap"}
"""Each step and the pose it is flown on: the roll against the autopilot's own attitude estimate
(what its attitude loop holds, accurate on both firmware), the climb with mocap in the loop (PX4's
GNSS-aided height wanders by 7 cm, which blurs a 0.5 m step)."""
RECORD = REPO / "tests" / "e2e" / "fidelity_firmware.json"
INSTANCES = {"px4": 7, "ardupilot": 7}


def faster(raw: dict[str, Any], factor: float) -> dict[str, Any]:
    """The mission flown ``factor`` times faster: its trajectory's times divided, or speed multiplied."""
    out = dict(raw)
    trajectory = dict(out.get("trajectory") or {})
    if "segment_time_s" in trajectory:
        trajectory["segment_time_s"] = trajectory["segment_time_s"] / factor
    elif "segment_times_s" in trajectory:
        trajectory["segment_times_s"] = [t / factor for t in trajectory["segment_times_s"]]
    else:
        trajectory["speed_m_s"] = trajectory.get("speed_m_s", 0.5) * factor
    out["trajectory"] = trajectory
    return out


def variant(name: str, factor: float, seed: int, folder: Path) -> Path:
    """A mission file: ``missions/NAME.yaml`` at ``factor`` of its speed with emulator seed ``seed``."""
    source = REPO / "missions" / (f"{name}.yaml" if name in SEED_MISSIONS else f"identification/{name}.yaml")
    raw = yaml.safe_load(source.read_text(encoding="utf-8"))
    raw = faster(raw, factor) if factor != 1.0 else raw
    raw["name"] = name
    emulator = dict(raw.get("emulator") or {})
    emulator["seed"] = seed
    # Both firmware simulators rest their vehicle at their origin; the emulator would rest it under
    # the first waypoint. A mission starting elsewhere (the helix, at x = 1 m) then took off straight
    # up on the emulator but climbed and flew level to its start on the firmware, a take-off 2 s
    # longer: the emulator starts where the firmware does.
    emulator["start_m"] = [0.0, 0.0, 0.0]
    raw["emulator"] = emulator
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}-x{factor:g}-s{seed}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    load_mission(path)  # refuse a variant the stack would refuse, before anything flies
    return path


def _fly_emulator(firmware: Firmware, mission: Path, run_dir: Path, pose: str) -> dict[str, Any] | None:
    shutil.rmtree(run_dir, ignore_errors=True)  # never read an earlier run's files
    args = [sys.executable, "-m", "flight", "fly", str(mission), "--vehicle", firmware.vehicle, "--autopilot",
            firmware.name, "--speed", "max", "--run-dir", str(run_dir)]
    if pose == "estimate":
        args += ["--pose-source", "autopilot"]
    subprocess.run(args, cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   timeout=600, check=False)
    return _summary(run_dir)


def _summary(run_dir: Path) -> dict[str, Any] | None:
    try:
        loaded: dict[str, Any] = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return loaded if loaded.get("outcome") == "COMPLETED" else None


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _fly_firmware(firmware_dir: Path, firmware: Firmware, mission: Path, run_dir: Path, pose: str,
                  settle_s: float = 0.0) -> dict[str, Any] | None:
    """One flight from a fresh firmware start, ``settle_s`` of simulated time after it; None if it did not complete."""
    shutil.rmtree(run_dir, ignore_errors=True)
    running = start_firmware(firmware_dir, firmware, INSTANCES[firmware.name])
    try:
        if settle_s > 0.0:
            wall_s = settle_s / firmware.speed
            print(f"{firmware.name:9s} {run_dir.name}: flying {settle_s:g} s of simulated time after the start "
                  f"({wall_s:g} s at {firmware.speed:g}x)", flush=True)
            time.sleep(wall_s)
        timeout = 400.0
        if pose == "estimate":
            fly(running, mission, run_dir, timeout_s=timeout, extra_args=["--pose-source", "autopilot"])
        else:
            port = _free_udp_port()
            run_dir.parent.mkdir(parents=True, exist_ok=True)
            with mocap_bridge(running, load_mission(mission), port, run_dir.parent / f"{run_dir.name}.bridge.log",
                              timeout_s=timeout):
                fly(running, mission, run_dir, timeout_s=timeout, extra_args=["--pose-source", f"mocap:udpin:127.0.0.1:{port}"])
    finally:
        running.stop()
    return _summary(run_dir)


def _errors(summary: dict[str, Any]) -> tuple[list[float], list[float]]:
    return ([100.0 * v for v in summary["position_error"]["average"]],
            [100.0 * v for v in summary["velocity_error"]["average"]])


def _triple(values: Sequence[float], digits: int = 2) -> str:
    return " / ".join(f"{v:.{digits}f}" for v in values)


SHORT_S = 15.0
"""A mission flown for less than this (trajectory and hold) is flown several times on the firmware."""


STAGGER_S = 20.0
"""Simulated time between the starts of the firmware flights of a short mission and their take-offs,
one more for each flight: five times EKF2's position-error correlation time."""


def firmware_flights(mission: Path, short_flights: int) -> int:
    """How many fresh-start firmware flights a row's firmware figure is the mean of.

    A short mission's average error is one or two samples of the estimate's wander (PX4's EKF2:
    correlation 3-4 s): go2waypoint's 5 s on PX4 SIH read 4.9 / 1.7 cm in x / y in one run and
    2.9 / 4.7 cm in the next. So a mission flown for less than ``SHORT_S`` is flown
    ``short_flights`` times, the others once.
    """
    loaded = load_mission(mission)
    flown_s = make_flight_plan(loaded).trajectory.duration_s + loaded.hold_s
    return short_flights if flown_s < SHORT_S else 1


def firmware_settle_times(mission: Path, short_flights: int, firmware: Firmware) -> list[float]:
    """Simulated time from each firmware flight's fresh start to its flight, s.

    PX4 SIH draws its sensor noise from an unseeded ``rand()``, so every fresh start sees the same
    noise: three go2waypoint flights from fresh starts read 3.3 / 4.1, 3.2 / 4.1 and 3.4 / 4.1 cm
    in x / y. Its flight ``i`` therefore waits ``i * STAGGER_S`` and meets another stretch of it
    (four such flights: 3.6 / 2.6, 3.5 / 3.0, 3.6 / 4.7, 2.8 / 3.2 cm). ArduCopter SITL's clock
    starts with its first client, so waiting would change nothing; its flights do not wait.
    """
    step = STAGGER_S if firmware.name == "px4" else 0.0
    return [i * step for i in range(firmware_flights(mission, short_flights))]


def emulator_seeds(mission: Path, seeds: int, short_flights: int) -> int:
    """How many seeds a row's emulator figure is the mean of: ``short_flights`` times ``seeds`` for
    a short mission, whose figure is as few samples of the estimate's wander as the firmware's."""
    return seeds * firmware_flights(mission, short_flights)


def missions(firmware_dir: Path, firmware: Firmware, out: Path, seeds: int, factors: Sequence[float],
             short_flights: int = 3) -> list[dict[str, Any]]:
    """Table I/II of every seed mission at each speed factor, on the firmware and its flavour."""
    rows: list[dict[str, Any]] = []
    plan = [(name, factor) for factor in factors for name in SEED_MISSIONS]
    emulated: dict[tuple[str, float], list[dict[str, Any] | None]] = {}
    with ThreadPoolExecutor(max_workers=2) as pool:
        for name, factor in plan:
            count = emulator_seeds(variant(name, factor, 0, out / "missions"), seeds, short_flights)
            paths = [variant(name, factor, seed, out / "missions") for seed in range(count)]
            emulated[(name, factor)] = list(pool.map(
                lambda p: _fly_emulator(firmware, p, out / "emulator" / firmware.name / p.stem, "estimate"), paths))
    for name, factor in plan:
        path = variant(name, factor, 0, out / "missions")
        settle = firmware_settle_times(path, short_flights, firmware)
        real = [s for s in (_fly_firmware(firmware_dir, firmware, path,
                                          out / "firmware" / firmware.name / f"{path.stem}-f{i}", "estimate", wait)
                            for i, wait in enumerate(settle)) if s is not None]
        ok = [s for s in emulated[(name, factor)] if s is not None]
        row: dict[str, Any] = {"firmware": firmware.name, "mission": name, "speed": factor,
                               "emulator_flights": f"{len(ok)}/{len(emulated[(name, factor)])}",
                               "firmware_flights": f"{len(real)}/{len(settle)}"}
        if real and ok:
            pos_f = list(np.mean([_errors(s)[0] for s in real], axis=0))
            vel_f = list(np.mean([_errors(s)[1] for s in real], axis=0))
            pos_e = list(np.mean([_errors(s)[0] for s in ok], axis=0))
            vel_e = list(np.mean([_errors(s)[1] for s in ok], axis=0))
            row.update(position_firmware=pos_f, position_emulator=pos_e, velocity_firmware=vel_f, velocity_emulator=vel_e,
                       position_ratio=[e / f for e, f in zip(pos_e, pos_f, strict=True)],
                       velocity_ratio=[e / f for e, f in zip(vel_e, vel_f, strict=True)])
        else:
            row["failed"] = "firmware" if not real else "emulator"
        rows.append(row)
        _print_mission(row)
    return rows


def _print_mission(row: dict[str, Any]) -> None:
    head = f"{row['firmware']:9s} {row['mission']:27s} x{row['speed']:<4g}"
    if "failed" in row:
        print(f"{head} the {row['failed']} flight did not complete", flush=True)
        return
    print(f"{head} position cm: firmware {_triple(row['position_firmware'])}  emulator {_triple(row['position_emulator'])}"
          f"  ratio {_triple(row['position_ratio'])} | velocity cm/s: firmware {_triple(row['velocity_firmware'], 1)}"
          f"  emulator {_triple(row['velocity_emulator'], 1)}  ratio {_triple(row['velocity_ratio'])}", flush=True)


def markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The README's table: per firmware, mission and speed, Table I and II on both and their ratios."""
    lines = [("| firmware | mission | speed | position, firmware cm | emulator cm | ratio | velocity, firmware cm/s "
              "| emulator cm/s | ratio |"), "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    names = {"px4": "PX4 SIH", "ardupilot": "ArduCopter SITL"}
    for r in rows:
        head = f"| {names.get(r['firmware'], r['firmware'])} | {r['mission']} | x{r['speed']:g} |"
        if "failed" in r:
            lines.append(f"{head} the {r['failed']} flight did not complete | | | | | |")
            continue
        lines.append(f"{head} {_triple(r['position_firmware'], 1)} | {_triple(r['position_emulator'], 1)} | "
                     f"{_triple(r['position_ratio'])} | {_triple(r['velocity_firmware'], 1)} | "
                     f"{_triple(r['velocity_emulator'], 1)} | {_triple(r['velocity_ratio'])} |")
    return "\n".join(lines) + "\n"


def measure_step(run_dir: Path, mission: Path) -> tuple[dict[str, float], np.ndarray]:
    """The step of ``mission``'s excitation in ``run_dir`` (:class:`flight.identification.StepResponse`'s
    figures, and for a roll step the whole response's delay and lag, :class:`flight.identification.LoopFit`),
    and the rows ``(t, asked, response)`` around it."""
    spec = load_mission(mission).excitation
    assert spec is not None
    samples = read_samples(run_dir / "samples.csv")
    response = step_of_samples(samples, SAMPLE_COLUMNS, spec.kind, spec.start_s, spec.amplitude, spec.duration_s)
    figures = response.as_dict()
    if spec.kind == "roll_step":
        figures |= delay_and_lag_of_samples(samples, SAMPLE_COLUMNS, spec.start_s, spec.end_s).as_dict()
    col = {n: i for i, n in enumerate(SAMPLE_COLUMNS)}
    t = samples[:, col["mission_t_s"]]
    near = (t >= spec.start_s - 0.5) & (t <= spec.end_s + 1.0)
    asked, got = ("roll_cmd_rad", "roll_rad") if spec.kind == "roll_step" else ("z_des_m", "z_m")
    return figures, np.column_stack([t[near] - spec.start_s, samples[near, col[asked]], samples[near, col[got]]])


def steps(firmware_dir: Path, firmware: Firmware, out: Path) -> dict[str, Any]:
    """Roll and climb steps, mocap in the loop, on the firmware and its flavour."""
    result: dict[str, Any] = {}
    traces: dict[str, dict[str, np.ndarray]] = {}
    for name, pose in STEPS.items():
        path = variant(name, 1.0, 0, out / "missions")
        emu_dir = out / "emulator" / firmware.name / f"{name}-{pose}"
        fw_dir = out / "firmware" / firmware.name / f"{name}-{pose}"
        flown = {"emulator": _fly_emulator(firmware, path, emu_dir, pose),
                 "firmware": _fly_firmware(firmware_dir, firmware, path, fw_dir, pose)}
        failed = [side for side, summary in flown.items() if summary is None]
        if failed:
            print(f"{firmware.name:9s} {name}: the {' and '.join(failed)} flight did not complete; not measured", flush=True)
            continue
        try:
            emu, emu_trace = measure_step(emu_dir, path)
            real, real_trace = measure_step(fw_dir, path)
        except (ValueError, OSError) as exc:  # a flight that failed has no step to measure
            print(f"{firmware.name:9s} {name}: cannot measure ({exc})", flush=True)
            continue
        traces[name] = {"firmware": real_trace, "emulator": emu_trace}
        result[name] = {"firmware": real, "emulator": emu}
        line = (f"{firmware.name:9s} {name:11s} rise time s: firmware {real['rise_time_s']:.3f} emulator "
                f"{emu['rise_time_s']:.3f} (x{emu['rise_time_s'] / max(real['rise_time_s'], 1e-9):.2f}); overshoot %: "
                f"firmware {100 * real['overshoot']:.1f} emulator {100 * emu['overshoot']:.1f}; delay s: firmware "
                f"{real['delay_s']:.3f} emulator {emu['delay_s']:.3f}")
        if "response_delay_s" in real:
            line += (f"; whole response, delay + lag s: firmware {real['response_delay_s']:.3f} + "
                     f"{real['response_lag_s']:.3f}, emulator {emu['response_delay_s']:.3f} + {emu['response_lag_s']:.3f}")
        print(line, flush=True)
    _plot_steps(firmware, traces, out / f"steps_{firmware.name}.png")
    return result


def _plot_steps(firmware: Firmware, traces: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(no plot: pip install '.[sweep]' for matplotlib)", flush=True)
        return
    if not traces:
        return
    fig, axes = plt.subplots(1, len(traces), figsize=(5.5 * len(traces), 3.6))
    for ax, (name, by) in zip(np.atleast_1d(axes), traces.items(), strict=True):
        scale, unit = (180.0 / math.pi, "deg") if name == "roll_step" else (1.0, "m")
        ax.plot(by["firmware"][:, 0], by["firmware"][:, 1] * scale, "k--", lw=1, label="asked")
        ax.plot(by["firmware"][:, 0], by["firmware"][:, 2] * scale, lw=1.5, label="firmware")
        ax.plot(by["emulator"][:, 0], by["emulator"][:, 2] * scale, lw=1.5, label="emulator")
        ax.set_title(f"{firmware.name}: {name.replace('_', ' ')}")
        ax.set_xlabel("time from the step, s")
        ax.set_ylabel(f"{'roll' if name == 'roll_step' else 'height'}, {unit}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"plot: {path}", flush=True)


RECORDED_FIGURES = ("rise_time_s", "overshoot", "delay_s", "response_delay_s", "response_lag_s")
"""What :func:`_record` keeps of each firmware step (the whole response's fit only for the roll)."""


def _record(measured: dict[str, Any], keep: int = 5) -> None:
    """Add this run's firmware step responses to :data:`RECORD`: each figure there is the mean of
    its last ``keep`` runs (a PX4 roll step's rise varied 0.25-0.31 s from run to run)."""
    recorded: dict[str, Any] = json.loads(RECORD.read_text(encoding="utf-8")) if RECORD.is_file() else {}
    for firmware, by_step in measured.items():
        for step, values in by_step.items():
            entry = recorded.setdefault(firmware, {}).get(step, {})
            keys = [k for k in RECORDED_FIGURES if k in values["firmware"]]
            runs = [*entry.get("runs", []), {k: round(values["firmware"][k], 4) for k in keys}]
            runs = runs[-keep:]
            mean = {k: round(statistics.mean(r[k] for r in runs if k in r), 4) for k in RECORDED_FIGURES
                    if any(k in r for r in runs)}
            recorded[firmware][step] = {**mean, "runs": runs}
    recorded["command"] = "python -m benchmarks.fidelity --only steps --record"
    RECORD.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(f"recorded: {RECORD}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--firmware", default="px4,ardupilot", help="comma-separated: px4, ardupilot")
    parser.add_argument("--only", choices=["missions", "steps"], default=None)
    parser.add_argument("--seeds", type=int, default=5, help="emulator flights per mission (mean)")
    parser.add_argument("--faster", type=float, default=1.5, help="the second speed, as a factor of the mission's")
    parser.add_argument("--short-flights", type=int, default=3,
                        help=f"firmware flights (mean) of a mission flown for less than {SHORT_S:g} s (others: one), "
                             "and the factor on its emulator seeds")
    parser.add_argument("--out", type=Path, default=REPO / "logs" / "fidelity")
    parser.add_argument("--record", action="store_true", help=f"write the firmware's step responses to {RECORD.relative_to(REPO)}")
    args = parser.parse_args(argv)
    firmware_dir, reason = find_firmware_dir()
    if firmware_dir is None:
        print(f"fidelity: no firmware: {reason}", file=sys.stderr)
        return 2
    started = time.monotonic()
    report: dict[str, Any] = {"missions": [], "steps": {}}
    for name in args.firmware.split(","):
        firmware = FIRMWARE[name.strip()]
        if args.only in (None, "steps"):
            report["steps"][firmware.name] = steps(firmware_dir, firmware, args.out)
        if args.only in (None, "missions"):
            report["missions"] += missions(firmware_dir, firmware, args.out, args.seeds, (1.0, args.faster),
                                           args.short_flights)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fidelity.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    if report["missions"]:
        (args.out / "table.md").write_text(markdown(report["missions"]), encoding="utf-8")
    rows = [r for r in report["missions"] if "failed" not in r]
    if rows:
        worst = max(max(max(r["position_ratio"]), 1.0 / max(min(r["position_ratio"]), 1e-9)) for r in rows)
        within = sum(all(1 / 1.5 <= q <= 1.5 for q in r["position_ratio"]) for r in rows)
        print(f"\nposition error within 1.5x on every axis: {within} of {len(rows)} mission rows; worst factor {worst:.2f}")
    if args.record and report["steps"]:
        _record(report["steps"])
    print(f"fidelity: {time.monotonic() - started:.0f} s; results in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
