"""Per-view noise and the cluster-robust widening of the sigmas (tiltcal.solve.view_noise, docs/model.md section 9)."""

import json

import numpy as np
import pytest

from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.model.covariance import CameraCovariance
from tiltcal.model.rotations import left_jacobian, matrix_to_rodrigues, rodrigues
from tiltcal.sim.simulate import paper_camera, planar_dataset
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.view_noise import HETEROGENEITY_P, bartlett_p, inflation, view_variances

CAM = paper_camera()


def smooth_view_errors(data, amplitude_px, rng):
    """Each view's pixels moved by its own random quadratic field of the target coordinates (correlated errors)."""
    pix = data.pixels.copy()
    for v in np.unique(data.view):
        m = data.view == v
        x, y = (data.points_w[m, :2] / 100.0).T
        c = rng.normal(0.0, amplitude_px, (2, 3))
        pix[m] += np.column_stack([c[k, 0] * x**2 + c[k, 1] * x * y + c[k, 2] * y**2 for k in range(2)])
    return pix


def z_scores(n_captures, amplitude_px, seed0=0):
    """Error / reported sigma and error / the refinement's own sigma, (n, C) each, over simulated captures."""
    z, z_plain, ratios = [], [], []
    for seed in range(seed0, seed0 + n_captures):
        data = planar_dataset(CAM, n_views=12, noise_px=0.1, seed=seed)
        pix = smooth_view_errors(data, amplitude_px, np.random.default_rng(1000 + seed))
        cal = calibrate(data.points_w, pix, data.view, CAM.pixel_size_mm, data.image_size, model="k2+tilt",
                        tilt_evidence=False)
        err = cal.errors(CAM)
        z.append(err / cal.intrinsic_sigma)
        z_plain.append(err / cal.refinement.intrinsic_sigma)
        ratios.append(cal.view_noise.cluster_ratio)
    return np.array(z), np.array(z_plain), np.array(ratios)


def rms(z):
    return np.sqrt(np.mean(z**2, axis=0))


def test_cluster_ratio_is_one_in_expectation_with_independent_noise():
    z, z_plain, ratios = z_scores(12, 0.0)
    assert 0.75 < np.mean(ratios) < 1.3  # the expectation's leverage correction: without it about 0.5
    # the widening costs little where it is not needed
    assert np.all(rms(z) > 0.6 * rms(z_plain))


def test_correlated_view_errors_widen_the_sigmas_until_they_hold():
    z, z_plain, ratios = z_scores(16, 0.05, seed0=100)
    assert np.median(ratios[:, 0]) > 2.0  # the focal length's scatter, not seen by s^2 S^-1
    assert rms(z_plain).max() > 1.4  # the model's own sigmas are too small
    assert rms(z).max() < 1.35  # the widened ones hold (16 captures: 1.35 is 2 standard errors above 1)


def test_bartlett_tells_equal_from_unequal_noise():
    rng = np.random.default_rng(3)
    dof = np.full(10, 100.0)
    same = np.array([np.mean(rng.normal(0, 0.1, 100) ** 2) for _ in range(10)])
    assert bartlett_p(same, dof) > 1e-3
    differ = same * np.r_[np.ones(5), 4 * np.ones(5)]
    assert bartlett_p(differ, dof) < HETEROGENEITY_P


def test_view_variances_count_the_pose_and_the_shared_parameters():
    rng = np.random.default_rng(0)
    view = np.repeat(np.arange(4), 50)
    r = rng.normal(0, [0.1, 0.1], (200, 2)) * np.repeat([1, 1, 2, 2], 50)[:, None]
    var, dof = view_variances(r, view, 4, 7 + 24)
    assert np.allclose(dof, 100 - 6 - 7 / 4)
    assert var[2] > 2.5 * var[0]


def test_inflation_needs_five_views_and_never_narrows():
    ratios = np.array([0.5, 1.0, 3.0, np.nan])
    assert np.array_equal(inflation(ratios, 4), np.ones(4))
    # 3.0 is beyond chance with 11 degrees of freedom: Student's correction 11 / 9 on top
    assert np.allclose(inflation(ratios, 12), [1.0, 1.0, 3.0 * 11 / 9, 1.0])
    assert np.allclose(inflation(np.array([1.5]), 12), [1.5])  # within chance: the larger variance


