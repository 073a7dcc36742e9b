"""Outliers, uncertainty and identifiability (issue 5)."""

import json

import numpy as np
import pytest

from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.points_csv import write_points_csv
from tiltcal.model.camera import Intrinsics
from tiltcal.sim.simulate import multiview_dataset, paper_camera, paper_dataset, random_camera
from tiltcal.solve.identifiability import diagnose
from tiltcal.solve.pipeline import CalibrationError, calibrate
from tiltcal.solve.refine import cramer_rao_bound
from tiltcal.solve.robust import ransac_view


def _contaminate(pixels, fraction, seed):
    rng = np.random.default_rng(seed)
    pix = pixels.copy()
    idx = np.sort(rng.choice(len(pix), int(round(fraction * len(pix))), replace=False))
    ang = rng.uniform(0, 2 * np.pi, len(idx))
    pix[idx] += rng.uniform(5, 30, len(idx))[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    np.clip(pix, 0, [639, 479], out=pix)  # a pixel outside the image is an input error, not an outlier
    return pix, idx


@pytest.mark.parametrize("fraction", [0.03, 0.10, 0.20])
def test_outliers_are_found_and_the_truth_stays_within_3_sigma(fraction):
    truth = paper_camera()
    d = paper_dataset(noise_px=0.1, seed=7)
    pix, idx = _contaminate(d.pixels, fraction, seed=1)
    cal = calibrate(d.points_w, pix, d.view, truth.pixel_size_mm, d.image_size)
    assert set(cal.outliers) == set(idx)
    crlb = np.sqrt(np.diag(cramer_rao_bound(d.points_w, d.view, truth, d.poses, 0.1).intrinsic))
    assert np.all(np.abs(cal.intrinsics.vector() - truth.vector()) / crlb < 3.0)
    with pytest.raises(CalibrationError, match="times their robust noise estimate"):  # a plain fit is refused
        calibrate(d.points_w, pix, d.view, truth.pixel_size_mm, d.image_size, outlier_rejection=False)


def test_outliers_on_many_views_and_clean_data_loses_nothing():
    cam = random_camera(np.random.default_rng(3), max_tilt_deg=6)
    d = multiview_dataset(cam, n_views=5, noise_px=0.2, seed=3, corners=13)
    assert len(calibrate(d.points_w, d.pixels, d.view, cam.pixel_size_mm, d.image_size).outliers) == 0
    pix, idx = _contaminate(d.pixels, 0.05, seed=2)
    cal = calibrate(d.points_w, pix, d.view, cam.pixel_size_mm, d.image_size)
    assert set(cal.outliers) == set(idx)
    assert abs(cal.rms_px - 0.2 * np.sqrt(2)) < 0.03


def test_ransac_consensus_separates_gross_outliers():
    d = paper_dataset(noise_px=0.2, seed=2)
    pix, idx = _contaminate(d.pixels, 0.25, seed=4)
    inl = ransac_view(d.points_w, pix, d.intrinsics.cod_px, d.intrinsics.pixel_size_mm, threshold_px=2.0)
    bad = np.zeros(len(pix), bool)
    bad[idx] = True
    assert np.mean(inl[~bad]) > 0.99 and np.mean(inl[bad]) < 0.15  # a 5-30 px move along a radial line stays


def test_cli_lists_outliers_and_can_turn_them_off(tmp_path, capsys):
    d = paper_dataset(noise_px=0.1, seed=9)
    pix, idx = _contaminate(d.pixels, 0.02, seed=5)
    csv = tmp_path / "p.csv"
    write_points_csv(csv, ["cam"], d.view, d.points_w, pix)
    args = ["calibrate", str(csv), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "-o"]
    assert main([*args, str(tmp_path / "a.json")]) == 0
    assert f"outliers rejected: {len(idx)} of {len(pix)}" in capsys.readouterr().out
    doc = json.loads((tmp_path / "a.json").read_text())
    assert [o["row"] for o in doc["outliers"]] == idx.tolist() and doc["outliers"][0]["view"] == "cam"
    assert all(o["residual_px"] > 4 for o in doc["outliers"])
    # without rejection the outliers ruin the fit: the gate refuses it and writes nothing
    assert main([*args, str(tmp_path / "b.json"), "--no-outlier-rejection"]) == 2
    assert "robust noise estimate" in capsys.readouterr().err and not (tmp_path / "b.json").exists()


def test_three_sigma_is_reported():
    d = paper_dataset(noise_px=0.1, seed=1)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size)
    doc = CalibrationFile.from_calibration(cal).to_dict()
    assert doc["uncertainty_3sigma"]["focal_length_mm"] == pytest.approx(3 * doc["uncertainty"]["focal_length_mm"])


