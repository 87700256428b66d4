"""The link part of the fault matrix, flown on real firmware: PX4 SITL (SIH) and ArduCopter SITL.

Run:  python -m benchmarks.faults_firmware [--firmware px4|ardupilot ...] [--quick] [--markdown]
      (10-15 s of wall time per flight on 2 cores, 18 flights; --quick: none, 20 % loss and the delay)
      [--json FILE] writes the rows; --from-json FILE prints them again (e.g. with --markdown)
      without flying; --stop-by HH:MM (UTC) starts no flight that could run past it.

Each flight starts a fresh firmware instance with the firmware tests' harness
(``tests/firmware/firmware.py``, the same speed-up and the same parameters, e.g. PX4's
``EKF2_HGT_REF=0``), puts ``sim-fault-proxy`` between it and the stack exactly as
``tests/firmware/test_fault_proxy.py`` does (PX4: UDP, the proxy listening where PX4's
offboard link sends; ArduCopter: TCP to SITL's server), and flies ``missions/hover.yaml``
with ``flight fly ... --pose-source autopilot --vehicle px4_sih|arducopter_sitl`` through
the harness's ``fly`` (its command line, its hard timeout).  The fault-free row goes through
the proxy too, with no faults: it is the reference of that firmware's ratios (one that never
armed, a firmware start-up quirk rather than a link fault, is flown once more on a fresh one).

Per flight the table says how it ended (completed, or the outcome and whether the vehicle was
then landed and disarmed), the average and largest position error while tracking (Table I,
norm over x, y, z, mm, against the stack's own pose: the autopilot's estimate), the ratio of
that average to the same firmware's fault-free flight in this run, what the proxy counted up
(stack to vehicle) and down, and what the stack counted.

Time: the firmware runs sped up (PX4 ``--speed 5``, ArduCopter ``--speedup 10``) while the
proxy works in wall time.  Loss, bursts, duplication, reordering and corruption act per
datagram or frame and do not care; a delay does, so the delay rows ask the proxy for the
stated delay divided by the speed-up: 10 +/- 5 ms of the vehicle's time (the table gives the
wall figure beside it).

Every wait is bounded (the harness's start-up timeout, the proxy's ``--wait``, the flight's
hard timeout); every process started (firmware, proxy, flight) is stopped when its flight
ends, and on Ctrl-C or SIGTERM.  This process makes itself a child subreaper, so that a
firmware orphaned by its start script is still found among its descendants and ended.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import datetime as dt
import json
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.faults import _anomalies, _norm
from tests.firmware.firmware import (
    FIRMWARE,
    FlightRun,
    InstanceAllocator,
    RunningFirmware,
    find_firmware_dir,
    fly,
    start_firmware,
)
from tests.firmware.test_flights import ESTIMATE_ARGS, _timeout_s

MISSION = ROOT / "missions" / "hover.yaml"
FLIGHT_ARGS = ("--pose-source", "autopilot")  # as tests/firmware/test_fault_proxy.py flies it
PROXY_WAIT_S = 60.0  # the proxy's --wait: the stack must connect, a TCP vehicle accept, within it
BANNER_WAIT_S = 30.0  # the proxy's "listening on" line
STOP_WAIT_S = 10.0  # a proxy or a stray descendant between SIGTERM and SIGKILL
# The fault-free flight is every ratio's reference: one that never armed (a fresh PX4 SIH's estimate
# may rest over a metre off the floor at first, and the stack refuses to take off) is flown again,
# on a fresh firmware, with both rows in the table.  A faulted flight is never flown again.
REFERENCE_ATTEMPTS = 2
STARTUP_S = 35.0  # a firmware's start script, beside the flight's hard timeout, for --stop-by


@dataclass(frozen=True, slots=True)
class LinkFault:
    """One row's fault: a kind, a severity in words, and ``sim-fault-proxy`` options in vehicle time.

    ``delay_s``/``jitter_s`` are seconds of the vehicle's (the firmware's) time; :meth:`args`
    turns them into the proxy's wall seconds for a speed-up.
    """

    kind: str
    severity: str
    options: tuple[str, ...] = ()
    delay_s: float = 0.0
    jitter_s: float = 0.0

    def args(self, speed: float) -> tuple[str, ...]:
        """The proxy's ``--link-*`` options for a firmware running ``speed`` times real time."""
        timed: tuple[str, ...] = ()
        if self.delay_s or self.jitter_s:
            timed = ("--link-delay", f"{self.delay_s / speed:.6g}", "--link-jitter", f"{self.jitter_s / speed:.6g}")
        return (*self.options, *timed)

    def describe(self, speed: float) -> str:
        """The severity, with the wall delay the proxy applies where there is one."""
        if not (self.delay_s or self.jitter_s):
            return self.severity
        return (f"{self.severity} (proxy {self.delay_s / speed * 1e3:.3g} +/- "
                f"{self.jitter_s / speed * 1e3:.3g} ms wall at {speed:g}x)")


