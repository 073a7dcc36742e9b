"""Laser lines: rendered with their true centre (render_laser_line), found to sub-pixel (detect_laser_line)."""

from dataclasses import replace

import numpy as np
import pytest

from tiltcal.images.laser_line import detect_laser_line
from tiltcal.model.camera import look_at_pose, project
from tiltcal.sim.render import render_laser_line
from tiltcal.sim.simulate import paper_camera

SIZE = (640, 480)
BOARD_CENTRE = np.array([40.0, 25.0, 0.0])
POSE = look_at_pose(BOARD_CENTRE + np.array([30.0, -20.0, -200.0]), BOARD_CENTRE, 0.1)


def _sheet(roll_deg: float = 0.0, offset_mm: float = 0.0, through=BOARD_CENTRE):
    """A sheet at 30 deg to the optic axis, its normal turned by ``roll_deg`` about the axis (0: about the
    camera's y axis, a line along the image rows), through the world point ``through`` moved ``offset_mm``."""
    a, r = np.radians(30.0), np.radians(roll_deg)
    normal = np.array([-np.sin(r) * np.cos(a), np.cos(r) * np.cos(a), -np.sin(a)])
    return normal, float(normal @ POSE.to_lens(np.asarray(through, float)[None])[0]) + offset_mm


def _across(uv: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Signed distance (px) of points ``uv`` (M, 2) across the true polyline ``truth`` (N, 2), its nearest segment."""
    i = np.argmin(((uv[:, None] - truth[None]) ** 2).sum(axis=2), axis=1)
    best = np.full(len(uv), np.inf)
    for j in (np.clip(i - 1, 0, len(truth) - 2), np.clip(i, 0, len(truth) - 2)):
        a, d = truth[j], truth[j + 1] - truth[j]
        d = d / np.linalg.norm(d, axis=1)[:, None]
        q = uv - a
        signed = q[:, 0] * d[:, 1] - q[:, 1] * d[:, 0]
        best = np.where(np.abs(signed) < np.abs(best), signed, best)
    return best


def _render(intr=None, roll_deg=0.0, offset_mm=0.0, seed=1, **kw):
    normal, distance = _sheet(roll_deg, offset_mm)
    rng = np.random.default_rng(seed)
    return render_laser_line(intr or paper_camera(), POSE, normal, distance, SIZE, rng=rng, **kw)


@pytest.fixture(scope="module")
def clean():
    return _render(speckle=0.0, noise_gray=0.0)


@pytest.fixture(scope="module")
def dark():
    return _render(peak_grey=0.0)  # the default image's noise and background, no laser


def test_the_truth_is_the_sheet_on_the_board():
    intr = paper_camera()
    corner = np.array([30.0, 20.0, 0.0])  # a board point the sheet passes through
    normal, distance = _sheet(12.0, through=corner)
    shot = render_laser_line(intr, POSE, normal, distance, SIZE, speckle=0.0, noise_gray=0.0)
    truth = shot.truth_uv
    assert shot.image.shape == (480, 640) and shot.image.dtype == np.uint8
    assert len(truth) > 500
    step = np.hypot(*np.diff(truth, axis=0).T)
    assert np.allclose(step, 1.0, atol=0.01)  # about a pixel apart
    assert abs(_across(project(intr, POSE, corner[None]), truth)[0]) < 1e-6
    assert ((truth >= 0) & (truth <= np.array(SIZE) - 1)).all()


def test_render_is_seeded_and_fast():
    import time

    t = time.perf_counter()
    a = _render(seed=5)
    assert time.perf_counter() - t < 2.0
    assert np.array_equal(_render(seed=5, supersample=2).image, _render(seed=5, supersample=2).image)
    assert not np.array_equal(a.image, _render(seed=6).image)


def test_noise_free_line_to_a_few_thousandths(clean):
    line = detect_laser_line(clean.image)
    e = _across(line.uv, clean.truth_uv)
    assert len(line) > 600
    assert np.sqrt(np.mean(e**2)) < 0.005 and np.abs(e).max() < 0.02
    assert 1.5 < line.smoothing_px < 2.5  # the profile's std: FWHM about 4.4 px
    assert not line.saturated.any()


def test_one_point_per_column(clean):
    line = detect_laser_line(clean.image)
    u = line.uv[:, 0]
    assert np.array_equal(u, np.round(u)) and len(np.unique(u)) == len(u)  # a row-wise line: a point per column
    gaps = np.diff(np.sort(u))
    assert (gaps == 1).mean() > 0.99


def test_noise_as_predicted_and_speckle_bounded():
    noisy = _render(speckle=0.0, noise_gray=1.5)
    line = detect_laser_line(noisy.image)
    rms = np.sqrt(np.mean(_across(line.uv, noisy.truth_uv) ** 2))
    predicted = np.sqrt(np.mean(line.sigma_px**2))
    assert 0.002 < rms < 0.012
    assert 0.7 < rms / predicted < 1.4
    assert 1.2 < line.noise_gray < 1.8
    speckled = _render()  # the defaults: speckle 0.2, noise 1.5 grey
    line = detect_laser_line(speckled.image)
    e = _across(line.uv, speckled.truth_uv)
    assert len(line) > 600
    assert np.sqrt(np.mean(e**2)) < 0.25 and np.abs(e).max() < 1.0  # speckle moves the centre: about 0.17 px
    assert abs(e.mean()) < 0.03


@pytest.mark.parametrize("peak", [700.0, 2000.0])
def test_saturated_line_without_bias(peak):
    shot = _render(roll_deg=20.0, peak_grey=peak, speckle=0.0, noise_gray=1.5)
    assert (shot.image == 255).sum() > 1000  # a flat top
    line = detect_laser_line(shot.image)
    e = _across(line.uv, shot.truth_uv)
    assert len(line) > 600 and line.saturated.mean() > 0.95
    assert abs(e.mean()) < 0.01 and np.sqrt(np.mean(e**2)) < 0.03
    assert line.smoothing_px > 2.5  # widened with the flat top


def test_no_points_in_a_gap(dark):
    lit = _render()
    image = lit.image.copy()
    image[:, 250:330] = dark.image[:, 250:330]  # something blocks the sheet
    line = detect_laser_line(image)
    u = line.uv[:, 0]
    assert not ((u > 249.0) & (u < 331.0)).any()
    assert ((u > 230) & (u < 249)).sum() > 15 and ((u > 331) & (u < 350)).sum() > 15
    assert np.abs(_across(line.uv, lit.truth_uv)).max() < 1.0


def test_no_line_no_points(dark):
    rng = np.random.default_rng(3)
    for image in (np.zeros((480, 640), np.uint8), np.full((50, 60), 200, np.uint16),
                  np.clip(np.round(12 + rng.normal(0, 1.5, (480, 640))), 0, 255).astype(np.uint8),
                  rng.normal(0.0, 1.0, (100, 120)), dark.image):
        line = detect_laser_line(image)
        assert len(line) == 0 and line.uv.shape == (0, 2) and line.sigma_px.shape == (0,)


@pytest.mark.parametrize("roll_deg", [35.0, 50.0, 90.0])
def test_a_line_at_an_angle(roll_deg):
    shot = _render(roll_deg=roll_deg, speckle=0.0, noise_gray=0.0)
    line = detect_laser_line(shot.image)
    e = _across(line.uv, shot.truth_uv)
    assert len(line) > 0.65 * len(shot.truth_uv)
    assert np.sqrt(np.mean(e**2)) < 0.005 and np.abs(e).max() < 0.03
    d = np.sqrt(((line.uv[:, None] - line.uv[None]) ** 2).sum(axis=2)) + np.eye(len(line)) * 9.0
    assert d.min() >= 0.5  # one point per place along the line
    on_grid = (line.uv == np.round(line.uv)).any(axis=1)  # on a column or on a row
    assert on_grid.all()


def test_a_curved_line_through_a_strong_distortion():
    intr = replace(paper_camera(), k1=-0.008, k2=0.0)  # barrel: 13 % at the image corner
    shot = _render(intr, roll_deg=10.0, offset_mm=18.0, speckle=0.0, noise_gray=1.0)
    truth = shot.truth_uv
    chord = truth[-1] - truth[0]
    sag = np.abs((truth - truth[0]) @ np.array([chord[1], -chord[0]]) / np.linalg.norm(chord))
    assert sag.max() > 5.0  # curved
    line = detect_laser_line(shot.image)
    e = _across(line.uv, truth)
    assert len(line) > 0.9 * len(truth)
    assert np.sqrt(np.mean(e**2)) < 0.01 and abs(e.mean()) < 0.005


def test_integer_depths_and_float_agree(clean):
    a = detect_laser_line(clean.image)
    b = detect_laser_line(clean.image.astype(np.uint16) * 256)
    c = detect_laser_line(clean.image.astype(np.float32) / 255.0)
    for other in (b, c):
        assert len(other) == len(a) and np.abs(other.uv - a.uv).max() < 1e-3


@pytest.mark.parametrize("bad, message", [
    (np.zeros((4, 4, 3), np.uint8), "2-D"),
    (np.zeros(5), "2-D"),
    (np.zeros((0, 5)), "empty"),
    (np.array([[np.nan, 1.0], [0.0, 0.0]]), "NaN"),
    (np.zeros((3, 3), bool), "grey levels"),
])
def test_bad_input(bad, message):
    with pytest.raises(ValueError, match=message):
        detect_laser_line(bad)
