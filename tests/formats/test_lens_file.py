"""Every lens model in the calibration file, the OpenCV export and the reports: each coefficient written,
read back exactly, checked on reading; older files (the paper's model only) still read; the OpenCV flags
and coefficients give the same camera in OpenCV (cv2.calibrateCamera, cv2.projectPoints)."""

import copy
import json
import math
import re
from dataclasses import replace
from functools import reduce

import cv2
import numpy as np
import pytest

from conftest import same_document
from tiltcal import calibrate
from tiltcal.base.errors import InputError
from tiltcal.formats.calibration_file import (
    DISTORTION_NAMES,
    OPENCV_MODEL,
    CalibrationFile,
    ViewRecord,
    opencv_flags,
    prior_record,
)
from tiltcal.formats.export import opencv_yaml
from tiltcal.model.camera import Intrinsics, Pose, look_at_pose, project, to_opencv
from tiltcal.model.parameters import DEFAULT_MODEL, INTRINSIC_NAMES, LENS_PARAMETER_NAMES, lens_model
from tiltcal.report.html import html_page
from tiltcal.report.text import format_table, intrinsic_rows
from tiltcal.sim.simulate import multiview_dataset, paper_camera, planar_dataset
from tiltcal.solve.refine import GaussianPrior
from tiltcal.solve.uncertainty import projection_at, projection_uncertainty

# a value for every coefficient (library units, mm^-n), each visibly distorting a 640 x 480 image at 8.4 mm
EVERY = {
    "k1": 2.2e-3,
    "k2": -1.3e-5,
    "k3": 1.1e-7,
    "k4": 1.2e-3,
    "k5": -2.0e-6,
    "k6": 1.5e-8,
    "p1": 2.0e-4,
    "p2": -1.5e-4,
    "s1": 1.0e-4,
    "s2": 2.0e-6,
    "s3": -1.2e-4,
    "s4": 1.5e-6,
    "rho": 0.021,
    "sigma": 0.055,
}
MODELS = ("k1", "k2+tilt", "k3+tangential+tilt", "rational+prism", "rational+tangential+prism+tilt")
OPENCV_ORDER = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "rho", "sigma")


def _camera(model, pixel_size_mm=(0.01, 0.01)) -> Intrinsics:
    """The camera of ``model``: EVERY's value for each of its coefficients, 0 for the others."""
    model = lens_model(model)
    values = {n: EVERY[n] for n in model.parameter_names if n in EVERY}
    base = Intrinsics(8.4, (318.5, 243.25), 0.0, 0.0, 0.0, 0.0, pixel_size_mm)
    return replace(base, **values)


def _file(name, **changes) -> CalibrationFile:
    """A calibration file of the model ``name`` built from intrinsics alone (as an importer does), two views."""
    model = lens_model(name)
    intr = _camera(model)
    sigma = model.expand(np.abs(intr.vector(model.parameter_names)) * 1e-2 + 1e-3)
    views = (
        ViewRecord("a", 100, look_at_pose([20.0, -10.0, -160.0], [50.0, 50.0, 0.0]), 0.11, "grac-closed-form"),
        ViewRecord(
            "b",
            90,
            look_at_pose([-30.0, 40.0, -150.0], [50.0, 50.0, 0.0]),
            0.12,
            "grac-closed-form",
            (1e-3, 2e-3, 3e-3, 0.1, 0.2, 0.3),
        ),
    )
    fields = dict(
        method="grac",
        image_size=(640, 480),
        intrinsics=intr,
        intrinsic_sigma=sigma,
        rms_px=0.115,
        n_points=190,
        views=views,
        analytic=replace(intr, focal_length_mm=8.41),
        model=model,
    )
    fields.update(changes)
    return CalibrationFile(**fields)


def _same(a, b) -> bool:
    return same_document(a, b, nan_equal=True)


