"""``sim-mocap-bridge``: a firmware simulator's ground truth, sent to the stack as motion capture.

The bundled emulator produces ATT_POS_MOCAP itself; real firmware in software-in-the-loop does
not, but its simulator knows the truth and will send it on request:

* PX4 SIH: HIL_STATE_QUATERNION (115) on its SIH display link (PX4 sends from UDP 19450+N to
  127.0.0.1:19410+N for instance N, 25 Hz by default; the bridge asks for twice ``--rate``);
* ArduCopter SITL: SIM_STATE (108), on a spare serial port (SERIAL1, TCP 5762+10N).

That leaves the offboard link to the stack.  The bridge turns each truth sample into the world
frame the stack flies in (ENU, z up, metres from an origin: the first sample by default, so the
vehicle starts at (0, 0, 0) on the ground), passes it through the emulator's mocap model
(:class:`sim_vehicle.mocap.MocapModel`: white noise, a latency, random and scheduled dropouts,
one seed), and sends ATT_POS_MOCAP (NED/FRD, as on the wire) to the stack's mocap port
(``flight fly ... --pose-source mocap:udpin:0.0.0.0:14600``).

Time is the firmware's: HIL_STATE_QUATERNION carries ``time_usec`` 0 and SIM_STATE no time at
all, so each sample is stamped with the latest ``time_boot_ms`` the firmware sent (ATTITUDE,
asked for at the same rate).  The bridge's own clock starts at its first sample: scheduled
dropouts are counted from there, and ``time_usec`` is the firmware's boot time of the capture.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flight.errors import ConfigError, LinkTimeout
from flight.files import check_number_options
from flight.frames import (
    Quaternion,
    Vector3,
    enu_to_ned,
    ned_to_enu,
    quaternion_enu_flu_to_ned_frd,
    quaternion_ned_frd_to_enu_flu,
)
from sim_vehicle.mocap import MocapConfig, MocapModel, PoseSample

__all__ = [
    "SOURCES",
    "BridgeStats",
    "Geodetic",
    "MocapBridge",
    "TruthSample",
    "att_pos_mocap_fields",
    "default_source_address",
    "geodetic_to_ecef",
    "geodetic_to_enu",
    "parse_origin",
    "truth_from_message",
]

WGS84_A_M = 6378137.0
"""WGS84 semi-major axis, m."""
WGS84_F = 1.0 / 298.257223563
"""WGS84 flattening."""
_E2 = WGS84_F * (2.0 - WGS84_F)

SOURCES = ("px4", "ardupilot")
"""Firmware simulators the bridge reads."""

_TRUTH_ID = {"px4": 115, "ardupilot": 108}  # HIL_STATE_QUATERNION, SIM_STATE
_TRUTH_NAME = {"px4": "HIL_STATE_QUATERNION", "ardupilot": "SIM_STATE"}
_ATTITUDE_ID = 30  # ATTITUDE: its time_boot_ms is the firmware's clock
_HOME_POSITION_ID = 242


@dataclass(frozen=True, slots=True)
class Geodetic:
    """A WGS84 position: latitude and longitude in degrees, altitude in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class TruthSample:
    """The simulator's true state, in the stack's frames.

    Attributes
    ----------
    geodetic:
        Where it is, WGS84.
    position_m:
        World ENU position relative to the bridge's origin, m.
    attitude:
        Body FLU -> world ENU, unit ``(w, x, y, z)`` with ``w >= 0``.
    velocity_m_s:
        World ENU velocity, m/s.
    """

    geodetic: Geodetic
    position_m: Vector3
    attitude: Quaternion
    velocity_m_s: Vector3


def geodetic_to_ecef(p: Geodetic) -> Vector3:
    """Earth-centred, earth-fixed coordinates of a WGS84 position, m."""
    lat, lon = math.radians(p.lat_deg), math.radians(p.lon_deg)
    s, c = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - _E2 * s * s)
    return ((n + p.alt_m) * c * math.cos(lon), (n + p.alt_m) * c * math.sin(lon), (n * (1.0 - _E2) + p.alt_m) * s)


def geodetic_to_enu(origin: Geodetic, p: Geodetic) -> Vector3:
    """East, north, up of ``p`` in the tangent frame at ``origin``, m (exact, through ECEF)."""
    x0, y0, z0 = geodetic_to_ecef(origin)
    x, y, z = geodetic_to_ecef(p)
    dx, dy, dz = x - x0, y - y0, z - z0
    lat, lon = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    east = -so * dx + co * dy
    north = -sl * co * dx - sl * so * dy + cl * dz
    up = cl * co * dx + cl * so * dy + sl * dz
    return (east, north, up)


