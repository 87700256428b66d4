"""ENU/FLU <-> NED/FRD conversions and rotations against hand values and independent forms.

The independent references here are a Hamilton product written as a 4x4 matrix
(``_hamilton``), the seed's eq. (5) matrix written out entry by entry
(``_seed_r``) and scipy's ``Rotation`` (scalar-last quaternions).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

from flight.frames import (
    enu_to_ned,
    euler_from_quaternion,
    ned_to_enu,
    quaternion_conjugate,
    quaternion_enu_flu_to_ned_frd,
    quaternion_from_euler,
    quaternion_multiply,
    quaternion_ned_frd_to_enu_flu,
    quaternion_normalize,
    rotate_vector,
    rotation_matrix,
    wrap_angle,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from tests.strategies import euler_angles, finite_vectors, quaternions

H = math.sqrt(0.5)
Q_ENU_TO_NED = (0.0, H, H, 0.0)
Q_FRD_TO_FLU = (0.0, 1.0, 0.0, 0.0)
IDENTITY = (1.0, 0.0, 0.0, 0.0)
DEG = math.pi / 180.0


def _hamilton(a: tuple[float, ...], b: tuple[float, ...]) -> np.ndarray:
    """Hamilton product as the left-multiplication matrix of ``a`` applied to ``b``."""
    w, x, y, z = a
    left = np.array(
        [
            [w, -x, -y, -z],
            [x, w, -z, y],
            [y, z, w, -x],
            [z, -y, x, w],
        ]
    )
    return left @ np.asarray(b, dtype=float)


def _seed_r(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The seed report's eq. (5), entry by entry."""
    cf, sf = math.cos(roll), math.sin(roll)
    ct, st_ = math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [ct * cp, cp * sf * st_ - cf * sp, sf * sp + cf * cp * st_],
            [ct * sp, cf * cp + sf * st_ * sp, cf * st_ * sp - cp * sf],
            [-st_, ct * sf, cf * ct],
        ]
    )


def _scipy(q: tuple[float, float, float, float]) -> Rotation:
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def _assert_same_rotation(q: tuple[float, ...], expected: tuple[float, ...] | np.ndarray, atol: float = 1e-9) -> None:
    """``q`` equals ``expected`` up to the quaternion sign (q and -q are one rotation)."""
    a = np.asarray(q, dtype=float)
    b = np.asarray(expected, dtype=float)
    assert min(np.max(np.abs(a - b)), np.max(np.abs(a + b))) < atol, (q, expected)


# --- positions --------------------------------------------------------------------------


def test_that_an_enu_position_becomes_north_east_down() -> None:
    # Fixture: 1 m east, 2 m north, 3 m up
    enu = (1.0, 2.0, 3.0)

    # Test
    ned = enu_to_ned(enu)

    # Assert: 2 m north, 1 m east, 3 m up is -3 m down
    assert ned == (2.0, 1.0, -3.0)


def test_that_a_ned_position_becomes_east_north_up() -> None:
    # Fixture: 4 m north, -5 m east (west), 6 m down
    ned = (4.0, -5.0, 6.0)

    # Test
    enu = ned_to_enu(ned)

    # Assert
    assert enu == (-5.0, 4.0, -6.0)


@given(finite_vectors())
def test_that_position_conversion_round_trips_both_ways(v: tuple[float, float, float]) -> None:
    # Fixture / Test
    there_and_back = ned_to_enu(enu_to_ned(v))
    back_and_there = enu_to_ned(ned_to_enu(v))

    # Assert: the axis swap and sign flip are exact in floating point
    assert there_and_back == v
    assert back_and_there == v


# --- quaternion algebra -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("a", "b", "product"),
    [
        ((0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1)),  # i j = k
        ((0, 0, 1, 0), (0, 1, 0, 0), (0, 0, 0, -1)),  # j i = -k
        ((0, 0, 1, 0), (0, 0, 0, 1), (0, 1, 0, 0)),  # j k = i
        ((0, 0, 0, 1), (0, 1, 0, 0), (0, 0, 1, 0)),  # k i = j
        ((0, 1, 0, 0), (0, 1, 0, 0), (-1, 0, 0, 0)),  # i i = -1
        ((1, 2, 3, 4), (5, 6, 7, 8), (-60, 12, 30, 24)),  # worked by hand
    ],
)
def test_that_quaternion_multiply_is_the_hamilton_product(
    a: tuple[float, ...], b: tuple[float, ...], product: tuple[float, ...]
) -> None:
    # Fixture: the Hamilton basis rules and one product expanded by hand

    # Test
    result = quaternion_multiply(a, b)  # type: ignore[arg-type]

    # Assert
    assert result == pytest.approx(product)


