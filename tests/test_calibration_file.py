"""The calibration file (one owner), the self-describing Calibration, the parameter layout, the
reprojection problem and the exports: each checked against an independent reference."""

import json

import cv2
import numpy as np
import pytest

from tiltcal import Calibration, calibrate
from tiltcal.calibration_file import SCHEMA, CalibrationFile
from tiltcal.camera import project
from tiltcal.cli import main
from tiltcal.io import InputError, read_points_csv, write_points_csv
from tiltcal.parameters import COD, INTRINSIC_NAMES, TILT, intrinsic_index, intrinsic_mask, parameter_names
from tiltcal.refine import ReprojectionProblem
from tiltcal.report import format_table
from tiltcal.simulate import multiview_dataset, paper_camera, paper_dataset


@pytest.fixture(scope="module")
def labelled():
    """Three 2.5-D views with text labels, two planted outliers, calibrated."""
    d = multiview_dataset(paper_camera(), n_views=3, noise_px=0.1, seed=3, corners=11)
    pix = d.pixels.copy()
    pix[[5, 200]] += 25.0
    labels = np.array(["left", "mid", "right"])[d.view]
    cal = calibrate(d.points_w, pix, labels, (0.01, 0.01), d.image_size)
    return d, pix, labels, cal


def test_calibrate_takes_view_labels_and_names_them(labelled):
    d, pix, labels, cal = labelled
    assert cal.view_ids == ("left", "mid", "right")
    assert np.array_equal(cal.view_of_point, d.view)
    again = calibrate(d.points_w, pix, d.view, (0.01, 0.01), d.image_size, view_ids=cal.view_ids)
    assert np.allclose(again.intrinsics.vector(), cal.intrinsics.vector(), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="view_ids"):
        calibrate(d.points_w, pix, d.view, (0.01, 0.01), d.image_size, view_ids=("a", "b"))