SELECTION = {
    "criterion": "leave-one-view-out held-out RMS (linearised), one-standard-error rule",
    "radial_choice": "k3+tangential+tilt",
    "chosen": "k3+tangential+tilt",
    "candidates": [
        {
            "model": "k2+tangential+tilt",
            "n_parameters": 21,
            "rms_px": 0.131,
            "cv_rms_px": 0.142,
            "bic": -10.5,
            "chosen": False,
        },
        {
            "model": "k3+tangential+tilt",
            "n_parameters": 22,
            "rms_px": 0.121,
            "cv_rms_px": 0.125,
            "bic": -20.5,
            "chosen": True,
        },
        {
            "model": "rational+tangential+tilt",
            "n_parameters": 25,
            "rms_px": 0.1205,
            "cv_rms_px": None,
            "bic": -15.0,
            "chosen": False,
        },
    ],
}
EVIDENCE = {"verdict": "tilt", "sentence": "the data show a sensor tilt of 3.15 +- 0.12 deg", "model": "k3+tilt"}
PRIOR = {"rho_deg": 0.0, "sigma_deg": 3.0, "sd_deg": 0.5, "noise_px": 0.1}


@pytest.mark.parametrize("name", MODELS)
def test_every_models_file_round_trips_exactly(name, tmp_path):
    model = lens_model(name)
    cf = _file(model, model_selection=SELECTION, tilt_evidence=EVIDENCE, tilt_prior=PRIOR)
    doc = cf.to_dict()
    assert doc["model"] == model.name and doc["radial_mm"] == [cf.intrinsics.k1, cf.intrinsics.k2]
    assert doc["distortion_mm"] == {n: cf.intrinsics.value(n) for n in DISTORTION_NAMES}  # all twelve
    for n in DISTORTION_NAMES:  # the model's coefficients are set, the others 0 with sigma 0
        inside = n in model.parameter_names
        assert (doc["distortion_mm"][n] != 0) == inside and (doc["uncertainty"]["distortion_mm"][n] > 0) == inside
        three = doc["uncertainty_3sigma"]["distortion_mm"][n]
        assert three == pytest.approx(3 * doc["uncertainty"]["distortion_mm"][n])
    assert doc["analytic"]["distortion_mm"] == doc["distortion_mm"]
    assert (doc["uncertainty"]["tilt_deg"]["rho"] > 0) == model.has("tilt")
    assert doc["model_selection"] == SELECTION and doc["tilt_evidence"] == EVIDENCE and doc["tilt_prior"] == PRIOR
    cf.save(tmp_path / "c.json")
    back = CalibrationFile.load(tmp_path / "c.json")
    assert _same(back.to_dict(), doc)
    assert back.model == model
    assert np.allclose(
        back.intrinsics.vector(LENS_PARAMETER_NAMES), cf.intrinsics.vector(LENS_PARAMETER_NAMES), rtol=1e-15, atol=0
    )
    assert np.array_equal(back.intrinsics.vector(DISTORTION_NAMES), cf.intrinsics.vector(DISTORTION_NAMES))
    assert np.allclose(back.intrinsic_sigma, cf.intrinsic_sigma, rtol=1e-15, atol=0)
    assert back.uncertainty.keys() == set(LENS_PARAMETER_NAMES)
    assert back.model_selection == SELECTION and back.tilt_evidence == EVIDENCE and back.tilt_prior == PRIOR


