"""Benchmark trajectory generation and sampling (run: ``python benchmarks/bench_trajectory.py``).

Prints, for 10, 100, 1000 and 10,000 segments:

* generation time per kind, its per-segment cost, and that cost relative to the
  same kind at 10 segments (1.0 means perfectly linear);
* for min-snap, a reference measured in the same run: the Richter-Bry-Roy normal
  equations of the free knot derivatives assembled as a dense matrix and solved
  with ``numpy.linalg.solve`` (up to 1000 segments), the ratio of our time to it,
  and how far apart the two solutions' snap costs are;
* ``Trajectory.sample`` microseconds per call at 200 Hz through the whole
  trajectory, against ``Trajectory.evaluate`` called for one instant (the
  vectorised path used as a scalar) as a reference.

Not part of the test suite.  Timings are the best of several repeats.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from flight.trajectory.piecewise import KINDS, Trajectory
from flight.trajectory.polynomials import build, segment_times_from_speed

SEGMENTS = (10, 100, 1000, 10000)
DENSE_LIMIT = 1000


def best_time_s(fn: Callable[[], object], budget_s: float = 0.5, repeats: int = 7) -> float:
    """Best wall time of ``fn`` over a few repeats (fewer when each call is slow)."""
    first = time.perf_counter()
    fn()
    single = time.perf_counter() - first
    runs = max(1, min(repeats, int(budget_s / max(single, 1e-9))))
    best = single
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def problem(segments: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random walk of ``segments`` legs (0.3..2 m) and seed-style times at 1 m/s."""
    steps = rng.normal(size=(segments, 3))
    steps *= (rng.uniform(0.3, 2.0, segments) / np.linalg.norm(steps, axis=1))[:, None]
    waypoints = np.vstack((np.zeros(3), np.cumsum(steps, axis=0)))
    return waypoints, segment_times_from_speed(waypoints, 1.0)


def minsnap_hessian(times: np.ndarray) -> np.ndarray:
    """``(S, 8, 8)`` snap cost of each segment as a quadratic form in its Hermite data.

    Data: position, velocity, acceleration and jerk at the segment's start and
    end (real time).  On the unit interval the cost of monomial coefficients is
    ``Q[i, j] = i!/(i-4)! j!/(j-4)! / (i + j - 7)``; a segment of duration ``T``
    scales derivative ``j`` by ``T^j`` and the integral by ``T^-7``.
    """
    fact = [float(math.factorial(i)) for i in range(8)]
    hermite = np.zeros((8, 8))  # Hermite data of the unit interval from monomial coefficients
    for d in range(4):
        hermite[d, d] = fact[d]
        hermite[4 + d, d:] = [fact[j] / fact[j - d] for j in range(d, 8)]
    q = np.zeros((8, 8))
    for i in range(4, 8):
        for j in range(4, 8):
            q[i, j] = fact[i] / fact[i - 4] * fact[j] / fact[j - 4] / (i + j - 7)
    inverse = np.linalg.inv(hermite)
    unit = inverse.T @ q @ inverse
    scale = times[:, None] ** np.tile(np.arange(4), 2)[None, :]
    cost: np.ndarray = unit[None] * scale[:, :, None] * scale[:, None, :] / times[:, None, None] ** 7
    return cost


def dense_minsnap_cost(waypoints: np.ndarray, times: np.ndarray) -> float:
    """Reference: solve the free-derivative normal equations densely; return the snap cost."""
    s = times.size
    m = minsnap_hessian(times)
    n = 3 * (s - 1)
    h = np.zeros((n, n))
    b = np.zeros((n, 3))
    for i in range(s - 1):
        r = slice(3 * i, 3 * i + 3)
        h[r, r] = m[i, 5:8, 5:8] + m[i + 1, 1:4, 1:4]
        if i < s - 2:
            c = slice(3 * i + 3, 3 * i + 6)
            h[r, c] = m[i + 1, 1:4, 5:8]
            h[c, r] = m[i + 1, 5:8, 1:4]
        b[r] = -(np.outer(m[i, 5:8, 0], waypoints[i]) + np.outer(m[i, 5:8, 4], waypoints[i + 1])
                 + np.outer(m[i + 1, 1:4, 0], waypoints[i + 1])
                 + np.outer(m[i + 1, 1:4, 4], waypoints[i + 2]))
    free = np.linalg.solve(h, b).reshape(s - 1, 3, 3)
    data = np.zeros((s, 8, 3))
    data[:, 0], data[:, 4] = waypoints[:-1], waypoints[1:]
    data[1:, 1:4] = free
    data[:-1, 5:8] = free
    return float(np.einsum("sik,sij,sjk->", data, m, data))


