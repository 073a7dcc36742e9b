"""Never confidently wrong (issue 9): every result is right, honestly uncertain, or refused.

Each case the hostile review found is a regression test; the property test corrupts one cell of a
simulated single 2.5-D view hundreds of times and checks the *answer*: a CalibrationError, or every
intrinsic within 4 Cramér-Rao sigmas of the true camera.
"""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltcal.cli.main import main
from tiltcal.formats.points_csv import write_points_csv
from tiltcal.sim.simulate import multiview_dataset, paper_camera, paper_dataset, planar_dataset
from tiltcal.solve.acceptance import tilt_angle_deg
from tiltcal.solve.pipeline import CalibrationError, calibrate
from tiltcal.solve.refine import cramer_rao_bound

TRUTH = paper_camera()
BASE = paper_dataset(noise_px=0.1, seed=0)
CLEAN = paper_dataset(noise_px=0.0, seed=0)
CRLB = np.sqrt(np.diag(cramer_rao_bound(CLEAN.points_w, CLEAN.view, TRUTH, CLEAN.poses, 0.1).intrinsic))
ARGS = ["--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]


def _calibrate(pw, pix, view=BASE.view, **kw):
    return calibrate(pw, pix, view, TRUTH.pixel_size_mm, BASE.image_size, **kw)


def _paper(pw, pix, view=BASE.view, **kw):
    """The paper's model, no evidence: the gate alone, compared with its Cramér-Rao bound (and fast)."""
    return _calibrate(pw, pix, view, model="k2+tilt", tilt_evidence=False, **kw)


def _within_4_sigma(cal) -> bool:
    return bool(np.all(np.abs(cal.intrinsics.vector() - TRUTH.vector()) <= 4 * CRLB))


@pytest.mark.parametrize("value", [0.0, 1.0, 10.0, 1e3, -50.0])
def test_one_mistyped_world_coordinate_is_rejected_not_fitted(value):
    pw = BASE.points_w.copy()
    pw[100, 0] = value
    cal = _calibrate(pw, BASE.pixels)
    assert cal.refinement.converged and 100 in cal.outliers.tolist() and len(cal.outliers) <= 2
    assert _within_4_sigma(cal)


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    row=st.integers(0, len(BASE.pixels) - 1),
    column=st.integers(0, 4),
    kind=st.sampled_from(["zero", "one", "ten", "thousand", "minus50", "x10", "/10", "negate", "+1", "+0.2", "swap"]),
)
def test_every_single_cell_corruption_is_refused_or_harmless(row, column, kind):
    cells = np.column_stack([BASE.points_w, BASE.pixels])
    x = cells[row, column]
    wrong = {
        "zero": 0.0, "one": 1.0, "ten": 10.0, "thousand": 1e3, "minus50": -50.0, "x10": 10 * x, "/10": x / 10,
        "negate": -x, "+1": x + 1.0, "+0.2": x + 0.2, "swap": cells[(row + 7) % len(cells), column],
    }[kind]  # fmt: skip
    cells[row, column] = wrong
    try:
        cal = _paper(cells[:, :3], cells[:, 3:])
    except CalibrationError:
        return  # refused: exit 2, nothing written
    assert _within_4_sigma(cal), (row, column, kind, cal.intrinsics)


def test_plainly_failed_fits_are_refused_or_right():
    # 100 views x 8 points: once an RMS of 185 px with exit 0
    d = multiview_dataset(TRUTH, n_views=100, noise_px=0.1, seed=1, corners=11)
    rng = np.random.default_rng(0)
    sel = np.concatenate([rng.choice(np.flatnonzero(d.view == v), 8, replace=False) for v in range(100)])
    cal = calibrate(d.points_w[sel], d.pixels[sel], d.view[sel], TRUTH.pixel_size_mm, d.image_size)
    assert cal.rms_px < 0.3 and abs(cal.intrinsics.focal_length_mm - 8.4) < 4 * cal.intrinsic_sigma[0]
    # one view of a target 0.1 mm deep: honestly uncertain (warned), never confidently wrong (one view alone is 2.5-D
    # from views.SINGLE_VIEW_PLANAR_RTOL: Zhang's method cannot calibrate it)
    d = multiview_dataset(TRUTH, n_views=1, noise_px=0.1, seed=1, depths_mm=(0.0, 0.1))
    cal = calibrate(d.points_w, d.pixels, d.view, TRUTH.pixel_size_mm, d.image_size)
    assert "little-depth" in [w["code"] for w in cal.warnings]
    assert np.all(np.abs(cal.errors(TRUTH)) < 4 * cal.intrinsic_sigma)
    # 640 x 480 data with --image-size 100000 100000: once a tilt of 88 deg with exit 0
    with pytest.raises(CalibrationError):
        calibrate(BASE.points_w, BASE.pixels, BASE.view, TRUTH.pixel_size_mm, (100000, 100000))


