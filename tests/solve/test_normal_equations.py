"""The Schur-complement solver against the dense normal equations it replaces (issue 10).

The reference is the whole ``(7 + 6V)^2`` system: built from a finite-difference Jacobian for the
blocks, solved with ``numpy.linalg.solve`` / inverted by eigen-decomposition for steps and covariances.
"""

import numpy as np
import pytest

from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.model.parameters import N_INTRINSICS, TILT
from tiltcal.sim.simulate import multiview_dataset, paper_camera, planar_dataset
from tiltcal.solve.normal_equations import NormalEquations
from tiltcal.solve.refine import ReprojectionProblem, cramer_rao, cramer_rao_bound, levenberg_marquardt, refine

RTOL = 1e-9


def _problem(n_views=4, seed=0):
    d = multiview_dataset(paper_camera(), n_views, 0.2, seed, corners=7, pitch_mm=15.0)
    return d, ReprojectionProblem.from_points(d.points_w, d.pixels, d.view, d.intrinsics.pixel_size_mm)


def _perturbed(problem, d, seed=1):
    x = problem.pack(d.intrinsics, d.poses)
    rng = np.random.default_rng(seed)
    return x * (1 + 1e-3 * rng.normal(size=x.size)) + 1e-3 * rng.normal(size=x.size)


def _free(problem, seed=2):
    """Some intrinsics and pose parameters fixed, as RAC and the small solve fix them."""
    free = np.ones(problem.n_parameters, bool)
    free[list(TILT)] = False
    free[N_INTRINSICS + np.random.default_rng(seed).choice(problem.n_parameters - N_INTRINSICS, 3, replace=False)] = 0
    return free


def _dense_inverse(a):
    """The former dense covariance: eigen-decomposition at unit diagonal, unconstrained directions infinite."""
    d = np.sqrt(np.maximum(np.diag(a), 1e-300))
    w, v = np.linalg.eigh(a / np.outer(d, d))
    small = w <= 1e-15 * max(w[-1], 1e-300)
    inv = (v[:, ~small] / w[~small]) @ v[:, ~small].T / np.outer(d, d)
    free = np.sum(v[:, small] ** 2, axis=1) > 1e-6
    inv[free, :] = np.nan
    inv[:, free] = np.nan
    inv[free, free] = np.inf
    return inv


def test_the_blocks_are_j_transpose_j_of_a_finite_difference_jacobian():
    d, problem = _problem(3)
    x = _perturbed(problem, d)
    weights = np.random.default_rng(3).uniform(0.2, 1.0, len(d.view))
    r, eq = problem.evaluate(x, True, weights)
    jac = np.empty((r.size, x.size))
    for k in range(x.size):
        h = 1e-6 * max(abs(x[k]), 1e-3)
        up, down = x.copy(), x.copy()
        up[k] += h
        down[k] -= h
        # r = data - prediction: J of the prediction is minus the derivative of r
        jac[:, k] = -(problem.evaluate(up, False, weights)[0] - problem.evaluate(down, False, weights)[0]).ravel() / (
            2 * h
        )
    a, g = eq.dense()
    scale = np.sqrt(np.outer(np.diag(a), np.diag(a)))
    assert np.max(np.abs(a - jac.T @ jac) / scale) < 1e-6
    assert np.allclose(g, jac.T @ r.ravel(), rtol=1e-6, atol=1e-6 * np.abs(g).max())


@pytest.mark.parametrize("mu", [0.0, 1e-6, 1e-2, 10.0])
def test_a_damped_step_equals_the_dense_solve(mu):
    d, problem = _problem(5)
    free = _free(problem)
    _, eq = problem.evaluate(_perturbed(problem, d))
    a, g = eq.dense()
    idx = np.flatnonzero(free)
    af = a[np.ix_(idx, idx)]
    want = np.zeros(a.shape[0])
    want[idx] = np.linalg.solve(af + mu * np.diag(np.diag(af)), g[idx])
    got, predicted = eq.free(free).step(mu)
    fused, fused_predicted = eq.damped_step(free, mu)  # the loop's one call: the same step
    assert np.max(np.abs(fused - got)) <= 1e-9 * np.max(np.abs(got)) and np.isclose(fused_predicted, predicted)
    r0 = problem.evaluate(_perturbed(problem, d))[0]
    r1 = problem.evaluate(_perturbed(problem, d) + got, False)[0]
    linear = np.sum(r0**2) - np.sum(r1**2)
    assert predicted > 0 and abs(linear - predicted) <= 0.05 * predicted + 1e-9 * np.sum(r0**2)  # a small step
    assert np.max(np.abs(got - want)) <= RTOL * np.max(np.abs(want))
    assert np.all(got[~free] == 0)


