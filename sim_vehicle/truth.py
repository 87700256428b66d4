"""The emulator's true state, read back from a run's tlog.

The bundled emulator has no estimator of its own: the LOCAL_POSITION_NED it
streams is the simulated truth, stamped with simulated time (ms).  In a
lockstep run the offboard side's control ticks carry the same simulated time,
so each true state can be paired with the tick it was sent at.  For a real
autopilot the same message is its estimate, not the truth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pymavlink import mavutil

__all__ = ["pair_with_ticks", "true_states"]


def true_states(tlog: Path) -> NDArray[np.float64]:
    """Rows ``(t, x, y, z, vx, vy, vz)``, ENU, s/m/(m/s), of every LOCAL_POSITION_NED in ``tlog``."""
    log = mavutil.mavlink_connection(str(tlog))
    rows = []
    try:
        while (m := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
            rows.append((m.time_boot_ms * 1e-3, m.y, m.x, -m.z, m.vy, m.vx, -m.vz))
    finally:
        log.close()
    return np.array(rows, dtype=float).reshape(-1, 7)


def pair_with_ticks(tick_times_s: NDArray[np.float64], truth: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """``(tick indices, truth rows)`` of the true states stamped at a tick's time (sorted ``tick_times_s``)."""
    if len(tick_times_s) == 0 or len(truth) == 0:
        return np.zeros(0, dtype=np.intp), truth[:0]
    at = np.clip(np.searchsorted(tick_times_s, truth[:, 0]), 0, len(tick_times_s) - 1)
    same = np.abs(tick_times_s[at] - truth[:, 0]) < 1e-6
    return at[same], truth[same]
