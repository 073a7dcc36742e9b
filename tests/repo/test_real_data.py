"""Real data shipped in the repository: Zhang's 1998 points (package data, tiltcal/data/README.md)
and OpenCV's left-camera sample images (tests/data/opencv_left/README.md), against OpenCV's fits."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from tiltcal.formats.datasets import ZHANG_OPENCV_NO_SKEW, load_zhang_msr
from tiltcal.model.camera import to_opencv
from tiltcal.solve.pipeline import calibrate

# one worker runs this module (pytest -n 2 --dist loadgroup): its module fixtures are made once, not per worker
pytestmark = pytest.mark.xdist_group("real_data")

OPENCV_LEFT = Path(__file__).resolve().parents[1] / "data" / "opencv_left"


@pytest.fixture(scope="module")
def zhang():
    return load_zhang_msr()


def test_zhang_rac_matches_opencv_no_skew_fit(zhang):
    """Same model as OpenCV's k1, k2 fit but fx = fy: agreement well inside one reported sigma."""
    robust = calibrate(zhang.points_w, zhang.pixels, zhang.view, (1.0, 1.0), (640, 480), method="rac", model="k2")
    assert len(robust.outliers) <= 1  # at most one corner of Zhang's lies beyond 5 robust sigmas of its view
    cal = calibrate(
        zhang.points_w, zhang.pixels, zhang.view, (1.0, 1.0), (640, 480), "rac", outlier_rejection=False, model="k2"
    )
    assert cal.init == "zhang-homography"
    assert np.all(np.abs(robust.errors(cal.intrinsics)) <= 0.5 * cal.intrinsic_sigma)
    k, d = to_opencv(cal.intrinsics)
    ref = ZHANG_OPENCV_NO_SKEW
    sig = cal.intrinsic_sigma
    assert abs(k[0, 0] - 0.5 * (ref["fx"] + ref["fy"])) < 0.5 * sig[0]
    assert abs(k[0, 2] - ref["cx"]) < 0.1 * sig[1] + 0.01
    assert abs(k[1, 2] - ref["cy"]) < 0.1 * sig[2] + 0.01
    assert abs(d[0] - ref["k1"]) < 1e-3 and abs(d[1] - ref["k2"]) < 2e-3
    assert abs(cal.rms_px - ref["rms"]) < 1e-3


def test_zhang_grac_agrees_with_opencv_tilted_model(zhang):
    """gRAC on a frontal camera: the tilt it finds is OpenCV's own tilted-model fit (0.29 deg).

    The tilt is 6 sigma from 0 on these points: it absorbs the lens' decentering distortion, which
    OpenCV measures as p1 = 0.00105 +- 0.00017 with tangential terms free (see docs/experiments.md).
    """
    cal = calibrate(
        zhang.points_w, zhang.pixels, zhang.view, (1.0, 1.0), (640, 480), outlier_rejection=False, model="k2+tilt"
    )
    obj = [zhang.points_w[zhang.view == v].astype(np.float32) for v in range(5)]
    img = [zhang.pixels[zhang.view == v].astype(np.float32) for v in range(5)]
    flags = (
        cv2.CALIB_TILTED_MODEL
        | cv2.CALIB_ZERO_TANGENT_DIST
        | cv2.CALIB_FIX_K3
        | cv2.CALIB_FIX_S1_S2_S3_S4
        | cv2.CALIB_FIX_ASPECT_RATIO
        | cv2.CALIB_FIX_K4
        | cv2.CALIB_FIX_K5
        | cv2.CALIB_FIX_K6
    )
    k0 = np.array([[830.0, 0, 320], [0, 830.0, 240], [0, 0, 1]])
    rms, k_cv, d_cv, *_ = cv2.calibrateCamera(obj, img, (640, 480), k0, np.zeros(14), flags=flags)
    sig = cal.intrinsic_sigma
    assert abs(np.degrees(cal.intrinsics.rho) - np.degrees(-d_cv.ravel()[12])) < 0.2 * np.degrees(sig[5])
    assert abs(np.degrees(cal.intrinsics.sigma) - np.degrees(-d_cv.ravel()[13])) < 0.2 * np.degrees(sig[6])
    assert abs(cal.intrinsics.focal_length_mm - k_cv[1, 1]) < 0.2 * sig[0]
    assert abs(cal.rms_px - rms) < 1e-3
    assert cal.rms_px < 0.337  # the tilt explains part of what the frontal model leaves


