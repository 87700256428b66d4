"""``sim-fault-proxy`` over real loopback sockets: UDP datagrams, TCP frames, bounded waits, a flight.

The proxy runs as its own process, as users run it.  Rates are checked against
binomial bounds; delays are measured on the wall clock only as bounds with slack
(a busy machine adds latency, never removes it: the lower bound is firm, the upper
one generous).  Over TCP every frame that arrives must be one that was sent, byte
for byte: frames are delivered whole or not at all.
"""

from __future__ import annotations

import math
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.fault_proxy import FrameCutter

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


@contextmanager
def proxy(*args: str) -> Iterator[tuple[subprocess.Popen[str], tuple[str, int]]]:
    """A running ``sim-fault-proxy`` and the address it listens on; stopped with SIGTERM after."""
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle.fault_proxy", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 30.0)
        banner = proc.stdout.readline() if ready else ""
        assert "listening on" in banner, banner + (proc.stderr.read() if proc.stderr else "")
        _, host, port = banner.split("listening on ", 1)[1].split()[0].split(":")
        yield proc, (host, int(port))
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def stop(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    """SIGTERM, then the exit status and the output."""
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    return proc.returncode, out, err


def counters(out: str, direction: str) -> dict[str, int]:
    """The last counters the proxy printed for ``direction``."""
    line = [text for text in out.splitlines() if text.startswith("sim-fault-proxy stopped")][-1]
    up_part, down_part = line.split(": up ", 1)[1].split("; down ", 1)
    part = up_part if direction == "up" else down_part
    return {name: int(value) for name, value in re.findall(r"([a-z-]+) (\d+)", part)}


def udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    sock.bind(("127.0.0.1", 0))
    return sock


def drain(sock: socket.socket, quiet_s: float) -> list[tuple[bytes, tuple[str, int], float]]:
    """Everything that arrives until ``quiet_s`` of silence: (data, sender, arrival on the monotonic clock)."""
    out = []
    while True:
        ready, _, _ = select.select([sock], [], [], quiet_s)
        if not ready:
            return out
        data, sender = sock.recvfrom(65535)
        out.append((data, sender, time.monotonic()))


def binomial_bound(n: int, p: float) -> float:
    return 5.0 * math.sqrt(n * p * (1.0 - p)) + 1.0


# -------------------------------------------------------------------- UDP
def test_that_udp_datagrams_are_lost_at_the_asked_rate_both_ways() -> None:
    # Fixture: ground -> proxy -> vehicle over real loopback UDP
    ground, vehicle = udp_socket(), udp_socket()
    n = 1500
    with proxy("--listen", "udpin:127.0.0.1:0", "--to", f"udpout:127.0.0.1:{vehicle.getsockname()[1]}",
               "--link-loss", "0.3", "--seed", "2") as (proc, address):
        # Test: up, paced so no socket buffer overflows; then down, to the proxy's vehicle-side port
        got_up: list[tuple[bytes, tuple[str, int], float]] = []
        for k in range(n):
            ground.sendto(struct.pack("<I", k), address)
            if k % 50 == 49:
                got_up += drain(vehicle, 0.005)
        got_up += drain(vehicle, 0.5)
        assert got_up, "nothing came through the proxy"
        proxy_side = got_up[0][1]
        got_down: list[tuple[bytes, tuple[str, int], float]] = []
        for k in range(n):
            vehicle.sendto(struct.pack("<I", k), proxy_side)
            if k % 50 == 49:
                got_down += drain(ground, 0.005)
        got_down += drain(ground, 0.5)
        status, out, _ = stop(proc)
    ground.close()
    vehicle.close()
    # Assert
    up = sorted(struct.unpack("<I", data)[0] for data, _, _ in got_up)
    down = sorted(struct.unpack("<I", data)[0] for data, _, _ in got_down)
    assert status == 0
    assert len(set(up)) == len(up) and len(set(down)) == len(down)  # no duplicates asked, none made
    assert abs((n - len(up)) - 0.3 * n) < binomial_bound(n, 0.3)
    assert abs((n - len(down)) - 0.3 * n) < binomial_bound(n, 0.3)
    assert counters(out, "up")["dropped"] == n - len(up)
    assert counters(out, "down")["dropped"] == n - len(down)


def test_that_udp_datagrams_are_delayed_at_least_the_delay_and_not_much_more() -> None:
    # Fixture: 50 ms +/- 10 ms on the way up only
    ground, vehicle = udp_socket(), udp_socket()
    with proxy("--listen", "udpin:127.0.0.1:0", "--to", f"udpout:127.0.0.1:{vehicle.getsockname()[1]}",
               "--link-delay", "0.05", "--link-jitter", "0.01", "--link-direction", "up") as (proc, address):
        # Test
        sent: dict[int, float] = {}
        got: list[tuple[bytes, tuple[str, int], float]] = []
        for k in range(200):
            sent[k] = time.monotonic()
            ground.sendto(struct.pack("<I", k), address)
            got += drain(vehicle, 0.002)
        got += drain(vehicle, 0.5)
        proxy_side = got[0][1]
        back_sent = time.monotonic()
        vehicle.sendto(b"down", proxy_side)
        back = drain(ground, 0.5)
        status, out, _ = stop(proc)
    ground.close()
    vehicle.close()
    # Assert: never early (the proxy holds each for at least 40 ms), late only by the machine's load
    delays = np.array([at - sent[struct.unpack("<I", data)[0]] for data, _, at in got])
    order = [struct.unpack("<I", data)[0] for data, _, _ in got]
    assert len(got) == 200 and status == 0
    assert delays.min() >= 0.040 - 1e-3
    assert delays.max() <= 0.060 + 0.25
    assert order != sorted(order)  # 20 ms of jitter over 2 ms spacing reorders
    assert counters(out, "up")["reordered"] > 0
    assert len(back) == 1 and back[0][2] - back_sent < 0.25  # down has no faults: passed at once
    assert "no faults, 1 passed" in out


# -------------------------------------------------------------------- TCP
def mavlink_frames(n: int, seed: int) -> list[bytes]:
    """``n`` distinct frames of several messages and lengths (MAVLink 2, one signed-length-free stream)."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n):
        kind = k % 4
        if kind == 0:
            msg = mav.heartbeat_encode(2, 12, 1, k, 4)
        elif kind == 1:
            msg = mav.statustext_encode(6, f"frame {k} {'x' * int(rng.integers(0, 30))}".encode())
        elif kind == 2:
            msg = mav.local_position_ned_encode(k, *rng.normal(size=6).tolist())
        else:
            msg = mav.param_value_encode(b"P%05d" % k, float(k), 9, n, k)
        frames.append(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return frames


@contextmanager
def tcp_pair(*fault_args: str) -> Iterator[tuple[subprocess.Popen[str], socket.socket, socket.socket]]:
    """A proxy from a ground TCP client to a vehicle TCP server in the test: (proc, ground, vehicle)."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    with proxy("--listen", "tcpin:127.0.0.1:0", "--to", f"tcp:127.0.0.1:{server.getsockname()[1]}",
               *fault_args) as (proc, address):
        ground = socket.create_connection(address, timeout=10)
        server.settimeout(10)
        vehicle, _ = server.accept()
        server.close()
        try:
            yield proc, ground, vehicle
        finally:
            ground.close()
            vehicle.close()


