"""``tiltcal rig calibrate / triangulate / export``, ``report RIG.json`` and ``simulate --rig`` end to end."""

import csv
import json

import cv2
import numpy as np
import pytest

from tiltcal.cli.main import main

PITCH = ["--pixel-size", "0.0055", "0.0055", "--image-size", "1280", "1024"]


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


@pytest.fixture(scope="module")
def piv(tmp_path_factory):
    """A simulated stereo PIV rig (simulate --rig 2) calibrated by the CLI with the truth's model named."""
    d = tmp_path_factory.mktemp("rig")
    assert main(["simulate", "--rig", "2", "--seed", "4", "--output", str(d / "sim")]) == 0
    sim = d / "sim"
    rig = d / "rig.json"
    args = ["rig", "calibrate", str(sim / "cam0.csv"), str(sim / "cam1.csv"), *PITCH, "--model", "k2+tilt"]
    assert main(args + ["-o", str(rig)]) == 0  # the cameras named as the CSVs: cam0, cam1
    return sim, rig, json.loads((sim / "truth.json").read_text())


def test_the_rig_against_its_truth(piv):
    sim, rig_path, truth = piv
    rig = json.loads(rig_path.read_text())
    assert rig["schema"] == "tiltcal-rig/1" and [c["name"] for c in rig["cameras"]] == ["cam0", "cam1"]
    pose, true = rig["cameras"][1]["rig_pose"], truth["cameras"][1]["rig_pose"]
    for key, sig in (("rvec", "rvec_sigma"), ("tvec_mm", "tvec_sigma_mm")):
        z = (np.array(pose[key]) - true[key]) / np.array(pose[sig])
        assert np.all(np.abs(z) < 4), (key, z)
    for cam, t in zip(rig["cameras"], truth["cameras"]):
        assert abs(cam["focal_length_mm"] - t["focal_length_mm"]) < 4 * cam["uncertainty"]["focal_length_mm"]
        assert abs(cam["tilt_deg"]["sigma"] - t["tilt_deg"]["sigma"]) < 4 * cam["uncertainty"]["tilt_deg"]["sigma"]
    assert set(rig["target_poses"]) == set(truth["target_poses"])
    stereo = rig["opencv_stereo"]["cam1"]
    np.testing.assert_allclose(stereo["R"], cv2.Rodrigues(np.array(pose["rvec"]))[0])


def test_triangulated_points_against_the_truth(piv, tmp_path, capsys):
    sim, rig, _ = piv
    out = tmp_path / "points.csv"
    assert main(["rig", "triangulate", str(rig), str(sim / "pixels.csv"), "-o", str(out)]) == 0
    rows = _rows(out)
    assert rows[0] == ["point", "x_mm", "y_mm", "z_mm", "sigma_mm", "rms_px", "n_cameras", "sigma_pixels_mm",
                       "sigma_rig_mm", "p_value"]
    truth = {r[0]: np.array(r[1:4], float) for r in _rows(sim / "points_truth.csv")[1:]}
    xyz = np.array([r[1:4] for r in rows[1:]], float)
    err = np.linalg.norm(xyz - np.array([truth[r[0]] for r in rows[1:]]), axis=1)
    sigma = np.array([r[4] for r in rows[1:]], float)
    # one rig: its error is shared by every point, the ratio is about one draw
    assert 0.1 < np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(sigma**2)) < 2.5
    assert "1000 points from 2000 pixels" in capsys.readouterr().out
    parts = np.array([r[7:9] for r in rows[1:]], float)
    np.testing.assert_allclose(np.hypot(parts[:, 0], parts[:, 1]), sigma, rtol=1e-9)
    p = np.array([r[9] for r in rows[1:]], float)
    assert 0.3 < np.mean(p < 0.5) < 0.7  # uniform under the right noise: the simulated pixels' 0.1 px