def snap_cost(traj: Trajectory) -> float:
    """Integral of |snap|^2 (Gauss-Legendre, exact for degree 7)."""
    nodes, weights = np.polynomial.legendre.leggauss(6)
    a, b = traj.knots_s[:-1], traj.knots_s[1:]
    t = (0.5 * (a + b)[:, None] + 0.5 * (b - a)[:, None] * nodes).ravel()
    snap2 = np.sum(traj.evaluate(t, 4) ** 2, axis=1).reshape(a.size, -1)
    return float(np.sum(0.5 * (b - a) * (snap2 @ weights)))


def bench_generation(rng: np.random.Generator) -> None:
    print("Generation (best of repeats)")
    print(f"{'kind':8} {'segments':>8} {'ms':>10} {'us/segment':>11} {'vs N=10':>8}   reference")
    per_segment_10: dict[str, float] = {}
    for segments in SEGMENTS:
        waypoints, times = problem(segments, rng)
        for kind in KINDS:
            def generate(k: str = kind, w: np.ndarray = waypoints, t: np.ndarray = times) -> None:
                build(k, w, t)

            def dense(w: np.ndarray = waypoints, t: np.ndarray = times) -> None:
                dense_minsnap_cost(w, t)

            seconds = best_time_s(generate)
            per = seconds / segments
            per_segment_10.setdefault(kind, per)
            note = ""
            if kind == "minsnap" and segments <= DENSE_LIMIT:
                dense_s = best_time_s(dense, budget_s=1.0)
                ours, ref = snap_cost(build(kind, waypoints, times)), dense_minsnap_cost(waypoints, times)
                note = (f"dense numpy.linalg.solve {dense_s * 1e3:9.3f} ms -> ours/dense "
                        f"{seconds / dense_s:6.3f}; snap cost rel. diff {abs(ours - ref) / ref:.1e}")
            print(f"{kind:8} {segments:8d} {seconds * 1e3:10.3f} {per * 1e6:11.2f} "
                  f"{per / per_segment_10[kind]:8.2f}   {note}")


def bench_sample(rng: np.random.Generator) -> None:
    print("\nTrajectory.sample at 200 Hz over the whole trajectory (us per call)")
    print(f"{'kind':8} {'segments':>8} {'sample':>8} {'evaluate x3':>12} {'ratio':>7}  target <= 5 us")
    for segments in (10, 1000):
        waypoints, times = problem(segments, rng)
        for kind in KINDS:
            traj = build(kind, waypoints, times)
            ts = np.arange(0.0, traj.duration_s, 0.005).tolist()
            traj.sample(0.0)

            def run_sample(traj: Trajectory = traj, ts: list[float] = ts) -> None:
                sample = traj.sample
                for t in ts:
                    sample(t)

            few = ts[:: max(1, len(ts) // 2000)]

            def run_evaluate(traj: Trajectory = traj, few: list[float] = few) -> None:
                for t in few:
                    for d in (0, 1, 2):
                        traj.evaluate([t], d)

            us = best_time_s(run_sample, repeats=5) / len(ts) * 1e6
            ref = best_time_s(run_evaluate, repeats=3) / len(few) * 1e6
            flag = "ok" if us <= 5.0 else "SLOW"
            print(f"{kind:8} {segments:8d} {us:8.2f} {ref:12.2f} {ref / us:7.1f}  {flag}")


def main() -> None:
    rng = np.random.default_rng(20240604)
    print(f"numpy {np.__version__}; problem: random walk, 0.3-2 m legs, seed times at 1 m/s\n")
    bench_generation(rng)
    bench_sample(rng)


if __name__ == "__main__":
    main()