def test_a_real_calibration_of_another_model_round_trips(tmp_path):
    truth = replace(paper_camera(), k3=2e-7, p1=2e-4, p2=-1e-4)
    d = multiview_dataset(truth, n_views=4, noise_px=0.1, seed=3, corners=11)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, model="k3+tangential+tilt")
    assert cal.model.name == "k3+tangential+tilt"
    cf = CalibrationFile.from_calibration(cal)
    doc = json.loads(json.dumps(cf.to_dict()))
    assert doc["model"] == "k3+tangential+tilt" and doc["opencv"]["flags"] == [
        "CALIB_FIX_ASPECT_RATIO",
        "CALIB_TILTED_MODEL",
    ]
    sig = dict(zip(cal.model.parameter_names, cal.intrinsic_sigma))
    for n in DISTORTION_NAMES:
        assert doc["uncertainty"]["distortion_mm"][n] == pytest.approx(sig.get(n, 0.0), rel=1e-15)
    assert np.array_equal(cf.intrinsic_sigma, cal.model.expand(cal.intrinsic_sigma))
    if cal.tilt_evidence is not None:
        assert doc["tilt_evidence"] == json.loads(json.dumps({**cal.tilt_evidence.record(), "sentence": cal.verdict}))
    CalibrationFile.from_calibration(cal).save(tmp_path / "c.json")
    back = CalibrationFile.load(tmp_path / "c.json")
    assert _same(back.to_dict(), cf.to_dict())
    # the projection uncertainty is of the model's covariance (its order), and the same through all 17
    cov = cal.refinement.intrinsic_covariance
    assert cov.shape == (cal.model.n_parameters,) * 2
    pix = [(100.0, 80.0), (320.0, 240.0), (540.0, 400.0)]
    by_model = projection_at(cal.intrinsics, cov, pix, names=cal.model.parameter_names)
    by_all = projection_at(cal.intrinsics, cal.model.expand_covariance(cov), pix, names=LENS_PARAMETER_NAMES)
    assert np.allclose(by_model, by_all, rtol=1e-10) and np.all(by_model > 0)
    camera_frame = cf.projection_uncertainty_camera_frame
    assert camera_frame["definition"] == "camera-frame" and camera_frame["at_centre_px"] == pytest.approx(
        projection_at(cal.intrinsics, cal.intrinsic_covariance, [(319.5, 239.5)], names=cal.model.parameter_names)[0],
        rel=1e-12,
    )
    aligned = cf.projection_uncertainty
    assert aligned["definition"] == "frame-aligned" and 0 < aligned["at_centre_px"] < camera_frame["at_centre_px"]


def test_projection_uncertainty_keeps_its_positional_use_and_checks_the_order():
    intr = paper_camera()
    cov = np.diag([1e-6, 0.01, 0.01, 1e-10, 1e-14, 1e-8, 1e-8])  # the paper's seven
    pu = projection_uncertainty(intr, cov, (640, 480), (9, 7))
    assert len(pu["sigma_px"]) == 7 and pu["max_px"] > 0
    with pytest.raises(ValueError, match=r"a \(7, 7\) covariance for the 10 intrinsics"):
        projection_at(intr, cov, [(1.0, 2.0)], names=lens_model("k3+tangential+tilt").parameter_names)


OLD_KEYS = {  # what a file written before the other lens models holds (tiltcal 0.2)
    "schema",
    "method",
    "image_size",
    "pixel_size_mm",
    "length_unit",
    "focal_length_mm",
    "center_of_distortion_px",
    "radial_mm",
    "tilt_deg",
    "rms_px",
    "n_points",
    "views",
    "opencv",
    "analytic",
    "uncertainty",
    "uncertainty_3sigma",
    "init",
    "cod_search",
    "refinement",
    "outlier_rejection",
    "n_outliers",
    "outliers",
    "projection_uncertainty",
    "warnings",
    "unidentifiable",
}
NEW_KEYS = {
    "model", "distortion_mm", "model_selection", "tilt_evidence", "tilt_prior", "excluded_views", "view_noise",
    "covariance", "projection_uncertainty_camera_frame", "profile", "pixel_aspect", "target_warp", "target_points",
}


def _without_new_keys(doc: dict) -> dict:
    doc = copy.deepcopy(doc)
    for key in NEW_KEYS:
        doc.pop(key)
    for block in ("analytic", "uncertainty", "uncertainty_3sigma"):
        doc[block].pop("distortion_mm")
    doc["opencv"].pop("flags")
    for v in doc["views"]:
        v.pop("worst_point", None)
    return doc


