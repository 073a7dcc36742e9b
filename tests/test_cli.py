"""The command line end to end, and its answers to bad input."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tiltcal.cli import main
from tiltcal.io import read_points_csv, write_points_csv
from tiltcal.simulate import paper_dataset


def _calibrate_args(path, *extra):
    """Arguments of ``tiltcal calibrate PATH`` for a 640x480 camera with 0.01 mm pixels."""
    return ["calibrate", str(path), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", *map(str, extra)]


def _run_cli(path, *extra):
    """``tiltcal calibrate PATH`` as a separate process."""
    return subprocess.run(
        [sys.executable, "-m", "tiltcal.cli", *_calibrate_args(path, *extra)], capture_output=True, text=True
    )


@pytest.fixture(scope="module")
def points_csv(tmp_path_factory):
    data = paper_dataset(noise_px=0.1, seed=4)
    path = tmp_path_factory.mktemp("cli") / "points.csv"
    write_points_csv(path, ["near"], data.view, data.points_w, data.pixels)
    return path, data


def test_calibrate_end_to_end_and_opencv_block(points_csv, tmp_path, capsys):
    path, data = points_csv
    out = tmp_path / "cam.json"
    rc = main(_calibrate_args(path, "-o", out))
    assert rc == 0
    stdout = capsys.readouterr().out
    assert "focal length" in stdout and "rms" in stdout
    doc = json.loads(out.read_text())
    for key in [
        "method",
        "image_size",
        "pixel_size_mm",
        "focal_length_mm",
        "center_of_distortion_px",
        "radial_mm",
        "tilt_deg",
        "rms_px",
        "views",
        "opencv",
        "analytic",
        "uncertainty",
    ]:
        assert key in doc, key
    assert doc["method"] == "grac" and doc["views"][0]["id"] == "near"
    assert abs(doc["tilt_deg"]["sigma"] - 4.0) < 3 * doc["uncertainty"]["tilt_deg"]["sigma"] + 1e-9
    # OpenCV reproduces the reported RMS with its own projection
    k = np.array(doc["opencv"]["camera_matrix"])
    d = np.array(doc["opencv"]["dist_coeffs"])
    assert d.size == 14
    v = doc["views"][0]
    pts = read_points_csv(path)  # the values the calibration saw
    proj, _ = cv2.projectPoints(pts.points_w, np.array(v["rvec"]), np.array(v["tvec_mm"]), k, d)
    inliers = np.ones(len(proj), bool)
    inliers[[o["row"] for o in doc["outliers"]]] = False  # seed 4 has one noise draw beyond 5 sigma
    rms = np.sqrt(np.mean(np.sum((proj[inliers, 0] - pts.pixels[inliers]) ** 2, axis=1)))
    assert abs(rms - doc["rms_px"]) < 1e-9
    assert abs(rms - v["rms_px"]) < 1e-9


def test_rac_method_and_subprocess_entry_point(points_csv, tmp_path):
    path, _ = points_csv
    out = tmp_path / "rac.json"
    proc = _run_cli(path, "--method", "rac", "--output", str(out))  # a frontal model of a 4 deg tilt
    assert proc.returncode == 2 and not out.exists()
    assert proc.stderr.startswith("tiltcal: error: ") and "systematic, not noise" in proc.stderr
    assert proc.stderr.count("\n") == 1


def _good_rows(n=40):
    data = paper_dataset(noise_px=0.1, seed=1)
    lines = ["view,X,Y,Z,u,v"]
    for pw, px in zip(data.points_w[:n], data.pixels[:n]):
        lines.append(f"a,{pw[0]},{pw[1]},{pw[2]},{px[0]},{px[1]}")
    return lines


BAD_CSV = {
    "empty": "",
    "header only": "view,X,Y,Z,u,v\n",
    "wrong columns": "view,X,Y,Z,x,y\na,1,2,3,4,5\n",
    "nan": "\n".join(_good_rows()[:5] + ["a,1,2,nan,4,5"]) + "\n",
    "inf": "\n".join(_good_rows()[:5] + ["a,1,2,3,inf,5"]) + "\n",
    "text in a number": "\n".join(_good_rows()[:5] + ["a,1,two,3,4,5"]) + "\n",
    "short row": "\n".join(_good_rows()[:5] + ["a,1,2,3,4"]) + "\n",
    "identical points": "view,X,Y,Z,u,v\n" + "a,1,2,3,4,5\n" * 50,
    "too few points": "\n".join(_good_rows(6)) + "\n",
    "collinear view": "\n".join(
        ["view,X,Y,Z,u,v"] + [f"a,{i},{2 * i},{3 * i},{10 + i},{20 + 2 * i}" for i in range(30)]
    )
    + "\n",
    "binary": "\x00\x01\x02\xff",
}


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_bad_csv_one_line_exit_2_no_output(case, tmp_path):
    path = tmp_path / "bad.csv"
    path.write_bytes(BAD_CSV[case].encode("latin-1"))
    out = tmp_path / "out.json"
    proc = _run_cli(path, "-o", str(out))
    assert proc.returncode == 2, (case, proc.stdout, proc.stderr)
    assert proc.stderr.startswith("tiltcal: error: ") and proc.stderr.count("\n") == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize(
    "args",
    [
        ["--pixel-size", "0", "0.01", "--image-size", "640", "480"],
        ["--pixel-size", "-1", "0.01", "--image-size", "640", "480"],
        ["--pixel-size", "0.01", "0.01", "--image-size", "0", "480"],
        ["--pixel-size", "0.01", "abc", "--image-size", "640", "480"],
        ["--pixel-size", "0.01", "0.01"],
    ],
)
def test_bad_arguments(points_csv, args, capsys):
    path, _ = points_csv
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", str(path), *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("tiltcal: error: ") and err.count("\n") == 1


def test_missing_file(tmp_path, capsys):
    assert main(_calibrate_args(tmp_path / "nope.csv")) == 2
    err = capsys.readouterr().err
    assert "cannot read" in err and err.count("\n") == 1


def test_demo_runs_and_shows_both_methods(capsys):
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "grac refined" in out and "rac refined" in out and "truth" in out


def test_simulate_writes_a_csv_that_calibrates(tmp_path, capsys):
    csv_path, truth = tmp_path / "sim.csv", tmp_path / "truth.json"
    assert (
        main(
            [
                "simulate",
                "-o",
                str(csv_path),
                "--truth",
                str(truth),
                "--views",
                "3",
                "--corners",
                "9",
                "--tilt",
                "2",
                "-3",
                "--noise",
                "0.05",
            ]
        )
        == 0
    )
    assert main(_calibrate_args(csv_path, "-o", tmp_path / "c.json")) == 0
    doc, t = json.loads((tmp_path / "c.json").read_text()), json.loads(truth.read_text())
    assert abs(doc["tilt_deg"]["rho"] - t["tilt_deg"]["rho"]) < 4 * doc["uncertainty"]["tilt_deg"]["rho"]
    assert abs(doc["tilt_deg"]["sigma"] - t["tilt_deg"]["sigma"]) < 4 * doc["uncertainty"]["tilt_deg"]["sigma"]


def test_unwritable_output_and_negative_noise(points_csv, tmp_path, capsys):
    path, _ = points_csv
    target = tmp_path / "missing" / "cam.json"
    args = _calibrate_args(path, "-o", target)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("tiltcal: error: ") and str(target) in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--noise", "-1"])
    assert exc.value.code == 2


def test_version_imports_no_numpy():
    code = "import sys; from tiltcal.cli import main; main(['--version']); print('numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[:2] == ["tiltcal", __import__("tiltcal").__version__] and out[-1] == "False"


def test_simulate_planar_writes_a_flat_board_capture_that_calibrates(tmp_path):
    out, truth = tmp_path / "p.csv", tmp_path / "t.json"
    assert main(["simulate", "--planar", "--views", "15", "--board", "7x5", "-o", str(out), "--truth", str(truth)]) == 0
    pts = read_points_csv(out)
    assert len(pts.view_ids) == 15 and np.all(pts.points_w[:, 2] == 0) and len(pts.pixels) <= 15 * 35
    assert main(["calibrate", str(out), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]) == 0
