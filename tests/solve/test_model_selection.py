"""Model selection, the tilt evidence and the tilt prior (docs/model.md section 8), on lenses of known kind."""

import json
from dataclasses import replace

import numpy as np
import pytest

from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.points_csv import write_points_csv
from tiltcal.model.rotations import matrix_to_rodrigues, nearest_rotation, rodrigues
from tiltcal.report.projection_diff import projection_diff
from tiltcal.sim.rig import point_sets, stereo_piv_rig
from tiltcal.sim.simulate import multiview_dataset, paper_camera, planar_dataset, visible_pixels
from tiltcal.solve.model_selection import held_out_errors
from tiltcal.solve.pipeline import CalibrationError, calibrate
from tiltcal.solve.refine import refine
from tiltcal.solve.tilt_evidence import frame_sigma_deg

CAM = paper_camera()  # a 4 deg tilt
LAM = CAM.focal_length_mm
FRONTAL = replace(CAM, sigma=0.0)
DECENTERED = replace(FRONTAL, p1=3e-3 / LAM, p2=-2e-3 / LAM)  # OpenCV's p1, p2 = 3e-3, -2e-3
BOTH = replace(CAM, p1=3e-3 / LAM, p2=-2e-3 / LAM)
LENSES = {"neither": FRONTAL, "tilt": CAM, "decentering": DECENTERED, "both": BOTH}


def _planar(intr, seed=1):
    return planar_dataset(intr, n_views=15, noise_px=0.1, seed=seed)


def _fit(d, **kw):
    return calibrate(d.points_w, d.pixels, d.view, d.intrinsics.pixel_size_mm, d.image_size, **kw)


def _frame_error_deg(cal, d) -> float:
    """The angle of the mean rotation between the estimated and the true camera frames."""
    est = rodrigues(np.array([p.rvec for p in cal.poses]))
    true = rodrigues(np.array([p.rvec for p in d.poses]))
    mean = nearest_rotation(np.sum(est @ true.transpose(0, 2, 1), axis=0))
    return float(np.degrees(np.linalg.norm(matrix_to_rodrigues(mean))))


@pytest.mark.parametrize("kind", list(LENSES))
def test_the_verdict_names_the_lens_of_a_planar_capture(kind):
    d = _planar(LENSES[kind])
    cal = _fit(d)
    assert cal.tilt_evidence.verdict == kind, cal.tilt_evidence.sentence
    assert cal.model == cal.tilt_evidence.model and cal.model.has("tilt") == (kind in ("tilt", "both"))
    assert cal.model.has("tangential") == (kind in ("decentering", "both"))
    assert np.all(np.abs(cal.errors(d.intrinsics)) < 4 * cal.intrinsic_sigma)


@pytest.mark.parametrize("kind", ["tilt", "decentering"])
def test_the_verdict_on_a_2_5d_capture(kind):
    d = multiview_dataset(LENSES[kind], n_views=6, noise_px=0.1, seed=3, corners=13, pitch_mm=7.5)
    cal = _fit(d)
    assert cal.tilt_evidence.verdict == kind, cal.tilt_evidence.sentence


def test_decentering_is_not_reported_as_a_rotated_camera():
    """The issue's lens: k2+tilt turns the camera frame to absorb p1, p2; auto keeps the frame."""
    d = _planar(DECENTERED, seed=2)
    paper = _fit(d, model="k2+tilt")
    auto = _fit(d)
    # the paper's model by name reads decentering as a tilt and a rotated frame, far beyond its sigmas
    # (conditional on that model), and its evidence says the data do not support it alone
    assert _frame_error_deg(paper, d) > 5 * frame_sigma_deg(paper.refinement)
    assert paper.tilt_evidence.verdict == "indistinguishable" and paper.bias is None
    assert auto.tilt_evidence.verdict in ("decentering", "indistinguishable")  # this seed: p = 0.002 for the tilt
    assert _frame_error_deg(auto, d) < 3 * auto.tilt_evidence.frame_sigma_deg  # within its own uncertainty
    assert _frame_error_deg(auto, d) < 0.5 * _frame_error_deg(paper, d)
    # as a map of rays both are right up to that turn of the frame (mrcal's projection diff)
    assert projection_diff(d.intrinsics, auto.intrinsics, d.pixels, fit_rotation=True).rms_px < 0.1


def test_the_linearised_held_out_error_is_the_refitted_one():
    d = _planar(LENSES["both"], seed=4)
    model = "k3+tangential+tilt"
    full = refine(d.points_w, d.pixels, d.view, replace(CAM, p1=0.0, p2=0.0), d.poses, model=model)
    linear = held_out_errors(full, d.view)
    exact = []
    for v in range(len(d.poses)):
        rest = d.view != v
        kept = [p for i, p in enumerate(full.poses) if i != v]
        others = refine(d.points_w[rest], d.pixels[rest], np.unique(d.view[rest], return_inverse=True)[1],
                        full.intrinsics, kept, model=model)
        mine = d.view == v
        one = refine(d.points_w[mine], d.pixels[mine], np.zeros(int(mine.sum()), int), others.intrinsics,
                     [full.poses[v]], free_intrinsics=np.zeros(others.model.n_parameters, bool), model=model)
        exact.append(np.sum(one.residuals_px**2))
    assert np.allclose(linear, exact, rtol=0.02), np.array(linear) / exact
    assert np.all(linear >= np.bincount(d.view, np.sum(full.residuals_px**2, axis=1)))  # held out >= fitted