@given(quaternions())
def test_that_a_quaternion_times_its_conjugate_is_the_identity(q: tuple[float, float, float, float]) -> None:
    # Fixture / Test
    product = quaternion_multiply(q, quaternion_conjugate(q))

    # Assert
    assert product == pytest.approx(IDENTITY, abs=1e-12)


def test_that_normalize_scales_to_unit_norm_and_makes_the_scalar_part_non_negative() -> None:
    # Fixture: norm 10 with w < 0
    q = (-6.0, 0.0, 8.0, 0.0)

    # Test
    n = quaternion_normalize(q)

    # Assert: divided by 10 and negated (same rotation, w >= 0)
    assert n == pytest.approx((0.6, 0.0, -0.8, 0.0))


@pytest.mark.parametrize("bad", [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (math.inf, 0.0, 0.0, 0.0)])
def test_that_normalize_refuses_zero_or_non_finite_quaternions(bad: tuple[float, float, float, float]) -> None:
    # Fixture / Test / Assert
    with pytest.raises(ValueError, match="cannot normalize"):
        quaternion_normalize(bad)


# --- rotation matrix and Euler angles ---------------------------------------------------


def test_that_a_90_degree_yaw_turns_body_forward_into_world_north() -> None:
    # Fixture: facing north in ENU (yaw 90 deg)
    q = quaternion_from_euler(0.0, 0.0, 90.0 * DEG)

    # Test
    forward = rotate_vector(q, (1.0, 0.0, 0.0))
    left = rotate_vector(q, (0.0, 1.0, 0.0))

    # Assert: forward points north (+y), left points west (-x)
    assert forward == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    assert left == pytest.approx((-1.0, 0.0, 0.0), abs=1e-12)


def test_that_a_positive_pitch_tilts_body_up_toward_forward() -> None:
    # Fixture: 30 deg pitch about body y (FLU: left), yaw 0
    q = quaternion_from_euler(0.0, 30.0 * DEG, 0.0)

    # Test
    up = rotate_vector(q, (0.0, 0.0, 1.0))

    # Assert: Ry(theta) (0, 0, 1) = (sin theta, 0, cos theta)
    assert up == pytest.approx((0.5, 0.0, math.sqrt(3.0) / 2.0), abs=1e-12)


@given(euler_angles())
def test_that_quaternion_from_euler_matches_the_seeds_eq_5(angles: tuple[float, float, float]) -> None:
    # Fixture
    roll, pitch, yaw = angles

    # Test
    r = np.array(rotation_matrix(quaternion_from_euler(roll, pitch, yaw)))

    # Assert
    np.testing.assert_allclose(r, _seed_r(roll, pitch, yaw), atol=1e-12)