NONE = LinkFault("none", "")
MATRIX = (
    NONE,
    LinkFault("link loss", "10 %", ("--link-loss", "0.1")),
    LinkFault("link loss", "20 %", ("--link-loss", "0.2")),
    LinkFault("link loss bursts", "1 %/datagram, mean 5", ("--link-burst", "0.01:5")),
    LinkFault("link loss bursts", "2 %/datagram, mean 20", ("--link-burst", "0.02:20")),
    LinkFault("link delay", "10 +/- 5 ms", delay_s=0.010, jitter_s=0.005),
    LinkFault("link duplication", "10 %", ("--link-duplicate", "0.1")),
    LinkFault("link reordering", "10 %", ("--link-reorder", "0.1")),
    LinkFault("link corruption", "1 %", ("--link-corrupt", "0.01")),
)
QUICK = (NONE, MATRIX[2], MATRIX[5])


class Interrupted(KeyboardInterrupt):
    """SIGTERM, turned into what Ctrl-C raises, so that every ``finally`` runs."""


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(f"signal {signum}")


def _become_subreaper() -> bool:
    """Make orphaned descendants (a firmware whose start script has exited) our children (Linux)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(36, 1, 0, 0, 0) == 0)  # PR_SET_CHILD_SUBREAPER
    except (OSError, AttributeError):
        return False


def _descendants(root: int) -> list[int]:
    """Every live process below ``root``, parents before children."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text(encoding="ascii", errors="replace").rsplit(")", 1)[-1].split()
        except OSError:
            continue
        if fields[0] not in ("Z", "X"):
            children.setdefault(int(fields[1]), []).append(int(entry.name))
    out: list[int] = []
    todo = list(children.get(root, []))
    while todo:
        pid = todo.pop(0)
        out.append(pid)
        todo += children.get(pid, [])
    return out


def _reap() -> None:
    """Collect exited children (orphans adopted as subreaper), so that none stays a zombie."""
    with contextlib.suppress(ChildProcessError):
        while os.waitpid(-1, os.WNOHANG)[0] > 0:
            pass


def _end_descendants() -> list[int]:
    """SIGTERM, then SIGKILL, every process still below this one; the ids that needed it."""
    found = _descendants(os.getpid())
    for sig in (signal.SIGTERM, signal.SIGKILL):
        left = _descendants(os.getpid())
        for pid in left:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.monotonic() + STOP_WAIT_S
        while _descendants(os.getpid()) and time.monotonic() < deadline:
            _reap()
            time.sleep(0.05)
        if not _descendants(os.getpid()):
            break
    _reap()
    return found


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _proxy_ends(running: RunningFirmware) -> tuple[str, str, str]:
    """(--listen, --to, the stack's --connect), as tests/firmware/test_fault_proxy.py wires them."""
    scheme, _, rest = running.connect.partition(":")
    if running.firmware.name == "px4":
        port = _free_port(socket.SOCK_DGRAM)
        return f"udpin:127.0.0.1:{port}", f"udpin:{rest}", f"udpout:127.0.0.1:{port}"
    if scheme != "tcp":
        raise RuntimeError(f"ArduCopter SITL at {running.connect}: expected tcp")
    port = _free_port(socket.SOCK_STREAM)
    return f"tcpin:127.0.0.1:{port}", running.connect, f"tcp:127.0.0.1:{port}"