def _old_document() -> dict:
    """A file in the format before the other lens models: the paper's model, four intrinsic keys."""
    doc = _without_new_keys(_file("k2+tilt").to_dict())
    assert set(doc) == OLD_KEYS and set(doc["uncertainty"]) == {
        "focal_length_mm",
        "center_of_distortion_px",
        "radial_mm",
        "tilt_deg",
    }
    return doc


def test_an_old_file_reads_as_the_papers_model(tmp_path):
    doc = _old_document()
    path = tmp_path / "old.json"
    path.write_text(json.dumps(doc))
    cf = CalibrationFile.load(path)
    assert cf.model == DEFAULT_MODEL and cf.model_selection is None and cf.tilt_evidence is None
    assert cf.tilt_prior is None
    seven = cf.intrinsics.vector(INTRINSIC_NAMES)
    assert np.array_equal(seven, _file("k2+tilt").intrinsics.vector(INTRINSIC_NAMES))
    outside = [n for n in LENS_PARAMETER_NAMES if n not in INTRINSIC_NAMES]
    assert (
        not cf.intrinsics.vector(outside).any() and not np.array([cf.uncertainty[n] for n in outside]).any()
    )  # k3..s4 0, their sigma 0 (held)
    assert np.allclose(
        [cf.uncertainty[n] for n in INTRINSIC_NAMES],
        _file("k2+tilt").intrinsic_sigma[[LENS_PARAMETER_NAMES.index(n) for n in INTRINSIC_NAMES]],
        rtol=1e-15,
    )
    again = cf.to_dict()  # written again: the new keys added, the old ones unchanged
    assert set(again) == OLD_KEYS | NEW_KEYS and _same(_without_new_keys(again), doc)
    assert again["model"] == "k2+tilt" and again["distortion_mm"]["k3"] == 0.0
    # without any uncertainty block the model's sigmas are unknown, the others held
    doc.pop("uncertainty")
    cf = CalibrationFile.from_dict(doc)
    assert np.isnan(cf.uncertainty["k1"]) and cf.uncertainty["k3"] == 0


def test_without_distortion_mm_a_models_higher_sigmas_are_unknown():
    doc = _file("k3+tangential+tilt").to_dict()
    doc["uncertainty"].pop("distortion_mm")
    cf = CalibrationFile.from_dict(doc)
    assert np.isnan(cf.uncertainty["k3"]) and np.isnan(cf.uncertainty["p1"]) and cf.uncertainty["k4"] == 0
    assert cf.uncertainty["k1"] > 0


