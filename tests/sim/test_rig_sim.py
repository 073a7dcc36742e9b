"""The simulated stereo-PIV rig (sim/rig.py) and ``tiltcal simulate --rig``: geometry, focus, truth, files."""

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from tiltcal.cli.main import main
from tiltcal.formats.points_csv import read_points_csv
from tiltcal.model.camera import Pose, project
from tiltcal.sim.rig import LENS_FOCAL_MM, TRAVERSE_MM, rig_truth, stereo_piv_rig, volume_points
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.rig import compose_pose


@pytest.fixture(scope="module")
def scene():
    return stereo_piv_rig(seed=3)


def _axis_angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _sheet_in(scene, rig: Pose):
    """The sheet ``n . P = d`` in the frame of the camera whose rig pose is ``rig``."""
    n = rig.matrix @ np.asarray(scene.sheet.normal)
    return n, scene.sheet.distance_mm + n @ np.asarray(rig.tvec_mm)


def test_the_cameras_look_at_the_sheet_70_deg_apart_with_opposite_tilts(scene):
    axes = [rig.matrix.T @ [0.0, 0.0, 1.0] for rig in scene.rig_poses]  # the optic axes in the reference frame
    assert _axis_angle_deg(axes[0], axes[1]) == pytest.approx(70.0, abs=1e-9)
    for axis in axes:
        assert _axis_angle_deg(axis, scene.sheet.normal) == pytest.approx(35.0, abs=1e-9)
    c0, c1 = scene.intrinsics
    assert np.degrees([c0.rho, c0.sigma, c1.rho, c1.sigma]) == pytest.approx([0.0, 5.0, 0.0, -5.0], abs=1e-9)
    assert scene.rig_poses[0] == Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    # both optic axes meet the sheet at one point, 450 mm from each lens (m = tan 5 / tan 35, a = f (1 + 1/m))
    for rig in scene.rig_poses:
        n, d = _sheet_in(scene, rig)
        assert d / n[2] == pytest.approx(LENS_FOCAL_MM * (1 + np.tan(np.radians(35)) / np.tan(np.radians(5))))


@pytest.mark.parametrize("n_cameras", [2, 3])
def test_the_scheimpflug_tilt_focuses_the_sheet(n_cameras):
    scene = stereo_piv_rig(n_cameras, n_poses=3)
    grid = np.stack(np.meshgrid(np.linspace(-3.5, 3.5, 5), np.linspace(-2.8, 2.8, 5)), -1).reshape(-1, 2)
    sensor = np.column_stack([grid, np.zeros(len(grid))])  # sensor points (x, y), mm
    for intr, rig in zip(scene.intrinsics, scene.rig_poses):
        n, d = _sheet_in(scene, rig)
        for camera, on_sheet in ((intr, True), (replace(intr, rho=-intr.rho, sigma=-intr.sigma), False)):
            # the (mirrored) sensor point s = R^T (x, y, 0) + (0, 0, lambda); the thin lens of focal length f
            # images the point at depth b behind it onto a = 1 / (1/f - 1/b) along the chief ray through the centre
            s = sensor @ camera.tilt + [0.0, 0.0, camera.focal_length_mm]
            b = s[:, 2]
            focused = s * (1.0 / (1.0 / LENS_FOCAL_MM - 1.0 / b) / b)[:, None]
            miss = np.abs(focused @ n - d)
            assert (miss.max() < 1e-9) if on_sheet else (miss.max() > 10.0), miss.max()


def test_the_composed_truth_reproduces_the_noise_free_pixels():
    scene = stereo_piv_rig(noise_px=0.0, seed=1)
    truth = json.loads(json.dumps(rig_truth(scene, 0.0)))  # as truth.json holds it
    as_pose = lambda p: Pose.from_arrays(p["rvec"], p["tvec_mm"])  # noqa: E731
    for cam, d, doc in zip(scene.names, scene.captures, truth["cameras"]):
        assert doc["name"] == cam and doc["image_size"] == [1280, 1024]
        assert doc["tilt_deg"]["sigma"] == pytest.approx(np.degrees(d.intrinsics.sigma))
        rig = as_pose(doc["rig_pose"])
        for v in np.unique(d.view):
            pose = compose_pose(rig, as_pose(truth["target_poses"][scene.view_ids[v]]))
            assert np.allclose(pose.vector(), d.poses[v].vector(), atol=1e-12)
            m = d.view == v
            assert np.abs(project(d.intrinsics, pose, d.points_w[m]) - d.pixels[m]).max() < 1e-8
    assert truth["schema"] == "tiltcal-rig-truth/1" and truth["board"]["target"] == scene.board.spec
    assert np.array_equal(scene.target_points[:, :2], scene.board.points_mm()) and not scene.target_points[:, 2].any()