def test_the_noise_model_is_in_the_calibration_file(tmp_path):
    data = planar_dataset(CAM, n_views=6, noise_px=0.1, seed=5)
    cal = calibrate(data.points_w, data.pixels, data.view, CAM.pixel_size_mm, data.image_size, model="k2+tilt",
                    tilt_evidence=False)
    doc = CalibrationFile.from_calibration(cal).to_dict()
    noise = json.loads(json.dumps(doc))["view_noise"]
    assert len(noise["view_sigma_px"]) == len(doc["views"])
    assert noise["view_sigma_px"] == pytest.approx([0.1] * 6, rel=0.35)
    assert set(noise["inflation"]) == set(cal.model.parameter_names)
    assert CalibrationFile.from_dict(doc).view_noise == noise
    # the reported sigma is the widened one
    sigma = dict(zip(cal.model.parameter_names, cal.intrinsic_sigma))
    plain = dict(zip(cal.model.parameter_names, cal.refinement.intrinsic_sigma))
    for name, factor in noise["inflation"].items():
        assert sigma[name] == pytest.approx(plain[name] * np.sqrt(factor), rel=1e-9)


def test_few_views_with_correlated_errors_are_widened_refused_or_warned():
    from tiltcal.base.errors import CalibrationError
    from tiltcal.solve.view_noise import ViewNoise

    # 3 views, smooth errors per view of 3 times the noise: the check sees them, the views cannot size them
    told = 0  # refused, or warned of
    for seed in range(6):
        data = planar_dataset(CAM, n_views=3, noise_px=0.1, seed=seed)
        pix = smooth_view_errors(data, 0.3, np.random.default_rng(500 + seed))
        try:
            cal = calibrate(data.points_w, pix, data.view, CAM.pixel_size_mm, data.image_size, model="k2+tilt",
                            tilt_evidence=False)
        except CalibrationError as exc:
            told += "correlated within views" in str(exc) or "systematic" in str(exc)
        else:
            told += any(w["code"] in ("correlated-errors", "systematic-residuals") for w in cal.warnings)
    assert told == 6
    # 4 views: a significant ratio is applied with Student's correction nu / (nu - 2) = 3
    assert inflation(np.array([20.0, 1.5]), 4).tolist() == [60.0, 1.0]
    # below 5 views, a ratio beyond chance at 5 % but not applied is warned of, not silently kept
    noise = ViewNoise(np.full(4, 0.1), 0.5, np.array([4.0, 1.0]), inflation(np.array([4.0, 1.0]), 4))
    (warning,) = noise.warnings(("u0", "v0"))
    assert warning["code"] == "correlated-errors" and "u0" in warning["message"] and warning["parameters"] == []
    assert not ViewNoise(np.full(12, 0.1), 0.5, np.array([4.0]), np.array([4.0])).warnings(("u0",))


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 7, 50, 51, 999, 2000])
def test_the_chi_square_tail_is_scipys(dof):
    from scipy.special import chdtrc, chdtri

    from tiltcal.solve.view_noise import SAME_POSE_CHI2, chi2_tail

    x = np.concatenate([[0.0, 1e-12, 0.3], np.linspace(0.5, 6.0 * dof + 60.0, 300)])
    want = chdtrc(dof, x)
    got = chi2_tail(dof, x)
    big = want > 1e-290
    assert np.allclose(got[big], want[big], rtol=1e-10, atol=0)
    assert np.all(got[~big] < 1e-280)
    assert chi2_tail(dof, 5.0).shape == () and chi2_tail(dof, np.inf) == 0.0
    assert SAME_POSE_CHI2 == pytest.approx(chdtri(6, 1e-6), rel=1e-12)
    with pytest.raises(ValueError, match="dof"):
        chi2_tail(2.5, x)


def _orientation_z(cal, truth_poses, pose_cov):
    """(V, 3): each view's orientation error (true frame to estimate, rad) over its sigma from ``pose_cov``."""
    est = np.array([p.rvec for p in cal.poses])
    err = matrix_to_rodrigues(rodrigues(est) @ rodrigues(np.array([p.rvec for p in truth_poses])).transpose(0, 2, 1))
    jl = left_jacobian(est)
    sigma = np.sqrt(np.diagonal(jl @ pose_cov[:, :3, :3] @ jl.transpose(0, 2, 1), axis1=1, axis2=2))
    return err.reshape(-1, 3) / sigma


