"""OpenCV calibration files read back: ``tiltcal.read_opencv``, ``OpenCVCalibration`` and ``tiltcal import-opencv``."""

import json
import math

import cv2
import numpy as np
import pytest

import tiltcal
from tiltcal.base.errors import InputError
from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile, ViewRecord
from tiltcal.formats.opencv_file import OpenCVCalibration, implied_model, read_camera_file
from tiltcal.formats.points_csv import write_points_csv
from tiltcal.model.camera import Intrinsics, Pose, from_opencv, project_lens, to_opencv
from tiltcal.model.parameters import LENS_PARAMETER_NAMES
from tiltcal.sim.simulate import paper_dataset

SIZE = (640, 480)
K = np.array([[812.5, 0.0, 318.25], [0.0, 800.0, 243.5], [0.0, 0.0, 1.0]])  # fx != fy
COEFFICIENTS = np.array(
    [-0.21, 0.08, 1.2e-3, -8e-4, -0.013, 0.02, -0.011, 0.004, 2e-3, -1e-3, 1.5e-3, 5e-4, 0.03, -0.02]
)  # OpenCV's order k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tauX tauY


def _every_coefficient_camera() -> Intrinsics:
    return Intrinsics(
        8.4, (321.5, 238.25), 2.1e-3, -1.3e-5, np.radians(-1.5), np.radians(4.0), (0.01, 0.0101),
        k3=2e-8, k4=1e-4, k5=-2e-7, k6=3e-9, p1=1e-4, p2=-2e-4, s1=3e-5, s2=-1e-7, s3=2e-5, s4=4e-8,
    )


def _file(intr: Intrinsics, views=()) -> CalibrationFile:
    sig = np.full(len(LENS_PARAMETER_NAMES), 0.5)
    return CalibrationFile("grac", SIZE, intr, sig, 0.11, 100, tuple(views), model="rational+tangential+prism+tilt")


