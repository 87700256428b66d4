"""The emulator server's packets: the tuple fast path against pymavlink, in and out.

Every message goes through one codec (:mod:`sim_vehicle.messages`): unsigned
frames of the table are packed and unpacked as tuples by
:class:`flight.mavlink.wire.FrameCodec`; signed ones are packed by pymavlink
from the same tuple, and checked by pymavlink then unpacked with the same
table.  These tests fly the same scripted lockstep session with and without
the fast path and require the same bytes out, in the same order, with the
same sequence numbers, and the same vehicle at the end.
"""

from __future__ import annotations

import collections
import itertools
import math
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import LinkTimeout
from flight.files import load_vehicle
from flight.mavlink.wire import FrameCodec
from sim_vehicle.mocap import MocapConfig
from sim_vehicle.server import EmulatorConfig, EmulatorServer, EmulatorStats

TICKS = 600  # 3 s at 200 Hz: arming, take-off, every stream several times
TELEMETRY_IDS = {0, 1, 31, 32, 245}  # HEARTBEAT, SYS_STATUS, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, EXTENDED_SYS_STATE


class ScriptedPeer:
    """An in-memory lockstep peer: a setpoint and the TIMESYNC reply every tick, plus scripted requests."""

    def __init__(self, flavour: str) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.flavour = flavour
        self.server: EmulatorServer | None = None
        self.sent: list[bytes] = []
        self._turn = 0

    def send(self, datagram: bytes) -> None:
        self.sent.append(bytes(datagram))

    def lock_peer(self) -> None:
        pass

    def receive(self, timeout_s: float) -> bytes:
        assert self.server is not None
        turn = self._turn
        self._turn += 1
        mav = self.mav
        if turn == 0:
            return bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))
        ardupilot = self.flavour == "ardupilot"

        def command(cmd: int, *params: float) -> bytes:
            values = list(params) + [0.0] * (7 - len(params))
            return bytes(mav.command_long_encode(1, 1, cmd, 0, *values).pack(mav))

        out = b""
        if turn == 3:
            out += command(511, 30, 50_000) + command(511, 147, 1_000_000)  # ATTITUDE 20 Hz, BATTERY_STATUS 1 Hz
            out += command(511, 331, 100_000)  # ODOMETRY (ArduPilot refuses it)
        if turn == 4:
            out += bytes(mav.param_request_list_encode(1, 1).pack(mav))
            out += bytes(mav.timesync_encode(0, 12345).pack(mav))  # the peer's own request: answered
        if turn == 5 and ardupilot:
            out += bytes(mav.request_data_stream_encode(1, 1, 0, 10, 1).pack(mav))
        if turn == 10:
            out += command(176, 1, 20 if ardupilot else 6, 0)
        if turn == 12:
            out += command(400, 1)
        if turn == 200:
            out += command(512, 148)  # AUTOPILOT_VERSION
            out += b"\x00garbage"
        if turn == 300:
            out += command(511, 32, -1)  # LOCAL_POSITION_NED off
        if turn % 100 == 50:
            out += bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))  # on the fast path, only counted
            out += bytes(mav.set_attitude_target_encode(0, 7, 1, 7, (1, 0, 0, 0), 0, 0, 0, 1.0).pack(mav))  # foreign
        sim = self.server.sim
        state = sim.state
        z, vz = state.position_m[2], state.velocity_m_s[2]
        if ardupilot:
            thrust = 0.5 + 0.2 * (1.0 - z) - 0.2 * vz
        else:
            thrust = 0.48 + 0.1 * (1.0 - z) - 0.1 * vz
        yaw = 0.3 * math.sin(0.01 * turn)
        q = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        out += bytes(mav.set_attitude_target_encode(int(sim.time_s * 1000), 1, 1, 7, q, 0, 0, 0,
                                                    min(max(thrust, 0.0), 1.0)).pack(mav))
        if self.server.awaiting_ns is not None:
            out += bytes(mav.timesync_encode(1, self.server.awaiting_ns).pack(mav))
        return out


