"""A million fuzzed datagrams through both sides' MAVLink receive paths: speed, crashes, rejections.

Run: ``python benchmarks/bench_fuzz.py`` (``--count N``, ``--seed S``).  Builds
``N`` datagrams (1 000 000 by default) from one seeded generator, a mix of
random bytes, well-formed frames of every message of the common dialect
(MAVLink 2, and 1 where it can carry them) with random field values (NaN,
infinities, integer extremes included) from random systems and components,
absurd values in the messages each side acts on (NaN or non-unit quaternions,
NaN or out-of-range thrust, NaN command parameters, out-of-range parameter
sets, NaN poses, enums out of range), wrong targets, frames with a bad CRC and
frames of undefined ids; and feeds each datagram to

* the emulator's receive path: :meth:`sim_vehicle.peers.VehiclePort.handle`
  (decode, then what each message does to the autopilot), the simulated
  vehicle ticked between batches;
* the offboard side's decode path: :meth:`flight.mavlink.link.MavlinkLink.poll`
  over the in-memory transport, after the vehicle's HEARTBEAT (so packets of
  other systems count as foreign).

It prints datagrams per second, the crashes (exceptions out of either path:
the target is 0), every non-zero counter of both sides, whether the vehicle
armed or moved (it must not), and the speed against a reference measured in
the same run: as many clean datagrams of what each side receives every tick
(a SET_ATTITUDE_TARGET for the emulator; an ATT_POS_MOCAP and a TIMESYNC
request for the link).  Generation is not timed.
"""

from __future__ import annotations

import argparse
import math
import random
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator

from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from flight.files import load_vehicle
from flight.mavlink.link import MavlinkLink
from flight.mavlink.transport import UdpTransport, memory_pair
from flight.mavlink.wire import pack_frame
from sim_vehicle.emulator import EmulatorConfig, EmulatorStats, VehicleSim
from sim_vehicle.inbound import MESSAGE_IDS as INBOUND_IDS
from sim_vehicle.inbound import Inbound
from sim_vehicle.messages import wire_index
from sim_vehicle.peers import VehiclePort
from sim_vehicle.telemetry import STREAM_IDS, Link, Telemetry

BATCH = 20_000
IDS = tuple(sorted(mavlink2.mavlink_map))
UNDEFINED = tuple(i for i in range(1, 4096) if i not in mavlink2.mavlink_map)
SPECIAL = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0, -0.0, 1.0, -1.0, 2.0)
BAD = (math.nan, math.inf, -math.inf)
_FORMATS: dict[tuple[int, int], list[tuple[str, int]]] = {}
_SAT_Q, _SAT_THRUST, _SAT_TARGET = wire_index(82, "q"), wire_index(82, "thrust"), wire_index(82, "target_system")
_CL_COMMAND, _CL_TARGET = wire_index(76, "command"), wire_index(76, "target_system")


def _codes(msg_id: int, version: int) -> list[tuple[str, int]]:
    key = (msg_id, version)
    if key not in _FORMATS:
        fmt = (mavlink1 if version == 1 else mavlink2).mavlink_map[msg_id].unpacker.format.lstrip("<")
        out = []
        count = ""
        for ch in fmt:
            if ch.isdigit():
                count += ch
            else:
                out.append((ch, int(count or 1)))
                count = ""
        _FORMATS[key] = out
    return _FORMATS[key]