@pytest.mark.parametrize(
    "edit, reason",
    [
        (lambda d: d["distortion_mm"].update(k3="0.1"), r"distortion_mm\.k3: '0\.1' is not a number"),
        (lambda d: d["distortion_mm"].update(k4=10**400), r"distortion_mm\.k4: 1000+\.\.\.0+ is not a finite number"),
        (lambda d: d["distortion_mm"].update(p1=None), r"distortion_mm\.p1: null, expected a number"),
        (lambda d: d["distortion_mm"].update(s2=True), r"distortion_mm\.s2: True is not a number"),
        (lambda d: d["distortion_mm"].pop("k5"), r"missing key 'distortion_mm\.k5'"),
        (lambda d: d.update(distortion_mm=[0.1] * 12), r"distortion_mm is not an object"),
        (lambda d: d["distortion_mm"].update(k1=0.5), r"distortion_mm\.k1: 0\.5 is not radial_mm\[0\]"),
        (lambda d: d["analytic"]["distortion_mm"].update(s4="x"), r"analytic\.distortion_mm\.s4: 'x' is not a number"),
        (lambda d: d["uncertainty"]["distortion_mm"].update(p2=-1.0), r"uncertainty: a negative sigma"),
        (lambda d: d["uncertainty"]["distortion_mm"].pop("k6"), r"missing key 'uncertainty\.distortion_mm\.k6'"),
        (lambda d: d.update(model="k7+tilt"), r"model: unknown lens model 'k7\+tilt'"),
        (lambda d: d.update(model=3), r"model: 3 is not a string"),
        (lambda d: d.update(model_selection=[1]), r"model_selection is not an object"),
        (
            lambda d: d["model_selection"]["candidates"][1].update(n_parameters=-2),
            r"model_selection\.candidates\[1\]\.n_parameters: -2 is not a count",
        ),
        (
            lambda d: d["model_selection"]["candidates"][0].update(cv_rms_px="x"),
            r"model_selection\.candidates\[0\]\.cv_rms_px: 'x' is not a number",
        ),
        (lambda d: d.update(tilt_evidence="tilt"), r"tilt_evidence is not an object"),
        (lambda d: d["tilt_evidence"].update(verdict=1), r"tilt_evidence\.verdict: 1 is not a string"),
        (lambda d: d.update(tilt_prior=[0, 3, 0.5]), r"tilt_prior is not an object"),
        (lambda d: d["tilt_prior"].update(sd_deg=-1.0), r"tilt_prior\.sd_deg: -1\.0 is negative"),
    ],
)
def test_a_bad_new_key_is_one_line_naming_it(tmp_path, edit, reason):
    doc = json.loads(
        json.dumps(
            _file(
                "rational+tangential+prism+tilt", model_selection=SELECTION, tilt_evidence=EVIDENCE, tilt_prior=PRIOR
            ).to_dict()
        )
    )
    edit(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=reason) as err:
        CalibrationFile.load(path)
    assert str(err.value).startswith(f"{path}: not a tiltcal calibration") and "\n" not in str(err.value)


def test_a_calibration_file_takes_the_sigma_of_every_parameter():
    with pytest.raises(ValueError, match=r"intrinsic_sigma: \(7,\) values, expected 17"):
        _file("k2+tilt", intrinsic_sigma=np.zeros(7))
    assert _file("k2+tilt", model="k1+tilt").model == lens_model("k1+tilt")  # a name is taken too


def test_the_tilt_prior_is_recorded_in_degrees():
    prior = GaussianPrior(("rho", "sigma"), (0.0, np.radians(3.0)), (np.radians(0.5),) * 2, 0.1)
    assert prior_record(prior) == {
        "rho_deg": 0.0,
        "sigma_deg": pytest.approx(3.0),
        "sd_deg": pytest.approx(0.5),
        "noise_px": 0.1,
    }
    uneven = GaussianPrior(("sigma",), (np.radians(3.0),), (np.radians(0.5),), 0.1)
    assert prior_record(uneven)["rho_deg"] is None and prior_record(None) is None


# --- OpenCV ---------------------------------------------------------------------------------------


def test_opencv_flags_of_each_part():
    assert opencv_flags("k2+tilt") == [
        "CALIB_FIX_ASPECT_RATIO",
        "CALIB_ZERO_TANGENT_DIST",
        "CALIB_FIX_K3",
        "CALIB_TILTED_MODEL",
    ]
    assert opencv_flags("k1") == ["CALIB_FIX_ASPECT_RATIO", "CALIB_ZERO_TANGENT_DIST", "CALIB_FIX_K2", "CALIB_FIX_K3"]
    assert opencv_flags("k3+tangential") == ["CALIB_FIX_ASPECT_RATIO"]
    assert opencv_flags("rational+tangential+prism+tilt") == [
        "CALIB_FIX_ASPECT_RATIO",
        "CALIB_RATIONAL_MODEL",
        "CALIB_THIN_PRISM_MODEL",
        "CALIB_TILTED_MODEL",
    ]
    for name in MODELS:  # every name is OpenCV's, in the order of its bits
        bits = [getattr(cv2, f) for f in opencv_flags(name)]
        assert bits == sorted(bits)


