"""The board warp (tiltcal.solve.target_warp): a bowed board is fitted, a flat one left flat."""

import numpy as np
import pytest

from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.model.camera import Intrinsics, project
from tiltcal.model.rotations import rodrigues
from tiltcal.sim.simulate import look_at_pose
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.target_warp import board_frame, depth_range, target_extent, warp_basis, warped

CAM = Intrinsics(12.0, (652.0, 498.0), -0.12 / 12.0**2, 0.05 / 12.0**4, 0.0, 0.0, (0.005, 0.005))
SIZE = (1280, 1024)


def _capture(sag_mm, seed, n_views=15, scale=(1.0, 1.0), rows=8):
    """15 planar views of an 11 x ``rows`` board (20 mm) bowed by ``sag_mm`` along x, its x and y printed ``scale``
    times the declared pitch, declared flat and as designed."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(11) * 20.0, np.arange(rows) * 20.0)
    flat = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    real = warped(flat, (sag_mm, 0.0), target_extent(flat)) * [*scale, 1.0]
    centre = np.array([100.0, 10.0 * (rows - 1), 0.0])
    pts, pix, view, poses = [], [], [], []
    for v in range(n_views):
        ang, az = np.radians(rng.uniform(5, 40)), rng.uniform(0, 2 * np.pi)
        d = np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), -np.cos(ang)])
        pose = look_at_pose(centre + 700.0 * d, centre, rng.uniform(-0.5, 0.5))
        p = project(CAM, pose, real) + rng.normal(0, 0.1, (len(real), 2))
        keep = (p[:, 0] > 1) & (p[:, 0] < SIZE[0] - 2) & (p[:, 1] > 1) & (p[:, 1] < SIZE[1] - 2)
        pts.append(flat[keep])
        pix.append(p[keep])
        view.append(np.full(int(keep.sum()), v))
        poses.append(pose)
    return np.vstack(pts), np.vstack(pix), np.concatenate(view)


def test_the_basis_is_mrcals_and_zero_at_the_edges():
    flat = np.array([[0.0, 0.0, 0.0], [100.0, 35.0, 0.0], [200.0, 70.0, 0.0], [200.0, 0.0, 0.0]])
    basis = warp_basis(flat, target_extent(flat))
    assert basis[:, 0].tolist() == [0.0, 1.0, 0.0, 0.0] and basis[:, 1].tolist() == [0.0, 1.0, 0.0, 0.0]
    assert target_extent(flat + [0, 0, 5.0]) == target_extent(flat) and depth_range(flat + [0, 0, 5.0]) is None
    assert depth_range(np.vstack([flat, flat + [0, 0, 5.0]])) == (0.0, 5.0)  # two depths: a 2.5-D target, no bow


def test_a_bowed_board_is_fitted_and_its_sigmas_cover_the_truth():
    pw, pix, view = _capture(0.5, seed=3)
    flat = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE, target_warp=False)
    cal = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE)
    warp = cal.target_warp
    assert warp.estimated and abs(warp.coefficients_mm[0] - 0.5) < 4 * warp.sigma_mm[0]
    assert abs(warp.coefficients_mm[1]) < 4 * warp.sigma_mm[1]
    z_flat = np.abs(flat.errors(CAM)[:3] / flat.intrinsic_sigma[:3])
    z = np.abs(cal.errors(CAM)[:3] / cal.intrinsic_sigma[:3])
    assert z.max() < 4 and z_flat.max() > z.max()  # held flat, the focal length is sigmas off
    assert cal.rms_px < 0.145 and cal.rms_px < flat.rms_px  # the noise (0.1 px per axis), not the bow
    record = CalibrationFile.from_calibration(cal).to_dict()["target_warp"]
    assert record["estimated"] is True and record["extent_mm"] == [0.0, 200.0, 0.0, 140.0]
    (w,) = [w for w in cal.warnings if w["code"] == "target-warp"]
    assert w["message"].startswith("the board is not flat: it bows by 0.")


def test_the_opencv_export_of_a_bowed_board_says_its_errors_are_of_the_fitted_board(tmp_path, capsys):
    """The file's per-view errors reproduce with the fitted board's points; the export warns that the declared ones
    add the bow's misfit (a new user found 0.172 px against the file's 0.156 on OpenCV's samples, silently)."""
    import cv2

    from tiltcal.cli.main import main

    pw, pix, view = _capture(0.5, seed=3)
    cal = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE)
    cf = CalibrationFile.from_calibration(cal)
    cf.save(tmp_path / "c.json")
    assert cf.target_fitted and main(["export", str(tmp_path / "c.json"), "-o", str(tmp_path / "c.yml")]) == 0
    (line,) = [x for x in capsys.readouterr().err.splitlines() if "warning" in x]
    assert "c.json: the calibration fitted the target" in line and "CalibrationFile.fitted_points" in line
    fs = cv2.FileStorage(str(tmp_path / "c.yml"), cv2.FILE_STORAGE_READ)
    k, d, ext = (fs.getNode(n).mat() for n in ("camera_matrix", "distortion_coefficients", "extrinsic_parameters"))
    per_view = fs.getNode("per_view_reprojection_errors").mat().ravel()
    for points, same in ((cf.fitted_points(pw), True), (pw, False)):
        rms = []
        for v in range(len(ext)):
            got, _ = cv2.projectPoints(points[view == v], ext[v, :3], ext[v, 3:], k, d)
            rms.append(np.sqrt(np.mean(np.sum((got[:, 0] - pix[view == v]) ** 2, axis=1))))
        assert np.allclose(rms, per_view, rtol=1e-6) == same
    flat = CalibrationFile.from_calibration(calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE, target_warp=False))
    assert not flat.target_fitted


