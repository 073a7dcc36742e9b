"""From images to calibration: rendering, detection, planar boards, exports, undistortion, report."""

import json

import cv2
import numpy as np
import pytest

from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.images.detect import detect_corners
from tiltcal.images.image_files import read_image, write_image
from tiltcal.images.targets import Board
from tiltcal.images.undistort import (
    distort_points,
    new_camera_matrix,
    output_camera,
    pinhole_matrix,
    undistort_image,
    undistort_points,
    undistortion_maps,
)
from tiltcal.model.camera import Intrinsics, look_at_pose, project, to_opencv
from tiltcal.sim.render import capture, render_target
from tiltcal.sim.simulate import paper_camera, paper_dataset
from tiltcal.solve.pipeline import calibrate

# one worker runs this module (pytest -n 2 --dist loadgroup): its module fixtures are made once, not per worker
pytestmark = pytest.mark.xdist_group("planar_shots")

BOARD = Board(9, 6, 10.0)


@pytest.fixture(scope="module")
def planar_shots():
    return capture(paper_camera(), BOARD, kind="planar", n_views=6, supersample=2, seed=1)


def _points(shots, method="sb"):
    pw, pix, view, labels = [], [], [], {}
    for s in shots:
        c = detect_corners(s.image, (BOARD.cols, BOARD.rows), method)
        assert c is not None, s.name
        pw.append(BOARD.corners(s.z_mm))
        pix.append(c)
        view.append(np.full(len(c), labels.setdefault(s.view, len(labels))))
    return np.vstack(pw), np.vstack(pix), np.concatenate(view)


def test_render_detect_calibrate_recovers_the_truth(planar_shots):
    truth = paper_camera()
    pw, pix, view = _points(planar_shots)
    cal = calibrate(pw, pix, view, truth.pixel_size_mm, (640, 480))
    assert cal.init == "zhang-homography"
    assert np.hypot(*(np.array(cal.intrinsics.cod_px) - truth.cod_px)) < 1.0
    assert abs(np.degrees(cal.intrinsics.rho - truth.rho)) < 0.1
    assert abs(np.degrees(cal.intrinsics.sigma - truth.sigma)) < 0.1
    assert abs(cal.intrinsics.focal_length_mm / truth.focal_length_mm - 1) < 0.002


def test_saddle_fit_beats_both_opencv_detectors_on_rendered_images(planar_shots):
    truth = paper_camera()
    rms = {}
    for method, refine in (("sb", "none"), ("classic", "none"), ("sb", "saddle"), ("classic", "saddle")):
        err = [
            detect_corners(s.image, (9, 6), method, refine) - project(truth, s.pose, BOARD.corners())
            for s in planar_shots[:4]
        ]
        rms[method, refine] = np.sqrt(np.mean(np.sum(np.vstack(err) ** 2, axis=1)))
    assert rms["sb", "none"] < 0.05 and rms["sb", "none"] < rms["classic", "none"], rms
    # the fit does not depend on where it starts, and halves the sector detector's error at least
    assert abs(rms["sb", "saddle"] - rms["classic", "saddle"]) < 1e-3, rms
    assert rms["sb", "saddle"] < 0.5 * rms["sb", "none"], rms


def test_corner_order_is_canonical_under_a_half_turn():
    truth = paper_camera()
    centre = np.array([40.0, 25.0, 0.0])
    img = render_target(truth, look_at_pose(centre + [0, 0, -200], centre, np.pi), BOARD, (640, 480), supersample=2)
    c = detect_corners(img, (9, 6))
    assert c[0].sum() < c[-1].sum()  # first corner nearest the top-left, whatever OpenCV returned


