"""Shared Hypothesis strategies for the flight-stack tests (the attrs pattern).

Import from test modules as ``from tests.strategies import ...`` (the suite is
run as ``python -m pytest`` from the repository root, which puts the root on
``sys.path``).
"""

from __future__ import annotations

import math

from hypothesis import strategies as st

__all__ = [
    "angles_rad",
    "euler_angles",
    "finite_floats",
    "finite_vectors",
    "quaternions",
]


def finite_floats(bound: float = 1e3) -> st.SearchStrategy[float]:
    """Finite floats in ``[-bound, bound]`` (no NaN, no inf)."""
    return st.floats(min_value=-bound, max_value=bound, allow_nan=False, allow_infinity=False)


def finite_vectors(bound: float = 1e3) -> st.SearchStrategy[tuple[float, float, float]]:
    """Three finite floats, each in ``[-bound, bound]``."""
    f = finite_floats(bound)
    return st.tuples(f, f, f)


def angles_rad(bound: float = math.pi) -> st.SearchStrategy[float]:
    """An angle in ``[-bound, bound]``, radians."""
    return st.floats(min_value=-bound, max_value=bound, allow_nan=False, allow_infinity=False)


def euler_angles(max_pitch_rad: float = 1.5) -> st.SearchStrategy[tuple[float, float, float]]:
    """Roll in ``(-pi, pi)``, pitch in ``[-max_pitch_rad, max_pitch_rad]``, yaw in ``(-pi, pi)``.

    The default pitch bound keeps away from the Z-Y-X gimbal lock at +-pi/2,
    where roll and yaw are not separately recoverable; the open ends at +-pi
    avoid the wrap ambiguity of a round trip.
    """
    open_pi = math.pi - 1e-6
    return st.tuples(angles_rad(open_pi), angles_rad(max_pitch_rad), angles_rad(open_pi))


@st.composite
def quaternions(draw: st.DrawFn) -> tuple[float, float, float, float]:
    """A unit quaternion ``(w, x, y, z)``, from a non-degenerate 4-vector normalized by hand."""
    component = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)
    raw = draw(
        st.tuples(component, component, component, component).filter(
            lambda q: math.sqrt(sum(c * c for c in q)) > 1e-3
        )
    )
    n = math.sqrt(sum(c * c for c in raw))
    return (raw[0] / n, raw[1] / n, raw[2] / n, raw[3] / n)
