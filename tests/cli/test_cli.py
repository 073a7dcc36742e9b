"""The command line end to end, and its answers to bad input."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tiltcal.cli.main import main
from tiltcal.formats.points_csv import read_points_csv, write_points_csv
from tiltcal.sim.simulate import paper_dataset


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
    proc = _run_cli(path, "--method", "rac", "--model", "k2", "--output", str(out))  # Tsai's model of a 4 deg tilt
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
    ],  # without --image-size (and no detect sidecar): exit 2 too, tests/test_convenience.py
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
    code = "import sys; from tiltcal.cli.main import main; main(['--version']); print('numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[:2] == ["tiltcal", __import__("tiltcal").__version__] and out[-1] == "False"


def test_simulate_planar_writes_a_flat_board_capture_that_calibrates(tmp_path):
    out, truth = tmp_path / "p.csv", tmp_path / "t.json"
    assert main(["simulate", "--planar", "--views", "15", "--board", "7x5", "-o", str(out), "--truth", str(truth)]) == 0
    pts = read_points_csv(out)
    assert len(pts.view_ids) == 15 and np.all(pts.points_w[:, 2] == 0) and len(pts.pixels) <= 15 * 35
    assert main(["calibrate", str(out), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]) == 0


# --- compare, --model, --tilt-prior ------------------------------------------------------------


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory):
    """A calibration JSON, its OpenCV export, and an OpenCV file of the same camera with p1 = 1e-3 / lambda."""
    from dataclasses import replace

    from tiltcal.formats.calibration_file import CalibrationFile
    from tiltcal.model.camera import to_opencv
    from tiltcal.sim.simulate import paper_camera

    folder = tmp_path_factory.mktemp("compare")
    cam = paper_camera()
    cf = CalibrationFile("grac", (640, 480), cam, np.full(17, np.nan), 0.1, 0, ())
    a = folder / "a.json"
    cf.save(a)
    a_yml = folder / "a.yml"
    assert main(["export", str(a), "--format", "opencv-yaml", "-o", str(a_yml)]) == 0
    k, d = to_opencv(replace(cam, p1=1e-3 / cam.focal_length_mm))
    fs = cv2.FileStorage(".yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    fs.write("camera_matrix", k)
    fs.write("distortion_coefficients", d.reshape(1, 14))
    b = folder / "b.yml"
    b.write_text(fs.releaseAndGetString())  # no image size, no pitch: A gives both
    return a, a_yml, b


def _numbers(line: str) -> list[float]:
    return [float(w) for w in line.replace(",", " ").split() if w[0].isdigit()]


def test_compare_a_file_with_itself_and_with_its_export_is_zero(two_cameras, tmp_path, capsys):
    a, a_yml, _ = two_cameras
    for other in (a, a_yml):
        assert main(["compare", str(a), str(other)]) == 0
        lines = capsys.readouterr().out.splitlines()
        assert len(lines) == 3 and "1271 pixels" in lines[0] and "16 px grid over 640 x 480" in lines[0]
        assert max(_numbers(lines[1].split(":", 1)[1]) + _numbers(lines[2].split(":", 1)[1])) < 1e-9


def test_compare_two_lenses_with_and_without_rotation(two_cameras, tmp_path, capsys):
    a, _, b = two_cameras
    out = tmp_path / "diff.json"
    assert main(["compare", str(a), str(b), "--step-px", "32", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "(opencv, k2+tangential+tilt)" in text and f"wrote {out}" in text
    doc = json.loads(out.read_text())
    fitted, fixed = doc["fitted_rotation"], doc["no_rotation"]
    assert doc["pixels"] == "grid" and doc["step_px"] == 32 and doc["image_size"] == [640, 480]
    assert 0 < fitted["rms_px"] < fixed["rms_px"] and fitted["rotation_deg"] > 0 and fixed["rotation_deg"] == 0
    assert fitted["n_used"] == fitted["n_pixels"] == 21 * 16
    # the pitch of an OpenCV file does not change its pixels
    again = tmp_path / "again.json"
    assert main(["compare", str(a), str(b), "--step-px", "32", "--pixel-size", "0.003", "0.003", "-o", str(again)]) == 0
    assert json.loads(again.read_text())["no_rotation"]["rms_px"] == pytest.approx(fixed["rms_px"], rel=1e-9)
    assert json.loads(again.read_text())["fitted_rotation"]["rms_px"] == pytest.approx(fitted["rms_px"], rel=1e-6)


def test_compare_at_the_pixels_of_a_points_csv(two_cameras, points_csv, capsys):
    a, _, b = two_cameras
    path, data = points_csv
    assert main(["compare", str(a), str(b), "--pixels", str(path)]) == 0
    assert f"{len(data.pixels)} pixels (given" in capsys.readouterr().out


def test_compare_refuses_bad_input(two_cameras, tmp_path, capsys):
    a, a_yml, b = two_cameras
    for args, reason in [
        ([str(b), str(b)], "neither file gives the image size"),
        ([str(a), str(a), "--image-size", "800", "600"], "640 x 480"),
        ([str(a), str(tmp_path / "nope.yml")], "nope.yml: cannot read"),
        ([str(a), str(a), "-o", str(a)], "is also an input"),
    ]:
        assert main(["compare", *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("tiltcal: error: ") and err.count("\n") == 1 and reason in err, (args, err)
    assert main(["compare", str(b), str(b), "--image-size", "640", "480"]) == 0


@pytest.mark.parametrize(
    "args, reason",
    [
        (["--model", "k9+tilt"], "unknown lens model"),
        (["--model", "tilt"], "unknown lens model"),
        (["--model", "k2+tilt+tilt"], "unknown lens model"),
        (["--tilt-prior", "0", "4", "0"], "SD '0' must be positive"),
        (["--tilt-prior", "0", "4", "-1"], "must be positive"),
        (["--tilt-prior", "0", "4", "nan"], "must be positive"),
        (["--tilt-prior", "90", "4", "1"], "RHO '90' must lie in (-90, 90)"),
        (["--tilt-prior", "0", "x", "1"], "SIGMA 'x' is not a number"),
        (["--tilt-prior", "0", "4"], "expected 3 arguments"),
    ],
)
def test_bad_model_and_tilt_prior_exit_2_in_one_line(points_csv, args, reason, capsys):
    path, _ = points_csv
    for command in (_calibrate_args(path, *args), ["batch", str(path), "-o", "unused", *args]):
        with pytest.raises(SystemExit) as exc:
            main(command)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("tiltcal: error: ") and err.count("\n") == 1 and reason in err, err


def test_model_and_tilt_prior_reach_the_calibration_options(points_csv):
    from tiltcal.cli.parser import build_parser, calibration_options

    path, _ = points_csv
    args = _calibrate_args(path, "--model", "TILT+k3", "--tilt-prior", "0", "4", "2")
    opts = calibration_options(build_parser().parse_args(args))
    assert opts.model == "k3+tilt" and opts.tilt_prior == (0.0, 4.0, 2.0)
    opts = calibration_options(build_parser().parse_args(_calibrate_args(path)))
    assert opts.model == "auto" and opts.tilt_prior is None


def test_calibrate_with_a_named_model_prints_the_tilt_evidence(points_csv, tmp_path, capsys):
    path, _ = points_csv
    out = tmp_path / "cam.json"
    assert main(_calibrate_args(path, "--model", "k2+tilt", "-o", out)) == 0
    err = capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert doc.get("model", "k2+tilt") == "k2+tilt"
    evidence = doc.get("tilt_evidence")
    if evidence:  # the library's sentence, one line on stderr
        assert f"tiltcal: {evidence['sentence']}\n" in err


def test_the_verdict_comes_after_the_table(points_csv, tmp_path):
    """stdout and stderr into one stream (a terminal, a log): the table first, then what to make of it."""
    args = [sys.executable, "-m", "tiltcal.cli", *_calibrate_args(points_csv[0], "-o", str(tmp_path / "c.json"))]
    out = subprocess.run(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120).stdout
    lines = out.splitlines()
    verdict = next(i for i, line in enumerate(lines) if line.startswith("tiltcal: ") and "p = " in line)
    assert lines[0].startswith("tiltcal grac:") and verdict > next(i for i, s in enumerate(lines) if "wrote" in s)


def test_uncertainty_distance_maps_points_at_a_range(tmp_path, capsys):
    from tiltcal.sim.simulate import paper_camera, planar_dataset

    d = planar_dataset(paper_camera(), 6, 0.1, seed=2)
    csv = tmp_path / "p.csv"
    write_points_csv(csv, [str(v) for v in range(6)], d.view, d.points_w, d.pixels)
    out = tmp_path / "c.json"
    args = ["calibrate", str(csv), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "--model", "k2+tilt"]
    assert main([*args, "--uncertainty-distance", "300", "-o", str(out)]) == 0
    assert "projection uncertainty (points at 300 mm, frame-aligned)" in capsys.readouterr().out
    assert json.loads(out.read_text())["projection_uncertainty"]["distance_mm"] == 300.0
    with pytest.raises(SystemExit) as exit_:  # argparse's own exit: one line, status 2
        main([*args, "--uncertainty-distance", "-5"])
    assert exit_.value.code == 2 and "--uncertainty-distance: '-5' must lie in" in capsys.readouterr().err


def test_a_calibration_from_a_csv_loads_no_module_it_does_not_use(tmp_path):
    # start-up time (issue 24): scipy (0.3-0.5 s), tqdm and matplotlib are for images, laser sheets and reports
    from tiltcal.sim.simulate import paper_camera, planar_dataset

    d = planar_dataset(paper_camera(), 6, 0.1, 0)
    csv = tmp_path / "p.csv"
    write_points_csv(csv, [str(i) for i in range(6)], d.view, d.points_w, d.pixels)
    script = (
        "import sys\nfrom tiltcal.cli.main import main\n"
        f"sys.argv = ['tiltcal', 'calibrate', {str(csv)!r}, '--pixel-size', '0.01', '0.01', '--image-size', "
        f"'640', '480', '-o', {str(tmp_path / 'c.json')!r}]\n"
        "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'tqdm', 'matplotlib'}))\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-300:]
    assert (tmp_path / "c.json").exists()


def test_noise_free_points_read_from_a_csv_are_calibrated_not_refused(tmp_path):
    # their residuals are the CSV's rounding: a pitch ratio 5e-10 off was refused at 44 sigma
    from tiltcal.formats.calibration_file import CalibrationFile

    csv, out = tmp_path / "p.csv", tmp_path / "c.json"
    assert main(["simulate", "--noise", "0", "-o", str(csv)]) == 0
    options = ["--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]
    assert main(["calibrate", str(csv), *options, "-o", str(out)]) == 0
    cf = CalibrationFile.load(out)
    assert abs(cf.intrinsics.sigma - np.radians(4.0)) < 1e-6 and cf.rms_px < 1e-5