def test_simulate_images_manifest_writes_the_capture_it_names(tmp_path, monkeypatch):
    """simulate --images --manifest: every image, truth.json and manifest.csv, named as capture_names says.

    The renderer is stubbed (flat images): the files and their names are tested here, the images by the
    tests of the renderer and by test_targets' simulate -> detect -> calibrate.
    """
    from tiltcal.sim import render

    monkeypatch.setattr(render, "render_target", lambda intr, pose, board, size, **kw: np.zeros(size[::-1], np.uint8))
    out = tmp_path / "cap"
    assert main(["simulate", "--images", "--manifest", "-o", str(out), "--views", "2", "--tilt", "0", "4", "-q"]) == 0
    names = render.capture_names("2.5d", 2)
    assert sorted(p.name for p in out.iterdir()) == sorted([*names, "truth.json", "manifest.csv"])
    rows = (out / "manifest.csv").read_text().splitlines()
    assert rows[0] == "image,view,z_mm" and [r.split(",")[0] for r in rows[1:]] == names
    truth = json.loads((out / "truth.json").read_text())
    assert [i["image"] for i in truth["images"]] == names and truth["tilt_deg"]["sigma"] == pytest.approx(4.0)


def test_25d_capture_from_images_end_to_end(tmp_path, capsys):
    """A 2.5-D capture (2 placements x 4 depths) through every command after simulate (test_targets runs it)."""
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    truth = paper_camera()  # rendered without the edges' supersampling: the commands are tested, not the renderer
    shots = capture(truth, BOARD, kind="2.5d", n_views=2, seed=0, supersample=2, edge_supersample=None)
    rows = ["image,view,z_mm"]
    for s in shots:
        write_image(imgs / s.name, s.image)
        rows.append(f"{s.name},{s.view},{s.z_mm}")
    (imgs / "manifest.csv").write_text("\n".join(rows) + "\n")
    (imgs / "broken.png").write_bytes(b"not an image")
    pts, cam = tmp_path / "points.csv", tmp_path / "cam.json"
    images = sorted(str(p) for p in imgs.glob("view*.png")) + [str(imgs / "broken.png")]
    assert (
        main(
            [
                "detect",
                *images,
                "--board",
                "9x6",
                "--square-mm",
                "10",
                "--manifest",
                str(imgs / "manifest.csv"),
                "-o",
                str(pts),
            ]
        )
        == 1  # the points of the readable images are written; the unreadable one makes the exit code 1
    )
    err = capsys.readouterr().err
    assert "broken.png: not a readable image" in err
    sidecar = json.loads((tmp_path / "points.csv.detect.json").read_text())
    assert sum(i["status"] == "found" for i in sidecar["images"]) == 8
    assert (
        main(["calibrate", str(pts), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "-o", str(cam)]) == 0
    )
    doc = json.loads(cam.read_text())
    assert doc["init"] == "grac-closed-form" and len(doc["views"]) == 2
    assert abs(doc["tilt_deg"]["sigma"] - np.degrees(truth.sigma)) < 0.15
    assert abs(doc["focal_length_mm"] / truth.focal_length_mm - 1) < 0.003
    # report, export, undistort from the same files
    assert main(["report", str(cam), str(pts), "-o", str(tmp_path / "rep")]) == 0
    html = (tmp_path / "rep" / "index.html").read_text()
    names = (
        "residual_scatter.png",
        "residual_vectors.png",
        "view_rms.png",
        "distortion.png",
        "poses.png",
        "projection_uncertainty.png",
    )
    for name in names:
        assert f'src="{name}"' in html and (tmp_path / "rep" / name).stat().st_size > 10_000
    assert main(["export", str(cam), "--format", "opencv-yaml", "-o", str(tmp_path / "cam.yml")]) == 0
    assert main(["undistort", str(cam), images[0], str(imgs / "broken.png"), "-o", str(tmp_path / "und")]) == 1
    assert cv2.imread(str(tmp_path / "und" / "view00_z+000.0.png"), cv2.IMREAD_UNCHANGED).shape == (480, 640)
    assert "broken.png: not a readable image" in capsys.readouterr().err