@pytest.mark.parametrize("z_mm", [2e-4, 2e-3, 0.04])  # 1e-6 to 2e-4 of the board's extent
def test_a_board_measured_with_small_z_errors_is_calibrated_as_a_board(z_mm):
    # measured points off their plane by a CMM's error: 2.5-D to the closed form before (PLANAR_RTOL 1e-6), which
    # found no solution (refused) or a pose without sigma (a traceback)
    cam = paper_camera()
    d = planar_dataset(cam, n_views=10, noise_px=0.1, seed=2, corners=(9, 6), pitch_mm=25.0)
    rng = np.random.default_rng(0)
    board, point = np.unique(d.points_w, axis=0, return_inverse=True)
    measured = board + np.c_[np.zeros((len(board), 2)), rng.normal(0, z_mm, len(board))]
    pix = np.empty_like(d.pixels)
    for v in range(10):
        pix[d.view == v] = project_view(cam, d, v, measured[point][d.view == v])
    cal = calibrate(measured[point], pix, d.view, cam.pixel_size_mm, d.image_size)
    assert np.all(np.abs(cal.errors(cam)[:3]) < 4 * cal.intrinsic_sigma[:3])
    assert "little-depth" not in [w["code"] for w in cal.warnings]


def test_target_coordinates_beyond_any_target_are_named_not_taken_for_identical_points():
    d = planar_dataset(paper_camera(), n_views=3, seed=0)
    with pytest.raises(CalibrationError, match=r"^data row 2: a target coordinate beyond 1e\+12 mm"):
        calibrate(d.points_w * 1e300, d.pixels, d.view, (0.01, 0.01), d.image_size)  # once "all points identical"


def project_view(cam, d, v, points):
    """View ``v`` of ``d`` seeing ``points``, with 0.1 px of noise."""
    from tiltcal.model.camera import project

    return project(cam, d.poses[v], points) + np.random.default_rng(v).normal(0, 0.1, (len(points), 2))


def test_the_tilt_limit_and_the_image_border():
    with pytest.raises(CalibrationError, match="sensor tilt 4.0 deg is beyond 3 deg"):
        _calibrate(BASE.points_w, BASE.pixels, max_tilt_deg=3.0)
    assert tilt_angle_deg(0.0, np.radians(4.0)) == pytest.approx(4.0)
    pix = BASE.pixels.copy()
    pix[41] = (700.0, 10.0)
    with pytest.raises(CalibrationError, match=r"data row 42 \(view 0\): pixel \(700, 10\) lies outside the 640x480"):
        _calibrate(BASE.points_w, pix)


def test_data_in_one_corner_give_wide_sigmas_that_cover_the_truth():
    """31 points in a 128 x 96 px corner: no measurable distortion, a frontal model, and sigmas that say so."""
    corner = (BASE.pixels[:, 0] < 128) & (BASE.pixels[:, 1] < 96)
    cal = _calibrate(BASE.points_w[corner], BASE.pixels[corner], BASE.view[corner])
    assert "no-distortion" in [w["code"] for w in cal.warnings] and not cal.model.has("tilt")
    assert np.all(cal.intrinsic_sigma[1:3] > 20)  # the centre from perspective over a small patch: loose
    assert np.all(np.abs(cal.errors(TRUTH) / cal.intrinsic_sigma) < 3)


