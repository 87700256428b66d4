"""What the emulated autopilot sends unasked: telemetry streams per link, mocap poses, STATUSTEXT.

A :class:`Link` is one MAVLink link of the emulator: its codec (sequence,
signing), its outbox and its telemetry schedule, as both autopilots keep
rates per link.  :class:`Telemetry` fills the links' outboxes each tick; the
server sends them.  Telemetry leaves with the ticks, so no stream runs faster
than the tick rate.

The per-tick streams (:data:`STREAM_IDS`) are built as wire-order tuples
(:mod:`sim_vehicle.messages`); the rare ones as pymavlink messages.
Coordinates go out in NED/FRD, converted from the simulation's ENU/FLU.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

from flight.frames import Vector3, enu_to_ned, euler_from_quaternion, quaternion_enu_flu_to_ned_frd
from flight.mavlink.signing import configure_signing
from sim_vehicle.messages import MessageCodec

if TYPE_CHECKING:
    from flight.mavlink.transport import UdpTransport
    from sim_vehicle.emulator import EmulatorConfig, EmulatorStats, VehicleSim
    from sim_vehicle.mocap import PoseSample

__all__ = ["MESSAGE_IDS", "STREAM_IDS", "Link", "Telemetry"]

MESSAGE_IDS = {"HEARTBEAT": 0, "SYS_STATUS": 1, "ATTITUDE": 30, "ATTITUDE_QUATERNION": 31, "LOCAL_POSITION_NED": 32,
               "BATTERY_STATUS": 147, "EXTENDED_SYS_STATE": 245, "ODOMETRY": 331}
"""The streams a peer may ask for (MAV_CMD_SET_MESSAGE_INTERVAL), by name."""

STREAM_IDS = (0, 1, 31, 32, 111, 138, 245)
"""Messages built as wire-order tuples: the default streams, TIMESYNC and the mocap pose."""

_MAV_TYPE_QUADROTOR = 2
# SYS_STATUS sensor bits: gyro, accel, mag, baro, vision position, attitude, z, xy control, motors, prearm.
_PREARM = 268435456
_SENSORS = 1 | 2 | 4 | 8 | 128 | 1024 | 2048 | 4096 | 32768 | _PREARM
_MOCAP_COMPONENT = 197


class Link:
    """One MAVLink link of the emulator: its codec (sequence, signing), outbox and telemetry schedule.

    Parameters
    ----------
    config:
        The emulator run (ids, signing key).
    component_id:
        The component the link's packets come from.
    streams:
        The link's telemetry before anyone asks, ``(name, rate_hz)``.
    msg_ids:
        The codec's table (:class:`sim_vehicle.messages.MessageCodec`).
    """

    __slots__ = ("codec", "next_due", "next_send", "outbox", "periods", "streams")

    def __init__(self, config: EmulatorConfig, component_id: int, streams: tuple[tuple[str, float], ...],
                 msg_ids: tuple[int, ...]) -> None:
        mav = mavlink2.MAVLink(None, srcSystem=config.system_id, srcComponent=component_id)
        mav.robust_parsing = True
        if config.signing_key is not None:
            # PX4 accepts an unsigned HEARTBEAT; everything else must be signed.
            configure_signing(mav, config.signing_key, allow_unsigned=lambda mav, msg_id: msg_id == 0)
        self.codec = MessageCodec(mav, msg_ids)
        self.streams = streams
        self.outbox: list[bytes] = []
        self.next_send: dict[str, float] = {name: 0.0 for name, _ in streams}
        self.periods = {name: 1.0 / rate for name, rate in streams}
        self.next_due = min(self.next_send.values(), default=math.inf)  # the earliest of next_send

    def set_rate(self, name: str, rate_hz: float, now_s: float, tick_s: float) -> None:
        """Stream ``name`` at ``rate_hz`` from ``now_s`` on (0 or less: stop it); at most once a tick."""
        if rate_hz <= 0:
            self.periods.pop(name, None)
            self.next_send.pop(name, None)
            self.next_due = min(self.next_send.values(), default=math.inf)
            return
        self.periods[name] = max(1.0 / rate_hz, tick_s)
        self.next_send.setdefault(name, now_s)
        self.next_due = min(self.next_send.values())


class Telemetry:
    """The telemetry of every link, the mocap poses and the autopilot's STATUSTEXTs, queued per tick.

    Parameters
    ----------
    sim:
        The simulated vehicle whose state is reported.
    links:
        The vehicle link first, then the GCS link if there is one.
    stats:
        The run's counters (``poses_sent``).
    mocap_transport:
        Where ATT_POS_MOCAP goes instead of the vehicle link (a separate mocap system).
    """

    def __init__(self, sim: VehicleSim, links: tuple[Link, ...], stats: EmulatorStats,
                 mocap_transport: UdpTransport | None = None) -> None:
        config = sim.config
        self._sim = sim
        self._config = config
        self._links = links
        self._stats = stats
        self._mocap_transport = mocap_transport
        self._mocap = MessageCodec(
            mavlink2.MAVLink(None, srcSystem=config.system_id, srcComponent=_MOCAP_COMPONENT), (138,))
        # ATT_POS_MOCAP carries the mocap model's own noise as its covariance (upper
        # triangle of the 6x6 pose covariance, row-major: x, y, z, roll, pitch, yaw).
        pv, av = config.mocap.position_noise_m ** 2, config.mocap.attitude_noise_rad ** 2
        covariance = [0.0] * 21
        for index, variance in zip((0, 6, 11, 15, 18, 20), (pv, pv, pv, av, av, av), strict=True):
            covariance[index] = variance
        self._covariance = tuple(covariance)
        self._streams: dict[str, Callable[[MessageCodec, float], bytes]] = {
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "LOCAL_POSITION_NED": self._local_position_ned,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "SYS_STATUS": self._sys_status,
            "HEARTBEAT": self._heartbeat,
            "ATTITUDE": self._attitude,
            "BATTERY_STATUS": self._battery_status,
            "ODOMETRY": self._odometry,
        }

    def queue_tick(self) -> None:
        """Queue what the vehicle link sends after a tick: new poses, STATUSTEXTs, streams due."""
        sim = self._sim
        t = sim.time_s
        poses = sim.mocap.due(t)
        if poses:
            self._queue_poses(poses)
        if sim.autopilot.statustexts:
            self.queue_statustexts()
        main = self._links[0]
        if t + 1e-9 >= main.next_due:
            self.queue_due(main, t)

    def queue_due(self, link: Link, t: float) -> None:
        """Queue the streams of ``link`` due at ``t``, s."""
        next_send, periods = link.next_send, link.periods
        outbox, codec, streams = link.outbox, link.codec, self._streams
        for name, next_t in next_send.items():
            if t + 1e-9 >= next_t:
                next_send[name] = next_t + periods[name]
                outbox.append(streams[name](codec, t))
        link.next_due = min(next_send.values(), default=math.inf)

    def queue_statustexts(self) -> None:
        """The autopilot's STATUSTEXTs, to every link (whoever's command caused them)."""
        texts = self._sim.autopilot.statustexts
        for severity, text in texts:
            for link in self._links:
                codec = link.codec
                link.outbox.append(codec.pack_message(codec.mav.statustext_encode(severity, text.encode()[:50])))
        texts.clear()

    def _queue_poses(self, poses: list[PoseSample]) -> None:
        covariance = self._covariance
        mocap_transport = self._mocap_transport
        codec = self._links[0].codec if mocap_transport is None else self._mocap
        out = self._links[0].outbox if mocap_transport is None else []
        for pose in poses:
            x, y, z = enu_to_ned(pose.position_m)
            stamp = round(pose.capture_time_s * 1e6)
            # time_usec, q[4], x, y, z, covariance[21]
            out.append(codec.pack(138, stamp, *quaternion_enu_flu_to_ned_frd(pose.attitude), x, y, z, *covariance))
        self._stats.poses_sent += len(poses)
        if out and mocap_transport is not None:
            # A separate mocap system: its own port, sent before the tick that follows it.
            mocap_transport.send(b"".join(out))

    # ------------------------------------------------------------ the streams
    def _attitude_quaternion(self, codec: MessageCodec, t: float) -> bytes:
        s = self._sim.state
        p, q, r = s.angular_velocity_rad_s
        qw, qx, qy, qz = quaternion_enu_flu_to_ned_frd(self._sim.reported_attitude())
        # time_boot_ms, q1..q4, rollspeed, pitchspeed, yawspeed, repr_offset_q[4]
        return codec.pack(31, int(t * 1000.0), qw, qx, qy, qz, p, -q, -r, 0.0, 0.0, 0.0, 0.0)

    def _estimate(self) -> tuple[Vector3, Vector3]:
        """Position and velocity as the autopilot's estimator reports them (ENU)."""
        s = self._sim.sensed_state
        error = self._sim.estimate
        if error is None:
            return s.position_m, s.velocity_m_s
        (px, py, pz), (vx, vy, vz) = s.position_m, s.velocity_m_s
        yaw = euler_from_quaternion(s.attitude)[2] if error.config.body_frame else 0.0
        (ex, ey, ez), (ux, uy, uz) = error.in_world(yaw)
        position, velocity = (px + ex, py + ey, pz + ez), (vx + ux, vy + uy, vz + uz)
        if error.config.resets:
            dx, dy, dz = error.config.reset_offset(self._sim.time_s)
            position = (position[0] + dx, position[1] + dy, position[2] + dz)
        if error.config.freezes:
            now = self._sim.time_s
            return self._sim.frozen_estimate.apply(error.config.frozen(now), position, velocity, now)
        return position, velocity

    def _local_position_ned(self, codec: MessageCodec, t: float) -> bytes:
        position, velocity = self._estimate()
        x, y, z = enu_to_ned(position)
        vx, vy, vz = enu_to_ned(velocity)
        return codec.pack(32, int(t * 1000.0), x, y, z, vx, vy, vz)  # time_boot_ms, x, y, z, vx, vy, vz

    def _extended_sys_state(self, codec: MessageCodec, t: float) -> bytes:
        return codec.pack(245, 0, self._sim.autopilot.landed_state)  # vtol_state, landed_state

    def _sys_status(self, codec: MessageCodec, t: float) -> bytes:
        health = _SENSORS if self._sim.autopilot.armable(t) else _SENSORS & ~_PREARM
        # present, enabled, health, load, voltage, current, drop rate, errors x5, remaining, extended x3
        return codec.pack(1, _SENSORS, _SENSORS, health, 250, 16200, -1, 0, 0, 0, 0, 0, 0,
                          self._config.battery_pct, 0, 0, 0)

    def _heartbeat(self, codec: MessageCodec, t: float) -> bytes:
        ap = self._sim.autopilot
        # custom_mode, type, autopilot, base_mode, system_status, mavlink_version
        return codec.pack(0, ap.custom_mode, _MAV_TYPE_QUADROTOR, ap.mav_autopilot, ap.base_mode, ap.system_status, 3)

    def _attitude(self, codec: MessageCodec, t: float) -> bytes:
        s = self._sim.state
        roll, pitch, yaw = euler_from_quaternion(quaternion_enu_flu_to_ned_frd(self._sim.reported_attitude()))
        p, q, r = s.angular_velocity_rad_s
        return codec.pack_message(codec.mav.attitude_encode(int(t * 1000.0), roll, pitch, yaw, p, -q, -r))

    def _battery_status(self, codec: MessageCodec, t: float) -> bytes:
        return codec.pack_message(codec.mav.battery_status_encode(
            0, 1, 1, 32767, [4050, 4050, 4050, 4050] + [65535] * 6, -1, -1, -1, self._config.battery_pct))

    def _odometry(self, codec: MessageCodec, t: float) -> bytes:
        s = self._sim.state
        position, velocity = self._estimate()
        x, y, z = enu_to_ned(position)
        vx, vy, vz = enu_to_ned(velocity)
        p, q, r = s.angular_velocity_rad_s
        nan_cov = [float("nan")] + [0.0] * 20
        error = self._sim.estimate
        resets = 0 if error is None else len(error.config.resets_done(self._sim.time_s))
        return codec.pack_message(codec.mav.odometry_encode(
            int(t * 1e6), 1, 1, x, y, z, quaternion_enu_flu_to_ned_frd(self._sim.reported_attitude()),
            vx, vy, vz, p, -q, -r, nan_cov, nan_cov, resets % 256, 8, 100))  # reset_counter: as PX4 counts them
