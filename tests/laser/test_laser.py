"""Laser triangulation (tiltcal.laser.sheet) and the camera's joint covariance (tiltcal.model.covariance).

Every answer is checked against a reference that does not share the code under test: the truth of a
simulation, OpenCV's projection, central finite differences, the dense covariance of the calibration,
or a Monte Carlo of the noise. Seeded and fast (the whole file runs in a few seconds).
"""

import json
import re

import numpy as np
import pytest

from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.laser import sheet as laser
from tiltcal.laser.line_residuals import line_correlation
from tiltcal.model.camera import Intrinsics, Pose, project, to_opencv
from tiltcal.model.covariance import CameraCovariance
from tiltcal.model.parameters import lens_model
from tiltcal.model.rotations import matrix_to_rodrigues, rodrigues
from tiltcal.sim.simulate import (
    board_line,
    laser_scene,
    paper_camera,
    planar_dataset,
    profile_sheet,
    scheimpflug_camera,
)
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.refine import cramer_rao_bound, refine

# one worker runs this module (pytest -n 2 --dist loadgroup): its module fixtures are made once, not per worker
pytestmark = pytest.mark.xdist_group("laser")

cv2 = pytest.importorskip("cv2")

NAMES = lens_model("k2+tilt").parameter_names
C = len(NAMES)
ORIGIN = Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
# the board of laser_scene: 11 x 8 inner corners of 7 mm, and the square beyond them that the line covers
BOARD_CENTRE_W = np.array([35.0, 24.5, 0.0])
BOARD_EXTENT = (-7.0, -7.0, 77.0, 56.0)
IMAGE = (640, 480)


def laser_points(pixels, view, n_views, z_mm=None, rows=None, ids=None):
    n = len(pixels)
    return laser.LaserPoints(
        np.asarray(pixels, float),
        np.asarray(view, int),
        np.zeros(n) if z_mm is None else np.asarray(z_mm, float),
        tuple(f"v{i}" for i in range(n_views)) if ids is None else tuple(ids),
        np.arange(n) if rows is None else np.asarray(rows, int),
    )


def scene_laser(scene, **kw):
    return laser_points(scene.laser_pixels, scene.laser_view, len(scene.boards.poses), **kw)


def crb_camera(boards, noise_px=0.1):
    """The corners' Cramer-Rao covariance of a scene's calibration, in blocks."""
    crb = cramer_rao_bound(boards.points_w, boards.view, boards.intrinsics, boards.poses, noise_px, model="k2+tilt")
    return CameraCovariance.from_parameter_covariance(NAMES, crb), crb


def scaled_max_diff(a, b, cov):
    """``max |a - b|`` in units of the standard deviations of ``cov`` (``a``, ``b`` covariances like it)."""
    s = np.sqrt(np.diag(cov))
    return float(np.max(np.abs(a - b) / np.outer(s, s)))


def board_pose(normal_cam, centre_cam, roll_rad=0.0) -> Pose:
    """A pose of the laser_scene board: its normal ``R e3`` along ``normal_cam``, its centre at ``centre_cam``."""
    e3 = np.asarray(normal_cam, float) / np.linalg.norm(normal_cam)
    e1 = np.cross([0.0, 1.0, 0.0], e3)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e3, e1)
    r = np.column_stack([e1, e2, e3]) @ rodrigues(np.array([0.0, 0.0, roll_rad]))
    return Pose.from_arrays(matrix_to_rodrigues(r), np.asarray(centre_cam, float) - r @ BOARD_CENTRE_W)


def turned(v, axis, angle_deg):
    """``v`` turned by ``angle_deg`` about ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return rodrigues(np.radians(angle_deg) * axis) @ np.asarray(v, float)


def lines_on(intr, poses, sheet, z_mm=(), step_mm=0.5):
    """The noise-free laser line of ``sheet`` on every board of ``poses``: world points, pixels, view, z."""
    out = [], [], [], []
    for v, pose in enumerate(poses):
        z = z_mm[v] if len(z_mm) else 0.0
        pw, pix = board_line(intr, pose, sheet, IMAGE, BOARD_EXTENT, step_mm, z)
        for acc, x in zip(out, (pose.to_lens(pw), pix, np.full(len(pw), v), np.full(len(pw), z))):
            acc.append(x)
    return tuple(np.concatenate(a) for a in out)


def toy_camera(n_views):
    """A valid camera covariance for constructed poses (only the refusals and the angles use it)."""
    k, _ = crb_camera(laser_scene(noise_px=0.0, seed=0).boards)
    return CameraCovariance(NAMES, k.intrinsic, np.zeros((n_views, 6, C)), np.tile(1e-8 * np.eye(6), (n_views, 1, 1)))


# --- fixtures ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def calibration():
    ds = planar_dataset(paper_camera(), n_views=8)
    cal = calibrate(
        ds.points_w, ds.pixels, ds.view, pixel_size_mm=(0.01, 0.01), image_size=ds.image_size, model="k2+tilt"
    )
    assert cal.model.parameter_names == NAMES
    return cal


@pytest.fixture(scope="module")
def truth():
    """The noise-free scene, the corners' Cramer-Rao camera covariance at 0.1 px."""
    scene = laser_scene(noise_px=0.0, seed=0)
    camera, crb = crb_camera(scene.boards)
    return scene, camera, crb


N_SEEDS = 12


@pytest.fixture(scope="module")
def monte_carlo():
    """Per seed and method: chi^2 of q, the profile's RMS error and RMS sigma, the noise estimate.

    Each seed: a noisy scene (0.1 px on corners and laser pixels), the camera refined from its corners
    (its least-squares covariance, no widening), both fits, and the profile measured from its noisy pixels.
    """
    out = {m: {"chi2": [], "err": [], "sigma": [], "noise": []} for m in laser.METHODS}
    for seed in range(N_SEEDS):
        scene = laser_scene(noise_px=0.1, seed=seed)
        b = scene.boards
        ref = refine(b.points_w, b.pixels, b.view, b.intrinsics, b.poses, model="k2+tilt")
        camera = CameraCovariance.from_parameter_covariance(NAMES, ref.parameter_covariance)
        for method in laser.METHODS:
            fit = laser.fit_sheet(ref.intrinsics, ref.poses, camera, scene_laser(scene), method)
            dq = fit.sheet.q - scene.sheet.q
            prof = laser.measure_profile(fit.intrinsics, fit.names, fit.sheet, fit.covariance, fit.noise_px,
                                         scene.profile_pixels)
            r = out[method]
            r["chi2"].append(float(dq @ np.linalg.solve(fit.q_covariance, dq)))
            r["err"].append(float(np.sqrt(np.mean(np.sum((prof.points_mm - scene.profile_mm) ** 2, axis=1)))))
            r["sigma"].append(float(np.sqrt(np.mean(prof.sigma_mm**2))))
            r["noise"].append(fit.noise_px)
    return {m: {k: np.array(v) for k, v in d.items()} for m, d in out.items()}


# --- 1. CameraCovariance ----------------------------------------------------------------------------------


