"""The clocks of the three time modes, on an injected wall clock (no sleeps)."""

from __future__ import annotations

import itertools

import pytest

from flight.offboard.clock import MonotonicClock, SimClock, VehicleClock


class Wall:
    """A wall clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_that_the_vehicle_clock_follows_a_vehicle_five_times_faster_than_the_wall() -> None:
    # Fixture: a vehicle booted 35 s ago, stamping its telemetry every 10 ms of its own time
    wall = Wall()
    clock = VehicleClock(speed=1.0, wall=wall)
    wall.t += 0.5
    assert clock.now() == pytest.approx(0.5)  # the wall (times the expected speed) before any stamp
    # Test: 10 s of the vehicle's time pass in 2 s of wall time
    readings = []
    for i in range(1000):
        wall.t += 0.002
        clock.observe(35.0 + 0.01 * i)
        readings.append(clock.now())
    # Assert: continuous at the first stamp (boot time is an offset), then the vehicle's time
    assert readings[0] == pytest.approx(0.502)
    assert readings[-1] - readings[0] == pytest.approx(9.99, abs=1e-9)
    assert all(b >= a for a, b in itertools.pairwise(readings))
    assert clock.speed == pytest.approx(5.0, rel=0.02)  # re-measured against the wall


def test_that_silence_is_timed_at_no_more_than_the_wall_pace() -> None:
    # Fixture: a vehicle at 5x for 2 s of wall time, then one at half the wall's pace
    wall = Wall()
    fast = VehicleClock(speed=1.0, wall=wall)
    for i in range(1000):
        wall.t += 0.002
        fast.observe(0.01 * i)
    slow = VehicleClock(speed=0.5, wall=Wall())
    before_fast, before_slow = fast.now(), slow.now()
    # Test: 1 s of wall time without a stamp
    wall.t += 1.0
    slow._wall.t += 1.0  # type: ignore[attr-defined]
    # Assert: a sped-up simulation's silence ages at the wall's pace, a slow one at its own
    assert fast.speed == pytest.approx(5.0, rel=0.02)
    assert fast.now() - before_fast == pytest.approx(1.0)
    assert slow.now() - before_slow == pytest.approx(0.5)


def test_that_the_vehicle_clock_never_runs_backwards_when_it_ran_ahead() -> None:
    # Fixture: expected 10x, but the vehicle runs at 1x
    wall = Wall()
    clock = VehicleClock(speed=10.0, wall=wall)
    clock.observe(0.0)
    readings = []
    # Test
    for i in range(1, 300):
        wall.t += 0.01
        clock.observe(0.01 * i)
        readings.append(clock.now())
    # Assert: monotonic, and after the first rate window it advances at the vehicle's pace
    assert all(b >= a for a, b in itertools.pairwise(readings))
    assert clock.speed == pytest.approx(1.0, rel=0.05)
    assert readings[-1] - readings[-100] == pytest.approx(0.99, rel=0.05)


def test_that_a_vehicle_that_rebooted_is_a_new_offset_not_a_jump_back() -> None:
    wall = Wall()
    clock = VehicleClock(wall=wall)
    for i in range(100):
        wall.t += 0.01
        clock.observe(500.0 + 0.01 * i)
    before = clock.now()
    # Test: the stamps start again from zero
    wall.t += 0.01
    clock.observe(0.0)
    wall.t += 0.01
    clock.observe(0.01)
    # Assert
    assert clock.now() >= before
    assert clock.now() - before < 0.1


def test_that_the_wall_and_sim_clocks_ignore_vehicle_stamps() -> None:
    wall = Wall()
    monotonic = MonotonicClock(speed=2.0, wall=wall)
    sim = SimClock()
    monotonic.observe(1e6)
    sim.observe(1e6)
    wall.t += 1.5
    sim.advance_to(3.0)
    sim.advance_to(2.0)
    assert monotonic.now() == pytest.approx(3.0)
    assert sim.now() == 3.0
