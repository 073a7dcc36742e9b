"""``tiltcal laser calibrate`` / ``laser measure`` and ``simulate --laser`` end to end, and their bad input."""

import csv
import json

import numpy as np
import pytest

from tiltcal.cli.main import main


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


@pytest.fixture(scope="module")
def sensor(tmp_path_factory):
    """A simulated profile sensor (simulate --laser) and its camera calibrated by the CLI."""
    d = tmp_path_factory.mktemp("laser")
    assert main(["simulate", "--laser", "--seed", "3", "--output", str(d / "sim")]) == 0
    sim = d / "sim"
    cam = d / "cam.json"
    args = ["calibrate", str(sim / "points.csv"), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]
    assert main(args + ["--model", "k2+tilt", "-o", str(cam)]) == 0
    truth = json.loads((sim / "truth.json").read_text())
    return sim, cam, truth


def _plane(sensor, tmp_path, *extra):
    sim, cam, _ = sensor
    out = tmp_path / "plane.json"
    rc = main(["laser", "calibrate", str(cam), str(sim / "laser.csv"), "-o", str(out), *extra])
    return rc, out


@pytest.mark.parametrize("method", ["joint", "two-step"])
def test_calibrate_and_measure_against_the_truth(sensor, tmp_path, method, capsys):
    sim, cam, truth = sensor
    rc, plane_path = _plane(sensor, tmp_path, "--method", method)
    assert rc == 0
    plane = json.loads(plane_path.read_text())
    assert plane["method"] == method and (plane["two_step"] is None) == (method == "two-step")
    n, n_true = np.array(plane["plane"]["normal"]), np.array(truth["sheet"]["normal"])
    angle = np.degrees(np.arccos(min(1.0, n @ n_true)))
    assert angle < 4 * plane["uncertainty"]["normal_deg"]
    assert abs(plane["plane"]["distance_mm"] - truth["sheet"]["distance_mm"]) < 4 * plane["uncertainty"]["distance_mm"]
    assert 0.08 < plane["noise_px"] < 0.12  # 0.1 px simulated
    assert len(plane["views"]) == 10 and all(v["board_sheet_angle_deg"] > 10 for v in plane["views"])
    out = tmp_path / "points.csv"
    assert main(["laser", "measure", str(cam), str(plane_path), str(sim / "profile.csv"), "-o", str(out)]) == 0
    rows = _rows(out)
    assert rows[0] == ["point", "u", "v", "x_mm", "y_mm", "z_mm", "sigma_mm"]
    profile = _rows(sim / "profile.csv")
    assert [r[:3] for r in rows[1:]] == profile[1:]  # passed through, in the input's order
    xyz = np.array([[float(x) for x in r[3:6]] for r in rows[1:]])
    sigma = np.array([float(r[6]) for r in rows[1:]])
    err = np.linalg.norm(xyz - np.array(truth["profile_mm"]), axis=1)
    # one calibration: its error is common to the points, so the ratio is one draw of a 3-dof quantity
    assert 0.1 < np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(sigma**2)) < 2.5


def test_measured_points_lie_on_the_sheet_and_reproject(sensor, tmp_path):
    import cv2

    from tiltcal.formats.laser_files import PlaneFile
    from tiltcal.model.camera import to_opencv

    sim, cam, _ = sensor
    _, plane_path = _plane(sensor, tmp_path)
    out = tmp_path / "points.csv"
    assert main(["laser", "measure", str(cam), str(plane_path), str(sim / "profile.csv"), "-o", str(out)]) == 0
    rows = _rows(out)[1:]
    xyz = np.array([[float(x) for x in r[3:6]] for r in rows])
    uv = np.array([[float(x) for x in r[1:3]] for r in rows])
    plane = PlaneFile.load(plane_path)
    assert np.allclose(xyz @ np.array(plane.sheet.normal), plane.sheet.distance_mm, atol=1e-9)
    k, d = to_opencv(plane.intrinsics)  # the camera the sheet belongs with (the joint fit refines it)
    back = cv2.projectPoints(xyz, np.zeros(3), np.zeros(3), k, d)[0].reshape(-1, 2)
    assert np.max(np.abs(back - uv)) < 1e-6


def _expect_refusal(capsys, argv, *words, output=None):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err
    for w in words:
        assert w in err, err
    if output is not None:
        assert not output.exists()
    return err


def _write(path, text):
    path.write_text(text)
    return path


def test_laser_views_must_be_calibration_views(sensor, tmp_path, capsys):
    _, cam, _ = sensor
    laser = _write(tmp_path / "laser.csv", "view,u,v\npose00,100,200\nnope,100,210\n")
    out = tmp_path / "plane.json"
    _expect_refusal(capsys, ["laser", "calibrate", str(cam), str(laser), "-o", str(out)], "row 2", "'nope'", output=out)


