"""The attitude-offset observer against a simulated attitude loop that holds its commands off by a
known tilt.

The plant here is written independently of the observer: Euler roll and pitch follow the commands
through a first-order lag (optionally delayed), and the vehicle's true attitude is that attitude
turned back by the estimator's tilt error ``q_err`` (the autopilot holds ``q_err * q_true`` on its
command, as the emulator's ``--attitude-error`` does).  For a level command the thrust axis of
``conj(q_err)`` is ``(-sin p, cos p sin r)``: the offset expected, in closed form.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import pytest

from flight.control.attitude_offset import AttitudeOffsetObserver
from flight.frames import (
    Quaternion,
    quaternion_conjugate,
    quaternion_from_euler,
    quaternion_multiply,
)

DT = 0.01
TAU = 0.25


def level(t: float) -> tuple[float, float, float]:
    return (0.0, 0.0, 0.0)


def fly(observer: AttitudeOffsetObserver, seconds: float, error: tuple[float, float], *,
        command: Callable[[float], tuple[float, float, float]] = level,
        delay_s: float = 0.0) -> list[tuple[float, float]]:
    """Run the plant for ``seconds``; the observer's offset at every step."""
    q_err = quaternion_from_euler(error[0], error[1], 0.0)
    roll = pitch = 0.0
    queue: deque[tuple[float, float, float]] = deque()
    offsets = []
    for i in range(round(seconds / DT)):
        sent = command(i * DT)
        queue.append(sent)
        held = queue.popleft() if len(queue) > round(delay_s / DT) else (0.0, 0.0, sent[2])
        roll += DT / TAU * (held[0] - roll)
        pitch += DT / TAU * (held[1] - pitch)
        flown: Quaternion = quaternion_multiply(quaternion_conjugate(q_err), quaternion_from_euler(roll, pitch, held[2]))
        observer.update(DT, sent[0], sent[1], sent[2], flown)
        offsets.append(observer.offset)
    return offsets


def expected(error: tuple[float, float]) -> tuple[float, float]:
    r, p = error
    return (-math.sin(p), math.cos(p) * math.sin(r))


def test_that_a_constant_tilt_error_is_learned_in_two_seconds_within_a_twentieth_of_a_degree() -> None:
    # Arrange
    error = (math.radians(2.0), math.radians(-1.0))
    observer = AttitudeOffsetObserver(TAU, averaging_s=0.5)
    # Act
    offsets = fly(observer, 2.0, error, command=lambda t: (0.0, 0.0, 1.2))
    # Assert
    ox, oy = offsets[-1]
    ex, ey = expected(error)
    assert math.degrees(abs(ox - ex)) < 0.05 and math.degrees(abs(oy - ey)) < 0.05, (offsets[-1], (ex, ey))
    assert not observer.at_limit


def test_that_the_offset_stays_in_the_world_frame_while_the_vehicle_turns_and_tilts() -> None:
    # Arrange: the estimator's tilt error is about the world's axes; the vehicle yaws at 0.5 rad/s
    # while its commands tilt 2 deg and circle slowly (a learner in the body frame, or one that
    # mixed up the yaw terms of the commanded axis, turns the offset with the heading)
    error = (math.radians(1.5), 0.0)
    observer = AttitudeOffsetObserver(TAU, averaging_s=0.5)

    def turning(t: float) -> tuple[float, float, float]:
        return (math.radians(2.0) * math.sin(0.3 * t), math.radians(2.0) * math.cos(0.3 * t), 0.5 * t)

    # Act
    offsets = fly(observer, 12.0, error, command=turning)
    # Assert: the same world offset at every heading after the first two seconds (within the
    # second-order term of a 1.5 deg error on a 2 deg tilt)
    ex, ey = expected(error)
    worst = max(math.hypot(ox - ex, oy - ey) for ox, oy in offsets[200:])
    assert math.degrees(worst) < 0.1, math.degrees(worst)


def test_that_commands_held_exactly_leave_no_offset_even_through_a_slower_loop() -> None:
    # Arrange: no error, but the loop is 40 ms slower than the model (PX4's scheduling delay)
    observer = AttitudeOffsetObserver(TAU, averaging_s=0.5)

    def weave(t: float) -> tuple[float, float, float]:
        w = 2.0 * math.pi * 0.2
        return (math.radians(3.0) * math.sin(w * t), math.radians(3.0) * math.cos(w * t), 0.3)

    # Act
    offsets = fly(observer, 10.0, (0.0, 0.0), command=weave, delay_s=0.04)
    # Assert: what is learned is the model's error alone, a fraction of a degree
    worst = max(math.hypot(*o) for o in offsets[200:])
    assert math.degrees(worst) < 0.25, math.degrees(worst)


def test_that_an_offset_beyond_the_limit_is_held_at_the_limit_and_flagged() -> None:
    # Arrange: an 8 deg "error", a mocap body frame set up wrong
    observer = AttitudeOffsetObserver(TAU, averaging_s=0.5, limit_rad=math.radians(5.0))
    # Act
    offsets = fly(observer, 4.0, (math.radians(8.0), 0.0))
    # Assert
    assert math.hypot(*offsets[-1]) == pytest.approx(math.sin(math.radians(5.0)), rel=1e-9)
    assert observer.at_limit


def test_that_reset_forgets_and_restart_keeps_the_offset() -> None:
    # Arrange
    observer = AttitudeOffsetObserver(TAU)
    fly(observer, 3.0, (math.radians(2.0), 0.0))
    learned = observer.offset
    # Act, Assert
    observer.restart()
    assert observer.offset == learned
    observer.reset()
    assert observer.offset == (0.0, 0.0) and not observer.at_limit


@pytest.mark.parametrize("args", [(0.0, 0.5, 0.1), (0.25, 0.0, 0.1), (0.25, 0.5, 0.0)])
def test_that_nonpositive_settings_are_refused(args: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="must be positive"):
        AttitudeOffsetObserver(*args)