def read_stream(sock: socket.socket, quiet_s: float) -> bytes:
    sock.setblocking(False)
    data = bytearray()
    while True:
        ready, _, _ = select.select([sock], [], [], quiet_s)
        if not ready:
            return bytes(data)
        chunk = sock.recv(65536)
        if not chunk:
            return bytes(data)
        data += chunk


def test_that_tcp_frames_arrive_whole_or_not_at_all_through_loss_duplicates_and_reordering() -> None:
    # Fixture: frames with garbage between some of them, written in pieces that cut frames
    frames = mavlink_frames(1200, seed=1)
    garbage = b"\x00\x11garbage\xfd\x01"  # ends in a magic byte whose length points past real bytes
    stream = bytearray()
    for k, frame in enumerate(frames):
        stream += frame
        if k % 100 == 50:
            stream += garbage
    rng = np.random.default_rng(4)
    with tcp_pair("--link-loss", "0.2", "--link-duplicate", "0.05", "--link-reorder", "0.05",
                  "--link-jitter", "0.002", "--seed", "9") as (proc, ground, vehicle):
        # Test
        i = 0
        while i < len(stream):
            size = int(rng.integers(1, 200))
            ground.sendall(stream[i : i + size])
            i += size
        received = read_stream(vehicle, 1.0)
        status, out, _ = stop(proc)
    # Assert: every frame cut from what came is one that was sent, byte for byte
    items = FrameCutter().feed(received)
    got = [data for data, is_frame in items if is_frame]
    sent = set(frames)
    assert status == 0
    assert all(frame in sent for frame in got)
    up = counters(out, "up")
    assert up["offered"] == len(frames) + 12  # the frames and 12 garbage runs
    n = up["offered"]
    assert abs(up["dropped"] - 0.2 * n) < binomial_bound(n, 0.2)
    assert up["duplicated"] > 0 and up["reordered"] > 0
    assert len(got) + sum(1 for _, is_frame in items if not is_frame) <= up["delivered"]
    assert len(got) >= up["delivered"] - 12 - 12  # at most the garbage runs and what they swallowed