LEFT_REF = {"f": 535.9157, "cx": 342.2832, "cy": 235.5708}  # tests/data/opencv_left/reference/left_intrinsics.yml
BOUGUET = {"f": 533.075, "cx": 341.59, "cy": 234.26}  # tests/data/opencv_left/README.md, fc and cc


@pytest.fixture(scope="module")
def left_points(tmp_path_factory):
    from tiltcal.cli.main import main
    from tiltcal.formats.points_csv import read_points_csv

    out = tmp_path_factory.mktemp("left") / "left.csv"
    images = sorted(str(p) for p in (OPENCV_LEFT / "images").glob("*.jpg"))
    assert len(images) == 13
    assert main(["detect", *images, "--board", "9x6", "--square-mm", "30", "-o", str(out)]) == 0
    return read_points_csv(out)


def _opencv_fit(pts, flags, n_coeffs):
    obj = [pts.points_w[pts.view == v].astype(np.float32) for v in range(len(pts.view_ids))]
    img = [pts.pixels[pts.view == v].astype(np.float32) for v in range(len(pts.view_ids))]
    k0 = np.array([[530.0, 0, 319.5], [0, 530.0, 239.5], [0, 0, 1]])
    return cv2.calibrateCamera(
        obj,
        img,
        (640, 480),
        k0,
        np.zeros(n_coeffs),
        flags=flags | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_USE_INTRINSIC_GUESS,
    )


def test_opencv_left_images_rac_equals_opencv_on_the_same_corners(left_points):
    assert len(left_points.view_ids) >= 12  # the sector detector misses left05 (README)
    cal = calibrate(
        left_points.points_w,
        left_points.pixels,
        left_points.view,
        (1.0, 1.0),
        (640, 480),
        "rac",
        outlier_rejection=False,
        model="k2",
        target_warp=False,
    )  # the same points, model and flat board as OpenCV's fit (the board bows: judged with a tilt free, it is fitted)
    rms, k, d, *_ = _opencv_fit(left_points, cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3, 5)
    sig = cal.intrinsic_sigma
    kc, dc = to_opencv(cal.intrinsics)
    assert abs(kc[0, 0] - k[0, 0]) < 0.05 * sig[0]
    assert abs(kc[0, 2] - k[0, 2]) < 0.05 * sig[1] and abs(kc[1, 2] - k[1, 2]) < 0.05 * sig[2]
    assert np.allclose(dc[:2], d.ravel()[:2], atol=1e-4)


def test_opencv_left_images_against_the_published_calibrations(left_points):
    """Tolerances: the published results used other corners (OpenCV's sample: classic detector) and
    other models (k3, p1, p2; Bouguet: 14 views). Between themselves they differ by 2.8 px in f and
    1.3 px in cy, 5 and 2 of our sigmas, so the check is: within the spread of the references plus
    3 sigma of ours, f inside [533.1 - 3s, 535.9 + 3s] and the centre within 3 px."""
    cal = calibrate(left_points.points_w, left_points.pixels, left_points.view, (1.0, 1.0), (640, 480), "rac")
    k, _ = to_opencv(cal.intrinsics)
    s = cal.intrinsic_sigma
    assert BOUGUET["f"] - 3 * s[0] - 1.0 < k[0, 0] < LEFT_REF["f"] + 3 * s[0]
    for ref in (LEFT_REF, BOUGUET):
        assert abs(k[0, 2] - ref["cx"]) < 3.0 and abs(k[1, 2] - ref["cy"]) < 3.0 + 3 * s[2]
    assert cal.rms_px < 0.3