def _geodetic_of(source: str, msg: Any) -> Geodetic:
    if source == "px4":  # HIL_STATE_QUATERNION: lat/lon 1e-7 deg, alt mm
        return Geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
    # SIM_STATE: lat_int/lon_int 1e-7 deg (the float lat/lon are too coarse), alt m
    lat_int, lon_int = getattr(msg, "lat_int", 0), getattr(msg, "lon_int", 0)
    if lat_int or lon_int:
        return Geodetic(lat_int * 1e-7, lon_int * 1e-7, float(msg.alt))
    return Geodetic(float(msg.lat), float(msg.lon), float(msg.alt))


def truth_from_message(source: str, msg: Any, origin: Geodetic | None) -> TruthSample:
    """A HIL_STATE_QUATERNION (``px4``) or SIM_STATE (``ardupilot``) in ENU/FLU.

    ``origin`` None makes the sample its own origin (position (0, 0, 0)).
    """
    geodetic = _geodetic_of(source, msg)
    if source == "px4":
        q_ned = tuple(float(v) for v in msg.attitude_quaternion)
        v_ned = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)  # cm/s
    else:
        q_ned = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
        v_ned = (float(msg.vn), float(msg.ve), float(msg.vd))
    position = (0.0, 0.0, 0.0) if origin is None else geodetic_to_enu(origin, geodetic)
    return TruthSample(geodetic, position, quaternion_ned_frd_to_enu_flu(q_ned), ned_to_enu(v_ned))  # type: ignore[arg-type]


def att_pos_mocap_fields(sample: PoseSample, time_offset_s: float) -> tuple[int, Quaternion, float, float, float]:
    """ATT_POS_MOCAP's ``time_usec, q, x, y, z`` (NED/FRD) for a mocap frame.

    ``time_offset_s`` is added to the frame's capture time (the firmware's boot time of the
    bridge's first sample), so ``time_usec`` is on the firmware's clock.
    """
    x, y, z = enu_to_ned(sample.position_m)
    usec = round((sample.capture_time_s + time_offset_s) * 1e6)
    return (usec, quaternion_enu_flu_to_ned_frd(sample.attitude), x, y, z)


def parse_origin(text: str) -> Geodetic | str:
    """``first``, ``home``, or ``LAT,LON,ALT`` (degrees, degrees, metres)."""
    if text in ("first", "home"):
        return text
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values) or not -90 <= values[0] <= 90:
        raise ConfigError("--origin", "origin", f"expected first, home or LAT,LON,ALT, got '{text}'",
                          "e.g. --origin first, or --origin 47.397742,8.545594,489.4")
    return Geodetic(values[0], values[1], values[2])


def default_source_address(source: str, instance: int) -> str:
    """Where a firmware instance's simulator truth can be read without taking the offboard link."""
    if source == "px4":
        return f"udpin:127.0.0.1:{19410 + instance}"  # SIH display link (px4-rc.mavlink)
    return f"tcp:127.0.0.1:{5762 + 10 * instance}"  # ArduCopter SITL SERIAL1


@dataclass
class BridgeStats:
    """Counters of one run."""

    truth_samples: int = 0
    poses_sent: int = 0
    first_boot_s: float | None = None
    last_boot_s: float | None = None
    origin: Geodetic | None = None


@dataclass(frozen=True, slots=True)
class _Pose:
    """What :class:`MocapModel` reads of a state."""

    position_m: Vector3
    attitude: Quaternion


