"""The blurred-saddle corner refiner (tiltcal.images.corners) against rendered corners of known truth."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from tiltcal.images.corners import CornerFit, half_window, refine_corners
from tiltcal.images.targets import Board
from tiltcal.model.camera import project
from tiltcal.sim.render import capture
from tiltcal.sim.simulate import paper_camera

# one worker runs this module (pytest -n 2 --dist loadgroup): its cached scenes are rendered once
pytestmark = pytest.mark.xdist_group("corners")

BOARD = Board(5, 4, 10.0)
SIZE = (240, 180)
# (blur px, noise grey levels, sensor tilt deg, k1 mm^-2): k1 = -0.03 bends the image's corners by 7 %
SETTINGS = [(0.6, 1.0, 0.0, 0.0022), (0.8, 2.0, 5.0, -0.03), (1.5, 3.0, 10.0, 0.03)]


FINE = 6  # the physical renderer's samples per pixel along each axis (4 leaves 0.01 px errors)


def _camera(tilt_deg: float, k1: float, scale: int = 1):
    """The paper's camera cropped to 240 x 180 pixels, or its sensor sampled ``scale`` times finer."""
    tilt = np.radians(tilt_deg)
    cam = dataclasses.replace(paper_camera(), cod_px=(120.0, 90.0), k1=k1, k2=0.0, rho=0.6 * tilt, sigma=0.8 * tilt)
    if scale == 1:
        return cam
    cod = tuple((c + 0.5) * scale - 0.5 for c in cam.cod_px)
    return dataclasses.replace(cam, cod_px=cod, pixel_size_mm=tuple(p / scale for p in cam.pixel_size_mm))


@cache  # several tests read one scene: rendered once (read-only arrays)
def _scene(blur: float, noise: float, tilt_deg: float, k1: float, seed: int, physical: bool = True):
    """A rendered 240 x 180 board (40 deg off the optic axis at most), its true corners and sb's.

    ``physical``: blurred before the pixels integrate it, as in a camera: the board rendered
    ``FINE`` times finer (one ray per fine pixel), blurred there, averaged over each pixel's
    ``FINE x FINE`` fine pixels, then noise and 8 bits. Else :func:`tiltcal.sim.render.render_target`
    (6 x 6 rays per pixel), which blurs the pixels with a sampled Gaussian after averaging them.
    """
    import cv2

    cam = _camera(tilt_deg, k1)
    kw = dict(n_views=1, distance_mm=260.0, max_angle_deg=40.0, seed=seed)
    if physical:
        fine = (SIZE[0] * FINE, SIZE[1] * FINE)
        fine_cam = _camera(tilt_deg, k1, FINE)
        shot = capture(fine_cam, BOARD, fine, supersample=1, blur_px=blur * FINE, noise_gray=0.0, **kw)[0]
        ideal = shot.image.reshape(SIZE[1], FINE, SIZE[0], FINE).mean(axis=(1, 3))
        rng = np.random.default_rng(seed)
        image = np.clip(np.round(ideal + rng.normal(0.0, noise, ideal.shape)), 0, 255).astype(np.uint8)
    else:
        shot = capture(cam, BOARD, SIZE, supersample=6, blur_px=blur, noise_gray=noise, **kw)[0]
        image = shot.image
    truth = project(cam, shot.pose, BOARD.corners(shot.z_mm))
    found, sb = cv2.findChessboardCornersSB(
        image, (BOARD.cols, BOARD.rows), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    )
    assert found
    sb = sb.reshape(-1, 2).astype(float)
    sb = sb[np.argmin(np.linalg.norm(truth[:, None] - sb[None], axis=2), axis=1)]  # in the truth's order
    for a in (image, truth, sb):
        a.flags.writeable = False
    return image, truth, sb


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


@pytest.mark.parametrize("setting", SETTINGS)
def test_twice_as_accurate_as_sb_and_unbiased(setting):
    errors_sb, errors = [], []
    for seed in (1,):
        image, truth, sb = _scene(*setting, seed)
        fit = refine_corners(image, sb, half_window(sb.reshape(BOARD.rows, BOARD.cols, 2)))
        assert fit.ok.all()
        errors_sb.append(sb - truth)
        errors.append(fit.xy - truth)
        assert np.all(np.abs((fit.xy - truth).mean(axis=0)) < 0.006)  # mean error of a board
    assert _rms(np.vstack(errors)) <= 0.5 * _rms(np.vstack(errors_sb))


def test_on_images_blurred_after_the_pixels():
    # render_target blurs the pixels with a sampled Gaussian after averaging them: the edge profile then
    # depends on where the edge crosses its pixel, which costs about 0.007 px (0.003 px above)
    image, truth, sb = _scene(0.8, 2.0, 5.0, -0.03, 1, physical=False)
    fit = refine_corners(image, sb, half_window(sb.reshape(BOARD.rows, BOARD.cols, 2)))
    assert fit.ok.all()
    assert _rms(fit.xy - truth) <= 0.5 * _rms(sb - truth)
    assert np.all(np.abs((fit.xy - truth).mean(axis=0)) < 0.006)