def test_camera_covariance_blocks_equal_the_dense_covariance(calibration):
    ls = calibration.refinement.parameter_covariance
    dense = ls.dense()
    n_v = ls.n_views
    assert n_v == 8 and np.all(np.isfinite(dense))
    cc = CameraCovariance.from_parameter_covariance(NAMES, ls)
    assert cc.names == NAMES and cc.n_views == n_v and cc.free.all()
    pose_idx = [slice(C + 6 * v, C + 6 * v + 6) for v in range(n_v)]
    s = np.sqrt(np.diag(dense))
    norm = lambda a, i, j: a / np.outer(s[i], s[j])  # in units of the sigmas

    np.testing.assert_allclose(norm(cc.intrinsic - dense[:C, :C], slice(0, C), slice(0, C)), 0, atol=1e-10)
    k_inv = np.linalg.inv(cc.intrinsic)
    for v in range(n_v):
        pv = pose_idx[v]
        np.testing.assert_allclose(norm(cc.cross[v] - dense[pv, :C], pv, slice(0, C)), 0, atol=1e-10)
        np.testing.assert_allclose(norm(cc.pose[v] - dense[pv, pv], pv, pv), 0, atol=1e-10)
        for w in range(n_v):
            if w != v:  # poses independent given the intrinsics: Cov(v, w) = X_v K^-1 X_w^T
                off = cc.cross[v] @ k_inv @ cc.cross[w].T
                np.testing.assert_allclose(norm(off - dense[pv, pose_idx[w]], pv, pose_idx[w]), 0, atol=1e-8)

    # propagate / cross_with_intrinsics against A D A^T, A D[:, :C] (A scaled to the sigmas)
    rng = np.random.default_rng(7)
    m = 4
    a_k = rng.normal(size=(m, C)) / s[:C]
    a_v = rng.normal(size=(n_v, m, 6)) / s[C:].reshape(n_v, 1, 6)
    a = np.hstack([a_k, a_v.transpose(1, 0, 2).reshape(m, -1)])
    ref = a @ dense @ a.T
    got = cc.propagate(a_k, a_v)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    np.testing.assert_allclose(got, got.T, rtol=0, atol=1e-12 * np.abs(ref).max())
    cross_ref = a @ dense[:, :C]
    np.testing.assert_allclose(cc.cross_with_intrinsics(a_k, a_v) / s[:C], cross_ref / s[:C], rtol=0,
                               atol=1e-9 * np.abs(cross_ref / s[:C]).max())

    # whitening: the residual map W (r = W d) has W D W^T = I, i.e. W^T W = D^-1
    idx, lk_inv, lv_inv, b = cc.whitening()
    np.testing.assert_array_equal(idx, np.arange(C))
    w_map = np.zeros_like(dense)
    w_map[:C, :C] = lk_inv
    for v in range(n_v):
        rows = slice(C + 6 * v, C + 6 * v + 6)
        w_map[rows, rows] = lv_inv[v]
        w_map[rows, :C] = -lv_inv[v] @ b[v]
    np.testing.assert_allclose(w_map @ dense @ w_map.T, np.eye(len(dense)), rtol=0, atol=1e-7)
    d_inv = np.linalg.inv(dense / np.outer(s, s))
    np.testing.assert_allclose(np.outer(s, s) * (w_map.T @ w_map), d_inv, rtol=0, atol=1e-6 * np.abs(d_inv).max())


