"""The phase machine against duplicated and reordered messages, and its anomaly counts.

The flight runs over a real loopback UDP link to a socket standing in for the vehicle; the
messages the vehicle would send are handed to the flight as the link's events, in the order a
faulty link delivers them, so each case is exact.  Flights through the same faults against the
emulator are in ``tests/e2e/test_pose_faults.py``.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from flight.control.controllers import PDController
from flight.flightplan import make_flight_plan
from flight.mavlink.autopilots import resolve_profile
from flight.mavlink.events import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    CommandAck,
    Heartbeat,
    MocapPose,
    TickRequest,
)
from flight.mavlink.link import MavlinkLink
from flight.mavlink.transport import UdpTransport
from flight.mission import mission_from_mapping
from flight.offboard.config import FlightConfig
from flight.offboard.machine import OffboardFlight
from flight.offboard.result import ANOMALY_KINDS, FlightResult, Outcome, Phase

ROUTE = {"route": {"waypoints": [[0, 0, 0.8], [0.4, 0.2, 0.8]]}, "trajectory": {"segment_time_s": 1.5}, "hold_s": 0.5}
LEVEL = (1.0, 0.0, 0.0, 0.0)
MAV_AUTOPILOT_PX4 = 12
PX4_OFFBOARD = 6 << 16  # PX4's custom_mode for OFFBOARD (main mode 6)
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED


@pytest.fixture
def vehicle_socket() -> Iterator[socket.socket]:
    """A UDP socket on loopback standing in for the vehicle (it only receives)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(1.0)
    yield sock
    sock.close()


@pytest.fixture
def flight(vehicle_socket: socket.socket, tmp_path: Path) -> Iterator[OffboardFlight]:
    """A lockstep flight of ROUTE over a real UDP link, its autopilot known to be PX4."""
    mission = mission_from_mapping(ROUTE, tmp_path / "route.yaml")
    plan = make_flight_plan(mission)
    v = mission.vehicle
    controller = PDController(mission.controller.gains, mass_kg=v.mass_kg, max_thrust_n=v.max_thrust_n,
                              max_tilt_rad=math.radians(v.limits.max_tilt_deg))
    link = MavlinkLink(UdpTransport.connect(*vehicle_socket.getsockname()))
    f = OffboardFlight(link, plan.trajectory, controller, v, FlightConfig(), lockstep=True)
    f._profile = resolve_profile("auto", MAV_AUTOPILOT_PX4)
    yield f
    link.close()


def heartbeat(armed: bool, custom_mode: int = PX4_OFFBOARD) -> Heartbeat:
    return Heartbeat(system_id=1, component_id=1, vehicle_type=2, autopilot=MAV_AUTOPILOT_PX4,
                     base_mode=ARMED if armed else 0, custom_mode=custom_mode, system_status=4)


def arm_pending(flight: OffboardFlight, now: float) -> None:
    """The flight in ARM, its arm request sent, resting on the floor with a fresh pose."""
    flight._absorb([heartbeat(False), MocapPose(now, (0.0, 0.0, 0.0), LEVEL)], now)
    flight._now = now
    flight._enter(Phase.ARM)
    flight._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))


def test_that_every_anomaly_kind_starts_at_zero() -> None:
    # Fixture / Test
    result = FlightResult()

    # Assert: the summary always has every kind, so a count that stays zero is a measurement too
    assert result.anomalies == dict.fromkeys(ANOMALY_KINDS, 0)


def test_that_a_duplicated_arm_ack_takes_off_once_and_is_counted(flight: OffboardFlight) -> None:
    # Fixture
    arm_pending(flight, 1.0)
    ack = CommandAck(MAV_CMD_COMPONENT_ARM_DISARM, 0)

    # Test: the ACK, a tick, then the same ACK again (a duplicated datagram), another tick
    flight._absorb([ack], 1.01)
    flight._tick(1.01, False)
    phase_after_first = flight.phase
    flight._absorb([ack], 1.02)
    flight._tick(1.02, False)

    # Assert: one take-off; the duplicate answered nothing pending: counted, one event, ignored
    assert phase_after_first is Phase.TAKEOFF
    assert flight.phase is Phase.TAKEOFF
    assert [text for _, text in flight._result.events].count("phase TAKEOFF") == 1
    assert flight._result.anomalies["unexpected_acks"] == 1
    assert sum(ANOMALY_KINDS["unexpected_acks"] in text for _, text in flight._result.events) == 1