@given(quaternions(), finite_vectors(10.0))
def test_that_rotate_vector_agrees_with_scipy(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> None:
    # Fixture
    expected = _scipy(q).apply(v)

    # Test
    rotated = rotate_vector(q, v)

    # Assert
    np.testing.assert_allclose(rotated, expected, atol=1e-9)


@given(quaternions())
def test_that_rotation_matrices_are_proper_orthonormal(q: tuple[float, float, float, float]) -> None:
    # Fixture / Test
    r = np.array(rotation_matrix(q))

    # Assert
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


def test_that_euler_from_quaternion_reads_back_hand_angles() -> None:
    # Fixture: roll 10, pitch 20, yaw 30 deg, composed by scipy as intrinsic Z-Y-X
    xyzw = Rotation.from_euler("ZYX", [30.0, 20.0, 10.0], degrees=True).as_quat()
    q = (xyzw[3], xyzw[0], xyzw[1], xyzw[2])

    # Test
    roll, pitch, yaw = euler_from_quaternion(q)

    # Assert
    assert (roll / DEG, pitch / DEG, yaw / DEG) == pytest.approx((10.0, 20.0, 30.0))


@given(euler_angles())
def test_that_euler_angles_round_trip_through_a_quaternion(angles: tuple[float, float, float]) -> None:
    # Fixture / Test
    back = euler_from_quaternion(quaternion_from_euler(*angles))

    # Assert
    assert back == pytest.approx(angles, abs=1e-9)


def test_that_euler_from_quaternion_survives_rounding_past_gimbal_lock() -> None:
    # Fixture: pitch +90 deg, with a component nudged so 2 (w y - z x) slightly exceeds 1
    q = (H + 1e-12, 0.0, H + 1e-12, 0.0)

    # Test
    _, pitch, _ = euler_from_quaternion(q)

    # Assert: clamped, not a math domain error
    assert pitch == pytest.approx(math.pi / 2)


# --- angles -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("angle", "wrapped"),
    [
        (0.0, 0.0),
        (1.5 * math.pi, -0.5 * math.pi),
        (-1.5 * math.pi, 0.5 * math.pi),
        (math.pi, -math.pi),
        (-math.pi, -math.pi),
        (2.0 * math.pi + 0.1, 0.1),
        (-7.0 * math.pi, -math.pi),
    ],
)
def test_that_wrap_angle_maps_into_minus_pi_to_pi(angle: float, wrapped: float) -> None:
    # Fixture / Test
    result = wrap_angle(angle)

    # Assert
    assert result == pytest.approx(wrapped, abs=1e-12)
    assert -math.pi <= result < math.pi


@pytest.mark.parametrize(
    ("yaw_enu_deg", "yaw_ned_deg"),
    [(90.0, 0.0), (0.0, 90.0), (180.0, -90.0), (-90.0, -180.0), (45.0, 45.0), (30.0, 60.0)],
)
def test_that_heading_converts_between_east_ccw_and_north_cw(yaw_enu_deg: float, yaw_ned_deg: float) -> None:
    # Fixture: north, east, west, south, north-east, 30 deg north of east

    # Test
    ned = yaw_enu_to_ned(yaw_enu_deg * DEG)
    enu = yaw_ned_to_enu(yaw_ned_deg * DEG)

    # Assert (south is -180 deg after wrapping to [-pi, pi))
    assert ned == pytest.approx(yaw_ned_deg * DEG, abs=1e-12)
    assert wrap_angle(enu - yaw_enu_deg * DEG) == pytest.approx(0.0, abs=1e-12)


# --- attitude ENU/FLU <-> NED/FRD -------------------------------------------------------


def test_that_facing_north_in_enu_is_the_ned_identity() -> None:
    # Fixture: yaw 90 deg in ENU, level
    q_enu = quaternion_from_euler(0.0, 0.0, 90.0 * DEG)

    # Test
    q_ned = quaternion_enu_flu_to_ned_frd(q_enu)

    # Assert: FRD body aligned with NED (yaw 0), up to sign
    _assert_same_rotation(q_ned, IDENTITY)


def test_that_facing_east_in_enu_is_ned_yaw_90_degrees() -> None:
    # Fixture: the ENU identity (level, facing east)
    q_enu = IDENTITY

    # Test
    q_ned = quaternion_enu_flu_to_ned_frd(q_enu)

    # Assert: a 90 deg rotation about NED down, (cos 45, 0, 0, sin 45)
    _assert_same_rotation(q_ned, (H, 0.0, 0.0, H))
    assert euler_from_quaternion(q_ned)[2] == pytest.approx(90.0 * DEG)


def test_that_a_hand_worked_attitude_keeps_roll_negates_pitch_and_reflects_yaw() -> None:
    # Fixture: roll 10, pitch 20, yaw 30 deg in ENU/FLU
    q_enu = quaternion_from_euler(10.0 * DEG, 20.0 * DEG, 30.0 * DEG)

    # Test
    roll, pitch, yaw = euler_from_quaternion(quaternion_enu_flu_to_ned_frd(q_enu))

    # Assert: roll 10, pitch -20, yaw 90 - 30 = 60 deg in NED/FRD
    assert (roll / DEG, pitch / DEG, yaw / DEG) == pytest.approx((10.0, -20.0, 60.0))