def test_camera_covariance_widened_intrinsics_keep_the_conditional(calibration):
    """Replacing K: the poses follow it through the same B_v, C_v (module docstring)."""
    ls = calibration.refinement.parameter_covariance
    plain = CameraCovariance.from_parameter_covariance(NAMES, ls)
    k2 = 3.0 * ls.intrinsic
    wide = CameraCovariance.from_parameter_covariance(NAMES, ls, k2)
    np.testing.assert_array_equal(wide.intrinsic, k2)
    (b0, c0), (b1, c1) = plain.conditional(), wide.conditional()
    np.testing.assert_allclose(b1, b0, rtol=1e-9, atol=1e-12 * np.abs(b0).max())
    np.testing.assert_allclose(c1, c0, rtol=0, atol=1e-9 * np.abs(c0).max())
    # C_v is the pose covariance given the intrinsics: P - X K^-1 X^T of the dense matrix
    dense = ls.dense()
    for v in range(ls.n_views):
        pv = slice(C + 6 * v, C + 6 * v + 6)
        ref = dense[pv, pv] - dense[pv, :C] @ np.linalg.solve(dense[:C, :C], dense[:C, pv])
        np.testing.assert_allclose(c0[v], ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_calibration_json_round_trips_the_covariance(calibration):
    f = CalibrationFile.from_calibration(calibration)
    doc = f.to_dict()
    assert "covariance" in doc and doc["covariance"] is not None
    cc = f.camera_covariance
    # the file holds the widened intrinsic covariance (what `uncertainty` reports)
    np.testing.assert_allclose(cc.intrinsic, calibration.intrinsic_covariance, rtol=1e-12, atol=0)
    back = CalibrationFile.from_dict(json.loads(json.dumps(doc))).camera_covariance
    assert back is not None and back.names == cc.names == NAMES
    for key in ("intrinsic", "cross", "pose"):
        np.testing.assert_array_equal(getattr(back, key), getattr(cc, key))

    old = json.loads(json.dumps(doc))
    del old["covariance"]
    assert CalibrationFile.from_dict(old).camera_covariance is None
    old["covariance"] = None
    assert CalibrationFile.from_dict(old).camera_covariance is None


def _drop_last_column(m):
    return [row[:-1] for row in m]


MALFORMED = {
    "a string": lambda c: "not a covariance",
    "a list": lambda c: [1.0, 2.0],
    "intrinsics 7x6": lambda c: {**c, "intrinsics": _drop_last_column(c["intrinsics"])},
    "poses 6x5": lambda c: {**c, "poses": [_drop_last_column(p) for p in c["poses"]]},
    "one pose too few": lambda c: {**c, "poses": c["poses"][:-1]},
    "cross of the wrong views": lambda c: {**c, "pose_intrinsics": c["pose_intrinsics"][:-1]},
    "one view too few": lambda c: {**c, "pose_intrinsics": c["pose_intrinsics"][:-1], "poses": c["poses"][:-1]},
    "names reversed": lambda c: {**c, "parameters": c["parameters"][::-1]},
    "a name missing": lambda c: {**c, "parameters": c["parameters"][:-1]},
    "intrinsics a string": lambda c: {**c, "intrinsics": "abc"},
    "ragged intrinsics": lambda c: {**c, "intrinsics": [[1.0, 2.0], [3.0]]},
    "no poses": lambda c: {k: v for k, v in c.items() if k != "poses"},
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_calibration_json_refuses_a_malformed_covariance(calibration, case, tmp_path):
    """from_dict raises KeyError, TypeError or ValueError (its documented contract) naming the key;
    ``load`` turns each into an InputError, a ValueError, naming it too."""
    doc = json.loads(json.dumps(CalibrationFile.from_calibration(calibration).to_dict()))
    doc["covariance"] = MALFORMED[case](doc["covariance"])
    with pytest.raises((KeyError, TypeError, ValueError), match="covariance"):
        CalibrationFile.from_dict(doc)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="covariance"):
        CalibrationFile.load(path)


# --- 2. the rows' derivatives -----------------------------------------------------------------------------


FD_STEP = {"lambda": 1e-4, "u0": 1e-3, "v0": 1e-3, "k1": 1e-7, "k2": 1e-9, "rho": 1e-6, "sigma": 1e-6}


@pytest.fixture(scope="module")
def rows_problem():
    """Boards at Z != 0 with their noise-free laser lines, and a camera, poses and q off the truth."""
    rng = np.random.default_rng(11)
    scene = laser_scene(noise_px=0.0, seed=2, n_views=4)
    true_intr = Intrinsics(12.0, (326.0, 236.0), -1e-3, 4e-6, np.radians(5.0), np.radians(-2.0), (0.01, 0.01))
    z = np.array([2.5, -4.0, 0.0, 6.0])
    poses = scene.boards.poses
    x_cam, pix, view, z_mm = lines_on(true_intr, poses, scene.sheet, z, step_mm=3.0)
    lp = laser_points(pix, view, len(poses), z_mm)
    p = np.array([pose.vector() for pose in poses])
    q_true = scene.sheet.q
    return dict(intr=true_intr, poses=p, q=q_true, lp=lp, x=x_cam, rng=rng)


def test_sheet_rows_value_is_the_board_points_distance(rows_problem):
    """e is the signed distance to the sheet of the board point (the world point projected, not the ray)."""
    pr = rows_problem
    q = pr["q"] * np.array([1.01, 0.97, 1.02]) + np.array([3e-4, 0.0, -2e-4])
    e, g, jac = laser._sheet_rows(pr["intr"], NAMES, pr["poses"], q, pr["lp"])
    ref = (pr["x"] @ q - 1.0) / np.linalg.norm(q)
    assert np.abs(ref).max() > 0.1  # q is off the truth: the distances are not all 0
    np.testing.assert_allclose(e, ref, rtol=0, atol=1e-9)
    assert g.shape == (len(e), 2) and jac.shape == (len(e), C + 3 + 6)
    e0, _, _ = laser._sheet_rows(pr["intr"], NAMES, pr["poses"], pr["q"], pr["lp"])
    np.testing.assert_allclose(e0, 0.0, atol=1e-9)


def _central(f, x0, j, h):
    """``df/dx_j`` at ``x0`` by central differences of step ``h``."""
    step = np.zeros(len(x0))
    step[j] = h
    return (f(x0 + step) - f(x0 - step)) / (2 * h)


def _close_columns(got, ref, rtol=2e-6):
    """Each column equal to rtol of its largest entry."""
    for j in range(ref.shape[1]):
        scale = np.abs(ref[:, j]).max()
        assert scale > 0, j
        err = np.abs(got[:, j] - ref[:, j]).max()
        assert err <= rtol * scale, (j, err, scale)


def test_sheet_rows_derivatives_match_finite_differences(rows_problem):
    pr = rows_problem
    intr, lp = pr["intr"], pr["lp"]
    poses = pr["poses"] + pr["rng"].normal(0, [0.02, 0.02, 0.02, 1.0, 1.0, 1.0], pr["poses"].shape)
    q = pr["q"] * np.array([1.01, 0.97, 1.02]) + np.array([3e-4, 0.0, -2e-4])
    e, g, jac = laser._sheet_rows(intr, NAMES, poses, q, lp)
    rows = lambda i=intr, p=poses, qq=q, pts=lp: laser._sheet_rows(i, NAMES, p, qq, pts)[0]

    k0 = intr.vector(NAMES)
    fd_k = np.column_stack([
        _central(lambda k: rows(i=Intrinsics.from_vector(k, intr.pixel_size_mm, NAMES, intr)), k0, j, FD_STEP[n])
        for j, n in enumerate(NAMES)
    ])
    _close_columns(jac[:, :C], fd_k)

    fd_q = np.column_stack([_central(lambda qq: rows(qq=qq), q, j, 1e-7) for j in range(3)])
    _close_columns(jac[:, C : C + 3], fd_q)

    fd_pose = np.zeros((len(e), 6))
    for v in range(len(poses)):
        sel = lp.view == v
        for j, h in enumerate([1e-6] * 3 + [1e-4] * 3):
            step = np.zeros_like(poses)
            step[v, j] = h
            fd_pose[sel, j] = ((rows(p=poses + step) - rows(p=poses - step)) / (2 * h))[sel]
            others = rows(p=poses + step)[~sel] - e[~sel]  # a view's pose moves only its own rows
            assert np.abs(others).max() == 0.0
    _close_columns(jac[:, C + 3 :], fd_pose)

    fd_g = np.zeros_like(g)
    for j in range(2):
        d = np.zeros(2)
        d[j] = 1e-4
        plus = laser.LaserPoints(lp.pixels + d, lp.view, lp.z_mm, lp.view_ids, lp.rows)
        minus = laser.LaserPoints(lp.pixels - d, lp.view, lp.z_mm, lp.view_ids, lp.rows)
        fd_g[:, j] = (rows(pts=plus) - rows(pts=minus)) / 2e-4
    _close_columns(g, fd_g)


# --- 3. fit_sheet -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", laser.METHODS)
def test_fit_sheet_noise_free_is_the_true_sheet(truth, method):
    scene, camera, _ = truth
    b = scene.boards
    fit = laser.fit_sheet(b.intrinsics, b.poses, camera, scene_laser(scene), method)
    q = scene.sheet.q
    assert np.linalg.norm(fit.sheet.q - q) <= 1e-6 * np.linalg.norm(q)
    np.testing.assert_allclose(fit.sheet.normal, scene.sheet.normal, atol=1e-6)
    assert fit.sheet.distance_mm == pytest.approx(scene.sheet.distance_mm, rel=1e-6)
    assert fit.method == method and fit.names == NAMES
    assert fit.covariance.shape == (C + 3, C + 3)
    if method == "two-step":  # the joint's noise-free covariance: test_joint_covariance_precise_laser
        assert np.all(np.linalg.eigvalsh(fit.q_covariance) > 0)
    assert fit.rms_mm < 1e-6 and fit.rms_px < 1e-6
    # the camera stays where it was (the truth)
    np.testing.assert_allclose(fit.intrinsics.vector(NAMES), b.intrinsics.vector(NAMES), rtol=1e-7, atol=1e-12)
    for got, ref in zip(fit.poses, b.poses):
        np.testing.assert_allclose(got.vector(), ref.vector(), atol=1e-6)
    # the board-sheet angles, against the constructed boards
    n = np.asarray(scene.sheet.normal)
    ref_ang = [np.degrees(np.arccos(abs(p.matrix[:, 2] @ n))) for p in b.poses]
    np.testing.assert_allclose(fit.board_sheet_angle_deg, ref_ang, atol=1e-4)


@pytest.mark.parametrize("method", laser.METHODS)
def test_fit_sheet_boards_off_z0(rows_problem, method):
    """Laser lines on the board planes Z = 2.5, -4, 0, 6 mm (noise-free): triangulated where they are, and the sheet."""
    pr = rows_problem
    poses = [Pose.from_arrays(v[:3], v[3:]) for v in pr["poses"]]
    np.testing.assert_allclose(laser.triangulate_on_boards(pr["intr"], poses, pr["lp"]), pr["x"], rtol=0, atol=1e-9)
    boards = laser_scene(noise_px=0.0, seed=2, n_views=4).boards
    crb = cramer_rao_bound(boards.points_w, boards.view, pr["intr"], poses, 0.1, model="k2+tilt")
    camera = CameraCovariance.from_parameter_covariance(NAMES, crb)
    fit = laser.fit_sheet(pr["intr"], poses, camera, pr["lp"], method)
    assert np.linalg.norm(fit.sheet.q - pr["q"]) <= 1e-6 * np.linalg.norm(pr["q"])
    # z_mm ignored puts a view's points off the others' sheet by millimetres: refused, naming the view
    flat = laser.LaserPoints(pr["lp"].pixels, pr["lp"].view, np.zeros(len(pr["lp"].view)), pr["lp"].view_ids,
                             pr["lp"].rows)
    with pytest.raises(laser.SheetError, match=r"^view \S+: .* px \(RMS\) off the sheet .*z_mm"):
        laser.fit_sheet(pr["intr"], poses, camera, flat, "two-step")


@pytest.mark.parametrize("method", laser.METHODS)
def test_fit_sheet_does_not_depend_on_the_row_order(method):
    """The laser rows shuffled: the same sheet, covariance and noise; the residuals follow their rows."""
    scene = laser_scene(noise_px=0.1, seed=4, n_views=5)
    b = scene.boards
    camera, _ = crb_camera(b)
    lp = scene_laser(scene)
    perm = np.random.default_rng(13).permutation(len(lp.view))
    shuffled = laser.LaserPoints(lp.pixels[perm], lp.view[perm], lp.z_mm[perm], lp.view_ids, lp.rows[perm])
    f1 = laser.fit_sheet(b.intrinsics, b.poses, camera, lp, method)
    f2 = laser.fit_sheet(b.intrinsics, b.poses, camera, shuffled, method)
    np.testing.assert_allclose(f2.sheet.q, f1.sheet.q, rtol=1e-9)
    assert scaled_max_diff(f2.covariance, f1.covariance, f1.covariance) < 1e-6
    assert f2.noise_px == pytest.approx(f1.noise_px, rel=1e-8)
    np.testing.assert_allclose(f2.residual_px, f1.residual_px[perm], rtol=0, atol=1e-9)
    np.testing.assert_allclose(f2.residual_mm, f1.residual_mm[perm], rtol=0, atol=1e-9)


def test_sheet_sigmas_are_those_of_q():
    """normal_sigma_deg (RMS angle) and distance_sigma_mm against draws of q from q_covariance."""
    scene = laser_scene(noise_px=0.1, seed=1)
    b = scene.boards
    camera, _ = crb_camera(b)
    fit = laser.fit_sheet(b.intrinsics, b.poses, camera, scene_laser(scene), "two-step")
    draws = np.random.default_rng(14).multivariate_normal(fit.sheet.q, fit.q_covariance, size=20000)
    n0 = np.asarray(fit.sheet.normal)
    normals = draws / np.linalg.norm(draws, axis=1)[:, None]
    angle = np.degrees(np.arccos(np.clip(normals @ n0, -1, 1)))
    dist = 1.0 / np.linalg.norm(draws, axis=1)
    assert fit.normal_sigma_deg == pytest.approx(np.sqrt(np.mean(angle**2)), rel=0.03)
    assert fit.distance_sigma_mm == pytest.approx(np.std(dist), rel=0.03)
    assert fit.normal_sigma_deg > 0 and fit.distance_sigma_mm > 0


CHI2_BAND = (1.5, 5.0)  # mean of 12 chi^2(3): expected 3, sd 0.71; 2x wrong sigmas give 12 or 0.75


@pytest.mark.parametrize("method", laser.METHODS)
def test_fit_sheet_covariance_matches_the_monte_carlo(monte_carlo, method):
    """The q errors over 12 seeds against q_covariance: their mean chi^2 (3 dof) near 3.

    Observed: joint 3.45, two-step 2.22 (over 60 further seeds: 2.98 and 2.81). Sigmas 2x too small
    would give a mean near 12, 2x too large near 0.75: both outside the band.
    """
    chi2 = monte_carlo[method]["chi2"]
    assert len(chi2) == N_SEEDS
    assert CHI2_BAND[0] <= chi2.mean() <= CHI2_BAND[1], chi2


def test_fit_sheet_joint_noise_estimate(monte_carlo):
    """The joint's laser noise (across the line) is the simulated 0.1 px."""
    noise = monte_carlo["joint"]["noise"]
    assert noise.mean() == pytest.approx(0.1, rel=0.03), noise
    assert np.all(np.abs(noise / 0.1 - 1) < 0.1), noise


def test_fit_sheet_joint_profile_no_worse_than_two_step(monte_carlo):
    """Observed over 12 seeds: RMS profile error joint 0.305 mm, two-step 0.399 mm (60 more: 0.304, 0.430)."""
    joint, two = monte_carlo["joint"]["err"].mean(), monte_carlo["two-step"]["err"].mean()
    assert joint <= two, (joint, two)


@pytest.mark.parametrize("method", laser.METHODS)
def test_profile_sigma_matches_the_profile_error(monte_carlo, method):
    """The profile's sigma (calibration and pixel noise) against its actual error, loosely (errors correlate
    along a profile: 12 seeds are about 12 samples). Observed ratios of mean squares: joint 0.93, two-step 0.66."""
    r = monte_carlo[method]
    ratio = np.mean(r["err"] ** 2) / np.mean(r["sigma"] ** 2)
    assert 0.4 <= ratio <= 2.5, ratio


def test_fit_sheet_refuses_unknown_method_and_view_count(truth):
    scene, camera, _ = truth
    b = scene.boards
    with pytest.raises(ValueError, match="method"):
        laser.fit_sheet(b.intrinsics, b.poses, camera, scene_laser(scene), "svd")
    with pytest.raises(ValueError, match="poses"):
        laser.fit_sheet(b.intrinsics, b.poses[:-1], camera, scene_laser(scene))


# --- 4. measure_profile -----------------------------------------------------------------------------------


def test_measure_profile_noise_free_is_the_object(truth):
    scene, _, _ = truth
    intr = scene.boards.intrinsics
    prof = laser.measure_profile(intr, NAMES, scene.sheet, np.zeros((C + 3, C + 3)), 0.1, scene.profile_pixels)
    assert len(scene.profile_mm) > 100
    np.testing.assert_allclose(prof.points_mm, scene.profile_mm, rtol=0, atol=1e-9)
    assert np.all(np.isfinite(prof.sigma_mm)) and np.all(prof.sigma_mm > 0)


CAMERAS = {
    "scheimpflug": scheimpflug_camera(),
    "paper": paper_camera(),
    "strong": Intrinsics(10.0, (300.0, 250.0), -2.5e-3, 1e-5, np.radians(-6.0), np.radians(8.0), (0.01, 0.01)),
}


@pytest.mark.parametrize("camera", sorted(CAMERAS))
def test_measure_profile_on_the_sheet_and_reprojects_with_opencv(camera):
    intr = CAMERAS[camera]
    rng = np.random.default_rng(5)
    pixels = rng.uniform([0, 0], [639, 479], size=(300, 2))
    sheet = laser.Sheet(tuple(turned(profile_sheet().normal, [0.3, 0.2, 1.0], 7.0)), 95.0)
    prof = laser.measure_profile(intr, NAMES, sheet, np.zeros((C + 3, C + 3)), 0.1, pixels)
    x = prof.points_mm
    assert np.all(np.isfinite(x)) and np.all(x[:, 2] > 0)
    np.testing.assert_allclose(x @ np.asarray(sheet.normal), sheet.distance_mm, rtol=0, atol=1e-9)
    k, d = to_opencv(intr)
    back, _ = cv2.projectPoints(x.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, d)
    np.testing.assert_allclose(back.reshape(-1, 2), pixels, rtol=0, atol=1e-6)


def test_measure_profile_nan_behind_and_edge_on():
    """The plane Y = 5 mm: rays going up (y < 0) meet it behind the camera, rays within 1 deg of it edge-on."""
    intr = scheimpflug_camera()
    rng = np.random.default_rng(6)
    pixels = rng.uniform([0, 0], [639, 479], size=(400, 2))
    sheet = laser.Sheet((0.0, 1.0, 0.0), 5.0)
    prof = laser.measure_profile(intr, NAMES, sheet, np.zeros((C + 3, C + 3)), 0.1, pixels)
    k, d = to_opencv(intr)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    m = cv2.undistortPoints(pixels.reshape(-1, 1, 2), k, d, None, None, None, criteria).reshape(-1, 2)
    ang = np.degrees(np.arcsin(np.abs(m[:, 1]) / np.sqrt(1 + np.sum(m**2, axis=1))))
    expect_bad = (m[:, 1] <= 0) | (ang < laser.MIN_RAY_SHEET_ANGLE_DEG)
    clear = np.abs(ang - laser.MIN_RAY_SHEET_ANGLE_DEG) > 1e-3  # away from the threshold
    bad = np.isnan(prof.points_mm[:, 0])
    assert 50 < expect_bad.sum() < 350
    np.testing.assert_array_equal(bad[clear], expect_bad[clear])
    np.testing.assert_array_equal(np.isnan(prof.sigma_mm), bad)
    assert np.all(np.isnan(prof.points_mm[bad])) and np.all(np.isfinite(prof.points_mm[~bad]))


def test_measure_profile_sigma_of_the_pixel_noise():
    """Covariance 0: sigma_mm is the pixel noise's alone; against the RMS error of 400 noisy draws of 60 pixels."""
    scene = laser_scene(noise_px=0.0, seed=0)
    intr = scene.boards.intrinsics
    pix0 = project(intr, ORIGIN, scene.profile_mm[::10])
    x0 = scene.profile_mm[::10]
    zero = np.zeros((C + 3, C + 3))
    sigma = laser.measure_profile(intr, NAMES, scene.sheet, zero, 0.1, pix0).sigma_mm
    rng = np.random.default_rng(8)
    n_draws = 400
    noisy = pix0[None] + rng.normal(0.0, 0.1, (n_draws,) + pix0.shape)
    pts = laser.measure_profile(intr, NAMES, scene.sheet, zero, 0.1, noisy.reshape(-1, 2)).points_mm
    err2 = np.sum((pts.reshape(n_draws, -1, 3) - x0[None]) ** 2, axis=2)  # (draws, points)
    rms_emp, rms_sigma = np.sqrt(err2.mean()), np.sqrt(np.mean(sigma**2))
    assert rms_emp == pytest.approx(rms_sigma, rel=0.1), (rms_emp, rms_sigma)
    np.testing.assert_allclose(np.sqrt(err2.mean(axis=0)), sigma, rtol=0.2)  # each point too, loosely
    # noise_px scales it linearly
    s2 = laser.measure_profile(intr, NAMES, scene.sheet, zero, 0.2, pix0).sigma_mm
    np.testing.assert_allclose(s2, 2 * sigma, rtol=1e-12)


def test_measure_profile_sigma_of_the_calibration(truth):
    """Pixel noise 0: sigma_mm from the covariance of [intrinsics | q] alone, against 400 draws of them."""
    scene, camera, _ = truth
    b = scene.boards
    cov = laser.cramer_rao(b.intrinsics, b.poses, camera, scene_laser(scene), scene.sheet, 0.1)["two-step"]
    pix = project(b.intrinsics, ORIGIN, scene.profile_mm[::10])
    x0 = scene.profile_mm[::10]
    sigma = laser.measure_profile(b.intrinsics, NAMES, scene.sheet, cov, 0.0, pix).sigma_mm
    rng = np.random.default_rng(9)
    theta0 = np.concatenate([b.intrinsics.vector(NAMES), scene.sheet.q])
    err2 = []
    for theta in rng.multivariate_normal(theta0, cov, size=400):
        intr = Intrinsics.from_vector(theta[:C], b.intrinsics.pixel_size_mm, NAMES, b.intrinsics)
        pts = laser.measure_profile(intr, NAMES, laser.Sheet.from_q(theta[C:]), cov, 0.0, pix).points_mm
        err2.append(np.sum((pts - x0) ** 2, axis=1))
    err2 = np.array(err2)
    rms_emp, rms_sigma = np.sqrt(err2.mean()), np.sqrt(np.mean(sigma**2))
    assert rms_emp == pytest.approx(rms_sigma, rel=0.1), (rms_emp, rms_sigma)


# --- 5. refusals ------------------------------------------------------------------------------------------


def test_refuses_laser_pixels_in_one_view(truth):
    scene, camera, _ = truth
    b = scene.boards
    sel = scene.laser_view == 3
    lp = laser_points(scene.laser_pixels[sel], scene.laser_view[sel], len(b.poses))
    for method in laser.METHODS:
        with pytest.raises(laser.SheetError, match=r"laser pixels in 1 view"):
            laser.fit_sheet(b.intrinsics, b.poses, camera, lp, method)


def test_refuses_points_on_one_line(truth):
    """Two boards, their laser points all on the line where the two board planes meet."""
    scene, camera, _ = truth
    b = scene.boards
    (n0, n1) = (p.matrix[:, 2] for p in b.poses[:2])
    d0, d1 = (p.matrix[:, 2] @ np.asarray(p.tvec_mm) for p in b.poses[:2])
    u = np.cross(n0, n1)
    u /= np.linalg.norm(u)
    point = np.linalg.lstsq(np.vstack([n0, n1]), np.array([d0, d1]), rcond=None)[0]
    point = point + (200.0 - point[2]) / u[2] * u if abs(u[2]) > 0.1 else point
    x = point + np.linspace(-15, 15, 60)[:, None] * u
    assert np.all(x[:, 2] > 50)
    pix = project(b.intrinsics, ORIGIN, x)
    view = np.repeat([0, 1], 30)
    lp = laser_points(pix, view, len(b.poses))
    np.testing.assert_allclose(laser.triangulate_on_boards(b.intrinsics, b.poses, lp), x, atol=1e-8)
    with pytest.raises(laser.SheetError, match="one line"):
        laser.fit_sheet(b.intrinsics, b.poses, camera, lp)


def _parallel_boards_setup(angles_deg):
    """Boards through the working point at the given angles to the sheet (turned about its in-plane x axis)."""
    sheet = profile_sheet()
    n = np.asarray(sheet.normal)
    working = np.array([0.0, 0.0, 200.0])
    axes = [np.cross(n, [1.0, 0.0, 0.0]), [1.0, 0.0, 0.0]]  # two directions in the sheet
    poses = [board_pose(turned(n, axes[i % 2], a), working, 0.2 * i) for i, a in enumerate(angles_deg)]
    return sheet, poses


def test_refuses_boards_nearly_parallel_to_the_sheet():
    good = laser_scene(noise_px=0.0, seed=0).boards.poses[0]
    sheet, near = _parallel_boards_setup([3.0, 4.5])
    poses = [good] + near
    intr = scheimpflug_camera()
    x, pix, view, _ = lines_on(intr, poses, sheet)
    assert set(view) == {0, 1, 2}
    np.testing.assert_allclose(x @ np.asarray(sheet.normal), sheet.distance_mm, atol=1e-9)
    lp = laser_points(pix, view, len(poses))
    with pytest.raises(laser.SheetError, match=r"1 board pose\(s\) at 10 deg or more"):
        laser.fit_sheet(intr, poses, toy_camera(len(poses)), lp, "two-step")


def test_board_angles_with_a_nearly_parallel_board_and_a_view_without_laser():
    """Two good boards, one at 3 deg, one at 12 deg and one without laser pixels: the fit goes on, and
    board_sheet_angle_deg holds each board's angle (NaN without laser pixels)."""
    scene_poses = laser_scene(noise_px=0.0, seed=0).boards.poses
    sheet, extra = _parallel_boards_setup([3.0, 12.0])
    poses = list(scene_poses[:2]) + extra + [scene_poses[2]]
    intr = scheimpflug_camera()
    _, pix, view, _ = lines_on(intr, poses[:4], sheet)
    assert set(view) == {0, 1, 2, 3}
    lp = laser_points(pix, view, len(poses))
    fit = laser.fit_sheet(intr, poses, toy_camera(len(poses)), lp, "two-step")
    n = np.asarray(sheet.normal)
    ref = [np.degrees(np.arccos(abs(p.matrix[:, 2] @ n))) for p in poses[:4]]
    np.testing.assert_allclose(ref[2:], [3.0, 12.0], atol=1e-9)
    np.testing.assert_allclose(fit.board_sheet_angle_deg[:4], ref, atol=1e-5)
    assert np.isnan(fit.board_sheet_angle_deg[4])
    assert np.linalg.norm(fit.sheet.q - sheet.q) <= 1e-6 * np.linalg.norm(sheet.q)


def test_refuses_a_ray_that_misses_its_board(truth):
    """One row's board surface is put behind the camera (its z_mm): that row, and its view, are named."""
    scene, camera, _ = truth
    b = scene.boards
    n = len(scene.laser_view)
    i = 1234
    v = scene.laser_view[i]
    pose = b.poses[v]
    z = np.zeros(n)
    z[i] = -(pose.matrix[:, 2] @ np.asarray(pose.tvec_mm)) - 50.0  # the plane n_b . X = -50: behind
    ids = [f"img-{k:02d}" for k in range(len(b.poses))]
    lp = scene_laser(scene, z_mm=z, rows=np.arange(n) + 10, ids=ids)
    assert np.isnan(laser.triangulate_on_boards(b.intrinsics, b.poses, lp)[i]).all()
    for method in laser.METHODS:
        with pytest.raises(laser.SheetError, match=re.escape(f"row {i + 11} (view {ids[v]})")) as exc:
            laser.fit_sheet(b.intrinsics, b.poses, camera, lp, method)
        assert "does not meet" in str(exc.value)


def test_refuses_a_sheet_seen_edge_on(truth):
    """A sheet 0.3 mm from the camera centre, nearly the plane y = 0: every ray within 0.1 deg of it."""
    scene, camera, _ = truth
    b = scene.boards
    n = np.array([0.0, -1.0, 0.02])
    sheet = laser.Sheet(tuple(n / np.linalg.norm(n)), 0.3)
    x, pix, view, _ = lines_on(b.intrinsics, b.poses, sheet, step_mm=1.0)
    assert len(set(view)) >= 5
    ids = [f"cam{k}" for k in range(len(b.poses))]
    rows = np.arange(len(pix)) + 100
    lp = laser_points(pix, view, len(b.poses), rows=rows, ids=ids)
    true_ang = np.degrees(np.arcsin(np.abs(x @ np.asarray(sheet.normal)) / np.linalg.norm(x, axis=1)))
    assert true_ang.max() < 0.2
    for method in laser.METHODS:
        with pytest.raises(laser.SheetError, match="edge-on") as exc:
            laser.fit_sheet(b.intrinsics, b.poses, camera, lp, method)
        found = re.match(r"row (\d+) \(view (\S+)\): its ray is ", str(exc.value))
        assert found, str(exc.value)
        k = int(found.group(1)) - 1 - 100
        assert 0 <= k < len(pix) and found.group(2) == ids[view[k]]
        assert true_ang[k] == pytest.approx(true_ang.min(), abs=1e-3)


def test_joint_problem_normal_equations_match_finite_differences(truth):
    """The joint's residuals and its normal equations agree: J^T J and J^T r (the laser rows' and the camera
    prior's) against the central-difference Jacobian of the residuals. At the noise-free truth the laser rows
    vanish (their Sampson scale's derivative drops out); the prior is centred off it, so its gradient does not."""
    scene, camera, crb = truth
    b = scene.boards
    rng = np.random.default_rng(12)
    dense = crb.dense()
    sd = np.sqrt(np.diag(dense))
    k_true = b.intrinsics.vector(NAMES)
    p_true = np.array([p.vector() for p in b.poses])
    k_off = k_true + sd[:C] * rng.normal(size=C)
    p_off = p_true + sd[C:].reshape(-1, 6) * rng.normal(size=p_true.shape)
    intr_off = Intrinsics.from_vector(k_off, b.intrinsics.pixel_size_mm, NAMES, b.intrinsics)
    x0, free, unpack, evaluate = laser._joint_problem(intr_off, p_off, camera, scene_laser(scene))
    assert free.all() and len(x0) == C + 3 + 6 * len(b.poses)
    np.testing.assert_array_equal(x0[:C], k_off)
    np.testing.assert_array_equal(x0[C + 3 :], p_off.ravel())
    x = np.concatenate([k_true, scene.sheet.q, p_true.ravel()])
    r, eq = evaluate(x, True, 0.1)
    n_laser = len(scene.laser_view)
    assert np.abs(r[:n_laser]).max() < 1e-8 and np.abs(r[n_laser:]).max() > 0.1
    steps = 1e-4 * np.concatenate([sd[:C], 1e-5 * np.ones(3), sd[C:]])
    jac = np.column_stack([
        (evaluate(x + h * e, False, 0.1)[0] - evaluate(x - h * e, False, 0.1)[0]) / (2 * h)
        for h, e in zip(steps, np.eye(len(x)))
    ])
    h_ref, g_ref = jac.T @ jac, -jac.T @ r
    h_got, g_got = eq.dense()
    d = np.sqrt(np.diag(h_ref))
    np.testing.assert_allclose(h_got / np.outer(d, d), h_ref / np.outer(d, d), rtol=0, atol=1e-6)
    np.testing.assert_allclose(g_got / d, g_ref / d, rtol=0, atol=1e-6 * np.abs(g_ref / d).max())
    # and the prior's cost is d^T H d with H the inverse of the corners' dense covariance
    dk = np.concatenate([k_true - k_off, (p_true - p_off).ravel()])
    assert np.sum(r[n_laser:] ** 2) == pytest.approx(dk @ np.linalg.solve(dense, dk), rel=1e-8)


# --- 6. cramer_rao ----------------------------------------------------------------------------------------


def test_cramer_rao_joint_no_worse_than_two_step(truth):
    scene, camera, _ = truth
    b = scene.boards
    cr = laser.cramer_rao(b.intrinsics, b.poses, camera, scene_laser(scene), scene.sheet, 0.1)
    assert set(cr) == set(laser.METHODS)
    joint, two = cr["joint"], cr["two-step"]
    for cov in (joint, two):
        assert cov.shape == (C + 3, C + 3)
        np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-12 * np.abs(cov).max())
        s = np.sqrt(np.diag(cov))
        assert np.all(np.linalg.eigvalsh(cov / np.outer(s, s)) > 1e-9)
    qj, q2 = joint[-3:, -3:], two[-3:, -3:]
    assert np.trace(qj) <= np.trace(q2)
    s = np.sqrt(np.diag(q2))
    assert np.linalg.eigvalsh((q2 - qj) / np.outer(s, s)).min() >= -1e-9  # Loewner: two-step - joint >= 0
    # the two-step does not touch the camera; the joint's laser pixels only sharpen it
    np.testing.assert_array_equal(two[:C, :C], camera.intrinsic)
    s = np.sqrt(np.diag(camera.intrinsic))
    assert np.linalg.eigvalsh((camera.intrinsic - joint[:C, :C]) / np.outer(s, s)).min() >= -1e-9