class MocapBridge:
    """Reads truth from ``vehicle`` and writes ATT_POS_MOCAP to ``out`` (pymavlink connections).

    Parameters
    ----------
    source:
        ``px4`` (HIL_STATE_QUATERNION) or ``ardupilot`` (SIM_STATE).
    vehicle, out:
        pymavlink connections to the firmware's spare link and to the stack's mocap port.
    config:
        The mocap model: rate, noise, latency, dropouts.
    seed:
        Seed of the model's random numbers.
    origin:
        ``first``, ``home`` (the autopilot's HOME_POSITION) or a :class:`Geodetic`.
    timeout_s:
        Longest wait, wall seconds, for the firmware's first answer and between two samples.
    """

    def __init__(self, source: str, vehicle: Any, out: Any, config: MocapConfig, *, seed: int = 0,
                 origin: Geodetic | str = "first", timeout_s: float = 30.0) -> None:
        if source not in SOURCES:
            raise ConfigError("--autopilot", "autopilot", f"unknown source '{source}'", f"use one of {', '.join(SOURCES)}")
        self.source, self.vehicle, self.out, self.config = source, vehicle, out, config
        self.model = MocapModel(config, np.random.default_rng(seed))
        self.origin_spec = origin
        self.timeout_s = timeout_s
        self.stats = BridgeStats(origin=origin if isinstance(origin, Geodetic) else None)
        self._boot_s: float | None = None
        self._target: tuple[int, int] | None = None

    # --- the firmware side ------------------------------------------------------------------

    def _request(self) -> None:
        """Ask for the truth and ATTITUDE (its clock) at the mocap rate, and HOME_POSITION if needed."""
        assert self._target is not None
        sysid, compid = self._target
        # Both at twice the mocap rate: the model takes a frame from the first sample at or after each
        # grid instant, and PX4 sends on its own 4-8 ms cadence (an asked 100 Hz came as 92 Hz with
        # 16 ms gaps), so at 1x some grid instants would find no sample of their own.
        interval_us = 1e6 / (2.0 * self.config.rate_hz)
        for msg_id in (_TRUTH_ID[self.source], _ATTITUDE_ID):
            self.vehicle.mav.command_long_send(sysid, compid, 511, 0, msg_id, interval_us, 0, 0, 0, 0, 0)
        if self.origin_spec == "home" and self.stats.origin is None:
            self.vehicle.mav.command_long_send(sysid, compid, 512, 0, _HOME_POSITION_ID, 0, 0, 0, 0, 0, 0)

    def run(self, *, stop: Callable[[], bool] = lambda: False, duration_s: float | None = None) -> BridgeStats:
        """Bridge until ``stop()`` is true or ``duration_s`` of firmware time has passed.

        Raises
        ------
        LinkTimeout
            Nothing (no HEARTBEAT, no truth, no clock) came for ``timeout_s``; the message names what.
        """
        last_heard = time.monotonic()
        next_request = 0.0
        while not stop():
            now = time.monotonic()
            waiting_for = self._waiting_for()
            if now - last_heard > self.timeout_s:
                raise LinkTimeout(f"mocap bridge: no {waiting_for} from the firmware for {self.timeout_s:g} s")
            if self._target is not None and self.stats.truth_samples == 0 and now >= next_request:
                self._request()  # again each second until the stream starts (a UDP request may be lost)
                next_request = now + 1.0
            msg = self.vehicle.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            if self._handle(msg):
                last_heard = time.monotonic()
            if duration_s is not None and self._elapsed_s() >= duration_s:
                break
        return self.stats

    def _waiting_for(self) -> str:
        if self._target is None:
            return "HEARTBEAT"
        if self._boot_s is None:
            return "ATTITUDE (the firmware's clock)"
        if self.origin_spec == "home" and self.stats.origin is None:
            return "HOME_POSITION"
        return _TRUTH_NAME[self.source]

    def _elapsed_s(self) -> float:
        first, last = self.stats.first_boot_s, self.stats.last_boot_s
        return 0.0 if first is None or last is None else last - first

    def _handle(self, msg: Any) -> bool:
        """Take one message; True if it was one the bridge was waiting for."""
        msg_id = msg.get_msgId()
        if msg_id == 0:  # HEARTBEAT
            if self._target is None and msg.get_srcComponent() == 1 and msg.type not in (6, 18):
                self._target = (msg.get_srcSystem(), 1)
                return True
            return False
        if self._target is None or msg.get_srcSystem() != self._target[0]:
            return False
        if msg_id == _ATTITUDE_ID:
            first = self._boot_s is None
            self._boot_s = msg.time_boot_ms * 1e-3
            self._deliver()
            return first
        if msg_id == _HOME_POSITION_ID and self.origin_spec == "home" and self.stats.origin is None:
            self.stats.origin = Geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            return True
        if msg_id == _TRUTH_ID[self.source] and self._boot_s is not None:
            if self.origin_spec == "home" and self.stats.origin is None:
                return False
            return self._truth(msg)
        return False

    def _truth(self, msg: Any) -> bool:
        origin = self.stats.origin
        sample = truth_from_message(self.source, msg, origin)
        if origin is None:  # "first": this sample is the origin
            self.stats.origin = sample.geodetic
        boot_s = self._boot_s
        assert boot_s is not None
        if self.stats.first_boot_s is None:
            self.stats.first_boot_s = boot_s
        self.stats.last_boot_s = boot_s
        self.stats.truth_samples += 1
        self.model.capture(boot_s - self.stats.first_boot_s, _Pose(sample.position_m, sample.attitude))  # type: ignore[arg-type]
        self._deliver()
        return True

    # --- the stack side ---------------------------------------------------------------------

    def _deliver(self) -> None:
        if self.stats.first_boot_s is None or self._boot_s is None:
            return
        offset = self.stats.first_boot_s
        for frame in self.model.due(self._boot_s - offset):
            usec, q, x, y, z = att_pos_mocap_fields(frame, offset)
            self.out.mav.att_pos_mocap_send(usec, q, x, y, z)
            self.stats.poses_sent += 1


