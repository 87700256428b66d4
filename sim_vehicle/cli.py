"""``sim-vehicle``: run the bundled quadrotor emulator as a MAVLink endpoint over UDP."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import signal
import sys
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any

from flight.errors import ConfigError
from flight.files import bundled_vehicle_names, check_number_options, load_vehicle
from flight.mavlink.signing import load_signing_key
from flight.mavlink.transport import BUSY_POLL_AVAILABLE, UdpTransport, parse_address
from sim_vehicle.autopilot import AutopilotConfig
from sim_vehicle.estimate import EstimateErrorConfig
from sim_vehicle.faults import add_link_options, link_config_from_args
from sim_vehicle.firmware_models import firmware_model
from sim_vehicle.mocap import MocapConfig
from sim_vehicle.physics_kernel import compile_kernels
from sim_vehicle.server import EmulatorConfig, EmulatorServer, VehicleSim
from sim_vehicle.vehicle_faults import VehicleFaults

__all__ = ["build_parser", "main"]


def _triple(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got '{text}'") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers X,Y,Z, got '{text}'")
    return values[0], values[1], values[2]


def _window(text: str) -> tuple[float, float]:
    start, _, duration = text.partition(":")
    try:
        window = (float(start), float(duration))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:DURATION in seconds, got '{text}'") from None
    if not (math.isfinite(window[0]) and math.isfinite(window[1]) and window[0] >= 0 and window[1] > 0):
        raise argparse.ArgumentTypeError(f"a window needs finite START >= 0 and DURATION > 0, got '{text}'")
    return window


def _mav_cmd(text: str) -> int:
    try:
        command = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a MAV_CMD id (e.g. 176 for DO_SET_MODE), got '{text}'") from None
    if not 0 <= command <= 65535:
        raise argparse.ArgumentTypeError(f"a MAV_CMD id is 0..65535, got '{text}'")
    return command


def _fault(shape: str, *, ranges: tuple[tuple[float, float, str], ...]) -> Callable[[str], tuple[float, ...]]:
    """An option parser for a fault written ``shape`` (e.g. ``T:DX,DY,DZ``): its numbers, in order,
    the first ``len(ranges)`` of them each within ``(low, high, description)``."""
    count = len(shape.replace(",", ":").split(":"))

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.replace(",", ":").split(":"))
        except ValueError:
            values = ()
        if len(values) != count or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"expected {shape} ({count} finite numbers), got '{text}'")
        for value, (low, high, what) in zip(values, ranges, strict=False):
            if not low <= value <= high:
                raise argparse.ArgumentTypeError(f"{what}, got '{text}'")
        return values

    return parse


_AT = (0.0, math.inf, "the time must be >= 0 s")
_OUTLIERS = _fault("P:SIZE_M", ranges=((0.0, 1.0, "P must be in [0, 1]"), (0.0, math.inf, "SIZE_M must be >= 0")))
_JUMP = _fault("T:DX,DY,DZ", ranges=(_AT,))
_FREEZE = _fault("START:DURATION", ranges=(_AT, (1e-9, math.inf, "DURATION must be > 0 s")))
_LATENCY_STEP = _fault("T:S", ranges=(_AT, (0.0, math.inf, "S must be >= 0 s")))
_RATE_STEP = _fault("T:HZ", ranges=(_AT, (1.0, 500.0, "HZ must be in [1, 500] and at most --mocap-rate")))
_PAYLOAD = _fault("T:KG", ranges=(_AT, (1e-9, math.inf, "KG must be > 0")))
_GUST = _fault("START:DURATION:FX,FY,FZ", ranges=(_AT, (1e-9, math.inf, "DURATION must be > 0 s")))
_ATTITUDE_ERROR = _fault("T:ROLL_DEG,PITCH_DEG", ranges=(_AT, (-20.0, 20.0, "ROLL_DEG must be within 20 deg"),
                                                         (-20.0, 20.0, "PITCH_DEG must be within 20 deg")))
_BODY_OFFSET = _fault("ROLL_DEG,PITCH_DEG,YAW_DEG", ranges=((-20.0, 20.0, "ROLL_DEG must be within 20 deg"),
                                                            (-20.0, 20.0, "PITCH_DEG must be within 20 deg"),
                                                            (-20.0, 20.0, "YAW_DEG must be within 20 deg")))
_WEAK_MOTOR = _fault("INDEX:SCALE", ranges=((0.0, 3.0, "INDEX must be 0, 1, 2 or 3"),
                                            (1e-9, 1.0, "SCALE must be in (0, 1]")))


# Faster physics than this would spend minutes of wall time on one simulated second.
_MAX_PHYSICS_RATE_HZ = 100_000.0


def build_parser() -> argparse.ArgumentParser:
    """The ``sim-vehicle`` argument parser (every option documented in ``--help``)."""
    parser = argparse.ArgumentParser(
        prog="sim-vehicle",
        description=(
            "Quadrotor emulator speaking MAVLink 2 over UDP with PX4 conventions: HEARTBEAT, "
            "arming and OFFBOARD over COMMAND_LONG, SET_ATTITUDE_TARGET (attitude + normalized thrust), "
            "a setpoint-loss failsafe, autopilot telemetry, and motion-capture poses (ATT_POS_MOCAP) "
            "with noise, latency and dropouts. It serves several MAVLink peers at once, as PX4 SITL does: "
            "telemetry to every peer that has spoken, commands from any (answered to it), the offboard "
            "setpoint stream from the first peer that sends one."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--listen", default="127.0.0.1:14540", metavar="HOST:PORT",
                        help="UDP address to listen on (port 0 picks a free port; the chosen one is printed)")
    parser.add_argument("--vehicle", default="nano", metavar="NAME|FILE",
                        help=f"vehicle profile: one of {', '.join(bundled_vehicle_names())} or a YAML file")
    parser.add_argument("--mass", type=float, default=None, metavar="KG",
                        help="true mass of the emulated vehicle, if it differs from the profile's")
    parser.add_argument("--lockstep", action="store_true",
                        help="lockstep mode: the emulator is the time master and waits for the peer's TIMESYNC "
                             "reply after every tick (otherwise: real time)")
    parser.add_argument("--speed", default="1", metavar="FACTOR|max",
                        help="real-time factor; 'max' (lockstep only) runs as fast as the peer answers")
    parser.add_argument("--lockstep-timeout", type=float, default=0.5, metavar="S",
                        help="longest wall-clock wait for the peer's reply to one lockstep tick")
    parser.add_argument("--busy-poll", type=float, default=0.0, metavar="S",
                        help="poll the socket for up to S seconds before sleeping when waiting for a datagram "
                             "(keeps a core busy; for lockstep as fast as possible with a core to spare, "
                             "the peer polling too)")
    parser.add_argument("--physics-rate", type=float, default=1000.0, metavar="HZ",
                        help="fixed integration rate (>= 500, a whole multiple of the mocap rate)")
    parser.add_argument("--mocap-rate", type=float, default=100.0, metavar="HZ",
                        help="ATT_POS_MOCAP rate (1-500); also the communication tick rate")
    parser.add_argument("--mocap-noise", type=float, default=0.002, metavar="M",
                        help="position noise, standard deviation per axis")
    parser.add_argument("--mocap-attitude-noise", type=float, default=0.002, metavar="RAD",
                        help="attitude noise, standard deviation")
    parser.add_argument("--mocap-latency", type=float, default=0.010, metavar="S",
                        help="delay between capture and delivery of a pose")
    parser.add_argument("--dropout-probability", type=float, default=0.0, metavar="P",
                        help="chance per pose that a random dropout burst starts")
    parser.add_argument("--dropout-mean", type=float, default=0.1, metavar="S",
                        help="mean length of a random dropout burst")
    parser.add_argument("--dropout", type=_window, action="append", default=[], metavar="START:DURATION",
                        help="scheduled pose dropout window in simulated seconds (repeatable), e.g. 28:0.4")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw (same seed, same run)")
    parser.add_argument("--start", type=_triple, default=(0.0, 0.0, 0.0), metavar="X,Y,Z",
                        help="initial ENU position of the vehicle, m")
    parser.add_argument("--start-yaw", type=float, default=None, metavar="RAD",
                        help="initial ENU yaw (default 0; a firmware model's own, see --firmware-model)")
    parser.add_argument("--setpoint-timeout", type=float, default=1.0, metavar="S",
                        help="COM_OF_LOSS_T: setpoint age that ends OFFBOARD and starts the land failsafe")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after this much simulated time (default: run until stopped)")
    parser.add_argument("--autopilot", default="px4", choices=["px4", "ardupilot"],
                        help="autopilot flavour: PX4 (OFFBOARD, normalized thrust) or ArduCopter (GUIDED_NOGPS, "
                             "climb-rate thrust unless GUID_OPTIONS bit 3, GUID_TIMEOUT, the GCS failsafe "
                             "FS_GCS_ENABLE, streams only when asked)")
    parser.add_argument("--firmware-model", default="auto", choices=["auto", "off"],
                        help="auto: with --vehicle px4_sih under --autopilot px4, or arducopter_sitl under ardupilot, "
                             "also emulate what that firmware does beyond its airframe (its estimate's error as "
                             "LOCAL_POSITION_NED, the thrust it really hovers at, its attitude loop's speed, its "
                             "estimator start-up; sim_vehicle/firmware_models.py); off: the airframe alone")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="MAVLink 2 signing: sign everything, reject and count unsigned or wrongly signed packets "
                             "(32 raw bytes, 64 hex digits or a passphrase)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="set an autopilot parameter at boot (repeatable), e.g. GUID_OPTIONS=8")
    parser.add_argument("--estimator-delay", type=float, default=None, metavar="S",
                        help="simulated time before the estimator converges and arming is allowed "
                             "(default 0 for px4, 5 for ardupilot)")
    parser.add_argument("--deny-arming", default="", metavar="REASON",
                        help="fault injection: refuse every arm command with this pre-arm reason")
    parser.add_argument("--deny-mode", default="", metavar="REASON",
                        help="fault injection: refuse OFFBOARD / GUIDED(_NOGPS) with this reason")
    parser.add_argument("--lose-ack", type=_mav_cmd, action="append", default=[], metavar="MAV_CMD",
                        help="fault injection: never send the COMMAND_ACK of this command id (repeatable), "
                             "e.g. 176 DO_SET_MODE, 400 COMPONENT_ARM_DISARM; the command still acts")
    parser.add_argument("--link-outage", type=_window, action="append", default=[], metavar="START:DURATION",
                        help="fault injection: drop all traffic both ways in this simulated window (repeatable)")
    add_link_options(parser)
    faults = parser.add_argument_group(
        "mocap and vehicle faults", "seeded by --seed; times are simulated seconds from the start; every one counted "
        "in the statistics printed at the end")
    faults.add_argument("--mocap-outliers", type=_OUTLIERS, default=None, metavar="P:SIZE_M",
                        help="chance per frame of a wild sample SIZE_M away in a random direction")
    faults.add_argument("--mocap-jump", type=_JUMP, action="append", default=[], metavar="T:DX,DY,DZ",
                        help="from T on every sample is offset by DX,DY,DZ metres, ENU (repeatable; they add up)")
    faults.add_argument("--mocap-freeze", type=_FREEZE, action="append", default=[], metavar="START:DURATION",
                        help="a stuck tracker: the last pose repeated with fresh timestamps (repeatable)")
    faults.add_argument("--mocap-latency-step", type=_LATENCY_STEP, action="append", default=[], metavar="T:S",
                        help="the mocap latency becomes S from T (repeatable)")
    faults.add_argument("--mocap-rate-step", type=_RATE_STEP, action="append", default=[], metavar="T:HZ",
                        help="the mocap frame rate becomes HZ (at most --mocap-rate, the tick rate) from T (repeatable)")
    faults.add_argument("--mocap-body-offset", type=_BODY_OFFSET, default=None, metavar="ROLL_DEG,PITCH_DEG,YAW_DEG",
                        help="the markers' frame set off the vehicle's axes: every mocap attitude is the true one "
                             "turned by this body-frame rotation vector (the position stays the vehicle's); write "
                             "--mocap-body-offset=-3,1.5,0 when the first angle is negative")
    faults.add_argument("--estimate-freeze", type=_FREEZE, action="append", default=[], metavar="START:DURATION",
                        help="the autopilot's horizontal estimate (LOCAL_POSITION_NED, ODOMETRY) holds still and "
                             "reports no horizontal velocity, whatever the vehicle does (repeatable)")
    faults.add_argument("--estimate-reset", type=_JUMP, action="append", default=[], metavar="T:DX,DY,DZ",
                        help="from T on the autopilot's estimate (LOCAL_POSITION_NED, ODOMETRY) is moved by this much "
                             "more (ENU, m) in one step, its velocity not: an estimator reset (repeatable; write "
                             "--estimate-reset=T:-0.5,0,0 when a value is negative)")
    faults.add_argument("--attitude-error", type=_ATTITUDE_ERROR, action="append", default=[],
                        metavar="T:ROLL_DEG,PITCH_DEG",
                        help="from T on the autopilot's attitude estimate is tilted this much about the world's x and "
                             "y (its loop holds the setpoint on it; ATTITUDE reports it, the mocap the truth), as "
                             "PX4's EKF2 trades its accelerometer bias against its tilt (repeatable; the latest holds)")
    faults.add_argument("--payload", type=_PAYLOAD, action="append", default=[], metavar="T:KG",
                        help="that much mass attached at T (repeatable)")
    faults.add_argument("--gust", type=_GUST, action="append", default=[], metavar="START:DURATION:FX,FY,FZ",
                        help="a force of FX,FY,FZ newtons, world ENU, over that window (repeatable)")
    faults.add_argument("--weak-motor", type=_WEAK_MOTOR, default=None, metavar="INDEX:SCALE",
                        help="motor INDEX (0 front-right, 1 rear-left, 2 front-left, 3 rear-right) gives SCALE "
                             "of its thrust throughout")
    parser.add_argument("--battery", type=int, default=95, metavar="PCT", help="battery charge reported in SYS_STATUS")
    parser.add_argument("--mocap-to", default=None, metavar="HOST:PORT",
                        help="send ATT_POS_MOCAP to this UDP address (a separate mocap system) instead of the vehicle link")
    parser.add_argument("--gcs-to", default=None, metavar="HOST:PORT",
                        help="a GCS link, as PX4 SITL's to 14550: telemetry at a ground station's rates sent to this "
                             "UDP address from its own port from the start, commands taken from it "
                             "(e.g. 127.0.0.1:14550 for QGroundControl or MAVProxy --master udpin:127.0.0.1:14550)")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return parser


def _params(items: list[str]) -> tuple[tuple[str, float], ...]:
    out = []
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out.append((name.strip().upper(), float(value)))
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise ConfigError("--param", "param", f"expected NAME=VALUE, got '{item}'", "write e.g. --param GUID_OPTIONS=8")
    return tuple(out)


def _mocap_faults(args: argparse.Namespace) -> dict[str, Any]:
    """The MocapConfig fault fields of the options (validated against the base rate)."""
    for t, hz in args.mocap_rate_step:
        if hz > args.mocap_rate:
            raise ConfigError("--mocap-rate-step", "mocap_rate_step",
                              f"{t:g}:{hz:g} asks for more than the base rate --mocap-rate {args.mocap_rate:g} Hz "
                              "(the tick rate)", "step down from --mocap-rate, or raise --mocap-rate")
    p, size = args.mocap_outliers if args.mocap_outliers is not None else (0.0, 0.0)
    return {
        "outlier_probability": p,
        "outlier_size_m": size,
        "jumps": tuple(args.mocap_jump),
        "freezes": tuple(args.mocap_freeze),
        "latency_steps": tuple(args.mocap_latency_step),
        "rate_steps": tuple(args.mocap_rate_step),
        "body_offset_rad": tuple(math.radians(a) for a in args.mocap_body_offset)
        if args.mocap_body_offset is not None else (0.0, 0.0, 0.0),
    }


def _vehicle_faults(args: argparse.Namespace) -> VehicleFaults:
    weak = None
    if args.weak_motor is not None:
        index, scale = args.weak_motor
        if index != int(index):
            raise ConfigError("--weak-motor", "weak_motor", f"INDEX must be a whole number 0-3, got {index:g}",
                              "write e.g. --weak-motor 2:0.85")
        weak = (int(index), scale)
    return VehicleFaults(payloads=tuple(args.payload), gusts=tuple(args.gust), weak_motor=weak)


def _weak_motor_text(faults: VehicleFaults) -> str:
    return "none" if faults.weak_motor is None else f"{faults.weak_motor[0]} at {faults.weak_motor[1]:g}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sim-vehicle``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="sim-vehicle: %(levelname)s %(message)s")
    try:
        mode, host, port = parse_address(args.listen, source="--listen")
        try:
            vehicle = load_vehicle(args.vehicle)
        except ConfigError as exc:
            inner = f"{exc.source}: {exc.field}" if exc.field and exc.field != "vehicle" else exc.source
            raise ConfigError("--vehicle", "vehicle", f"{inner}: {exc.problem}", exc.fix) from exc
        # The hover-thrust parameter is what a user configured for the nominal frame,
        # not the true mass's: the offboard side reads it and must still meet --mass.
        nominal_hover = vehicle.hover_thrust
        key = load_signing_key(args.signing_key) if args.signing_key else None
        model = firmware_model(args.autopilot, vehicle.name) if args.firmware_model == "auto" else None
        if model is not None:
            vehicle = model.airframe(vehicle)
            if model.hover_thrust_param is not None:
                nominal_hover = model.hover_thrust_param
        if args.mass is not None:
            if not args.mass > 0:
                raise ConfigError("--mass", "mass", f"must be > 0, got {args.mass}", "give the true mass in kg")
            vehicle = vehicle.with_mass(args.mass)
        speed: float | None
        if args.speed == "max":
            if not args.lockstep:
                raise ConfigError("--speed", "speed", "'max' needs --lockstep", "add --lockstep or give a factor")
            speed = None
        else:
            try:
                speed = float(args.speed)
            except ValueError:
                raise ConfigError("--speed", "speed", f"'{args.speed}' is not a number", "give e.g. 1 or max") from None
            if not (math.isfinite(speed) and speed > 0):
                raise ConfigError("--speed", "speed", f"must be a finite number > 0, got {speed}", "give e.g. 1")
        if not (math.isfinite(args.busy_poll) and 0.0 <= args.busy_poll <= 1.0):
            raise ConfigError("--busy-poll", "busy_poll", f"must be between 0 and 1 s, got {args.busy_poll}",
                              "give e.g. 0.001, or 0 to sleep while waiting")
        if args.busy_poll and not BUSY_POLL_AVAILABLE:
            raise ConfigError("--busy-poll", "busy_poll", "busy polling needs MSG_DONTWAIT, which this platform lacks",
                              "leave --busy-poll out")
        # Every other number: finite, and not negative but for the yaw (the checks above say more).
        check_number_options(parser, args, may_be_negative={"start_yaw"})
        if args.physics_rate > _MAX_PHYSICS_RATE_HZ:
            raise ConfigError("--physics-rate", "physics_rate", f"must be <= {_MAX_PHYSICS_RATE_HZ:g} Hz, got {args.physics_rate:g}",
                              "give e.g. 1000 (a whole multiple of the mocap rate)")
        mocap = MocapConfig(
            rate_hz=args.mocap_rate,
            position_noise_m=args.mocap_noise,
            attitude_noise_rad=args.mocap_attitude_noise,
            latency_s=args.mocap_latency,
            dropout_probability=args.dropout_probability,
            dropout_mean_s=args.dropout_mean,
            scheduled_dropouts=tuple(args.dropout),
            **_mocap_faults(args),
        )
        config = EmulatorConfig(
            vehicle=vehicle,
            physics_rate_hz=args.physics_rate,
            mocap=mocap,
            autopilot=AutopilotConfig(
                offboard_loss_timeout_s=args.setpoint_timeout,
                hover_thrust=nominal_hover,
                deny_arming=args.deny_arming,
                deny_mode=args.deny_mode,
                estimator_ready_s=args.estimator_delay if args.estimator_delay is not None
                else model.estimator_ready_s if model is not None and model.estimator_ready_s is not None
                else (5.0 if args.autopilot == "ardupilot" else 0.0),
                params=_params(args.param),
                spool_delay_s=model.spool_delay_s if model is not None else 0.0,
                spool_time_s=model.spool_time_s if model is not None else 0.0,
            ),
            flavour=args.autopilot,
            signing_key=key,
            link_outages=tuple(args.link_outage),
            link_faults=link_config_from_args(args),
            battery_pct=args.battery,
            vehicle_faults=_vehicle_faults(args),
            estimate=dataclasses.replace(model.estimate if model is not None else EstimateErrorConfig(),
                                         freezes=tuple(args.estimate_freeze), resets=tuple(args.estimate_reset)),
            control_delay_s=model.control_delay_s if model is not None else 0.0,
            thrust_delayed=model.thrust_delayed if model is not None else True,
            lost_acks=tuple(args.lose_ack),
            liftoff_speed_m_s=model.liftoff_speed_m_s if model is not None else 0.0,
            sensor_smoothing_s=model.sensor_smoothing_s if model is not None else 0.0,
            input_shaping_s=model.input_shaping_s if model is not None else 0.0,
            input_accel_max_rad_s2=model.input_accel_max_rad_s2 if model is not None else (0.0, 0.0, 0.0),
            attitude_gains=model.attitude_gains(vehicle) if model is not None else None,
            attitude_errors=tuple((t, math.radians(roll), math.radians(pitch)) for t, roll, pitch in args.attitude_error),
            seed=args.seed,
            start_position_m=args.start,
            start_yaw_rad=args.start_yaw if args.start_yaw is not None
            else model.start_yaw_rad if model is not None else 0.0,
        )
        config.steps_per_tick  # validates the rates  # noqa: B018
        VehicleSim(config)  # validates the parameters
        mocap_transport = None
        if args.mocap_to is not None:
            _, mhost, mport = parse_address(args.mocap_to, source="--mocap-to")
            mocap_transport = UdpTransport.connect(mhost, mport)
        gcs_transport = None
        if args.gcs_to is not None:
            _, ghost, gport = parse_address(args.gcs_to, source="--gcs-to")
            gcs_transport = UdpTransport.connect(ghost, gport)
    except (ConfigError, ValueError) as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    try:
        # With signing, the first correctly signed packet picks the peer (the server locks it).
        transport = UdpTransport.listen(host, port, keep_first_peer=key is None, serve_others=True)
        transport.busy_poll_s = args.busy_poll
    except OSError as exc:
        print(f"sim-vehicle: error: cannot listen on {args.listen}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    server = EmulatorServer(
        transport, config, lockstep=args.lockstep, speed=speed,
        lockstep_timeout_s=args.lockstep_timeout, duration_s=args.duration, mocap_transport=mocap_transport,
        gcs_transport=gcs_transport,
    )

    def stop(signum: int, frame: FrameType | None) -> None:
        server.stop_requested = True

    # Compile (or load from numba's cache) the physics kernels before announcing
    # the port, so the first tick does not stall a peer that is already waiting.
    compile_kernels()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    bound_host, bound_port = transport.local_address
    gcs = ""
    if gcs_transport is not None:
        gcs_host, gcs_port = gcs_transport.local_address
        gcs = f", GCS link {gcs_host}:{gcs_port} -> {args.gcs_to}"
    print(f"sim-vehicle listening on {bound_host}:{bound_port} ({'lockstep' if args.lockstep else 'real time'}, "
          f"vehicle {vehicle.name}, {vehicle.mass_kg} kg, autopilot {args.autopilot}"
          f"{', firmware model' if model is not None else ''}"
          f"{', signed' if key else ''}{gcs})", flush=True)
    del mode
    try:
        stats = server.run()
    finally:
        transport.close()
        if gcs_transport is not None:
            gcs_transport.close()
    print(f"sim-vehicle stopped at t={server.sim.time_s:.3f} s: {stats.ticks} ticks, {stats.poses_sent} poses, "
          f"{stats.packets_received} packets in, {stats.bad_packets} bad, {stats.lockstep_timeouts} lockstep timeouts, "
          f"{stats.unsigned_rejected} unsigned rejected, {stats.bad_signatures} wrongly signed, "
          f"{stats.vision_received} vision poses in, {stats.peers} peers, {stats.ignored_setpoints} setpoints from "
          f"other peers ignored, {stats.gcs_packets} GCS-link packets in", flush=True)
    print(f"sim-vehicle rejected: {stats.foreign_packets} addressed elsewhere, {stats.unknown_packets} unknown ids, "
          f"{stats.rejected_attitudes} setpoints with a NaN or non-unit quaternion, {stats.rejected_thrusts} with a "
          f"NaN or out-of-range thrust, {stats.rejected_commands} commands with absurd parameters (DENIED), "
          f"{stats.rejected_params} parameter sets; {stats.unhandled_packets} packets not acted on; "
          f"{stats.acks_lost} COMMAND_ACKs lost (--lose-ack)", flush=True)
    if config.link_faults.active:
        print(f"sim-vehicle link faults {config.link_faults.describe()}: up {stats.link_up.describe()}; "
              f"down {stats.link_down.describe()}", flush=True)
    server.sim.count_faults(stats)
    print(f"sim-vehicle faults: mocap {stats.mocap_dropped} dropped, {stats.mocap_outliers} outliers, "
          f"{stats.mocap_jumped} jumped, {stats.mocap_frozen} frozen, {stats.mocap_latency_stepped} latency-stepped, "
          f"{stats.mocap_rate_skipped} rate-skipped; vehicle {stats.payloads_attached} payloads attached, "
          f"{stats.gust_steps} gust steps, weak motor {_weak_motor_text(config.vehicle_faults)}; "
          f"{server.sim.frozen_estimate.frames} estimates frozen", flush=True)
    ap, state = server.sim.autopilot, server.sim.state
    print(f"sim-vehicle final state: {'armed' if ap.armed else 'disarmed'}, "
          f"{'on the ground' if state.on_ground else 'in the air'}, z={state.position_m[2]:.3f} m, "
          f"max z={server.max_height_m:.3f} m, custom_mode {ap.custom_mode}", flush=True)
    for t, text in ap.events:
        print(f"sim-vehicle event t={t:.3f} {text}", flush=True)
    return 0
