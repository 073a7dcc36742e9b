"""Triangulation through the tilted model (tiltcal.solve.triangulate): exact, honest sigmas, safe on bad geometry."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from tiltcal.model.camera import Intrinsics, Pose, look_at_pose, project, to_opencv
from tiltcal.solve.triangulate import point_jacobian, triangulate

TILTED_K2 = Intrinsics(8.0, (331.0, 247.0), -3e-3, 2e-5, np.radians(5.0), np.radians(-4.0), (0.01, 0.01))
EVERY_TERM = replace(TILTED_K2, k3=-1e-7, k4=2e-4, k5=-1e-6, p1=3e-4, p2=-2e-4, s1=1e-4, s2=-2e-6, s3=-1e-4, s4=1e-6)
CENTRES = ([-250.0, 20.0, -800.0], [200.0, -30.0, -750.0], [10.0, 220.0, -820.0])


def _rig(n_cameras, intr):
    """``n_cameras`` cameras with the intrinsics ``intr``, about 800 mm from the origin and looking at it."""
    poses = [look_at_pose(c, [0.0, 0.0, 0.0], roll_rad=0.1 * i) for i, c in enumerate(CENTRES[:n_cameras])]
    return [intr] * n_cameras, poses


def _observe(intrinsics, poses, points):
    """Every point seen by every camera: ``point, camera, pixels`` (noise-free)."""
    n = len(points)
    pixels = np.concatenate([project(i, p, points) for i, p in zip(intrinsics, poses)])
    return np.tile(np.arange(n), len(poses)), np.repeat(np.arange(len(poses)), n), pixels


@pytest.mark.parametrize("intr", [TILTED_K2, EVERY_TERM], ids=["k2+tilt", "rational+tangential+prism+tilt"])
@pytest.mark.parametrize("n_cameras", [2, 3])
def test_noise_free_pixels_give_the_point_exactly(intr, n_cameras):
    rng = np.random.default_rng(n_cameras)
    intrinsics, poses = _rig(n_cameras, intr)
    truth = rng.uniform(-120.0, 120.0, (500, 3))
    point, camera, pixels = _observe(intrinsics, poses, truth)
    corner = np.hypot(pixels[:, 0] - 320.0, pixels[:, 1] - 240.0).max()
    assert corner > 150.0  # the points reach out where the distortion is strong
    result = triangulate(intrinsics, poses, point, camera, pixels, [0.5] * n_cameras)
    assert np.abs(result.points_mm - truth).max() < 1e-9
    assert result.converged.all() and np.all(result.n_cameras == n_cameras)
    assert result.rms_px.max() < 1e-9
    assert np.all(np.linalg.eigvalsh(result.covariance_mm2) > 0)


def test_the_covariance_predicts_the_scatter_of_noisy_points():
    """2,000 noisy draws of one point (as 2,000 points): each axis's error over its sigma has RMS 1."""
    rng = np.random.default_rng(7)
    intrinsics, poses = _rig(3, EVERY_TERM)
    noise = np.array([0.3, 0.6, 1.0])
    draws = 2000
    truth = np.tile([[30.0, -20.0, 40.0]], (draws, 1))
    point, camera, pixels = _observe(intrinsics, poses, truth)
    noisy = pixels + rng.normal(size=pixels.shape) * noise[camera, None]
    result = triangulate(intrinsics, poses, point, camera, noisy, noise)
    assert result.converged.all()
    sigma = np.sqrt(np.diagonal(result.covariance_mm2, axis1=1, axis2=2))
    z_rms = np.sqrt(np.mean(((result.points_mm - truth) / sigma) ** 2, axis=0))
    assert np.all((z_rms > 0.9) & (z_rms < 1.1)), z_rms
    # the weighted residual of 6 observations in 3 unknowns has 3 degrees of freedom: RMS px about the noise
    assert 0.2 < np.median(result.rms_px) < 1.0


def test_degenerate_points_give_nan_and_leave_the_others_alone():
    """One camera only, parallel rays, no observation at all: NaN rows and not converged, no exception."""
    intrinsics, poses = _rig(2, TILTED_K2)
    beside = Pose(poses[0].rvec, tuple(np.add(poses[0].tvec_mm, (300.0, 0.0, 0.0))))  # camera 0 moved, not turned
    intrinsics, poses = intrinsics + [TILTED_K2], poses + [beside]
    good = np.array([[10.0, 5.0, -20.0]])
    seen = [project(TILTED_K2, p, good)[0] for p in poses[:2]]
    # point 0 and 4: two cameras; 1: camera 0 twice; 2: one pixel in two parallel cameras; 3: not seen
    point = np.array([0, 0, 1, 1, 2, 2, 4, 4])
    camera = np.array([0, 1, 0, 0, 0, 2, 0, 1])
    pixels = np.array([seen[0], seen[1], seen[0], seen[0] + 1.0, seen[0], seen[0], seen[0], seen[1]])
    result = triangulate(intrinsics, poses, point, camera, pixels, [0.5] * 3)
    assert result.n_cameras.tolist() == [2, 1, 2, 0, 2]
    assert result.converged.tolist() == [True, False, False, False, True]
    assert np.abs(result.points_mm[[0, 4]] - good).max() < 1e-9
    assert np.isnan(result.points_mm[1:4]).all() and np.isnan(result.covariance_mm2[1:4]).all()
    assert np.isnan(result.rms_px[1:4]).all()