def test_every_covariance_block_equals_the_dense_inverse():
    d, problem = _problem(4)
    free = _free(problem)
    _, eq = problem.evaluate(_perturbed(problem, d))
    a, _ = eq.dense()
    idx = np.flatnonzero(free)
    want = np.zeros_like(a)
    want[np.ix_(idx, idx)] = 0.04 * _dense_inverse(a[np.ix_(idx, idx)])
    cov = eq.free(free).covariance(0.04)
    got = cov.dense()
    assert np.max(np.abs(got - want)) <= RTOL * np.max(np.abs(want))
    c = N_INTRINSICS
    assert np.allclose(cov.intrinsic, want[:c, :c], rtol=RTOL, atol=RTOL * np.abs(want[:c, :c]).max())
    for v in range(problem.n_views):
        rows = slice(c + 6 * v, c + 6 * v + 6)
        assert np.allclose(cov.pose(v), want[rows, rows], rtol=RTOL, atol=RTOL * np.abs(want).max())
        assert np.allclose(cov.cross(v), want[:c, rows], rtol=RTOL, atol=RTOL * np.abs(want).max())
        joint = cov.joint(v)
        assert np.allclose(joint[c:, :c], want[rows, :c], rtol=RTOL, atol=RTOL * np.abs(want).max())
    assert np.allclose(cov.sigma_poses() ** 2, np.diagonal(cov.pose(), axis1=1, axis2=2))


def test_refine_reaches_the_same_answer_as_dense_levenberg_marquardt():
    d, problem = _problem(4, seed=5)
    free = _free(problem)
    x0 = _perturbed(problem, d, seed=6)

    class Dense:  # the same interface, every step a dense solve
        def __init__(self, eq):
            self.a, self.g = eq.dense()

        def damped_step(self, mask, mu):
            idx = np.flatnonzero(mask)
            af, gf = self.a[np.ix_(idx, idx)], self.g[idx]
            out = np.zeros(len(self.g))
            out[idx] = h = np.linalg.solve(af + mu * np.diag(np.diag(af)), gf)
            return out, 2 * h @ gf - h @ af @ h

    def dense_eval(x, jac):
        r, eq = problem.evaluate(x, jac)
        return r, (Dense(eq) if eq is not None else None)

    x_dense, _, _, it_dense, ok = levenberg_marquardt(dense_eval, x0, free, 100, 1e-12)
    x_schur, _, _, it_schur, ok2 = levenberg_marquardt(lambda x, j: problem.evaluate(x, j), x0, free, 100, 1e-12)
    assert ok and ok2 and it_dense > 2 and it_schur > 2  # the last steps are at machine precision: counts may differ
    assert np.max(np.abs(x_schur - x_dense) / np.maximum(np.abs(x_dense), 1e-3)) < RTOL


def test_an_unconstrained_direction_is_infinite_as_in_the_dense_inverse():
    # distortion-free frontal camera, one planar view: the centre and tilt trade with the pose
    from dataclasses import replace

    cam = replace(paper_camera(), k1=0.0, k2=0.0, sigma=0.0)
    d = planar_dataset(cam, 1, 0.0, 0)
    problem = ReprojectionProblem.from_points(d.points_w, d.pixels, d.view, cam.pixel_size_mm)
    _, eq = problem.evaluate(problem.pack(cam, d.poses))
    free = problem.free_mask(np.ones(N_INTRINSICS, bool))
    a, _ = eq.dense()
    want = _dense_inverse(a)
    got = eq.free(free).covariance(1.0).dense()
    assert np.array_equal(np.isinf(np.diag(got)), np.isinf(np.diag(want)))
    assert np.isinf(np.diag(got)[:N_INTRINSICS]).any()  # the case really is degenerate
    finite = np.isfinite(want) & np.isfinite(got)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.allclose(got[finite], want[finite], rtol=1e-6, atol=1e-9 * np.abs(want[finite]).max())


