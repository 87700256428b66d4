"""The setup requests of PREFLIGHT, before anything arms.

In order, each retried until answered or given up:

* SET_MESSAGE_INTERVAL for the telemetry the loop watches (landed state and
  health; with the autopilot as pose source, its position and attitude; else
  its attitude at 50 Hz, whose stamps are the flight's clock);
* the hover-thrust parameter (PX4 ``MPC_THR_HOVER``, ArduPilot ``MOT_THST_HOVER``),
  from which the thrust curve is rescaled to the vehicle as it is today;
* the setpoint-loss timeout (reported, so the user knows the autopilot's failsafe);
* on ArduPilot, ``GUID_OPTIONS``, written and read back until bit 3 says what
  the thrust field means; with the climb-rate meaning, ``WPNAV_SPEED_UP/DN``;
* on ArduPilot, its GCS failsafe made to watch this process: after ``GUID_TIMEOUT``
  without setpoints ArduCopter only levels and holds, armed, so an offboard process
  that dies (``kill -9``, a crash) would leave it hovering.  ``FS_GCS_ENABLE`` 0 is set
  to 5 (Land) and ``MAV_GCS_SYSID`` (``SYSID_MYGCS`` before 4.7) to our own system
  id, each read back: ``FS_GCS_TIMEOUT`` after our last HEARTBEAT the vehicle lands
  and disarms.  A non-zero ``FS_GCS_ENABLE`` (the user's, for a ground station) is
  kept with its GCS system id.  PX4
  needs nothing set: ``COM_OF_LOSS_T`` after the last setpoint its failsafe takes
  the vehicle (PX4 SITL without RC: AUTO.RTL from where it is, landed, disarmed).

:class:`SetupSequence` only queues requests on the link and reads the answers
it is handed; the offboard loop (:mod:`flight.offboard.machine`) drives it tick by tick.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

from flight.errors import CommandRejected
from flight.mavlink.autopilots import MESSAGE_NAMES, AutopilotProfile
from flight.mavlink.events import MAV_CMD_SET_MESSAGE_INTERVAL, CommandAck, ParamValue
from flight.mavlink.link import MavlinkLink
from flight.vehicle import GRAVITY_M_S2, VehicleProfile

__all__ = ["SetupSequence"]

_GUID_OPTIONS_THRUST = 8
_FS_GCS_LAND = 5  # ArduCopter FS_GCS_ENABLE: 5 = Land
_CLOCK_RATE_HZ = 50.0  # ATTITUDE_QUATERNION, for its time_boot_ms, with mocap poses
_MAV_PARAM_TYPE_INT32 = 6
_MAV_PARAM_TYPE_REAL32 = 9
_ARDUPILOT_SPEED_UP_CM_S, _ARDUPILOT_SPEED_DN_CM_S = 250.0, 150.0  # WPNAV_SPEED_UP/DN defaults

Answer = CommandAck | ParamValue | None


@dataclass(slots=True)
class _Step:
    """One request: a command (answered by COMMAND_ACK) or a parameter (PARAM_VALUE)."""

    label: str
    on_done: Callable[[Answer], str | None]
    command: int = 0
    params: tuple[float, ...] = ()
    param: str = ""
    set_value: float | None = None
    param_type: int = _MAV_PARAM_TYPE_REAL32
    sent_at: float = -math.inf
    attempts: int = 0
    answer: Answer = None


class SetupSequence:
    """The PREFLIGHT requests for one vehicle, and what their answers set.

    Parameters
    ----------
    link:
        Where the requests are queued.
    profile:
        The autopilot's conventions (parameter names).
    vehicle:
        The profile the offboard side believes; :attr:`vehicle` is it with the
        hover thrust the autopilot reports.
    climb_rate:
        ArduPilot's thrust field means a climb rate (``GUID_OPTIONS`` bit 3 clear).
    pose_rate_hz:
        With the autopilot as pose source, the rate its position and attitude are asked at.
    status_rate_hz:
        SYS_STATUS rate asked for.
    command_timeout_s, command_retries:
        How long to wait for an answer, and how many times to ask again.
    event:
        Records one line of the flight's events.
    """

    def __init__(self, link: MavlinkLink, profile: AutopilotProfile, vehicle: VehicleProfile, *, climb_rate: bool,
                 pose_rate_hz: float | None, status_rate_hz: float, command_timeout_s: float, command_retries: int,
                 event: Callable[[str], None]) -> None:
        self._link = link
        self._profile = profile
        self.vehicle = vehicle
        self.climb_rate = climb_rate
        self.speed_up_m_s = _ARDUPILOT_SPEED_UP_CM_S / 100.0
        self.speed_dn_m_s = _ARDUPILOT_SPEED_DN_CM_S / 100.0
        self.params: dict[str, float] = {}
        self._timeout_s = command_timeout_s
        self._retries = command_retries
        self._event = event
        self._steps: collections.deque[_Step] = collections.deque()
        streams = [(245, 5.0), (1, status_rate_hz)]
        if pose_rate_hz is not None:
            streams += [(32, pose_rate_hz), (31, pose_rate_hz)]
        else:
            # The flight's clock is the vehicle's (flight.offboard.clock.VehicleClock): it needs stamped
            # telemetry even when poses come from mocap, and ArduPilot sends none unasked.
            streams += [(31, _CLOCK_RATE_HZ)]
        for msg_id, rate in streams:
            label = f"{MESSAGE_NAMES.get(msg_id, msg_id)} at {rate:g} Hz"
            self._steps.append(_Step(f"SET_MESSAGE_INTERVAL {label}", self._interval_done(label),
                                     command=MAV_CMD_SET_MESSAGE_INTERVAL, params=(float(msg_id), 1e6 / rate)))
        self._steps.append(_Step(f"read {profile.hover_thrust_param}", self._hover_done, param=profile.hover_thrust_param))
        self._steps.append(_Step(f"read {profile.setpoint_timeout_param}", self._timeout_done, param=profile.setpoint_timeout_param))
        if profile.name == "ardupilot":
            self._steps.append(_Step("read GUID_OPTIONS", self._guid_options_done, param="GUID_OPTIONS"))
            if climb_rate:
                for name in ("WPNAV_SPEED_UP", "WPNAV_SPEED_DN"):
                    self._steps.append(_Step(f"read {name}", self._speed_done(name), param=name))
            self._steps.append(_Step("read FS_GCS_ENABLE", self._fs_gcs_done, param="FS_GCS_ENABLE"))

    def offer(self, answer: CommandAck | ParamValue) -> bool:
        """Hand over an answer from the vehicle; True if it was the one the current request waits for."""
        if isinstance(answer, ParamValue):
            self.params[answer.name] = answer.value
        step = self._steps[0] if self._steps else None
        if step is None or not step.attempts:
            return False
        if isinstance(answer, CommandAck) and not step.param and answer.command == step.command:
            step.answer = answer
            return True
        if isinstance(answer, ParamValue) and step.param == answer.name:
            step.answer = answer
            return True
        return False

    def advance(self, now: float) -> tuple[bool, str | None]:
        """Send or resend what is due; ``(done, why)``: all answered (or given up), or the reason setup failed."""
        while self._steps:
            step = self._steps[0]
            timed_out = now - step.sent_at >= self._timeout_s
            if step.answer is None and not (timed_out and step.attempts > self._retries):
                if timed_out:
                    self._send(step)
                    step.attempts += 1
                    step.sent_at = now
                return False, None
            self._steps.popleft()
            why = step.on_done(step.answer)
            if why is not None:
                return False, why
        return True, None

    def _send(self, step: _Step) -> None:
        if step.param:
            if step.set_value is None:
                self._link.queue_param_read(step.param)
            else:
                self._link.queue_param_set(step.param, step.set_value, step.param_type)
        else:
            self._link.queue_command(step.command, step.params, confirmation=step.attempts)

    # ------------------------------------------------------------ answers
    def _interval_done(self, label: str) -> Callable[[Answer], str | None]:
        def done(answer: Answer) -> str | None:
            if isinstance(answer, CommandAck):
                word = CommandRejected.RESULT_NAMES.get(answer.result, f"result {answer.result}")
                self._event(f"setup: MAV_CMD_SET_MESSAGE_INTERVAL {label}: {word}")
            else:
                self._event(f"setup: MAV_CMD_SET_MESSAGE_INTERVAL {label}: never acknowledged ({self._retries + 1} tries)")
            return None
        return done

    def _hover_done(self, answer: Answer) -> str | None:
        name = self._profile.hover_thrust_param
        own = self.vehicle.hover_thrust
        if isinstance(answer, ParamValue) and 0.05 <= answer.value <= 0.95:
            u = answer.value
            k = self.vehicle.thrust_model_factor
            max_thrust_n = self.vehicle.mass_kg * GRAVITY_M_S2 / ((1.0 - k) * u + k * u * u)
            if abs(u - own) > 1e-6:
                self.vehicle = dataclasses.replace(self.vehicle, max_thrust_n=max_thrust_n)
            self._event(f"setup: hover thrust {u:.4f} from {name} (profile {own:.4f})")
        elif isinstance(answer, ParamValue):
            self._event(f"setup: {name} = {answer.value:g} is implausible; hover thrust {own:.4f} from the profile")
        else:
            self._event(f"setup: {name} not reported; hover thrust {own:.4f} from the profile")
        return None

    def _timeout_done(self, answer: Answer) -> str | None:
        name = self._profile.setpoint_timeout_param
        if isinstance(answer, ParamValue):
            self._event(f"setup: {name} = {answer.value:g} s (setpoint-loss timeout)")
        else:
            self._event(f"setup: {name} not reported")
        return None

    def _guid_options_done(self, answer: Answer) -> str | None:
        if not isinstance(answer, ParamValue):
            return "GUID_OPTIONS could not be read, so the meaning of thrust is unknown"
        value = int(answer.value)
        want = value & ~_GUID_OPTIONS_THRUST if self.climb_rate else value | _GUID_OPTIONS_THRUST
        meaning = "a climb rate (0.5 holds altitude)" if self.climb_rate else "thrust"
        if value == want:
            self._event(f"setup: GUID_OPTIONS = {value}: thrust means {meaning}")
            return None
        self._set_int_param("GUID_OPTIONS", want, f"thrust means {meaning}", f"thrust would not mean {meaning}")
        return None

    def _fs_gcs_done(self, answer: Answer) -> str | None:
        """FS_GCS_ENABLE read: 0 is set to Land; then the GCS system id, for the failsafe to watch us."""
        if not isinstance(answer, ParamValue):
            self._event("setup: FS_GCS_ENABLE not reported: if this process dies, nothing lands the vehicle "
                        "(GUID_TIMEOUT only levels and holds)")
            return None
        value = int(answer.value)
        if value != 0:
            # A GCS failsafe the user set up watches the user's ground station: theirs to keep.
            self._event(f"setup: FS_GCS_ENABLE = {value} kept, with its ground station: if this process dies "
                        "while that ground station stays, GUID_TIMEOUT only levels and holds")
            return None
        self._steps.appendleft(_Step("read MAV_GCS_SYSID", self._gcs_sysid_done("MAV_GCS_SYSID"), param="MAV_GCS_SYSID"))
        self._set_int_param("FS_GCS_ENABLE", _FS_GCS_LAND, "the vehicle lands if this process dies",
                            "the vehicle would hover on if this process died")
        return None

    def _gcs_sysid_done(self, name: str) -> Callable[[Answer], str | None]:
        """The GCS system id (MAV_GCS_SYSID; SYSID_MYGCS before Copter 4.7) set to ours, read back."""
        # The link's own codec holds the system id every packet of ours carries.
        own = int(self._link._mav.srcSystem)

        def done(answer: Answer) -> str | None:
            if not isinstance(answer, ParamValue):
                if name == "MAV_GCS_SYSID":
                    self._steps.appendleft(_Step("read SYSID_MYGCS", self._gcs_sysid_done("SYSID_MYGCS"), param="SYSID_MYGCS"))
                    return None
                self._event("setup: neither MAV_GCS_SYSID nor SYSID_MYGCS reported: the GCS failsafe may not watch this process")
                return None
            if int(answer.value) == own:
                self._event(f"setup: {name} = {own}: the GCS failsafe watches this process's HEARTBEAT")
                return None
            self._set_int_param(name, own, "the GCS failsafe watches this process's HEARTBEAT",
                                "the GCS failsafe would not see this process die", was=int(answer.value))
            return None
        return done

    def _set_int_param(self, name: str, want: int, done: str, failed: str, *, was: int | None = None) -> None:
        """Set integer parameter ``name`` to ``want`` next, and check the autopilot's echo.

        The echo holding ``want`` is the event ``setup: NAME set to WANT [(was N)] and verified: DONE``;
        anything else (or no answer) ends the setup with ``setting NAME to WANT failed (...); FAILED``.
        """
        before = "" if was is None else f" (was {was})"

        def verified(echo: Answer) -> str | None:
            if isinstance(echo, ParamValue) and int(echo.value) == want:
                self._event(f"setup: {name} set to {want}{before} and verified: {done}")
                return None
            got = f"it holds {int(echo.value)}" if isinstance(echo, ParamValue) else "no answer"
            return f"setting {name} to {want} failed ({got}); {failed}"

        self._steps.appendleft(_Step(f"set {name} {want}", verified, param=name, set_value=float(want),
                                     param_type=_MAV_PARAM_TYPE_INT32))

    def _speed_done(self, name: str) -> Callable[[Answer], str | None]:
        def done(answer: Answer) -> str | None:
            if isinstance(answer, ParamValue) and answer.value > 0:
                if name == "WPNAV_SPEED_UP":
                    self.speed_up_m_s = answer.value / 100.0
                else:
                    self.speed_dn_m_s = answer.value / 100.0
                self._event(f"setup: {name} = {answer.value:g} cm/s (climb-rate thrust scale)")
                return None
            return f"{name} could not be read; the climb-rate meaning of thrust has no scale"
        return done