def _same(a, b) -> bool:
    """Documents equal up to the last bit of a float (degrees -> radians -> degrees)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return isinstance(b, float) and (a == b or abs(a - b) <= 1e-14 * max(abs(a), abs(b)))
    return a == b and type(a) is type(b)


def test_document_round_trip_is_exact(labelled, tmp_path):
    *_, cal = labelled
    cf = cal.to_file(elapsed_s=0.5)
    doc = cf.to_dict()
    assert doc["schema"] == SCHEMA and doc["length_unit"] == "mm"
    back = CalibrationFile.from_dict(json.loads(json.dumps(doc)))
    assert _same(back.to_dict(), doc)
    doc["tilt_deg"]["rho"] += 1e-9
    assert not _same(back.to_dict(), doc)
    cal.save(tmp_path / "c.json")
    loaded = Calibration.load(tmp_path / "c.json")
    assert loaded.view_ids == ("left", "mid", "right")
    assert np.array_equal(loaded.intrinsics.vector(), cal.intrinsics.vector())
    assert np.allclose(loaded.intrinsic_sigma, cal.intrinsic_sigma, rtol=1e-15)
    assert [(o.view, o.row) for o in loaded.outliers] == [("left", 5), ("left", 200)]
    assert loaded.uncertainty["rho"] == pytest.approx(cal.uncertainty["rho"])


def test_document_describes_itself(labelled):
    *_, cal = labelled
    doc = cal.to_file().to_dict()
    assert doc["cod_search"]["method"] == "residual"
    assert doc["n_outliers"] == 2 and doc["views"][0]["n_points"] == int(np.sum(cal.view_of_point == 0))
    # the opencv block reproduces each view's RMS through cv2.projectPoints (independent reference)
    k, dist = np.array(doc["opencv"]["camera_matrix"]), np.array(doc["opencv"]["dist_coeffs"])
    d, pix, *_ = labelled
    inl = cal.inliers
    for v, view in enumerate(doc["views"]):
        m = (cal.view_of_point == v) & inl
        proj, _ = cv2.projectPoints(d.points_w[m], np.array(view["rvec"]), np.array(view["tvec_mm"]), k, dist)
        rms = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - pix[m]) ** 2, axis=1)))
        assert rms == pytest.approx(view["rms_px"], rel=1e-9)


def test_rac_names_the_centre_criterion_that_ran():
    d = paper_dataset(noise_px=0.1, seed=2)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, method="rac", cod_method="paper")
    assert cal.cod_method == "residual" and cal.to_file().cod_search.method == "residual"


@pytest.mark.parametrize(
    "edit, reason",
    [
        (lambda d: d.pop("focal_length_mm"), "missing key"),
        (lambda d: d.update(image_size=[640]), "expected 2 numbers"),
        (lambda d: d.update(focal_length_mm="8.4"), "is not a number"),
        (lambda d: d["views"][0].update(rvec=[0, 0]), "expected 3 numbers"),
        (lambda d: d.update(pixel_size_mm=[0, 0.01]), "must be positive"),
        (lambda d: d.update(image_size=[float("inf"), 480]), "whole numbers"),
        (lambda d: d.update(focal_length_mm=1e300), "below 1e6"),
        (lambda d: d["refinement"].update(iterations=1e999), "not a count"),
        (lambda d: d.update(projection_uncertainty="x"), "not an object"),
        (lambda d: d["projection_uncertainty"].pop("sigma_px"), "missing key"),
        (lambda d: d["projection_uncertainty"].update(sigma_px=[[1.0]]), "rows of"),
    ],
)
def test_a_bad_document_is_one_line_naming_the_file(labelled, tmp_path, edit, reason):
    *_, cal = labelled
    doc = cal.to_file().to_dict()
    edit(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=reason) as err:
        CalibrationFile.load(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_unknown_pixel_pitch_is_labelled_px():
    d = paper_dataset(noise_px=0.1, seed=1)
    pix_units = d.points_w / 0.01  # the same camera measured in pixel units: lengths are px
    cal = calibrate(pix_units, d.pixels, d.view, (1.0, 1.0), d.image_size)
    table = format_table(cal.to_file())
    assert cal.to_file().length_unit == "px" and cal.to_file().to_dict()["length_unit"] == "px"
    assert "px^-2" in table and "mm" not in table.replace("mm^", "")
    assert "mm" in format_table(calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size).to_file())


def test_named_parameter_groups_match_the_names():
    assert [INTRINSIC_NAMES[i] for i in COD] == ["u0", "v0"]
    assert [INTRINSIC_NAMES[i] for i in TILT] == ["rho", "sigma"]
    assert list(intrinsic_index("rho", "sigma")) == list(TILT)
    assert intrinsic_mask("lambda", "k1", "k2").tolist() == [True, False, False, True, True, False, False]
    assert parameter_names(["a"])[7:] == ["rx[a]", "ry[a]", "rz[a]", "tx[a]", "ty[a]", "tz[a]"]
    with pytest.raises(ValueError, match="unknown intrinsic"):
        intrinsic_mask("k3")


def test_reprojection_problem_packs_and_returns_input_order():
    d = multiview_dataset(paper_camera(), n_views=3, noise_px=0.0, seed=1, corners=7)
    shuffle = np.random.default_rng(0).permutation(len(d.view))
    pw, pix, view = d.points_w[shuffle], d.pixels[shuffle], d.view[shuffle]
    prob = ReprojectionProblem.from_points(pw, pix, view, d.intrinsics.pixel_size_mm)
    assert prob.n_views == 3 and prob.n_parameters == 7 + 18
    x = prob.pack(d.intrinsics, d.poses)
    intr, poses = prob.unpack(x)
    assert np.array_equal(prob.pack(intr, poses), x)
    # residuals in the caller's order against the model's own projection of each point
    noisy = pix + np.random.default_rng(1).normal(0, 0.3, pix.shape)
    prob = ReprojectionProblem.from_points(pw, noisy, view, d.intrinsics.pixel_size_mm)
    expected = np.vstack([noisy[i] - project(d.intrinsics, d.poses[view[i]], pw[i : i + 1])[0] for i in range(50)])
    assert np.allclose(prob.residuals(d.intrinsics, d.poses)[:50], expected, atol=1e-9)
    rms = prob.view_rms(prob.evaluate(x)[0])
    for v in range(3):
        r = noisy[view == v] - project(d.intrinsics, d.poses[v], pw[view == v])
        assert rms[v] == pytest.approx(np.sqrt(np.mean(np.sum(r**2, axis=1))), rel=1e-12)
    with pytest.raises(ValueError, match="every pose must have points"):
        prob.pack(d.intrinsics, d.poses[:2])


def test_opencv_yaml_has_the_extrinsics_and_per_view_errors(labelled, tmp_path):
    d, pix, labels, cal = labelled
    cal.save(tmp_path / "c.json")
    assert main(["export", str(tmp_path / "c.json"), "-o", str(tmp_path / "c.yml")]) == 0
    fs = cv2.FileStorage(str(tmp_path / "c.yml"), cv2.FILE_STORAGE_READ)
    k, dist = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    ext = fs.getNode("extrinsic_parameters").mat()
    per_view = fs.getNode("per_view_reprojection_errors").mat().ravel()
    assert int(fs.getNode("nr_of_frames").real()) == 3 and ext.shape == (3, 6)
    assert fs.getNode("avg_reprojection_error").real() == pytest.approx(cal.rms_px)
    for v in range(3):
        m = (cal.view_of_point == v) & cal.inliers
        proj, _ = cv2.projectPoints(d.points_w[m], ext[v, :3], ext[v, 3:], k, dist)
        rms = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - pix[m]) ** 2, axis=1)))
        assert rms == pytest.approx(per_view[v], rel=1e-9)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_export_error_names_the_output_not_a_temporary_file(labelled, tmp_path, capsys):
    *_, cal = labelled
    cal.save(tmp_path / "c.json")
    rc = main(["export", str(tmp_path / "c.json"), "-o", str(tmp_path / "no" / "such" / "c.yml")])
    err = capsys.readouterr().err
    assert rc == 2 and str(tmp_path / "no" / "such" / "c.yml") in err and ".tmp" not in err


def test_batch_takes_calibrates_options(labelled, tmp_path):
    d, pix, labels, _ = labelled
    path = tmp_path / "cam.csv"
    write_points_csv(path, ["left", "mid", "right"], d.view, d.points_w, pix)
    common = ["--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]
    assert main(["batch", str(path), *common, "-o", str(tmp_path / "a"), "--no-outlier-rejection"]) == 0
    assert main(["batch", str(path), *common, "-o", str(tmp_path / "b"), "--method", "rac"]) == 0
    plain = json.loads((tmp_path / "a" / "cam.json").read_text())
    rac = json.loads((tmp_path / "b" / "cam.json").read_text())
    assert plain["outlier_rejection"] is False and plain["n_outliers"] == 0
    assert rac["method"] == "rac" and rac["tilt_deg"] == {"rho": 0.0, "sigma": 0.0}
    # the batch's JSON is exactly what calibrate writes for the same file and options
    assert main(["calibrate", str(path), *common, "--no-outlier-rejection", "-o", str(tmp_path / "c.json")]) == 0
    single = json.loads((tmp_path / "c.json").read_text())
    single.pop("elapsed_s")
    assert single == plain
    assert read_points_csv(path).view_ids == ("left", "mid", "right")


def test_batch_output_names_are_unique_for_any_inputs(tmp_path):
    from tiltcal.batch import Camera, json_names

    cams = [Camera(tmp_path / p, None, None) for p in ("good1.csv", "sub/good1.csv", "good1-2.csv", "x/good1.csv")]
    names = json_names(cams)
    assert len(set(names)) == 4 and names[0] == "good1.json" and "good1-2.json" in names
