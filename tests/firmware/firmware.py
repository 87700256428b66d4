"""Real autopilot firmware for tests: find it, start a fresh instance, stop it and its children.

The firmware lives outside the repository (``../shared/firmware`` beside the clone, or the folder
named by ``FLIGHT_FIRMWARE_DIR``); see its README. Each start script puts PX4 SITL (SIH) or
ArduCopter SITL in the background and prints one line, ``pid=PID workdir=DIR [connect=URL]``.
The script runs here in a session of its own, so the firmware and every process it spawned share
one process group, and stopping kills that whole group.

Instances: PX4 instance N sends to UDP 14540+N and has system id 1+N; ArduCopter instance N
serves TCP 5760+10N (system id 1 whatever N). :class:`InstanceAllocator` hands out numbers whose
ports are free, so that tests can run side by side.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from flight.mission import Mission

__all__ = [
    "ARDUPILOT",
    "FIRMWARE",
    "FIRMWARE_DIR_ENV",
    "PX4",
    "REPO_ROOT",
    "Bridge",
    "Firmware",
    "FirmwareError",
    "FlightRun",
    "InstanceAllocator",
    "PoseStream",
    "RunningFirmware",
    "find_firmware_dir",
    "fly",
    "mocap_bridge",
    "port_free",
    "start_firmware",
    "watch_pose",
]

REPO_ROOT = Path(__file__).resolve().parents[2]
FIRMWARE_DIR_ENV = "FLIGHT_FIRMWARE_DIR"


class FirmwareError(RuntimeError):
    """The firmware could not be started, or did not answer as it should."""


@dataclass(frozen=True, slots=True)
class Firmware:
    """One kind of firmware: how to start it and how to reach it.

    Attributes
    ----------
    name:
        ``px4`` or ``ardupilot`` (also the stack's ``--autopilot`` value).
    script:
        Start script in the firmware folder.
    speed_option:
        The script's speed-up option.
    speed:
        The speed-up the tests use (PX4 SIH runs lockstep at any factor; ArduCopter SITL's
        achieved speed-up saturates near 30x on this machine).
    vehicle:
        The bundled vehicle profile of its simulated airframe.
    autopilot_id:
        HEARTBEAT.autopilot (12 PX4, 3 ArduPilot).
    """

    name: str
    script: str
    speed_option: str
    speed: float
    vehicle: str
    autopilot_id: int

    def connect_url(self, instance: int) -> str:
        """The stack's ``--connect`` address for an instance."""
        if self.name == "px4":
            return f"udpin:127.0.0.1:{14540 + instance}"
        return f"tcp:127.0.0.1:{5760 + 10 * instance}"

    def system_id(self, instance: int) -> int:
        """The firmware's MAVLink system id for an instance."""
        return 1 + instance if self.name == "px4" else 1

    def ports(self, instance: int) -> tuple[tuple[str, int], ...]:
        """(``udp``|``tcp``, port) pairs an instance binds on the loopback (and the stack's own)."""
        if self.name == "px4":
            # Offboard link (ours, then PX4's), GCS link, onboard low-rate, gimbal, custom links.
            return tuple(("udp", p + instance) for p in (14540, 14580, 18570, 14280, 13030, 19450))
        return tuple(("tcp", 5760 + 10 * instance + k) for k in (0, 2, 3))

    def instances(self) -> range:
        """Instance numbers the tests may use.  0 is left to a user's own SITL; PX4 above 9 sends
        every instance's offboard link to 14549 (px4-rc.mavlink), so PX4 has nine."""
        return range(1, 10) if self.name == "px4" else range(1, 100)


PX4 = Firmware("px4", "px4-sih", "--speed", 5.0, "px4_sih", 12)
ARDUPILOT = Firmware("ardupilot", "arducopter-sitl", "--speedup", 10.0, "arducopter_sitl", 3)
FIRMWARE: Mapping[str, Firmware] = MappingProxyType({f.name: f for f in (PX4, ARDUPILOT)})


def find_firmware_dir(environ: Mapping[str, str] | None = None, repo_root: Path = REPO_ROOT) -> tuple[Path | None, str]:
    """The firmware folder, or None and the reason it was not found.

    ``FLIGHT_FIRMWARE_DIR`` wins when set (and must then exist); otherwise ``../shared/firmware``
    relative to the repository root.
    """
    env = os.environ if environ is None else environ
    named = env.get(FIRMWARE_DIR_ENV, "")
    if named:
        path = Path(named).expanduser()
        if path.is_dir():
            return path.resolve(), ""
        return None, f"{FIRMWARE_DIR_ENV}={named} is not a folder"
    path = (repo_root / ".." / "shared" / "firmware").resolve()
    if path.is_dir():
        return path, ""
    return None, f"no firmware at {path} and {FIRMWARE_DIR_ENV} is not set"


def port_free(kind: str, port: int) -> bool:
    """Whether a ``udp``/``tcp`` port can be bound on the loopback and on all addresses."""
    family_type = socket.SOCK_DGRAM if kind == "udp" else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, family_type) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    # SITL binds 0.0.0.0: a socket already there would not stop a loopback bind, so try that too.
    with socket.socket(socket.AF_INET, family_type) as sock:
        try:
            sock.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