def test_selection_records_every_candidate_and_prefers_the_simple_lens():
    d = _planar(FRONTAL, seed=5)
    cal = _fit(d)
    record = cal.model_selection.record()
    assert record["chosen"] == cal.model.name == "k2"
    names = [c["model"] for c in record["candidates"]]
    assert {"k2+tangential+tilt", "k3+tangential+tilt", "rational+tangential+tilt", "k2"} <= set(names)
    assert sum(c["chosen"] for c in record["candidates"]) == 1
    assert all(c["cv_rms_px"] is None or c["cv_rms_px"] >= c["rms_px"] for c in record["candidates"])


def test_a_strong_k3_lens_gets_k3():
    d = _planar(replace(FRONTAL, k3=-5.0 / LAM**6), seed=6)  # OpenCV's k3 = -5 (at -2 k1, k2 absorb it)
    cal = _fit(d)
    assert cal.model.radial in ("k3", "rational") and "k3" in cal.model.parameter_names


def test_indistinguishable_sigmas_cover_both_explanations():
    from tiltcal.formats.datasets import load_zhang_msr

    z = load_zhang_msr()
    cal = calibrate(z.points_w, z.pixels, z.view, (1.0, 1.0), (640, 480))
    ev = cal.tilt_evidence
    assert ev.verdict == "indistinguishable" and cal.profile is not None
    assert ev.frame_difference_deg < 2 * ev.frame_sigma_deg  # the reported orientation sigma spans both
    assert "cannot be told apart" in ev.sentence and "corners" in ev.sentence
    rho = list(cal.model.parameter_names).index("rho")
    assert cal.intrinsic_sigma[rho] >= cal.refinement.intrinsic_sigma[rho]  # never narrower than the fit's
    doc = CalibrationFile.from_calibration(cal).to_dict()
    assert doc["tilt_evidence"]["verdict"] == "indistinguishable" and len(doc["tilt_evidence"]["tests"]) == 4
    sig = np.array([v["rvec_sigma"] for v in doc["views"]])
    assert np.all(sig >= cal.refinement.pose_sigma[:, :3] - 1e-15)


def test_a_tilt_prior_is_used_and_reported(tmp_path):
    d = _planar(CAM, seed=7)
    free = _fit(d)
    known = _fit(d, tilt_prior=(0.0, 4.0, 0.01))  # a mount sold at 4 deg, known to 0.01 deg
    s = list(known.model.parameter_names).index("sigma")
    assert known.intrinsic_sigma[s] < 0.5 * free.intrinsic_sigma[list(free.model.parameter_names).index("sigma")]
    assert abs(np.degrees(known.intrinsics.sigma) - 4.0) < 3 * np.degrees(known.intrinsic_sigma[s])
    with pytest.raises(CalibrationError, match="contradicts the data"):  # 3 deg +- 0.001 against a 4 deg tilt
        _fit(d, tilt_prior=(0.0, 3.0, 0.001))
    with pytest.raises(CalibrationError, match="beyond max_tilt_deg"):
        _fit(d, tilt_prior=(0.0, 50.0, 1.0))
    assert known.verdict.startswith("without the tilt prior, the data show a sensor tilt")
    assert CalibrationFile.from_calibration(known).to_dict()["tilt_prior"]["sigma_deg"] == pytest.approx(4.0)
    with pytest.raises(CalibrationError, match="sd > 0"):
        _fit(d, tilt_prior=(0.0, 4.0, 0.0))
    with pytest.raises(CalibrationError, match="needs method grac"):
        _fit(d, method="rac", tilt_prior=(0.0, 4.0, 0.1))


def test_a_model_by_name_and_the_verdict_on_stderr(tmp_path, capsys):
    d = _planar(CAM, seed=8)
    path, out = tmp_path / "p.csv", tmp_path / "c.json"
    write_points_csv(path, [str(v) for v in range(len(d.poses))], d.view, d.points_w, d.pixels)
    args = ["calibrate", str(path), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "-o", str(out)]
    assert main([*args, "--model", "k3+tilt"]) == 0
    err = capsys.readouterr().err
    assert "tiltcal: the data show a sensor tilt of 4.0" in err  # the evidence on k3: its "tilt" is k3+tilt
    doc = json.loads(out.read_text())
    assert doc["model"] == "k3+tilt" and doc["model_selection"] is None and doc["tilt_evidence"]["verdict"] == "tilt"
    assert main([*args, "--model", "k3+tangential+tilt"]) == 0
    assert "tiltcal: the data alone would choose k3+tilt, not k3+tangential+tilt: " in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([*args, "--model", "k3+bogus"])
    assert exc.value.code == 2 and "unknown lens model" in capsys.readouterr().err


