"""The full pipeline on noisy simulated data: truth within the reported uncertainty."""

import numpy as np
import pytest

from tiltcal.sim.simulate import multiview_dataset, paper_camera, paper_dataset, random_camera
from tiltcal.solve.pipeline import CalibrationError, calibrate
from tiltcal.solve.refine import cramer_rao_bound


def _z(cal, truth):
    names = cal.model.parameter_names
    return (cal.intrinsics.vector(names) - truth.vector(names)) / cal.intrinsic_sigma


def test_truth_within_three_sigma_in_95_percent_of_cases():
    inside, total = 0, 0
    for seed in range(24):
        noise = [0.1, 0.3, 0.5][seed % 3]
        data = paper_dataset(noise_px=noise, seed=seed)
        cal = calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size)
        z = _z(cal, data.intrinsics)
        inside += int(np.sum(np.abs(z) <= 3))
        total += z.size
    assert inside / total >= 0.95, inside / total


def test_multiview_random_tilted_camera():
    rng = np.random.default_rng(5)
    cam = random_camera(rng, max_tilt_deg=8)
    data = multiview_dataset(cam, n_views=6, noise_px=0.2, seed=2, corners=13)
    cal = calibrate(data.points_w, data.pixels, data.view, cam.pixel_size_mm, data.image_size)
    assert np.all(np.abs(_z(cal, cam)) <= 4)
    assert abs(cal.rms_px - 0.2 * np.sqrt(2)) < 0.02
    for est, true in zip(cal.poses, data.poses):
        assert np.linalg.norm(np.asarray(est.tvec_mm) - true.tvec_mm) < 1.0


def test_rac_baseline_is_biased_on_a_tilted_sensor():
    data = paper_dataset(noise_px=0.1, seed=3)
    grac = calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size, "grac")
    with pytest.raises(CalibrationError, match="the residuals are systematic, not noise"):
        calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size, "rac", model="k2")  # the gate
    rac = calibrate(
        data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size, "rac", acceptance=False, model="k2"
    )
    assert rac.rms_px > 1.3 * grac.rms_px
    bias = lambda c: np.hypot(*(np.array(c.intrinsics.cod_px) - data.intrinsics.cod_px))  # noqa: E731
    assert bias(rac) > 10 * bias(grac)
    assert not rac.model.has("tilt") and rac.intrinsics.sigma == 0


def test_small_monte_carlo_against_cramer_rao():
    """A seeded miniature of benchmarks/bench_accuracy.py: RMS error / CRLB per intrinsic."""
    truth = paper_camera()
    errs = []
    for seed in range(12):
        data = paper_dataset(noise_px=0.5, seed=100 + seed)
        cal = calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size, model="k2+tilt")
        errs.append(cal.intrinsics.vector() - truth.vector())
    data = paper_dataset(noise_px=0.0)
    crlb = np.sqrt(np.diag(cramer_rao_bound(data.points_w, data.view, truth, data.poses, 0.5).intrinsic))
    ratio = np.sqrt(np.mean(np.square(errs), axis=0)) / crlb
    assert np.all(ratio < 1.6), ratio


def test_selection_and_cod_options_agree_on_clean_data():
    data = paper_dataset(noise_px=0.05, seed=9)
    a = calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size, selection="radial-fit")
    b = calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size, cod_method="paper")
    assert np.allclose(a.intrinsics.vector(), b.intrinsics.vector(), rtol=1e-5, atol=1e-9)


def test_errors_are_calibration_errors():
    data = paper_dataset(noise_px=0.1)
    with pytest.raises(CalibrationError, match="at least 8"):
        calibrate(data.points_w[:5], data.pixels[:5], data.view[:5], (0.01, 0.01), (640, 480))
    with pytest.raises(CalibrationError, match="unknown method"):
        calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), (640, 480), method="zhang")


def test_mixed_planar_and_25d_views():
    cam = random_camera(np.random.default_rng(11), max_tilt_deg=6)
    d = multiview_dataset(cam, n_views=5, noise_px=0.1, seed=4, corners=13)
    keep = (d.view >= 2) | (d.points_w[:, 2] == 0)  # views 0 and 1 become planar boards
    cal = calibrate(d.points_w[keep], d.pixels[keep], d.view[keep], cam.pixel_size_mm, d.image_size)
    assert cal.init == "mixed"
    assert cal.view_init[:2] == ("zhang-homography",) * 2 and cal.view_init[2] == "grac-closed-form"
    assert np.all(np.abs(_z(cal, cam)) <= 4)