class InstanceAllocator:
    """Hands out instance numbers whose ports are free, never two alike at once.

    One allocator per test process (a session fixture).  Under pytest-xdist, worker ``index`` of
    ``workers`` takes every ``workers``-th number of each firmware's range, so workers never meet.
    """

    def __init__(self, index: int = 0, workers: int = 1) -> None:
        self._index, self._workers = index, max(workers, 1)
        self._leased: set[tuple[str, int]] = set()

    def candidates(self, firmware: Firmware) -> list[int]:
        numbers = firmware.instances()
        return [n for n in numbers if (n - numbers.start) % self._workers == self._index % self._workers]

    def lease(self, firmware: Firmware) -> int:
        candidates = self.candidates(firmware)
        for n in candidates:
            if (firmware.name, n) in self._leased:
                continue
            if all(port_free(kind, port) for kind, port in firmware.ports(n)):
                self._leased.add((firmware.name, n))
                return n
        raise FirmwareError(
            f"no free {firmware.name} instance among {candidates}: each is leased or has a port in use "
            f"(another test run, or a firmware left running?)"
        )

    def release(self, firmware: Firmware, instance: int) -> None:
        self._leased.discard((firmware.name, instance))


@dataclass
class RunningFirmware:
    """A started firmware instance.  :meth:`stop` ends it and every process of its group."""

    firmware: Firmware
    instance: int
    speed: float
    pid: int
    process_group: int
    workdir: Path
    connect: str
    started_wall_s: float
    stopped: bool = False

    @property
    def system_id(self) -> int:
        return self.firmware.system_id(self.instance)

    @property
    def log(self) -> Path:
        return self.workdir / ("px4.log" if self.firmware.name == "px4" else "arducopter.log")

    def log_tail(self, lines: int = 15) -> str:
        try:
            text = self.log.read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            return f"(no log at {self.log}: {exc.strerror})"
        return "\n".join(text.splitlines()[-lines:])

    def alive(self) -> bool:
        return _running(self.pid)

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM to the process group, SIGKILL to what is left after ``timeout_s``.  Idempotent."""
        if self.stopped:
            return
        _kill_group(self.process_group, self.pid, timeout_s)
        self.stopped = True


def _running(pid: int) -> bool:
    """Whether any thread of process ``pid`` still runs.

    A zombie thread-group leader whose other threads are still exiting holds the process's
    sockets: it counts as running until its task list is down to itself.
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii", errors="replace")
        state = stat.rsplit(")", 1)[-1].split()[0]
        tasks = len(os.listdir(f"/proc/{pid}/task"))
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X") or tasks > 1