def test_the_deprecated_dense_names_still_answer_and_warn():
    d, _ = _problem(2)
    ref = refine(d.points_w, d.pixels, d.view, d.intrinsics, d.poses)
    with pytest.warns(DeprecationWarning):
        dense = ref.covariance
    assert dense.shape == (N_INTRINSICS + 12,) * 2
    assert np.allclose(dense[:N_INTRINSICS, :N_INTRINSICS], ref.intrinsic_covariance)
    with pytest.warns(DeprecationWarning):
        assert np.allclose(ref.normal_matrix, ref.normal_equations.dense()[0])
    with pytest.warns(DeprecationWarning):
        old = cramer_rao(d.points_w, d.view, d.intrinsics, d.poses, 0.1)
    assert np.allclose(old, cramer_rao_bound(d.points_w, d.view, d.intrinsics, d.poses, 0.1).dense())


def test_unequal_views_give_the_same_blocks_as_one_view_at_a_time():
    # views of 9 .. 300 points, not in view order: each view alone is its own block
    rng = np.random.default_rng(4)
    d = multiview_dataset(paper_camera(), 3, 0.1, 0, corners=13, pitch_mm=8.0)
    keep = np.concatenate([np.flatnonzero(d.view == v)[: n] for v, n in zip(range(3), (9, 120, 300))])
    keep = rng.permutation(keep)  # the caller's order is not the view order
    pw, pix, view = d.points_w[keep], d.pixels[keep], d.view[keep]
    problem = ReprojectionProblem.from_points(pw, pix, view, d.intrinsics.pixel_size_mm)
    x = problem.pack(d.intrinsics, d.poses)
    _, eq = problem.evaluate(x)
    for v in range(3):
        one = ReprojectionProblem.from_points(pw[view == v], pix[view == v], np.zeros(np.sum(view == v), int),
                                              d.intrinsics.pixel_size_mm)
        _, eq1 = one.evaluate(one.pack(d.intrinsics, [d.poses[v]]))
        assert np.allclose(eq.v[v], eq1.v[0], rtol=1e-12, atol=1e-9 * np.abs(eq1.v[0]).max())
        assert np.allclose(eq.w[v], eq1.w[0], rtol=1e-12, atol=1e-9 * np.abs(eq1.w[0]).max())
    assert isinstance(eq, NormalEquations)


def test_a_calibration_of_many_views_never_builds_the_dense_matrix():
    import tracemalloc

    from tiltcal.solve.pipeline import calibrate

    d = planar_dataset(paper_camera(), 600, 0.1, 0)  # the dense J^T J would be 3607^2 doubles: 104 MB
    tracemalloc.start()
    cal = calibrate(d.points_w, d.pixels, d.view, d.intrinsics.pixel_size_mm, d.image_size)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # below the dense matrix alone; the peak is 55-70 MB (60 MB was the suite's figure, which the test run alone
    # exceeded: a bound of the run, not of the solver)
    assert peak < 100e6, peak / 1e6
    assert np.all(np.abs(cal.errors(d.intrinsics)) < 4 * cal.intrinsic_sigma)
    assert cal.refinement.pose_sigma.shape == (600, 6) and np.all(np.isfinite(cal.refinement.pose_sigma))


def test_pose_sigmas_are_the_spread_of_repeated_calibrations(tmp_path):
    import json

    from tiltcal.solve.pipeline import calibrate

    z = []
    for seed in range(40):
        d = multiview_dataset(paper_camera(), 3, 0.2, seed=100 + seed, corners=9, pitch_mm=11.0)
        cal = calibrate(d.points_w, d.pixels, d.view, d.intrinsics.pixel_size_mm, d.image_size, model="k2+tilt")
        est = np.array([p.vector() for p in cal.poses])
        z.append((est - np.array([p.vector() for p in d.poses])) / cal.refinement.pose_sigma)
    rms = np.sqrt(np.mean(np.square(z), axis=0))  # (3 views, 6) over 40 trials
    assert 0.7 < np.sqrt(np.mean(rms**2)) < 1.3 and rms.max() < 1.7, rms
    CalibrationFile.from_calibration(cal).save(tmp_path / "c.json")
    views = json.loads((tmp_path / "c.json").read_text())["views"]
    assert np.allclose([v["rvec_sigma"] + v["tvec_sigma_mm"] for v in views], cal.pose_sigma, rtol=1e-12)