def test_that_tcp_corruption_keeps_the_stream_in_frames() -> None:
    # Fixture
    frames = mavlink_frames(600, seed=2)
    with tcp_pair("--link-corrupt", "0.2", "--seed", "1") as (proc, ground, vehicle):
        # Test
        ground.sendall(b"".join(frames))
        received = read_stream(vehicle, 1.0)
        status, out, _ = stop(proc)
    # Assert: the corrupted frames fail their CRC, every other frame arrives intact
    got = [data for data, is_frame in FrameCutter().feed(received) if is_frame]
    up = counters(out, "up")
    assert status == 0 and len(received) == len(b"".join(frames))
    assert abs(up["corrupted"] - 120) < binomial_bound(600, 0.2)
    assert len(got) == 600 - up["corrupted"]
    assert all(frame in set(frames) for frame in got)


def test_that_the_frame_cutter_reassembles_split_frames_and_skips_garbage() -> None:
    # Fixture
    frames = mavlink_frames(20, seed=3)
    bad = bytearray(frames[5])
    bad[-3] ^= 0xFF  # a CRC that fails: its bytes are garbage, the cut resynchronises
    stream = b"junk" + b"".join(frames[:5]) + bytes(bad) + b"".join(frames[6:])
    # Test
    cutter = FrameCutter()
    items = []
    for i in range(0, len(stream), 7):
        items += cutter.feed(stream[i : i + 7])
    # Assert
    got = [data for data, is_frame in items if is_frame]
    assert got == frames[:5] + frames[6:]
    assert b"".join(data for data, _ in items) == stream and cutter.waiting == 0


# ------------------------------------------------------------ waits, options
def test_that_the_proxy_gives_up_on_a_silent_ground_side_naming_it() -> None:
    # Test
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "sim_vehicle.fault_proxy", "--listen", "udpin:127.0.0.1:0",
                             "--to", "udpout:127.0.0.1:9", "--wait", "1.5", "--report-every", "0.5"],
                            check=False, capture_output=True, text=True, timeout=30)
    # Assert
    assert result.returncode == 1
    assert "no datagram from the ground side" in result.stderr and "1.5 s" in result.stderr
    assert "s left" in result.stdout  # the countdown
    assert time.monotonic() - started < 20


