"""The PREFLIGHT setup requests, against a scripted autopilot on an in-memory link."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import LinkTimeout
from flight.files import load_vehicle
from flight.mavlink.autopilots import ARDUPILOT, PX4, AutopilotProfile
from flight.mavlink.events import MAV_CMD_SET_MESSAGE_INTERVAL, CommandAck, ParamValue
from flight.mavlink.link import MavlinkLink
from flight.mavlink.setup import SetupSequence
from flight.mavlink.transport import MemoryTransport, memory_pair

TIMEOUT_S, RETRIES = 0.5, 3


def _sequence(profile: AutopilotProfile) -> tuple[SetupSequence, list[str], MavlinkLink, MemoryTransport]:
    ours, theirs = memory_pair()
    events: list[str] = []
    link = MavlinkLink(ours)
    setup = SetupSequence(link, profile, load_vehicle("nano"), climb_rate=False, pose_rate_hz=None, status_rate_hz=2.0,
                          command_timeout_s=TIMEOUT_S, command_retries=RETRIES, event=events.append)
    return setup, events, link, theirs


def _sent(theirs: MemoryTransport) -> list[Any]:
    parser = mavlink2.MAVLink(None)
    out: list[Any] = []
    while True:
        try:
            data = theirs.receive(0.0)
        except LinkTimeout:
            return out
        out += parser.parse_buffer(data) or []


def test_that_an_autopilot_that_never_answers_is_asked_four_times_then_given_up_on() -> None:
    # Fixture: PX4, nothing ever answers
    setup, events, link, theirs = _sequence(PX4)
    # Test: step the clock by the command timeout until done
    now, done, why = 0.0, False, None
    while not done and why is None and now < 60.0:
        done, why = setup.advance(now)
        link.flush()
        now += TIMEOUT_S
    sent = _sent(theirs)
    # Assert: every request tried 1 + RETRIES times, in order, and said so; the profile's hover thrust kept
    assert done and why is None
    intervals = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command == MAV_CMD_SET_MESSAGE_INTERVAL]
    reads = [m.param_id for m in sent if m.get_type() == "PARAM_REQUEST_READ"]
    assert len(intervals) == 3 * (RETRIES + 1)  # EXTENDED_SYS_STATE, SYS_STATUS, ATTITUDE_QUATERNION (the clock)
    assert {int(m.param1) for m in intervals} == {245, 1, 31}
    assert [m.confirmation for m in intervals[: RETRIES + 1]] == list(range(RETRIES + 1))
    assert reads == ["MPC_THR_HOVER"] * (RETRIES + 1) + ["COM_OF_LOSS_T"] * (RETRIES + 1)
    assert any("never acknowledged (4 tries)" in e for e in events)
    assert "setup: MPC_THR_HOVER not reported; hover thrust" in " ".join(events)
    assert setup.vehicle == load_vehicle("nano")


def test_that_the_reported_hover_thrust_rescales_the_thrust_curve() -> None:
    # Fixture
    setup, events, _, _ = _sequence(PX4)
    # Test: answer each request as it comes
    answers = [CommandAck(MAV_CMD_SET_MESSAGE_INTERVAL, 0)] * 3 + [ParamValue("MPC_THR_HOVER", 0.5, 9), ParamValue("COM_OF_LOSS_T", 1.0, 9)]
    for k, answer in enumerate(answers):
        setup.advance(float(k))
        assert setup.offer(answer)
    done, why = setup.advance(10.0)
    # Assert: hover at 0.5 of the new curve holds the believed mass
    assert done and why is None
    assert setup.vehicle.hover_thrust == pytest.approx(0.5)
    assert "setup: COM_OF_LOSS_T = 1 s (setpoint-loss timeout)" in events


def test_that_an_answer_nobody_waits_for_is_not_taken() -> None:
    # Fixture: the first request (an interval) has not been sent yet
    setup, _, _, _ = _sequence(PX4)
    # Test / Assert
    assert not setup.offer(CommandAck(MAV_CMD_SET_MESSAGE_INTERVAL, 0))
    setup.advance(0.0)
    assert not setup.offer(ParamValue("MPC_THR_HOVER", 0.5, 9))  # a parameter while a command waits
    assert setup.params == {"MPC_THR_HOVER": 0.5}
    assert setup.offer(CommandAck(MAV_CMD_SET_MESSAGE_INTERVAL, 0))


def test_that_ardupilot_fails_setup_when_guid_options_will_not_hold_the_thrust_bit() -> None:
    # Fixture: ArduPilot with GUID_OPTIONS 0, and a write that does not stick
    setup, _, _, _ = _sequence(ARDUPILOT)
    answers = ([CommandAck(MAV_CMD_SET_MESSAGE_INTERVAL, 0)] * 3
               + [ParamValue("MOT_THST_HOVER", 0.35, 9), ParamValue("GUID_TIMEOUT", 3.0, 9),
                  ParamValue("GUID_OPTIONS", 0.0, 6), ParamValue("GUID_OPTIONS", 0.0, 6)])
    # Test
    why = None
    for k, answer in enumerate(answers):
        _, why = setup.advance(float(k))
        assert why is None
        assert setup.offer(answer)
    done, why = setup.advance(10.0)
    # Assert: refused with the reason, before anything arms
    assert not done
    assert why == "setting GUID_OPTIONS to 8 failed (it holds 0); thrust would not mean thrust"


def _against(setup: SetupSequence, link: MavlinkLink, theirs: MemoryTransport, params: dict[str, float],
             sticky: bool = True) -> tuple[bool, str | None, dict[str, float]]:
    """Run ``setup`` against a scripted ArduPilot holding ``params`` (a name not in it is never answered;
    ``sticky`` False: writes do not hold); returns (done, why, the parameters after)."""
    now, done, why = 0.0, False, None
    while not done and why is None and now < 120.0:
        done, why = setup.advance(now)
        link.flush()
        for m in _sent(theirs):
            kind = m.get_type()
            if kind == "COMMAND_LONG":
                setup.offer(CommandAck(int(m.command), 0))
            elif kind in ("PARAM_REQUEST_READ", "PARAM_SET") and m.param_id in params:
                if kind == "PARAM_SET" and sticky:
                    params[m.param_id] = float(m.param_value)
                setup.offer(ParamValue(m.param_id, params[m.param_id], 6))
        now += TIMEOUT_S / 5
    return done, why, params


_ARDUCOPTER = {"MOT_THST_HOVER": 0.39, "GUID_TIMEOUT": 3.0, "GUID_OPTIONS": 8.0}


def test_that_ardupilot_setup_makes_its_gcs_failsafe_land_when_this_process_dies() -> None:
    # Fixture: ArduCopter 4.7 with its defaults: no GCS failsafe, a ground station's system id
    setup, events, link, theirs = _sequence(ARDUPILOT)
    # Test
    done, why, params = _against(setup, link, theirs, {**_ARDUCOPTER, "FS_GCS_ENABLE": 0.0, "MAV_GCS_SYSID": 255.0})
    # Assert: Land on GCS loss, and we (system 1) are the GCS it watches
    assert done and why is None
    assert params["FS_GCS_ENABLE"] == 5.0 and params["MAV_GCS_SYSID"] == 1.0
    assert "setup: FS_GCS_ENABLE set to 5 and verified: the vehicle lands if this process dies" in events
    assert any(e.startswith("setup: MAV_GCS_SYSID set to 1 (was 255) and verified") for e in events)


def test_that_a_users_gcs_failsafe_is_kept_with_its_ground_station() -> None:
    # Fixture: the user's GCS failsafe (RTL) watching the user's ground station (255)
    setup, events, link, theirs = _sequence(ARDUPILOT)
    # Test
    done, why, params = _against(setup, link, theirs, {**_ARDUCOPTER, "FS_GCS_ENABLE": 1.0, "MAV_GCS_SYSID": 255.0})
    # Assert: neither touched, and the gap said
    assert done and why is None
    assert params["FS_GCS_ENABLE"] == 1.0 and params["MAV_GCS_SYSID"] == 255.0
    assert any(e.startswith("setup: FS_GCS_ENABLE = 1 kept, with its ground station") for e in events)


def test_that_an_older_copter_gets_sysid_mygcs() -> None:
    # Fixture: Copter before 4.7: SYSID_MYGCS, no MAV_GCS_SYSID
    setup, events, link, theirs = _sequence(ARDUPILOT)
    # Test
    done, why, params = _against(setup, link, theirs, {**_ARDUCOPTER, "FS_GCS_ENABLE": 0.0, "SYSID_MYGCS": 255.0})
    # Assert
    assert done and why is None
    assert params["FS_GCS_ENABLE"] == 5.0 and params["SYSID_MYGCS"] == 1.0
    assert any(e.startswith("setup: SYSID_MYGCS set to 1 (was 255) and verified") for e in events)


def test_that_an_ardupilot_without_a_gcs_failsafe_is_flown_with_a_warning() -> None:
    # Fixture: no FS_GCS_ENABLE at all (the bundled emulator's ArduPilot flavour)
    setup, events, link, theirs = _sequence(ARDUPILOT)
    # Test
    done, why, _ = _against(setup, link, theirs, dict(_ARDUCOPTER))
    # Assert
    assert done and why is None
    assert any(e.startswith("setup: FS_GCS_ENABLE not reported: if this process dies, nothing lands") for e in events)


def test_that_ardupilot_setup_fails_when_the_gcs_failsafe_will_not_hold() -> None:
    # Fixture: writes that do not stick
    setup, _, link, theirs = _sequence(ARDUPILOT)
    # Test
    done, why, _ = _against(setup, link, theirs, {**_ARDUCOPTER, "FS_GCS_ENABLE": 0.0, "MAV_GCS_SYSID": 255.0}, sticky=False)
    # Assert: refused before anything arms
    assert not done
    assert why == "setting FS_GCS_ENABLE to 5 failed (it holds 0); the vehicle would hover on if this process died"

