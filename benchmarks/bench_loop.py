"""Offboard loop benchmarks: lockstep speed and real-time pose-to-command latency.

Run:  python benchmarks/bench_loop.py        (about two minutes; not part of the tests)

* Lockstep speed: simulated seconds per wall second flying hover and
  trajectory 2 against the emulator process at 200 Hz mocap/control and 1 kHz
  physics, full UDP round trip (process start-up excluded), with the hand-off
  ``flight fly --speed max`` picks (busy-poll on two cores) and with both
  processes sharing one core (what a set speed, or a one-core machine, gets).
  Reference, same run and same hand-off: a bare pymavlink ping-pong between two
  processes over loopback (one ATT_POS_MOCAP + TIMESYNC out, one
  SET_ATTITUDE_TARGET + TIMESYNC back through pymavlink's own encode and
  parse_buffer, no physics, no control): the floor of a lockstep loop written
  the obvious way on this codec and socket.
* Latency: real-time mode at 200 Hz, time from the pose datagram's arrival to
  the command datagram's send, median and p99.  Reference, same run: the same
  measure for a bare echo that parses the pose and packs a command.
* With Rerun attached: the same flights with :class:`flight.viewer.sink.RerunSink`
  recording to an .rrd file (what ``--rerun-save`` does; streaming to a viewer
  costs the flight the same encoding work), and a 60 s hover recorded in lockstep.
  Those rows pool three bare and three Rerun flights, alternated.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

ROOT = Path(__file__).resolve().parents[1]
_PAIRS = 3
sys.path.insert(0, str(ROOT))

from flight.mission import load_mission
from flight.runner import Handoff, RunOptions, fly, lockstep_handoff
from flight.viewer.layout import flight_blueprint
from flight.viewer.sink import LOCKSTEP_PERIOD_S, REALTIME_PERIOD_S, RerunSink
from flight.viewer.stream import RerunTargets, open_recording


def _mission_at(name: str, rate_hz: float):  # type: ignore[no-untyped-def]
    mission = load_mission(ROOT / "missions" / f"{name}.yaml")
    em = mission.emulator
    mocap = dataclasses.replace(em.mocap, rate_hz=rate_hz)
    return dataclasses.replace(mission, emulator=dataclasses.replace(em, mocap=mocap, physics_rate_hz=1000.0))


def _rerun_sinks(rerun: bool, out: Path, label: str, *, lockstep: bool) -> list[RerunSink]:
    if not rerun:
        return []
    rec = open_recording(label, RerunTargets(save_path=out / f"{label}.rrd"), flight_blueprint())
    # The send period `flight fly` picks for the mode.
    return [RerunSink(rec, period_s=LOCKSTEP_PERIOD_S if lockstep else REALTIME_PERIOD_S, close=True)]


def lockstep_speed(name: str, rate_hz: float, out: Path, *, rerun: bool = False,
                   hold_s: float | None = None, tag: str = "", handoff: Handoff | None = None) -> tuple[float, float, int]:
    mission = _mission_at(name, rate_hz)
    if hold_s is not None:
        mission = dataclasses.replace(mission, hold_s=hold_s)
    label = (f"{name}-{rate_hz:g}" + (f"-hold{hold_s:g}" if hold_s is not None else "") + ("-rerun" if rerun else "")
             + (f"-{handoff}" if handoff else "") + tag)
    summary = fly(mission, RunOptions(lockstep=True, speed=None, run_dir=out / label, handoff=handoff),
                  sinks=_rerun_sinks(rerun, out, label, lockstep=True))
    ticks = summary["samples"]
    return summary["duration_s"], summary["wall_time_s"], ticks


_ECHO = r"""
import socket, sys, time
from pymavlink.dialects.v20 import common as mavlink2
port, ticks, spin = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
b.bind(("127.0.0.1", 0))
b.sendto(b"hello", ("127.0.0.1", port))
mav = mavlink2.MAVLink(None, 1, 191)
b.settimeout(None if spin else 10.0)
for _ in range(ticks + 1):
    give_up = time.monotonic() + 10.0
    while True:
        try:
            data, addr = b.recvfrom(65535, socket.MSG_DONTWAIT if spin else 0)
            break
        except BlockingIOError:
            if time.monotonic() > give_up:
                raise SystemExit("the benchmark stopped answering")
    ts = mav.parse_buffer(data)[-1].ts1
    out = mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(mav)
    out += mav.timesync_encode(ts, ts).pack(mav)
    b.sendto(out, addr)
