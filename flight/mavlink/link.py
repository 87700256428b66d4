"""The MAVLink boundary of the offboard side.

:class:`MavlinkLink` turns datagrams into domain events (:mod:`flight.mavlink.events`) and domain commands
into MAVLink 2 packets; no other module of :mod:`flight` sees a pymavlink
message.  Frames change here and only here (through :mod:`flight.frames`):
everything above speaks ENU/FLU, everything on the wire is NED/FRD.

No datagram makes it raise: garbage, bad CRCs, undefined ids, packets of other
systems and well-formed packets with absurd fields (NaN or infinite numbers, a
non-unit quaternion, an enum value outside its range) are dropped and counted
in :class:`LinkStats`, so every event above holds finite values in range.

Outgoing packets are queued and leave in one datagram per :meth:`flush`, as
PX4 itself batches packets per UDP datagram; receivers parse a byte stream, so
any MAVLink peer accepts this.  Every packet in both directions is written to
the run's ``.tlog`` (:mod:`flight.mavlink.tlog`), which pymavlink's ``mavlogdump.py`` reads.
"""

from __future__ import annotations

import math
import select
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import LinkTimeout
from flight.frames import (
    Quaternion,
    Vector3,
    enu_to_ned,
    euler_from_quaternion,
    ned_to_enu,
    quaternion_enu_flu_to_ned_frd,
    quaternion_from_euler,
    quaternion_ned_frd_to_enu_flu,
)
from flight.mavlink.events import (
    MAV_CMD_SET_MESSAGE_INTERVAL,
    AttitudeReport,
    CommandAck,
    Event,
    Heartbeat,
    LandedState,
    LocalPosition,
    MocapPose,
    ParamValue,
    StatusText,
    SysStatus,
    TickRequest,
)
from flight.mavlink.signing import configure_signing
from flight.mavlink.tlog import TlogWriter
from flight.mavlink.transport import Transport
from flight.mavlink.wire import FrameCodec, Hot, split_frames

__all__ = ["LinkStats", "MavlinkLink", "wait_for"]

_MAV_PARAM_TYPE_REAL32 = 9
_MAV_FRAME_LOCAL_NED, _MAV_FRAME_BODY_FRD, _MAV_FRAME_LOCAL_FRD = 1, 12, 20
_MAV_ESTIMATOR_TYPE_VISION, _MAV_ESTIMATOR_TYPE_AUTOPILOT = 2, 8
_NAN_COVARIANCE = [math.nan] + [0.0] * 20  # "unknown" (NaN first), as the spec says
_TYPE_MASK_ATTITUDE_THRUST = 7  # ignore body roll, pitch and yaw rates
_MAV_TYPE_ONBOARD_CONTROLLER = 18
_MAV_AUTOPILOT_INVALID = 8
_MAV_STATE_ACTIVE = 4
_GCS_TYPES = {6, 18, 26}  # GCS, onboard controller, gimbal... not vehicles
# On the tuple fast path (flight.mavlink.wire): what arrives every tick or at telemetry rates
# (ATT_POS_MOCAP, TIMESYNC, HEARTBEAT, SYS_STATUS, ATTITUDE_QUATERNION,
# LOCAL_POSITION_NED, EXTENDED_SYS_STATE), and what leaves every tick.
_FAST_IN = (138, 111, 0, 1, 31, 32, 245)
_FAST_OUT = (82,)


def _wire_values(msg: Any) -> tuple[Any, ...]:
    """A pymavlink message's field values in wire order, arrays expanded (as flight.mavlink.wire unpacks them)."""
    values: list[Any] = []
    for name in msg.ordered_fieldnames:
        value = getattr(msg, name)
        if isinstance(value, list):
            values.extend(value)
        else:
            values.append(value)
    return tuple(values)


_MAVLINK_UNKNOWN = -2  # pymavlink's id for a frame of an undefined message
_UNIT_TOLERANCE = 1e-2  # a received quaternion's norm may be this far from 1 (it is normalised)
_LANDED_STATES = range(5)  # MAV_LANDED_STATE: 0 undefined .. 4 landing
_BATTERY_REMAINING = range(-1, 101)  # SYS_STATUS.battery_remaining: -1 unknown, else %


def _finite(*values: float) -> bool:
    """Whether every value is a finite number (not NaN, not infinite)."""
    return all(math.isfinite(v) for v in values)


def _unit(w: float, x: float, y: float, z: float) -> bool:
    """Whether ``(w, x, y, z)`` is a quaternion of norm 1 (within :data:`_UNIT_TOLERANCE`); NaN is not."""
    return abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) <= _UNIT_TOLERANCE