def test_cramer_rao_against_dense_references(truth):
    """Both covariances rebuilt densely from the rows (_sheet_rows, checked above by finite differences)
    and the corners' whole covariance: the joint's as inv(J^T J + D^-1), the two-step's by first-order
    propagation of the SVD plane."""
    scene, camera, crb = truth
    b = scene.boards
    lp = scene_laser(scene)
    noise = 0.1
    cr = laser.cramer_rao(b.intrinsics, b.poses, camera, lp, scene.sheet, noise)
    dense = crb.dense()
    n_v = len(b.poses)
    p0 = np.array([p.vector() for p in b.poses])
    e, g, jac = laser._sheet_rows(b.intrinsics, NAMES, p0, scene.sheet.q, lp)
    n = len(e)
    # the full Jacobian over [intrinsics | q | poses]
    full = np.zeros((n, C + 3 + 6 * n_v))
    full[:, : C + 3] = jac[:, : C + 3]
    for v in range(n_v):
        sel = lp.view == v
        full[np.ix_(sel, np.arange(C + 3 + 6 * v, C + 9 + 6 * v))] = jac[sel, C + 3 :]
    w = full / (noise * np.linalg.norm(g, axis=1))[:, None]
    info = w.T @ w
    cam_idx = np.r_[0:C, C + 3 : C + 3 + 6 * n_v]
    info[np.ix_(cam_idx, cam_idx)] += np.linalg.inv(dense)
    joint_ref = np.linalg.inv(info)[: C + 3, : C + 3]
    assert scaled_max_diff(cr["joint"], joint_ref, joint_ref) < 1e-6

    j_q = full[:, C : C + 3]
    gram_inv = np.linalg.inv(j_q.T @ j_q)
    a = -gram_inv @ j_q.T @ full[:, cam_idx]  # dq from the camera's parameters
    pix = gram_inv @ j_q.T @ np.diag(noise**2 * np.sum(g**2, axis=1)) @ j_q @ gram_inv
    cov_q = a @ dense @ a.T + pix
    cross = a @ dense[:, :C]
    two_ref = np.block([[dense[:C, :C], cross.T], [cross, cov_q]])
    assert scaled_max_diff(cr["two-step"], two_ref, two_ref) < 1e-6


