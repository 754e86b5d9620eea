"""Property tests for the SE(3) helpers: round trips and identities."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from service import geometry as g

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
unit_quat = (
    arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False))
    .filter(lambda q: np.linalg.norm(q) > 0.1)
    .map(lambda q: q / np.linalg.norm(q))
)
poses = st.builds(lambda q, t: g.make_T(g.quat_xyzw_to_R(q), t), unit_quat, vec3)


@given(poses)
def test_invert_composes_to_identity(T: np.ndarray) -> None:
    np.testing.assert_allclose(g.compose(T, g.invert(T)), np.eye(4), atol=1e-9)
    np.testing.assert_allclose(g.compose(g.invert(T), T), np.eye(4), atol=1e-9)


@given(poses, poses, poses)
def test_compose_is_associative_and_maps_points(
    A: np.ndarray, B: np.ndarray, C: np.ndarray
) -> None:
    np.testing.assert_allclose(
        g.compose(g.compose(A, B), C), g.compose(A, g.compose(B, C)), atol=1e-9
    )
    p = np.array([[0.1, -0.2, 0.3]])
    np.testing.assert_allclose(
        g.transform_points(g.compose(A, B), p),
        g.transform_points(A, g.transform_points(B, p)),
        atol=1e-9,
    )


@given(unit_quat)
def test_quaternion_round_trip(q: np.ndarray) -> None:
    q2 = g.R_to_quat_xyzw(g.quat_xyzw_to_R(q))
    assert q2[3] >= 0
    assert min(np.linalg.norm(q2 - q), np.linalg.norm(q2 + q)) < 1e-9


@given(arrays(np.float64, 3, elements=st.floats(-1.8, 1.8, allow_nan=False)))
def test_rvec_round_trip(r: np.ndarray) -> None:
    R = g.rvec_to_R(r)
    np.testing.assert_allclose(g.rvec_to_R(g.R_to_rvec(R)), R, atol=1e-9)
    assert abs(g.rotation_angle_rad(np.eye(3), R) - np.linalg.norm(r)) < 1e-9


@given(poses)
def test_quat_pose_round_trip_and_validation(T: np.ndarray) -> None:
    t, q = g.quat_xyzw_from_T(T)
    np.testing.assert_allclose(g.T_from_quat_xyzw(t, q), T, atol=1e-9)
    g.validate_T(T)


def test_small_rotation_angle_keeps_precision() -> None:
    R = g.rvec_to_R([1e-7, 0, 0])
    assert abs(g.rotation_angle_rad(np.eye(3), R) - 1e-7) < 1e-13


@pytest.mark.parametrize(
    ("matrix", "why"),
    [
        (np.diag([1.0, 1.0, 1.0, 2.0]), "bottom row"),
        (np.diag([1.0, 1.0, 1.001, 1.0]), "orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
        (np.full((4, 4), np.nan), "finite"),
        (np.eye(3), "4x4"),
    ],
)
def test_validate_refuses_with_a_reason(matrix: np.ndarray, why: str) -> None:
    with pytest.raises(g.GeometryError, match=why):
        g.validate_T(matrix)


def test_quaternion_norm_is_checked() -> None:
    with pytest.raises(g.GeometryError, match="unit norm"):
        g.T_from_quat_xyzw([0, 0, 0], [0, 0, 0, 1.01])


@settings(max_examples=50)
@given(poses, poses, st.floats(0.0, 1.0))
def test_interpolation_hits_endpoints_and_stays_rigid(
    A: np.ndarray, B: np.ndarray, f: float
) -> None:
    out = g.interpolate_poses([0.0, 1.0], np.stack([A, B]), [0.0, f, 1.0])
    np.testing.assert_allclose(out[0], A, atol=1e-9)
    np.testing.assert_allclose(out[2], B, atol=1e-9)
    g.validate_T(out[1])
    np.testing.assert_allclose(out[1][:3, 3], (1 - f) * A[:3, 3] + f * B[:3, 3], atol=1e-9)
    ang_total = g.rotation_angle_rad(A[:3, :3], B[:3, :3])
    assert abs(g.rotation_angle_rad(A[:3, :3], out[1][:3, :3]) - f * ang_total) < 1e-6


def test_interpolation_refuses_extrapolation() -> None:
    with pytest.raises(ValueError, match="leave the series"):
        g.interpolate_poses([0.0, 1.0], np.stack([np.eye(4)] * 2), [1.5])


@given(
    poses, st.lists(arrays(np.float64, 3, elements=st.floats(-0.01, 0.01)), min_size=1, max_size=8)
)
def test_rotation_average_of_a_tight_cluster_is_near_its_centre(
    T: np.ndarray, noise: list[np.ndarray]
) -> None:
    R0 = T[:3, :3]
    Rs = [R0 @ g.rvec_to_R(n) for n in noise] + [R0 @ g.rvec_to_R(-n) for n in noise]
    assert g.rotation_angle_rad(g.average_rotations(Rs), R0) < 1e-4
