"""The calibration file (one owner), the self-describing Calibration, the parameter layout, the
reprojection problem and the exports: each checked against an independent reference."""

import csv
import json
import re
from dataclasses import replace

import cv2
import numpy as np
import pytest

from conftest import same_document
from tiltcal import calibrate
from tiltcal.base.errors import InputError
from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import SCHEMA, CalibrationFile
from tiltcal.formats.points_csv import read_points_csv, write_points_csv
from tiltcal.model.camera import project
from tiltcal.model.parameters import COD, INTRINSIC_NAMES, TILT, intrinsic_index, intrinsic_mask, parameter_names
from tiltcal.report.text import format_table
from tiltcal.sim.simulate import multiview_dataset, paper_camera, paper_dataset
from tiltcal.solve.refine import ReprojectionProblem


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




def test_document_round_trip_is_exact(labelled, tmp_path):
    *_, cal = labelled
    cf = CalibrationFile.from_calibration(cal, elapsed_s=0.5)
    doc = cf.to_dict()
    assert doc["schema"] == SCHEMA and doc["length_unit"] == "mm"
    back = CalibrationFile.from_dict(json.loads(json.dumps(doc)))
    assert same_document(back.to_dict(), doc)
    doc["tilt_deg"]["rho"] += 1e-9
    assert not same_document(back.to_dict(), doc)
    CalibrationFile.from_calibration(cal).save(tmp_path / "c.json")
    loaded = CalibrationFile.load(tmp_path / "c.json")
    assert loaded.view_ids == ("left", "mid", "right")
    assert np.allclose(loaded.intrinsics.vector(), cal.intrinsics.vector(), rtol=1e-15, atol=0)  # degrees in the file
    assert np.allclose(loaded.intrinsic_sigma, cal.model.expand(cal.intrinsic_sigma), rtol=1e-15)  # all 17
    assert [(o.view, o.row) for o in loaded.outliers] == [("left", 5), ("left", 200)]
    assert loaded.uncertainty["rho"] == pytest.approx(cal.uncertainty["rho"])


def test_document_describes_itself(labelled):
    *_, cal = labelled
    doc = CalibrationFile.from_calibration(cal).to_dict()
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
    frontal = replace(paper_camera(), sigma=0.0)  # RAC's model: a tilted sensor is refused (test_calibrate)
    d = paper_dataset(noise_px=0.1, seed=2, intrinsics=frontal)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, method="rac", cod_method="paper")
    assert cal.cod_method == "residual" and CalibrationFile.from_calibration(cal).cod_search.method == "residual"


