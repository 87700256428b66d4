"""Reference geometry for clearance checks, written independently of flight/planning/occupancy.py.

Shared by the planner, simplifier, flight-plan and flown-mission tests so that
every clearance assertion uses the same plain clamp formula.
"""

from __future__ import annotations

import itertools
import math

import numpy as np


def point_box_distances(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``(M, 3)`` points to the nearest of ``(K, 6)`` boxes; ``(M,)``."""
    lo, hi = boxes[:, 0::2], boxes[:, 1::2]
    gap = np.maximum(np.maximum(lo[None] - points[:, None], 0.0), points[:, None] - hi[None])
    return np.sqrt((gap * gap).sum(axis=-1)).min(axis=1)


def min_distance_to_boxes(path: np.ndarray, boxes: np.ndarray, step_m: float = 0.001) -> float:
    """Smallest distance (m) from a polyline to any box, the segments sampled every ``step_m``."""
    best = math.inf
    for a, b in itertools.pairwise(path):
        n = max(2, math.ceil(np.linalg.norm(b - a) / step_m) + 1)
        p = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        best = min(best, float(point_box_distances(p, boxes).min()))
    return best