@pytest.mark.parametrize("seed", [0, 1])
def test_a_flat_board_is_checked_and_left_flat(seed):
    pw, pix, view = _capture(0.0, seed=seed)
    cal = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE)
    assert not cal.target_warp.estimated and cal.target_warp.chi2 < 18.42
    assert "target-warp" not in [w["code"] for w in cal.warnings]
    assert not cal.target_warp.stretch_shown and "target-stretch" not in [w["code"] for w in cal.warnings]


@pytest.mark.parametrize("sag_mm, declared", [(1.0, "Z = 0"), (0.0, "Z = 0"), (1.0, "Y = 0"), (1.0, "measured")])
def test_a_board_of_two_rows_has_its_bow_measured_along_x_alone(sag_mm, declared):
    # on two rows 1 - y_n^2 is 0 at every point: the bow's y coefficient is unmeasured, not the whole bow (which left
    # f 5 sigma off with no warning); in the board's own frame it is 1e-15 or 4e-6, not 0 (a 5e11 mm bow in the file,
    # which its reader then refused)
    pw, pix, view = _capture(sag_mm, seed=1, rows=2)
    if declared == "Y = 0":
        pw = pw[:, [0, 2, 1]] * [1.0, -1.0, 1.0]
    elif declared == "measured":
        board, point = np.unique(pw, axis=0, return_inverse=True)
        pw = pw + np.c_[np.zeros((len(pw), 2)), np.random.default_rng(0).normal(0, 0.01, len(board))[point]]
    cal = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE)
    warp = cal.target_warp
    assert warp.bow_measured.tolist() == [True, False]
    sag = -sag_mm if declared == "Y = 0" else sag_mm  # (x, -Z, Y): the bow towards -Y, the frame's normal +Y
    assert abs(warp.coefficients_mm[0] - sag) < 4 * warp.sigma_mm[0] and warp.coefficients_mm[1] == 0.0
    assert abs(cal.errors(CAM)[0] / cal.intrinsic_sigma[0]) < 3
    warned = [w["message"] for w in cal.warnings if w["code"] == "target-warp"]
    assert warp.estimated == bool(sag_mm) and len(warned) == bool(sag_mm)
    assert all("an unmeasured amount along y" in m for m in warned)
    doc = CalibrationFile.from_calibration(cal).to_dict()
    assert doc["target_warp"]["sigma_mm"][1] is None and np.isfinite(doc["target_warp"]["chi2"])
    assert CalibrationFile.from_dict(doc).to_dict()["target_warp"] == doc["target_warp"]  # read back


def test_warped_stretches_x_about_the_extent_centre():
    flat = np.array([[0.0, 0.0, 0.0], [100.0, 70.0, 0.0], [200.0, 140.0, 0.0]])
    out = warped(flat, (0.0, 0.0), target_extent(flat), 0.01)
    np.testing.assert_allclose(out[:, 0], [-1.0, 100.0, 201.0])
    np.testing.assert_array_equal(out[:, 1:], flat[:, 1:])


