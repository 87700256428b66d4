"""The README's table of flights on real firmware, from the run directories the firmware tests kept.

    FLIGHT_FIRMWARE_RESULTS=/tmp/fw python -m pytest tests/firmware -m firmware
    python benchmarks/firmware_table.py /tmp/fw

One row per mission and firmware: the average x / y / z position error (Table I) and velocity
error (Table II), with the autopilot's estimate as pose and with mocap in the loop, and the seed's
Table I row beside them.  A run that did not complete shows its outcome instead.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flight.metrics import SEED_TABLE_I

FIRMWARE = {"px4": "PX4 SIH", "ardupilot": "ArduCopter SITL"}


def _cell(run: Path | None, key: str) -> str:
    if run is None:
        return "—"
    summary = json.loads((run / "summary.json").read_text(encoding="utf-8"))
    if not summary["completed"]:
        return f"{summary['outcome']}"
    return " / ".join(f"{v * 100:.1f}" for v in summary[key]["average"])


def main(argv: list[str]) -> int:
    if len(argv) != 2 or not Path(argv[1]).is_dir():
        print("usage: python benchmarks/firmware_table.py RESULTS_DIR (see this file's docstring)", file=sys.stderr)
        return 2
    runs = {p.name: p for p in Path(argv[1]).iterdir() if (p / "summary.json").is_file()}
    flown = {n.split("-", 2)[2] for n in runs}
    missions = [m for m in SEED_TABLE_I if m in flown] + sorted(flown - set(SEED_TABLE_I))
    print("| mission | firmware | estimate as pose: position, cm | velocity, cm/s | mocap in the loop: position, cm "
          "| velocity, cm/s | seed Table I, cm |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for mission in missions:
        seed = SEED_TABLE_I.get(mission)
        for fw, label in FIRMWARE.items():
            est, moc = runs.get(f"{fw}-estimate-{mission}"), runs.get(f"{fw}-mocap-{mission}")
            if est is None and moc is None:
                continue
            seed_cell = " / ".join(f"{v * 100:.1f}" for v in seed) if seed else "—"
            print(f"| {mission} | {label} | {_cell(est, 'position_error')} | {_cell(est, 'velocity_error')} | "
                  f"{_cell(moc, 'position_error')} | {_cell(moc, 'velocity_error')} | {seed_cell} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