def _group_members(pgid: int) -> list[int]:
    members = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text(encoding="ascii", errors="replace").rsplit(")", 1)[-1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid:
                members.append(int(entry.name))
    return members


def _group_alive(pgid: int) -> bool:
    return any(_running(pid) for pid in _group_members(pgid))


def _kill_group(pgid: int, pid: int, timeout_s: float) -> None:
    for sig, wait_s in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, timeout_s)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pgid, sig)
        # The firmware was put in the group by its script; if it ever left it, end it by pid too.
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            if not _group_alive(pgid) and not _running(pid):
                return
            time.sleep(0.05)
    raise FirmwareError(f"process group {pgid} (firmware pid {pid}) still alive after SIGKILL")


_LINE = re.compile(r"pid=(?P<pid>\d+)\s+workdir=(?P<workdir>\S+)(?:\s+connect=(?P<connect>\S+))?")


def start_firmware(
    directory: Path,
    firmware: Firmware,
    instance: int,
    *,
    speed: float | None = None,
    extra_args: Sequence[str] = (),
    timeout_s: float = 30.0,
) -> RunningFirmware:
    """Start one instance and return once its script printed ``pid=... workdir=...``.

    Raises
    ------
    FirmwareError
        The script is missing, failed, or printed no such line within ``timeout_s``.
    """
    script = directory / firmware.script
    if not script.is_file():
        raise FirmwareError(f"{script} does not exist")
    factor = firmware.speed if speed is None else speed
    args = [str(script), firmware.speed_option, f"{factor:g}", "--instance", str(instance), *extra_args]
    started = time.monotonic()
    proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _kill_group(proc.pid, proc.pid, 2.0)
        proc.communicate()
        raise FirmwareError(f"{firmware.script} printed no 'pid=PID workdir=DIR' line within {timeout_s:g} s") from None
    match = _LINE.search(out)
    if proc.returncode != 0 or match is None:
        with contextlib.suppress(FirmwareError):
            _kill_group(proc.pid, proc.pid, 2.0)
        raise FirmwareError(f"{firmware.script} exited {proc.returncode} without a 'pid=' line: {(out + err).strip()[-500:]}")
    pid = int(match["pid"])
    connect = firmware.connect_url(instance)
    if match["connect"] and match["connect"] != connect:
        _kill_group(proc.pid, pid, 2.0)
        raise FirmwareError(f"{firmware.script} serves {match['connect']}, expected {connect}")
    return RunningFirmware(firmware=firmware, instance=instance, speed=factor, pid=pid, process_group=proc.pid,
                           workdir=Path(match["workdir"]), connect=connect, started_wall_s=started)


@dataclass(frozen=True)
class FlightRun:
    """One ``flight fly`` process: how it ended and what it left."""

    args: tuple[str, ...]
    returncode: int | None
    """None: killed at the hard timeout."""
    ignored_sigterm: bool
    wall_s: float
    stdout: str
    stderr: str
    run_dir: Path

    def summary(self) -> dict[str, Any] | None:
        path = self.run_dir / "summary.json"
        try:
            loaded: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return None
        return loaded

    def describe(self) -> str:
        """For assertion messages: the command, how it ended, its last output and events."""
        if self.returncode is None:
            ending = (f"killed at the hard timeout after {self.wall_s:.1f} s"
                      + (" (it ignored SIGTERM)" if self.ignored_sigterm else " (ended on SIGTERM)"))
        else:
            ending = f"exit status {self.returncode} after {self.wall_s:.1f} s"
        summary = self.summary()
        events = "" if summary is None else "\n".join(
            f"  {e.get('t_s', 0):8.3f} {e.get('event', '')}" for e in summary.get("events", [])[-25:])
        return (f"{' '.join(self.args)}\n{ending}\nstdout (tail):\n{self.stdout[-1500:]}\n"
                f"stderr (tail):\n{self.stderr[-1500:]}\nsummary.json: "
                f"{'none' if summary is None else summary.get('outcome')}\n{events}")