def test_duplicate_rows_are_counted_once_and_reported():
    one = _calibrate(BASE.points_w, BASE.pixels)
    two = _calibrate(np.vstack([BASE.points_w] * 2), np.vstack([BASE.pixels] * 2), np.r_[BASE.view, BASE.view])
    assert np.array_equal(one.intrinsic_sigma, two.intrinsic_sigma)
    assert np.array_equal(one.intrinsics.vector(), two.intrinsics.vector())
    assert len(two.refinement.residuals_px) == 2 * len(BASE.pixels) and len(two.inliers) == 2 * len(BASE.pixels)
    (w,) = [w for w in two.warnings if w["code"] == "duplicate-rows"]
    assert w["message"].startswith(f"{len(BASE.pixels)} rows repeat another row exactly (e.g. data row")


def test_sigmas_hold_on_a_small_monte_carlo():
    """A seeded 40-trial version of benchmarks/bench_sigma.py (1 view, 1 px)."""
    z = []
    for seed in range(40):
        d = paper_dataset(1.0, seed=500 + seed)
        cal = calibrate(d.points_w, d.pixels, d.view, TRUTH.pixel_size_mm, d.image_size, model="k2+tilt")
        z.append(cal.errors(TRUTH) / cal.intrinsic_sigma)
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((rms > 0.7) & (rms < 1.3)), rms  # 40 trials: the RMS of a unit normal is within 0.75-1.25


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"outlier_sigma": 0}, "outlier_sigma must be a number of at least 3"),
        ({"outlier_sigma": 2.0}, "outlier_sigma must be a number of at least 3"),
        ({"view_ids": 5}, "view_ids must name each of the 1 views"),
        ({"max_tilt_deg": "45x"}, "max_tilt_deg must be a number"),
        ({"outlier_sigma": float("nan")}, "outlier_sigma"),
        ({"cod_method": "best"}, "unknown cod_method 'best'"),
        ({"view_ids": "abc"}, "view_ids must name each of the 1 views"),
        ({"max_tilt_deg": 0}, "max_tilt_deg"),
    ],
)
def test_bad_api_arguments_are_calibration_errors(kwargs, match):
    with pytest.raises(CalibrationError, match=match):
        _calibrate(BASE.points_w, BASE.pixels, **kwargs)


def test_bad_api_arrays_are_calibration_errors():
    with pytest.raises(CalibrationError, match=r"points_w must be \(N, 3\)"):
        _calibrate(BASE.points_w[:-1], BASE.pixels)
    pix = BASE.pixels.copy()
    pix[3, 1] = np.nan
    with pytest.raises(CalibrationError, match="data row 4: a coordinate is not a finite number"):
        _calibrate(BASE.points_w, pix)
    with pytest.raises(CalibrationError, match="image_size must be two positive integers"):
        calibrate(BASE.points_w, BASE.pixels, BASE.view, (0.01, 0.01), (640.5, 480))
    two = np.r_[BASE.view[:-100], np.ones(100, int)]
    with pytest.raises(CalibrationError, match="the same label twice"):
        _calibrate(BASE.points_w, BASE.pixels, two, view_ids=("a", "a"))


