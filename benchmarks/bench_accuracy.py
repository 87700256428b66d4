"""Tracking accuracy against the emulator's truth, beside the stack's own Tables I-II.

Run:  python benchmarks/bench_accuracy.py [MISSION ...]   (about ten seconds; not part of the tests)

The run directory's Tables I and II (``flight report``) compare the desired
state with the stack's *estimate*, as the seed compared it with Vicon's.  A
smoother estimate lowers those numbers by itself, so this script also
compares the desired state with the *true* one.  The bundled emulator has no
estimator of its own: the LOCAL_POSITION_NED it streams (30 Hz, in the run's
tlog) is the simulated truth, stamped with simulated time, and each is paired
with the control tick at the same simulated time.  Reference, same run: the
estimate's own error against that truth, which is what the estimator costs.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight.mission import load_mission
from flight.offboard.result import SAMPLE_COLUMNS
from flight.runner import RunOptions, fly
from sim_vehicle.truth import pair_with_ticks, true_states

MISSIONS = ("hover", "go2waypoint", "trajectory1", "trajectory2", "trajectory3_helix_fast", "trajectory4_zigzag_quintic")
_C = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}


def truth_pairs(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(tracked samples rows, true states (t, x, y, z, vx, vy, vz) ENU) paired by simulated time."""
    samples = np.loadtxt(run_dir / "samples.csv", delimiter=",", skiprows=1)
    tracked = samples[(samples[:, _C["phase"]] >= 6) & (samples[:, _C["phase"]] <= 7)]
    at, truth = pair_with_ticks(tracked[:, _C["t_s"]], true_states(run_dir / "traffic.tlog"))
    return tracked[at], truth


def _mm(v: np.ndarray) -> str:
    return " / ".join(f"{x * 1e3:5.1f}" for x in v)


def main() -> None:
    names = sys.argv[1:] or list(MISSIONS)
    out = Path(tempfile.mkdtemp(prefix="bench-accuracy-"))
    pos, vel = ["x_m", "y_m", "z_m"], ["vx_m_s", "vy_m_s", "vz_m_s"]
    pos_des, vel_des = ["x_des_m", "y_des_m", "z_des_m"], ["vx_des_m_s", "vy_des_m_s", "vz_des_m_s"]
    print("Average |error| per axis x / y / z over the tracked ticks that have a true state (mm, mm/s)")
    print(f"{'mission':<28}{'pairs':>6}  {'position vs truth':<23}{'position (Table I)':<23}"
          f"{'velocity vs truth':<23}{'velocity (Table II)':<23}{'estimate vs truth (vel)':<23}")
    for name in names:
        run_dir = out / name
        fly(load_mission(ROOT / "missions" / f"{name}.yaml"), RunOptions(lockstep=True, speed=None, run_dir=run_dir))
        rows, truth = truth_pairs(run_dir)

        def cols(keys: list[str], rows: np.ndarray = rows) -> np.ndarray:
            return rows[:, [_C[k] for k in keys]]

        true_pos = np.abs(truth[:, 1:4] - cols(pos_des)).mean(axis=0)
        true_vel = np.abs(truth[:, 4:7] - cols(vel_des)).mean(axis=0)
        est_pos = np.abs(cols(pos) - cols(pos_des)).mean(axis=0)
        est_vel = np.abs(cols(vel) - cols(vel_des)).mean(axis=0)
        estimator = np.abs(cols(vel) - truth[:, 4:7]).mean(axis=0)
        print(f"{name:<28}{len(truth):>6}  {_mm(true_pos):<23}{_mm(est_pos):<23}{_mm(true_vel):<23}{_mm(est_vel):<23}"
              f"{_mm(estimator):<23}")


if __name__ == "__main__":
    main()