def test_one_view_leaves_the_sheet_undetermined(sensor, tmp_path, capsys):
    sim, cam, _ = sensor
    rows = _rows(sim / "laser.csv")
    one = [r for r in rows[1:] if r[0] == "pose04"]
    laser = _write(tmp_path / "laser.csv", "view,u,v\n" + "".join(",".join(r) + "\n" for r in one))
    out = tmp_path / "plane.json"
    _expect_refusal(capsys, ["laser", "calibrate", str(cam), str(laser), "-o", str(out)], "1 view", output=out)


@pytest.mark.parametrize(
    "text, words",
    [
        ("view,u,w\npose00,1,2\n", ["header"]),
        ("view,u,v\npose00,1,nan\n", ["row 1", "v"]),
        ("view,u,v\npose00,1,2\npose01,700,2\n", ["row 2", "outside"]),
        ("view,u,v\n", ["no laser pixels"]),
        ("view,u,v\npose00,1\n", ["row 1", "fields"]),
    ],
)
def test_bad_laser_csv(sensor, tmp_path, capsys, text, words):
    _, cam, _ = sensor
    laser = _write(tmp_path / "laser.csv", text)
    out = tmp_path / "plane.json"
    argv = ["laser", "calibrate", str(cam), str(laser), "-o", str(out)]
    _expect_refusal(capsys, argv, str(laser), *words, output=out)


def test_a_camera_without_covariance_is_refused(sensor, tmp_path, capsys):
    sim, cam, _ = sensor
    doc = json.loads(cam.read_text())
    del doc["covariance"]
    old = _write(tmp_path / "old.json", json.dumps(doc))
    out = tmp_path / "plane.json"
    argv = ["laser", "calibrate", str(old), str(sim / "laser.csv"), "-o", str(out)]
    _expect_refusal(capsys, argv, "covariance", "calibrate again", output=out)


def test_an_input_is_never_the_output(sensor, capsys):
    sim, cam, _ = sensor
    before = (sim / "laser.csv").read_bytes()
    _expect_refusal(capsys, ["laser", "calibrate", str(cam), str(sim / "laser.csv"), "-o", str(sim / "laser.csv")])
    assert (sim / "laser.csv").read_bytes() == before


def test_measure_refuses_another_camera_and_bad_profiles(sensor, tmp_path, capsys):
    sim, cam, _ = sensor
    _, plane_path = _plane(sensor, tmp_path)
    doc = json.loads(cam.read_text())
    doc["focal_length_mm"] *= 1.001
    other = _write(tmp_path / "other.json", json.dumps(doc))
    out = tmp_path / "points.csv"
    argv = ["laser", "measure", str(other), str(plane_path), str(sim / "profile.csv"), "-o", str(out)]
    _expect_refusal(capsys, argv, "another camera", output=out)
    for text, words in [
        ("u,v\n1,2\n-5,3\n", ["row 2", "outside"]),
        ("frame,u\n1,2\n", ["u and v"]),
        ("u,v,z_mm\n1,2,3\n", ["z_mm"]),
        ("frame,u,v\n", ["no profile rows"]),
        ("u,v,\n1,2,\n", ["empty column name"]),
        ("u;v\n1;2\n", ["';'", "commas"]),
    ]:
        profile = _write(tmp_path / "profile.csv", text)
        argv = ["laser", "measure", str(cam), str(plane_path), str(profile), "-o", str(out)]
        _expect_refusal(capsys, argv, str(profile), *words, output=out)


def test_a_ray_parallel_to_the_sheet_is_refused(sensor, tmp_path, capsys):
    """A sheet through the camera centre's neighbourhood: every ray meets it edge-on."""
    sim, cam, _ = sensor
    _, plane_path = _plane(sensor, tmp_path)
    doc = json.loads(plane_path.read_text())
    doc["plane"]["normal"] = [1.0, 0.0, 0.0]  # contains the optic axis: the image's centre column is edge-on
    edge = _write(tmp_path / "edge.json", json.dumps(doc))
    profile = _write(tmp_path / "profile.csv", "u,v\n326.0,236.0\n")
    out = tmp_path / "points.csv"
    argv = ["laser", "measure", str(cam), str(edge), str(profile), "-o", str(out)]
    _expect_refusal(capsys, argv, "row 1", "deg", output=out)


def test_profile_comments_are_skipped_and_columns_kept(sensor, tmp_path):
    sim, cam, _ = sensor
    _, plane_path = _plane(sensor, tmp_path)
    text = '# a scan\nencoder,u,v,note\n12,300.5,240.25,"a, b"\n13,301.5,240.5,c\n'
    profile = _write(tmp_path / "profile.csv", text)
    out = tmp_path / "points.csv"
    assert main(["laser", "measure", str(cam), str(plane_path), str(profile), "-o", str(out)]) == 0
    rows = _rows(out)
    assert rows[0][:4] == ["encoder", "u", "v", "note"] and [r[:4] for r in rows[1:]] == [
        ["12", "300.5", "240.25", "a, b"], ["13", "301.5", "240.5", "c"]]