def test_joint_covariance_with_a_precise_laser(truth):
    """A laser line 100 times finer than the corners (the noise floor): the joint's covariance is finite.

    At 1e-4 px against 0.1 px corners the Schur complement loses the poses' information to rounding (an
    eigenvalue of -6e-10 of the largest): fits never weight a line finer than ``NOISE_FLOOR_PX``.
    """
    scene, camera, _ = truth
    b = scene.boards
    lp = scene_laser(scene)
    cr = laser.cramer_rao(b.intrinsics, b.poses, camera, lp, scene.sheet, laser.NOISE_FLOOR_PX)
    qj, q2 = cr["joint"][-3:, -3:], cr["two-step"][-3:, -3:]
    assert np.all(np.isfinite(qj)), np.diag(qj)
    assert np.trace(qj) <= np.trace(q2)
    fit = laser.fit_sheet(b.intrinsics, b.poses, camera, lp, "joint")  # noise-free: the same
    assert np.all(np.isfinite(fit.q_covariance)), np.diag(fit.q_covariance)
    assert fit.noise_px == laser.NOISE_FLOOR_PX


def _lines(rng, n_views=6, n=600):
    """Pixels of ``n_views`` straight lines at random angles, one point per pixel along each, shuffled."""
    view = np.repeat(np.arange(n_views), n)
    t = np.tile(np.arange(n, dtype=float), n_views)
    ang = rng.uniform(0, np.pi, n_views)[view]
    pixels = np.column_stack([320 + (t - n / 2) * np.cos(ang), 240 + (t - n / 2) * np.sin(ang)])
    return view, t, pixels


