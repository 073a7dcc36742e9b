"""The target's points estimated with the camera (solve/target_points.py, ``refine_target``)."""

import json

import numpy as np
import pytest

from tiltcal.base.errors import CalibrationError
from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.model.camera import Intrinsics, project
from tiltcal.sim.simulate import planar_dataset
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.refine import ReprojectionProblem
from tiltcal.solve.target_points import _TargetProblem, distinct_points, gauge_mask, moved_points

PITCH = (0.005, 0.005)
SIZE = (1280, 1024)
LENS = Intrinsics(12.0, (652.0, 498.0), -0.12 / 12.0**2, 0.05 / 12.0**4, 0.0, 0.0, PITCH)


def _capture(seed: int, stretch_x: float = 1.0):
    """15 views of an 11 x 8 board of 20 mm declared as printed, the print ``stretch_x`` wide in x, 0.1 px."""
    data = planar_dataset(LENS, n_views=15, seed=seed, corners=(11, 8), pitch_mm=20.0, image_size=SIZE)
    rng = np.random.default_rng(seed + 100)
    real = data.points_w * [stretch_x, 1.0, 1.0]
    pix = np.vstack([project(LENS, data.poses[v], real[data.view == v]) for v in range(len(data.poses))])
    order = np.argsort(data.view, kind="stable")
    return data.points_w[order], pix + rng.normal(0.0, 0.1, pix.shape), data.view[order], real[order]


@pytest.fixture(scope="module")
def stretched():
    return _capture(1, 1.003)


def test_the_gauge_holds_seven_coordinates_and_needs_a_plane():
    pts = np.array([[0, 0, 0], [10, 0, 0], [0, 5, 0], [10, 5, 0], [5, 2, 0]], float)
    fixed = gauge_mask(pts)
    assert fixed.sum() == 7 and fixed[0].all() and fixed[3].all()  # the first, the farthest from it
    assert fixed[1].tolist() == [False, False, True] or fixed[2].tolist() == [False, False, True]
    with pytest.raises(CalibrationError, match="one line"):
        gauge_mask(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float))


