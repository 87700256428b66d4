"""What each incoming MAVLink message does to the emulated autopilot, and what it answers.

One table (:data:`MESSAGE_IDS`, handlers in :class:`Inbound`) gives each
message its meaning; every packet reaches it in one form, the wire-order
tuple of :mod:`sim_vehicle.messages`, whether it came unsigned through the
fast path or signed through pymavlink's check.  The fields a handler reads
are located by name in the dialect (:func:`sim_vehicle.messages.wire_index`).

Parity with a real autopilot: MAV_CMD_SET_MESSAGE_INTERVAL and
REQUEST_DATA_STREAM change the telemetry rates of the link they arrive on
(ArduPilot refuses ODOMETRY); MAV_CMD_REQUEST_MESSAGE answers
AUTOPILOT_VERSION (and 520 too); the parameter protocol (PARAM_REQUEST_READ/
LIST, PARAM_SET) serves the autopilot's parameters; SET_MODE (11) works like
DO_SET_MODE; a TIMESYNC request is answered as PX4 does; on ArduPilot, a
HEARTBEAT from ``MAV_GCS_SYSID`` is GCS contact for its GCS failsafe.  SET_ATTITUDE_TARGET
(the offboard stream) is taken from one source only, the first that sends
one; others' setpoints are counted (``ignored_setpoints``) and dropped.

Nothing that arrives can crash the emulator or make it fly unsafely; every
refusal is counted in :class:`~sim_vehicle.emulator.EmulatorStats` by kind:

* a message addressed to another system or component (PX4 checks both) is
  ignored (``foreign_packets``);
* a setpoint with a NaN, infinite or non-unit quaternion (more than 1e-3 off,
  ArduPilot's tolerance), or a NaN, infinite or out-of-range thrust (outside
  -1..1), changes nothing: the last good setpoint holds, and the autopilot's
  setpoint-loss failsafe runs if no good one follows (``rejected_attitudes``,
  ``rejected_thrusts``); it does not make its sender the offboard source;
* a command whose parameters that are read are NaN, infinite or out of range
  is answered DENIED (``rejected_commands``): arming needs param1 exactly 1;
* a PARAM_SET of an unknown name, or of a NaN, infinite or out-of-range value
  (:data:`PARAM_RANGES`), is not stored; a known name is echoed with the
  value held (``rejected_params``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from flight.frames import quaternion_ned_frd_to_enu_flu
from sim_vehicle.ardupilot import ArduCopterAutopilot
from sim_vehicle.autopilot import MAV_RESULT
from sim_vehicle.messages import Packet, Values, wire_index
from sim_vehicle.telemetry import MESSAGE_IDS as STREAMS

if TYPE_CHECKING:
    from sim_vehicle.emulator import EmulatorStats, VehicleSim
    from sim_vehicle.telemetry import Link, Telemetry

__all__ = ["MESSAGE_IDS", "PARAM_RANGES", "Inbound"]

MESSAGE_IDS = (11, 20, 21, 23, 66, 76, 82, 111)
"""Messages read as wire-order tuples: SET_MODE, PARAM_REQUEST_READ, PARAM_REQUEST_LIST, PARAM_SET,
REQUEST_DATA_STREAM, COMMAND_LONG, SET_ATTITUDE_TARGET, TIMESYNC (VISION_POSITION_ESTIMATE and ODOMETRY
are only counted)."""

_STREAM_NAMES = {v: k for k, v in STREAMS.items()}
# REQUEST_DATA_STREAM (ArduPilot's stream groups, MAVProxy asks for them) -> our messages.
_DATA_STREAMS = {0: ("SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "LOCAL_POSITION_NED"), 1: ("SYS_STATUS",),
                 2: ("SYS_STATUS", "EXTENDED_SYS_STATE"), 6: ("LOCAL_POSITION_NED",), 10: ("ATTITUDE",)}
# AUTOPILOT_VERSION capabilities: PARAM_FLOAT 2, COMMAND_INT 8, SET_ATTITUDE_TARGET 64, MAVLINK2 8192.
_CAPABILITIES = 2 | 8 | 64 | 8192
_NO_ATTITUDE = (0.0, 0.0, 0.0, 0.0)  # SET_ATTITUDE_TARGET that ignores its attitude or thrust (not modelled)
_IGNORES_ATTITUDE_OR_THRUST = 128 | 64
_UNIT_TOLERANCE = 1e-3  # |q| within 1 +/- this, as ArduPilot requires (PX4 takes q as it comes)
_MODE_LIMIT = 2.0**32  # DO_SET_MODE's base, main and sub modes travel as floats of small unsigned ints
_NOBODY = object()  # no offboard source yet

# Where the fields read below sit in each message's wire-order tuple.
_SAT_Q = wire_index(82, "q")
_SAT_THRUST = wire_index(82, "thrust")
_SAT_TARGET = wire_index(82, "target_system")
_SAT_COMPONENT = wire_index(82, "target_component")
_SAT_TYPE_MASK = wire_index(82, "type_mask")
_TS_TC1 = wire_index(111, "tc1")
_TS_TS1 = wire_index(111, "ts1")
_CL_PARAM1 = wire_index(76, "param1")
_CL_COMMAND = wire_index(76, "command")
_CL_TARGET = wire_index(76, "target_system")
_CL_COMPONENT = wire_index(76, "target_component")
_PRR_INDEX = wire_index(20, "param_index")
_PRR_TARGET = wire_index(20, "target_system")
_PRR_COMPONENT = wire_index(20, "target_component")
_PRR_ID = wire_index(20, "param_id")
_PRL_TARGET = wire_index(21, "target_system")
_PRL_COMPONENT = wire_index(21, "target_component")
_PS_VALUE = wire_index(23, "param_value")
_PS_TARGET = wire_index(23, "target_system")
_PS_COMPONENT = wire_index(23, "target_component")
_PS_ID = wire_index(23, "param_id")
_SM_CUSTOM_MODE = wire_index(11, "custom_mode")
_SM_TARGET = wire_index(11, "target_system")
_SM_BASE_MODE = wire_index(11, "base_mode")
_RDS_RATE = wire_index(66, "req_message_rate")
_RDS_TARGET = wire_index(66, "target_system")
_RDS_COMPONENT = wire_index(66, "target_component")
_RDS_STREAM = wire_index(66, "req_stream_id")
_RDS_START = wire_index(66, "start_stop")

PARAM_RANGES: dict[str, tuple[float, float]] = {
    # PX4 (COM_OF_LOSS_T and MPC_THR_HOVER as PX4 documents them)
    "COM_OF_LOSS_T": (0.0, 60.0), "MPC_THR_HOVER": (0.1, 0.8), "COM_DISARM_LAND": (0.0, 20.0),
    "COM_DISARM_PRFLT": (0.0, 60.0), "MIS_TAKEOFF_ALT": (0.0, 100.0), "MAV_FWDEXTSP": (0.0, 1.0),
    # ArduCopter (GUID_TIMEOUT as ArduPilot documents it; speeds in cm/s)
    "GUID_OPTIONS": (0.0, 65535.0), "GUID_TIMEOUT": (0.1, 5.0), "MOT_THST_HOVER": (0.1, 0.8),
    "WPNAV_SPEED_UP": (10.0, 1000.0), "WPNAV_SPEED_DN": (10.0, 500.0), "LAND_SPEED": (30.0, 200.0),
    "DISARM_DELAY": (0.0, 127.0), "MOT_HOVER_LEARN": (0.0, 2.0),
    "FS_GCS_ENABLE": (0.0, 7.0), "FS_GCS_TIMEOUT": (2.0, 120.0), "MAV_GCS_SYSID": (1.0, 255.0),
}
"""The values PARAM_SET may store, per parameter, inclusive: outside them (or NaN, or infinite) the
vehicle would fly unsafely or not at all, so the set is refused.  A parameter not listed must be finite."""


def _targets_us(system: int, component: int, own_system: int, own_component: int) -> bool:
    """Whether a message addressed to ``system``/``component`` is for us (0 is everyone)."""
    return (system == 0 or system == own_system) and (component == 0 or component == own_component)


def _command_params_ok(command: int, params: tuple[float, ...]) -> bool:
    """Whether the parameters a command reads are finite and in range (the others may hold anything)."""
    if command == 400:  # ARM_DISARM: param1 exactly 0 or 1, param2 the force magic or anything finite
        return params[0] in (0.0, 1.0) and math.isfinite(params[1])
    if command == 176:  # DO_SET_MODE: base, main and sub mode
        return all(math.isfinite(p) and 0.0 <= p < _MODE_LIMIT for p in params[:3])
    if command == 511:  # SET_MESSAGE_INTERVAL: message id, interval (us; -1 stops, 0 default)
        return math.isfinite(params[0]) and math.isfinite(params[1])
    if command == 512:  # REQUEST_MESSAGE: message id
        return math.isfinite(params[0])
    return True  # NAV_TAKEOFF's NaN altitude means the default, as the autopilots read it


def _param_name(raw: bytes) -> str:
    """A ``char[16]`` parameter name as pymavlink reads it: up to the first NUL, ASCII."""
    return raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")


class Inbound:
    """Applies received packets to the simulated vehicle and queues the answers.

    Parameters
    ----------
    sim:
        The simulated vehicle (its autopilot takes the setpoints, commands and parameters).
    stats:
        The run's counters.
    telemetry:
        Where the autopilot's STATUSTEXTs go once a datagram is applied.
    """

    def __init__(self, sim: VehicleSim, stats: EmulatorStats, telemetry: Telemetry) -> None:
        self._sim = sim
        self._config = sim.config
        self._own = sim.config.system_id
        self._own_component = sim.config.component_id
        self._stats = stats
        self._telemetry = telemetry
        self.awaiting_ns: int | None = None
        """The ``ts1`` of the lockstep TIMESYNC whose reply ends the tick's wait (None: none awaited)."""
        self.setpoint_source: object = _NOBODY
        """The offboard source: an address (None: the only peer), or the GCS link."""
        self._handlers: dict[int, Callable[[Any, float], bool]] = {  # values: None outside the codec's table
            11: self._set_mode, 20: self._param_request_read, 21: self._param_request_list, 23: self._param_set,
            66: self._request_data_stream, 76: self._command_long, 82: self._attitude_target, 111: self._timesync,
            102: self._vision, 331: self._vision,
        }
        # The datagram being applied: where it came from, the link it came on, where answers go.
        self._source: object = None
        self._link: Link | None = None
        self._answers: list[bytes] = []

    def apply(self, packets: list[Packet], source: object, link: Link, answers: list[bytes]) -> bool:
        """Apply decoded packets from ``source`` that came on ``link``; True if one echoed the awaited tick.

        Answers (acks, parameters, TIMESYNC) are queued to ``answers``; rate requests change ``link``.
        """
        self._source, self._link, self._answers = source, link, answers
        stats = self._stats
        handlers = self._handlers
        now = self._sim.time_s
        replied = False
        for msg_id, system, _, values in packets:
            stats.packets_received += 1
            handler = handlers.get(msg_id)
            if handler is None:
                if msg_id != 0 or not self._heartbeat(system, now):
                    stats.unhandled_packets += 1
            elif handler(values, now):
                replied = True
        if self._sim.autopilot.statustexts:
            self._telemetry.queue_statustexts()
        return replied

    # ------------------------------------------------------------- the table
    def _attitude_target(self, v: Values, now: float) -> bool:
        stats = self._stats
        if not _targets_us(v[_SAT_TARGET], v[_SAT_COMPONENT], self._own, self._own_component):
            stats.foreign_packets += 1
            return False
        type_mask = v[_SAT_TYPE_MASK]
        thrust = v[_SAT_THRUST]
        q = v[_SAT_Q : _SAT_Q + 4]
        if type_mask & _IGNORES_ATTITUDE_OR_THRUST:
            attitude = _NO_ATTITUDE  # the autopilot counts and drops it, whatever it holds
        else:
            # Checked before anything else so that garbage neither moves the vehicle nor
            # claims the offboard source: the last good setpoint holds.
            w, x, y, z = q
            norm = math.sqrt(w * w + x * x + y * y + z * z)  # NaN or inf when any is
            if not abs(norm - 1.0) <= _UNIT_TOLERANCE:
                stats.rejected_attitudes += 1
                return False
            if not -1.0 <= thrust <= 1.0:  # NaN too
                stats.rejected_thrusts += 1
                return False
            attitude = quaternion_ned_frd_to_enu_flu(q)
        source = self._source
        if source != self.setpoint_source and not self._offboard_source(source):
            return False
        self._sim.autopilot.on_attitude_target(now, type_mask, attitude, thrust)
        return False

    def _timesync(self, v: Values, now: float) -> bool:
        ts1 = v[_TS_TS1]
        if v[_TS_TC1] != 0:
            return bool(ts1 == self.awaiting_ns)
        # A peer's own request: answer it like PX4.
        assert self._link is not None
        self._answers.append(self._link.codec.pack(111, int(now * 1e9), ts1))
        return False

    def _command_long(self, v: Values, now: float) -> bool:
        if not _targets_us(v[_CL_TARGET], v[_CL_COMPONENT], self._own, self._own_component):
            self._stats.foreign_packets += 1
            return False
        assert self._link is not None
        codec = self._link.codec
        command = v[_CL_COMMAND]
        params = v[_CL_PARAM1 : _CL_PARAM1 + 7]
        if _command_params_ok(command, params):
            result = self._command(now, command, params)
        else:
            self._stats.rejected_commands += 1
            result = MAV_RESULT["DENIED"]
        if command in self._sim.config.lost_acks:
            self._stats.acks_lost += 1
        else:
            self._answers.append(codec.pack_message(codec.mav.command_ack_encode(command, result)))
        if command in (512, 520) and result == 0 and (command == 520 or int(params[0]) == 148):
            config = self._config
            self._answers.append(codec.pack_message(codec.mav.autopilot_version_encode(
                _CAPABILITIES, 0x010F0000, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, config.system_id,
                b"\0" * 18)))
        return False

    def _param_request_read(self, v: Values, now: float) -> bool:
        if not _targets_us(v[_PRR_TARGET], v[_PRR_COMPONENT], self._own, self._own_component):
            self._stats.foreign_packets += 1
            return False
        index = v[_PRR_INDEX]
        names = list(self._sim.autopilot.params)
        if index >= 0:
            if index < len(names):
                self._queue_param(names[index])
        else:
            self._queue_known_param(_param_name(v[_PRR_ID]))
        return False

    def _param_request_list(self, v: Values, now: float) -> bool:
        if not _targets_us(v[_PRL_TARGET], v[_PRL_COMPONENT], self._own, self._own_component):
            self._stats.foreign_packets += 1
            return False
        for name in list(self._sim.autopilot.params):
            self._queue_param(name)
        return False

    def _param_set(self, v: Values, now: float) -> bool:
        if not _targets_us(v[_PS_TARGET], v[_PS_COMPONENT], self._own, self._own_component):
            self._stats.foreign_packets += 1
            return False
        name = _param_name(v[_PS_ID])
        value = v[_PS_VALUE]
        low, high = PARAM_RANGES.get(name, (-math.inf, math.inf))
        ap = self._sim.autopilot
        if name in ap.params and math.isfinite(value) and low <= value <= high:
            ap.set_param(name, value)  # COM_OF_LOSS_T is read live by the autopilot
        else:
            self._stats.rejected_params += 1
        self._queue_known_param(name)
        return False

    def _set_mode(self, v: Values, now: float) -> bool:
        # SET_MODE: MAVProxy on ArduPilot, older tools.  It names no component.
        if v[_SM_TARGET] not in (0, self._own):
            self._stats.foreign_packets += 1
            return False
        if v[_SM_BASE_MODE] & 1:
            custom_mode = v[_SM_CUSTOM_MODE]
            ap = self._sim.autopilot
            if isinstance(ap, ArduCopterAutopilot):
                ap.set_mode_number(now, custom_mode)
            else:
                ap.on_command(now, 176, (1.0, float((custom_mode >> 16) & 0xFF), float((custom_mode >> 24) & 0xFF)))
        return False

    def _request_data_stream(self, v: Values, now: float) -> bool:
        if not _targets_us(v[_RDS_TARGET], v[_RDS_COMPONENT], self._own, self._own_component):
            self._stats.foreign_packets += 1
            return False
        rate = v[_RDS_RATE] if v[_RDS_START] else 0
        for name in _DATA_STREAMS.get(v[_RDS_STREAM], ()):
            self._set_rate(name, float(rate))
        return False

    def _heartbeat(self, system: int, now: float) -> bool:
        # ArduCopter's GCS failsafe watches the HEARTBEAT of its GCS system id (any link, any component).
        ap = self._sim.autopilot
        return isinstance(ap, ArduCopterAutopilot) and ap.on_heartbeat(now, system)

    def _vision(self, v: Values | None, now: float) -> bool:
        # VISION_POSITION_ESTIMATE, ODOMETRY into the estimator: counted.
        self._stats.vision_received += 1
        return False

    # --------------------------------------------------------------- helpers
    def _offboard_source(self, source: object) -> bool:
        """Whether ``source`` may stream setpoints: the first to send one becomes the offboard source."""
        if self.setpoint_source is _NOBODY:
            self.setpoint_source = source
            return True
        self._stats.ignored_setpoints += 1
        return False

    def _command(self, now: float, command: int, params: tuple[float, ...]) -> int:
        if command == 511:  # MAV_CMD_SET_MESSAGE_INTERVAL
            name = _STREAM_NAMES.get(int(params[0]))
            if name is None:
                return MAV_RESULT["UNSUPPORTED"]
            if name == "ODOMETRY" and self._config.flavour == "ardupilot":
                return MAV_RESULT["DENIED"]  # as ArduCopter does: ODOMETRY is input only
            interval_us = params[1]
            if interval_us == 0:
                assert self._link is not None
                rate = dict(self._link.streams).get(name, 0.0)
            else:
                rate = 0.0 if interval_us < 0 else 1e6 / interval_us
            self._set_rate(name, rate)
            return MAV_RESULT["ACCEPTED"]
        if command in (512, 520):  # REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES
            if command == 520 or int(params[0]) == 148:
                return MAV_RESULT["ACCEPTED"]
            return MAV_RESULT["UNSUPPORTED"]
        return self._sim.autopilot.on_command(now, command, params)

    def _set_rate(self, name: str, rate_hz: float) -> None:
        """Change one stream's rate on the link the request came in on."""
        assert self._link is not None
        self._link.set_rate(name, rate_hz, self._sim.time_s, self._config.tick_s)

    def _queue_known_param(self, name: str) -> None:
        # An unknown name gets no answer, as PX4 and ArduPilot do: the requester times out.
        if name in self._sim.autopilot.params:
            self._queue_param(name)

    def _queue_param(self, name: str) -> None:
        ap = self._sim.autopilot
        names = list(ap.params)
        assert self._link is not None
        codec = self._link.codec
        self._answers.append(codec.pack_message(codec.mav.param_value_encode(
            name.encode(), ap.params[name], ap.param_types[name], len(names), names.index(name))))