class Fuzzer:
    """The seeded source of every datagram (one :class:`random.Random`, so a seed gives the same million)."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def values(self, msg_id: int, version: int = 2) -> list[object]:
        """Random wire-order values of ``msg_id``: a third of the numbers special, the rest any bits."""
        rng = self.rng
        out: list[object] = []
        for code, count in _codes(msg_id, version):
            if code == "s":
                out.append(rng.randbytes(count))
                continue
            size = struct.calcsize(code)
            for _ in range(count):
                bits = rng.getrandbits(8 * size)
                if code in "fd":
                    value = struct.unpack("<" + code, bits.to_bytes(size, "little"))[0]
                    out.append(rng.choice(SPECIAL) if bits % 3 == 0 else value)
                else:
                    out.append(bits - (1 << (8 * size - 1)) if code.islower() else bits)
        return out

    def frame(self, msg_id: int, values: list[object], version: int = 2, system: int = 1, component: int = 1) -> bytes:
        cls = (mavlink1 if version == 1 else mavlink2).mavlink_map[msg_id]
        return pack_frame(msg_id, cls.unpacker.pack(*values), system=system, component=component,
                          seq=self.rng.getrandbits(8), version=version)

    def well_formed(self) -> bytes:
        """A frame of any message, any values, from any system and component."""
        rng = self.rng
        msg_id = rng.choice(IDS)
        version = 1 if msg_id in mavlink1.mavlink_map and rng.random() < 0.25 else 2
        values = self.values(msg_id, version)
        if msg_id == 76 and values[_CL_COMMAND] == 400 and values[0] == 1.0:
            values[0] = 0.5  # a well-formed arm command arms, as it should: not garbage
        return self.frame(msg_id, values, version, rng.choice((0, 1, 2, 255)), rng.choice((0, 1, 190)))

    def absurd(self) -> bytes:
        """A message one side acts on, for it (system and component 1), holding an absurd value."""
        rng = self.rng
        kind = rng.randrange(8)
        if kind < 2:  # SET_ATTITUDE_TARGET: NaN / non-unit quaternion, or NaN / out-of-range thrust
            v = self.values(82)
            v[_SAT_Q : _SAT_Q + 4] = rng.choice(((rng.choice(BAD), 0.0, 0.0, 0.0), (0.9, 0.0, 0.0, 0.0), (0.0,) * 4)) \
                if kind == 0 else (1.0, 0.0, 0.0, 0.0)
            v[_SAT_THRUST] = rng.choice((*BAD, 1.5, -3.0, 3.4e38)) if kind == 1 else 0.5
            v[_SAT_TARGET], v[_SAT_TARGET + 1], v[_SAT_TARGET + 2] = 1, 1, rng.choice((0, 7))
            return self.frame(82, v, system=255, component=190)
        if kind == 2:  # COMMAND_LONG of a command acted on, a read parameter NaN or infinite
            v = self.values(76)
            v[: 7] = [0.0] * 7
            v[rng.randrange(2)] = rng.choice(BAD)
            v[_CL_COMMAND], v[_CL_TARGET], v[_CL_TARGET + 1] = rng.choice((400, 176, 511, 512)), 1, 1
            return self.frame(76, v, system=255, component=190)
        if kind == 3:  # PARAM_SET of a known parameter, absurd value
            v = self.values(23)
            v[0] = rng.choice((*BAD, -1e9, 1e9))
            v[1], v[2], v[3] = 1, 1, rng.choice((b"COM_OF_LOSS_T", b"MPC_THR_HOVER", b"GUID_TIMEOUT"))
            return self.frame(23, v, system=255, component=190)
        if kind == 4:  # ATT_POS_MOCAP from the vehicle: NaN position or non-unit quaternion
            v = self.values(138)
            v[1:5] = (1.0, 0.0, 0.0, 0.0) if rng.random() < 0.5 else (0.9, 0.0, 0.0, 0.0)
            v[5 + rng.randrange(3)] = rng.choice(BAD) if v[1] == 1.0 else 0.0
            return self.frame(138, v)
        if kind == 5:  # LOCAL_POSITION_NED / ATTITUDE_QUATERNION from the vehicle, NaN
            msg_id = rng.choice((31, 32))
            v = self.values(msg_id)
            v[1 + rng.randrange(4)] = rng.choice(BAD)
            return self.frame(msg_id, v)
        if kind == 6:  # EXTENDED_SYS_STATE / SYS_STATUS from the vehicle, out of range
            if rng.random() < 0.5:
                v = self.values(245)
                v[1] = rng.randrange(5, 256)
                return self.frame(245, v)
            v = self.values(1)
            v[12] = rng.choice((-100, -2, 101, 127))
            return self.frame(1, v)
        v = self.values(111)  # TIMESYNC request with a negative time
        v[0], v[1] = 0, -rng.randrange(1, 1 << 62)
        return self.frame(111, v)

    def wrong_target(self) -> bytes:
        """A message the emulator acts on, addressed to another system or component."""
        rng = self.rng
        msg_id = rng.choice((11, 20, 21, 23, 66, 76, 82))
        v = self.values(msg_id)
        at = wire_index(msg_id, "target_system")
        v[at] = rng.choice((2, 7, 255))
        return self.frame(msg_id, v, system=255, component=190)

    def datagram(self) -> bytes:
        """One datagram of the mix (one to three pieces)."""
        rng = self.rng
        out = []
        for _ in range(1 + (rng.random() < 0.3) + (rng.random() < 0.1)):
            r = rng.random()
            if r < 0.20:
                out.append(rng.randbytes(rng.randrange(1, 300)))
            elif r < 0.60:
                out.append(self.well_formed())
            elif r < 0.75:
                out.append(self.absurd())
            elif r < 0.85:
                out.append(self.wrong_target())
            elif r < 0.95:
                good = self.well_formed()
                out.append(good[:-1] + bytes((good[-1] ^ (1 + rng.randrange(255)),)))  # bad CRC
            else:
                payload = rng.randbytes(rng.randrange(1, 64))
                out.append(pack_frame(rng.choice(UNDEFINED), payload, system=1, component=1,
                                      crc_extra=rng.randrange(256)))
        return b"".join(out)

    def batches(self, count: int) -> Iterator[list[bytes]]:
        done = 0
        while done < count:
            n = min(BATCH, count - done)
            yield [self.datagram() for _ in range(n)]
            done += n


class Emulator:
    """The emulator's receive path without its loop: the parts the server composes, on a socket that sends nowhere."""

    def __init__(self) -> None:
        config = EmulatorConfig(vehicle=load_vehicle("nano"), seed=1)
        self.sim = VehicleSim(config)
        self.stats = EmulatorStats()
        table = tuple(sorted(set(INBOUND_IDS) | set(STREAM_IDS)))
        self.link = Link(config, config.component_id, config.streams, table)
        telemetry = Telemetry(self.sim, (self.link,), self.stats)
        self.transport = UdpTransport.listen("127.0.0.1", 0)  # no peer: answers go nowhere
        self.port = VehiclePort(self.transport, self.link, Inbound(self.sim, self.stats, telemetry), self.sim,
                                self.stats)
        self.start = self.sim.state.position_m