@pytest.mark.parametrize(
    "name", ["k1", "k2", "k3+tangential", "rational+tilt", "k2+prism+tilt", "rational+tangential+prism+tilt"]
)
def test_opencv_flags_free_exactly_the_models_coefficients(name):
    """cv2.calibrateCamera with the flags estimates the model's coefficients and holds every other at 0."""
    model = lens_model(name)
    truth = _camera("rational+tangential+prism+tilt", pixel_size_mm=(0.01, 0.0125))  # every coefficient
    d = planar_dataset(truth, n_views=12, noise_px=0.05, seed=2)
    obj = [d.points_w[d.view == v].astype(np.float32) for v in range(len(d.poses))]
    img = [d.pixels[d.view == v].astype(np.float32) for v in range(len(d.poses))]
    k0, _ = to_opencv(truth)  # the aspect ratio OpenCV holds is the camera matrix's
    flags = reduce(lambda a, b: a | b, (getattr(cv2, f) for f in opencv_flags(model)))
    _, k, dist, *_ = cv2.calibrateCamera(obj, img, d.image_size, k0.copy(), None, flags=flags)
    dist = dist.ravel()
    free = {n for n, c in zip(OPENCV_ORDER, dist) if c != 0}
    assert free == set(model.parameter_names) - {"lambda", "u0", "v0"}
    assert k[0, 0] / k[1, 1] == pytest.approx(k0[0, 0] / k0[1, 1], rel=1e-12)  # one focal length
    assert k[0, 1] == 0


def test_opencv_yaml_names_the_model_and_reproduces_the_projection(tmp_path):
    """The exported camera through cv2.projectPoints is tiltcal's, every coefficient and the tilt non-zero."""
    cf = _file("rational+tangential+prism+tilt")
    assert all(cf.intrinsics.value(n) != 0 for n in LENS_PARAMETER_NAMES)
    text = opencv_yaml(cf)
    fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    assert fs.getNode("lens_model").string() == "rational+tangential+prism+tilt"
    assert fs.getNode("calibration_flags").string() == " | ".join(opencv_flags(cf.model))
    k, dist = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    ext = fs.getNode("extrinsic_parameters").mat()
    assert dist.shape == (1, 14) and ext.shape == (2, 6)
    g = np.arange(0.0, 101.0, 10.0)
    pts = np.array([[x, y, z] for x in g for y in g for z in (0.0, 15.0)])
    for v, rec in enumerate(cf.views):
        ours = project(cf.intrinsics, rec.pose, pts)
        inside = np.all((ours > 0) & (ours < [640, 480]), axis=1)
        assert inside.sum() > 100
        theirs, _ = cv2.projectPoints(pts, ext[v, :3], ext[v, 3:], k, dist)
        assert np.max(np.abs(theirs.reshape(-1, 2)[inside] - ours[inside])) < 1e-9
    # the JSON's opencv block is the same camera, flags and all
    block = cf.to_dict()["opencv"]
    assert block["model"] == OPENCV_MODEL and block["flags"] == opencv_flags(cf.model)
    assert np.array_equal(np.array(block["dist_coeffs"]), dist.ravel())