def test_line_correlation_of_independent_and_correlated_errors():
    rng = np.random.default_rng(5)
    view, t, pixels = _lines(rng)
    perm = rng.permutation(len(view))  # the order of the rows must not matter
    iid = rng.normal(0, 0.1, len(view))
    trend = 0.3 * ((t - 300) / 300) ** 2 - 0.1 * (t / 600) * (view - 2.5)  # a pose's or camera's error
    assert line_correlation((iid + trend)[perm], view[perm], pixels[perm]) == 1.0
    rho = 0.8  # AR(1) along each line: long-run variance factor (1 + rho) / (1 - rho) = 9
    e = np.zeros(len(view))
    e[0] = rng.normal()
    for i in range(1, len(e)):
        e[i] = (rho * e[i - 1] if view[i] == view[i - 1] else 0.0) + rng.normal() * np.sqrt(1 - rho**2)
    f = line_correlation((0.1 * e + trend)[perm], view[perm], pixels[perm])
    assert 9 * 0.75 < f < 9 * 1.15, f


def _noisy(seed=3, n_views=6):
    scene = laser_scene(noise_px=0.1, seed=seed, n_views=n_views)
    camera, _ = crb_camera(scene.boards)
    return scene, camera, scene_laser(scene)


@pytest.mark.parametrize("method", laser.METHODS)
def test_outliers_are_screened_and_named(method):
    """A reflection on one board: 40 pixels 3-8 px off its line are left out, the sheet as without them."""
    scene, camera, lp = _noisy()
    b = scene.boards
    rng = np.random.default_rng(2)
    hit = np.flatnonzero(lp.view == 2)[100:140]
    pixels = lp.pixels.copy()
    pixels[hit, 1] += rng.choice([-1, 1], len(hit)) * rng.uniform(3, 8, len(hit))
    dirty = laser.LaserPoints(pixels, lp.view, lp.z_mm, lp.view_ids, lp.rows)
    clean = laser.fit_sheet(b.intrinsics, b.poses, camera, lp, method)
    fit = laser.fit_sheet(b.intrinsics, b.poses, camera, dirty, method)
    assert set(fit.outlier_rows) == set(lp.rows[hit].tolist())
    assert len(fit.laser.view) == len(lp.view) - len(hit) and len(fit.residual_px) == len(fit.laser.view)
    dq = fit.sheet.q - clean.sheet.q
    assert dq @ np.linalg.solve(clean.q_covariance, dq) < 0.1  # 40 of 3,000 pixels fewer: the same sheet
    warns = laser.sheet_warnings(fit, camera, b.intrinsics, lp.view_ids)
    assert [w["code"] for w in warns] == ["laser-outliers"]
    assert warns[0]["rows"][:3] == [r + 1 for r in fit.outlier_rows[:3]]
    assert not laser.sheet_warnings(clean, camera, b.intrinsics, lp.view_ids)