@contextlib.contextmanager
def _proxy(listen: str, to: str, fault_args: Sequence[str], result: dict[str, str]) -> Iterator[None]:
    """``sim-fault-proxy`` from ``listen`` to ``to`` while the block runs; its output into ``result``."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.fault_proxy", "--listen", listen, "--to", to, *fault_args,
         "--seed", "1", "--wait", f"{PROXY_WAIT_S:g}"],
        cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    banner = ""
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], BANNER_WAIT_S)
        banner = proc.stdout.readline() if ready else ""
        if "listening on" not in banner:
            raise RuntimeError(f"sim-fault-proxy printed no 'listening on' line within {BANNER_WAIT_S:g} s: {banner!r}")
        yield
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=STOP_WAIT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        result["stdout"], result["stderr"] = banner + out, err


_COUNT = re.compile(r"([a-z-]+) (\d+)")


def _counters(proxy_out: str) -> str:
    """The proxy's final counters, per direction: offered, delivered and every fault that happened."""
    stopped = [line for line in proxy_out.splitlines() if line.startswith("sim-fault-proxy stopped")]
    if not stopped:
        return "no final counters"
    body = stopped[-1].split(": ", 1)[-1]
    parts = []
    for chunk in body.split("; "):
        direction, _, rest = chunk.partition(" ")
        if direction not in ("up", "down"):
            parts.append(chunk.split(" (", 1)[0])  # e.g. "N unsent to the ground side"
            continue
        if rest.startswith("no faults"):
            parts.append(f"{direction} {rest.split(', ')[-1]}")
            continue
        counts = {name: int(n) for name, n in _COUNT.findall(rest)}
        shown = [f"{counts.pop('offered', 0)}>{counts.pop('delivered', 0)}"]
        shown += [f"{name} {n}" for name, n in counts.items() if n]
        parts.append(f"{direction} " + ", ".join(shown))
    return "; ".join(parts)


def _ended(flight: FlightRun, summary: dict[str, Any] | None) -> str:
    """How it ended; a failsafe says whether the vehicle was then landed and disarmed."""
    if summary is None:
        how = "killed at the hard timeout" if flight.returncode is None else f"exit {flight.returncode}"
        return f"no summary ({how})"
    outcome = str(summary["outcome"])
    if outcome == "COMPLETED":
        return "completed"
    events = " | ".join(str(e.get("event", "")) for e in summary.get("events", []))
    if "vehicle reports armed" not in events:
        return f"{outcome.lower()}, never armed"
    landed = "landed" in events or "on the ground" in events
    disarmed = "disarmed" in events
    state = ("landed, disarmed" if landed and disarmed else
             "disarmed, NOT landed" if disarmed else "landed, NOT disarmed" if landed else "NOT landed or disarmed")
    return f"{outcome.lower()}, {state}"


def fly_one(firmware_dir: Path, allocator: InstanceAllocator, name: str, fault: LinkFault,
            run_dir: Path) -> dict[str, Any]:
    """One fresh firmware, the proxy with ``fault``, one hover; the row (everything stopped after)."""
    firmware = FIRMWARE[name]
    row: dict[str, Any] = {"fault": fault.kind, "firmware": name, "severity": fault.describe(firmware.speed),
                           "proxy_args": list(fault.args(firmware.speed))}
    try:
        instance = allocator.lease(firmware)
    except RuntimeError as exc:  # FirmwareError: no free instance
        row.update(ended=f"could not fly: {str(exc)[:80]}", avg_m=math.nan, max_m=math.nan, counted="-", stack="-",
                   wall_s=math.nan)
        return row
    running: RunningFirmware | None = None
    proxy: dict[str, str] = {}
    try:
        running = start_firmware(firmware_dir, firmware, instance, extra_args=ESTIMATE_ARGS.get(name, ()))
        listen, to, connect = _proxy_ends(running)
        timeout_s = _timeout_s(firmware, running.speed, MISSION)
        with _proxy(listen, to, row["proxy_args"], proxy):
            flight = fly(dataclasses.replace(running, connect=connect), MISSION, run_dir, timeout_s=timeout_s,
                         extra_args=FLIGHT_ARGS)
    except (RuntimeError, OSError) as exc:  # FirmwareError is a RuntimeError
        row.update(ended=f"could not fly: {str(exc).splitlines()[0][:80]}", avg_m=math.nan, max_m=math.nan,
                   counted=_counters(proxy.get("stdout", "")), stack="-", wall_s=math.nan)
        return row
    finally:
        try:
            if running is not None:
                running.stop()
        finally:
            allocator.release(firmware, instance)
            _reap()
    summary = flight.summary()
    tracked = summary is not None and summary.get("tracked_samples")
    err = summary["position_error"] if summary is not None and tracked else None
    row.update(ended=_ended(flight, summary), wall_s=flight.wall_s, run_dir=str(run_dir),
               avg_m=_norm(err["average"]) if err else math.nan, max_m=_norm(err["max"]) if err else math.nan,
               counted=_counters(proxy.get("stdout", "")), stack=_anomalies(summary) if summary else "-")
    return row


HEADER = ("fault", "severity", "firmware", "ended", "avg mm", "max mm", "x fault-free", "proxy counted (offered>delivered)",
          "stack counted")