def test_that_the_proxy_gives_up_on_a_tcp_vehicle_that_never_accepts() -> None:
    # Fixture: a port nobody listens on
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    with proxy("--listen", "tcpin:127.0.0.1:0", "--to", f"tcp:127.0.0.1:{port}", "--wait", "1") as (proc, address):
        # Test
        ground = socket.create_connection(address, timeout=10)
        _, err = proc.communicate(timeout=30)
        ground.close()
    # Assert
    assert proc.returncode == 1
    assert f"tcp:127.0.0.1:{port} did not accept within 1 s" in err


@pytest.mark.parametrize(("argv", "named"), [
    (["--listen", "tcp:127.0.0.1:1", "--to", "udpout:127.0.0.1:2"], "--listen"),
    (["--listen", "udpin:127.0.0.1:0", "--to", "serial:/dev/null"], "--to"),
    (["--listen", "udpin:127.0.0.1:0", "--to", "udpout:127.0.0.1:2", "--link-loss", "-0.1"], "--link-loss"),
    (["--listen", "udpin:127.0.0.1:0", "--to", "udpout:127.0.0.1:2", "--link-burst", "0.1:0"], "--link-burst"),
    (["--listen", "udpin:127.0.0.1:0", "--to", "udpout:127.0.0.1:2", "--wait", "0"], "--wait"),
])
def test_that_a_bad_proxy_option_exits_2_naming_it(argv: list[str], named: str) -> None:
    result = subprocess.run([sys.executable, "-m", "sim_vehicle.fault_proxy", *argv],
                            check=False, capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert named in result.stderr and "Fix:" in result.stderr


# ------------------------------------------------------------------ a flight
@pytest.mark.slow
def test_that_a_real_time_hover_flies_through_the_proxy_at_10_percent_loss(tmp_path: Path) -> None:
    # Fixture: sim-vehicle in real time behind the proxy; a hover with a 5 s hold (about 18 s)
    data = yaml.safe_load((MISSIONS / "hover.yaml").read_text(encoding="utf-8"))
    data["hold_s"] = 5.0
    mission = tmp_path / "hover_short.yaml"
    mission.write_text(yaml.safe_dump(data), encoding="utf-8")
    # Real time at twice the wall's pace, emulator and flight alike (the proxy's faults here are loss only).
    emulator = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--listen", "127.0.0.1:0", "--speed", "2"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert emulator.stdout is not None
        ready, _, _ = select.select([emulator.stdout], [], [], 60.0)
        banner = emulator.stdout.readline() if ready else ""
        vehicle_address = banner.split("listening on ", 1)[1].split()[0]
        with proxy("--listen", "udpin:127.0.0.1:0", "--to", f"udpout:{vehicle_address}", "--link-loss", "0.1",
                   "--seed", "1") as (proc, (host, port)):
            # Test
            run_dir = tmp_path / "run"
            result = subprocess.run([sys.executable, "-m", "flight", "fly", str(mission), "--connect",
                                     f"udpout:{host}:{port}", "--speed", "2", "--run-dir", str(run_dir)],
                                    check=False, capture_output=True, text=True, timeout=90)
            _, out, _ = stop(proc)
    finally:
        emulator.terminate()
        emulator.communicate(timeout=10)
    # Assert: completed, within a bound a little above the fault-free hover's (avg < 1.5 mm per axis)
    summary = yaml.safe_load((run_dir / "summary.json").read_text(encoding="utf-8"))
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert summary["outcome"] == "COMPLETED"
    assert max(summary["position_error"]["average"]) < 0.004
    # The largest error is lift-off's transient, whose size rides on how promptly a busy machine
    # schedules a real-time flight (4.0 cm seen with other flights running beside it).
    assert max(summary["position_error"]["max"]) < 0.06
    up, down = counters(out, "up"), counters(out, "down")
    for counts in (up, down):
        assert abs(counts["dropped"] - 0.1 * counts["offered"]) < binomial_bound(counts["offered"], 0.1)