def test_detect_without_any_board_is_an_error(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    out = tmp_path / "p.csv"
    assert main(["detect", str(blank), "--board", "9x6", "--square-mm", "10", "-o", str(out)]) == 2
    assert "not found in the image" in capsys.readouterr().err and not out.exists()
    assert main(["detect", str(blank), "--board", "9by6", "--square-mm", "10", "-o", str(out)]) == 2
    assert "COLSxROWS" in capsys.readouterr().err


def test_opencv_yaml_export_reads_back_and_projects(tmp_path):
    data = paper_dataset(noise_px=0.1, seed=5)
    cal = calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size)
    CalibrationFile.from_calibration(cal).save(tmp_path / "c.json")
    assert main(["export", str(tmp_path / "c.json"), "-o", str(tmp_path / "c.yml")]) == 0
    fs = cv2.FileStorage(str(tmp_path / "c.yml"), cv2.FILE_STORAGE_READ)
    k, d = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    assert (
        d.size == 14 and int(fs.getNode("image_width").real()) == 640 and int(fs.getNode("image_height").real()) == 480
    )
    pose = cal.poses[0]
    ref, _ = cv2.projectPoints(data.points_w, np.array(pose.rvec), np.array(pose.tvec_mm), k, d)
    assert np.abs(ref[:, 0] - project(cal.intrinsics, pose, data.points_w)).max() < 1e-9


STRONG = Intrinsics(6.0, (330.0, 250.0), -0.006, 1e-5, np.radians(10), np.radians(-12), (0.01, 0.01))


@pytest.mark.parametrize("intr", [paper_camera(), STRONG])
def test_undistortion_round_trip_over_the_whole_image(intr):
    u, v = np.meshgrid(np.arange(0, 640, 4.0), np.arange(0, 480, 4.0))
    pix = np.column_stack([u.ravel(), v.ravel()])
    back = distort_points(intr, undistort_points(intr, pix))
    assert np.abs(back - pix).max() <= 0.01


def test_opencv_undistort_points_diverges_where_ours_does_not():
    """opencv/opencv#27916: the fixed-point undistortPoints misses on a strongly tilted lens."""
    u, v = np.meshgrid(np.linspace(0, 639, 33), np.linspace(0, 479, 25))
    pix = np.column_stack([u.ravel(), v.ravel()])
    k, d = to_opencv(STRONG)
    ocv = cv2.undistortPoints(pix.reshape(-1, 1, 2), k, d, P=pinhole_matrix(STRONG)).reshape(-1, 2)
    assert np.abs(distort_points(STRONG, ocv) - pix).max() > 0.05
    assert np.abs(distort_points(STRONG, undistort_points(STRONG, pix)) - pix).max() < 1e-9


def test_undistorted_image_is_a_pinhole_image(planar_shots):
    """Corners detected in the undistorted image sit where a frontal pinhole camera puts them."""
    intr = paper_camera()
    shot = planar_shots[0]
    out = undistort_image(shot.image, undistortion_maps(intr, (640, 480)))
    c = detect_corners(out, (9, 6))
    pl = shot.pose.to_lens(BOARD.corners())
    k = pinhole_matrix(intr)
    ideal = pl[:, :2] / pl[:, 2:] * np.diag(k)[:2] + k[:2, 2]
    assert np.sqrt(np.mean(np.sum((c - ideal) ** 2, axis=1))) < 0.1


BARREL = Intrinsics(6.0, (322.0, 236.0), -0.004, 0.0, 0.0, 0.0, (0.01, 0.01))  # frontal: OpenCV's model too


@pytest.mark.parametrize("intr", [paper_camera(), STRONG, BARREL])
@pytest.mark.parametrize("new_size", [None, (800, 500)])
def test_alpha_zero_keeps_only_valid_pixels_and_one_keeps_every_pixel(intr, new_size):
    """alpha 0: every output pixel sees the input; alpha 1: every input pixel lands in the output."""
    size = (640, 480)
    w, h = new_size or size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    out_px = np.column_stack([u.ravel(), v.ravel()])
    src = distort_points(intr, out_px, new_camera_matrix(intr, size, 0.0, new_size))
    inside = (src >= -0.5) & (src <= np.array(size) - 0.5)
    assert inside.all()
    # the input's border, every pixel, lands inside the alpha-1 output, and touches its edges
    s = np.arange(0.0, 640.0)
    t = np.arange(0.0, 480.0)
    border = np.vstack(
        [
            np.column_stack([s, np.zeros_like(s)]),
            np.column_stack([s, np.full_like(s, 479.0)]),
            np.column_stack([np.zeros_like(t), t]),
            np.column_stack([np.full_like(t, 639.0), t]),
        ]
    )
    k1 = new_camera_matrix(intr, size, 1.0, new_size)
    n = undistort_points(intr, border)  # the default pinhole's pixels -> the alpha-1 camera's
    k0 = pinhole_matrix(intr)
    mapped = (n - k0[:2, 2]) / np.diag(k0)[:2] * np.diag(k1)[:2] + k1[:2, 2]
    assert (mapped >= -0.5).all() and (mapped <= np.array([w, h]) - 0.5).all()
    assert mapped.min(axis=0) == pytest.approx([-0.5, -0.5], abs=1.0)  # and it is the smallest such camera


