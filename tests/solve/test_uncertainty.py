"""The projection uncertainty (frame-aligned, mrcal's) and sigmas that hold for views of one pose."""

from dataclasses import replace

import numpy as np
import pytest

from tiltcal.report.projection_diff import projection_diff
from tiltcal.sim.simulate import Dataset, paper_camera, planar_dataset
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.uncertainty import aligned_errors, grid_pixels, projection_covariance

pytestmark = pytest.mark.xdist_group("uncertainty")
CAM = paper_camera()
PIXELS = np.array([[320.0, 240.0], [100.0, 80.0], [560.0, 420.0], [500.0, 120.0]])


@pytest.fixture(scope="module")
def repeated():
    """40 captures of one camera, each calibrated with the paper's model: estimates, true poses, predictions."""
    out = []
    for seed in range(40):
        d = planar_dataset(CAM, n_views=10, noise_px=0.2, seed=700 + seed)
        cal = calibrate(d.points_w, d.pixels, d.view, CAM.pixel_size_mm, d.image_size, model="k2+tilt",
                        tilt_evidence=False)
        out.append((d, cal))
    return out


def test_the_aligned_map_predicts_the_actual_error_of_repeated_calibrations(repeated):
    """Over 40 captures: the error of each estimate against the truth (through the targets' frames, after the
    aligning rotation) has the spread the frame-aligned covariance predicts, within 25 %."""
    _, _, grid = grid_pixels((640, 480), (9, 7))
    errors, predicted = [], []
    for d, cal in repeated:
        fit = np.ones(len(grid), bool)
        errors.append(aligned_errors(cal.intrinsics, cal.poses, d.intrinsics, d.poses, grid, fit=fit))
        predicted.append(projection_covariance(cal.intrinsics, cal.poses, grid, cal.fit_camera_covariance, fit=fit))
    errors, predicted = np.array(errors), np.array(predicted)
    mahalanobis = np.einsum("spi,spij,spj->sp", errors, np.linalg.inv(predicted), errors)
    assert 0.75 < np.sqrt(np.mean(mahalanobis) / 2) < 1.25  # 1 when the covariance is the errors'
    trace_ratio = np.sqrt(np.mean(np.trace(predicted, axis1=2, axis2=3)) / np.mean(np.sum(errors**2, axis=2)))
    assert 0.75 < trace_ratio < 1.25, trace_ratio


def test_the_map_holds_its_definition_and_is_far_below_the_camera_frame_one(repeated):
    d, cal = repeated[0]
    aligned, fixed = cal.projection_uncertainty(), cal.projection_uncertainty_camera_frame()
    assert aligned["definition"] == "frame-aligned" and fixed["definition"] == "camera-frame"
    assert aligned["distance_mm"] is None and aligned["median_px"] > 0
    assert aligned["at_centre_px"] < 0.2 * fixed["at_centre_px"]  # the frame's unobserved turn taken out
    near = cal.projection_uncertainty(distance_mm=300.0)  # the poses' translations now count (parallax)
    assert near["distance_mm"] == 300.0 and near["at_centre_px"] > 0


def test_aligned_errors_of_directions_are_the_projection_diff(repeated):
    """An independent reference: mrcal-style projection diff with a fitted rotation (tiltcal.report)."""
    d, cal = repeated[1]
    ours = aligned_errors(cal.intrinsics, cal.poses, d.intrinsics, d.poses, PIXELS)
    diff = projection_diff(cal.intrinsics, d.intrinsics, PIXELS, fit_rotation=True)
    np.testing.assert_allclose(np.hypot(*ours.T), diff.difference_px, rtol=0.05, atol=2e-4)


def _video(intr, poses=8, frames=6, seed=3) -> Dataset:
    """``poses`` placements of a board, each seen in ``frames`` stills that share one detector error."""
    d = planar_dataset(intr, n_views=poses, noise_px=0.1, seed=seed)
    rng = np.random.default_rng(seed)
    pw, pix, view = [], [], []
    for v in range(poses):
        rows = d.view == v
        for f in range(frames):
            pw.append(d.points_w[rows])
            pix.append(d.pixels[rows] + rng.normal(0.0, 0.005, (int(rows.sum()), 2)))
            view.append(np.full(int(rows.sum()), v * frames + f))
    poses_all = tuple(p for p in d.poses for _ in range(frames))
    return Dataset(np.vstack(pw), np.vstack(pix), np.concatenate(view), intr, poses_all, d.image_size)


