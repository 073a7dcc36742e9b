"""The rig JSON (formats/rig_file.py), its OpenCV stereo keys and export, and the rig's point tables."""

import json

import cv2
import numpy as np
import pytest
from tests.conftest import same_document

from tiltcal.base.errors import InputError
from tiltcal.formats.export import stereo_yaml
from tiltcal.formats.rig_file import RigFile, opencv_stereo
from tiltcal.formats.rig_points_csv import read_rig_pixels
from tiltcal.model.camera import Pose, to_opencv
from tiltcal.sim.rig import point_sets, stereo_piv_rig
from tiltcal.solve.pipeline import CalibrationOptions
from tiltcal.solve.rig import calibrate_rig


@pytest.fixture(scope="module")
def scene():
    return stereo_piv_rig(seed=5)


@pytest.fixture(scope="module")
def rig_file(scene):
    named = CalibrationOptions(model="k2+tilt")
    rig = calibrate_rig(point_sets(scene), (0.0055, 0.0055), [scene.image_size] * 2, scene.names, named)
    return RigFile.from_rig(rig, 1.5)


def test_the_document_reads_back_as_written(rig_file, tmp_path):
    doc = rig_file.to_dict()
    assert doc["schema"] == "tiltcal-rig/1"
    assert [c["name"] for c in doc["cameras"]] == ["cam0", "cam1"]
    path = tmp_path / "rig.json"
    rig_file.save(path)
    again = RigFile.load(path)
    assert same_document(json.loads(json.dumps(again.to_dict())), json.loads(path.read_text()))


def test_every_camera_holds_a_calibration_files_keys(rig_file):
    doc = rig_file.to_dict()
    single = set(rig_file.cameras[0].calibration.to_dict())
    for cam in doc["cameras"]:
        assert single <= set(cam) and {"name", "rig_pose", "noise_px"} <= set(cam)
    assert doc["cameras"][0]["rig_pose"]["rvec"] == [0.0, 0.0, 0.0]
    assert doc["baseline_mm"]["cam1"] == pytest.approx(np.linalg.norm(doc["cameras"][1]["rig_pose"]["tvec_mm"]))


def test_opencv_stereo_is_what_stereo_calibrate_returns(scene):
    """E and F of stereoCalibrate's own R, T (the shared views' noise-free corners, the true intrinsics fixed) are
    what opencv_stereo makes of that pose."""
    (k1, d1), (k2, d2) = (to_opencv(i) for i in scene.intrinsics)
    a, b = scene.captures
    obj, img1, img2 = [], [], []
    for v in np.intersect1d(a.view, b.view):
        pa, pb = a.points_w[a.view == v], b.points_w[b.view == v]
        common = [i for i, p in enumerate(pa) if np.any(np.all(np.abs(pb - p) < 1e-9, axis=1))]
        obj.append(pa[common].astype(np.float32))
        for img, cam, k, d in ((img1, a, k1, d1), (img2, b, k2, d2)):
            pose = cam.poses[v]
            img.append(cv2.projectPoints(pa[common], np.array(pose.rvec), np.array(pose.tvec_mm), k, d)[0]
                       .astype(np.float32))
    res = cv2.stereoCalibrate(obj, img1, img2, k1, d1, k2, d2, scene.image_size, flags=cv2.CALIB_FIX_INTRINSIC)
    r, t, e, f = res[5:9]
    ours = opencv_stereo(k1, k2, Pose.from_arrays(cv2.Rodrigues(r)[0], t))
    np.testing.assert_allclose(ours["R"], r, atol=1e-12)
    np.testing.assert_allclose(ours["T"], t, atol=1e-12)
    np.testing.assert_allclose(ours["E"], e, atol=1e-9 * np.abs(e).max())
    np.testing.assert_allclose(ours["F"], f, atol=1e-9 * np.abs(f).max())


def test_the_stereo_export_reads_in_opencv(rig_file, tmp_path):
    path = tmp_path / "stereo.yml"
    path.write_text(stereo_yaml(rig_file, 0, 1))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    k2, d2 = to_opencv(rig_file.cameras[1].calibration.intrinsics)
    np.testing.assert_allclose(fs.getNode("M2").mat(), k2)
    np.testing.assert_allclose(fs.getNode("D2").mat().ravel(), d2)
    stereo = rig_file.opencv_stereo(1)
    for key in ("R", "T", "E", "F"):
        np.testing.assert_allclose(fs.getNode(key).mat(), stereo[key])
    p2 = fs.getNode("P2").mat()
    assert p2.shape == (3, 4) and fs.getNode("Q").mat().shape == (4, 4)
    assert fs.getNode("camera_2").string() == "cam1"


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("cameras"), "missing key 'cameras'"),
        (lambda d: d.update(schema="tiltcal-calibration/1"), "schema"),
        (lambda d: d["cameras"].pop(), "a rig has two or more"),
        (lambda d: d["cameras"][1].update(name="cam0"), "share a name"),
        (lambda d: d["cameras"][1]["rig_pose"].update(rvec=[1, 2]), r"cameras\[1\].rig_pose.rvec"),
        (lambda d: d["cameras"][1].pop("focal_length_mm"), r"cameras\[1\]"),
        (lambda d: d["covariance"].update(matrix=[[1.0]]), "covariance.matrix"),
        (lambda d: d["covariance"]["parameters"].reverse(), "covariance.parameters"),
        (lambda d: d["target_poses"]["0"].update(tvec_mm=[0, 0, 1e300]), r"target_poses.0.tvec_mm"),
    ],
)
def test_a_bad_document_is_one_line_naming_the_key(rig_file, tmp_path, edit, message):
    doc = json.loads(json.dumps(rig_file.to_dict()))
    edit(doc)
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=message) as info:
        RigFile.load(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(
    "text, message",
    [
        ("point,camera,u\n0,cam0,1\n", "missing v"),
        ("point,camera,u,v\n", "no pixel rows"),
        ("point,camera,u,v\n0,cam9,1,2\n0,cam1,1,2\n", "data row 1: no camera 'cam9'"),
        ("point,camera,u,v\n0,0,1,x\n0,1,1,2\n", "data row 1: u, v must be numbers"),
        ("point,camera,u,v\n0,0,1,2\n0,1,1,5000\n", "data row 2: pixel .* outside camera cam1"),
        ("point,camera,u,v\n0,0,1,2\n0,0,3,4\n", "data row 2: point '0' in camera cam0 a second time"),
        ("point,camera,u,v\n0,0,1,2\n0,1,3,4\n1,0,5,6\n", "point '1' is seen by one camera only"),
    ],
)
def test_a_bad_pixels_csv_names_the_row(rig_file, tmp_path, text, message):
    path = tmp_path / "pixels.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_rig_pixels(path, rig_file)


def test_cameras_by_name_or_index(rig_file, tmp_path):
    path = tmp_path / "pixels.csv"
    path.write_text("camera,point,v,u,extra\ncam1,a,10,20,x\n0,a,30,40,y\n")
    px = read_rig_pixels(path, rig_file)
    assert px.point_ids == ("a",) and px.camera.tolist() == [1, 0]
    np.testing.assert_array_equal(px.pixels, [[20, 10], [40, 30]])