@pytest.mark.parametrize("amplitude_px", [0.0, 0.05], ids=["white", "smooth field"])
def test_each_pose_is_widened_by_the_field_its_image_shares(amplitude_px):
    """Errors smooth over each image (a field of the target's coordinates, not the image polynomials the model
    assumes) move each pose as a whole: its sigma about the optic axis was 3-6 times too small; white noise is
    left as it was."""
    with_field, without = [], []
    for seed in range(8):
        data = planar_dataset(CAM, n_views=12, noise_px=0.1, seed=seed)
        pix = smooth_view_errors(data, amplitude_px, np.random.default_rng(2000 + seed))
        cal = calibrate(data.points_w, pix, data.view, CAM.pixel_size_mm, data.image_size, model="k2+tilt",
                        tilt_evidence=False)
        field = cal.view_noise.field
        plain = CameraCovariance.from_parameter_covariance(cal.model.parameter_names,
                                                           cal.refinement.parameter_covariance,
                                                           cal.intrinsic_covariance, cal.bias)
        with_field.append(_orientation_z(cal, data.poses, cal.camera_covariance.pose))
        without.append(_orientation_z(cal, data.poses, plain.pose))
        if amplitude_px == 0:
            assert field.field_px == 0 and not field.pose_extra.any() and field.p_value > 1e-3
            assert field.noise_px == pytest.approx(0.1, rel=0.15)
        else:
            assert field.field_px > 0.02 and field.p_value < 1e-3
    z, z0 = rms(np.vstack(with_field)), rms(np.vstack(without))
    if amplitude_px == 0:
        np.testing.assert_array_equal(z, z0)
        assert z.max() < 1.35
    else:
        assert z0.max() > 2.5  # the least-squares poses' sigmas, too small
        assert 0.7 < z.min() and z.max() < 1.35
    assert json.loads(json.dumps(cal.view_noise.record(cal.model.parameter_names)))["smooth_field"]["field_px"] >= 0


def test_sign_flip_p_finds_a_common_pattern_and_not_patterns_that_differ():
    """Fisher's randomisation test: the least p (2^(1-G)) for a pattern every group shares, about uniform for
    patterns drawn independently for each group however they correlate over the cells; exact enumeration up to
    12 groups, drawn sign patterns beyond."""
    from tiltcal.solve.acceptance import sign_flip_p

    rng = np.random.default_rng(0)
    cell = np.repeat(np.arange(16), 5)  # 16 cells of 5 points
    for n_groups in (8, 20):
        group = np.repeat(np.arange(n_groups), len(cell))
        cells = np.tile(cell, n_groups)
        shared = rng.normal(size=(16, 2))[cell]
        common = np.tile(shared, (n_groups, 1)) + rng.normal(0, 0.3, (len(group), 2))
        least = 2.0 ** (1 - n_groups) if n_groups <= 12 else 1 / 4096
        assert sign_flip_p(common, cells, group) == pytest.approx(least)
        ps = []
        for _ in range(300 if n_groups == 8 else 60):
            # each group its own smooth pattern: one draw for all its cells (strongly correlated over the image)
            fields = rng.normal(size=(n_groups, 1, 2)) * np.linspace(-1, 1, 16)[None, :, None] + rng.normal(
                size=(n_groups, 1, 2))
            values = fields[:, cell].reshape(-1, 2) + rng.normal(0, 0.3, (len(group), 2))
            ps.append(sign_flip_p(values, cells, group))
        ps = np.array(ps)
        assert 0.01 < np.mean(ps < 0.1) < 0.22 and 0.35 < np.mean(ps < 0.5) < 0.65


def test_errors_correlated_within_images_are_calibrated_a_common_misfit_refused():
    """8 2.5-D views with smooth errors of 3 times the noise in each image: the residuals are systematic far beyond
    the gate's 15 (every such capture was refused before), but their pattern differs between the images, and the
    widened sigmas cover the truth (auto: the evidence cannot tell the tilt from decentering, and keeps both).
    What is common to every image is still refused: a named model that misses the lens (k2 on a tilted one;
    k2+prism with white noise too), or lacks what the evidence keeps (k2+tilt), a stretched print held as
    declared; and so are the same errors on too few views for the test."""
    from tiltcal.base.errors import CalibrationError
    from tiltcal.sim.simulate import multiview_dataset
    from tiltcal.solve.acceptance import MAX_SYSTEMATIC_Z

    cam = paper_camera()
    data = multiview_dataset(cam, 8, 0.1, seed=4, corners=13)
    pix = smooth_view_errors(data, 0.3, np.random.default_rng(7))
    args = (cam.pixel_size_mm, data.image_size)
    cal = calibrate(data.points_w, pix, data.view, *args)
    assert cal.tilt_evidence.verdict == "indistinguishable" and cal.model.has("tangential")
    (w,) = [w for w in cal.warnings if w["code"] == "systematic-residuals"]
    assert float(w["message"].split("(")[1].split()[0]) > MAX_SYSTEMATIC_Z
    assert "differs from image to image" in w["message"]
    assert np.all(np.abs(cal.errors(cam) / cal.intrinsic_sigma) < 4)
    assert np.max(np.abs(cal.errors(cam) / cal.refinement.intrinsic_sigma)) > 4  # unwidened, they would not cover
    systematic = "systematic, not noise"
    with pytest.raises(CalibrationError, match=r"keeps decentering, which k2\+tilt lacks"):
        calibrate(data.points_w, pix, data.view, *args, model="k2+tilt")
    for model, pixels in (("k2", pix), ("k2+prism", pix), ("k2+prism", data.pixels)):
        with pytest.raises(CalibrationError, match=systematic):
            calibrate(data.points_w, pixels, data.view, *args, model=model)
    with pytest.raises(CalibrationError, match="k3 fixes the sensor tilt at 0"):  # a frontal model asked by name
        calibrate(data.points_w, pix, data.view, *args, model="k3")
    wrong_pitch = (cam.pixel_size_mm[0] * 1.003, cam.pixel_size_mm[1])  # the fit takes it up: no common pattern
    with pytest.raises(CalibrationError, match="not taken for errors correlated within images: the data (say|lean)"):
        calibrate(data.points_w, pix, data.view, wrong_pitch, data.image_size, model="k2+tilt")
    stretched = data.points_w * [1 / 1.003, 1.0, 1.0]  # the print 0.3 % wider than declared
    with pytest.raises(CalibrationError, match=systematic):
        calibrate(stretched, pix, data.view, *args, model="k2+tilt", target_warp=False)
    with pytest.raises(CalibrationError, match="points estimated .--refine-target., whose fit computes no tilt"):
        calibrate(data.points_w, pix, data.view, *args, refine_target=True)  # not "--no-tilt-evidence"
    few = data.view < 7  # 7 poses: the sign-flip test cannot reach its level
    with pytest.raises(CalibrationError, match=f"{systematic}|correlated within views|lacks"):
        calibrate(data.points_w[few], pix[few], data.view[few], *args, model="k2+tilt")