def test_opencv_left_grac_tilt_is_opencvs_tilted_fit(left_points):
    cal = calibrate(
        left_points.points_w, left_points.pixels, left_points.view, (1.0, 1.0), (640, 480), outlier_rejection=False,
        model="k2+tilt", target_warp=False,  # OpenCV holds the board flat
    )
    flags = (
        cv2.CALIB_TILTED_MODEL
        | cv2.CALIB_ZERO_TANGENT_DIST
        | cv2.CALIB_FIX_K3
        | cv2.CALIB_FIX_S1_S2_S3_S4
        | cv2.CALIB_FIX_K4
        | cv2.CALIB_FIX_K5
        | cv2.CALIB_FIX_K6
    )
    rms, k, d, *_ = _opencv_fit(left_points, flags, 14)
    sig = np.degrees(cal.intrinsic_sigma)
    assert abs(np.degrees(cal.intrinsics.rho + d.ravel()[12])) < 0.2 * sig[5]
    assert abs(np.degrees(cal.intrinsics.sigma + d.ravel()[13])) < 0.2 * sig[6]
    assert abs(cal.rms_px - rms) < 1e-3


@pytest.mark.parametrize("method", ["grac", "rac"])
def test_no_clean_corner_is_an_outlier_and_every_planted_one_is(zhang, left_points, method):
    """docs/model.md section 8: decided against the chosen model, a point moved with its neighbours kept."""
    # left: none (OpenCV's own corners had 2 lone border ones at 12 sigma, which the saddle fit corrects)
    for pts, clean_rejected in ((zhang, 0), (left_points, 0)):
        cal = calibrate(pts.points_w, pts.pixels, pts.view, (1.0, 1.0), (640, 480), method)
        assert len(cal.outliers) == clean_rejected, cal.outliers
        rng = np.random.default_rng(3)
        planted = rng.choice(len(pts.pixels), 20, replace=False)
        angle = rng.uniform(0, 2 * np.pi, 20)
        pix = pts.pixels.copy()
        pix[planted] += rng.uniform(5.0, 40.0, (20, 1)) * np.column_stack([np.cos(angle), np.sin(angle)])
        inside = np.all((pix >= 0) & (pix <= [639, 479]), axis=1)
        bad = calibrate(pts.points_w[inside], pix[inside], pts.view[inside], (1.0, 1.0), (640, 480), method)
        expected = np.flatnonzero(np.isin(np.flatnonzero(inside), planted))
        assert set(expected.tolist()) <= set(bad.outliers.tolist())
        assert len(bad.outliers) == len(expected) + clean_rejected


def test_auto_on_opencvs_samples_predicts_held_out_views_as_well_as_any_candidate(left_points):
    cal = calibrate(left_points.points_w, left_points.pixels, left_points.view, (1.0, 1.0), (640, 480))
    assert cal.tilt_evidence.verdict in ("tilt", "decentering", "both", "indistinguishable")
    assert all(t.held_out_gain is not None for t in cal.tilt_evidence.tests)
    cv = {c.model.name: c.cv_rms_px for c in cal.model_selection.candidates if c.determined}
    assert cv[cal.model.name] <= 1.005 * min(cv.values()), cv


def test_opencvs_printed_board_is_bowed_and_the_warp_is_fitted(left_points):
    """The board of OpenCV's samples is not flat (chi-square far beyond 18.4): the warp is fitted and said."""
    args = (left_points.points_w, left_points.pixels, left_points.view, (1.0, 1.0), (640, 480))
    bowed, flat = calibrate(*args, model="k2+tilt"), calibrate(*args, model="k2+tilt", target_warp=False)
    warp = bowed.target_warp
    assert warp.estimated and warp.chi2 > 18.42 and bowed.rms_px < 0.97 * flat.rms_px
    assert "target-warp" in [w["code"] for w in bowed.warnings] and flat.target_warp.held_flat