def test_a_line_of_another_view_is_refused():
    """Two views' labels swapped: each line lies on the other board, millimetres off the sheet."""
    scene, camera, lp = _noisy()
    b = scene.boards
    view = lp.view.copy()
    view[lp.view == 1], view[lp.view == 4] = 4, 1
    swapped = laser.LaserPoints(lp.pixels, view, lp.z_mm, lp.view_ids, lp.rows)
    with pytest.raises(laser.SheetError, match=r"^view v[14]: its laser pixels lie .* px \(RMS\) off the sheet"):
        laser.fit_sheet(b.intrinsics, b.poses, camera, swapped, "joint")


def test_the_model_spread_is_not_the_corners_information(calibration):
    """A spread inside K: the prior (whitening) leaves it out, the file keeps it, the joint adds it back."""
    ls = calibration.refinement.parameter_covariance
    k = ls.intrinsic
    spread = 0.5 * np.diag(np.diag(k))
    cov = CameraCovariance.from_parameter_covariance(NAMES, ls, k + spread, spread)
    plain = CameraCovariance.from_parameter_covariance(NAMES, ls)
    idx, lk_inv, _, b = cov.whitening()
    idx0, lk0_inv, _, b0 = plain.whitening()
    np.testing.assert_allclose(lk_inv.T @ lk_inv, lk0_inv.T @ lk0_inv, rtol=1e-8)  # the same prior
    np.testing.assert_allclose(b, b0, rtol=1e-8)
    from tiltcal.formats.calibration_file import _covariance_from_dict, _covariance_record

    back = _covariance_from_dict(json.loads(json.dumps(_covariance_record(cov))), lens_model("k2+tilt"), cov.n_views)
    np.testing.assert_array_equal(back.spread, cov.spread)
    scene = laser_scene(noise_px=0.1, seed=3, n_views=5)
    camera, crb = crb_camera(scene.boards)
    lp = scene_laser(scene)
    wide = CameraCovariance.from_parameter_covariance(NAMES, crb, 1.5 * crb.intrinsic, 0.5 * crb.intrinsic)
    b_ = scene.boards
    a = laser.fit_sheet(b_.intrinsics, b_.poses, camera, lp, "joint")
    w = laser.fit_sheet(b_.intrinsics, b_.poses, wide, lp, "joint")
    np.testing.assert_allclose(w.sheet.q, a.sheet.q, rtol=1e-9)  # the same prior: the same estimate
    assert np.trace(w.q_covariance) > np.trace(a.q_covariance)  # ... and the spread on top of its covariance