def fly(
    running: RunningFirmware,
    mission: Path,
    run_dir: Path,
    *,
    timeout_s: float,
    extra_args: Sequence[str] = (),
    term_grace_s: float = 3.0,
) -> FlightRun:
    """Fly ``mission`` against ``running`` through the ``flight fly ... --connect`` CLI.

    The CLI runs as ``python -m flight`` from the repository root in a session of its own; at
    ``timeout_s`` it gets SIGTERM (a correct stack lands and exits), ``term_grace_s`` later
    SIGKILL for its whole group.
    """
    fw = running.firmware
    args = (sys.executable, "-m", "flight", "fly", str(mission), "--connect", running.connect,
            "--autopilot", fw.name, "--speed", f"{running.speed:g}", "--vehicle", fw.vehicle,
            "--run-dir", str(run_dir), *extra_args)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH", "")) if p)
    started = time.monotonic()
    proc = subprocess.Popen(args, cwd=REPO_ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    ignored_sigterm = False
    try:
        out, err = proc.communicate(timeout=timeout_s)
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        code = None
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=term_grace_s)
        except subprocess.TimeoutExpired:
            ignored_sigterm = True
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
    _keep_results(fw, mission, run_dir, extra_args)
    return FlightRun(args=args, returncode=code, ignored_sigterm=ignored_sigterm, wall_s=time.monotonic() - started,
                     stdout=out, stderr=err, run_dir=run_dir)


@dataclass
class Bridge:
    """A running ``sim-mocap-bridge`` process and where its output goes."""

    proc: subprocess.Popen[bytes]
    log: Path

    def output(self) -> str:
        try:
            return self.log.read_text(encoding="utf-8", errors="replace")[-2000:]
        except OSError as exc:
            return f"(no bridge log: {exc.strerror})"


@contextlib.contextmanager
def mocap_bridge(running: RunningFirmware, mission: Mission, port: int, log: Path,
                 timeout_s: float) -> Iterator[Bridge]:
    """``sim-mocap-bridge`` for ``running`` with ``mission``'s mocap model, sending to ``port``;
    stopped (SIGTERM, then SIGKILL of its session) on leaving, whatever happened."""
    m = mission.emulator.mocap
    args: list[str] = [sys.executable, "-m", "sim_vehicle.mocap_bridge", "--autopilot", running.firmware.name,
                       "--instance", str(running.instance), "--to", f"udpout:127.0.0.1:{port}",
                       "--rate", repr(m.rate_hz), "--noise", repr(m.position_noise_m),
                       "--attitude-noise", repr(m.attitude_noise_rad), "--latency", repr(m.latency_s),
                       "--dropout-probability", repr(m.dropout_probability), "--dropout-mean", repr(m.dropout_mean_s),
                       "--seed", str(mission.emulator.seed), "--timeout", f"{timeout_s:g}"]
    for start_s, duration_s in m.scheduled_dropouts:
        args += ["--dropout", f"{start_s!r}:{duration_s!r}"]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH", "")) if p)
    with log.open("wb") as out:
        proc = subprocess.Popen(args, cwd=REPO_ROOT, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield Bridge(proc, log)
    finally:
        _stop(proc)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=5.0)
    if proc.poll() is None:
        raise AssertionError(f"mocap bridge pid {proc.pid} still running after SIGKILL")


RESULTS_ENV = "FLIGHT_FIRMWARE_RESULTS"


