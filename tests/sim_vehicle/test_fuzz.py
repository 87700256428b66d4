"""Fuzzing the emulator's message handling over real loopback UDP, in lockstep.

The emulator runs in a thread behind a real UDP socket; the test is its
lockstep peer.  Each example is one tick: the test sends a fuzzed datagram
(random bytes; well-formed frames of every message of the common dialect, in
MAVLink 2 and 1, with any field values and any target; frames with a bad CRC
or an undefined id; setpoints, commands and parameters with absurd values),
then the TIMESYNC reply that ends the tick, and reads the next tick.  By then
the emulator has applied the datagram, so its counters say what it made of
each piece, and they must match what was sent wherever the kind is known.
Whatever comes, it must keep ticking, never arm, never move, and keep its
state finite; a rejected setpoint must change nothing, so the setpoint-loss
failsafe lands a vehicle that receives nothing else.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import LinkTimeout
from flight.files import load_vehicle
from flight.mavlink.transport import UdpTransport
from sim_vehicle.inbound import PARAM_RANGES
from sim_vehicle.messages import wire_index
from sim_vehicle.mocap import MocapConfig
from sim_vehicle.server import EmulatorConfig, EmulatorServer
from tests.mavlink_fuzz import (
    Part,
    corrupt_frames,
    frames,
    garbage,
    join,
    pack,
    unknown_frames,
    values_of,
    with_fields,
)

WAIT_S = 10.0  # the longest wait for a tick: far beyond any tick, so only a dead emulator runs it out
HANDLED = (11, 20, 21, 23, 66, 76, 82)  # messages whose handling can raise a foreign or rejected count
COUNTERS = ("packets_received", "bad_packets", "unknown_packets", "foreign_packets", "rejected_attitudes",
            "rejected_thrusts", "rejected_commands", "rejected_params")
# DO_SET_MODE to a mode that arms without a setpoint stream: POSCTL (PX4), STABILIZE (ArduPilot).
HOLD_MODE = {"px4": 3.0, "ardupilot": 0.0}
BAD_FLOATS = st.sampled_from((math.nan, math.inf, -math.inf))


def is_arm_command(part: Part) -> bool:
    """Whether a random frame is a well-formed arm command (param1 exactly 1), whatever its target."""
    return part.msg_id == 76 and part.values[wire_index(76, "command")] == 400 and part.values[0] == 1.0


# ----------------------------------------------------------------------------- strategies
@st.composite
def absurd_setpoints(draw: st.DrawFn) -> Part:
    """A SET_ATTITUDE_TARGET for us that flies (type_mask clears ATTITUDE_IGNORE and THROTTLE_IGNORE)
    with a NaN/infinite/non-unit quaternion, or a unit one and a NaN/infinite/out-of-range thrust."""
    values = draw(values_of(82))
    mask = draw(st.sampled_from((0, 7, 1, 3, 4)))
    if draw(st.booleans()):
        bad = draw(st.one_of(BAD_FLOATS, st.sampled_from((2.0, 3.4e38, -3.4e38))))  # never makes a unit q
        q = draw(st.sampled_from(((bad, 0.0, 0.0, 0.0), (1.0, bad, 0.0, 0.0), (0.5, 0.5, 0.5, bad),
                                  (0.0, 0.0, 0.0, 0.0), (0.9, 0.0, 0.0, 0.0), (1.0, 1.0, 0.0, 0.0))))
        thrust, expect = draw(st.floats(width=32)), "rejected_attitudes"
    else:
        q = draw(st.sampled_from(((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.5, 0.5, 0.5, 0.5))))
        thrust, expect = draw(st.one_of(BAD_FLOATS, st.sampled_from((1.5, -1.5, 3.4e38, -3.4e38)))), "rejected_thrusts"
    values = with_fields(82, values, q=q, thrust=thrust, type_mask=mask, target_system=draw(st.sampled_from((0, 1))),
                         target_component=draw(st.sampled_from((0, 1))))
    return Part("frame", pack(82, values, system=255, component=190), 82, 255, 190, values, expect)


@st.composite
def absurd_commands(draw: st.DrawFn) -> Part:
    """A COMMAND_LONG for us whose read parameters are NaN, infinite or out of range (answered DENIED)."""
    values = list(draw(values_of(76)))
    command = draw(st.sampled_from((400, 176, 511, 512)))
    params = [draw(st.sampled_from((0.0, 1.0, 6.0, 148.0))) for _ in range(7)]
    if command == 400:
        slot = draw(st.sampled_from((0, 1)))
        params[slot] = draw(st.one_of(BAD_FLOATS, st.sampled_from((0.5, 2.0, -1.0)))) if slot == 0 else draw(BAD_FLOATS)
    elif command == 176:
        params[draw(st.integers(0, 2))] = draw(st.one_of(BAD_FLOATS, st.sampled_from((-1.0, 1e10, -3.4e38))))
    else:
        params[draw(st.integers(0, 1 if command == 511 else 0))] = draw(BAD_FLOATS)
    fields = with_fields(76, tuple(values), param1=params[0], command=command, target_system=draw(st.sampled_from((0, 1))),
                         target_component=draw(st.sampled_from((0, 1))))
    fields = with_fields(76, fields, **{f"param{i + 1}": params[i] for i in range(1, 7)})
    return Part("frame", pack(76, fields, system=255, component=190), 76, 255, 190, fields, "rejected_commands")


def absurd_params(flavour: str) -> st.SearchStrategy[Part]:
    """A PARAM_SET for us of a known name with a NaN, infinite or out-of-range value, or of an unknown name."""
    names = {"px4": ("COM_OF_LOSS_T", "MPC_THR_HOVER", "COM_DISARM_LAND", "MIS_TAKEOFF_ALT"),
             "ardupilot": ("GUID_TIMEOUT", "GUID_OPTIONS", "WPNAV_SPEED_UP", "LAND_SPEED")}[flavour]

    @st.composite
    def build(draw: st.DrawFn) -> Part:
        name = draw(st.sampled_from(names + ("NO_SUCH_PARAM",)))
        low, high = PARAM_RANGES.get(name, (0.0, 1.0))
        value = draw(st.one_of(BAD_FLOATS, st.sampled_from((low - 1.0, high * 2.0 + 1.0, -3.4e38, 3.4e38))))
        if name == "NO_SUCH_PARAM":
            value = 1.0
        values = with_fields(23, draw(values_of(23)), param_id=name.encode(), param_value=value,
                             target_system=draw(st.sampled_from((0, 1))), target_component=draw(st.sampled_from((0, 1))))
        return Part("frame", pack(23, values, system=255, component=190), 23, 255, 190, values, "rejected_params")

    return build()


@st.composite
def foreign_messages(draw: st.DrawFn) -> Part:
    """A message the emulator acts on, addressed to another system or component."""
    msg_id = draw(st.sampled_from(HANDLED))
    values = draw(values_of(msg_id))
    system = draw(st.sampled_from((2, 7, 255)))
    names = mavlink2.mavlink_map[msg_id].ordered_fieldnames
    if "target_component" in names and draw(st.booleans()):
        values = with_fields(msg_id, values, target_system=1, target_component=draw(st.sampled_from((2, 191, 255))))
    else:
        values = with_fields(msg_id, values, target_system=system)
    return Part("frame", pack(msg_id, values, system=255, component=190), msg_id, 255, 190, values, "foreign_packets")


def parts(flavour: str) -> st.SearchStrategy[list[Part]]:
    """The pieces of one datagram: up to six, of every kind."""
    one = st.one_of(frames().filter(lambda p: not is_arm_command(p)), frames(ids=HANDLED).filter(lambda p: not is_arm_command(p)),
                    corrupt_frames(), unknown_frames(), garbage(), absurd_setpoints(), absurd_commands(),
                    absurd_params(flavour), foreign_messages())
    return st.lists(one, min_size=1, max_size=6)


# ----------------------------------------------------------------------------- the peer
class LockstepPeer:
    """The emulator in a thread behind real loopback UDP, and the test as its lockstep peer."""

    def __init__(self, flavour: str) -> None:
        self.flavour = flavour
        config = EmulatorConfig(vehicle=load_vehicle("nano"), mocap=MocapConfig(rate_hz=200.0), flavour=flavour, seed=3)
        self.server_transport = UdpTransport.listen("127.0.0.1", 0)
        self.server = EmulatorServer(self.server_transport, config, lockstep=True, speed=None,
                                     lockstep_timeout_s=2 * WAIT_S)
        self.sim = self.server.sim
        self.transport = UdpTransport.connect(*self.server_transport.local_address)
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="emulator", daemon=True)
        self.ts1 = 0
        self.start_position = self.sim.state.position_m

    def _run(self) -> None:
        try:
            self.server.run()
        except BaseException as error:  # noqa: BLE001 - the test reports it
            self.error = error

    def start(self) -> None:
        self.thread.start()
        self.transport.send(bytes(self.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(self.mav)))
        self.next_tick()

    def next_tick(self) -> list[Any]:
        """The messages up to and including the next tick's TIMESYNC request (its ``ts1`` is kept)."""
        messages: list[Any] = []
        while True:
            try:
                data = self.transport.receive(WAIT_S)
            except LinkTimeout:
                raise AssertionError(f"no lockstep tick from the emulator within {WAIT_S} s "
                                     f"(thread alive: {self.thread.is_alive()}, error: {self.error!r})") from None
            for msg in self.mav.parse_buffer(data) or []:
                messages.append(msg)
                if msg.get_msgId() == 111 and msg.tc1 == 0:
                    self.ts1 = msg.ts1
                    return messages

    def exchange(self, datagram: bytes) -> list[Any]:
        """Send ``datagram`` in this tick, then the reply that ends it; the next tick's messages."""
        if datagram:
            self.transport.send(datagram)
        self.transport.send(bytes(self.mav.timesync_encode(self.ts1, self.ts1).pack(self.mav)))
        return self.next_tick()

    def command(self, command: int, *params: float) -> int:
        """A well-formed, correctly targeted COMMAND_LONG; the MAV_RESULT it is answered with."""
        p = list(params) + [0.0] * (7 - len(params))
        answer = self.exchange(bytes(self.mav.command_long_encode(1, 1, command, 0, *p).pack(self.mav)))
        results = [m.result for m in answer if m.get_msgId() == 77 and m.command == command]
        assert len(results) == 1, f"one COMMAND_ACK for {command} expected, got {results}"
        return int(results[0])

    def counters(self) -> dict[str, int]:
        stats = self.server.stats
        return {name: int(getattr(stats, name)) for name in COUNTERS}

    def stop(self) -> None:
        self.server.stop_requested = True
        self.transport.send(bytes(self.mav.timesync_encode(self.ts1, self.ts1).pack(self.mav)))
        self.thread.join(WAIT_S)
        self.transport.close()
        self.server_transport.close()