def _cells(row: dict[str, Any]) -> tuple[str, ...]:
    return (row["fault"], row["severity"], row["firmware"], row["ended"], f"{row['avg_m'] * 1e3:.1f}",
            f"{row['max_m'] * 1e3:.1f}", f"{row['ratio']:.2f}", row["counted"], row["stack"])


def _print_row(cells: Sequence[str], markdown: bool) -> None:
    if markdown:
        print("| " + " | ".join(cells) + " |", flush=True)
    else:
        print(f"{cells[0]:<18}{cells[1]:<48}{cells[2]:<11}{cells[3]:<34}{cells[4]:>8}{cells[5]:>8}{cells[6]:>14}  "
              f"{cells[7]}  | {cells[8]}", flush=True)


def _print_header(markdown: bool) -> None:
    if markdown:
        print("| " + " | ".join(HEADER) + " |")
        print("|" + "---|" * len(HEADER))
    else:
        _print_row(HEADER, markdown=False)


def _stop_by(text: str) -> float:
    """``HH:MM`` (UTC, today) as a Unix time."""
    hour, _, minute = text.partition(":")
    now = dt.datetime.now(dt.UTC)
    return now.replace(hour=int(hour), minute=int(minute), second=0, microsecond=0).timestamp()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.faults_firmware", description=__doc__.split("\n\n")[0])
    parser.add_argument("--firmware", action="append", choices=sorted(FIRMWARE), default=None,
                        help="firmware to fly (repeatable; default: both)")
    parser.add_argument("--quick", action="store_true", help="none, 20 %% loss and the delay only")
    parser.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write every row as JSON")
    parser.add_argument("--from-json", type=Path, default=None, metavar="FILE",
                        help="fly nothing: print the rows a run wrote with --json (e.g. again with --markdown)")
    parser.add_argument("--stop-by", type=_stop_by, default=None, metavar="HH:MM",
                        help="UTC: start no flight that could still run at that time (the rest are listed as skipped)")
    args = parser.parse_args(argv)
    if args.from_json is not None:
        _print_header(args.markdown)
        for row in json.loads(args.from_json.read_text(encoding="utf-8")):
            _print_row(_cells(row), args.markdown)
        return 0
    firmware_dir, reason = find_firmware_dir()
    if firmware_dir is None:
        print(f"faults_firmware: {reason}", file=sys.stderr)
        return 2
    names = args.firmware or sorted(FIRMWARE)
    missing = [n for n in names if not (firmware_dir / FIRMWARE[n].script).is_file()]
    if missing:
        print(f"faults_firmware: no {', '.join(FIRMWARE[n].script for n in missing)} in {firmware_dir}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C even when started with it ignored
    subreaper = _become_subreaper()
    out = Path(tempfile.mkdtemp(prefix="bench-faults-firmware-"))
    allocator = InstanceAllocator()
    matrix = QUICK if args.quick else MATRIX
    rows: list[dict[str, Any]] = []
    status = 0
    _print_header(args.markdown)
    try:
        for name in names:
            base_avg = math.nan
            for fault in matrix:
                worst_s = STARTUP_S + _timeout_s(FIRMWARE[name], FIRMWARE[name].speed, MISSION)
                if args.stop_by is not None and time.time() + worst_s > args.stop_by:
                    print(f"skipped: {fault.kind} {fault.severity} on {name} (could run past --stop-by)", flush=True)
                    status = 1
                    continue
                for _attempt in range(1, (REFERENCE_ATTEMPTS if fault is NONE else 1) + 1):
                    row = fly_one(firmware_dir, allocator, name, fault, out / f"{name}-{len(rows)}")
                    if fault is NONE:
                        base_avg = row["avg_m"]
                    row["ratio"] = row["avg_m"] / base_avg if base_avg > 0 else math.nan
                    if row["ended"].startswith(("could not", "no summary")) or "NOT" in row["ended"]:
                        status = 1
                    rows.append(row)
                    _print_row(_cells(row), args.markdown)
                    if not row["ended"].endswith("never armed"):
                        break
                    status = 1
    except KeyboardInterrupt:
        print("interrupted: stopping every process started", file=sys.stderr, flush=True)
        status = 130
    finally:
        stray = _end_descendants()
        if stray:
            print(f"ended stray processes {stray}", file=sys.stderr, flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    if not subreaper:
        print("note: not a child subreaper here; a firmware orphaned by a Ctrl-C during its start may outlive this run",
              file=sys.stderr)
    print(f"run directories: {out}")
    return status


if __name__ == "__main__":
    sys.exit(main())