@pytest.mark.parametrize(
    "edit, reason",
    [
        (lambda d: d.pop("focal_length_mm"), "missing key"),
        (lambda d: d.update(image_size=[640]), "expected 2 numbers"),
        (lambda d: d.update(focal_length_mm="8.4"), "is not a number"),
        (lambda d: d["views"][0].update(rvec=[0, 0]), "expected 3 numbers"),
        (lambda d: d.update(pixel_size_mm=[0, 0.01]), "must be positive"),
        (lambda d: d.update(image_size=[float("inf"), 480]), "image_size: inf is not a finite number"),
        (lambda d: d.update(image_size=[640.5, 480]), "image_size: expected two whole numbers"),
        (lambda d: d.update(focal_length_mm=1e300), "below 1e6"),
        (lambda d: d["refinement"].update(iterations=1e999), "not a count"),
        (lambda d: d.update(projection_uncertainty="x"), "not an object"),
        (lambda d: d["projection_uncertainty"].pop("sigma_px"), "missing key"),
        (lambda d: d["projection_uncertainty"].update(sigma_px=[[1.0]]), "rows of"),
        (lambda d: d["views"][1].update(rvec=[1e308, 0, 0]), r"views\[1\]\.rvec: expected a rotation of at most 4 pi"),
        (lambda d: d["views"][0].update(tvec_mm=[0, 0, 2e9]), r"views\[0\]\.tvec_mm: expected known values"),
        (lambda d: d["views"][0].update(tvec_mm=[0, None, 1]), r"views\[0\]\.tvec_mm: expected known values"),
        (lambda d: d["views"][0].update(id="v" * 300), r"views\[0\]\.id: a label of 300 characters, at most 256"),
        (lambda d: d["views"][0].update(id=["a"]), r"views\[0\]\.id: \['a'\] is not a label"),
        (lambda d: d["views"][2].pop("tvec_mm"), r"missing key 'views\[2\]\.tvec_mm'"),
        (lambda d: d.update(views={"id": "a"}), "views is not a list"),
        (lambda d: d.update(n_points=float("inf")), "n_points: inf is not a count"),
        (lambda d: d.update(n_points=10**400), r"n_points: 1000+\.\.\.0+ is not a count"),
        (lambda d: d.update(rms_px=10**400), r"rms_px: 1000+\.\.\.0+ is not a finite number"),
        (lambda d: d.update(rms_px=-1.0), "rms_px: -1.0 is negative"),
        (lambda d: d.update(center_of_distortion_px=[1e300, 240]), "center_of_distortion_px: expected known values"),
        (lambda d: d["tilt_deg"].update(rho=float("-inf")), "tilt_deg.rho: -inf is not a finite number"),
        (lambda d: d["tilt_deg"].update(sigma=None), "tilt_deg.sigma: null, expected a number"),
        (lambda d: d["analytic"].pop("radial_mm"), "missing key 'analytic.radial_mm'"),
        (lambda d: d["uncertainty"].update(focal_length_mm=-1.0), "uncertainty: a negative sigma"),
        (lambda d: d["refinement"].update(converged="yes"), "refinement.converged: 'yes' is not true or false"),
        (lambda d: d.update(warnings=[[["code", 1]]]), r"warnings\[0\] is not an object"),
        (lambda d: d.update(warnings=[{"code": "x", "message": "m", "parameters": [1]}]), "parameters: 1 is not a str"),
        (lambda d: d.update(outliers=[{"view": "left", "row": -1, "residual_px": 1.0}]), r"outliers\[0\]\.row"),
        (lambda d: d["cod_search"].update(cod_px=[float("nan"), 1]), "cod_search.cod_px: expected known values"),
        (lambda d: d.update(method=7), "method: 7 is not a string"),
        (lambda d: d["projection_uncertainty"].pop("u"), "missing key 'projection_uncertainty.u'"),
    ],
)
def test_a_bad_document_is_one_line_naming_the_file(labelled, tmp_path, edit, reason):
    *_, cal = labelled
    doc = CalibrationFile.from_calibration(cal).to_dict()
    edit(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=reason) as err:
        CalibrationFile.load(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_what_calibrate_writes_is_read_and_nulls_stay_unknown(labelled, tmp_path):
    *_, cal = labelled
    doc = CalibrationFile.from_calibration(cal).to_dict()
    doc["uncertainty"]["radial_mm"] = [None, None]  # an unconstrained sigma is written as null
    doc["uncertainty"]["distortion_mm"].update(k1=None, k2=None)  # in both places
    doc["views"][0]["rms_px"] = None
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    cf = CalibrationFile.load(path)
    assert np.isnan(cf.uncertainty["k1"]) and np.isnan(cf.views[0].rms_px) and cf.view_ids == cal.view_ids


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("[" * 100_000 + "]" * 100_000, r"not a JSON file \(nested too deeply\)$"),
        ('{"n_points": ' + "9" * 5000 + "}", r"not a JSON file \(Exceeds the limit \(4300 digits\)"),
        (b"\xff\xfe{}", "not a JSON file"),
        ("[1, 2]", r"not a tiltcal calibration \(the document is not an object\)$"),
    ],
)
def test_a_file_that_is_not_a_calibration_is_one_line(tmp_path, text, reason):
    path = tmp_path / "bad.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(InputError, match=f"^{re.escape(str(path))}: {reason}") as err:
        CalibrationFile.load(path)
    assert "\n" not in str(err.value) and len(str(err.value)) < len(str(path)) + 300


