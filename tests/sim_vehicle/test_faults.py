"""Link faults: the model's statistics against its parameters, and the emulator flying through them.

The model (:mod:`sim_vehicle.faults`) is pure, so its statistics are checked over
many datagrams for fixed seeds, against binomial and geometric bounds wide enough
(about 5 standard deviations) that a correct model never fails them and a wrong
rate, a wrong burst length or a wrong delay does.  The emulator is then flown in
lockstep through the faults over real loopback UDP: a scripted peer checks that the
tick exchange never stalls, and whole flights check that the same seed gives the
same samples and another seed others, and that a hover through 20 % loss with
jitter completes.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2

from flight.errors import ConfigError
from flight.mavlink.transport import UdpTransport
from flight.mavlink.wire import split_frames
from flight.mission import load_mission
from flight.runner import RunOptions, fly
from sim_vehicle.cli import main as sim_vehicle_main
from sim_vehicle.faults import REORDER_HOLD_MAX_S, LinkFaultConfig, LinkFaults, link_rng

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
N = 20_000


def offer_all(config: LinkFaultConfig, n: int = N, *, seed: int = 7, step_s: float = 0.001,
              direction: str = "up") -> tuple[LinkFaults[int], list[tuple[bytes, int, float]]]:
    """Offer ``n`` distinct datagrams one per ``step_s``; what came back as ``(data, index, at_s)``."""
    faults: LinkFaults[int] = LinkFaults(config, link_rng(seed, direction))
    out: list[tuple[bytes, int, float]] = []
    for k in range(n):
        now = k * step_s
        faults.push(k.to_bytes(4, "little") + b"payload", k, now)
        out.extend((data, tag, now) for data, tag in faults.pop_due(now))
    now = n * step_s
    while faults.pending:
        now += step_s
        out.extend((data, tag, now) for data, tag in faults.pop_due(now))
    return faults, out


def binomial_bound(n: int, p: float) -> float:
    return 5.0 * math.sqrt(n * p * (1.0 - p)) + 1.0


# ------------------------------------------------------------------ the model
def test_that_independent_loss_drops_its_probability_within_binomial_bounds() -> None:
    # Fixture / Test
    faults, out = offer_all(LinkFaultConfig(loss=0.2))
    # Assert
    counts = faults.counts
    assert abs(counts.dropped - 0.2 * N) < binomial_bound(N, 0.2)
    assert counts.delivered == len(out) == N - counts.dropped
    assert counts.burst_dropped == counts.delayed == counts.reordered == counts.duplicated == counts.corrupted == 0
    assert [tag for _, tag, _ in out] == sorted(tag for _, tag, _ in out)  # loss alone never reorders


def test_that_bursts_last_their_mean_length_in_datagrams() -> None:
    # Fixture
    n = 200_000
    faults, out = offer_all(LinkFaultConfig(burst_enter=0.02, burst_mean=5.0), n, step_s=1e-4)
    # Test: runs of missing datagrams (adjacent bursts merge: a run is 1 / (1 - enter) bursts on average)
    came = np.zeros(n, dtype=bool)
    came[[tag for _, tag, _ in out]] = True
    edges = np.flatnonzero(np.diff(np.concatenate(([1], came.astype(int), [1]))))
    runs = edges[1::2] - edges[0::2]
    # Assert
    counts = faults.counts
    per_burst = counts.burst_dropped / counts.bursts
    assert counts.bursts > 2000
    assert abs(per_burst - 5.0) < 5 * math.sqrt(0.8) / 0.2 / math.sqrt(counts.bursts)
    assert runs.sum() == counts.burst_dropped
    assert abs(runs.mean() - 5.0 / 0.98) < 0.4
    assert counts.dropped == 0


def test_that_delays_stay_within_the_jitter_and_never_go_below_zero() -> None:
    # Fixture / Test
    step = 1e-4
    faults, out = offer_all(LinkFaultConfig(delay_s=0.010, jitter_s=0.005), 5000, step_s=step)
    delays = np.array([at - tag * step for _, tag, at in out])
    short, short_out = offer_all(LinkFaultConfig(delay_s=0.002, jitter_s=0.005), 5000, step_s=step)
    short_delays = np.array([at - tag * step for _, tag, at in short_out])
    # Assert: bounds (to the polling step) and spread over the whole window
    assert delays.min() >= 0.005 - 1e-9 and delays.max() <= 0.015 + step + 1e-9
    assert delays.min() < 0.0052 and delays.max() > 0.0148
    assert abs(delays.mean() - 0.0100) < 0.0002
    assert faults.counts.delayed == 5000
    assert short_delays.min() >= 0.0
    zero = np.mean(short_delays < step / 2)  # clipped at 0: (0.005 - 0.002) / 0.010 of them
    assert abs(zero - 0.3) < 0.05
    assert short.counts.delayed == 5000 - np.count_nonzero(short_delays < step / 2)


def test_that_jitter_reorders_and_the_reordering_is_counted() -> None:
    # Fixture / Test
    faults, out = offer_all(LinkFaultConfig(jitter_s=0.005), 5000)
    order = [tag for _, tag, _ in out]
    # Assert
    late = sum(1 for k in range(1, len(order)) if order[k] < max(order[:k]))
    assert order != sorted(order) and sorted(order) == list(range(5000))
    assert faults.counts.reordered == late > 100


def test_that_a_held_datagram_comes_right_behind_its_successor() -> None:
    # Fixture / Test
    faults, out = offer_all(LinkFaultConfig(reorder=0.1))
    order = [tag for _, tag, _ in out]
    # Assert: nothing lost; every inversion is a held datagram just behind the ones it let by
    assert sorted(order) == list(range(N))
    swaps = [k for k in range(1, N) if order[k] < order[k - 1]]
    assert abs(len(swaps) - 0.1 * 0.9 * N) < binomial_bound(N, 0.09) + 0.01 * N  # chains of holds merge
    assert faults.counts.reordered >= len(swaps)
    for k in swaps:
        assert order[k - 1] - order[k] <= 4  # held behind the next few, not far away


def test_that_a_held_datagram_with_no_successor_leaves_after_the_hold_limit() -> None:
    # Fixture
    faults: LinkFaults[str] = LinkFaults(LinkFaultConfig(reorder=1.0), link_rng(0, "up"))
    # Test
    faults.push(b"alone", "a", 1.0)
    early = faults.pop_due(1.0 + REORDER_HOLD_MAX_S * 0.9)
    late = faults.pop_due(1.0 + REORDER_HOLD_MAX_S)
    # Assert
    assert early == [] and late == [(b"alone", "a")]
    assert faults.next_due_s == math.inf and faults.pending == 0


def test_that_duplicates_and_corruption_happen_at_their_rates() -> None:
    # Fixture / Test
    faults, out = offer_all(LinkFaultConfig(duplicate=0.05, corrupt=0.05))
    # Assert
    counts = faults.counts
    assert abs(counts.duplicated - 0.05 * N) < binomial_bound(N, 0.05)
    assert abs(counts.corrupted - 0.05 * N) < binomial_bound(N, 0.05)
    assert len(out) == counts.delivered == N + counts.duplicated
    changed = 0
    for data, tag, _ in out:
        original = tag.to_bytes(4, "little") + b"payload"
        diff = sum(a != b for a, b in zip(data, original, strict=True))
        assert diff <= 1  # one byte changed, never more, never a cut
        changed += diff
    assert changed >= counts.corrupted  # a corrupted datagram's copy is corrupted too


def test_that_corruption_spares_the_bytes_before_corrupt_from() -> None:
    # Fixture
    faults: LinkFaults[None] = LinkFaults(LinkFaultConfig(corrupt=1.0), link_rng(3, "down"))
    frame = bytes(range(40))
    # Test
    for _ in range(500):
        faults.push(frame, None, 0.0, corrupt_from=3)
    out = faults.pop_due(0.0)
    # Assert
    assert len(out) == 500
    assert all(data[:3] == frame[:3] and data != frame and len(data) == len(frame) for data, _ in out)
    positions = {next(i for i in range(40) if data[i] != frame[i]) for data, _ in out}
    assert min(positions) == 3 and max(positions) == 39


def test_that_the_same_seed_gives_the_same_sequence_and_another_seed_another() -> None:
    # Fixture
    config = LinkFaultConfig(loss=0.1, burst_enter=0.01, burst_mean=3, delay_s=0.002, jitter_s=0.002, reorder=0.05,
                             duplicate=0.05, corrupt=0.05)
    # Test
    first, a = offer_all(config, 3000, seed=11)
    second, b = offer_all(config, 3000, seed=11)
    _, c = offer_all(config, 3000, seed=12)
    _, d = offer_all(config, 3000, seed=11, direction="down")
    # Assert
    assert a == b and first.counts == second.counts
    assert a != c and a != d


@pytest.mark.parametrize(("kwargs", "option"), [
    ({"loss": 1.5}, "--link-loss"), ({"burst_enter": -0.1}, "--link-burst"), ({"burst_mean": 0.5}, "--link-burst"),
    ({"delay_s": -0.01}, "--link-delay"), ({"jitter_s": math.nan}, "--link-jitter"),
    ({"reorder": 2.0}, "--link-reorder"), ({"duplicate": -1.0}, "--link-duplicate"),
    ({"corrupt": 1.01}, "--link-corrupt"), ({"direction": "sideways"}, "--link-direction"),
])
def test_that_a_bad_fault_parameter_names_its_option_and_the_fix(kwargs: dict[str, Any], option: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(option) + r".*Fix: ") as excinfo:
        LinkFaultConfig(**kwargs)
    assert excinfo.value.source == option


@pytest.mark.parametrize("argv", [["--link-loss", "1.2"], ["--link-burst", "0.1"], ["--link-burst", "a:b"],
                                  ["--link-direction", "left"], ["--link-jitter", "-1"]])
def test_that_sim_vehicle_refuses_a_bad_link_option_with_status_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    # Test: the error comes before anything listens
    status = sim_vehicle_main(["--listen", "127.0.0.1:0", *argv])
    # Assert
    err = capsys.readouterr().err
    assert status == 2
    assert argv[0] in err and "Fix:" in err


# ------------------------------------------------------- the emulator, lockstep
def test_that_the_lockstep_tick_exchange_always_passes_and_the_faults_are_counted() -> None:
    # Fixture: the emulator in lockstep behind heavy faults, a minimal peer over real loopback UDP
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle", "--listen", "127.0.0.1:0", "--lockstep", "--speed", "max",
         "--duration", "3", "--seed", "5", "--link-loss", "0.5", "--link-delay", "0.02", "--link-jitter", "0.01",
         "--link-duplicate", "0.1", "--link-corrupt", "0.1", "--link-reorder", "0.1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        banner = proc.stdout.readline()
        host, port = banner.split("listening on ", 1)[1].split()[0].rsplit(":", 1)
        transport = UdpTransport.connect(host, int(port))
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        transport.send(bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)))
        ticks: list[int] = []
        received: dict[int, int] = {}
        # Test: answer every tick with a setpoint and the reply, until the emulator stops
        while True:
            try:
                data = transport.receive(5.0)
            except Exception:  # noqa: BLE001 - LinkTimeout: the emulator is done
                break
            frames, _ = split_frames(data)
            reply = b""
            for frame in frames:
                try:
                    msg = mav.decode(frame)
                except Exception:  # noqa: BLE001 - a corrupted frame: skipped, as the offboard side does
                    received[-1] = received.get(-1, 0) + 1
                    continue
                received[msg.get_msgId()] = received.get(msg.get_msgId(), 0) + 1
                if msg.get_msgId() == 111 and msg.tc1 == 0:
                    ticks.append(msg.ts1)
                    reply = bytes(mav.set_attitude_target_encode(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.0).pack(mav))
                    reply += bytes(mav.timesync_encode(msg.ts1, msg.ts1).pack(mav))
            if reply:
                transport.send(reply)
            if ticks and ticks[-1] >= 3_000_000_000:
                break
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    transport.close()
    # Assert: every tick came, in order, none timed out; the faults are counted both ways
    assert ticks == [k * 10_000_000 for k in range(1, 301)], err
    assert " 0 lockstep timeouts" in out
    line = next(text for text in out.splitlines() if text.startswith("sim-vehicle link faults"))
    up_part, down_part = line.split(": up ", 1)[1].split("; down ", 1)
    up = {name: int(value) for name, value in re.findall(r"([a-z-]+) (\d+)", up_part)}
    down = {name: int(value) for name, value in re.findall(r"([a-z-]+) (\d+)", down_part)}
    assert up["offered"] == 301  # the HEARTBEAT and 300 setpoints: the TIMESYNC replies are not offered
    assert abs(up["dropped"] - 150) < binomial_bound(300, 0.5)
    assert down["offered"] > 300 and abs(down["dropped"] - 0.5 * down["offered"]) < binomial_bound(down["offered"], 0.5)
    for counts in (up, down):
        assert counts["delayed"] > 0 and counts["duplicated"] > 0 and counts["corrupted"] > 0 and counts["reordered"] > 0
    assert received.get(-1, 0) > 0  # corrupted telemetry reached the peer and failed its CRC
    assert received.get(138, 0) < 300 * 0.75  # half the poses lost


def _short_hover(tmp_path: Path) -> Path:
    data = yaml.safe_load((MISSIONS / "hover.yaml").read_text(encoding="utf-8"))
    data["hold_s"] = 5.0
    path = tmp_path / "hover_short.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def _fly(mission: Path, run_dir: Path, *args: str) -> dict[str, Any]:
    return fly(load_mission(mission), RunOptions(lockstep=True, speed=None, run_dir=run_dir, emulator_args=args))


LINK_FAULTS = ("--link-loss", "0.1", "--link-jitter", "0.005", "--link-duplicate", "0.02", "--link-reorder", "0.02",
               "--link-corrupt", "0.01", "--link-burst", "0.002:3")


@pytest.mark.slow
def test_that_a_lockstep_flight_through_link_faults_repeats_for_its_seed_and_not_for_another(tmp_path: Path) -> None:
    # Fixture
    mission = _short_hover(tmp_path)
    # Test
    first = _fly(mission, tmp_path / "a", *LINK_FAULTS, "--seed", "3")
    second = _fly(mission, tmp_path / "b", *LINK_FAULTS, "--seed", "3")
    other = _fly(mission, tmp_path / "c", *LINK_FAULTS, "--seed", "4")
    # Assert
    samples = [(tmp_path / name / "samples.csv").read_bytes() for name in "abc"]
    assert first["outcome"] == second["outcome"] == other["outcome"] == "COMPLETED"
    assert samples[0] == samples[1]
    assert samples[0] != samples[2]


@pytest.mark.slow
def test_that_a_lockstep_hover_through_20_percent_loss_and_jitter_completes(tmp_path: Path) -> None:
    # Fixture: 20 % loss both ways, 10 ms +/- 5 ms of delay; the fault-free hover averages 0.8, 0.7, 1.4 mm
    # per axis (max 3.4, 3.1, 10.4 mm).  Seeds 0, 4-7 complete (average 1.0, 1.0, 1.6 mm, max 4.6, 4.7,
    # 14.3 mm); seeds 1-3 end in the offboard side's LINK_LOST failsafe: two lost 1 Hz HEARTBEATs in a
    # row plus the jitter make its 3 s heartbeat timeout.
    # Test
    summary = _fly(MISSIONS / "hover.yaml", tmp_path / "run", "--link-loss", "0.2", "--link-delay", "0.01",
                   "--link-jitter", "0.005", "--seed", "0")
    # Assert
    assert summary["outcome"] == "COMPLETED", summary["outcome_message"]
    average = summary["position_error"]["average"]
    largest = summary["position_error"]["max"]
    assert max(average[:2]) < 0.002 and average[2] < 0.003
    assert max(largest[:2]) < 0.008 and largest[2] < 0.025


@pytest.mark.slow
def test_that_a_real_time_hover_through_the_emulators_link_faults_completes(tmp_path: Path) -> None:
    # Fixture: real time at twice the speed; whole datagrams lost, delayed and duplicated on the emulator's clock
    mission = _short_hover(tmp_path)
    # Test
    summary = fly(load_mission(mission), RunOptions(
        lockstep=False, speed=2.0, run_dir=tmp_path / "run",
        emulator_args=("--link-loss", "0.1", "--link-delay", "0.01", "--link-jitter", "0.005", "--link-duplicate",
                       "0.02", "--seed", "2")))
    # Assert: completed, in the hover's neighbourhood.  Real time depends on the machine's load: measured
    # average 0.8, 0.8, 2.9 mm (max 13 mm) at speed 1 on a quiet machine, up to 7.7 mm average at speed 2
    # on a busy one; the bound leaves room for that, not for poses or setpoints lost wholesale.
    assert summary["outcome"] == "COMPLETED", summary["outcome_message"]
    assert max(summary["position_error"]["average"]) < 0.02
    assert max(summary["position_error"]["max"]) < 0.08