@pytest.mark.parametrize("scale, stretch", [((1.003, 1.0), 0.003), ((1.0, 1.003), 1 / 1.003 - 1)])
def test_a_stretched_print_is_fitted_and_the_camera_is_right(scale, stretch):
    """x printed 0.3 % wide, or y: the y pitch is the gauge, so a y stretch is an x one of the other sign."""
    pw, pix, view = _capture(0.0, seed=4, scale=scale)
    cal = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE)
    warp = cal.target_warp
    assert warp.estimated and warp.fits_stretch and not warp.fits_bow
    assert abs(warp.stretch - stretch) < 4 * warp.stretch_sigma < 0.002
    z = np.abs(cal.errors(CAM)[:3] / cal.intrinsic_sigma[:3])
    assert z.max() < 4 and cal.rms_px < 0.145
    (w,) = [w for w in cal.warnings if w["code"] == "target-stretch"]
    assert w["message"].startswith("the board is stretched: its x pitch is 0.") and "y pitch" in w["message"]
    cf = CalibrationFile.from_calibration(cal)
    record = cf.to_dict()["target_warp"]
    assert record["stretch_estimated"] is True and record["bow_estimated"] is False
    np.testing.assert_allclose(cf.fitted_points(pw), warp.board(pw))  # the points the file's residuals are of
    assert np.ptp(cf.fitted_points(pw)[:, 0]) == pytest.approx(200.0 * (1 + warp.stretch))
    assert np.all(cf.fitted_points(pw)[:, 2] == 0)


def test_a_stretch_held_as_declared_is_warned_of():
    pw, pix, view = _capture(0.0, seed=4, scale=(1.003, 1.0))
    cal = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE, target_warp=False, acceptance=False)
    assert not cal.target_warp.estimated and cal.target_warp.stretch_shown
    (w,) = [w for w in cal.warnings if w["code"] == "target-stretch"]
    assert "held as declared (--flat-target" in w["message"] and "the sigmas do not include it" in w["message"]


def _target_25d(depth_scale=1.0, xy_scale=1.0, seed=0, n_views=8):
    """8 views of a 2.5-D target (13 x 13 corners at 4 depths), built ``xy_scale`` and ``depth_scale`` times the
    declared one."""
    from tiltcal.sim.simulate import multiview_dataset

    data = multiview_dataset(CAM_25D, n_views, 0.1, seed=seed, corners=13)
    real = data.points_w * [xy_scale, xy_scale, depth_scale]
    poses = data.poses
    pix = np.vstack([project(CAM_25D, poses[v], real[data.view == v]) for v in range(n_views)])
    pix += np.random.default_rng(seed).normal(0, 0.1, pix.shape)
    return data.points_w, pix, data.view, data.image_size


CAM_25D = Intrinsics(8.4, (320.0, 240.0), 0.0021966, -1.3001e-05, 0.0, np.radians(4.0), (0.01, 0.01))


@pytest.mark.parametrize("depth_scale, xy_scale", [(1.01, 1.0), (1.0, 1.002)])
def test_a_25d_target_whose_depths_are_off_is_fitted_and_the_camera_is_right(depth_scale, xy_scale):
    """Depth steps 1 % long, or the grids 0.2 % large (the y pitch is the gauge: the depths then 0.2 % short)."""
    pw, pix, view, size = _target_25d(depth_scale, xy_scale)
    cal = calibrate(pw, pix, view, CAM_25D.pixel_size_mm, size)
    warp = cal.target_warp
    expected = depth_scale / xy_scale - 1
    assert warp.estimated and warp.fits_depth and not warp.fits_bow and warp.depth_range_mm == (0.0, 45.0)
    assert abs(warp.depth_scale - expected) < 4 * warp.depth_scale_sigma < abs(expected)
    z = np.abs(cal.errors(CAM_25D)[:3] / cal.intrinsic_sigma[:3])
    assert z.max() < 4
    (w,) = [w for w in cal.warnings if w["code"] == "target-depth"]
    assert w["message"].startswith("the target's depths are not as declared: its depth steps are ")
    cf = CalibrationFile.from_calibration(cal)
    assert cf.to_dict()["target_warp"]["depth_scale_estimated"] is True
    np.testing.assert_allclose(cf.fitted_points(pw), warp.board(pw))
    assert np.ptp(cf.fitted_points(pw)[:, 2]) == pytest.approx(45.0 * (1 + warp.depth_scale))