def test_opencv_yaml_of_the_papers_model_has_its_flags():
    fs = cv2.FileStorage(opencv_yaml(_file("k2+tilt")), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    assert fs.getNode("calibration_flags").string() == (
        "CALIB_FIX_ASPECT_RATIO | CALIB_ZERO_TANGENT_DIST | CALIB_FIX_K3 | CALIB_TILTED_MODEL"
    )
    assert not fs.getNode("distortion_coefficients").mat().ravel()[[2, 3, 5, 6, 7, 8, 9, 10, 11]].any()


# --- the reports ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODELS)
def test_the_tables_show_every_parameter_of_the_model_and_no_other(name):
    model = lens_model(name)
    cf = _file(model)
    rows = intrinsic_rows(cf.intrinsics.vector(LENS_PARAMETER_NAMES), cf.intrinsics.pixel_size_mm, model)
    labels = [r[0] for r in rows]
    assert labels == ["focal length" if n == "lambda" else n for n in model.parameter_names]
    assert rows == intrinsic_rows(cf.intrinsics.vector(model.parameter_names), (0.01, 0.01), model)
    units = dict((r[0], r[2]) for r in rows)
    for n, unit in {"k3": "mm^-6", "k4": "mm^-2", "k6": "mm^-6", "p2": "mm^-1", "s2": "mm^-3", "s3": "mm^-1"}.items():
        assert units.get(n, unit) == unit
    table = format_table(cf)
    assert f"lens model {model.name}" in table.splitlines()[0]
    shown = {line.split()[0] for line in table.splitlines()[2:]}
    for n in DISTORTION_NAMES + ("rho", "sigma"):
        assert (n in shown) == (n in model.parameter_names), n
    page = html_page(cf)
    assert f'<td>lens model</td><td colspan="3">{model.name}</td>' in page
    for label, value, _ in rows:
        assert f"<td>{label}</td><td>{value:.8g}</td>" in page
    for n in DISTORTION_NAMES:
        assert (f"<td>{n}</td>" in page) == (n in model.parameter_names), n


def test_the_page_shows_the_tilt_evidence_and_the_model_selection():
    page = html_page(_file("k3+tangential+tilt", model_selection=SELECTION, tilt_evidence=EVIDENCE, tilt_prior=PRIOR))
    assert "Verdict: <b>tilt</b> (model k3+tilt): the data show a sensor tilt of 3.15 +- 0.12 deg." in page
    table = page.split("<h2>Lens model selection</h2>")[1].split("</table>")[0]
    assert "Chosen: <b>k3+tangential+tilt</b> by leave-one-view-out" in table
    cells = [re.findall(r"<td>(.*?)</td>", row) for row in table.split("<tr>")[2:]]
    assert cells == [
        ["k2+tangential+tilt", "21", "0.13100", "0.14200", ""],
        ["k3+tangential+tilt", "22", "0.12100", "0.12500", "chosen"],
        ["rational+tangential+tilt", "25", "0.12050", "", ""],
    ]
    assert "prior held the tilt near rho 0 deg, sigma 3 deg, sd 0.5 deg" in page
    plain = html_page(_file("k3+tangential+tilt"))  # none of them: nothing said
    assert "Verdict" not in plain and "model selection" not in plain and "prior" not in plain


def test_a_batch_summary_has_the_model_and_its_coefficients():
    from tiltcal.fleet.batch import SUMMARY_COLUMNS, summary_row

    cf = _file("rational+tangential+prism+tilt")
    row = summary_row(cf)
    assert set(row) <= set(SUMMARY_COLUMNS) and row["model"] == cf.model.name
    assert all(row[n] == cf.intrinsics.value(n) for n in DISTORTION_NAMES) and not math.isnan(row["k6"])


def test_views_keep_their_pose():
    cf = _file("k1")
    back = CalibrationFile.from_dict(json.loads(json.dumps(cf.to_dict())))
    for a, b in zip(cf.views, back.views):
        assert isinstance(b.pose, Pose) and np.allclose(a.pose.vector(), b.pose.vector(), rtol=0, atol=0)


def test_a_calibration_with_a_tilt_prior_records_it():
    d = multiview_dataset(paper_camera(), n_views=4, noise_px=0.1, seed=3, corners=11)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, model="k2+tilt", tilt_prior=(0, 4, 0.5))
    doc = json.loads(json.dumps(CalibrationFile.from_calibration(cal).to_dict()))
    prior = doc["tilt_prior"]
    assert prior["rho_deg"] == 0 and prior["sigma_deg"] == pytest.approx(4.0) and prior["sd_deg"] == pytest.approx(0.5)
    assert prior["noise_px"] == pytest.approx(cal.tilt_prior.noise_px) and doc["model_selection"] is None
    assert CalibrationFile.from_dict(doc).tilt_prior == prior