def test_zhangs_initialisation_of_thousands_of_views_is_linear_in_memory():
    import tracemalloc

    from tiltcal.solve.zhang import planar_init

    d = planar_dataset(paper_camera(), 2500, 0.1, 1)  # once a full SVD of the (2V, 4) system: 400 MB
    tracemalloc.start()
    intr, poses = planar_init(d.points_w, d.pixels, d.view, d.intrinsics.pixel_size_mm, d.image_size)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 60e6, peak / 1e6
    assert len(poses) == 2500 and abs(intr.focal_length_mm - 8.4) < 0.3


def test_concurrent_calibrations_restore_the_blas_threads():
    import threading

    import threadpoolctl

    from tiltcal.solve.pipeline import calibrate

    before = [i["num_threads"] for i in threadpoolctl.threadpool_info()]
    d = planar_dataset(paper_camera(), 40, 0.1, 0)
    results = []
    run = lambda: results.append(calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), (640, 480)))  # noqa: E731
    threads = [threading.Thread(target=run) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [i["num_threads"] for i in threadpoolctl.threadpool_info()] == before
    assert all(np.array_equal(r.intrinsics.vector(), results[0].intrinsics.vector()) for r in results)


def test_weights_scale_the_noise_not_the_sigmas_and_rotations_are_shortest():
    from tiltcal.model.camera import Pose

    d, _ = _problem(4)
    plain = refine(d.points_w, d.pixels, d.view, d.intrinsics, d.poses)
    scaled = refine(d.points_w, d.pixels, d.view, d.intrinsics, d.poses, weights=np.full(len(d.view), 4.0))
    assert np.allclose(scaled.intrinsic_sigma, plain.intrinsic_sigma, rtol=1e-6)
    with pytest.raises(ValueError, match="non-negative"):
        refine(d.points_w, d.pixels, d.view, d.intrinsics, d.poses, weights=np.full(len(d.view), -1.0))
    v = np.asarray(d.poses[0].rvec)
    turned = Pose.from_arrays(v * (1 + 2 * np.pi / np.linalg.norm(v)), d.poses[0].tvec_mm)  # the same rotation
    ref = refine(d.points_w, d.pixels, d.view, d.intrinsics, (turned, *d.poses[1:]))
    assert np.linalg.norm(ref.poses[0].rvec) <= np.pi
    assert np.allclose(ref.pose_sigma, plain.pose_sigma, rtol=1e-4)


def test_a_free_parameter_the_data_do_not_touch_has_an_infinite_sigma():
    d, problem = _problem(3)
    _, eq = problem.evaluate(problem.pack(d.intrinsics, d.poses))
    k2 = 4
    u = eq.u.copy()
    u[k2, :] = u[:, k2] = 0.0  # as if no point constrained k2
    w = eq.w.copy()
    w[:, k2, :] = 0.0
    g = eq.g_c.copy()
    g[k2] = 0.0
    blind = NormalEquations(u, w, eq.v, g, eq.g_p)
    cov = blind.free(problem.free_mask(np.ones(N_INTRINSICS, bool))).covariance(1.0)
    sigma = np.sqrt(np.diag(cov.intrinsic))
    assert np.isinf(sigma[k2]) and np.all(np.isfinite(np.delete(sigma, k2)))
    step, _ = blind.free(problem.free_mask(np.ones(N_INTRINSICS, bool))).step(1e-3)
    assert np.all(np.isfinite(step)) and step[k2] == 0
    fused, _ = blind.damped_step(problem.free_mask(np.ones(N_INTRINSICS, bool)), 1e-3)
    assert np.allclose(fused, step, rtol=1e-9, atol=0) and fused[k2] == 0