def test_covariance_is_honest():
    z = []
    for setting in SETTINGS:
        for seed in (1,):
            image, truth, sb = _scene(*setting, seed)
            fit = refine_corners(image, sb, half_window(sb.reshape(BOARD.rows, BOARD.cols, 2)))
            chol = np.linalg.cholesky(fit.covariance)
            z.append(np.linalg.solve(chol, (fit.xy - truth)[..., None])[..., 0])
    ratio = float(np.sqrt(np.mean(np.vstack(z) ** 2)))
    assert 0.8 <= ratio <= 1.25, ratio


def test_fitted_blur_and_noise():
    image, truth, sb = _scene(1.5, 3.0, 10.0, 0.02, 1)
    fit = refine_corners(image, sb, 8)
    # the edge sigma is the lens blur and the pixel's box together: sqrt(1.5^2 + 1/12)
    assert np.median(fit.blur_px) == pytest.approx(np.hypot(1.5, np.sqrt(1 / 12)), rel=0.05)
    assert np.median(fit.noise_gray) == pytest.approx(np.hypot(3.0, np.sqrt(1 / 12)), rel=0.15)


def test_shapes_and_per_corner_windows():
    image, truth, sb = _scene(0.8, 2.0, 5.0, -0.02, 1)
    n = len(sb)
    fit = refine_corners(image, sb, np.full(n, 7))
    assert isinstance(fit, CornerFit)
    assert fit.xy.shape == (n, 2) and fit.covariance.shape == (n, 2, 2)
    assert fit.noise_gray.shape == fit.blur_px.shape == fit.ok.shape == (n,)
    assert fit.ok.dtype == bool
    windows = np.where(np.arange(n) % 2 == 0, 5, 8)
    mixed = refine_corners(image, sb, windows)
    assert mixed.ok.all()
    np.testing.assert_allclose(mixed.xy[1::2], refine_corners(image, sb[1::2], 8).xy, atol=1e-6)
    empty = refine_corners(image, np.zeros((0, 2)), 5)
    assert empty.xy.shape == (0, 2) and empty.covariance.shape == (0, 2, 2)


def test_float_and_16_bit_input():
    image, truth, sb = _scene(0.8, 2.0, 5.0, -0.02, 1)
    fit = refine_corners(image, sb, 8)
    as_float = refine_corners(image.astype(np.float32) / 255.0, sb, 8)
    as_16 = refine_corners(image.astype(np.uint16) * 257, sb, 8)
    np.testing.assert_allclose(as_float.xy, fit.xy, atol=1e-5)
    np.testing.assert_allclose(as_16.xy, fit.xy, atol=1e-5)
    np.testing.assert_allclose(as_float.noise_gray * 255.0, fit.noise_gray, rtol=1e-3)


def test_refuses_what_is_not_a_grey_image():
    image, truth, sb = _scene(0.8, 2.0, 5.0, -0.02, 1)
    with pytest.raises(ValueError, match="2-D grey image"):
        refine_corners(np.dstack([image] * 3), sb, 8)
    with pytest.raises(ValueError, match="2-D grey image"):
        refine_corners(image.astype(complex), sb, 8)
    with pytest.raises(ValueError, match="2 to 200 px"):
        refine_corners(image, sb, 1)
    with pytest.raises(ValueError, match="finite"):
        refine_corners(image, np.full((1, 2), np.nan), 8)


def test_flat_patch_border_and_far_start_are_not_ok():
    image, truth, sb = _scene(0.8, 2.0, 5.0, -0.02, 1)
    rng = np.random.default_rng(0)
    flat = np.clip(np.round(120 + rng.normal(0, 2.0, image.shape)), 0, 255).astype(np.uint8)
    starts = np.array([[100.0, 100.0], [2.0, 50.0], [237.5, 178.0], [-40.0, 10.0]])
    fit = refine_corners(flat, starts, 8)
    assert not fit.ok.any()
    np.testing.assert_array_equal(fit.xy, starts)
    assert np.all(np.isnan(fit.covariance))
    constant = refine_corners(np.full((60, 60), 7.0), np.array([[30.0, 30.0]]), 8)
    assert not constant.ok[0] and np.array_equal(constant.xy, [[30.0, 30.0]])
    # a real corner seen from too near the border, and one started a whole window away
    near_border = refine_corners(image, sb[:1], int(min(sb[0]) + 1))
    assert not near_border.ok[0] and np.array_equal(near_border.xy, sb[:1])
    far = refine_corners(image, sb[:1] + 6.0, 8)
    assert not far.ok[0]


def test_half_window_rule():
    j, i = np.mgrid[0:4, 0:6]
    grid = np.dstack([i * 30.0, j * 25.0])
    assert half_window(grid) == 15
    assert half_window(grid * 0.1) == 3 and half_window(grid * 10) == 20
    with pytest.raises(ValueError):
        half_window(grid.reshape(-1, 2))