def _write_fs(path, fmt=cv2.FILE_STORAGE_FORMAT_YAML, **nodes):
    """A file written by cv2.FileStorage itself (its text: tiltcal never lets OpenCV open a path it reads)."""
    fs = cv2.FileStorage(".yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | fmt)
    for key, value in nodes.items():
        fs.write(key, value)
    path.write_text(fs.releaseAndGetString())
    return path


def _assert_same_intrinsics(got: Intrinsics, want: Intrinsics, rtol=1e-12):
    np.testing.assert_allclose(got.vector(LENS_PARAMETER_NAMES), want.vector(LENS_PARAMETER_NAMES), rtol=rtol, atol=0)
    np.testing.assert_allclose(got.pixel_size_mm, want.pixel_size_mm, rtol=rtol, atol=0)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A calibration JSON of the simulated paper camera, from ``tiltcal calibrate``, and its OpenCV export."""
    folder = tmp_path_factory.mktemp("opencv")
    data = paper_dataset(noise_px=0.1, seed=3)
    cal = tiltcal.calibrate(data.points_w, data.pixels, data.view, data.intrinsics.pixel_size_mm, data.image_size)
    cam = folder / "cam.json"
    CalibrationFile.from_calibration(cal).save(cam)
    yml = folder / "cam.yml"
    assert main(["export", str(cam), "--format", "opencv-yaml", "-o", str(yml)]) == 0
    return cam, yml


def test_export_then_import_is_the_same_calibration(calibrated, tmp_path, capsys):
    cam, yml = calibrated
    back = tmp_path / "back.json"
    capsys.readouterr()
    assert main(["import-opencv", str(yml), "-o", str(back)]) == 0  # the pitch from the file's pixel_size_mm
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and "model k2+tilt" in out and "k1, k2, rho, sigma" in out and str(back) in out
    a, b = CalibrationFile.load(cam), CalibrationFile.load(back)
    _assert_same_intrinsics(b.intrinsics, a.intrinsics)
    assert b.image_size == a.image_size and b.method == "opencv" and b.model == a.model
    assert b.rms_px == pytest.approx(a.rms_px, rel=1e-12) and np.isnan(b.intrinsic_sigma).all()
    assert len(b.views) == len(a.views)
    for va, vb in zip(a.views, b.views):
        np.testing.assert_allclose(vb.pose.vector(), va.pose.vector(), rtol=1e-12, atol=1e-15)
        assert vb.rms_px == pytest.approx(va.rms_px, rel=1e-12)
    given = tmp_path / "given.json"
    assert main(["import-opencv", str(yml), "--pixel-size", "0.01", "0.01", "-o", str(given)]) == 0
    _assert_same_intrinsics(CalibrationFile.load(given).intrinsics, a.intrinsics)


def test_every_coefficient_survives_export_and_import(tmp_path):
    intr = _every_coefficient_camera()
    views = [ViewRecord("0", 10, Pose((0.1, -0.2, 0.05), (3.0, -4.0, 150.0)), 0.1)]
    cam = tmp_path / "cam.json"
    _file(intr, views).save(cam)
    yml = tmp_path / "cam.yml"
    assert main(["export", str(cam), "--format", "opencv-yaml", "-o", str(yml)]) == 0
    cf = tiltcal.read_opencv(yml, intr.pixel_size_mm)
    _assert_same_intrinsics(cf.intrinsics, intr)
    assert cf.model.name == "rational+tangential+prism+tilt"
    assert implied_model(cf.intrinsics)[0] == "rational+tangential+prism+tilt"
    back = tmp_path / "back.json"
    cf.save(back)
    _assert_same_intrinsics(CalibrationFile.load(back).intrinsics, intr)


@pytest.mark.parametrize("n", [4, 5, 8, 12, 14])
def test_opencv_files_of_every_coefficient_count_import_and_project_as_opencv(n, tmp_path, capsys):
    d = COEFFICIENTS[:n].reshape(1, n)
    yml = _write_fs(tmp_path / "cv.yml", camera_matrix=K, distortion_coefficients=d, image_width=640, image_height=480)
    out = tmp_path / "cam.json"
    assert main(["import-opencv", str(yml), "--pixel-size", "0.01", "0.01", "-o", str(out)]) == 0
    std = capsys.readouterr()
    expected = {4: "k2+tangential", 5: "k3+tangential", 8: "rational+tangential", 12: "rational+tangential+prism",
                14: "rational+tangential+prism+tilt"}[n]
    assert f"model {expected} " in std.out
    assert "aspect ratio" in std.err and std.err.count("\n") == 1  # fx != fy: sx comes from the camera matrix
    cf = CalibrationFile.load(out)
    assert cf.image_size == SIZE and cf.views == () and math.isnan(cf.rms_px)
    assert cf.intrinsics.pixel_size_mm[0] == pytest.approx(800.0 * 0.01 / 812.5, rel=1e-15)
    rays = np.column_stack([np.random.default_rng(n).uniform(-0.3, 0.3, (200, 2)), np.ones(200)])
    ocv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, d)
    np.testing.assert_allclose(project_lens(cf.intrinsics, rays), ocv.reshape(-1, 2), atol=1e-8)


@pytest.mark.parametrize("fmt", [cv2.FILE_STORAGE_FORMAT_XML, cv2.FILE_STORAGE_FORMAT_JSON])
def test_xml_and_json_and_the_other_key_names(fmt, tmp_path):
    path = _write_fs(tmp_path / "cv.txt", fmt, K=K, D=COEFFICIENTS[:5], image_size=np.array([640, 480]))
    cal = OpenCVCalibration.read(path)
    assert cal.image_size == SIZE and cal.dist_coeffs.shape == (5,)
    _assert_same_intrinsics(cal.to_intrinsics((0.01, 0.01)), from_opencv(K, COEFFICIENTS[:5], (0.01, 0.01)), 0)
    assert isinstance(read_camera_file(path), OpenCVCalibration)  # OpenCV's JSON is not tiltcal's


def test_ros_camera_info_and_plain_lists(tmp_path):
    ros = tmp_path / "ros.yaml"
    ros.write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: cam\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_model: plumb_bob\n"
        "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0.1, -0.2, 0, 0, 0.01]\n"
    )
    cf = tiltcal.read_opencv(ros, (0.005, 0.005))
    assert cf.intrinsics.focal_length_mm == 2.5 and cf.image_size == SIZE
    assert cf.intrinsics.k1 == pytest.approx(0.1 / 2.5**2, rel=1e-15)
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"cameraMatrix": K.tolist(), "distCoeffs": COEFFICIENTS[:4].tolist()}))
    cal = OpenCVCalibration.read(plain)
    assert cal.image_size is None and np.array_equal(cal.camera_matrix, K)
    with pytest.raises(InputError, match="no image size"):
        cal.to_calibration_file((0.01, 0.01))
    assert cal.to_calibration_file((0.01, 0.01), SIZE).image_size == SIZE


def test_a_tiltcal_json_is_told_from_an_opencv_file(calibrated):
    cam, yml = calibrated
    assert isinstance(read_camera_file(cam), CalibrationFile)
    assert isinstance(read_camera_file(yml), OpenCVCalibration)


def _yaml_text(**nodes) -> str:
    fs = cv2.FileStorage(".yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    for key, value in nodes.items():
        fs.write(key, value)
    return fs.releaseAndGetString()


SKEW = np.array([[800.0, 2.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
D5 = np.zeros((1, 5))
BAD_FILES = {
    "no camera matrix": (_yaml_text(distortion_coefficients=D5), "no camera_matrix"),
    "no distortion": (_yaml_text(camera_matrix=K), "no distortion_coefficients"),
    "camera matrix 2 x 3": (
        _yaml_text(camera_matrix=K[:2], distortion_coefficients=D5), "camera_matrix: expected 3 x 3, got 2 x 3"
    ),
    "skew": (_yaml_text(camera_matrix=SKEW, distortion_coefficients=D5), "camera_matrix: camera matrix has skew"),
    "6 coefficients": (_yaml_text(camera_matrix=K, distortion_coefficients=np.zeros(6)), "6 coefficients"),
    "NaN": (_yaml_text(camera_matrix=K * np.nan, distortion_coefficients=D5), "camera_matrix: a NaN"),
    "negative focal length": (_yaml_text(camera_matrix=-K, distortion_coefficients=D5), "camera_matrix"),
    "text": ("camera_matrix: abc\ndistortion_coefficients: [0, 0, 0, 0]\n", "camera_matrix: 'abc' is not a number"),
    "width only": (_yaml_text(camera_matrix=K, distortion_coefficients=D5, image_width=640), "image_width without"),
    "extrinsics V x 5": (
        _yaml_text(camera_matrix=K, distortion_coefficients=D5, extrinsic_parameters=np.zeros((2, 5))),
        "extrinsic_parameters: expected V x 6",
    ),
    "two camera matrices": (_yaml_text(camera_matrix=K, K=2 * K, D=D5), "camera_matrix and K differ"),
    "bad lens model": (_yaml_text(K=K, D=D5, lens_model="k9"), "lens_model: unknown lens model"),
    "lens model without a coefficient": (
        _yaml_text(K=K, D=np.array([0.1, 0.0, 0.0, 0.0, 0.2]), lens_model="k2"), "lens_model: model k2 has no k3"
    ),
    "unparsable": ("camera_matrix: [1, 2\n", "not a YAML, XML or JSON file OpenCV reads (line 1"),
    "not a map": ("[1, 2, 3]\n", "top level is not a map"),
    "empty": ("", "empty"),
    "binary": ("\x00\x01\x02", "binary"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_are_one_line_naming_the_file_exit_2_and_nothing_written(case, tmp_path, capfd):
    text, reason = BAD_FILES[case]
    path = tmp_path / "bad.yml"
    path.write_text(text, encoding="latin-1")
    out = tmp_path / "cam.json"
    assert main(["import-opencv", str(path), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480",
                 "-o", str(out)]) == 2
    err = capfd.readouterr().err  # the file descriptor's: OpenCV, were it to print, would print there
    assert err.startswith(f"tiltcal: error: {path}: ") and err.count("\n") == 1, err
    assert reason in err, err
    assert not out.exists() and sorted(tmp_path.iterdir()) == [path]


def test_not_a_file_and_missing_pitch_or_size(tmp_path, capfd):
    out = tmp_path / "cam.json"
    for target, reason in [(tmp_path, "a folder, not a file"), (tmp_path / "nope.yml", "No such file")]:
        assert main(["import-opencv", str(target), "--pixel-size", "0.01", "0.01", "-o", str(out)]) == 2
        err = capfd.readouterr().err
        assert err.startswith(f"tiltcal: error: {target}: ") and reason in err and err.count("\n") == 1
    bare = _write_fs(tmp_path / "bare.yml", camera_matrix=K, distortion_coefficients=D5)
    assert main(["import-opencv", str(bare), "--pixel-size", "0.01", "0.01", "-o", str(out)]) == 2
    assert "--image-size" in capfd.readouterr().err
    assert main(["import-opencv", str(bare), "--image-size", "640", "480", "-o", str(out)]) == 2
    assert "--pixel-size" in capfd.readouterr().err
    sized = _write_fs(tmp_path / "sized.yml", camera_matrix=K, distortion_coefficients=D5, image_width=640,
                      image_height=480)
    args = ["import-opencv", str(sized), "--pixel-size", "0.01", "0.01", "--image-size", "800", "600", "-o", str(out)]
    assert main(args) == 2
    assert "the file says 640 x 480" in capfd.readouterr().err
    assert main(["import-opencv", str(sized), "--pixel-size", "0.01", "0.01", "-o", str(sized)]) == 2
    assert "is also an input" in capfd.readouterr().err
    assert not out.exists()


def test_to_opencv_and_back_through_a_file_is_exact_to_rounding(tmp_path):
    """The array functions and the file agree: ``to_opencv`` written by OpenCV, read by ``read_opencv``."""
    intr = _every_coefficient_camera()
    k, d = to_opencv(intr)
    path = _write_fs(tmp_path / "cv.yml", camera_matrix=k, distortion_coefficients=d.reshape(1, 14),
                     image_width=640, image_height=480)
    _assert_same_intrinsics(tiltcal.read_opencv(path, intr.pixel_size_mm).intrinsics, intr)


def test_report_of_an_imported_calibration_says_why_it_cannot(calibrated, tmp_path, capsys):
    """No points, residuals or sigmas: the refusal says so, not that the point counts differ."""
    _, yml = calibrated
    back, csv = tmp_path / "back.json", tmp_path / "points.csv"
    data = paper_dataset(noise_px=0.1, seed=3)
    write_points_csv(csv, ["0"], data.view, data.points_w, data.pixels)
    assert main(["import-opencv", str(yml), "-o", str(back)]) == 0
    capsys.readouterr()
    assert main(["report", str(back), str(csv), "-o", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "imported from OpenCV" in err and "is not the points CSV" not in err
    assert "tiltcal compare" in err and not (tmp_path / "rep").exists()