@given(quaternions())
def test_that_the_closed_form_equals_the_hamilton_product_definition(q: tuple[float, float, float, float]) -> None:
    # Fixture: q_enu_to_ned * q * q_frd_to_flu by an independent product
    expected = _hamilton(_hamilton(Q_ENU_TO_NED, q), Q_FRD_TO_FLU)

    # Test
    q_ned = quaternion_enu_flu_to_ned_frd(q)

    # Assert
    _assert_same_rotation(q_ned, expected)


@given(quaternions())
def test_that_the_inverse_conversion_equals_its_hamilton_product_definition(q: tuple[float, float, float, float]) -> None:
    # Fixture: q_ned_to_enu * q * q_flu_to_frd, the inverses of the two frame rotations
    q_ned_to_enu = (0.0, -H, -H, 0.0)
    q_flu_to_frd = (0.0, -1.0, 0.0, 0.0)
    expected = _hamilton(_hamilton(q_ned_to_enu, q), q_flu_to_frd)

    # Test
    q_enu = quaternion_ned_frd_to_enu_flu(q)

    # Assert
    _assert_same_rotation(q_enu, expected)


@given(euler_angles())
def test_that_roll_is_kept_pitch_negated_and_yaw_reflected(angles: tuple[float, float, float]) -> None:
    # Fixture
    roll, pitch, yaw = angles

    # Test
    r_ned, p_ned, y_ned = euler_from_quaternion(quaternion_enu_flu_to_ned_frd(quaternion_from_euler(roll, pitch, yaw)))

    # Assert
    assert wrap_angle(r_ned - roll) == pytest.approx(0.0, abs=1e-9)
    assert p_ned == pytest.approx(-pitch, abs=1e-9)
    assert wrap_angle(y_ned - (math.pi / 2 - yaw)) == pytest.approx(0.0, abs=1e-9)


@given(quaternions())
def test_that_converted_quaternions_have_unit_norm_and_non_negative_scalar(q: tuple[float, float, float, float]) -> None:
    # Fixture / Test
    for converted in (quaternion_enu_flu_to_ned_frd(q), quaternion_ned_frd_to_enu_flu(q)):
        # Assert
        assert math.fsum(c * c for c in converted) == pytest.approx(1.0, abs=1e-12)
        assert converted[0] >= 0.0


@given(quaternions())
def test_that_the_conversion_is_an_involution_and_round_trips(q: tuple[float, float, float, float]) -> None:
    # Fixture / Test
    ned = quaternion_enu_flu_to_ned_frd(q)
    back = quaternion_ned_frd_to_enu_flu(ned)
    twice = quaternion_enu_flu_to_ned_frd(quaternion_enu_flu_to_ned_frd(q))

    # Assert
    _assert_same_rotation(back, q)
    _assert_same_rotation(twice, q)


@given(quaternions(), finite_vectors(10.0))
def test_that_a_body_vector_lands_on_the_same_world_vector_in_both_conventions(
    q_enu: tuple[float, float, float, float], v_flu: tuple[float, float, float]
) -> None:
    # Fixture: the same body vector in FRD (y and z flipped)
    v_frd = (v_flu[0], -v_flu[1], -v_flu[2])
    q_ned = quaternion_enu_flu_to_ned_frd(q_enu)

    # Test
    world_enu = rotate_vector(q_enu, v_flu)
    world_ned = rotate_vector(q_ned, v_frd)

    # Assert
    np.testing.assert_allclose(world_ned, enu_to_ned(world_enu), atol=1e-9)


def test_that_body_forward_of_a_north_facing_vehicle_is_ned_north() -> None:
    # Fixture: yaw 90 deg ENU, pitched 30 deg (nose down in FLU)
    q_ned = quaternion_enu_flu_to_ned_frd(quaternion_from_euler(0.0, 30.0 * DEG, 90.0 * DEG))

    # Test: FRD forward and down axes in NED
    forward = rotate_vector(q_ned, (1.0, 0.0, 0.0))
    down = rotate_vector(q_ned, (0.0, 0.0, 1.0))

    # Assert: forward tilts 30 deg below north (+down); body down tilts toward -north
    assert forward == pytest.approx((math.sqrt(3.0) / 2.0, 0.0, 0.5), abs=1e-12)
    assert down == pytest.approx((-0.5, 0.0, math.sqrt(3.0) / 2.0), abs=1e-12)