def test_flat_and_malformed_input_gives_no_confident_corner():
    """A flat or saturated patch fits exactly (zero residual): that is no corner, not an infinitely certain one."""
    start = np.array([[50.3, 50.7], [100.0, 100.0]])
    for grey in (0, 100, 255):
        fit = refine_corners(np.full((200, 200), grey, np.uint8), start, 6)
        assert not fit.ok.any() and np.array_equal(fit.xy, start)
    with pytest.raises(ValueError, match="2 to 200 px"):
        refine_corners(np.zeros((100, 100)), start, np.inf)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        refine_corners(np.zeros((100, 100)), np.zeros((2, 3)), 5)
    with pytest.raises(ValueError, match="one per corner"):
        refine_corners(np.zeros((100, 100)), np.zeros((3, 2)) + 50, np.array([5, 6]))
    with pytest.raises(ValueError, match="empty"):
        refine_corners(np.zeros((0, 0)), start, 5)


def _saddle_reference(h, k, r):
    """``g`` by SciPy's Owen's T (Owen 1956, Eq. 2.1), the formula the compiled kernel replaced; its derivatives by
    central differences."""
    from scipy.special import owens_t

    def g(h, k, r):
        h, k = np.where(np.abs(h) < 1e-9, 1e-9, h), np.where(np.abs(k) < 1e-9, 1e-9, k)
        q = np.sqrt(1.0 - r * r)
        return 1.0 - 4.0 * (owens_t(h, (k - r * h) / (h * q)) + owens_t(k, (h - r * k) / (k * q)) + 0.5 * (h * k < 0))

    e = 1e-6
    return g(h, k, r), *((g(*a) - g(*b)) / (2 * e) for a, b in (
        ((h + e, k, r), (h - e, k, r)), ((h, k + e, r), (h, k - e, r)), ((h, k, r + e), (h, k, r - e))))


@pytest.mark.parametrize("r_max", [0.29, 0.74, 0.92, 0.99])  # each of the kernel's rules, and the split interval
@pytest.mark.parametrize("scale", [0.5, 4.0, 20.0])  # near both edges, a window's typical pixel, far from both
def test_the_compiled_saddle_is_scipys_owens_t(r_max, scale):
    from tiltcal.images.corners import _saddle

    rng = np.random.default_rng(int(100 * r_max + scale))
    r = rng.uniform(-r_max, r_max, (40, 1))
    r[:2, 0] = r_max, -r_max
    h, k = rng.normal(0, scale, (2, 40, 300))
    h[0, :3], k[0, :3] = (0.0, 0.0, 2e-9), (0.0, 2e-9, -3.0)  # at the corner, by an edge (the reference: 1e-9 off)
    ours, ref = _saddle(h, k, r), _saddle_reference(h, k, r)
    assert np.abs(ours[0] - ref[0]).max() < 2e-15
    for d, d_ref in zip(ours[1:], ref[1:]):
        assert np.abs(d - d_ref).max() < 1e-8
    assert all(x.shape == h.shape for x in ours)


def test_the_compiled_saddle_checks_its_buffers():
    from tiltcal.images import _saddle

    h, out = np.zeros((3, 4)), [np.empty((3, 4)) for _ in range(4)]
    with pytest.raises(ValueError, match="not a whole number of the 5 rows"):
        _saddle.saddle(h, h, np.zeros(5), *out)
    with pytest.raises(ValueError, match="gr: 11 items, expected 12"):
        _saddle.saddle(h, h, np.zeros(3), *out[:3], np.empty(11))
    with pytest.raises(TypeError, match="float64"):
        _saddle.saddle(h.astype(np.float32), h, np.zeros(3), *out)
    read_only = np.zeros((3, 4))
    read_only.setflags(write=False)
    with pytest.raises((BufferError, ValueError), match="read-only"):
        _saddle.saddle(h, h, np.zeros(3), *out[:3], read_only)
    _saddle.saddle(h, h, np.full(3, np.nan), *out)  # a fit gone astray: not finite, not an error
    assert np.all(np.isnan(out[0]))
    shared = np.zeros(13)  # an output overlapping an input or another output: refused (its values were wrong)
    with pytest.raises(ValueError, match="g overlaps h"):
        _saddle.saddle(shared[:12], h, np.zeros(3), shared[1:], *out[1:])
    with pytest.raises(ValueError, match="gh overlaps gk"):
        _saddle.saddle(h, h, np.zeros(3), out[0], out[1], out[1], out[3])
    x = np.linspace(-2.0, 2.0, 12).reshape(3, 4)
    expected = _saddle_reference(x, x, np.zeros((3, 1)))[0]
    _saddle.saddle(x, x.copy(), np.zeros(3), x, *out[1:])  # g written over h exactly: each item read first
    assert np.abs(x - expected).max() < 2e-15
    from tiltcal.images.corners import _saddle as saddle

    g = saddle(np.array([[np.inf, -np.inf]]), np.full((1, 2), 0.3), np.array([[0.5]]))[0]  # the limits, both ways
    assert np.allclose(g, [[0.2358228, -0.2358228]], atol=1e-7)  # erf(0.3 / sqrt 2)