def open_links(source_address: str, to_address: str, *, system_id: int, component_id: int,
               timeout_s: float = 30.0) -> tuple[Any, Any]:
    """pymavlink connections: the firmware's spare link (in) and the stack's mocap port (out).

    A TCP port that refuses is tried again for ``timeout_s``: ArduCopter SITL opens SERIAL1 only
    once a client has connected to SERIAL0 (the stack).
    """
    os.environ.setdefault("MAVLINK20", "1")  # before pymavlink builds its first connection
    from pymavlink import mavutil  # type: ignore[import-untyped,unused-ignore]

    for address, flag in ((source_address, "--from"), (to_address, "--to")):
        if not address.startswith(("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")):
            raise ConfigError(flag, flag[2:], f"unsupported address '{address}'",
                              "use udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT")
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            vehicle = mavutil.mavlink_connection(source_address, source_system=system_id,
                                                 source_component=component_id, dialect="common",
                                                 autoreconnect=False, retries=0)
            break
        except ConnectionRefusedError:
            if time.monotonic() >= deadline:
                raise LinkTimeout(f"mocap bridge: {source_address} refused connections for {timeout_s:g} s "
                                  "(ArduCopter SITL: is a client connected to SERIAL0?)") from None
            time.sleep(0.5)
    out = mavutil.mavlink_connection(to_address, source_system=system_id, source_component=component_id,
                                     dialect="common")
    return vehicle, out


def add_arguments(parser: Any) -> None:
    """The ``sim-mocap-bridge`` options (an argparse parser)."""
    parser.add_argument("--autopilot", required=True, choices=SOURCES,
                        help="px4: PX4 SIH's HIL_STATE_QUATERNION; ardupilot: ArduCopter SITL's SIM_STATE")
    parser.add_argument("--instance", type=int, default=0, metavar="N",
                        help="firmware instance, for the default --from address")
    parser.add_argument("--from", dest="source_address", default=None, metavar="URL",
                        help="the firmware's spare link (default: PX4 udpin:127.0.0.1:19410+N, the SIH display "
                             "link; ArduCopter tcp:127.0.0.1:5762+10N, SERIAL1)")
    parser.add_argument("--to", dest="to_address", default="udpout:127.0.0.1:14600", metavar="URL",
                        help="the stack's mocap port (flight fly --pose-source mocap:udpin:0.0.0.0:14600)")
    parser.add_argument("--rate", type=float, default=50.0, metavar="HZ",
                        help="mocap frame rate (the truth is asked for at twice this)")
    parser.add_argument("--noise", type=float, default=0.002, metavar="M", help="position noise, std per axis")
    parser.add_argument("--attitude-noise", type=float, default=0.002, metavar="RAD", help="attitude noise, std per axis")
    parser.add_argument("--latency", type=float, default=0.010, metavar="S", help="capture to delivery, firmware time")
    parser.add_argument("--dropout-probability", type=float, default=0.0, metavar="P",
                        help="chance per frame that a random dropout starts")
    parser.add_argument("--dropout-mean", type=float, default=0.1, metavar="S", help="mean random dropout length")
    parser.add_argument("--dropout", action="append", default=[], metavar="START:DURATION",
                        help="a scheduled dropout, seconds after the first sample (repeatable; the seed's: 28:1 43:1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the noise and dropouts")
    parser.add_argument("--origin", default="first", metavar="first|home|LAT,LON,ALT",
                        help="world origin: the first sample (vehicle at 0,0,0), the autopilot's HOME_POSITION, "
                             "or a WGS84 point")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after this much firmware time (default: until SIGTERM or Ctrl-C)")
    parser.add_argument("--timeout", type=float, default=30.0, metavar="S",
                        help="longest wait for the firmware (first answer, and between two samples)")
    parser.add_argument("--system-id", type=int, default=1, metavar="ID", help="the bridge's MAVLink system id")