def test_joint_falls_back_to_two_step_on_coarse_data():
    """Beyond JOINT_MAX_NOISE_PX the joint's quadratic corner cost does not hold: the two-step, said so."""
    scene, camera, lp = _noisy(n_views=5)
    b = scene.boards
    fine = laser.fit_sheet(b.intrinsics, b.poses, camera, lp, "joint", corner_noise_px=0.1)
    assert fine.method == "joint" and not fine.fallback
    coarse = laser.fit_sheet(b.intrinsics, b.poses, camera, lp, "joint", corner_noise_px=0.5)
    two = laser.fit_sheet(b.intrinsics, b.poses, camera, lp, "two-step")
    assert coarse.method == "two-step" and "corners" in coarse.fallback
    np.testing.assert_array_equal(coarse.sheet.q, two.sheet.q)
    codes = [w["code"] for w in laser.sheet_warnings(coarse, camera, b.intrinsics, lp.view_ids)]
    assert codes == ["joint-skipped"]
    noisy = laser.LaserPoints(lp.pixels + np.random.default_rng(1).normal(0, 0.5, lp.pixels.shape), lp.view,
                              lp.z_mm, lp.view_ids, lp.rows)
    assert "laser pixels" in laser.fit_sheet(b.intrinsics, b.poses, camera, noisy, "joint").fallback


def test_a_wrong_board_height_is_refused_by_the_joint_fit():
    """Every board 2 mm off its z_mm: the lines stay nearly coplanar, but the joint fit must pull the poses
    (tight corners) far beyond their sigmas: refused, naming a view's pose or the camera. (An error common
    to every board shifts the sheet by about itself: at 0.5 mm it passes, 4 sigma off; README.)"""
    scene, camera, lp = _noisy(n_views=6)
    b = scene.boards
    off = laser.LaserPoints(lp.pixels, lp.view, lp.z_mm + 2.0, lp.view_ids, lp.rows)
    with pytest.raises(laser.SheetError, match=r"pull .* sigma from where the corners put it|off the sheet"):
        laser.fit_sheet(b.intrinsics, b.poses, camera, off, "joint")
    laser.fit_sheet(b.intrinsics, b.poses, camera, lp, "joint")  # the right heights pass


def test_offset_variance_of_the_lines():
    """Lines' means as chance allows: 0; with a common offset of sd 0.05 px per line on top: about 0.05^2."""
    from tiltcal.laser.line_residuals import offset_variance

    rng = np.random.default_rng(8)
    expected = np.full(40, 0.02**2)
    assert offset_variance(rng.normal(0, 0.02, 40), expected, 3) == 0.0
    tau2 = offset_variance(rng.normal(0, np.sqrt(0.02**2 + 0.05**2), 40), expected, 3)
    assert 0.5 * 0.05**2 < tau2 < 1.6 * 0.05**2
    assert offset_variance(np.zeros(3), np.ones(3), 3) == 0.0  # no degrees of freedom left