@pytest.fixture(params=["px4", "ardupilot"])
def peer(request: pytest.FixtureRequest) -> Iterator[LockstepPeer]:
    peer = LockstepPeer(request.param)
    peer.start()
    yield peer
    peer.stop()
    assert not peer.thread.is_alive() and peer.error is None, peer.error


def assert_safe(peer: LockstepPeer) -> None:
    """Not armed, not moved, every number of the state finite."""
    sim = peer.sim
    state = sim.state
    assert not sim.autopilot.armed, sim.autopilot.events[-3:]
    assert state.position_m == peer.start_position and state.on_ground
    numbers = (*state.position_m, *state.velocity_m_s, *state.attitude, *state.angular_velocity_rad_s,
               *state.rotor_thrust_n)
    assert all(math.isfinite(x) for x in numbers), state


FUZZ = settings(max_examples=400, derandomize=True, suppress_health_check=[HealthCheck.too_slow,
                                                                           HealthCheck.function_scoped_fixture])


# ----------------------------------------------------------------------------- tests
def test_that_fuzzed_datagrams_are_counted_by_kind_and_never_arm_or_move_the_vehicle(peer: LockstepPeer) -> None:
    # Fixture: the emulator ticking in lockstep with the test (see the module docstring).
    acks_denied = 0

    @FUZZ
    @given(pieces=parts(peer.flavour))
    def fuzz(pieces: list[Part]) -> None:
        nonlocal acks_denied
        datagram, runs = join(pieces)
        before = peer.counters()
        # Test
        answer = peer.exchange(datagram)
        # Assert: each piece counted as what it is; the vehicle untouched.
        after = peer.counters()
        delta = {name: after[name] - before[name] for name in COUNTERS}
        kinds = [p.kind for p in pieces]
        valid = kinds.count("frame")
        assert delta["packets_received"] == valid + 1  # and the tick's reply
        assert delta["bad_packets"] == kinds.count("corrupt") + runs
        assert delta["unknown_packets"] == kinds.count("unknown")
        exact = not any(p.kind == "frame" and not p.expect and p.msg_id in HANDLED for p in pieces)
        for name in COUNTERS[3:]:
            expected = sum(p.expect == name for p in pieces)
            assert delta[name] == expected if exact else delta[name] >= expected, (name, delta, pieces)
        denied = [m for m in answer if m.get_msgId() == 77 and m.result == 2]
        assert len(denied) >= sum(p.expect == "rejected_commands" for p in pieces)
        acks_denied += len(denied)
        assert_safe(peer)

    fuzz()
    # Assert: it still answers, and a well-formed arm command still arms it (then it disarms).
    assert acks_denied > 0
    assert peer.command(176, 1.0, HOLD_MODE[peer.flavour]) == 0
    assert peer.command(400, 1.0) == 0
    assert peer.sim.autopilot.armed
    assert peer.command(400, 0.0) == 0
    assert not peer.sim.autopilot.armed