def test_a_given_start_is_refined_and_a_missing_one_is_not_solved():
    rng = np.random.default_rng(5)
    intrinsics, poses = _rig(2, EVERY_TERM)
    truth = rng.uniform(-120.0, 120.0, (20, 3))
    point, camera, pixels = _observe(intrinsics, poses, truth)
    start = truth + rng.uniform(-10.0, 10.0, truth.shape)
    start[3] = np.nan
    result = triangulate(intrinsics, poses, point, camera, pixels, [0.5, 0.5], start_mm=start)
    rest = np.arange(20) != 3
    assert np.abs(result.points_mm[rest] - truth[rest]).max() < 1e-9 and result.converged[rest].all()
    assert np.isnan(result.points_mm[3]).all() and not result.converged[3]
    assert not triangulate(intrinsics, poses, point, camera, pixels, [0.5, 0.5], iterations=0).converged.any()


def test_a_point_behind_a_camera_is_not_converged():
    """The model's algebra projects a point behind the lens too: its rays meet, but the point is flagged."""
    intrinsics, poses = _rig(2, TILTED_K2)
    behind = Pose(poses[1].rvec, tuple(np.add(poses[1].tvec_mm, (0.0, 0.0, -1200.0))))
    truth = np.array([[5.0, 10.0, 0.0]])
    point, camera, pixels = _observe(intrinsics, [poses[0], behind], truth)
    result = triangulate(intrinsics, [poses[0], behind], point, camera, pixels, [0.5, 0.5])
    assert np.abs(result.points_mm - truth).max() < 1e-9 and not result.converged[0]


def test_a_frontal_camera_pair_agrees_with_opencv():
    """k1 k2 p1 p2, no tilt: cv2.undistortPoints (iterated to convergence) and cv2.triangulatePoints."""
    rng = np.random.default_rng(3)
    intr = Intrinsics(8.0, (331.0, 247.0), -2e-3, 1e-5, 0.0, 0.0, (0.01, 0.01), p1=2e-4, p2=-1e-4)
    intrinsics, poses = _rig(2, intr)
    truth = rng.uniform(-120.0, 120.0, (200, 3))
    point, camera, pixels = _observe(intrinsics, poses, truth)
    k, d = to_opencv(intr)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    normalised = [cv2.undistortPoints(pixels[camera == c][:, None], k, d, criteria=criteria)[:, 0] for c in (0, 1)]
    projections = [np.hstack([p.matrix, np.reshape(p.tvec_mm, (3, 1))]) for p in poses]
    homogeneous = cv2.triangulatePoints(*projections, normalised[0].T, normalised[1].T)
    opencv = (homogeneous[:3] / homogeneous[3]).T
    result = triangulate(intrinsics, poses, point, camera, pixels, [0.5, 0.5])
    assert np.abs(result.points_mm - opencv).max() < 1e-6
    assert np.abs(result.points_mm - truth).max() < 1e-9


def test_point_jacobian_matches_central_differences():
    rng = np.random.default_rng(11)
    intrinsics, poses = _rig(1, EVERY_TERM)
    points = rng.uniform(-120.0, 120.0, (50, 3))
    pixels, jac = point_jacobian(intrinsics[0], poses[0], points)
    assert np.allclose(pixels, project(intrinsics[0], poses[0], points), rtol=0, atol=1e-12)
    h = 1e-3
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        ahead, back = (project(EVERY_TERM, poses[0], points + sign * step) for sign in (1.0, -1.0))
        numeric = (ahead - back) / (2 * h)
        assert np.allclose(jac[:, :, axis], numeric, rtol=1e-7, atol=1e-9)


def test_inconsistent_input_is_refused():
    intrinsics, poses = _rig(2, TILTED_K2)
    point, camera, pixels = _observe(intrinsics, poses, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="noise"):
        triangulate(intrinsics, poses, point, camera, pixels, [0.5])
    with pytest.raises(ValueError, match="camera indices"):
        triangulate(intrinsics, poses, point, camera + 1, pixels, [0.5, 0.5])
    with pytest.raises(ValueError, match="starting points"):
        triangulate(intrinsics, poses, point, camera, pixels, [0.5, 0.5], start_mm=np.zeros((2, 3)))
