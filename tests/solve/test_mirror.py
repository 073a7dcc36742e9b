"""The tilt's mirror minima (tiltcal.solve.mirror) on a real wide-angle camera."""

from pathlib import Path

import numpy as np
import pytest

from tiltcal.formats.points_csv import read_points_csv
from tiltcal.solve.mirror import mirror_starts
from tiltcal.solve.pipeline import calibrate

DASH = Path(__file__).parents[1] / "data" / "udacity_dashcam" / "corners.csv"


@pytest.fixture(scope="module")
def dash():
    pts = read_points_csv(DASH)
    return calibrate(pts.points_w, pts.pixels, pts.view, (1.0, 1.0), (1280, 720), view_ids=pts.view_ids,
                     model="k2+tangential+tilt", tilt_evidence=False)


def test_the_lower_of_two_mirror_minima_is_found_and_both_are_covered(dash):
    """The closed form's start lands at RMS 0.86667 px (sigma -4.4 deg); the mirror image is the lower one."""
    assert dash.rms_px == pytest.approx(0.86551, abs=2e-5)
    assert np.degrees(dash.intrinsics.sigma) > 4.0 and dash.intrinsics.cod_px[0] > 700
    (w,) = [w for w in dash.warnings if w["code"] == "tilt-direction"]
    assert "the tilt's direction is undetermined" in w["message"] and "RMS 0.86667 px" in w["message"]
    other = dash.mirror.intrinsics
    assert np.degrees(other.sigma) < -4.0 and abs(other.cod_px[0] - dash.intrinsics.cod_px[0]) > 150
    sigma = dict(zip(dash.model.parameter_names, dash.intrinsic_sigma))
    names = dash.model.parameter_names
    apart = np.abs(other.vector(names) - dash.intrinsics.vector(names))
    assert np.all(apart <= 1.01 * np.array([sigma[n] for n in names]))  # each sigma covers the other minimum


def test_mirror_starts_flip_each_significant_axis_both_ways(dash):
    intr = dash.intrinsics
    starts = mirror_starts(dash.refinement)
    assert len(starts) in (2, 4) and any(s.sigma == -intr.sigma for s in starts)
    for start in starts:
        axis, centre = ("sigma", 0) if start.sigma == -intr.sigma else ("rho", 1)
        assert getattr(start, axis) == -getattr(intr, axis)
        kept = "rho" if axis == "sigma" else "sigma"
        assert getattr(start, kept) == getattr(intr, kept)
        shift = 2 * intr.focal_length_mm * np.tan(getattr(intr, axis))
        assert abs(start.cod_px[centre] - intr.cod_px[centre]) == pytest.approx(abs(shift))
        assert start.cod_px[1 - centre] == intr.cod_px[1 - centre]
    flipped = [s.cod_px[0] - intr.cod_px[0] for s in starts if s.sigma == -intr.sigma]
    assert sorted(np.sign(flipped)) == [-1, 1]  # both ways