def test_sign_flip_p_without_a_cell_two_groups_share_cannot_spare_anything():
    """Views too sparse for a cell of 3 points, or each in its own cells: nothing shows their patterns differ."""
    from tiltcal.solve.acceptance import sign_flip_p

    rng = np.random.default_rng(1)
    values = rng.normal(size=(16, 2))
    assert sign_flip_p(values, np.arange(16) % 8, np.arange(16) // 2) == 0.0  # 2 points a cell and group
    values = rng.normal(size=(24, 2))
    assert sign_flip_p(values, np.arange(24) // 3, np.arange(24) // 3) == 0.0  # each group its own cell


def test_auto_holds_the_tilt_free_when_errors_correlated_within_images_could_hide_it():
    """The paper's tilted camera, 11 views at 3 times the noise with smooth fields of 3 times that per image: the
    tilt's robust tests have no power, and auto's frontal choice came back with u0 26 sigma off; with the tilt held
    free (its sigmas hold it) the centre is within its sigmas."""
    from tiltcal.sim.simulate import multiview_dataset

    cam = paper_camera()
    data = multiview_dataset(cam, 11, 0.3, seed=0, corners=13)
    pix = smooth_view_errors(data, 0.9, np.random.default_rng(50))
    cal = calibrate(data.points_w, pix, data.view, cam.pixel_size_mm, data.image_size)
    assert cal.model.has("tilt") and cal.tilt_evidence.verdict == "neither"  # the data alone choose no tilt
    assert "auto holds the sensor tilt free" in " ".join(w["message"] for w in cal.warnings)
    names = cal.model.parameter_names
    z = cal.errors(cam) / cal.intrinsic_sigma
    assert all(abs(z[names.index(n)]) < 4 for n in ("lambda", "u0", "v0", "rho", "sigma"))


def test_the_tilt_evidences_sigma_is_widened_as_the_calibrations():
    """The verdict sentence of a model that is not the calibration's (asked by name) gives the evidence fit's tilt
    sigma: widened for correlated errors as the calibration's own (a tilt-only fit's read 4.88 +- 0.007 deg where
    the calibration said +- 0.11)."""
    from tiltcal.solve.tilt_evidence import _widened

    cam = paper_camera()
    data = planar_dataset(cam, n_views=12, noise_px=0.1, seed=3)
    pix = smooth_view_errors(data, 0.5, np.random.default_rng(3))
    cal = calibrate(data.points_w, pix, data.view, cam.pixel_size_mm, data.image_size, model="k2+tilt",
                    tilt_evidence=False, acceptance=False)  # the covariances alone
    ref = cal.refinement
    tilt = list(ref.model.tilt_idxs)
    widened = np.diag(_widened(ref, cal.view_noise.groups))[tilt]
    assert widened == pytest.approx(np.diag(cal.view_noise.widen(ref.intrinsic_covariance))[tilt], rel=1e-9)
    assert np.all(widened > 2 * np.diag(ref.intrinsic_covariance)[tilt])  # the errors' correlation counted
