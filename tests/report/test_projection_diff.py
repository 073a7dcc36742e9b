"""The projection difference of two cameras (mrcal's projection diff, any lens model)."""

from dataclasses import replace

import numpy as np
import pytest

from tiltcal.model.camera import pixels_to_normalized, project_lens
from tiltcal.model.rotations import rodrigues
from tiltcal.report.projection_diff import covered_pixels, grid_pixels, projection_diff
from tiltcal.sim.simulate import paper_camera

SIZE = (640, 480)


def _frontal_copy(cam):
    """A distortion-free tilted camera and the frontal pinhole that sees its rays turned by the tilt.

    With no distortion, ``m = R (lambda n, lambda)`` is ``lambda R`` times the ray and the sensor point
    ``lambda (r33 m1 / m3 - r13)`` is a pinhole of focal length ``lambda r33`` with the centre moved by
    ``-lambda r13``: the same camera, its lens frame rotated by ``R``.
    """
    r, lam, (sx, sy) = cam.tilt, cam.focal_length_mm, cam.pixel_size_mm
    cod = (cam.cod_px[0] - lam * r[0, 2] / sx, cam.cod_px[1] - lam * r[1, 2] / sy)
    return replace(cam, focal_length_mm=lam * r[2, 2], cod_px=cod, rho=0.0, sigma=0.0), r


def test_grid_covers_the_image_edges_at_most_step_apart():
    g = grid_pixels(SIZE, 16)
    assert g.shape == (41 * 31, 2)
    assert g.min(axis=0).tolist() == [0, 0] and g.max(axis=0).tolist() == [639, 479]
    assert np.diff(np.unique(g[:, 0])).max() <= 16 and np.diff(np.unique(g[:, 1])).max() <= 16
    with pytest.raises(ValueError):
        grid_pixels(SIZE, 0)


def test_identical_cameras_differ_by_nothing():
    cam = replace(paper_camera(), k3=1e-7, p1=2e-4, s2=1e-6)
    d = projection_diff(cam, cam, grid_pixels(SIZE, 16))
    assert d.n_used == len(d.used) and d.max_px < 1e-9 and d.rotation_deg < 1e-9
    d0 = projection_diff(cam, cam, grid_pixels(SIZE, 16), fit_rotation=False)
    assert d0.max_px < 1e-9 and np.array_equal(d0.rotation, np.eye(3)) and d0.iterations == 0


def test_a_rotated_lens_frame_is_no_difference_with_the_rotation_fitted():
    cam = replace(paper_camera(), k1=0.0, k2=0.0, rho=np.radians(-2.0), sigma=np.radians(3.0))
    copy, r = _frontal_copy(cam)
    rays = np.column_stack([np.random.default_rng(1).uniform(-0.3, 0.3, (50, 2)), np.ones(50)])
    np.testing.assert_allclose(project_lens(copy, rays @ r.T), project_lens(cam, rays), atol=1e-9)  # the premise
    grid = grid_pixels(SIZE, 32)
    fitted = projection_diff(cam, copy, grid)
    assert fitted.max_px < 1e-9
    np.testing.assert_allclose(fitted.rotation, r, atol=1e-12)
    assert fitted.rotation_deg == pytest.approx(np.degrees(np.arccos((np.trace(r) - 1) / 2)), abs=1e-6)
    fixed = projection_diff(cam, copy, grid, fit_rotation=False)
    assert fixed.rms_px > 10 and fixed.rotation_deg == 0


@pytest.mark.parametrize("tilt_deg", [(0.0, 0.5), (10.0, -20.0)])
def test_rotation_is_found_for_small_and_large_turns(tilt_deg):
    cam = replace(paper_camera(), k1=0.0, k2=0.0, rho=np.radians(tilt_deg[0]), sigma=np.radians(tilt_deg[1]))
    copy, r = _frontal_copy(cam)
    fitted = projection_diff(cam, copy, grid_pixels(SIZE, 32))
    assert fitted.max_px < 1e-8
    np.testing.assert_allclose(fitted.rotation, r, atol=1e-11)


def test_fitted_rotation_is_the_least_squares_minimum():
    """Different lenses: no rotation explains them; every small turn of the fitted one does worse."""
    a = paper_camera()
    b = replace(a, k1=1.05 * a.k1, p2=3e-4, cod_px=(322.0, 239.0))
    grid = grid_pixels(SIZE, 32)
    fitted = projection_diff(a, b, grid)
    rays = np.column_stack([pixels_to_normalized(a, grid), np.ones(len(grid))])

    def cost(rotation):
        return np.sum((project_lens(b, rays @ rotation.T) - grid) ** 2)

    best = cost(fitted.rotation)
    assert best == pytest.approx(np.sum(fitted.difference_px**2), rel=1e-12)
    for axis in np.eye(3):
        for sign in (-1, 1):
            assert cost(rodrigues(sign * 1e-5 * axis) @ fitted.rotation) > best
    assert fitted.rms_px < projection_diff(a, b, grid, fit_rotation=False).rms_px


def test_tangential_distortion_difference_matches_the_formula():
    """Untilted cameras differing by p1: the pixel difference is the tangential term over the pitch."""
    base = replace(paper_camera(), sigma=0.0)
    lam, (sx, sy) = base.focal_length_mm, base.pixel_size_mm
    other = replace(base, p1=1e-3 / lam)
    grid = grid_pixels(SIZE, 16)
    d = projection_diff(base, other, grid, fit_rotation=False)
    q = lam * pixels_to_normalized(base, grid)  # the ideal frontal point, mm
    x, y = q[:, 0], q[:, 1]
    r2 = x * x + y * y
    expected = np.hypot(other.p1 * 2 * x * y / sx, other.p1 * (r2 + 2 * y * y) / sy)
    np.testing.assert_allclose(d.difference_px, expected, rtol=1e-9, atol=1e-12)
    assert d.rms_px == pytest.approx(np.sqrt(np.mean(expected**2)), rel=1e-9)
    assert d.max_px == pytest.approx(expected.max(), rel=1e-9)
    fitted = projection_diff(base, other, grid)
    assert fitted.rms_px < d.rms_px and fitted.rotation_deg > 0


def test_pixels_a_cannot_back_project_are_left_out():
    cam = replace(paper_camera(), k1=-0.02, k2=0.0)  # folds back inside the image corners
    grid = grid_pixels(SIZE, 32)
    d = projection_diff(cam, cam, grid)
    assert 0 < d.n_used < len(grid)
    assert np.isnan(d.difference_px[~d.used]).all() and d.max_px < 1e-9
    nothing = projection_diff(cam, cam, np.zeros((0, 2)))
    assert nothing.n_used == 0 and np.isnan(nothing.rms_px)


def test_covered_pixels_is_the_grid_inside_the_hull():
    tri = np.array([[100.0, 100.0], [300.0, 120.0], [200.0, 400.0]])
    c = covered_pixels(tri, SIZE, 8)
    assert len(c) > 100
    assert c[:, 0].min() >= 100 and c[:, 0].max() <= 300 and c[:, 1].min() >= 100 and c[:, 1].max() <= 400
    cloud = np.random.default_rng(0).uniform([50, 60], [600, 400], (500, 2))
    box = covered_pixels(cloud, SIZE, 16)
    assert box[:, 0].min() >= cloud[:, 0].min() and box[:, 1].max() <= cloud[:, 1].max()
    assert len(covered_pixels(tri[:2], SIZE)) == 0
    assert len(covered_pixels(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]), SIZE)) == 0