def bridge_from_args(args: Any) -> MocapBridge:
    """Build the bridge (and open its links) from parsed ``sim-mocap-bridge`` options."""
    windows = []
    for text in args.dropout:
        try:
            start, duration = (float(v) for v in text.split(":"))
        except ValueError:
            raise ConfigError("--dropout", "dropout", f"expected START:DURATION in seconds, got '{text}'",
                              "e.g. --dropout 28:1") from None
        if not (math.isfinite(start) and math.isfinite(duration) and start >= 0 and duration > 0):
            raise ConfigError("--dropout", "dropout", f"needs finite START >= 0 and DURATION > 0, got '{text}'",
                              "e.g. --dropout 28:1")
        windows.append((start, duration))
    for name, value in (("--from", args.source_address), ("--to", args.to_address)):
        if value is not None:
            _check_address(name, value)
    if args.source_address is None and args.instance < 0:
        raise ConfigError("--instance", "instance", f"must be >= 0, got {args.instance}", "e.g. --instance 0")
    try:
        config = MocapConfig(rate_hz=args.rate, position_noise_m=args.noise, attitude_noise_rad=args.attitude_noise,
                             latency_s=args.latency, dropout_probability=args.dropout_probability,
                             dropout_mean_s=args.dropout_mean, scheduled_dropouts=tuple(windows))
    except (TypeError, ValueError) as exc:
        text = str(exc)
        option = next((o for f, o in _MOCAP_OPTIONS.items() if f in text), "sim-mocap-bridge")
        raise ConfigError(option, "mocap", text, "see sim-mocap-bridge --help") from None
    if not 1 <= args.system_id <= 255:
        raise ConfigError("--system-id", "system_id", f"must be 1..255, got {args.system_id}", "e.g. --system-id 1")
    origin = parse_origin(args.origin)
    source = args.source_address or default_source_address(args.autopilot, args.instance)
    vehicle, out = open_links(source, args.to_address, system_id=args.system_id, component_id=197,
                              timeout_s=args.timeout)
    return MocapBridge(args.autopilot, vehicle, out, config, seed=args.seed, origin=origin, timeout_s=args.timeout)


# Which option set which field of the mocap model (for its errors).
_MOCAP_OPTIONS = {"rate_hz": "--rate", "position_noise_m": "--noise", "attitude_noise_rad": "--attitude-noise",
                  "latency_s": "--latency", "dropout_probability": "--dropout-probability",
                  "dropout_mean_s": "--dropout-mean", "scheduled_dropouts": "--dropout"}
_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")


def _check_address(option: str, url: str) -> None:
    """A link address must be SCHEME:HOST:PORT (pymavlink would read anything else as a log file)."""
    scheme, _, hostport = url.partition(":")
    host, _, port = hostport.rpartition(":")
    if scheme not in _SCHEMES or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(option, option[2:], f"cannot use '{url}'",
                          f"write {'|'.join(_SCHEMES)}:HOST:PORT, e.g. udpin:127.0.0.1:19410")


def build_parser() -> argparse.ArgumentParser:
    """The ``sim-mocap-bridge`` command line."""
    parser = argparse.ArgumentParser(
        prog="sim-mocap-bridge",
        description="Read PX4 SIH's HIL_STATE_QUATERNION or ArduCopter SITL's SIM_STATE, add mocap noise, latency "
                    "and dropouts, and send ATT_POS_MOCAP to the stack's mocap port (see sim_vehicle/mocap_bridge.py).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sim-mocap-bridge``: 0 when stopped, 2 bad options, 3 the firmware did not answer."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_number_options(parser, args)
        bridge = bridge_from_args(args)
    except ConfigError as exc:
        print(f"sim-mocap-bridge: error: {exc}", file=sys.stderr)
        return 2
    except LinkTimeout as exc:
        print(f"sim-mocap-bridge: error: {exc}", file=sys.stderr)
        return 3
    stopping: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: stopping.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stats = bridge.run(stop=lambda: bool(stopping), duration_s=args.duration)
    except LinkTimeout as exc:
        print(f"sim-mocap-bridge: error: {exc}", file=sys.stderr)
        return 3
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    o = stats.origin
    where = "none" if o is None else f"{o.lat_deg:.7f}, {o.lon_deg:.7f}, {o.alt_m:.3f} m"
    print(f"sim-mocap-bridge: {stats.truth_samples} truth samples, {stats.poses_sent} poses sent, origin {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
