"""Closed forms at zero noise: gRAC (tilted) and RAC (frontal) against the known truth."""

import itertools

import numpy as np
import pytest

from conftest import random_view
from tiltcal.model.camera import Intrinsics, Pose
from tiltcal.sim.simulate import paper_camera, paper_dataset
from tiltcal.solve.cod import search_cod
from tiltcal.solve.grac import closed_form, tilt_from_ratios
from tiltcal.solve.pipeline import solve_view


def _with_tx(pose: Pose, pw: np.ndarray, tx: float):
    """Move the world origin (a known translation of the target) so that the pose has ``tx``."""
    s = pose.matrix
    d = s[0] * (pose.tvec_mm[0] - tx)  # T' = T - S d changes only tx
    return Pose.from_arrays(pose.rvec, np.asarray(pose.tvec_mm) - s @ d), pw + d


def _assert_exact(est_intr, est_pose, intr, pose, rtol=1e-6):
    for name, a, b in [
        ("lambda", est_intr.focal_length_mm, intr.focal_length_mm),
        ("k1", est_intr.k1, intr.k1),
        ("k2", est_intr.k2, intr.k2),
        ("rho", est_intr.rho, intr.rho),
        ("sigma", est_intr.sigma, intr.sigma),
    ]:
        assert abs(a - b) <= rtol * abs(b), (name, a, b)
    assert np.abs(est_pose.matrix - pose.matrix).max() <= rtol
    t, t_true = np.asarray(est_pose.tvec_mm), np.asarray(pose.tvec_mm)
    assert np.all(np.abs(t - t_true) <= rtol * np.maximum(np.abs(t_true), 1.0)), (t, t_true)


SIGNS = list(itertools.product([1, -1], [1, -1], [1, -1]))


@pytest.mark.parametrize(("s_rho", "s_sigma", "s_tx"), SIGNS)
@pytest.mark.parametrize("seed", range(3))
def test_grac_closed_form_exact_every_sign(seed, s_rho, s_sigma, s_tx):
    rng = np.random.default_rng(1000 + seed)
    base = paper_camera()
    intr = Intrinsics(
        rng.uniform(6, 12),
        (320 + rng.uniform(-15, 15), 240 + rng.uniform(-15, 15)),
        rng.uniform(1e-3, 3e-3) * rng.choice([-1, 1]),
        rng.uniform(5e-6, 2e-5) * rng.choice([-1, 1]),
        s_rho * np.radians(rng.uniform(2, 12)),
        s_sigma * np.radians(rng.uniform(2, 12)),
        base.pixel_size_mm,
    )
    intr, pose, pw, pix = random_view(rng, intr)
    pose, pw = _with_tx(pose, pw, s_tx * rng.uniform(20, 80))
    assert np.sign(pose.tvec_mm[0]) == s_tx
    sol = solve_view(pw, pix, intr.cod_px, intr.pixel_size_mm, tilted=True)
    _assert_exact(sol.intrinsics, sol.poses[0], intr, pose)


@pytest.mark.parametrize("tx", [0.0, 1e-3, -1e-6])
def test_grac_closed_form_exact_when_tx_is_small(tx):
    rng = np.random.default_rng(7)
    intr, pose, pw, pix = random_view(rng, max_tilt_deg=10)
    pose, pw = _with_tx(pose, pw, tx)
    sol = solve_view(pw, pix, intr.cod_px, intr.pixel_size_mm)
    _assert_exact(sol.intrinsics, sol.poses[0], intr, pose)


def test_grac_linear_stage_recovers_pose_and_tilt_exactly():
    """Before any nonlinear step: S, tx, ty, rho, sigma are exact; lambda is biased (docs/model.md section 3 step 5)."""
    data = paper_dataset(noise_px=0.0)
    best = closed_form(data.points_w, data.pixels, data.intrinsics.cod_px, data.intrinsics.pixel_size_mm)[0]
    assert abs(best.intrinsics.sigma - data.intrinsics.sigma) < 1e-9
    assert abs(best.intrinsics.rho) < 1e-6
    assert np.abs(best.pose.matrix - data.poses[0].matrix).max() < 1e-9
    assert np.allclose(best.pose.tvec_mm[:2], data.poses[0].tvec_mm[:2], rtol=1e-9)
    assert 0.001 < abs(best.intrinsics.focal_length_mm - 8.4) < 0.1  # distortion ignored: biased


def test_tilt_from_ratios_inverts_eq_27_28(rng):
    rho = np.radians(rng.uniform(-20, 20, 500))
    sigma = np.radians(rng.uniform(-20, 20, 500))
    ell = np.tan(rho) * np.sin(sigma)
    p = np.cos(sigma) / np.cos(rho)
    r_abs, s_rel = tilt_from_ratios(ell, p)
    sign = np.where(rho < 0, -1.0, 1.0)
    assert np.allclose(sign * r_abs, rho, atol=1e-9)
    assert np.allclose(sign * s_rel, sigma, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_rac_exact_on_frontal_cameras(seed):
    rng = np.random.default_rng(50 + seed)
    cam = Intrinsics(
        rng.uniform(6, 12),
        (320 + rng.uniform(-15, 15), 240 + rng.uniform(-15, 15)),
        rng.uniform(1e-3, 3e-3),
        -rng.uniform(5e-6, 2e-5),
        0.0,
        0.0,
        (0.01, 0.01),
    )
    intr, pose, pw, pix = random_view(rng, cam)
    sol = solve_view(pw, pix, intr.cod_px, intr.pixel_size_mm, tilted=False)
    assert sol.intrinsics.rho == 0 and sol.intrinsics.sigma == 0
    for a, b in [
        (sol.intrinsics.focal_length_mm, intr.focal_length_mm),
        (sol.intrinsics.k1, intr.k1),
        (sol.intrinsics.k2, intr.k2),
    ]:
        assert abs(a - b) <= 1e-6 * abs(b)
    assert np.abs(sol.poses[0].matrix - pose.matrix).max() < 1e-6
    assert np.allclose(sol.poses[0].tvec_mm, pose.tvec_mm, rtol=1e-6)


def test_closed_form_rejects_coplanar_view():
    data = paper_dataset(noise_px=0.0)
    planar = data.points_w[:, 2] == 0
    with pytest.raises(ValueError, match="coplanar"):
        closed_form(data.points_w[planar], data.pixels[planar], (320, 240), (0.01, 0.01))


@pytest.mark.parametrize("method", ["residual", "paper"])
def test_cod_search_within_half_pixel_at_zero_noise(method):
    rng = np.random.default_rng(3)
    for _ in range(2 if method == "paper" else 6):
        intr, pose, pw, pix = random_view(rng, max_tilt_deg=10, corners=11)
        res = search_cod(pw, pix, np.zeros(len(pw), int), intr.pixel_size_mm, (640, 480), method=method)
        assert np.hypot(*(np.array(res.cod_px) - intr.cod_px)) < 0.5, (res.cod_px, intr.cod_px)
