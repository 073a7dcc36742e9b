"""The tilt's mirror minima (tiltcal.solve.mirror) on a real wide-angle camera."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tiltcal.formats.points_csv import read_points_csv
from tiltcal.model.camera import Intrinsics
from tiltcal.model.parameters import lens_model
from tiltcal.sim.simulate import planar_dataset
from tiltcal.solve.mirror import mirror_starts, mirror_weight
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.refine import refine

DASH = Path(__file__).parents[1] / "data" / "udacity_dashcam" / "corners.csv"


@pytest.fixture(scope="module")
def dash():
    pts = read_points_csv(DASH)
    return calibrate(pts.points_w, pts.pixels, pts.view, (1.0, 1.0), (1280, 720), view_ids=pts.view_ids,
                     model="k2+tangential+tilt", tilt_evidence=False, target_warp=False)


def test_the_lower_of_two_mirror_minima_is_found_and_both_are_covered(dash):
    """The closed form's start lands at RMS 0.86667 px (sigma -4.4 deg); the mirror image is the lower one."""
    assert dash.rms_px == pytest.approx(0.86551, abs=2e-5)
    assert np.degrees(dash.intrinsics.sigma) > 4.0 and dash.intrinsics.cod_px[0] > 700
    (w,) = [w for w in dash.warnings if w["code"] == "tilt-direction"]
    assert "the tilt's direction is undetermined" in w["message"] and "RMS 0.86667 px" in w["message"]
    other = dash.mirror.intrinsics
    assert np.degrees(other.sigma) < -4.0 and abs(other.cod_px[0] - dash.intrinsics.cod_px[0]) > 150
    names = dash.model.parameter_names
    apart = np.abs(other.vector(names) - dash.intrinsics.vector(names))
    # each sigma covers the other minimum by its share of the likelihood: the expected square error of the choice
    used = dash.inliers if dash.inliers is not None else slice(None)
    ref = replace(dash.refinement, residuals_px=dash.refinement.residuals_px[used])
    w = mirror_weight(ref, dash.mirror, float(np.max(dash.view_noise.inflation[list(dash.model.tilt_idxs)])))
    assert 0.1 < w <= 0.5
    assert np.all(dash.intrinsic_sigma**2 >= w * apart**2 * (1 - 1e-6))
    assert np.all(dash.intrinsic_sigma**2 <= w * apart**2 + dash.fit_camera_covariance.intrinsic.diagonal() * 10)


def test_the_mirror_weight_is_the_other_minimums_share_of_the_likelihood(dash):
    ref = dash.refinement
    s2 = ref.parameter_covariance.noise_variance
    same = replace(ref, residuals_px=ref.residuals_px.copy())
    assert mirror_weight(ref, same) == pytest.approx(0.5)
    rss = float(np.sum(ref.residuals_px**2))
    worse = replace(ref, residuals_px=ref.residuals_px * np.sqrt((rss + 3.84 * s2) / rss))
    assert mirror_weight(ref, worse) == pytest.approx(1 / (1 + np.exp(3.84 / 2)), rel=1e-6)
    assert mirror_weight(ref, worse, inflation=2.0) == pytest.approx(1 / (1 + np.exp(3.84 / 4)), rel=1e-6)


def test_mirror_starts_flip_each_significant_axis_keeping_the_frontal_centre(dash):
    intr = dash.intrinsics
    starts = mirror_starts(dash.refinement)
    assert len(starts) in (1, 2) and any(s.sigma == -intr.sigma for s in starts)
    for start in starts:
        axis, centre, side = ("sigma", 0, -1) if start.sigma == -intr.sigma else ("rho", 1, 1)
        kept = "rho" if axis == "sigma" else "sigma"
        assert getattr(start, axis) == -getattr(intr, axis) and getattr(start, kept) == getattr(intr, kept)
        shift = side * 2 * intr.focal_length_mm * np.tan(getattr(intr, axis))
        assert start.cod_px[centre] - intr.cod_px[centre] == pytest.approx(shift)
        assert start.cod_px[1 - centre] == intr.cod_px[1 - centre]


@pytest.mark.parametrize("axis", ["rho", "sigma"])
def test_without_distortion_the_mirror_image_is_the_same_camera(axis):
    """A (nearly) pinhole camera's tilt flipped with the centre moved as mirror_starts moves it: the poses turn."""
    tau = np.radians(5.0)
    cam = replace(Intrinsics(8.4, (320.0, 240.0), -1e-5, 0.0, 0.0, 0.0, (0.01, 0.01)), **{axis: tau})
    d = planar_dataset(cam, n_views=6, noise_px=0.0, seed=0)  # noise-free, a trace of distortion: a measured tilt
    model = lens_model("k2+tilt")
    ref = refine(d.points_w, d.pixels, d.view, cam, d.poses, model=model)
    (start,) = [s for s in mirror_starts(ref) if getattr(s, axis) == -tau]
    hold = np.zeros(model.n_parameters, bool)
    poses_only = refine(d.points_w, d.pixels, d.view, start, d.poses, free_intrinsics=hold, model=model)
    assert poses_only.rms_px < 0.5  # the other sign of the shift leaves 5-6 px


def test_a_tilt_prior_is_judged_against_the_nearest_minimum():
    """A prior at the other mirror minimum (sigma -4.4 deg) is a calibration there, not a conflict."""
    pts = read_points_csv(DASH)
    cal = calibrate(pts.points_w, pts.pixels, pts.view, (1.0, 1.0), (1280, 720), view_ids=pts.view_ids,
                    model="k2+tangential+tilt", tilt_prior=(0.9, -4.4, 1.0), tilt_evidence=False, target_warp=False)
    assert np.degrees(cal.intrinsics.sigma) < -3.5 and cal.intrinsics.cod_px[0] < 650