def test_no_distortion_makes_tilt_and_centre_unidentifiable():
    cam = Intrinsics(8.4, (320.0, 240.0), 0.0, 0.0, 0.0, np.radians(4.0), (0.01, 0.01))
    d = paper_dataset(noise_px=0.1, seed=1, intrinsics=cam)
    # the refinement wanders along the free directions: refused, with the diagnosis as the reason
    with pytest.raises(CalibrationError, match="did not converge.*no measurable radial distortion.*u0, v0, rho, sig"):
        calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, model="k2+tilt")
    # auto: the frontal camera, its principal point from perspective, the tilt said not identifiable
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size)
    assert not cal.model.has("tilt") and cal.tilt_evidence.verdict == "indistinguishable"
    assert cal.tilt_evidence.sentence.startswith("without measurable radial distortion")
    assert cal.tilt_evidence.record()["radial_distortion_z"] < 3.44
    assert "no-distortion" in [w["code"] for w in cal.warnings] and cal.rms_px < 0.15
    d = paper_dataset(noise_px=0.0, seed=1, intrinsics=cam)  # noise-free: an exact fit anywhere on the valley
    with pytest.raises(CalibrationError, match="do not determine .*u0, v0.*leave a combination of parameters free"):
        calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, model="k2+tilt")
    exact = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size)  # auto: a frontal exact fit
    assert not exact.model.has("tilt") and exact.rms_px < 1e-6
    # with the paper's distortion: no warning
    d = paper_dataset(noise_px=0.1, seed=1)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size)
    assert diagnose(cal, d.points_w) == []


def test_little_depth_and_single_planar_view():
    cam = paper_camera()
    d = multiview_dataset(cam, n_views=3, noise_px=0.1, seed=5, corners=13, depths_mm=(0.0, 2.0))
    cal = calibrate(d.points_w, d.pixels, d.view, cam.pixel_size_mm, d.image_size)
    (w,) = [w for w in diagnose(cal, d.points_w) if w["code"] == "little-depth"]  # one warning for the three
    assert w["message"].startswith("views 0, 1, 2: their depth ranges are ")
    one = multiview_dataset(cam, n_views=1, noise_px=0.1, seed=1, depths_mm=(0.0, 0.1))
    cal = calibrate(one.points_w, one.pixels, one.view, cam.pixel_size_mm, one.image_size)
    (w,) = [w for w in cal.warnings if w["code"] == "little-depth"]
    assert w["message"].startswith("view 0: its depth range is 0.")
    flat = d.points_w[:, 2] == 0
    one = flat & (d.view == 0)
    with pytest.raises(CalibrationError, match="a single planar view.*add views of the board.*; refused$"):
        calibrate(d.points_w[one], d.pixels[one], d.view[one], cam.pixel_size_mm, d.image_size)  # f trades with tz


def test_warnings_reach_the_json_and_stderr(tmp_path, capsys):
    d = multiview_dataset(paper_camera(), n_views=3, noise_px=0.1, seed=5, corners=13, depths_mm=(0.0, 2.0))
    csv = tmp_path / "p.csv"
    write_points_csv(csv, ["a", "b", "c"], d.view, d.points_w, d.pixels)
    out = tmp_path / "c.json"
    assert (
        main(["calibrate", str(csv), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "-o", str(out)]) == 0
    )
    assert "tiltcal: warning: views a, b, c: their depth ranges are" in capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert [w["code"] for w in doc["warnings"]] == ["little-depth"]


def test_projection_uncertainty_matches_monte_carlo():
    """The predicted spread of a fixed ray's pixel against the spread over repeated calibrations."""
    from tiltcal.model.camera import project_lens
    from tiltcal.solve.uncertainty import projection_at, projection_uncertainty

    truth = paper_camera()
    rays = np.array([[0.0, 0.0, 1.0], [0.25, 0.15, 1.0]])  # near the centre and off axis
    pixels = []
    for seed in range(40):
        d = paper_dataset(noise_px=0.3, seed=600 + seed)
        # the paper's model by name: the spread of its fit against its covariance
        cal = calibrate(d.points_w, d.pixels, d.view, truth.pixel_size_mm, d.image_size, model="k2+tilt",
                        tilt_evidence=False)
        pixels.append(project_lens(cal.intrinsics, rays))
    spread = np.array([np.sqrt(np.linalg.eigvalsh(np.cov(np.array(pixels)[:, k].T))[-1]) for k in range(2)])
    predicted = projection_at(cal.intrinsics, cal.refinement.intrinsic_covariance, project_lens(truth, rays))
    assert np.all(np.abs(spread / predicted - 1) < 0.3), (spread, predicted)
    pu = projection_uncertainty(cal.intrinsics, cal.refinement.intrinsic_covariance, d.image_size)
    assert pu["max_px"] >= pu["median_px"] > 0 and len(pu["sigma_px"]) == 13


def test_two_adjacent_corners_shifted_alike_in_every_view_are_outliers():
    """A pair that moved together is no pattern (a target defect): rejected, not absorbed by a rich model."""
    from tiltcal.sim.simulate import planar_dataset

    d = planar_dataset(paper_camera(), n_views=12, noise_px=0.1, seed=2)
    pair = (d.points_w[:, 1] == 0) & np.isin(d.points_w[:, 0], [75.0, 100.0])
    pix = d.pixels + pair[:, None] * np.array([0.7, -0.7])  # 10 sigma, the same in every view
    cal = calibrate(d.points_w, pix, d.view, (0.01, 0.01), d.image_size)
    found = np.isin(np.flatnonzero(pair), cal.outliers)
    assert found.mean() > 0.5  # the rest are within 5 sigma once the fit has them
    assert np.all(np.abs(cal.errors(d.intrinsics)) < 4 * cal.intrinsic_sigma)