def test_a_25d_target_keeps_its_declared_axes_turned_or_not():
    # a 9 x 6 grid (20 mm) in 10 steps of 10 mm: a lattice is a stack along each of its axes; a frame found from the
    # points' places took it for a stack along its y, turned or with its steps finer than its pitch: every pose 1 % off
    grid = np.stack(np.meshgrid(np.arange(9.0) * 20, np.arange(6.0) * 20, np.arange(10.0) * 10), -1).reshape(-1, 3)
    for turn in (np.eye(3), rodrigues(np.array((0.05, 0.02, 0.0))), rodrigues(np.array((0.4, 0.3, 0.2)))):
        assert board_frame(grid @ turn.T) is None


def test_a_target_that_is_no_stack_of_planes_keeps_its_declared_axes():
    pts = np.random.default_rng(0).uniform(0, 100, (200, 3))
    assert board_frame(pts) is None
    grid = np.stack(np.meshgrid(np.arange(5.0) * 10, np.arange(5.0) * 10, [0.0, 15.0, 30.0, 45.0]), -1).reshape(-1, 3)
    assert board_frame(grid) is None  # a stack along Z, deeper than wide: its own frame (once NaN axes)


def test_a_25d_target_as_declared_is_left_as_declared():
    pw, pix, view, size = _target_25d()
    cal = calibrate(pw, pix, view, CAM_25D.pixel_size_mm, size)
    assert not cal.target_warp.estimated and cal.target_warp.depth_z < 3.891
    assert not {"target-depth", "target-stretch", "target-warp"} & {w["code"] for w in cal.warnings}
    record = CalibrationFile.from_calibration(cal).to_dict()["target_warp"]
    assert record["depth_range_mm"] == [0.0, 45.0] and record["depth_scale_estimated"] is False


def test_a_board_declared_with_depths_jittered_by_rounding_is_a_board():
    """Z within 1e-9 mm of 0 (a CSV's rounding): once taken for a 2.5-D target, its bow unchecked and f 8 sigma off."""
    pw, pix, view = _capture(0.5, seed=3)
    pw = pw + [0.0, 0.0, 1e-9] * np.sign(np.sin(np.arange(len(pw))))[:, None]
    cal = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE)
    assert cal.target_warp.estimated and cal.target_warp.fits_bow and cal.target_warp.depth_range_mm is None
    assert np.all(np.abs(cal.errors(CAM)[:3] / cal.intrinsic_sigma[:3]) < 4)


@pytest.mark.parametrize("edit, key", [
    ({"depth_range_mm": None, "depth_scale_estimated": True}, "target_warp.depth_range_mm"),
    ({"depth_range_mm": [0.0]}, "target_warp.depth_range_mm"),
    ({"stretch": "0.003"}, "target_warp.stretch"),
    ({"coefficients_mm": [0.1, 0.2, 0.3]}, "target_warp.coefficients_mm"),
    ({"estimated": "no"}, "target_warp.estimated"),
    ({"extent_mm": [0.0, 200.0]}, "target_warp.extent_mm"),
])
def test_a_calibration_file_with_a_broken_target_warp_is_refused_naming_the_key(edit, key):
    pw, pix, view = _capture(0.0, seed=4, scale=(1.003, 1.0))
    doc = CalibrationFile.from_calibration(calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE)).to_dict()
    doc["target_warp"].update(edit)
    with pytest.raises((TypeError, ValueError), match=key.replace(".", r"\.")):
        CalibrationFile.from_dict(doc)


