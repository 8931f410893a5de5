"""The compiled servo kernels give the numbers of the numpy functions they fuse."""

import numpy as np
import pytest

from evtau.geometry.frames import matrix_from_axis_angle, virtual_from_camera_rotation
from evtau.geometry.lines import (
    closest_representation,
    homogeneous_from_line,
    line_through_rotation,
    normalized_from_hough,
)
from evtau.guidance.gaps import features_near_goal, gap_vector
from evtau.guidance.ibvs import (
    interaction_matrix,
    reduced_interaction_matrix,
    servo_velocity,
    yaw_axis_in_camera,
)
from evtau.guidance.kernels import pinv, servo_solve, servo_terms, svd, virtual_lines


def _random_case(rng, n):
    lines_px = np.column_stack([rng.uniform(-4.0, 4.0, n), rng.uniform(-150.0, 150.0, n)])
    R_bc = matrix_from_axis_angle(rng.normal(scale=0.3, size=3))
    R_vc = virtual_from_camera_rotation(rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), R_bc)
    goal = np.column_stack([rng.uniform(-4.0, 4.0, n), rng.uniform(-0.8, 0.8, n)])
    planes = np.column_stack([rng.normal(size=(n, 3)), rng.uniform(0.5, 3.0, n)])
    return lines_px, R_bc, R_vc, goal, planes


def test_virtual_lines_equal_the_numpy_reprojection():
    rng = np.random.default_rng(0)
    for _ in range(200):
        lines_px, _, R_vc, _, _ = _random_case(rng, int(rng.integers(1, 9)))
        want = line_through_rotation(normalized_from_hough(lines_px, 220.0, 231.0), R_vc)
        got = virtual_lines(lines_px, 220.0, 231.0, R_vc)
        # canonical forms; compare in the representation of the reference (θ near 0/π)
        np.testing.assert_allclose(closest_representation(got, want), want, atol=1e-12)
        assert np.all((got[:, 0] >= 0.0) & (got[:, 0] < np.pi))


def test_servo_terms_equal_gaps_and_reduced_interaction_matrix():
    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(1, 9))
        lines_px, R_bc, R_vc, goal, planes = _random_case(rng, n)
        lines = line_through_rotation(normalized_from_hough(lines_px, 220.0, 220.0), R_vc)
        s, gaps, J4 = servo_terms(lines, goal, planes, yaw_axis_in_camera(R_bc))
        s_ref = features_near_goal(lines, goal)
        np.testing.assert_allclose(s, s_ref, atol=1e-12)
        np.testing.assert_allclose(gaps, gap_vector(lines, goal), atol=1e-12)
        J4_ref = reduced_interaction_matrix(interaction_matrix(s_ref, planes), R_bc)
        np.testing.assert_allclose(J4, J4_ref, rtol=1e-12, atol=1e-12)
    # one plane for every line
    s, _, J4 = servo_terms(lines, goal, planes[0], yaw_axis_in_camera(R_bc))
    J4_ref = reduced_interaction_matrix(interaction_matrix(s, planes[0]), R_bc)
    np.testing.assert_allclose(J4, J4_ref, atol=1e-12)


def test_kernels_refuse_bad_input_with_a_clear_error():
    R = np.eye(3)
    with pytest.raises(ValueError, match="finite"):
        virtual_lines(np.array([[0.1, np.nan]]), 220.0, 220.0, R)
    with pytest.raises(ValueError, match="line at infinity"):
        # θ = 0, ρ = 0 seen through a rotation taking its normal onto the optical axis
        virtual_lines(
            np.array([[0.0, 0.0]]), 220.0, 220.0, matrix_from_axis_angle([0, -np.pi / 2, 0])
        )
    lines = np.array([[0.1, 0.2], [1.0, -0.1], [2.0, 0.3]])
    with pytest.raises(ValueError, match="D must be non-zero"):
        servo_terms(lines, lines, np.array([0.0, 0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="planes: expected shape"):
        servo_terms(lines, lines, np.ones((2, 4)), np.array([0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="finite"):
        servo_terms(lines, lines + np.inf, np.array([0, 0, 1.0, -1.0]), np.array([0.0, 0.0, 1.0]))


@pytest.mark.parametrize("shape", [(8, 4), (6, 6), (3, 3), (12, 4), (4, 8), (2, 1)])
def test_svd_and_pinv_equal_lapack(shape):
    rng = np.random.default_rng(sum(shape))
    for scale in (1e-3, 1.0, 1e3):
        M = rng.normal(size=shape) * scale
        M[:, 0] *= 50.0  # a spread of singular values, as in J (ρ rows vs θ rows)
        U, s, V = svd(M)
        np.testing.assert_allclose(s, np.linalg.svd(M, compute_uv=False), rtol=1e-12)
        np.testing.assert_allclose(U @ np.diag(s) @ V.T, M, atol=1e-12 * s[0])
        np.testing.assert_allclose(V.T @ V, np.eye(V.shape[1]), atol=1e-12)
        np.testing.assert_allclose(pinv(M), np.linalg.pinv(M), rtol=1e-9, atol=1e-12 / scale)


def test_pinv_of_a_rank_deficient_matrix_is_the_minimum_norm_solution():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(8, 3)) @ rng.normal(size=(3, 4))  # rank 3 of 4 columns
    s = svd(M)[1]
    assert s[-1] < 1e-12 * s[0]
    np.testing.assert_allclose(pinv(M), np.linalg.pinv(M), atol=1e-10)
    with pytest.raises(ValueError, match="finite"):
        svd(np.full((3, 3), np.nan))


def test_servo_solve_equals_weighted_least_squares_of_eq3():
    rng = np.random.default_rng(4)
    for trial in range(300):
        n = int(rng.integers(3, 9))
        lines_px, R_bc, R_vc, goal, planes = _random_case(rng, n)
        lines = virtual_lines(lines_px, 220.0, 220.0, R_vc)
        w = [np.ones(n), rng.uniform(0.0, 1.0, n), np.where(rng.random(n) < 0.3, 0.0, 1.0)][
            trial % 3
        ]
        ref, rate = rng.normal(size=2 * n), rng.normal(size=2 * n)
        K = rng.uniform(0.1, 3.0)
        ax = yaw_axis_in_camera(R_bc)
        s, gaps, nu, sv_lines, sv_J = servo_solve(lines, goal, planes, ax, w, ref, rate, K)
        on = w > 0
        if on.sum() < 3:
            assert np.isnan(nu).all()
            continue
        _, _, J4 = servo_terms(lines, goal, planes, ax)
        w2 = np.repeat(w, 2)
        want = servo_velocity(J4 * w2[:, None], (gaps - ref) * w2, rate * w2, K)
        np.testing.assert_allclose(nu, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
        H = homogeneous_from_line(s[on])
        np.testing.assert_allclose(sv_lines, np.linalg.svd(H, compute_uv=False), rtol=1e-10)
        J_on = J4[np.repeat(on, 2)]
        np.testing.assert_allclose(sv_J, np.linalg.svd(J_on, compute_uv=False), rtol=1e-10)