"""


def raw_ping_pong(ticks: int, handoff: Handoff) -> float:
    """Wall seconds per round trip of a bare pymavlink lockstep exchange between two processes.

    The other process echoes each ATT_POS_MOCAP + TIMESYNC with a SET_ATTITUDE_TARGET +
    TIMESYNC reply, with the same hand-off as the flight (both polling, or one core).
    """
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    spin = handoff == "busy-poll"
    echo = subprocess.Popen([sys.executable, "-c", _ECHO, str(a.getsockname()[1]), str(ticks), "1" if spin else "0"])
    saved = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    a.settimeout(30.0)  # a dead echo ends the measurement instead of hanging it
    try:
        _, peer = a.recvfrom(65535)
        a.settimeout(None if spin else 30.0)  # polling: MSG_DONTWAIT and the give-up time below
        if handoff == "shared-core" and saved is not None:
            core = {max(saved)}
            os.sched_setaffinity(0, core)
            os.sched_setaffinity(echo.pid, core)
        mav = mavlink2.MAVLink(None, 1, 1)
        start = 0.0
        for k in range(ticks + 1):
            if k == 1:
                start = time.perf_counter()  # the first exchange pays the echo's warm-up
            out = mav.att_pos_mocap_encode(k, [1, 0, 0, 0], 0.0, 0.0, -1.0).pack(mav)
            out += mav.timesync_encode(0, k + 1).pack(mav)
            a.sendto(out, peer)
            give_up = time.monotonic() + 10.0
            while True:
                try:
                    data, _ = a.recvfrom(65535, socket.MSG_DONTWAIT if spin else 0)
                    break
                except BlockingIOError:
                    if time.monotonic() > give_up:
                        raise RuntimeError("the echo process stopped answering") from None
            mav.parse_buffer(data)
        elapsed = time.perf_counter() - start
    finally:
        echo.wait(timeout=30)
        a.close()
        if saved is not None:
            os.sched_setaffinity(0, saved)
    return elapsed / ticks


def realtime_latency(out: Path, *, rerun: bool = False, tag: str = "") -> list[float]:
    mission = _mission_at("go2waypoint", 200.0)
    captured: list[list[float]] = []

    def keep(flight) -> None:  # type: ignore[no-untyped-def]
        captured.append(flight._result.latencies_s)

    label = ("latency-rerun" if rerun else "latency") + tag
    fly(mission, RunOptions(lockstep=False, speed=1.0, run_dir=out / label), on_flight=keep,
        sinks=_rerun_sinks(rerun, out, label, lockstep=False))
    return captured[0]


def raw_latency(samples: int) -> list[float]:
    mav = mavlink2.MAVLink(None, 1, 1)
    packet = mav.att_pos_mocap_encode(0, [1, 0, 0, 0], 0.0, 0.0, -1.0).pack(mav)
    rx = mavlink2.MAVLink(None, 1, 191)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    out = []
    for _ in range(samples):
        sock.sendto(packet, sock.getsockname())
        data, _ = sock.recvfrom(65535)
        t0 = time.perf_counter()
        rx.parse_buffer(data)
        cmd = rx.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(rx)
        sock.sendto(cmd, sink.getsockname())
        out.append(time.perf_counter() - t0)
        sink.recvfrom(65535)
    return out


def _other_runnable() -> int:
    """Runnable processes besides this one (Linux /proc/loadavg), 0 where unknown."""
    try:
        running = Path("/proc/loadavg").read_text().split()[3].split("/")[0]
    except (OSError, IndexError):
        return 0
    return max(int(running) - 1, 0)


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def main() -> None:
    out = Path("/tmp") / f"bench-loop-{int(time.time())}"
    busy = _other_runnable()
    if busy:
        print(f"note: {busy} other runnable process(es) on this machine; lockstep figures will be low")
    default = lockstep_handoff(True, None)
    print("Lockstep speed (200 Hz mocap/control, 1 kHz physics, UDP round trip, start-up excluded)")
    print(f"{'mission':<14}{'hand-off':<13}{'sim s':>8}{'wall s':>8}{'x real time':>13}{'us/tick':>9}{'raw us/tick':>13}{'ratio':>7}")
    handoffs: list[Handoff] = [default] + [h for h in ("shared-core",) if h != default]  # type: ignore[list-item]
    for name in ("hover", "trajectory2"):
        for handoff in handoffs:
            sim_s, wall_s, ticks = lockstep_speed(name, 200.0, out, handoff=handoff)
            raw = raw_ping_pong(min(ticks, 5000), handoff)
            per_tick = wall_s / max(ticks, 1)
            print(f"{name:<14}{handoff:<13}{sim_s:8.1f}{wall_s:8.2f}{sim_s / wall_s:13.1f}{per_tick * 1e6:9.1f}"
                  f"{raw * 1e6:13.1f}{per_tick / raw:7.2f}")
    # 60 s hovers, bare and with --rerun-save, alternated and summed (see the latency note below).
    totals = {False: [0.0, 0.0, 0], True: [0.0, 0.0, 0]}
    for k in range(_PAIRS):
        for rerun in (False, True):
            sim_s, wall_s, ticks = lockstep_speed("hover", 200.0, out, rerun=rerun, hold_s=55.0, tag=str(k))
            total = totals[rerun]
            total[0] += sim_s
            total[1] += wall_s
            total[2] += ticks
    for rerun, (sim_s, wall_s, ticks) in totals.items():
        raw = raw_ping_pong(min(int(ticks), 5000), default)
        per_tick = wall_s / max(ticks, 1)
        label = "hover60 x3" + (" rrd" if rerun else "")
        print(f"{label:<14}{sim_s:8.1f}{wall_s:8.2f}{sim_s / wall_s:13.1f}{per_tick * 1e6:9.1f}{raw * 1e6:13.1f}{per_tick / raw:7.2f}")
    print()
    print("Real-time loop at 200 Hz: pose datagram in -> command datagram out")
    # Alternate bare and Rerun flights and pool them: on a shared 2-core machine one
    # flight's p99 moves by more than the 10 % being measured.
    ours, with_rerun = [], []
    for k in range(_PAIRS):
        ours += realtime_latency(out, tag=str(k))
        with_rerun += realtime_latency(out, rerun=True, tag=str(k))
    raw = raw_latency(len(ours))
    print(f"{'':<10}{'median ms':>10}{'p99 ms':>9}{'samples':>9}")
    print(f"{'ours':<10}{statistics.median(ours) * 1e3:10.3f}{_pct(ours, 0.99) * 1e3:9.3f}{len(ours):9d}")
    print(f"{'+ Rerun':<10}{statistics.median(with_rerun) * 1e3:10.3f}{_pct(with_rerun, 0.99) * 1e3:9.3f}{len(with_rerun):9d}")
    print(f"{'raw echo':<10}{statistics.median(raw) * 1e3:10.3f}{_pct(raw, 0.99) * 1e3:9.3f}{len(raw):9d}")
    print(f"ratio ours/raw (median): {statistics.median(ours) / statistics.median(raw):.2f}")
    print(f"ratio with Rerun/without: median {statistics.median(with_rerun) / statistics.median(ours):.2f}, "
          f"p99 {_pct(with_rerun, 0.99) / _pct(ours, 0.99):.2f}")


if __name__ == "__main__":
    main()