def test_measure_accepts_its_camera_to_the_last_bits(sensor, tmp_path, capsys):
    """The tilt goes through degrees in the files: a rounding of the last bit is the same camera."""
    sim, cam, _ = sensor
    _, plane_path = _plane(sensor, tmp_path)
    doc = json.loads(cam.read_text())
    doc["tilt_deg"]["rho"] = float(np.nextafter(doc["tilt_deg"]["rho"], 10.0))
    same = _write(tmp_path / "same.json", json.dumps(doc))
    out = tmp_path / "points.csv"
    assert main(["laser", "measure", str(same), str(plane_path), str(sim / "profile.csv"), "-o", str(out)]) == 0
    doc["tilt_deg"]["rho"] += 1e-6
    other = _write(tmp_path / "other.json", json.dumps(doc))
    argv = ["laser", "measure", str(other), str(plane_path), str(sim / "profile.csv"), "-o", str(tmp_path / "p2.csv")]
    _expect_refusal(capsys, argv, "another camera")


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--board", "7x5"], ["--board", "does not apply"]),
        (["--saturate"], ["--saturate", "--images --laser"]),
        (["--views", "1"], ["--views 2"]),
        (["--planar"], ["--planar"]),
    ],
)
def test_simulate_laser_refuses_options_that_do_not_apply(tmp_path, capsys, extra, words):
    out = tmp_path / "sim"
    _expect_refusal(capsys, ["simulate", "--laser", "--output", str(out), *extra], *words, output=out)


def test_detect_laser_labels_and_messages(tmp_path, capsys):
    """Two rendered lines, a black image: the views are the names without .laser, the blank one is named."""
    import cv2

    from tiltcal.images.image_files import write_image
    from tiltcal.sim.render import render_laser_line
    from tiltcal.sim.simulate import laser_scene

    scene = laser_scene(n_views=2, seed=1)
    b = scene.boards
    paths = []
    for k, pose in enumerate(b.poses):
        img = render_laser_line(b.intrinsics, pose, scene.sheet.normal, scene.sheet.distance_mm, b.image_size,
                                supersample=2)
        paths.append(tmp_path / f"pose{k}.laser.png")
        write_image(paths[-1], img.image)
    black = tmp_path / "black.png"
    cv2.imwrite(str(black), np.zeros((480, 640), np.uint8))
    out = tmp_path / "laser.csv"
    assert main(["detect", "--laser", *map(str, paths), str(black), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"{black}: no laser line found" in err
    rows = _rows(out)
    assert rows[0] == ["view", "u", "v"] and {r[0] for r in rows[1:]} == {"pose0", "pose1"} and len(rows) > 500
    twice = tmp_path / "pose0.png"
    cv2.imwrite(str(twice), np.zeros((480, 640), np.uint8))
    argv = ["detect", "--laser", str(paths[0]), str(twice), "-o", str(tmp_path / "l2.csv")]
    _expect_refusal(capsys, argv, "a second image of view 'pose0'", output=tmp_path / "l2.csv")


def test_the_library_page_example_runs(sensor, tmp_path, monkeypatch):
    """The library page's laser snippet (docs/library.md), as printed, on the simulated sensor's files."""
    import re
    import shutil
    import textwrap
    from pathlib import Path

    sim, cam, _ = sensor
    page = (Path(__file__).resolve().parents[2] / "docs" / "library.md").read_text(encoding="utf-8")
    code = re.search(r"- Laser triangulation:\n\n  ```python\n(.*?)\n  ```", page, re.S).group(1)
    shutil.copy(cam, tmp_path / "camera.json")
    shutil.copy(sim / "laser.csv", tmp_path / "laser.csv")
    shutil.copy(sim / "profile.csv", tmp_path / "profile.csv")
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(textwrap.dedent(code), scope)  # noqa: S102 (the documentation's own code)
    assert len(scope["profile"].points_mm) == len(_rows(sim / "profile.csv")) - 1
    from tiltcal.formats.laser_files import PlaneFile

    assert PlaneFile.load(tmp_path / "plane.json").method == "joint"


def test_simulate_laser_refuses_default_values_given_explicitly(tmp_path, capsys):
    for extra in (["--board", "9x6"], ["--corners", "21"], ["--noise-gray", "1.5"]):
        out = tmp_path / "sim"
        _expect_refusal(capsys, ["simulate", "--laser", "--output", str(out), *extra], "does not apply", output=out)


def test_noise_free_laser_pixels_lose_none_as_outliers(tmp_path):
    d = tmp_path / "sim"
    assert main(["simulate", "--laser", "--noise", "0", "--views", "4", "--output", str(d)]) == 0
    cam = tmp_path / "cam.json"
    args = ["calibrate", str(d / "points.csv"), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]
    assert main(args + ["--model", "k2+tilt", "-o", str(cam)]) == 0
    out = tmp_path / "plane.json"
    assert main(["laser", "calibrate", str(cam), str(d / "laser.csv"), "-o", str(out)]) == 0
    plane = json.loads(out.read_text())
    assert plane["outlier_rows"] == [] and plane["n_points"] == len(_rows(d / "laser.csv")) - 1