def test_wrong_correspondences_are_named(piv, tmp_path, capsys):
    sim, rig, _ = piv
    rows = _rows(sim / "pixels.csv")
    a, b = rows[2], rows[4]  # points 0 and 1 in camera cam1: their pixels swapped
    rows[2], rows[4] = [a[0], a[1], *b[2:]], [b[0], b[1], *a[2:]]
    with open(tmp_path / "pixels.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    out = tmp_path / "points.csv"
    assert main(["rig", "triangulate", str(rig), str(tmp_path / "pixels.csv"), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "2 points reproject beyond their pixel noise" in err, err
    assert main(["rig", "triangulate", str(rig), str(sim / "pixels.csv"), "--pixel-noise", "0.01", "-o", str(out)]) == 1
    assert "reproject beyond their pixel noise" in capsys.readouterr().err


def test_the_stereo_export_and_the_report(piv, tmp_path):
    sim, rig, _ = piv
    yml = tmp_path / "stereo.yml"
    assert main(["rig", "export", str(rig), "--cameras", "cam1,0", "-o", str(yml)]) == 0
    fs = cv2.FileStorage(str(yml), cv2.FILE_STORAGE_READ)
    assert fs.getNode("camera_1").string() == "cam1"
    r = fs.getNode("R").mat()
    doc = json.loads(rig.read_text())
    np.testing.assert_allclose(r, cv2.Rodrigues(np.array(doc["cameras"][1]["rig_pose"]["rvec"]))[0].T, atol=1e-12)
    out = tmp_path / "report"
    assert main(["report", str(rig), str(sim / "cam0.csv"), str(sim / "cam1.csv"), "-q", "-o", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"index.html", "rig.png", "camera_1", "camera_2"}
    assert (out / "camera_2" / "residual_scatter.png").stat().st_size > 0
    assert "cam1" in (out / "index.html").read_text()


@pytest.mark.parametrize(
    "args, message",
    [
        (["rig", "calibrate", "{sim}/cam0.csv", *PITCH, "-o", "{tmp}/r.json"], "two points CSVs or more"),
        (["rig", "calibrate", "{sim}/cam0.csv", "{sim}/cam1.csv", *PITCH, "--names", "a", "-o", "{tmp}/r.json"],
         "--names gives 1 names for 2"),
        (["rig", "calibrate", "{sim}/cam0.csv", "{tmp}/other.csv", *PITCH, "--model", "k2+tilt", "-o", "{tmp}/r.json"],
         "other.csv: camera other shares no view label with any other camera"),
        (["rig", "triangulate", "{rig}", "{sim}/cam0.csv", "-o", "{tmp}/p.csv"], "missing point"),
        (["rig", "export", "{rig}", "--cameras", "cam0,x", "-o", "{tmp}/s.yml"], "no camera 'x'"),
        (["rig", "export", "{sim}/truth.json", "-o", "{tmp}/s.yml"], "not a tiltcal rig"),
        (["report", "{rig}", "{sim}/cam1.csv", "{sim}/cam0.csv", "-o", "{tmp}/rep"], "camera cam0: not its points"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(piv, tmp_path, capsys, args, message):
    sim, rig, _ = piv
    other = _rows(sim / "cam1.csv")
    with open(tmp_path / "other.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([other[0]] + [[f"x{r[0]}", *r[1:]] for r in other[1:]])
    filled = [a.format(sim=sim, tmp=tmp_path, rig=rig) for a in args]
    assert main(filled) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not any(p.name in ("r.json", "p.csv", "s.yml", "rep") for p in tmp_path.iterdir())


def test_a_label_for_two_poses_is_refused_naming_the_view(piv, tmp_path, capsys):
    sim, _, _ = piv
    rows = _rows(sim / "cam1.csv")
    swap = {"3": "6", "6": "3"}  # camera 1's images of poses 3 and 6 under each other's label
    with open(tmp_path / "cam1.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([rows[0]] + [[swap.get(r[0], r[0]), *r[1:]] for r in rows[1:]])
    args = ["rig", "calibrate", str(sim / "cam0.csv"), str(tmp_path / "cam1.csv"), *PITCH, "--model", "k2+tilt"]
    assert main(args + ["-o", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err
    assert "view '3'" in err or "view '6'" in err, err
    assert "one label for two target poses" in err and not (tmp_path / "r.json").exists()


def test_rig_calibrate_has_no_flat_target_or_tilt_prior(capsys):
    # the rig fits neither a board warp nor a tilt prior: the options are not offered rather than ignored
    for flag in (["--flat-target"], ["--tilt-prior", "0", "5", "1"]):
        with pytest.raises(SystemExit) as exc:
            main(["rig", "calibrate", "a.csv", "b.csv", "--pixel-size", "1", "1", "-o", "r.json", *flag])
        assert exc.value.code == 2
        assert "unrecognized arguments" in capsys.readouterr().err


@pytest.mark.parametrize("edit, key", [
    (lambda d: d["cameras"][1].update(noise_px=0.0), "cameras[1].noise_px"),
    (lambda d: d["cameras"][0]["rig_pose"].update(tvec_mm=[100.0, 0.0, 0.0]), "cameras[0].rig_pose"),
    (lambda d: d["cameras"][1]["rig_pose"].update(tvec_mm=[0.0, 0.0, 0.0]), "cameras[1].rig_pose.tvec_mm"),
    (lambda d: d["covariance"].update(matrix=(np.array(d["covariance"]["matrix"]) * 1e300).tolist()),
     "covariance.matrix"),
])
def test_a_rig_file_edited_out_of_range_is_refused_by_key(piv, tmp_path, capsys, edit, key):
    sim, rig, _ = piv
    doc = json.loads(rig.read_text())
    edit(doc)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    for args in (["rig", "triangulate", str(bad), str(sim / "pixels.csv"), "-o", str(tmp_path / "o.csv")],
                 ["rig", "export", str(bad), "-o", str(tmp_path / "o.yml")]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and key in err and "Traceback" not in err, err
    assert not (tmp_path / "o.csv").exists() and not (tmp_path / "o.yml").exists()


def test_one_cameras_points_twice_is_refused_and_a_single_shared_view_is_warned_of(piv, tmp_path, capsys):
    sim, _, _ = piv
    cam0 = str(sim / "cam0.csv")
    assert main(["rig", "calibrate", cam0, cam0, *PITCH, "--names", "a,b", "-o", str(tmp_path / "r.json")]) == 2
    assert "the same pixels in the same views" in capsys.readouterr().err
    rows = _rows(sim / "cam1.csv")
    first = rows[1][0]
    one = tmp_path / "one.csv"  # camera 1 shares only its first view's label with camera 0
    with open(one, "w", newline="") as fh:
        csv.writer(fh).writerows([rows[0]] + [[r[0] if r[0] == first else f"b{r[0]}", *r[1:]] for r in rows[1:]])
    assert main(["rig", "calibrate", cam0, str(one), *PITCH, "--model", "k2+tilt", "-o", str(tmp_path / "r.json")]) == 0
    assert f"share one view only with the others ('{first}')" in capsys.readouterr().err


def test_report_of_a_broken_rig_file_says_what_is_wrong(piv, tmp_path, capsys):
    sim, rig, _ = piv
    cut = tmp_path / "cut.json"
    cut.write_text(rig.read_text()[:500])
    assert main(["report", str(cut), str(sim / "cam0.csv"), str(sim / "cam1.csv"), "-o", str(tmp_path / "rep")]) == 2
    assert "not a JSON file" in capsys.readouterr().err


def test_the_stereo_files_rectify_flags_are_the_integer_given_to_opencv(piv, tmp_path):
    _, rig, _ = piv
    out = tmp_path / "s.yml"
    assert main(["rig", "export", str(rig), "-o", str(out)]) == 0
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert int(fs.getNode("rectify_flags").real()) == cv2.CALIB_ZERO_DISPARITY