def test_a_device_a_pipe_or_a_huge_file_is_refused_without_reading_it(tmp_path):
    import os
    import subprocess
    import sys

    fifo, big = tmp_path / "c.fifo", tmp_path / "big.json"
    os.mkfifo(fifo)
    with big.open("w") as fh:
        fh.truncate(65 * 2**20)  # sparse
    cases = [
        ("/dev/zero", "cannot read: a character device, not a file"),
        (fifo, "cannot read: a pipe, not a file"),  # refused unopened: opening it would wait for a writer
        (tmp_path, "cannot read: a folder, not a file"),
        (big, "larger than 64 MiB, too large for a calibration file"),
    ]
    code = "import sys\nfrom tiltcal.formats.calibration_file import CalibrationFile\nfor path in sys.argv[1:]:\n"
    code += " try:\n  CalibrationFile.load(path)\n except ValueError as e:\n  print(e)"
    args = [sys.executable, "-c", code, *(str(path) for path, _ in cases)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=60)  # a process: a hang is a failure
    assert proc.stdout.splitlines() == [f"{path}: {reason}" for path, reason in cases], proc.stderr


def test_unknown_pixel_pitch_is_labelled_px():
    d = paper_dataset(noise_px=0.1, seed=1)
    pix_units = d.points_w / 0.01  # the same camera measured in pixel units: lengths are px
    cal = calibrate(pix_units, d.pixels, d.view, (1.0, 1.0), d.image_size)
    cf = CalibrationFile.from_calibration(cal)
    table = format_table(cf)
    assert cf.length_unit == "px" and cf.to_dict()["length_unit"] == "px"
    assert "px^-2" in table and "mm" not in table.replace("mm^", "")
    mm = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size)
    assert "mm" in format_table(CalibrationFile.from_calibration(mm))


def test_named_parameter_groups_match_the_names():
    assert [INTRINSIC_NAMES[i] for i in COD] == ["u0", "v0"]
    assert [INTRINSIC_NAMES[i] for i in TILT] == ["rho", "sigma"]
    assert list(intrinsic_index("rho", "sigma")) == list(TILT)
    assert intrinsic_mask("lambda", "k1", "k2").tolist() == [True, False, False, True, True, False, False]
    assert parameter_names(["a"])[7:] == ["rx[a]", "ry[a]", "rz[a]", "tx[a]", "ty[a]", "tz[a]"]
    with pytest.raises(ValueError, match="has no parameter"):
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
    CalibrationFile.from_calibration(cal).save(tmp_path / "c.json")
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
    CalibrationFile.from_calibration(cal).save(tmp_path / "c.json")
    rc = main(["export", str(tmp_path / "c.json"), "-o", str(tmp_path / "no" / "such" / "c.yml")])
    err = capsys.readouterr().err
    assert rc == 2 and str(tmp_path / "no" / "such" / "c.yml") in err and ".tmp" not in err


def test_export_writes_any_path_and_fails_in_one_line(labelled, tmp_path, capfd):
    import os

    *_, cal = labelled
    CalibrationFile.from_calibration(cal).save(tmp_path / "c.json")
    odd = tmp_path / os.fsdecode(b"not-utf8-\xff")  # OpenCV crashed on such a path (it wrote the file itself)
    odd.mkdir()
    assert main(["export", str(tmp_path / "c.json"), "-o", str(odd / "c.yml")]) == 0
    text = (odd / "c.yml").read_text()
    fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    assert fs.getNode("camera_matrix").mat().shape == (3, 3) and int(fs.getNode("nr_of_frames").real()) == 3
    capfd.readouterr()
    assert main(["export", str(tmp_path / "c.json"), "-o", str(tmp_path)]) == 2  # a folder: cannot be replaced
    err = capfd.readouterr().err
    assert err.startswith(f"tiltcal: error: {tmp_path}") and err.count("\n") == 1, err  # no OpenCV log line