def test_alpha_matches_opencvs_optimal_new_camera_matrix_on_a_frontal_lens():
    """The reference: cv2.getOptimalNewCameraMatrix on the same (frontal, radial) camera, within 1 %."""
    k, d = to_opencv(BARREL)
    for alpha in (0.0, 0.5, 1.0):
        ocv, _ = cv2.getOptimalNewCameraMatrix(k, d, (640, 480), alpha, (640, 480))
        ours = new_camera_matrix(BARREL, (640, 480), alpha)
        assert ours[0, 0] == pytest.approx(ocv[0, 0], rel=0.01) and ours[1, 1] == pytest.approx(ocv[1, 1], rel=0.01)
        assert np.abs(ours[:2, 2] - ocv[:2, 2]).max() < 3.0


def test_a_new_size_alone_keeps_the_focal_length_around_the_same_centre():
    k = output_camera(STRONG, (640, 480), None, (800, 600))
    assert np.allclose(np.diag(k)[:2], np.diag(pinhole_matrix(STRONG))[:2])
    assert np.allclose(k[:2, 2], np.array(STRONG.cod_px) + [80, 60])
    with pytest.raises(ValueError, match="alpha"):
        new_camera_matrix(STRONG, (640, 480), 1.5)


def test_undistort_cli_writes_the_new_camera_beside_the_images(tmp_path, planar_shots):
    from tiltcal.formats.calibration_file import CalibrationFile as CF

    intr = paper_camera()
    pw, pix, view = _points(planar_shots[:6])
    cal = calibrate(pw, pix, view, intr.pixel_size_mm, (640, 480), model="k2+tilt")
    cam = tmp_path / "camera.json"
    CF.from_calibration(cal).save(cam)
    img = tmp_path / "a.png"
    write_image(img, planar_shots[0].image)
    out = tmp_path / "und"
    assert main(["undistort", str(cam), str(img), "--alpha", "0", "--size", "700", "500", "-o", str(out)]) == 0
    assert read_image(out / "a.png").shape == (500, 700)
    fs = cv2.FileStorage(str(out / "camera_matrix.yml"), cv2.FILE_STORAGE_READ)
    k = fs.getNode("camera_matrix").mat()
    assert (fs.getNode("image_width").real(), fs.getNode("image_height").real()) == (700, 500)
    assert np.allclose(k, new_camera_matrix(cal.intrinsics, (640, 480), 0.0, (700, 500)))
    assert not (read_image(out / "a.png") == 0).all(axis=0).any()  # alpha 0: no black border column


def test_unknown_pixel_pitch_calibrates_like_the_true_one():
    data = paper_dataset(noise_px=0.2, seed=8)
    a = calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size)
    b = calibrate(data.points_w, data.pixels, data.view, (1.0, 1.0), data.image_size)
    assert b.intrinsics.focal_length_mm == pytest.approx(a.intrinsics.focal_length_mm / 0.01, rel=1e-9)
    assert np.allclose(b.intrinsics.cod_px, a.intrinsics.cod_px, atol=1e-6)
    assert b.intrinsics.k1 == pytest.approx(a.intrinsics.k1 * 1e-4, rel=1e-7)
    assert np.allclose([b.intrinsics.rho, b.intrinsics.sigma], [a.intrinsics.rho, a.intrinsics.sigma], atol=1e-9)
    assert b.rms_px == pytest.approx(a.rms_px, rel=1e-9)