@dataclass(slots=True)
class LinkStats:
    """Counters of what crossed the link (mutable, owned by one link)."""

    datagrams_received: int = 0
    packets_received: int = 0
    """Whole frames that passed their CRC (and signature), whatever happened to them next."""
    packets_sent: int = 0
    bad_packets: int = 0
    """Garbage runs between frames, truncated frames, and frames failing their CRC or length."""
    unknown_packets: int = 0
    """Frames of message ids the dialect does not define."""
    foreign_packets: int = 0
    """Packets from a system other than the vehicle's."""
    unsigned_rejected: int = 0
    bad_signatures: int = 0
    pose_datagrams: int = 0
    malformed_packets: int = 0
    """Well-formed packets the flight reads with an absurd field (NaN or infinite, a non-unit quaternion,
    an enum value or a percentage out of range, a negative lockstep time), dropped."""
    bad_poses: int = 0
    """Poses (ATT_POS_MOCAP, ODOMETRY) with a NaN or infinite position or time, or a non-unit quaternion, dropped."""


class MavlinkLink:
    """MAVLink 2 over a :class:`~flight.mavlink.transport.Transport`, translated to domain events.

    Parameters
    ----------
    transport:
        An already-open transport.
    system_id, component_id:
        Our own ids (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    tlog:
        Optional recorder of every packet in and out.
    signing_key:
        MAVLink 2 signing key (32 bytes): sign everything we send and reject
        (and count) every unsigned or wrongly signed packet we receive.
    pose_transport:
        A second transport on which only poses are read (a mocap bridge's
        port): ATT_POS_MOCAP or ODOMETRY from any system id.
    """

    def __init__(
        self,
        transport: Transport,
        *,
        system_id: int = 1,
        component_id: int = 191,
        tlog: TlogWriter | None = None,
        signing_key: bytes | None = None,
        pose_transport: Transport | None = None,
    ) -> None:
        self._transport = transport
        self._mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        # The per-tick packets bypass pymavlink's message objects (see flight.mavlink.wire).
        self._codec = FrameCodec(self._mav, _FAST_IN + _FAST_OUT)
        self._signing = signing_key is not None
        if signing_key is not None:
            configure_signing(self._mav, signing_key)
        self._pose_transport = pose_transport
        self._pose_mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._tlog = tlog
        self._outbox: list[bytes] = []
        self.stats = LinkStats()
        self.target_system = 0
        self.target_component = 0

    # ------------------------------------------------------------------ receive
    def poll(self, timeout_s: float) -> list[Event]:
        """Wait up to ``timeout_s`` for one datagram and return its events (maybe none).

        Raises
        ------
        LinkTimeout
            No datagram arrived in time.
        """
        if self._pose_transport is not None:
            return self._poll_two(timeout_s)
        data = self._transport.receive(timeout_s)
        return self._decode_datagram(data)

    def _decode_datagram(self, data: bytes) -> list[Event]:
        stats = self.stats
        stats.datagrams_received += 1
        items: Sequence[tuple[bytes | bytearray, Hot | None]]
        if self._signing:
            # With signing on every frame goes through pymavlink, which checks signatures.
            frames, garbage = split_frames(data)
            items = [(frame, None) for frame in frames]
        else:
            items, garbage, bad_crc = self._codec.parse(data)
            garbage += bad_crc
        stats.bad_packets += garbage
        events: list[Event] = []
        logged: list[bytes] = []
        for frame, hot in items:
            if hot is None:
                msg = self._decode_frame(frame)
                if msg is None:
                    continue
                logged.append(bytes(frame))
                if msg.get_msgId() == _MAVLINK_UNKNOWN:
                    continue  # counted; still in the tlog
                event = self._translate_message(msg)
            else:
                logged.append(frame)  # type: ignore[arg-type]  # parse() gives bytes
                event = self._translate_hot(hot)
            if event is not None:
                events.append(event)
        stats.packets_received += len(logged)
        if self._tlog is not None:
            self._tlog.write_many(logged)
        return events

    def _decode_frame(self, frame: bytes | bytearray) -> Any | None:
        """pymavlink's message for a frame off the fast path; None (counted) when it is bad or refused."""
        try:
            msg = self._mav.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - pymavlink raises MAVError/struct errors on bad CRC, length, signature
            if not (self._signing and self._count_signing_rejects()):
                self.stats.bad_packets += 1
            return None
        msg_id = msg.get_msgId()
        if msg_id == _MAVLINK_UNKNOWN:
            # A whole frame of a message this dialect does not define (PX4 sends a few
            # from development.xml and its events interface): not damage, just unknown.
            self.stats.unknown_packets += 1
        elif msg_id < 0:  # BAD_DATA -1 (.id is 0)
            self.stats.bad_packets += 1
            return None
        return msg

    def _translate_message(self, msg: Any) -> Event | None:
        msg_id = msg.get_msgId()
        if msg_id in _FAST_IN:  # a signed (or MAVLink 1) copy of a fast-path message: the same translation
            return self._translate_hot((msg_id, msg.get_srcSystem(), msg.get_srcComponent(), _wire_values(msg)))
        return self._translate(msg_id, msg)

    def _count_signing_rejects(self) -> bool:
        signing = self._mav.signing
        # pymavlink counts a wrong signature in both badsig_count and reject_count.
        bad = signing.badsig_count
        unsigned = signing.reject_count - bad
        new = unsigned + bad - self.stats.unsigned_rejected - self.stats.bad_signatures
        self.stats.unsigned_rejected, self.stats.bad_signatures = unsigned, bad
        return bool(new > 0)

    def _poll_two(self, timeout_s: float) -> list[Event]:
        pose_transport = self._pose_transport
        assert pose_transport is not None
        fds = [self._transport, pose_transport]
        ready, _, _ = select.select(fds, [], [], max(timeout_s, 0.0))
        if not ready:
            raise LinkTimeout(f"no datagram within {timeout_s:.3f} s")
        events: list[Event] = []
        # Poses first: in lockstep the emulator sends the pose before the tick
        # that follows it, so the pose is already queued when the tick is read.
        while True:
            try:
                data = pose_transport.receive(0.0)
            except LinkTimeout:
                break
            self.stats.pose_datagrams += 1
            events.extend(self._decode_poses(data))
        if self._transport in ready:
            try:
                events.extend(self._decode_datagram(self._transport.receive(0.0)))
            except LinkTimeout:
                pass
        return events

    def _decode_poses(self, data: bytes) -> list[Event]:
        frames, garbage = split_frames(data)
        self.stats.bad_packets += garbage
        events: list[Event] = []
        for frame in frames:
            try:
                msg = self._pose_mav.decode(frame)
            except Exception:  # noqa: BLE001 - bad CRC or length from the bridge
                self.stats.bad_packets += 1
                continue
            if msg.get_msgId() in (138, 331):
                if self._tlog is not None:
                    self._tlog.write(bytes(msg.get_msgbuf()))
                event = self._pose(msg)
                if event is not None:
                    events.append(event)
        return events

    def _pose(self, m: object) -> MocapPose | None:
        """ATT_POS_MOCAP or ODOMETRY (pymavlink's message) as a pose; None when it is not one, or absurd (counted)."""
        # ODOMETRY only from a mocap or vision system, in a NED-aligned local frame with an FRD body.
        if m.get_msgId() != 138 and (m.frame_id not in (_MAV_FRAME_LOCAL_NED, _MAV_FRAME_LOCAL_FRD)  # type: ignore[attr-defined]
                                     or m.estimator_type == _MAV_ESTIMATOR_TYPE_AUTOPILOT):  # type: ignore[attr-defined]
            return None
        return self._checked_pose(m.time_usec, m.x, m.y, m.z, *m.q)  # type: ignore[attr-defined]

    def _checked_pose(self, time_usec: int, x: float, y: float, z: float, qw: float, qx: float, qy: float,
                      qz: float) -> MocapPose | None:
        """A pose from its wire fields (NED, FRD in NED); None (counted) when a value is absurd."""
        if not (_finite(x, y, z) and _unit(qw, qx, qy, qz)):
            self.stats.bad_poses += 1
            return None
        return MocapPose(time_usec * 1e-6, ned_to_enu((x, y, z)), quaternion_ned_frd_to_enu_flu((qw, qx, qy, qz)))

    def _translate_hot(self, hot: Hot) -> Event | None:
        """A fast-path message (``_FAST_IN``) as an event, from its field values in wire order."""
        msg_id, src_system, src_component, v = hot
        if self.target_system and src_system != self.target_system:
            self.stats.foreign_packets += 1
            return None
        if msg_id == 138:  # ATT_POS_MOCAP: time_usec, q[4], x, y, z, covariance[21] (NED)
            x, y, z = v[5], v[6], v[7]
            if not (_finite(x, y, z) and _unit(v[1], v[2], v[3], v[4])):
                self.stats.bad_poses += 1
                return None
            return MocapPose(v[0] * 1e-6, (y, x, -z), quaternion_ned_frd_to_enu_flu((v[1], v[2], v[3], v[4])))
        if msg_id == 111:  # TIMESYNC: tc1, ts1; a request (tc1 = 0) is a lockstep tick
            if v[0] != 0:
                return None
            if v[1] < 0:  # a time before the vehicle's start
                self.stats.malformed_packets += 1
                return None
            return TickRequest(int(v[1]))
        if msg_id == 31:  # ATTITUDE_QUATERNION: time_boot_ms, q1..q4, rates
            if not _unit(v[1], v[2], v[3], v[4]):
                self.stats.malformed_packets += 1
                return None
            return AttitudeReport(v[0] * 1e-3, quaternion_ned_frd_to_enu_flu((v[1], v[2], v[3], v[4])))
        if msg_id == 32:  # LOCAL_POSITION_NED: time_boot_ms, x, y, z, vx, vy, vz
            if not _finite(*v[1:7]):
                self.stats.malformed_packets += 1
                return None
            return LocalPosition(v[0] * 1e-3, (v[2], v[1], -v[3]), (v[5], v[4], -v[6]))
        if msg_id == 0:  # HEARTBEAT: custom_mode, type, autopilot, base_mode, system_status, version
            custom_mode, vehicle_type, autopilot, base_mode, system_status = v[:5]
            if vehicle_type in _GCS_TYPES or autopilot == _MAV_AUTOPILOT_INVALID:
                return None
            if not self.target_system:
                self.target_system = src_system
                self.target_component = src_component
            return Heartbeat(src_system, src_component, vehicle_type, autopilot, base_mode, custom_mode, system_status)
        if msg_id == 245:  # EXTENDED_SYS_STATE: vtol_state, landed_state
            if v[1] not in _LANDED_STATES:
                self.stats.malformed_packets += 1
                return None
            return LandedState(v[1])
        if msg_id == 1:  # SYS_STATUS: present, enabled, health, load, voltage (mV), current, ..., remaining (%)
            if v[12] not in _BATTERY_REMAINING:
                self.stats.malformed_packets += 1
                return None
            return SysStatus(v[2], v[4] / 1000.0, v[12], v[0])
        return None

    def _translate(self, msg_id: int, msg: object) -> Event | None:
        """A message off the fast path (pymavlink's object) as an event."""
        if self.target_system and msg.get_srcSystem() != self.target_system:  # type: ignore[attr-defined]
            self.stats.foreign_packets += 1
            return None
        m = msg  # pymavlink attribute access below; kept in this one function
        if msg_id == 331:  # ODOMETRY
            return self._pose(m)
        if msg_id == 77:  # COMMAND_ACK
            return CommandAck(m.command, m.result)  # type: ignore[attr-defined]
        if msg_id == 253:  # STATUSTEXT
            return StatusText(m.severity, str(m.text))  # type: ignore[attr-defined]
        if msg_id == 22:  # PARAM_VALUE
            value = float(m.param_value)  # type: ignore[attr-defined]
            if not math.isfinite(value):
                self.stats.malformed_packets += 1
                return None
            return ParamValue(str(m.param_id), value, int(m.param_type))  # type: ignore[attr-defined]
        return None

    # --------------------------------------------------------------------- send
    def _queue(self, msg: object) -> None:
        mav = self._mav
        packet = bytes(msg.pack(mav))  # type: ignore[attr-defined]
        mav.seq = (mav.seq + 1) % 256  # pack() leaves the sequence alone (mav.send() would advance it)
        self._outbox.append(packet)

    def flush(self) -> None:
        """Send every queued packet in one datagram (and record them in the tlog)."""
        outbox = self._outbox
        if outbox:
            self._transport.send(b"".join(outbox))
            if self._tlog is not None:
                self._tlog.write_many(outbox)
            self.stats.packets_sent += len(outbox)
            outbox.clear()

    def queue_heartbeat(self) -> None:
        """Our HEARTBEAT as an onboard controller (type 18, autopilot INVALID)."""
        self._queue(self._mav.heartbeat_encode(_MAV_TYPE_ONBOARD_CONTROLLER, _MAV_AUTOPILOT_INVALID, 0, 0, _MAV_STATE_ACTIVE))

    def queue_attitude_target(self, time_s: float, roll_rad: float, pitch_rad: float, yaw_rad: float, thrust: float) -> None:
        """SET_ATTITUDE_TARGET with attitude and normalized thrust (type_mask 7).

        The angles are ENU/FLU Z-Y-X Euler angles; they leave as the FRD-in-NED
        quaternion MAVLink specifies.
        """
        q = quaternion_enu_flu_to_ned_frd(quaternion_from_euler(roll_rad, pitch_rad, yaw_rad))
        packet = self._codec.pack(82, int(time_s * 1000.0) & 0xFFFFFFFF, q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0, thrust,
                                  self.target_system, self.target_component, _TYPE_MASK_ATTITUDE_THRUST)
        if packet is not None:
            self._outbox.append(packet)
            return
        self._queue(
            self._mav.set_attitude_target_encode(
                int(time_s * 1000.0) & 0xFFFFFFFF,
                self.target_system,
                self.target_component,
                _TYPE_MASK_ATTITUDE_THRUST,
                q,
                0.0,
                0.0,
                0.0,
                thrust,
            )
        )

    def queue_command(self, command: int, params: tuple[float, ...], confirmation: int = 0) -> None:
        """COMMAND_LONG to the vehicle's autopilot; ``params`` fills param1.. (rest zero)."""
        p = list(params) + [0.0] * (7 - len(params))
        self._queue(
            self._mav.command_long_encode(self.target_system, self.target_component, command, confirmation, *p)
        )

    def queue_set_message_interval(self, msg_id: int, rate_hz: float, confirmation: int = 0) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ask for message ``msg_id`` at ``rate_hz`` (0 stops it)."""
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        self.queue_command(MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval_us), confirmation)

    def queue_param_read(self, name: str) -> None:
        """PARAM_REQUEST_READ by name (the answer is a PARAM_VALUE)."""
        self._queue(self._mav.param_request_read_encode(self.target_system, self.target_component, name.encode(), -1))

    def queue_param_set(self, name: str, value: float, param_type: int = _MAV_PARAM_TYPE_REAL32) -> None:
        """PARAM_SET; the autopilot answers with the PARAM_VALUE it now holds.

        Integers travel as the float of their value (ArduPilot's encoding).
        """
        self._queue(self._mav.param_set_encode(self.target_system, self.target_component, name.encode(), float(value), param_type))

    def queue_vision_odometry(self, time_s: float, position_m: Vector3, attitude: Quaternion) -> None:
        """A mocap pose (ENU/FLU) forwarded as ODOMETRY, LOCAL_NED/BODY_FRD, estimator VISION.

        PX4's EKF2 fuses ODOMETRY with estimator types 0-3 as external vision;
        it does not fuse ATT_POS_MOCAP (or ODOMETRY of type MOCAP).
        """
        x, y, z = enu_to_ned(position_m)
        nan = math.nan
        self._queue(self._mav.odometry_encode(
            int(time_s * 1e6), _MAV_FRAME_LOCAL_NED, _MAV_FRAME_BODY_FRD, x, y, z,
            quaternion_enu_flu_to_ned_frd(attitude), nan, nan, nan, nan, nan, nan,
            _NAN_COVARIANCE, _NAN_COVARIANCE, 0, _MAV_ESTIMATOR_TYPE_VISION, 0))

    def queue_vision_position_estimate(self, time_s: float, position_m: Vector3, attitude: Quaternion) -> None:
        """A mocap pose (ENU/FLU) forwarded as VISION_POSITION_ESTIMATE (NED metres, FRD Euler angles)."""
        x, y, z = enu_to_ned(position_m)
        roll, pitch, yaw = euler_from_quaternion(quaternion_enu_flu_to_ned_frd(attitude))
        self._queue(self._mav.vision_position_estimate_encode(int(time_s * 1e6), x, y, z, roll, pitch, yaw))

    def queue_tick_reply(self, time_ns: int) -> None:
        """Answer a TIMESYNC request (our clock is the vehicle's in lockstep)."""
        packet = self._codec.pack(111, time_ns, time_ns)
        if packet is not None:
            self._outbox.append(packet)
        else:
            self._queue(self._mav.timesync_encode(time_ns, time_ns))

    def close(self) -> None:
        """Close the transport (and the pose transport)."""
        self._transport.close()
        if self._pose_transport is not None:
            self._pose_transport.close()


def wait_for(link: MavlinkLink, timeout_s: float) -> list[Event]:
    """Poll once; return no events instead of raising when nothing arrived."""
    try:
        return link.poll(timeout_s)
    except LinkTimeout:
        return []