def _keep_results(firmware: Firmware, mission: Path, run_dir: Path, extra_args: Sequence[str]) -> None:
    """With ``FLIGHT_FIRMWARE_RESULTS=DIR``, copy the run directory to ``DIR/FIRMWARE-POSE-MISSION[-N]``
    (``benchmarks/firmware_table.py DIR`` prints the README's table from them)."""
    keep = os.environ.get(RESULTS_ENV)
    if not keep or not run_dir.is_dir():
        return
    pose = "estimate" if "autopilot" in extra_args else "mocap"
    name = f"{firmware.name}-{pose}-{mission.stem}"
    if run_dir.name != "run":
        name += f"-{run_dir.name}"
    target = Path(keep) / name
    n = 1
    while target.exists():
        n += 1
        target = Path(keep) / f"{name}-{n}"
    shutil.copytree(run_dir, target, ignore=shutil.ignore_patterns("traffic.tlog"))



@dataclass(frozen=True)
class PoseStream:
    """What :func:`watch_pose` saw: the firmware's HEARTBEAT and its estimate's stream."""

    heartbeat: Any
    """The first HEARTBEAT from component 1."""
    heartbeat_wall_s: float
    """Wall seconds from the firmware's start to that HEARTBEAT."""
    first_pose_wall_s: float
    """Wall seconds from the firmware's start to the first LOCAL_POSITION_NED."""
    first_pose_boot_s: float
    """The firmware's own time (time_boot_ms) of that first sample."""
    rate_hz: float
    """LOCAL_POSITION_NED per second of the firmware's time over the window."""
    last: Any
    """The last LOCAL_POSITION_NED."""


def watch_pose(running: RunningFirmware, *, window_s: float = 2.0, rate_hz: float = 50.0,
               timeout_s: float = 60.0) -> PoseStream:
    """Connect as the stack would, ask for LOCAL_POSITION_NED at ``rate_hz`` and watch it for
    ``window_s`` of the firmware's time.

    Raises
    ------
    FirmwareError
        No HEARTBEAT, or no (or too short a) pose stream, within ``timeout_s`` of wall time.
    """
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil  # the stack's own dependency

    conn = mavutil.mavlink_connection(running.connect, source_system=245, source_component=191, dialect="common",
                                      autoreconnect=False)
    deadline = time.monotonic() + timeout_s
    heartbeat = None
    heartbeat_wall = first_wall = first_boot = 0.0
    samples: list[tuple[float, Any]] = []
    next_request = 0.0
    try:
        while time.monotonic() < deadline:
            now = time.monotonic()
            if heartbeat is not None and now >= next_request and not samples:
                # Until the stream starts: our HEARTBEAT (udpin learns where to send from it) and the request.
                conn.mav.heartbeat_send(18, 8, 0, 0, 4)
                conn.mav.command_long_send(running.system_id, 1, 511, 0, 32, 1e6 / rate_hz, 0, 0, 0, 0, 0)
                next_request = now + 1.0
            msg = conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and heartbeat is None and msg.get_srcComponent() == 1:
                heartbeat, heartbeat_wall = msg, time.monotonic() - running.started_wall_s
            elif kind == "LOCAL_POSITION_NED" and heartbeat is not None:
                boot = msg.time_boot_ms / 1000.0
                if not samples:
                    first_wall, first_boot = time.monotonic() - running.started_wall_s, boot
                samples.append((boot, msg))
                if boot - first_boot >= window_s:
                    break
        else:
            what = ("no HEARTBEAT from component 1" if heartbeat is None else
                    "no LOCAL_POSITION_NED" if not samples else
                    f"LOCAL_POSITION_NED for only {samples[-1][0] - first_boot:.2f} s of firmware time")
            raise FirmwareError(f"{running.firmware.script} instance {running.instance} at {running.connect}: "
                                f"{what} within {timeout_s:g} s wall\n{running.log_tail()}")
    finally:
        conn.close()
    span = samples[-1][0] - samples[0][0]
    return PoseStream(heartbeat=heartbeat, heartbeat_wall_s=heartbeat_wall, first_pose_wall_s=first_wall,
                      first_pose_boot_s=first_boot, rate_hz=(len(samples) - 1) / span if span > 0 else 0.0,
                      last=samples[-1][1])