def test_rac_takes_only_frontal_models():
    d = _planar(FRONTAL, seed=9)
    with pytest.raises(CalibrationError, match="method rac is the frontal model"):
        _fit(d, method="rac", model="k2+tilt")
    cal = _fit(d, method="rac")
    assert not cal.model.has("tilt") and cal.tilt_evidence is None


@pytest.mark.parametrize("seed", [4, 9])
def test_a_term_dropped_on_weak_evidence_still_widens_the_frame_sigma(seed):
    """Tilt + decentering on flat boards: decentering at p = 0.06 beyond the tilt is dropped, and the frame
    turns 1.5 deg; the bias term of the ambiguous evidence covers it (linearised: 0.07 deg, 21 sigma)."""
    d = planar_dataset(replace(CAM, p1=3e-3 / LAM, p2=-3e-3 / LAM), n_views=15, noise_px=0.1, seed=seed)
    cal = _fit(d)
    assert cal.tilt_evidence.verdict == "tilt" and cal.bias is not None
    assert _frame_error_deg(cal, d) > 5 * frame_sigma_deg(cal.refinement)
    assert _frame_error_deg(cal, d) < 3 * cal.tilt_evidence.frame_sigma_deg
    assert 0.0 < cal.tilt_evidence.weights["both"] < 1.0 and abs(sum(cal.tilt_evidence.weights.values()) - 1) < 1e-12


def test_a_named_model_can_skip_the_evidence():
    d = _planar(CAM, seed=10)
    cal = _fit(d, model="k2+tilt", tilt_evidence=False)
    assert cal.tilt_evidence is None and cal.model.name == "k2+tilt"
    assert _fit(d, tilt_evidence=False).tilt_evidence is not None  # auto decides with it


def test_a_named_model_with_a_tilt_is_never_said_to_fix_it_at_0():
    """Decentering by the data, the paper's model by name: the sentence describes the data, not that model."""
    d = _planar(DECENTERED)
    cal = _fit(d, model="k2+tangential+tilt")
    assert cal.tilt_evidence.verdict == "decentering" and cal.model.has("tilt")
    assert cal.verdict.startswith("the data alone would choose k2+tangential, not k2+tangential+tilt: ")
    assert "fixed at 0" not in cal.verdict and "fixed at 0" in cal.tilt_evidence.sentence


def test_a_degenerate_rational_candidate_is_dropped_not_the_calibration():
    """A Scheimpflug camera of the stereo PIV rig (narrow field, weak distortion) whose held-out errors pick the
    rational model, its numerator trading with its denominator: auto judges the next simpler radial part (it was
    refused, "the model's own distortion terms trade against each other")."""
    scene = stereo_piv_rig(seed=65)
    pts = point_sets(scene)[0]
    cal = calibrate(pts.points_w, pts.pixels, pts.view, (0.0055, 0.0055), scene.image_size, view_ids=pts.view_ids)
    assert cal.model.radial != "rational"
    names = ("lambda", "u0", "v0", "rho", "sigma")
    idx = cal.model.index(*names)
    z = cal.errors(scene.intrinsics[0])[idx] / cal.intrinsic_sigma[idx]
    assert np.all(np.abs(z) < 4), dict(zip(names, z))


def test_indistinguishable_tilt_and_decentering_with_a_degenerate_both_model_fit_the_tilt():
    """A Scheimpflug camera with weak distortion and a narrow field: tilt and decentering cannot be told apart and
    the model with both leaves a combination free (it was refused). auto fits the tilt, its sigmas including the
    decentering-only explanation, and the sentence says so."""
    scene = stereo_piv_rig(seed=0)
    intr = replace(scene.intrinsics[0], k1=-1e-4)
    board = scene.target_points.reshape(14, 19, 3)[::2, ::2].reshape(-1, 3)
    rng = np.random.default_rng(0)
    pw, pix, view = [], [], []
    for v, pose in enumerate(scene.captures[0].poses[:13]):
        p = visible_pixels(intr, pose, board, scene.image_size, 0.1, rng)
        seen = np.isfinite(p[:, 0])
        pw, pix, view = pw + [board[seen]], pix + [p[seen]], view + [np.full(int(seen.sum()), v)]
    cal = calibrate(np.vstack(pw), np.vstack(pix), np.concatenate(view), (0.0055, 0.0055), scene.image_size)
    ev = cal.tilt_evidence
    assert ev.verdict == "indistinguishable" and ev.both_free and cal.model.name == "k2+tilt"
    assert "estimating both leaves a combination free" in cal.verdict
    i = cal.model.index("sigma")[0]
    assert abs(cal.intrinsics.sigma - intr.sigma) < 4 * cal.intrinsic_sigma[i]
    assert cal.intrinsic_sigma[i] > 0.3 * abs(intr.sigma)  # the decentering-only explanation: no tilt
