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
DO_SET_MODE; a TIMESYNC request is answered as PX4 does.  SET_ATTITUDE_TARGET
(the offboard stream) is taken from one source only, the first that sends
one; others' setpoints are counted (``ignored_setpoints``) and dropped.
"""

from __future__ import annotations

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

__all__ = ["MESSAGE_IDS", "Inbound"]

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
_NO_ATTITUDE = (0.0, 0.0, 0.0, 0.0)  # SET_ATTITUDE_TARGET with an all-zero quaternion (rates only)
_NOBODY = object()  # no offboard source yet

# Where the fields read below sit in each message's wire-order tuple.
_SAT_Q = wire_index(82, "q")
_SAT_THRUST = wire_index(82, "thrust")
_SAT_TARGET = wire_index(82, "target_system")
_SAT_TYPE_MASK = wire_index(82, "type_mask")
_TS_TC1 = wire_index(111, "tc1")
_TS_TS1 = wire_index(111, "ts1")
_CL_PARAM1 = wire_index(76, "param1")
_CL_COMMAND = wire_index(76, "command")
_CL_TARGET = wire_index(76, "target_system")
_PRR_INDEX = wire_index(20, "param_index")
_PRR_TARGET = wire_index(20, "target_system")
_PRR_ID = wire_index(20, "param_id")
_PRL_TARGET = wire_index(21, "target_system")
_PS_VALUE = wire_index(23, "param_value")
_PS_TARGET = wire_index(23, "target_system")
_PS_ID = wire_index(23, "param_id")
_SM_CUSTOM_MODE = wire_index(11, "custom_mode")
_SM_TARGET = wire_index(11, "target_system")
_SM_BASE_MODE = wire_index(11, "base_mode")
_RDS_RATE = wire_index(66, "req_message_rate")
_RDS_TARGET = wire_index(66, "target_system")
_RDS_STREAM = wire_index(66, "req_stream_id")
_RDS_START = wire_index(66, "start_stop")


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
        for msg_id, _, _, values in packets:
            stats.packets_received += 1
            handler = handlers.get(msg_id)
            if handler is not None and handler(values, now):
                replied = True
        if self._sim.autopilot.statustexts:
            self._telemetry.queue_statustexts()
        return replied

    # ------------------------------------------------------------- the table
    def _attitude_target(self, v: Values, now: float) -> bool:
        target = v[_SAT_TARGET]
        if target != 0 and target != self._own:
            self._stats.foreign_packets += 1
            return False
        source = self._source
        if source != self.setpoint_source and not self._offboard_source(source):
            return False
        q = v[_SAT_Q : _SAT_Q + 4]
        attitude = quaternion_ned_frd_to_enu_flu(q) if q[0] or q[1] or q[2] or q[3] else _NO_ATTITUDE
        self._sim.autopilot.on_attitude_target(now, v[_SAT_TYPE_MASK], attitude, v[_SAT_THRUST])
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
        if v[_CL_TARGET] not in (0, self._own):
            self._stats.foreign_packets += 1
            return False
        assert self._link is not None
        codec = self._link.codec
        command = v[_CL_COMMAND]
        params = v[_CL_PARAM1 : _CL_PARAM1 + 7]
        result = self._command(now, command, params)
        self._answers.append(codec.pack_message(codec.mav.command_ack_encode(command, result)))
        if command in (512, 520) and result == 0 and (command == 520 or int(params[0]) == 148):
            config = self._config
            self._answers.append(codec.pack_message(codec.mav.autopilot_version_encode(
                _CAPABILITIES, 0x010F0000, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, config.system_id,
                b"\0" * 18)))
        return False

    def _param_request_read(self, v: Values, now: float) -> bool:
        if v[_PRR_TARGET] not in (0, self._own):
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
        if v[_PRL_TARGET] in (0, self._own):
            for name in list(self._sim.autopilot.params):
                self._queue_param(name)
        return False

    def _param_set(self, v: Values, now: float) -> bool:
        if v[_PS_TARGET] in (0, self._own):
            name = _param_name(v[_PS_ID])
            self._sim.autopilot.set_param(name, v[_PS_VALUE])  # COM_OF_LOSS_T is read live by the autopilot
            self._queue_known_param(name)
        return False

    def _set_mode(self, v: Values, now: float) -> bool:
        # SET_MODE: MAVProxy on ArduPilot, older tools.
        if v[_SM_TARGET] in (0, self._own) and v[_SM_BASE_MODE] & 1:
            custom_mode = v[_SM_CUSTOM_MODE]
            ap = self._sim.autopilot
            if isinstance(ap, ArduCopterAutopilot):
                ap.set_mode_number(now, custom_mode)
            else:
                ap.on_command(now, 176, (1.0, float((custom_mode >> 16) & 0xFF), float((custom_mode >> 24) & 0xFF)))
        return False

    def _request_data_stream(self, v: Values, now: float) -> bool:
        if v[_RDS_TARGET] in (0, self._own):
            rate = v[_RDS_RATE] if v[_RDS_START] else 0
            for name in _DATA_STREAMS.get(v[_RDS_STREAM], ()):
                self._set_rate(name, float(rate))
        return False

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