@pytest.mark.parametrize("declared", ["X-Z plane", "any plane"])
def test_a_board_declared_in_another_plane_is_deformed_in_its_own(declared):
    """The bowed, stretched board of the Z = 0 test declared in the plane Y = 0, or turned and moved anyhow: the
    same calibration (its frame along the grid, its normal the bow's direction), and the file's points on it. Taken
    for a 2.5-D target before, a 1 mm bow gave f 3-3.5 sigma off or was refused as systematic."""
    pw, pix, view = _capture(1.0, seed=1, scale=(1.003, 1.0))
    turn = (np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) if declared == "X-Z plane"
            else rodrigues(np.array([0.7, -0.4, 0.3])))
    other = pw @ turn.T + [10.0, -5.0, 3.0]
    frame = board_frame(other)
    assert board_frame(pw) is None and frame is not None
    np.testing.assert_allclose(frame.to_world(frame.to_board(other)), other, atol=1e-9)
    np.testing.assert_allclose(np.abs(frame.rotation @ turn[:, 0]), [1.0, 0.0, 0.0], atol=1e-9)  # x along the grid
    flat, turned = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE), calibrate(other, pix, view, CAM.pixel_size_mm,
                                                                                 SIZE)
    assert flat.target_warp.fits_bow and flat.target_warp.fits_stretch
    for name in ("fits_bow", "fits_stretch", "fits_depth"):
        assert getattr(turned.target_warp, name) == getattr(flat.target_warp, name)
    # the bow's sign is along the frame's normal (+Y for Y = 0): the same board either way (the points below)
    np.testing.assert_allclose(np.abs(turned.target_warp.coefficients_mm), np.abs(flat.target_warp.coefficients_mm),
                               atol=1e-6)
    assert turned.target_warp.stretch == pytest.approx(flat.target_warp.stretch, abs=1e-8)
    np.testing.assert_allclose(turned.intrinsics.vector(flat.model.parameter_names),
                               flat.intrinsics.vector(flat.model.parameter_names), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(turned.intrinsic_sigma, flat.intrinsic_sigma, rtol=1e-4)
    assert [w["code"] for w in turned.warnings] == [w["code"] for w in flat.warnings]
    cf = CalibrationFile.from_dict(CalibrationFile.from_calibration(turned).to_dict())  # through the JSON
    assert cf.target_warp["board_frame"] is not None
    np.testing.assert_allclose(cf.fitted_points(other), turned.target_warp.board(other), atol=1e-9)
    np.testing.assert_allclose(cf.fitted_points(other), flat.target_warp.board(pw) @ turn.T + [10.0, -5.0, 3.0],
                               atol=1e-6)  # the same deformed board, turned


def test_a_board_jittered_in_z_or_turned_in_its_plane_is_one_bowed_board():
    """Z jittered by 3e-7 of the extent (planar to the views, 2.5-D to a Z-range test: the bow went unchecked and u0
    94 sigma off), or the grid turned 30 deg in the plane Z = 0 (the bow's basis along X and Y: 1.59 mm for 1 mm):
    the bow fitted as the board's."""
    pw, pix, view = _capture(1.0, seed=1)
    flat = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE)
    _, point = np.unique(pw, axis=0, return_inverse=True)  # each board point's own Z error, the same in every view
    jittered = pw + np.c_[np.zeros((len(pw), 2)), np.random.default_rng(0).normal(0, 4.6e-5, point.max() + 1)[point]]
    assert depth_range(jittered) is None and board_frame(jittered) is not None
    turn = rodrigues(np.array([0.0, 0.0, np.radians(30.0)]))
    for declared in (jittered, pw @ turn.T):
        cal = calibrate(declared, pix, view, CAM.pixel_size_mm, SIZE)
        assert cal.target_warp.fits_bow and cal.target_warp.depth_range_mm is None
        np.testing.assert_allclose(np.sort(np.abs(cal.target_warp.coefficients_mm)),
                                   np.sort(np.abs(flat.target_warp.coefficients_mm)), atol=3e-3)
        np.testing.assert_allclose(cal.intrinsics.vector(flat.model.parameter_names),
                                   flat.intrinsics.vector(flat.model.parameter_names), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("edit", ["reflection", "empty extent"])
def test_an_edited_board_frame_or_extent_is_refused_on_reading(edit):
    pw, pix, view = _capture(1.0, seed=1)
    cal = calibrate(pw @ rodrigues(np.array([0.7, -0.4, 0.3])).T, pix, view, CAM.pixel_size_mm, SIZE)
    doc = CalibrationFile.from_calibration(cal).to_dict()
    if edit == "reflection":
        rows = doc["target_warp"]["board_frame"]["rotation"]
        rows[2] = [-x for x in rows[2]]
    else:
        doc["target_warp"]["extent_mm"][1] = doc["target_warp"]["extent_mm"][0]
    with pytest.raises(ValueError, match="determinant|x_min < x_max"):
        CalibrationFile.from_dict(doc)


@pytest.mark.parametrize("spec", ["9x6", "5x5", "circles:7x5:15", "acircles:4x11:20", "charuco:7x5:15:11:DICT_5X5_100"])
def test_the_board_frame_runs_along_every_targets_edges(spec):
    """At Z = 0 along X and Y: no frame (the board's own); turned 30 deg in its plane: its x at 30 deg. An asymmetric
    circle grid's nearest neighbours are diagonal: its edges are the tighter box's."""
    from tiltcal.images.targets import parse_target

    xy = parse_target(spec, 10.0 if ":" not in spec else None).points_mm()
    pw = np.column_stack([xy, np.zeros(len(xy))])
    assert board_frame(pw) is None
    frame = board_frame(pw @ rodrigues(np.array([0.0, 0.0, np.radians(30.0)])).T)
    assert np.degrees(np.arctan2(frame.rotation[0, 1], frame.rotation[0, 0])) == pytest.approx(30.0, abs=1e-6)


def test_points_without_one_grid_keep_the_declared_axes():
    """Random points, or two boards turned 30 deg apart, have no one grid direction: their frame is the declared one
    (a frame from their nearest neighbours turned the bow's basis: 8 of 13 bowed random boards were refused)."""
    rng = np.random.default_rng(5)
    scattered = np.column_stack([rng.uniform(0, 200, 88), rng.uniform(0, 140, 88), np.zeros(88)])
    gx, gy = np.meshgrid(np.arange(6) * 20.0, np.arange(8) * 20.0)
    board = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    two = np.vstack([board, board @ rodrigues(np.array([0.0, 0.0, np.radians(30.0)])).T + [200.0, 0.0, 0.0]])
    for pw in (scattered, two):
        assert board_frame(pw) is None
        frame = board_frame(pw[:, [0, 2, 1]])  # the same points declared at Y = 0: x along the world's X
        np.testing.assert_allclose(frame.rotation[0], [1.0, 0.0, 0.0], atol=1e-9)


def test_the_warp_steps_cluster_ratio_is_one_with_white_noise_and_grows_with_errors_shared_within_views():
    """The views' scores sum to the step's score (the step is ``S^-1`` of their sum), their cluster ratio is about
    1 with independent noise (the fit's leverage within a view makes it a little less) and grows when each view's
    errors share a smooth field, which widens the step's variance (``NuisanceStep.cluster_covariance``) beyond the
    model's."""
    from tiltcal.solve.nuisance import nuisance_step
    from tiltcal.solve.refine import refine
    from tiltcal.solve.target_warp import deformation_columns

    white, shared = [], []
    for seed in range(6):
        pw, pix, view = _capture(0.0, seed=seed)
        cal = calibrate(pw, pix, view, CAM.pixel_size_mm, SIZE, model="k2", target_warp=False)
        extent = target_extent(pw)
        measured = np.array([True, True, True, False])
        for pixels, out in ((pix, white), (pix + _fields(pix, view, seed), shared)):
            ref = refine(pw, pixels, view, cal.intrinsics, cal.poses, model=cal.model)
            columns, jac = deformation_columns(ref, pw, view, pw, extent, None, measured, None)
            step = nuisance_step(ref, None, view, columns, jac)
            inv = step.covariance / step.noise_variance
            assert inv @ step.view_scores.sum(axis=0) == pytest.approx(step.step, rel=1e-6, abs=1e-12)
            out.append(step.cluster_ratio(np.arange(view.max() + 1)))
            if out is shared:
                wide = step.cluster_covariance(np.arange(view.max() + 1))
                assert np.all(np.diag(wide) >= np.diag(step.covariance) * (1 - 1e-12))
    assert 0.5 < np.mean(white) < 1.3
    assert np.mean(shared) > 3 * np.mean(white)


def _fields(pix, view, seed):
    """Each view's own smooth error field (quadratic in the image, 3 times the 0.1 px noise)."""
    rng = np.random.default_rng(100 + seed)
    x = (pix - np.array(SIZE) / 2) / (np.array(SIZE) / 2)
    basis = np.column_stack([np.ones(len(x)), x[:, 0], x[:, 1], x[:, 0] * x[:, 1], x[:, 0] ** 2, x[:, 1] ** 2])
    coefficients = rng.normal(0.0, 0.3, (view.max() + 1, 6, 2))
    return np.einsum("nb,nbk->nk", basis, coefficients[view])
