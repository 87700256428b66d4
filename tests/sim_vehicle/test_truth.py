"""Pairing the emulator's true states with the control ticks of the same simulated time."""

from __future__ import annotations

import numpy as np

from sim_vehicle.truth import pair_with_ticks


def test_that_only_true_states_stamped_at_a_tick_are_paired() -> None:
    # Fixture: ticks every 5 ms; true states at 10 ms, 12 ms (between ticks) and 1 s (after the last tick)
    ticks = np.arange(0.0, 0.05, 0.005)
    truth = np.array([[0.010, 1, 2, 3, 4, 5, 6], [0.012, 0, 0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0, 0, 0]], dtype=float)
    # Test
    at, paired = pair_with_ticks(ticks, truth)
    # Assert
    assert at.tolist() == [2]
    assert paired.tolist() == [[0.010, 1, 2, 3, 4, 5, 6]]


def test_that_nothing_to_pair_gives_empty_results() -> None:
    # Test
    at, paired = pair_with_ticks(np.zeros(0), np.ones((3, 7)))
    # Assert
    assert len(at) == 0 and paired.shape == (0, 7)
