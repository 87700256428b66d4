"""Several peers on the emulator's vehicle port: the transport that returns them, and the server
that answers each and takes setpoints from one (real UDP loopback, the server in a thread)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import LinkTimeout
from flight.files import load_vehicle
from flight.mavlink.transport import UdpTransport
from sim_vehicle.mocap import MocapConfig
from sim_vehicle.server import MAX_PEERS, EmulatorConfig, EmulatorServer

WAIT_S = 2.0


@pytest.mark.parametrize("busy_poll_s", [0.0, 0.01])
def test_that_serve_others_returns_strangers_and_keeps_the_peer(busy_poll_s: float) -> None:
    # Fixture
    server = UdpTransport.listen("127.0.0.1", 0, keep_first_peer=True, serve_others=True)
    server.busy_poll_s = busy_poll_s
    first = UdpTransport.connect("127.0.0.1", server.local_address[1])
    second = UdpTransport.connect("127.0.0.1", server.local_address[1])
    try:
        first.send(b"1")
        server.receive(WAIT_S)

        # Test
        second.send(b"2")
        got = server.receive(WAIT_S)
        sent = server.send_to(b"to 2", server.last_sender)  # type: ignore[arg-type]
        server.send(b"to 1")

        # Assert
        assert got == b"2" and server.last_sender == second.local_address
        assert server.peer == first.local_address and server.dropped_foreign == 0
        assert sent and second.receive(WAIT_S) == b"to 2"
        assert first.receive(WAIT_S) == b"to 1"
        with pytest.raises(LinkTimeout):
            second.receive(0.05)
    finally:
        for t in (server, first, second):
            t.close()


def test_that_send_to_a_closed_port_returns_false_or_true_but_never_raises() -> None:
    server = UdpTransport.listen("127.0.0.1", 0, serve_others=True)
    gone = UdpTransport.listen("127.0.0.1", 0)
    address = gone.local_address
    gone.close()
    try:
        for _ in range(3):  # the second send may meet the ICMP error of the first
            assert server.send_to(b"x", address) in (True, False)
    finally:
        server.close()


class Peer:
    """A pymavlink peer on its own UDP socket."""

    def __init__(self, port: int, system_id: int) -> None:
        self.transport = UdpTransport.connect("127.0.0.1", port)
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=190)

    def send(self, *messages: Any) -> None:
        self.transport.send(b"".join(bytes(m.pack(self.mav)) for m in messages))

    def receive_all(self, wait_s: float) -> list[Any]:
        parser = mavlink2.MAVLink(None)
        out: list[Any] = []
        deadline = time.monotonic() + wait_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                data = self.transport.receive(min(remaining, 0.05))
            except LinkTimeout:
                continue
            out += parser.parse_buffer(data) or []
        return out


@pytest.fixture
def served() -> Iterator[tuple[EmulatorServer, Callable[[int], Peer]]]:
    """An emulator in real time serving its vehicle port in a thread, and ``peer(system_id)`` making
    peers of it; all stopped and closed at teardown."""
    transport = UdpTransport.listen("127.0.0.1", 0, keep_first_peer=True, serve_others=True)
    config = EmulatorConfig(vehicle=load_vehicle("nano"), mocap=MocapConfig(rate_hz=100.0))
    server = EmulatorServer(transport, config, lockstep=False, speed=1.0)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    peers: list[Peer] = []

    def peer(system_id: int) -> Peer:
        peers.append(Peer(transport.local_address[1], system_id))
        return peers[-1]

    yield server, peer
    server.stop_requested = True
    thread.join(timeout=5)
    transport.close()
    for p in peers:
        p.transport.close()
    assert not thread.is_alive(), "the emulator did not stop within 5 s"


def test_that_each_peer_gets_telemetry_and_its_own_answers(served: tuple[EmulatorServer, Callable[[int], Peer]]) -> None:
    # Fixture: the stack's peer first, a ground station second
    server, peer = served
    stack, gcs = peer(1), peer(255)
    stack.send(stack.mav.heartbeat_encode(18, 8, 0, 0, 4))
    stack.receive_all(0.3)
    gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))

    # Test: the ground station asks for a parameter and a message
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1),
             gcs.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
    gcs_got = gcs.receive_all(1.0)
    stack_got = stack.receive_all(0.3)

    # Assert: telemetry to both, the answers to the ground station alone
    gcs_types = [m.get_type() for m in gcs_got]
    stack_types = [m.get_type() for m in stack_got]
    assert {"HEARTBEAT", "ATT_POS_MOCAP", "LOCAL_POSITION_NED"} <= set(gcs_types) & set(stack_types)
    assert gcs_types.count("PARAM_VALUE") == 1 and gcs_types.count("AUTOPILOT_VERSION") == 1
    assert "COMMAND_ACK" in gcs_types
    assert not {"PARAM_VALUE", "AUTOPILOT_VERSION", "COMMAND_ACK"} & set(stack_types)
    assert server.stats.peers == 2


def test_that_setpoints_come_from_the_first_peer_that_streams(served: tuple[EmulatorServer, Callable[[int], Peer]]) -> None:
    # Fixture
    server, peer = served
    stack, gcs = peer(1), peer(255)
    stack.send(stack.mav.heartbeat_encode(18, 8, 0, 0, 4))
    stack.receive_all(0.2)
    gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))

    # Test: the stack streams, then the ground station does too
    for _ in range(5):
        stack.send(stack.mav.set_attitude_target_encode(0, 1, 1, 7, (1, 0, 0, 0), 0, 0, 0, 0.1))
    for _ in range(3):
        gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 7, (1, 0, 0, 0), 0, 0, 0, 0.9))
    deadline = time.monotonic() + WAIT_S
    while server.stats.ignored_setpoints < 3 and time.monotonic() < deadline:
        gcs.receive_all(0.05)

    # Assert
    assert server.stats.ignored_setpoints == 3


def test_that_peers_beyond_the_limit_are_counted_and_ignored(served: tuple[EmulatorServer, Callable[[int], Peer]]) -> None:
    server, make_peer = served
    peers = [make_peer(100 + k) for k in range(MAX_PEERS + 2)]
    for p in peers:
        p.send(p.mav.heartbeat_encode(6, 8, 0, 0, 4))
    deadline = time.monotonic() + WAIT_S
    while server.stats.peers_refused < 2 and time.monotonic() < deadline:
        peers[0].receive_all(0.05)
    assert server.stats.peers == MAX_PEERS
    assert server.stats.peers_refused == 2
    assert peers[-1].receive_all(0.3) == []