def test_batch_takes_calibrates_options(labelled, tmp_path):
    d, pix, labels, _ = labelled
    path = tmp_path / "cam.csv"  # clean: without outlier rejection the gate refuses planted outliers
    write_points_csv(path, ["left", "mid", "right"], d.view, d.points_w, d.pixels)
    common = ["--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]
    assert main(["batch", str(path), *common, "-o", str(tmp_path / "a"), "--no-outlier-rejection"]) == 0
    # rac reaches the worker: its frontal model of the tilted camera leaves a smooth misfit, and says so
    assert main(["batch", str(path), *common, "-o", str(tmp_path / "b"), "--method", "rac", "--model", "k2"]) == 0
    plain = json.loads((tmp_path / "a" / "cam.json").read_text())
    rac = json.loads((tmp_path / "b" / "cam.json").read_text())
    (row,) = list(csv.DictReader((tmp_path / "b" / "summary.csv").open()))
    assert plain["outlier_rejection"] is False and plain["n_outliers"] == 0
    assert rac["method"] == "rac" and rac["tilt_deg"] == {"rho": 0.0, "sigma": 0.0}
    assert "systematic-residuals" in row["warnings"]
    # the batch's JSON is exactly what calibrate writes for the same file and options
    assert main(["calibrate", str(path), *common, "--no-outlier-rejection", "-o", str(tmp_path / "c.json")]) == 0
    single = json.loads((tmp_path / "c.json").read_text())
    single.pop("elapsed_s")
    assert single == plain
    assert read_points_csv(path).view_ids == ("left", "mid", "right")


def test_batch_output_names_are_unique_for_any_inputs(tmp_path):
    from tiltcal.fleet.batch import Camera, json_names

    cams = [Camera(tmp_path / p, None, None) for p in ("good1.csv", "sub/good1.csv", "good1-2.csv", "x/good1.csv")]
    names = json_names(cams)
    assert len(set(names)) == 4 and names[0] == "good1.json" and "good1-2.json" in names


def test_the_projection_maps_read_back_and_a_bad_definition_is_named(tmp_path):
    from tiltcal.sim.simulate import paper_camera, planar_dataset

    d = planar_dataset(paper_camera(), 6, 0.1, seed=1)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, model="k2+tilt", tilt_evidence=False)
    path = tmp_path / "c.json"
    CalibrationFile.from_calibration(cal, uncertainty_distance_mm=250.0).save(path)
    back = CalibrationFile.load(path)
    assert back.projection_uncertainty["definition"] == "frame-aligned"
    assert back.projection_uncertainty["distance_mm"] == 250.0
    assert back.projection_uncertainty_camera_frame["definition"] == "camera-frame"
    doc = json.loads(path.read_text())
    doc["projection_uncertainty"]["definition"] = "wobbly"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"projection_uncertainty\.definition: 'wobbly', expected one of frame-"):
        CalibrationFile.load(path)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda pu: pu.update(definition=["frame-aligned"]), "projection_uncertainty.definition"),
        (lambda pu: pu["sigma_px"][0].__setitem__(0, -1.0), "projection_uncertainty.sigma_px: -1.0 is negative"),
        (lambda pu: pu.update(median_px=-0.5), "projection_uncertainty.median_px: -0.5 is negative"),
    ],
)
def test_a_hand_edited_map_is_named(tmp_path, change, message):
    from tiltcal.sim.simulate import paper_camera, planar_dataset

    d = planar_dataset(paper_camera(), 6, 0.1, seed=1)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, model="k2+tilt", tilt_evidence=False)
    doc = CalibrationFile.from_calibration(cal).to_dict()
    change(doc["projection_uncertainty"])
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=re.escape(message)):
        CalibrationFile.load(path)