def test_distinct_points_and_moving_them():
    pw = np.array([[1, 0, 0], [0, 0, 0], [1, 0, 0], [2, 2, 0]], float)
    nominal, index = distinct_points(pw)
    assert nominal.tolist() == [[1, 0, 0], [0, 0, 0], [2, 2, 0]] and index.tolist() == [0, 1, 0, 2]
    moved = moved_points(np.vstack([pw, [[9, 9, 9]]]), nominal[:2], nominal[:2] + 0.5)
    assert moved.tolist() == [[1.5, 0.5, 0.5], [0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [2, 2, 0], [9, 9, 9]]


def _joint(capture, n_views: int, delta_sd: float):
    """The joint problem of the first ``n_views`` views of ``capture`` at a k2 fit, the points moved by
    ``delta_sd`` mm at random: ``(joint, x, nominal)``."""
    pw, pix, view, _ = capture
    keep = view < n_views
    pw, pix, view = pw[keep], pix[keep], view[keep]
    cal = calibrate(pw, pix, view, PITCH, SIZE, model="k2", acceptance=False)
    nominal, point = distinct_points(pw)
    problem = ReprojectionProblem.from_points(pw, pix, view, PITCH, cal.model, cal.intrinsics)
    joint = _TargetProblem(problem, nominal[point][problem.order], point[problem.order], len(nominal))
    delta = np.random.default_rng(0).normal(0, delta_sd, 3 * len(nominal))
    x = np.concatenate([cal.intrinsics.vector(cal.model.parameter_names), delta,
                        np.concatenate([p.vector() for p in cal.poses])])
    return joint, x, nominal


def test_the_joint_normal_equations_are_those_of_the_residuals(stretched):
    joint, x, _ = _joint(stretched, 3, 0.05)
    r, eq = joint.evaluate(x)
    jtj, jtr = eq.dense()
    step = 1e-6 * np.maximum(np.abs(x), 1.0)
    jac = np.column_stack([
        (joint.evaluate(x - h * e, False)[0] - joint.evaluate(x + h * e, False)[0]).ravel() / (2 * h)
        for h, e in zip(step, np.eye(len(x)))
    ])  # of the prediction: r = data - prediction
    np.testing.assert_allclose(jtj, jac.T @ jac, rtol=1e-4, atol=1e-6 * np.abs(jtj).max())
    np.testing.assert_allclose(jtr, jac.T @ r.ravel(), rtol=1e-4, atol=1e-6 * np.abs(jtr).max())


def test_the_step_and_the_covariances_eliminating_the_points_are_the_dense_ones(stretched):
    joint, x, nominal = _joint(stretched, 6, 0.0)
    _, eq = joint.evaluate(x)
    c = joint.problem.n_intrinsics
    free = np.ones(len(x), bool)
    free[c : c + 3 * len(nominal)] = ~gauge_mask(nominal).ravel()
    free[1] = False  # a fixed intrinsic too
    a, g = eq.dense()
    idx = np.flatnonzero(free)
    sub = a[np.ix_(idx, idx)]
    for mu in (0.0, 1e-3):
        step, predicted = eq.damped_step(free, mu)
        damped = sub + mu * np.diag(np.diag(sub))
        expected = np.zeros(len(x))
        expected[idx] = np.linalg.solve(damped, g[idx])
        np.testing.assert_allclose(step, expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max())
        assert predicted == pytest.approx(2 * expected[idx] @ g[idx] - expected[idx] @ sub @ expected[idx], rel=1e-6)
    k_joint, k_fixed, points, info = eq.covariances(free, 0.01)
    inv = np.zeros_like(a)
    inv[np.ix_(idx, idx)] = 0.01 * np.linalg.inv(sub)
    np.testing.assert_allclose(k_joint, inv[:c, :c], rtol=1e-6, atol=1e-12)
    e = slice(c, c + 3 * len(nominal))
    blocks = np.array([inv[e, e][3 * m : 3 * m + 3, 3 * m : 3 * m + 3] for m in range(len(nominal))])
    np.testing.assert_allclose(points, blocks, rtol=1e-6, atol=1e-12)
    held = np.setdiff1d(idx, np.arange(c, c + 3 * len(nominal)))
    fixed_inv = np.linalg.inv(a[np.ix_(held, held)])
    np.testing.assert_allclose(k_fixed[np.ix_([0, 2], [0, 2])], 0.01 * fixed_inv[np.ix_([0, 1], [0, 1])], rtol=1e-6)
    delta = np.random.default_rng(1).normal(0, 0.01, 3 * len(nominal)) * free[e]
    pe = np.flatnonzero(free[e])
    assert info(delta) == pytest.approx(delta[pe] @ np.linalg.solve(inv[e, e][np.ix_(pe, pe)] / 0.01, delta[pe]),
                                        rel=1e-6)


def test_a_stretched_print_is_found_and_calibrated_right(stretched):
    pw, pix, view, real = stretched
    with pytest.raises(CalibrationError, match="systematic"):  # declared as printed and held so, refused
        calibrate(pw, pix, view, PITCH, SIZE, target_warp=False)
    cal = calibrate(pw, pix, view, PITCH, SIZE, refine_target=True)
    sigma = dict(zip(cal.model.parameter_names, cal.intrinsic_sigma))
    for name in ("lambda", "u0", "v0"):
        assert abs(cal.intrinsics.value(name) - LENS.value(name)) < 4 * sigma[name], name
    tp = cal.target_points
    assert tp.shown and "target-points" in [w["code"] for w in cal.warnings]
    # the board's shape (not its scale: the gauge's): the print's width over its height, as printed
    corner = {tuple(p): i for i, p in enumerate(tp.nominal_mm)}
    a, b, c = (tp.refined_mm[corner[k]] for k in ((0, 0, 0), (200, 0, 0), (0, 140, 0)))
    assert np.linalg.norm(b - a) / np.linalg.norm(c - a) == pytest.approx(200.6 / 140, abs=3e-4)
    assert abs(np.linalg.norm(b - a) / np.linalg.norm(c - a) - 200 / 140) > 1e-3


def test_a_board_as_declared_shows_no_deviation():
    pw, pix, view, _ = _capture(2)
    plain = calibrate(pw, pix, view, PITCH, SIZE, model="k2")
    cal = calibrate(pw, pix, view, PITCH, SIZE, model="k2", refine_target=True)
    tp = cal.target_points
    assert not tp.shown and "target-points" not in [w["code"] for w in cal.warnings]
    assert tp.dof == 3 * len(tp.nominal_mm) - 7 and np.all(tp.covariance_mm2[tp.fixed.any(axis=1)].diagonal(0, 1, 2)
                                                           [tp.fixed[tp.fixed.any(axis=1)]] == 0)
    # the points' freedom widens every sigma; the noise is counted over the joint fit's degrees of freedom
    assert np.all(cal.intrinsic_sigma >= plain.intrinsic_sigma * (1 - 1e-9))
    assert tp.noise_variance > plain.refinement.parameter_covariance.noise_variance
    # a stretch of the points trades with the pitch ratio: its check's sigma widens (held, it refused clean boards)
    assert 1.0 < tp.aspect_widening < 100 and cal.pixel_aspect.sigma > plain.pixel_aspect.sigma
    assert np.all(np.abs(cal.intrinsics.vector(cal.model.parameter_names)
                         - LENS.vector(cal.model.parameter_names)) < 4 * cal.intrinsic_sigma)


def test_fewer_than_five_views_are_refused():
    pw, pix, view, _ = _capture(3)
    keep = view < 4
    with pytest.raises(CalibrationError, match="needs 5 views or more, got 4"):
        calibrate(pw[keep], pix[keep], view[keep], PITCH, SIZE, refine_target=True)


def test_the_cli_writes_the_points_found_and_reads_them_back(stretched, tmp_path, capsys):
    pw, pix, view, _ = stretched
    csv = tmp_path / "p.csv"
    rows = "".join(f"{v},{p[0]:g},{p[1]:g},{p[2]:g},{q[0]:.6f},{q[1]:.6f}\n" for v, p, q in zip(view, pw, pix))
    csv.write_text("view,X,Y,Z,u,v\n" + rows)
    out = tmp_path / "c.json"
    args = ["calibrate", str(csv), "--pixel-size", "0.005", "0.005", "--image-size", "1280", "1024", "-o", str(out)]
    assert main(args + ["--refine-target"]) == 0
    assert "the target is not the one declared" in capsys.readouterr().err
    doc = json.loads(out.read_text())
    tp = doc["target_points"]
    assert tp["shown"] and len(tp["nominal_mm"]) == 88 and len(tp["fixed"]) == 7 and tp["dof"] == 257
    back = CalibrationFile.load(out)
    fitted = back.fitted_points(pw)
    assert np.linalg.norm(fitted - pw, axis=1).max() == pytest.approx(tp["max_deviation_mm"], rel=1e-9)
    assert main(["report", str(out), str(csv), "-o", str(tmp_path / "rep")]) == 0
    assert "Target points (--refine-target)" in (tmp_path / "rep" / "index.html").read_text()


def test_a_target_point_declared_wrong_is_named_not_only_rejected():
    pw, pix, view, _ = _capture(4)
    typo = np.all(pw == [40.0, 20.0, 0.0], axis=1)
    assert typo.sum() >= 10
    bad = pw.copy()
    bad[typo, 0] += 1.0  # typed 41 for 40 in every view
    cal = calibrate(bad, pix, view, PITCH, SIZE)
    assert np.all(~cal.inliers[typo])
    (w,) = [w for w in cal.warnings if w["code"] == "target-point-outliers"]
    assert "declared at (41, 20, 0)" in w["message"] and f"{typo.sum()} of {typo.sum()} views" in w["message"]
    clean = calibrate(pw, pix, view, PITCH, SIZE)  # as declared: no point named
    assert "target-point-outliers" not in [w["code"] for w in clean.warnings]