class Offboard:
    """The offboard link over the in-memory transport, having heard its vehicle (system 1)."""

    def __init__(self) -> None:
        mine, self.vehicle = memory_pair()
        self.link = MavlinkLink(mine)  # type: ignore[arg-type]  # MemoryTransport has no fileno(): never selected on
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.vehicle.send(bytes(mav.heartbeat_encode(2, 12, 1, 0, 3).pack(mav)))
        self.link.poll(0.0)
        assert self.link.target_system == 1


def _timed(datagrams: list[bytes], feed: Callable[[bytes], object], crashes: Counter[str]) -> float:
    """Seconds to feed every datagram; each exception is a crash, counted by type and place."""
    start = time.perf_counter()
    for data in datagrams:
        try:
            feed(data)
        except Exception as error:  # noqa: BLE001 - a crash is what this counts
            crashes[f"{type(error).__name__}: {error}"[:120]] += 1
    return time.perf_counter() - start


def _link_feed(offboard: Offboard) -> Callable[[bytes], object]:
    send, poll = offboard.vehicle.send, offboard.link.poll

    def feed(data: bytes) -> object:
        send(data)
        return poll(0.0)

    return feed


def _clean(count: int) -> tuple[list[bytes], list[bytes]]:
    """The reference: ``count`` clean datagrams for each side (10 000 distinct ones, repeated)."""
    offboard = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    vehicle = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    to_emulator, to_link = [], []
    for i in range(min(count, 10_000)):
        yaw = 0.001 * i
        q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        to_emulator.append(bytes(offboard.set_attitude_target_encode(i * 5, 1, 1, 7, q, 0, 0, 0, 0.45).pack(offboard)))
        to_link.append(bytes(vehicle.att_pos_mocap_encode(i * 5000, q, 0.01 * i, 0.0, -1.0).pack(vehicle))
                       + bytes(vehicle.timesync_encode(0, i * 5_000_000).pack(vehicle)))
    repeat = -(-count // len(to_emulator))
    return (to_emulator * repeat)[:count], (to_link * repeat)[:count]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--count", type=int, default=1_000_000, help="fuzzed datagrams (default 1 000 000)")
    parser.add_argument("--seed", type=int, default=12, help="seed of the one generator")
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error("--count must be at least 1")
    fuzzer, emulator, offboard = Fuzzer(args.seed), Emulator(), Offboard()
    crashes_emulator: Counter[str] = Counter()
    crashes_link: Counter[str] = Counter()
    emulator_s = link_s = 0.0
    made = 0
    generate_start = time.perf_counter()
    link_feed = _link_feed(offboard)
    for batch in fuzzer.batches(args.count):
        emulator_s += _timed(batch, emulator.port.handle, crashes_emulator)
        emulator.link.outbox.clear()  # the answers (acks, parameters) would go out with the tick
        for _ in range(10):  # the vehicle lives on between batches: failsafes, landed detection
            emulator.sim.tick()
        link_s += _timed(batch, link_feed, crashes_link)
        made += len(batch)
        print(f"\r{made:,} datagrams", end="", file=sys.stderr, flush=True)
    total_s = time.perf_counter() - generate_start
    print(file=sys.stderr)

    # The reference, in the same run: as many clean datagrams of what each side receives every tick.
    clean_emulator, clean_link = _clean(args.count)
    reference = Emulator()
    ref_crashes: Counter[str] = Counter()
    ref_emulator_s = _timed(clean_emulator, reference.port.handle, ref_crashes)
    ref_link_s = _timed(clean_link, _link_feed(Offboard()), ref_crashes)
    assert not ref_crashes, ref_crashes

    n = args.count
    sim = emulator.sim
    state = sim.state
    finite = all(math.isfinite(x) for x in (*state.position_m, *state.velocity_m_s, *state.attitude))
    print(f"fuzz: {n:,} datagrams, seed {args.seed} ({total_s - emulator_s - link_s:.0f} s to generate)")
    print(f"{'path':<34}{'fuzzed/s':>12}{'clean/s':>12}{'fuzz/clean':>12}{'crashes':>9}")
    for name, fuzz_s, clean_s, crashes in (
        ("emulator (VehiclePort.handle)", emulator_s, ref_emulator_s, crashes_emulator),
        ("offboard (MavlinkLink.poll)", link_s, ref_link_s, crashes_link),
    ):
        print(f"{name:<34}{n / fuzz_s:>12,.0f}{n / clean_s:>12,.0f}{clean_s / fuzz_s:>12.2f}{sum(crashes.values()):>9}")
    for name, crashes in (("emulator", crashes_emulator), ("offboard", crashes_link)):
        for what, times in crashes.most_common(5):
            print(f"  {name} crash x{times}: {what}")
    stats = emulator.stats
    print("emulator counters: " + ", ".join(f"{k} {v:,}" for k, v in _ints(stats).items() if v))
    print("offboard counters: " + ", ".join(f"{k} {v:,}" for k, v in _ints(offboard.link.stats).items() if v))
    print(f"vehicle: armed {sim.autopilot.armed}, moved {state.position_m != emulator.start}, state finite {finite}, "
          f"t = {sim.time_s:.2f} s, autopilot events {sim.autopilot.events[-3:]}")
    safe = not sim.autopilot.armed and state.position_m == emulator.start and finite
    emulator.transport.close()
    reference.transport.close()
    return 0 if safe and not crashes_emulator and not crashes_link else 1


def _ints(stats: object) -> dict[str, int]:
    names = getattr(stats, "__dataclass_fields__", {})
    return {name: getattr(stats, name) for name in names if isinstance(getattr(stats, name), int)}


if __name__ == "__main__":
    sys.exit(main())
