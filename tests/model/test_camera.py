"""The camera model against OpenCV's tilted model, its inverse, and its Jacobians."""

import cv2
import numpy as np
import pytest

from tiltcal.model.camera import (
    Intrinsics,
    Pose,
    from_opencv,
    pixels_to_normalized,
    project,
    project_jacobian,
    to_opencv,
    undistort_radius,
)
from tiltcal.model.rotations import matrix_to_rodrigues, rodrigues, rodrigues_jacobian


def _random_case(rng, strong=True):
    lam = rng.uniform(4, 16)
    # strong distortion: up to ~15 % at the image corner
    k1 = rng.uniform(-1, 1) * (6e-3 if strong else 1e-3)
    k2 = rng.uniform(-1, 1) * (4e-5 if strong else 1e-6)
    intr = Intrinsics(
        lam,
        tuple(rng.uniform([250, 180], [390, 300])),
        k1,
        k2,
        np.radians(rng.uniform(-15, 15)),
        np.radians(rng.uniform(-15, 15)),
        tuple(rng.uniform(0.004, 0.012, 2)),
    )
    pose = Pose.from_arrays(rng.normal(size=3) * 0.5, [rng.normal() * 20, rng.normal() * 20, rng.uniform(150, 300)])
    pw = rng.uniform(-60, 60, size=(200, 3))
    return intr, pose, pw


@pytest.mark.parametrize("seed", range(20))
def test_projection_matches_opencv_tilted_model(seed):
    intr, pose, pw = _random_case(np.random.default_rng(seed))
    k, d = to_opencv(intr)
    ref, _ = cv2.projectPoints(pw, np.array(pose.rvec), np.array(pose.tvec_mm), k, d)
    assert np.abs(project(intr, pose, pw) - ref[:, 0]).max() <= 1e-9


@pytest.mark.parametrize("seed", range(20))
def test_pixel_ray_pixel_round_trip(seed):
    rng = np.random.default_rng(100 + seed)
    intr, pose, _ = _random_case(rng)
    # points in the field of view, 100-400 mm away
    half = 0.9 * 320 * np.array(intr.pixel_size_mm) / intr.focal_length_mm
    z = rng.uniform(100, 400, 300)
    pl = np.column_stack([rng.uniform(-1, 1, (300, 2)) * half * z[:, None], z])
    pw = (pl - np.array(pose.tvec_mm)) @ pose.matrix
    pix = project(intr, pose, pw)
    # the round trip is defined on the image (a strong radial model folds back far outside it)
    inside = np.all((pix >= 0) & (pix <= [639, 479]), axis=1)
    assert inside.sum() >= 30
    pw, pix = pw[inside], pix[inside]
    n = pixels_to_normalized(intr, pix)
    # the ray (n, 1) at any depth projects back to the same pixel
    back = project(intr, Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), np.column_stack([n, np.ones(len(n))]) * 123.0)
    assert np.abs(back - pix).max() <= 1e-9
    pl = pose.to_lens(pw)
    assert np.abs(n - pl[:, :2] / pl[:, 2:]).max() <= 1e-12


def test_undistort_radius_is_exact_where_fixed_point_fails():
    # barrel distortion strong enough that fixed-point iteration r <- r_d / (1 + k1 r^2 + k2 r^4) diverges
    k1, k2 = -0.05, 0.0
    r = np.linspace(0, 2.5, 200)  # inside the monotonic branch (turning point at 1/sqrt(3 |k1|) = 2.58)
    rd = r * (1 + k1 * r**2 + k2 * r**4)
    assert np.abs(undistort_radius(rd, k1, k2) - r).max() <= 1e-12
    fp = rd.copy()
    for _ in range(20):
        fp = rd / (1 + k1 * fp**2 + k2 * fp**4)
    assert np.nanmax(np.abs(fp - r)) > 1e-2  # the naive inverse is not exact here
    # beyond the model's reach: NaN, not a wrong number
    assert np.isnan(undistort_radius(np.array([10.0]), k1, k2)[0])


@pytest.mark.parametrize("seed", range(10))
def test_jacobians_match_central_differences(seed):
    intr, pose, pw = _random_case(np.random.default_rng(200 + seed))
    _, d_int, d_pose = project_jacobian(intr, pose, pw)
    v = intr.vector()
    steps = [1e-6, 1e-4, 1e-4, 1e-8, 1e-10, 1e-7, 1e-7]
    for k, h in enumerate(steps):
        a, b = v.copy(), v.copy()
        a[k] += h
        b[k] -= h
        fd = (
            project(Intrinsics.from_vector(a, intr.pixel_size_mm), pose, pw)
            - project(Intrinsics.from_vector(b, intr.pixel_size_mm), pose, pw)
        ) / (2 * h)
        assert np.abs(fd - d_int[:, :, k]).max() <= 1e-6 * np.abs(d_int[:, :, k]).max() + 1e-9, k
    pv = pose.vector()
    for k in range(6):
        a, b = pv.copy(), pv.copy()
        a[k] += 1e-6
        b[k] -= 1e-6
        fd = (
            project(intr, Pose.from_arrays(a[:3], a[3:]), pw) - project(intr, Pose.from_arrays(b[:3], b[3:]), pw)
        ) / 2e-6
        assert np.abs(fd - d_pose[:, :, k]).max() <= 1e-6 * np.abs(d_pose[:, :, k]).max(), k


def test_rodrigues_against_opencv_and_inverse(rng):
    for v in [rng.normal(size=3), np.array([1e-9, 0, 0]), np.array([np.pi - 1e-7, 0, 0]), np.zeros(3)]:
        r = rodrigues(v)
        ref, jac_cv = cv2.Rodrigues(v)
        assert np.abs(r - ref).max() < 1e-12
        assert np.abs(rodrigues(matrix_to_rodrigues(r)) - r).max() < 1e-9
        # OpenCV's 3x9 Jacobian: row i is dR/dv_i flattened row-major
        assert np.abs(rodrigues_jacobian(v).reshape(3, 9) - jac_cv).max() < 1e-6


def test_opencv_conversion_round_trip(rng):
    intr, _, _ = _random_case(rng)
    k, d = to_opencv(intr)
    back = from_opencv(k, d, intr.pixel_size_mm)
    assert np.allclose(back.vector(), intr.vector(), rtol=1e-12, atol=0)
    # another pitch ratio than the calibration's: the pitch it implies, the same camera
    other = from_opencv(k, d, (intr.pixel_size_mm[0] * 1.1, intr.pixel_size_mm[1]))
    assert other.pixel_size_mm == pytest.approx(intr.pixel_size_mm, rel=1e-12)
    skewed = k.copy()
    skewed[0, 1] = 1.0
    with pytest.raises(ValueError, match="skew"):
        from_opencv(skewed, d, intr.pixel_size_mm)
    with pytest.raises(ValueError, match="coefficients"):
        from_opencv(k, d[:6], intr.pixel_size_mm)