def test_that_random_bytes_never_stop_the_emulator_nor_arm_it(peer: LockstepPeer) -> None:
    # Fixture: the emulator ticking in lockstep with the test.
    before = peer.counters()

    @FUZZ
    @given(data=st.binary(min_size=1, max_size=600))
    def fuzz(data: bytes) -> None:
        # Test
        peer.exchange(data)
        # Assert
        assert_safe(peer)

    fuzz()
    # Assert: the bytes were counted as damage, and the emulator answers a TIMESYNC request of ours.
    assert peer.counters()["bad_packets"] > before["bad_packets"]
    answer = peer.exchange(bytes(peer.mav.timesync_encode(0, 4242).pack(peer.mav)))
    assert any(m.get_msgId() == 111 and m.ts1 == 4242 and m.tc1 > 0 for m in answer)


@pytest.mark.parametrize("absurd", ["nan_quaternion", "non_unit_quaternion", "nan_thrust", "huge_thrust"])
def test_that_a_rejected_setpoint_changes_nothing_and_the_setpoint_loss_failsafe_follows(peer: LockstepPeer,
                                                                                         absurd: str) -> None:
    # Fixture: armed and climbing on a good setpoint stream (PX4 OFFBOARD; ArduPilot GUIDED_NOGPS, thrust as thrust).
    mav, sim = peer.mav, peer.sim
    ap = sim.autopilot
    level = (1.0, 0.0, 0.0, 0.0)
    climb = 0.6  # above the nano's hover thrust, 0.475

    def setpoint(q: tuple[float, ...], thrust: float) -> bytes:
        values = (int(sim.time_s * 1000), *q, 0.0, 0.0, 0.0, thrust, 1, 1, 7)
        return pack(82, values, system=255, component=190)

    if peer.flavour == "ardupilot":
        peer.exchange(bytes(mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8.0, 6).pack(mav)))
        assert peer.command(176, 1.0, 20.0) == 0
    for _ in range(40):
        peer.exchange(setpoint(level, climb))
    if peer.flavour == "px4":
        assert peer.command(176, 1.0, 6.0) == 0
    assert peer.command(400, 1.0) == 0
    for _ in range(400):
        if sim.state.position_m[2] >= 0.3:
            break
        peer.exchange(setpoint(level, climb))
    last_good_s = sim.time_s  # the tick at which the last good setpoint was applied
    peer.exchange(setpoint(level, climb))
    received = ap.setpoints_received
    rejected = peer.server.stats.rejected_attitudes + peer.server.stats.rejected_thrusts
    bad = {"nan_quaternion": setpoint((math.nan, 0.0, 0.0, 0.0), climb),
           "non_unit_quaternion": setpoint((0.9, 0.0, 0.0, 0.0), climb),
           "nan_thrust": setpoint(level, math.nan), "huge_thrust": setpoint(level, 3.4e38)}[absurd]
    # Test: nothing but absurd setpoints from now on: until PX4 has landed and disarmed (at most 30 s),
    # or for 5 s on ArduPilot.
    ticks = 0
    while ticks < (6000 if peer.flavour == "px4" else 1000) and ap.armed:
        peer.exchange(bad)
        ticks += 1
    # Assert: every one rejected and none taken, so the last good one held until the setpoint-loss
    # timeout (COM_OF_LOSS_T 1 s, GUID_TIMEOUT 3 s) and the failsafe followed: PX4 lands and
    # disarms; ArduPilot levels and holds, still armed, as it does.
    assert peer.server.stats.rejected_attitudes + peer.server.stats.rejected_thrusts - rejected == ticks
    assert ap.setpoints_received == received
    timeout_s = 1.0 if peer.flavour == "px4" else 3.0
    text = "failsafe: offboard setpoints lost" if peer.flavour == "px4" else "GUID_TIMEOUT"
    when = [t for t, what in ap.events if what.startswith(text)]
    assert len(when) == 1 and abs(when[0] - (last_good_s + timeout_s)) < 0.02, (last_good_s, ap.events[-4:])
    if peer.flavour == "px4":
        assert not ap.armed and sim.state.on_ground, ap.events[-4:]
    else:
        assert ap.armed and sim.state.position_m[2] > 0.3 and abs(sim.state.velocity_m_s[2]) < 0.05
    assert all(math.isfinite(x) for x in (*sim.state.position_m, *sim.state.velocity_m_s, *sim.state.attitude))