def test_cli_refuses_a_failed_fit_and_writes_nothing(tmp_path, capsys):
    csv = tmp_path / "p.csv"
    pix = BASE.pixels.copy()
    pix[7] += 40.0
    write_points_csv(csv, ["cam"], BASE.view, BASE.points_w, pix)
    out = tmp_path / "c.json"
    assert main(["calibrate", str(csv), *ARGS, "--no-outlier-rejection", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tiltcal: error: ") and not out.exists()
    assert main(["calibrate", str(csv), *ARGS, "-o", str(out)]) == 0
    assert json.loads(out.read_text())["n_outliers"] == 1


def test_rac_without_distortion_on_a_tilted_sensor_is_the_equivalent_frontal_camera():
    """A frontal model fits a tilted, distortion-free camera to the noise floor: the principal point moves by
    f tan(tilt) (a tilt is a homography of the frontal image), the warning says so, and the projection is exact."""
    from tiltcal.model.camera import Intrinsics, project

    cam = Intrinsics(8.4, (320.0, 240.0), 0.0, 0.0, 0.0, np.radians(4.0), (0.01, 0.01))
    d = multiview_dataset(cam, n_views=11, noise_px=0.1, seed=2, corners=13)
    cal = calibrate(d.points_w, d.pixels, d.view, cam.pixel_size_mm, d.image_size, method="rac")
    (w,) = [w for w in cal.warnings if w["code"] == "no-distortion"]
    assert "a sensor tilt is not identifiable" in w["message"] and w["parameters"] == []
    shift = cam.focal_length_mm / 0.01 * np.tan(np.radians(4.0))  # about 59 px
    assert abs(np.hypot(*(np.subtract(cal.intrinsics.cod_px, cam.cod_px))) - shift) < 2.0
    views = np.unique(d.view)
    exact = np.vstack([project(cam, d.poses[v], d.points_w[d.view == v]) for v in views])
    fitted = np.vstack([project(cal.intrinsics, cal.poses[v], d.points_w[d.view == v]) for v in views])
    assert np.sqrt(np.mean((fitted - exact) ** 2)) < 0.05  # the projection, not the centre, is what is determined


def test_views_of_different_noise_are_each_judged_by_their_own():
    d = multiview_dataset(TRUTH, n_views=6, noise_px=0.1, seed=4, corners=13)
    pix = d.pixels + np.where(np.isin(d.view, [0, 1]), 1.0, 0.0)[:, None] * np.random.default_rng(1).normal(
        size=d.pixels.shape
    )  # two blurred views: 1 px more noise
    pix = np.clip(pix, 0, [639, 479])
    cal = calibrate(d.points_w, pix, d.view, TRUTH.pixel_size_mm, d.image_size)
    assert len(cal.outliers) <= 3  # not the noisy views' points
    plain = calibrate(d.points_w, pix, d.view, TRUTH.pixel_size_mm, d.image_size, outlier_rejection=False)
    assert np.all(np.abs(plain.errors(TRUTH)) < 4 * plain.intrinsic_sigma)


def test_a_rejected_outlier_does_not_make_a_depth_warning():
    pw = BASE.points_w.copy()
    pw[100, 0] = 1e3
    cal = _calibrate(pw, BASE.pixels)
    assert 100 in cal.outliers.tolist() and not [w for w in cal.warnings if w["code"] == "little-depth"]


def test_cli_tilt_limit_is_checked_by_the_parser(tmp_path, capsys):
    for bad in ("91", "nan", "0"):
        with pytest.raises(SystemExit) as exc:
            main(["calibrate", "never-read.csv", *ARGS, "--max-tilt-deg", bad])
        assert exc.value.code == 2
    assert "must lie in (0, 90] degrees" in capsys.readouterr().err


def test_a_closed_pipe_only_stops_the_printing(tmp_path):
    import subprocess
    import sys

    csv, out = tmp_path / "p.csv", tmp_path / "c.json"
    write_points_csv(csv, ["0"], BASE.view, BASE.points_w, BASE.pixels)
    cmd = [sys.executable, "-m", "tiltcal.cli", "calibrate", str(csv), *ARGS, "-o", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader is gone before the first line
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 0 and out.exists()
    assert [line for line in err.splitlines() if not line.startswith("tiltcal: ")] == []  # the verdict, no traceback
    # `tiltcal --version | true`: once a BrokenPipeError traceback
    p = subprocess.Popen([sys.executable, "-m", "tiltcal.cli", "--version"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    p.stdout.close()
    assert p.stderr.read().decode() == "" and p.wait(timeout=60) == 0


@pytest.mark.parametrize(
    "case",
    ["pitch 1 % wrong", "target 0.2 % too large", "depth step 1 % wrong", "camera bumped 3 px at one depth"],
)
def test_a_smooth_misfit_is_refused_not_fitted(case):
    """Model errors the RMS-over-median test cannot see: the residuals' means over the image can."""
    pw, pix, pitch = BASE.points_w.copy(), BASE.pixels.copy(), (0.01, 0.01)
    if case == "pitch 1 % wrong":
        pitch = (0.0101, 0.01)
    elif case == "target 0.2 % too large":
        pw[:, :2] *= 1.002
    elif case == "depth step 1 % wrong":
        pw[:, 2] *= 1.01
    else:
        pix[pw[:, 2] == 20, 0] += 3.0
        keep = pix[:, 0] <= 639
        pw, pix = pw[keep], pix[keep]
    # the paper's model: a richer one absorbs these misfits into its extra terms (docs/model.md section 8)
    # one view: the misfit is named as systematic, or as the pitch ratio that would fit it (with the other causes)
    named = "the residuals are systematic, not noise|the data do not fit the pixel pitch and the target as given"
    with pytest.raises(CalibrationError, match=named):
        calibrate(pw, pix, np.zeros(len(pw), int), pitch, BASE.image_size, model="k2+tilt")


def test_clean_and_real_residuals_are_noise():
    from tiltcal.formats.datasets import load_zhang_msr
    from tiltcal.solve.acceptance import systematic_z

    cal = _calibrate(BASE.points_w, BASE.pixels)
    assert abs(systematic_z(cal.refinement.residuals_px, BASE.pixels, cal.view_of_point, 1)) < 3
    z = load_zhang_msr()
    cal = calibrate(z.points_w, z.pixels, z.view, (1.0, 1.0), (640, 480))  # passes the gate
    assert 0 < systematic_z(cal.refinement.residuals_px, z.pixels, cal.view_of_point, 5) < 10


def test_distinct_rows_against_numpy_unique():
    from tiltcal.solve.pipeline import distinct_rows

    for seed in range(30):  # few distinct values: many copies, and projections that collide
        rows = np.random.default_rng(seed).integers(0, 4, (300, 6)).astype(float)
        kept, to_kept = distinct_rows(rows[:, 0], rows[:, 1:4], rows[:, 4:])
        _, first = np.unique(rows, axis=0, return_index=True)
        assert np.array_equal(kept, np.sort(first)) and np.array_equal(rows[kept][to_kept], rows)
        assert np.all(kept[to_kept] <= np.arange(len(rows)))  # every row maps to its first occurrence


def _planar_capture(intr, n_views=15, noise_px=0.1, seed=0, corners=10, pitch_mm=20.0):
    """The usual checkerboard capture: one flat board seen from 5-40 deg off its normal."""
    from tiltcal.model.camera import look_at_pose
    from tiltcal.sim.simulate import board_points, simulate_view

    rng = np.random.default_rng(seed)
    board = board_points(corners, pitch_mm, (0.0,))
    half = 0.5 * (corners - 1) * pitch_mm
    distance = intr.focal_length_mm * 2 * half / (0.7 * 6.4)  # the board fills 70 % of the width
    pts, pixs, views = [], [], []
    for v in range(n_views):
        a, az = np.radians(rng.uniform(5, 40)), rng.uniform(0, 2 * np.pi)
        direction = np.array([np.sin(a) * np.cos(az), np.sin(a) * np.sin(az), -np.cos(a)])
        target = np.array([half, half, 0.0])
        pose = look_at_pose(target + distance * direction, target, rng.uniform(-0.5, 0.5))
        pw, pix = simulate_view(intr, pose, board, (640, 480), noise_px, rng)
        pts.append(pw)
        pixs.append(pix)
        views.append(np.full(len(pw), v))
    return np.vstack(pts), np.vstack(pixs), np.concatenate(views)


def test_a_board_printed_wider_than_declared_is_fitted_or_refused_on_a_sparse_planar_capture():
    pw, pix, view = _planar_capture(TRUTH)
    cal = calibrate(pw, pix, view, TRUTH.pixel_size_mm, (640, 480))  # 10 x 10 corners a view
    assert np.all(np.abs(cal.errors(TRUTH)) < 4 * cal.intrinsic_sigma)
    assert not cal.target_warp.stretch_shown and "target-stretch" not in [w["code"] for w in cal.warnings]
    pw[:, 0] /= 1.005  # the printer made it 0.5 % wider: once 35 sigma of tilt, exit 0
    cal = calibrate(pw, pix, view, TRUTH.pixel_size_mm, (640, 480))  # the stretch fitted, the camera right
    warp = cal.target_warp
    assert warp.estimated and abs(warp.stretch - 0.005) < 4 * warp.stretch_sigma < 0.005
    assert np.all(np.abs(cal.errors(TRUTH)) < 4 * cal.intrinsic_sigma)
    assert "target-stretch" in [w["code"] for w in cal.warnings]
    with pytest.raises(CalibrationError, match="the residuals are systematic, not noise"):  # held as declared
        calibrate(pw, pix, view, TRUTH.pixel_size_mm, (640, 480), target_warp=False)


def test_a_strongly_tilted_sensor_on_a_planar_capture_converges():
    from dataclasses import replace

    cam = replace(TRUTH, sigma=np.radians(40.0))  # needed more than 100 iterations: once refused
    pw, pix, view = _planar_capture(cam, noise_px=0.2)
    cal = calibrate(pw, pix, view, cam.pixel_size_mm, (640, 480))
    assert np.all(np.abs(cal.errors(cam)) < 4 * cal.intrinsic_sigma)


def test_a_missing_output_folder_is_refused_before_the_work(tmp_path, capsys):
    out = tmp_path / "missing" / "c.json"
    assert main(["calibrate", str(tmp_path / "never-read.csv"), *ARGS, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the output folder does not exist" in err and "never-read" not in err


def test_view_scales_is_each_views_robust_scale():
    from tiltcal.solve.robust import robust_scale, view_scales

    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 10, 101):  # odd and even counts; views 1 and 4 hold no point
        r = rng.normal(size=(3 * n, 2)) * np.repeat([0.5, 1.0, 3.0], n)[:, None]
        view = np.repeat([0, 2, 3], n)
        expected = [robust_scale(r[view == v]) if np.any(view == v) else 0.0 for v in range(5)]
        assert np.allclose(view_scales(r, view, 5), expected, rtol=1e-12, atol=0)


def test_a_garbage_view_among_many_is_refused_by_name():
    from tiltcal.sim.simulate import planar_dataset

    d = planar_dataset(TRUTH, 60, 0.1, 3)
    pix = d.pixels.copy()
    bad = d.view == 30
    pix[bad] = np.random.default_rng(0).uniform([0, 0], [639, 479], (int(bad.sum()), 2))  # not this board
    with pytest.raises(CalibrationError, match="view garbage: "):
        calibrate(d.points_w, pix, d.view, TRUTH.pixel_size_mm, d.image_size,
                  view_ids=[f"v{i}" if i != 30 else "garbage" for i in range(60)])


def test_a_view_much_noisier_than_the_others_is_refused_by_name():
    d = multiview_dataset(TRUTH, n_views=6, noise_px=0.1, seed=4, corners=13)
    pix = d.pixels + (d.view == 2)[:, None] * np.random.default_rng(1).normal(0, 3.0, d.pixels.shape)
    pix = np.clip(pix, 0, [639, 479])
    with pytest.raises(CalibrationError, match="view 2: its residuals are .* times the median view's"):
        calibrate(d.points_w, pix, d.view, TRUTH.pixel_size_mm, d.image_size)


def test_too_few_points_to_measure_the_noise_are_refused():
    keep = np.flatnonzero(BASE.view == 0)[::90][:12]  # 12 points of one 2.5-D view: 24 residuals, 13 parameters
    with pytest.raises(CalibrationError, match="leave 1[13] residuals to measure the noise"):
        _calibrate(BASE.points_w[keep], BASE.pixels[keep], BASE.view[keep])


@pytest.mark.parametrize("rho_deg, sigma_deg, seed", [(0.0, 40.0, 0), (25.0, 25.0, 1)])
def test_a_strongly_tilted_sensor_seen_on_a_flat_board_is_not_a_wrong_minimum(rho_deg, sigma_deg, seed):
    from dataclasses import replace

    from tiltcal.sim.simulate import planar_dataset

    cam = replace(TRUTH, rho=np.radians(rho_deg), sigma=np.radians(sigma_deg))
    d = planar_dataset(cam, 12, 0.1, seed)  # from the frontal start alone: 28.7 deg for 40, 46 sigma off at 25, 25
    cal = calibrate(d.points_w, d.pixels, d.view, cam.pixel_size_mm, d.image_size)
    assert np.all(np.abs(cal.errors(cam)) < 4 * cal.intrinsic_sigma)


def test_two_images_under_one_label_are_refused_naming_it():
    """Two sessions appended, their labels restarting at 0: every board point twice in each label."""
    cam = BASE.intrinsics
    a, b = (planar_dataset(cam, n_views=6, noise_px=0.1, seed=s) for s in (1, 2))
    pw, pix, view = np.vstack([a.points_w, b.points_w]), np.vstack([a.pixels, b.pixels]), np.r_[a.view, b.view]
    with pytest.raises(CalibrationError, match=r"view 0: (\d+) of its \1 target points appear more than once at "
                       r"different pixels \(e\.g\. data rows 1 and \d+\): one label holds two images"):
        calibrate(pw, pix, view, cam.pixel_size_mm, a.image_size)
    one = np.r_[np.arange(len(a.view)), 0]  # a corner found twice: warned, the outlier rejection decides
    pix1 = a.pixels[one] + np.r_[np.zeros((len(a.view), 2)), [[4.0, 0.0]]]
    cal = calibrate(a.points_w[one], pix1, a.view[one], cam.pixel_size_mm, a.image_size)
    (w,) = [w for w in cal.warnings if w["code"] == "repeated-points"]
    assert w["message"].startswith("view 0: 1 of its") and "appears more than once" in w["message"]
    assert len(a.view) in cal.outliers


def test_no_distortion_is_three_sigma_in_as_many_dimensions_as_radial_terms():
    from tiltcal.solve.identifiability import NO_DISTORTION_Z, no_distortion_z
    from tiltcal.solve.view_noise import chi2_tail

    assert no_distortion_z(2) == pytest.approx(NO_DISTORTION_Z, abs=1e-3)
    for n in range(1, 9):  # the 99.73 % point of a chi-square with n degrees of freedom
        assert chi2_tail(n, np.array([no_distortion_z(n) ** 2]))[0] == pytest.approx(0.0027, rel=2e-3)
    assert no_distortion_z(3) > no_distortion_z(2) and no_distortion_z(12) == no_distortion_z(8)


def test_a_named_model_that_lacks_what_the_data_show_is_refused():
    """k2+tilt on a decentered lens: residuals like noise (the tilt absorbs the rest), u0 tens of sigma off."""
    from dataclasses import replace

    from tiltcal.sim.simulate import multiview_dataset, paper_camera

    cam = replace(paper_camera(), sigma=0.0, p1=8e-4, p2=-5e-4)
    data = multiview_dataset(cam, 8, 0.1, seed=1, corners=13)
    args = (data.points_w, data.pixels, data.view, cam.pixel_size_mm, data.image_size)
    named = (r"the data show decentering beyond a sensor tilt \(p = .*\), which the model asked for \(k2\+tilt\) "
             r"lacks: .*; ask for k2\+tangential or auto")
    with pytest.raises(CalibrationError, match=named):
        calibrate(*args, model="k2+tilt")
    biased = calibrate(*args, model="k2+tilt", acceptance=False)
    assert biased.tilt_evidence.missing(biased.model)
    assert np.max(np.abs(biased.errors(cam)[1:3] / biased.intrinsic_sigma[1:3])) > 5
    for model in ("k2+tangential+tilt", "auto"):
        cal = calibrate(*args, model=model)
        names = [n for n in ("lambda", "u0", "v0") if n in cal.model.parameter_names]
        sigma = dict(zip(cal.model.parameter_names, cal.intrinsic_sigma))
        assert all(abs(cal.intrinsics.value(n) - cam.value(n)) < 4 * sigma[n] for n in names), model
        assert cal.tilt_evidence.missing(cal.model) is None
    tilted = multiview_dataset(paper_camera(), 8, 0.1, seed=1, corners=13)  # a tilt: k2+tilt holds it
    cal = calibrate(tilted.points_w, tilted.pixels, tilted.view, cam.pixel_size_mm, tilted.image_size, model="k2+tilt")
    assert cal.tilt_evidence.missing(cal.model) is None