def test_that_a_late_ack_of_another_command_does_not_answer_the_disarm(flight: OffboardFlight) -> None:
    # Fixture: landed, still armed, disarm asked
    arm_pending(flight, 1.0)
    flight._pending = None
    flight._absorb([heartbeat(True)], 1.0)
    flight._enter(Phase.DISARM)
    flight._send_command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))

    # Test: a reordered ACK of the mode switch made long before arrives, accepted
    flight._absorb([CommandAck(MAV_CMD_DO_SET_MODE, 0)], 1.01)
    flight._tick(1.01, False)

    # Assert: still waiting for the disarm's own answer
    assert flight.phase is Phase.DISARM
    assert flight._pending is not None and flight._pending.result is None
    assert flight._result.anomalies["unexpected_acks"] == 1


def test_that_a_duplicated_heartbeat_changes_nothing(flight: OffboardFlight) -> None:
    # Fixture: flying the mission, armed in OFFBOARD
    arm_pending(flight, 1.0)
    flight._absorb([CommandAck(MAV_CMD_COMPONENT_ARM_DISARM, 0)], 1.01)
    flight._tick(1.01, False)
    flight._absorb([heartbeat(True)], 1.02)
    events_before = list(flight._result.events)

    # Test: the same HEARTBEAT three more times (duplicates)
    for k in range(3):
        flight._absorb([heartbeat(True)], 1.03 + 0.01 * k)

    # Assert: no event, no phase change, nothing counted as taken over or disarmed
    assert flight._result.events == events_before
    assert flight.phase is Phase.TAKEOFF
    assert flight._result.outcome is Outcome.ABORTED_BEFORE_ARMING  # not finished


def test_that_a_stale_lockstep_tick_is_echoed_but_never_flown(flight: OffboardFlight, vehicle_socket: socket.socket) -> None:
    # Fixture: taking off, one tick at 2.00 s flown
    arm_pending(flight, 1.0)
    flight._absorb([CommandAck(MAV_CMD_COMPONENT_ARM_DISARM, 0)], 1.01)
    flight._tick(1.01, False)
    flight._link.flush()
    flight._lockstep_step([TickRequest(2_000_000_000), MocapPose(1.99, (0.0, 0.0, 0.0), LEVEL)], 0.0)
    flight._link.flush()
    rows = len(flight._rows)

    # Test: that tick again (duplicated), then an older one (reordered)
    flight._lockstep_step([TickRequest(2_000_000_000)], 0.0)
    flight._link.flush()
    flight._lockstep_step([TickRequest(1_990_000_000)], 0.0)
    flight._link.flush()

    # Assert: no row and no setpoint for either, time never ran back, both echoed and counted
    assert len(flight._rows) == rows
    assert flight._now == pytest.approx(2.0)
    assert flight._result.anomalies["stale_ticks"] == 2
    datagrams = []
    vehicle_socket.settimeout(0.2)
    try:
        while True:
            datagrams.append(vehicle_socket.recv(4096))
    except TimeoutError:
        pass
    # the two flushes after the stale ticks each carried one TIMESYNC reply (msg id 111) and nothing else
    assert [d[7:10] for d in datagrams[-2:]] == [b"\x6f\x00\x00", b"\x6f\x00\x00"]


def test_that_a_jump_while_flying_lands_from_where_the_vehicle_is(flight: OffboardFlight) -> None:
    # Fixture: in TAKEOFF, the vehicle still resting on the floor (its thrust moves nothing)
    arm_pending(flight, 1.0)
    flight._absorb([CommandAck(MAV_CMD_COMPONENT_ARM_DISARM, 0)], 1.01)
    flight._tick(1.01, False)
    flight._input_acceleration = (0.0, 0.0, 0.0)
    rng = np.random.default_rng(8)  # a tracker's noise: a noise-free stream would be a frozen one

    def pose(t: float, x: float) -> MocapPose:
        dx, dy, dz = rng.normal(0.0, 0.002, 3)
        return MocapPose(t, (x + dx, dy, dz), LEVEL)

    t = 1.02
    for _ in range(50):
        flight._absorb([pose(t, 0.0)], t)
        t += 0.01

    # Test: from here every pose is 0.5 m east; 0.25 s of them
    for _ in range(25):
        flight._absorb([pose(t, 0.5)], t)
        t += 0.01

    # Assert: re-locked once, the flight lands from the re-locked position, and will end POSE_JUMPED
    assert flight._result.anomalies["relocks"] == 1
    assert flight.phase is Phase.LAND
    assert flight._outcome_after_landing is Outcome.POSE_JUMPED
    assert flight._landing is not None
    assert flight._landing.sample(0.0).position_m[0] == pytest.approx(0.5, abs=0.01)
