"""The renderer's compiled checkerboard (tiltcal.sim._render): each fine pixel the board's exact mean over its
footprint, against hand-computed areas, a densely sampled NumPy reference, and the corners it renders."""

import numpy as np
import pytest

from tiltcal.images.corners import refine_corners
from tiltcal.images.targets import Target
from tiltcal.model.camera import look_at_pose
from tiltcal.sim import _render, render
from tiltcal.sim.simulate import paper_camera

BLACK, WHITE = 0.08, 0.92


class _Reference:
    """The same board through the NumPy point-sampling path: another kind, the checkerboard's own reflectance."""

    kind = "reference"

    def __init__(self, target):
        self.target = target

    def reflectance(self, x, y):
        return self.target.reflectance(x, y)


def _affine_hom(height, width, scale, x0, y0):
    """Homogeneous board points of the pixel corners of a board seen frontally: corner (row r, column c) at
    ``(x0 + scale c, y0 + scale r)``."""
    rows, cols = np.mgrid[0 : height + 1, 0 : width + 1]
    return np.ascontiguousarray(np.stack([x0 + scale * cols, y0 + scale * rows, np.ones(rows.shape)], axis=-1), float)


def test_a_fine_pixel_across_a_corner_gets_the_squares_areas_exactly():
    # one pixel spanning x in [-0.3, 0.7], y in [0.2, 1.2] of a board of unit squares: four pieces of known area
    hom = _affine_hom(1, 1, 1.0, -0.3, 0.2)
    out = np.empty((1, 1, 1))
    _render.checker_coverage(hom, 1, 1, 1, 1.0, (1.0, -2.0, -2.0, 10.0, 10.0, 8, 8), out)
    # (x < 0, y < 1): square (-1, 0), white; (x < 0, y >= 1): (-1, 1) black; (0, 0) black; (0, 1) white
    expected = WHITE * (0.3 * 0.8 + 0.7 * 0.2) + BLACK * (0.3 * 0.2 + 0.7 * 0.8)
    assert out[0, 0, 0] == pytest.approx(expected, abs=1e-12)
    # the board's edge: half the pixel off the printed board (grey 0.45), half on its white margin
    hom = _affine_hom(1, 1, 1.0, 9.5, 5.25)
    _render.checker_coverage(hom, 1, 1, 1, 1.0, (1.0, -2.0, -2.0, 10.0, 10.0, 8, 8), out)
    assert out[0, 0, 0] == pytest.approx(0.5 * 0.45 + 0.5 * WHITE, abs=1e-12)
    # behind the camera: the background
    _render.checker_coverage(hom, 1, 1, 1, -1.0, (1.0, -2.0, -2.0, 10.0, 10.0, 8, 8), out)
    assert out[0, 0, 0] == 0.45


def test_the_coverage_is_the_mean_of_dense_rays():
    board = Target("checkerboard", 9, 6, 10.0)
    centre = np.array([40.0, 25.0, 0.0])
    # the board seen obliquely and partly off the image: on, off and beyond the board, and its margin
    pose = look_at_pose(centre + 200.0 * np.array([0.45, 0.3, -0.84]), centre + [25.0, 0.0, 0.0], 0.3)
    cam, size, f, m = paper_camera(), (640, 480), 2, 16
    corners = render._corner_rays(cam, size)
    rows = slice(170, 210)  # a band across squares, corners and the margin
    vv, uu = np.mgrid[rows, 0 : size[0]]
    pixels = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    exact = render._checker_coverage(board, cam, pose, corners, f, 0.0).reshape(size[1], size[0], f, f)[rows]
    jitter = np.random.default_rng(0)
    dense = render._sample(cam, pose, _Reference(board), pixels, f * m, 0.0, corners, jitter)
    dense = dense.reshape(-1, f, m, f, m).mean(axis=(2, 4)).reshape(exact.shape)
    d = exact - dense
    edge = np.abs(d) > 1e-9  # (a mean of equal rays rounds)
    assert 0.005 < edge.mean() < 0.2  # edges drawn, and most fine pixels inside one square
    assert np.abs(d).max() < 0.05  # 256 stratified rays a fine pixel: about 0.006 of sampling error at an edge
    assert np.sqrt(np.mean(d[edge] ** 2)) < 0.008  # 0.0047 measured
    assert abs(d.mean()) < 1e-4  # no bias
    worst = np.argsort(-np.abs(d).reshape(len(pixels), -1).max(axis=1))[:5]  # sampling error, or the kernel's?
    denser = render._sample(cam, pose, _Reference(board), pixels[worst], f * 128, 0.0, corners, jitter)
    denser = denser.reshape(-1, f, 128, f, 128).mean(axis=(2, 4))
    assert np.abs(exact.reshape(len(pixels), f, f)[worst] - denser).max() < 2e-3  # 0.0004 measured
    assert len(np.unique(np.round(exact, 6))) > 20  # edges, squares, the margin and the background all drawn


def test_a_noise_free_rendered_checkerboard_puts_its_corners_where_they_project():
    board = Target("checkerboard", 9, 6, 10.0)
    centre = np.array([40.0, 25.0, 0.0])
    pose = look_at_pose(centre + 220.0 * np.array([0.3, -0.2, -0.93]), centre, 0.2)
    cam = paper_camera()
    image = render.render_target(cam, pose, board, (640, 480), noise_gray=0.0, blur_px=0.8)
    truth = render.target_pixels(cam, pose, board)
    fit = refine_corners(image, truth + np.random.default_rng(1).uniform(-0.3, 0.3, truth.shape), 5)
    err = (fit.xy - truth)[fit.ok]
    assert fit.ok.all()
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.004  # 0.0023 px over 8 poses (docs/images.md)


def test_the_kernel_refuses_sizes_it_cannot_render():
    hom = _affine_hom(2, 2, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="fine pixels"):
        _render.checker_coverage(hom, 2, 2, 0, 1.0, (10.0, 0.0, 0.0, 1.0, 1.0, 9, 6), np.empty(0))
    with pytest.raises(ValueError, match="out"):
        _render.checker_coverage(hom, 2, 2, 2, 1.0, (10.0, 0.0, 0.0, 1.0, 1.0, 9, 6), np.empty((4, 3)))


def test_a_camera_touching_the_board_renders_the_squares_greys():
    """Footprints of 1e-9 mm far from the board's origin: their areas about their own corner, not the origin's
    (in absolute coordinates rounding gave coverages of -1.8 to 2.0)."""
    board = Target("checkerboard", 9, 6, 10.0)
    corner = np.array([40.0, 20.0, 0.0])  # an inner corner: four squares in view
    for dist in (1e-6, 1e-3):
        pose = look_at_pose(corner - [0.0, 0.0, dist], corner, 0.0)
        grey = render._checker_coverage(board, paper_camera(), pose, render._corner_rays(paper_camera(), (640, 480)),
                                        1, 0.0)
        assert BLACK - 1e-9 <= grey.min() and grey.max() <= WHITE + 1e-9
        assert grey.min() == pytest.approx(BLACK) and grey.max() == pytest.approx(WHITE)