def test_the_last_poses_are_seen_by_one_camera_each():
    scene = stereo_piv_rig(n_cameras=3, n_poses=8, single_camera_poses=4, seed=2)
    seen = [set(np.unique(d.view).tolist()) for d in scene.captures]
    assert seen == [{0, 1, 2, 3, 4, 7}, {0, 1, 2, 3, 5}, {0, 1, 2, 3, 6}]  # poses 4..7 to cameras 0, 1, 2, 0
    assert all(len(d.poses) == 8 for d in scene.captures)
    with pytest.raises(ValueError):
        stereo_piv_rig(n_poses=2, single_camera_poses=2)


def test_volume_points_are_in_the_sheet_and_project_to_their_pixels(scene):
    rng = np.random.default_rng(5)
    points, pixels = volume_points(scene, 400, 0.0, rng)
    n = np.asarray(scene.sheet.normal)
    assert points.shape == (400, 3) and np.abs(points @ n - scene.sheet.distance_mm).max() <= TRAVERSE_MM
    for intr, rig, pix in zip(scene.intrinsics, scene.rig_poses, pixels):
        seen = np.isfinite(pix[:, 0])
        assert np.abs(project(intr, rig, points[seen]) - pix[seen]).max() < 1e-9
    noisy_points, noisy = volume_points(scene, 400, 0.3, np.random.default_rng(5))
    for intr, rig, pix in zip(scene.intrinsics, scene.rig_poses, noisy):
        seen = np.isfinite(pix[:, 0])
        assert np.std(project(intr, rig, noisy_points[seen]) - pix[seen]) == pytest.approx(0.3, rel=0.1)
    wide = stereo_piv_rig(n_cameras=4, n_poses=3)
    _, pixels4 = volume_points(wide, 400, 0.1, rng)
    seen = np.isfinite(np.stack(pixels4)[..., 0])  # (cameras, points)
    assert (seen.sum(axis=0) >= 2).all() and not seen.all()  # NaN rows where a camera does not see a point


def test_each_camera_calibrates_alone_to_its_truth():
    scene = stereo_piv_rig(seed=0)
    for d in scene.captures:
        cal = calibrate(d.points_w, d.pixels, np.asarray(scene.view_ids)[d.view], (0.0055, 0.0055), d.image_size)
        z = cal.errors(d.intrinsics) / cal.intrinsic_sigma
        assert "tilt" in cal.model.name and np.abs(z).max() < 4.0, dict(zip(cal.model.parameter_names, z))


def test_simulate_rig_writes_the_folder(tmp_path, capsys):
    out = tmp_path / "rig"
    assert main(["simulate", "--rig", "2", "--views", "5", "--seed", "4", "--output", str(out)]) == 0
    assert capsys.readouterr().out.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == ["cam0.csv", "cam1.csv", "pixels.csv", "points_truth.csv",
                                                     "truth.json"]
    scene = stereo_piv_rig(2, 5, 0.1, seed=4)
    for name, d in zip(scene.names, scene.captures):
        pts = read_points_csv(out / f"{name}.csv")
        assert [pts.view_ids[v] for v in pts.view] == [scene.view_ids[v] for v in d.view]
        assert np.allclose(pts.pixels, d.pixels, atol=1e-8) and np.allclose(pts.points_w, d.points_w)
    truth = json.loads((out / "truth.json").read_text())
    assert [c["name"] for c in truth["cameras"]] == ["cam0", "cam1"] and list(truth["target_poses"]) == list("01234")
    with open(out / "pixels.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    with open(out / "points_truth.csv", newline="") as fh:
        points = {int(r["point"]): [float(r[k]) for k in ("x_mm", "y_mm", "z_mm")] for r in csv.DictReader(fh)}
    assert list(rows[0]) == ["point", "camera", "u", "v"] and {r["camera"] for r in rows} == {"cam0", "cam1"}
    for r in rows[:50]:
        c = scene.names.index(r["camera"])
        uv = project(scene.intrinsics[c], scene.rig_poses[c], np.array([points[int(r["point"])]]))[0]
        assert np.hypot(*(uv - [float(r["u"]), float(r["v"])])) < 1.0  # 0.1 px noise


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--laser"], "--laser does not apply to --rig"),
        (["--planar"], "--planar does not apply to --rig"),
        (["--manifest", "--images"], "--manifest does not apply to --rig"),
        (["--tilt", "1", "2"], "--tilt"),
        (["--views", "2"], "--views 3 or more"),
    ],
)
def test_simulate_rig_refuses_a_bad_combination_in_one_line(tmp_path, capsys, extra, words):
    out = tmp_path / "rig"
    assert main(["simulate", "--rig", "2", "--output", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
    assert not out.exists()
