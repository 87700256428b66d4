"""The emulator process on its own, driven by a raw pymavlink client over loopback UDP.

No code of the offboard stack on the client side: what any MAVLink tool would see.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flight.mavlink.transport import UdpTransport

OFFBOARD = 6 << 16


class RawClient:
    """A minimal lockstep peer: answers every TIMESYNC tick, optionally with a setpoint."""

    def __init__(self, address: str) -> None:
        host, _, port = address.rpartition(":")
        self.transport = UdpTransport.connect(host, int(port))
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
        self.mav.robust_parsing = True
        self.heartbeat: object | None = None
        self.landed_state = 0
        self.acks: list[tuple[int, int]] = []
        self.time_s = 0.0
        self.z_m = 0.0

    def send(self, *messages: object) -> None:
        self.transport.send(b"".join(bytes(m.pack(self.mav)) for m in messages))  # type: ignore[attr-defined]

    def tick(self, thrust: float | None, extra: tuple[object, ...] = ()) -> None:
        """Wait for the next tick, answer it (with a level setpoint unless thrust is None)."""
        while True:
            data = self.transport.receive(10.0)
            tick = None
            for msg in self.mav.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "HEARTBEAT":
                    self.heartbeat = msg
                elif kind == "EXTENDED_SYS_STATE":
                    self.landed_state = msg.landed_state
                elif kind == "COMMAND_ACK":
                    self.acks.append((msg.command, msg.result))
                elif kind == "LOCAL_POSITION_NED":
                    self.z_m = -msg.z
                elif kind == "TIMESYNC" and msg.tc1 == 0:
                    tick = msg.ts1
            if tick is None:
                continue
            self.time_s = tick * 1e-9
            out = list(extra)
            if thrust is not None:
                out.append(self.mav.set_attitude_target_encode(int(self.time_s * 1000), 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, thrust))
            out.append(self.mav.timesync_encode(tick, tick))
            self.send(*out)
            return

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat is not None and self.heartbeat.base_mode & 128)  # type: ignore[attr-defined]


@pytest.fixture
def emulator() -> Iterator[tuple[subprocess.Popen[str], str]]:
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--listen", "127.0.0.1:0", "--lockstep", "--speed", "max"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    address = line.split("listening on ", 1)[1].split()[0]
    yield proc, address
    proc.terminate()
    proc.communicate(timeout=10)


@pytest.mark.slow
def test_that_the_emulator_lands_and_disarms_when_setpoints_stop(emulator: tuple[subprocess.Popen[str], str]) -> None:
    # Fixture: stream, OFFBOARD, arm, climb for 2 s.
    _, address = emulator
    client = RawClient(address)
    client.send(client.mav.heartbeat_encode(18, 8, 0, 0, 4))
    for _ in range(50):
        client.tick(0.0)
    client.tick(0.0, (client.mav.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),))
    client.tick(0.0, (client.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),))
    for _ in range(200):
        client.tick(0.5)  # a little above the nano's hover thrust (0.475)
    assert client.armed and client.z_m > 0.1
    assert (176, 0) in client.acks and (400, 0) in client.acks
    # Test: the client keeps answering ticks but sends no more setpoints.
    stop_s = client.time_s
    highest = client.z_m
    while client.armed and client.time_s < stop_s + 60.0:
        client.tick(None)
        highest = max(highest, client.z_m)
    # Assert: failsafe after COM_OF_LOSS_T (1 s), descent at 0.5 m/s, landed, auto-disarmed
    # (2 s), seen in the next 1 Hz HEARTBEAT.
    assert not client.armed
    assert client.landed_state == 1
    assert client.z_m < 0.02
    assert client.time_s - stop_s < 1.0 + highest / 0.5 + 2.0 + 1.0 + 1.0
    client.transport.close()


@pytest.mark.slow
def test_that_garbage_is_counted_and_ignored(emulator: tuple[subprocess.Popen[str], str]) -> None:
    # Fixture
    proc, address = emulator
    client = RawClient(address)
    client.send(client.mav.heartbeat_encode(18, 8, 0, 0, 4))
    # Test: garbage datagrams, garbage around valid packets, a truncated frame.
    for k in range(20):
        client.tick(0.0)
        junk = os.urandom(40 + k)
        client.transport.send(junk)
        client.transport.send(b"\xfd\x09" + junk[:5])
    for _ in range(20):
        client.tick(0.0)
    # Assert: it still serves, and says how much it ignored.
    assert client.heartbeat is not None
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    client.transport.close()
    bad = int(out.rsplit(" bad", 1)[0].rsplit(" ", 1)[1])
    assert bad >= 20