def test_video_stills_of_one_pose_count_as_one_view():
    frontal = replace(CAM, sigma=0.0)
    video = _video(frontal)
    cal = calibrate(video.points_w, video.pixels, video.view, CAM.pixel_size_mm, video.image_size, model="k2+tilt")
    assert cal.view_noise.n_groups == 8 and list(cal.view_noise.groups[:7]) == [0] * 6 + [1]
    assert [w["code"] for w in cal.warnings].count("same-pose") == 1
    assert "48 views hold 8 distinct poses" in next(w["message"] for w in cal.warnings if w["code"] == "same-pose")
    # the sigmas of the 48 stills are those of the 8 poses, not sqrt(6) times smaller
    eight = planar_dataset(frontal, n_views=8, noise_px=0.1, seed=3)
    once = calibrate(eight.points_w, eight.pixels, eight.view, CAM.pixel_size_mm, eight.image_size, model="k2+tilt")
    ratio = cal.intrinsic_sigma / once.intrinsic_sigma
    assert np.all(ratio > 0.6) and np.all(cal.refinement.intrinsic_sigma / once.intrinsic_sigma < 0.5), ratio
    assert cal.tilt_evidence.verdict in ("neither", "indistinguishable")  # no tilt claimed for a frontal sensor


def test_distinct_placements_are_never_grouped(repeated):
    _, cal = repeated[2]
    assert cal.view_noise.n_groups == len(cal.poses) and not any(w["code"] == "same-pose" for w in cal.warnings)


def test_the_profile_is_one_for_a_quadratic_cost_and_wider_for_a_flat_one():
    from tiltcal.solve.profile import STEPS, _mean_square

    grid = np.concatenate([[0.0], STEPS, -np.asarray(STEPS)])
    quadratic = _mean_square(grid, grid**2)
    assert _mean_square(grid, grid**2 / 4) / quadratic > 3  # twice as wide: about 4 times the variance
    assert _mean_square(grid, np.where(np.abs(grid) == 4, 0.5, grid**2)) / quadratic > 4  # a second basin at 4 sigma


def test_a_lens_with_tilt_and_decentering_gets_its_profile_in_the_sigmas():
    d = planar_dataset(replace(CAM, p1=3e-3 / CAM.focal_length_mm, p2=-2e-3 / CAM.focal_length_mm), 12, 0.1, seed=4)
    cal = calibrate(d.points_w, d.pixels, d.view, CAM.pixel_size_mm, d.image_size, model="k2+tangential+tilt",
                    tilt_evidence=False)
    assert cal.profile is not None and set(cal.profile.factor) == {"rho", "sigma"}
    assert all(f >= 1.0 for f in cal.profile.factor.values())
    own = cal.view_noise.widen(cal.refinement.intrinsic_covariance)
    assert np.all(np.diag(cal.intrinsic_covariance) >= np.diag(own) * (1 - 1e-12))
    from tiltcal.formats.calibration_file import CalibrationFile

    doc = CalibrationFile.from_calibration(cal).to_dict()
    assert set(doc["profile"]["variance_factor"]) == {"rho", "sigma"}
    plain = calibrate(d.points_w, d.pixels, d.view, CAM.pixel_size_mm, d.image_size, model="k2+tilt",
                      tilt_evidence=False)
    assert plain.profile is None  # no valley without decentering in the model


def test_few_poses_copied_keep_their_warning_and_one_planar_pose_is_refused():
    from tiltcal.solve.pipeline import CalibrationError

    video = _video(CAM, poses=3, frames=3)
    cal = calibrate(video.points_w, video.pixels, video.view, CAM.pixel_size_mm, video.image_size, model="k2+tilt")
    assert cal.view_noise.n_groups == 3 and any(w["code"] == "same-pose" for w in cal.warnings)
    assert cal.view_noise.shared == pytest.approx(3.0, rel=0.05)  # the stills share their errors: 3 per pose
    one = _video(CAM, poses=1, frames=5)
    with pytest.raises(CalibrationError, match="5 planar views of a single pose"):
        calibrate(one.points_w, one.pixels, one.view, CAM.pixel_size_mm, one.image_size)
