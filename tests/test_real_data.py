"""Real data (shared/data): Zhang's 1998 points against OpenCV's published-style fit."""

import cv2
import numpy as np
import pytest

from tiltcal.camera import to_opencv
from tiltcal.datasets import ZHANG_OPENCV_NO_SKEW, load_zhang_msr, shared_data_dir
from tiltcal.pipeline import calibrate

DATA = shared_data_dir()
pytestmark = pytest.mark.skipif(DATA is None, reason="shared/data not found (set TILTCAL_DATA)")


@pytest.fixture(scope="module")
def zhang():
    return load_zhang_msr(DATA / "zhang_msr")


def test_zhang_rac_matches_opencv_no_skew_fit(zhang):
    """Same model as OpenCV's k1, k2 fit but fx = fy: agreement well inside one reported sigma."""
    cal = calibrate(zhang.points_w, zhang.pixels, zhang.view, (1.0, 1.0), (640, 480), method="rac")
    assert cal.init == "zhang-homography"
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
    cal = calibrate(zhang.points_w, zhang.pixels, zhang.view, (1.0, 1.0), (640, 480), method="grac")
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