def fly(flavour: str) -> tuple[list[bytes], EmulatorStats, Any]:
    """The scripted session: every datagram the emulator sent, its counters and its final state."""
    config = EmulatorConfig(vehicle=load_vehicle("nano"), mocap=MocapConfig(rate_hz=200.0), flavour=flavour, seed=5)
    peer = ScriptedPeer(flavour)
    server = EmulatorServer(peer, config, lockstep=True, speed=None,  # type: ignore[arg-type]
                            duration_s=TICKS * config.tick_s)
    peer.server = server
    stats = server.run()
    return peer.sent, stats, server.sim.state


def pymavlink_packets(datagrams: list[bytes]) -> list[Any]:
    mav = mavlink2.MAVLink(None)
    packets = []
    for datagram in datagrams:
        packets += mav.parse_buffer(datagram) or []
    return packets


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_that_the_fast_path_sends_the_bytes_pymavlink_would(flavour: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # Fixture: the session as shipped, counting what took the fast path...
    packed: collections.Counter[int] = collections.Counter()
    fast_pack = FrameCodec.pack

    def counting_pack(self: FrameCodec, msg_id: int, *values: Any) -> bytes | None:
        packed[msg_id] += 1
        return fast_pack(self, msg_id, *values)

    monkeypatch.setattr(FrameCodec, "pack", counting_pack)
    fast, fast_stats, fast_state = fly(flavour)
    # ... and with the fast path refusing every packet, as it does when signing.
    monkeypatch.setattr(FrameCodec, "pack", lambda self, msg_id, *values: None)

    # Test
    slow, slow_stats, slow_state = fly(flavour)

    # Assert: the same datagrams, byte for byte, sequence numbers included.
    expected_fast = {111, 138, 0} | (TELEMETRY_IDS if flavour == "px4" else {1, 32, 245})
    assert expected_fast <= set(packed)
    assert len(fast) == len(slow)
    assert fast == slow
    assert fast_stats == slow_stats and fast_state == slow_state
    packets = pymavlink_packets(fast)
    assert all(p.get_type() != "BAD_DATA" for p in packets)
    assert {p.get_msgId() for p in packets} >= expected_fast | {30, 77, 22, 147, 148}
    seqs = [p.get_seq() for p in packets]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    assert fast_state.position_m[2] > 0.5  # it flew


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_that_the_fast_path_reads_what_pymavlink_would(flavour: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # Fixture: the session as shipped...
    fast, fast_stats, fast_state = fly(flavour)
    # ... and with every incoming frame decoded by pymavlink.
    parse = FrameCodec.parse

    def no_fast_path(self: FrameCodec, data: bytes) -> tuple[list[tuple[bytes, None]], int, int]:
        items, garbage, bad = parse(self, data)
        return [(frame, None) for frame, _ in items], garbage, bad

    monkeypatch.setattr(FrameCodec, "parse", no_fast_path)

    # Test
    slow, slow_stats, slow_state = fly(flavour)

    # Assert
    assert fast == slow
    assert fast_stats == slow_stats and fast_state == slow_state
    assert fast_stats.foreign_packets == TICKS // 100 and fast_stats.bad_packets == 1
    assert fast_stats.lockstep_timeouts == 0


def test_that_a_silent_peer_costs_one_timeout_then_one_tick_of_real_time_per_tick() -> None:
    # Fixture: a peer that speaks once, then never answers (each wait runs out).
    class Silent:
        def __init__(self) -> None:
            self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            self.waits: list[float] = []

        def send(self, datagram: bytes) -> None:
            pass

        def receive(self, timeout_s: float) -> bytes:
            if not self.waits and timeout_s == 0.2:
                self.waits.append(0.0)
                return bytes(self.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(self.mav))
            self.waits.append(timeout_s)
            time.sleep(timeout_s)
            raise LinkTimeout("silent")

    config = EmulatorConfig(vehicle=load_vehicle("nano"), mocap=MocapConfig(rate_hz=200.0))
    peer = Silent()
    server = EmulatorServer(peer, config, lockstep=True, speed=None, lockstep_timeout_s=0.02,  # type: ignore[arg-type]
                            duration_s=3 * config.tick_s)

    # Test
    stats = server.run()

    # Assert: each wait is the whole allowance, in one receive.
    assert stats.lockstep_timeouts == 3
    assert peer.waits[1:] == [0.02, config.tick_s, config.tick_s]
