"""The laser sheet and the profiles of a Scheimpflug profile sensor: tiltcal against a careful OpenCV user.

Monte Carlo over ``simulate.laser_scene(seed=s)`` (the 12 mm camera with its sensor tilted 5 deg, ten
checkerboard views with the laser line on each, a sphere cut by the sheet; 0.1 px of noise on every
pixel). Each seed, side by side in the same process:

* ``tiltcal two-step`` and ``tiltcal joint``: ``calibrate(model="k2+tilt")``, ``fit_sheet``, ``measure_profile``;
* ``OpenCV``: ``cv2.calibrateCamera`` with ``OPENCV_FLAGS`` (``CALIB_TILTED_MODEL``, the nominal camera as the
  guess, ``CALIB_FIX_ASPECT_RATIO``, ``CALIB_ZERO_TANGENT_DIST``, ``CALIB_FIX_K3..K6``, ``CALIB_FIX_S1_S2_S3_S4``:
  the simulated k1, k2 and tilt model), the laser pixels undistorted exactly (``cv2.undistortPoints``,
  then Newton on ``cv2.projectPoints`` until re-projecting is within ``UNDISTORT_TOL_PX``), each ray met with
  its board's plane (OpenCV's rvecs/tvecs), an SVD plane through the points, the profile pixels' rays met
  with it. Its sigmas are those a user could compute: the plane fit's scatter, the camera taken as exact;
* ``noise floor``: the true camera and sheet measuring the noisy profile pixels.

Measured per method: the sheet normal's angular error (deg) and distance error (mm), each as an RMS over
the seeds and as the ratio of that RMS to the RMS of the reported one-sigma (1: honest), for tiltcal also the
mean chi^2 of ``q = normal / distance`` against its covariance (3 expected); the profile's 3-D RMS error
(um) from the noisy pixels and its systematic part (the noise-free pixels through the same calibration),
both also as a ratio to OpenCV's; the RMS predicted profile sigma (with and without the pixel noise)
against them. The Cramer-Rao rows (the truth: the corners' bound, ``laser.cramer_rao``) give the one-sigma
of the joint estimator's bound and the first-order sigma of the two-step estimator in the same columns.
Seconds per seed: the camera calibration, then the sheet fit and profile.

``python benchmarks/bench_laser.py [--seeds N | --quick] [--workers W] [--output FILE.md]`` (default 100
seeds, serial, about 0.5 s a seed; ``--workers`` runs the seeds on a local dask cluster, whose processes then
share the cores with the timings).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from opencv_calibrate import FLAGS, nominal_camera
from tiltcal.base.parallel import run_tasks
from tiltcal.laser.sheet import LaserPoints, Sheet, cramer_rao, fit_sheet, measure_profile
from tiltcal.model.camera import Pose, project
from tiltcal.model.covariance import CameraCovariance
from tiltcal.model.parameters import lens_model
from tiltcal.sim.simulate import board_line, laser_scene
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.refine import cramer_rao_bound

MODEL = "k2+tilt"
NOISE_PX = 0.1
NOMINAL_F_MM = 12.0
OPENCV_FLAGS = FLAGS | cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5 | cv2.CALIB_FIX_K6
OPENCV_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
UNDISTORT_TOL_PX = 1e-6
# laser_scene's board: its default corners and square, and the extent its laser line is sampled over
CORNERS, SQUARE_MM, LASER_STEP_MM = (11, 8), 7.0, 0.17
EXTENT_MM = (-SQUARE_MM, -SQUARE_MM, CORNERS[0] * SQUARE_MM, CORNERS[1] * SQUARE_MM)
METHODS = ("tiltcal two-step", "tiltcal joint", "OpenCV", "noise floor")
BOUNDS = ("CRB two-step", "CRB joint")
RMS_FIGURES = ("normal_deg", "distance_mm", "profile_um", "systematic_um") + (
    "normal_sigma_deg", "distance_sigma_mm", "profile_sigma_um", "systematic_sigma_um"
)
_CAMERA = Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


# --- the sheet's errors and sigmas ------------------------------------------------------------------------


def _sheet_errors(sheet: Sheet, truth: Sheet) -> tuple[float, float]:
    """The normal's angle to the truth (deg) and the distance error (mm)."""
    n, t = np.asarray(sheet.normal), np.asarray(truth.normal)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(n, t)), n @ t))), sheet.distance_mm - truth.distance_mm


def _sheet_sigmas(sheet: Sheet, q_cov: np.ndarray) -> tuple[float, float]:
    """One-sigma of the normal's direction (deg, RMS angle) and of the distance (mm) from ``Cov(q)``."""
    n, d = np.asarray(sheet.normal), sheet.distance_mm
    jn = d * (np.eye(3) - np.outer(n, n))
    jd = -n * d**2
    return float(np.degrees(np.sqrt(np.trace(jn @ q_cov @ jn.T)))), float(np.sqrt(jd @ q_cov @ jd))


def _rms_um(points: np.ndarray, truth: np.ndarray) -> float:
    return float(1e3 * np.sqrt(np.mean(np.sum((points - truth) ** 2, axis=1))))


def _sigma_um(sigma_mm: np.ndarray) -> float:
    return float(1e3 * np.sqrt(np.mean(sigma_mm**2)))


# --- the OpenCV user's pipeline ---------------------------------------------------------------------------


def undistort(pixels: np.ndarray, k: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, float]:
    """Normalised coordinates (N, 2) whose projection is ``pixels``, and the largest re-projection error (px).

    ``cv2.undistortPoints`` with tight criteria (OpenCV 4's ``undistortPointsIter``), then Newton steps on
    ``cv2.projectPoints`` (the derivative in the point is that in the translation at ``tvec = 0``) until every
    pixel re-projects within ``UNDISTORT_TOL_PX``.
    """
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    xy = cv2.undistortPoints(pixels.reshape(-1, 1, 2), k, d, criteria=crit).reshape(-1, 2)
    zero = np.zeros(3)
    for _ in range(10):
        pts = np.column_stack([xy, np.ones(len(xy))])
        proj, jac = cv2.projectPoints(pts, zero, zero, k, d)
        r = pixels - proj.reshape(-1, 2)
        worst = float(np.max(np.linalg.norm(r, axis=1)))
        if worst < UNDISTORT_TOL_PX:
            break
        j = jac[:, 3:5].reshape(-1, 2, 2)  # d(u, v) / d(tx, ty) = d(u, v) / d(x, y) at z = 1
        xy = xy + np.linalg.solve(j, r[:, :, None])[:, :, 0]
    return xy, worst


def _opencv(scene) -> dict:
    b = scene.boards
    w, h = b.image_size
    views = range(len(b.poses))
    t0 = time.perf_counter()
    _, k, d, rvecs, tvecs = cv2.calibrateCamera(
        [b.points_w[b.view == v] for v in views],
        [b.pixels[b.view == v] for v in views],
        (w, h),
        nominal_camera(*b.intrinsics.pixel_size_mm, w, h, NOMINAL_F_MM),
        np.zeros(14),
        flags=OPENCV_FLAGS,
        criteria=OPENCV_CRITERIA,
    )
    t1 = time.perf_counter()
    xy, worst = undistort(scene.laser_pixels, k, d)
    m = np.column_stack([xy, np.ones(len(xy))])
    rot = np.array([cv2.Rodrigues(r)[0] for r in rvecs])
    n_b = rot[scene.laser_view, :, 2]  # each view's board plane n_b . X = n_b . t in the camera frame
    d_b = np.sum(n_b * np.array(tvecs)[scene.laser_view, :, 0], axis=1)
    x = m * (d_b / np.sum(n_b * m, axis=1))[:, None]
    centroid = x.mean(axis=0)
    _, sv, vt = np.linalg.svd(x - centroid, full_matrices=False)
    normal = vt[2] * np.sign(vt[2] @ centroid)
    dist = float(normal @ centroid)
    xy_p, worst_p = undistort(scene.profile_pixels, k, d)
    m_p = np.column_stack([xy_p, np.ones(len(xy_p))])
    profile = m_p * (dist / (m_p @ normal))[:, None]
    t2 = time.perf_counter()
    xy_0, _ = undistort(project(b.intrinsics, _CAMERA, scene.profile_mm), k, d)
    m_0 = np.column_stack([xy_0, np.ones(len(xy_0))])
    # the plane fit's own sigmas: the scatter about the plane, the camera and poses taken as exact
    scatter = sv[2] ** 2 / (len(x) - 3)
    in_plane = (x - centroid) @ vt[:2].T
    tilt_cov = scatter * np.linalg.inv(in_plane.T @ in_plane)  # the normal's turn towards vt[0], vt[1] (rad^2)
    lever = vt[:2] @ centroid
    sheet = Sheet(tuple(normal), dist)
    return {
        "sheet": sheet,
        "normal_sigma_deg": float(np.degrees(np.sqrt(np.trace(tilt_cov)))),
        "distance_sigma_mm": float(np.sqrt(scatter / len(x) + lever @ tilt_cov @ lever)),
        "profile": profile,
        "systematic": m_0 * (dist / (m_0 @ normal))[:, None],
        "undistort_px": max(worst, worst_p),
        "seconds": (t1 - t0, t2 - t1),
    }


# --- tiltcal ---------------------------------------------------------------------------------------------


def _tiltcal(scene) -> dict:
    b = scene.boards
    t0 = time.perf_counter()
    cal = calibrate(b.points_w, b.pixels, b.view, b.intrinsics.pixel_size_mm, b.image_size, model=MODEL)
    camera = CameraCovariance.from_calibration(cal)
    t_cal = time.perf_counter() - t0
    rows = len(scene.laser_view)
    laser = LaserPoints(scene.laser_pixels, scene.laser_view, np.zeros(rows), tuple(cal.view_ids), np.arange(rows))
    true_pix = project(b.intrinsics, _CAMERA, scene.profile_mm)
    out = {}
    for method in ("two-step", "joint"):
        t0 = time.perf_counter()
        fit = fit_sheet(cal.intrinsics, cal.poses, camera, laser, method)
        prof = measure_profile(fit.intrinsics, fit.names, fit.sheet, fit.covariance, fit.noise_px, scene.profile_pixels)
        t_fit = time.perf_counter() - t0
        calib = measure_profile(fit.intrinsics, fit.names, fit.sheet, fit.covariance, 0.0, true_pix)
        dq = fit.sheet.q - scene.sheet.q
        out[f"tiltcal {method}"] = {
            "sheet": fit.sheet,
            "normal_sigma_deg": fit.normal_sigma_deg,
            "distance_sigma_mm": fit.distance_sigma_mm,
            "chi2": float(dq @ np.linalg.solve(fit.q_covariance, dq)),
            "profile": prof.points_mm,
            "profile_sigma_um": _sigma_um(prof.sigma_mm),
            "systematic": calib.points_mm,
            "systematic_sigma_um": _sigma_um(calib.sigma_mm),
            "seconds": (t_cal, t_fit),
        }
    return out


def _bounds(scene) -> dict:
    """Cramer-Rao rows: the truth's corner bound and the noise-free laser pixels through ``laser.cramer_rao``."""
    b = scene.boards
    names = lens_model(MODEL).parameter_names
    crb = cramer_rao_bound(b.points_w, b.view, b.intrinsics, b.poses, NOISE_PX, model=MODEL)
    camera = CameraCovariance.from_parameter_covariance(names, crb)
    lines = [board_line(b.intrinsics, p, scene.sheet, b.image_size, EXTENT_MM, LASER_STEP_MM)[1] for p in b.poses]
    pix = np.vstack(lines)
    if len(pix) != len(scene.laser_pixels) or np.max(np.abs(pix - scene.laser_pixels)) > 10 * NOISE_PX:
        raise RuntimeError("board_line does not reproduce laser_scene's laser pixels: its board defaults changed")
    ids = tuple(str(v) for v in range(len(b.poses)))
    laser = LaserPoints(pix, scene.laser_view, np.zeros(len(pix)), ids, np.arange(len(pix)))
    true_pix = project(b.intrinsics, _CAMERA, scene.profile_mm)
    out = {}
    for method, cov in cramer_rao(b.intrinsics, b.poses, camera, laser, scene.sheet, NOISE_PX).items():
        normal_sigma, distance_sigma = _sheet_sigmas(scene.sheet, cov[-3:, -3:])
        total = measure_profile(b.intrinsics, names, scene.sheet, cov, NOISE_PX, true_pix)
        calib = measure_profile(b.intrinsics, names, scene.sheet, cov, 0.0, true_pix)
        out[f"CRB {method}"] = {
            "normal_sigma_deg": normal_sigma,
            "distance_sigma_mm": distance_sigma,
            "profile_sigma_um": _sigma_um(total.sigma_mm),
            "systematic_sigma_um": _sigma_um(calib.sigma_mm),
        }
    return out


def _noise_floor(scene) -> dict:
    b = scene.boards
    names = lens_model(MODEL).parameter_names
    exact = np.zeros((len(names) + 3, len(names) + 3))
    prof = measure_profile(b.intrinsics, names, scene.sheet, exact, NOISE_PX, scene.profile_pixels)
    return {"profile": prof.points_mm, "profile_sigma_um": _sigma_um(prof.sigma_mm)}


def one_seed(seed: int) -> dict:
    """Every method's figures on ``laser_scene(seed=seed)``: per method a dict of scalars (module docstring)."""
    scene = laser_scene(noise_px=NOISE_PX, seed=seed)
    found = {**_tiltcal(scene), "OpenCV": _opencv(scene), "noise floor": _noise_floor(scene)}
    out = _bounds(scene)
    for method, r in found.items():
        row = {k: v for k, v in r.items() if k not in ("sheet", "profile", "systematic")}
        row["profile_um"] = _rms_um(r["profile"], scene.profile_mm)
        if "sheet" in r:
            row["normal_deg"], row["distance_mm"] = _sheet_errors(r["sheet"], scene.sheet)
            row["systematic_um"] = _rms_um(r["systematic"], scene.profile_mm)
        out[method] = row
    return out


# --- the Monte Carlo ------------------------------------------------------------------------------------


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def run(seeds, workers: int | None = None, progress: bool | None = None) -> dict:
    """The Monte Carlo over ``seeds``: ``{"seeds", "failed": {seed: reason}, "rows": {method: figures}}``.

    A seed where any method raises is left out of every row (so that all rows share the seeds), and reported.
    Each row's figures (absent where they do not apply): ``normal_deg``, ``distance_mm`` (RMS errors),
    ``normal_ratio``, ``distance_ratio`` (RMS error / RMS sigma), ``chi2`` (mean), ``profile_um``,
    ``systematic_um`` (RMS), their ``*_vs_opencv`` ratios, ``profile_sigma_um``, ``systematic_sigma_um``
    (RMS sigma), ``calibration_s``, ``sheet_s`` (mean seconds), and OpenCV's ``undistort_px`` (worst).
    """
    seeds = list(seeds)
    results = run_tasks(one_seed, [(s,) for s in seeds], workers=workers, label="seeds", progress=progress)
    failed = {s: f"{type(r).__name__}: {r}" for s, r in zip(seeds, results) if isinstance(r, Exception)}
    good = [r for r in results if not isinstance(r, Exception)]
    rows = {}
    for method in METHODS + BOUNDS:
        per = [r[method] for r in good]
        row = {}
        for key in RMS_FIGURES:
            if per and key in per[0]:
                row[key] = _rms([p[key] for p in per])
        for err, sigma, ratio in (("normal_deg", "normal_sigma_deg", "normal_ratio"),
                                  ("distance_mm", "distance_sigma_mm", "distance_ratio")):
            if err in row and sigma in row:
                row[ratio] = row[err] / row[sigma]
        if per and "chi2" in per[0]:
            row["chi2"] = float(np.mean([p["chi2"] for p in per]))
        if per and "seconds" in per[0]:
            row["calibration_s"] = float(np.mean([p["seconds"][0] for p in per]))
            row["sheet_s"] = float(np.mean([p["seconds"][1] for p in per]))
        if per and "undistort_px" in per[0]:
            row["undistort_px"] = float(np.max([p["undistort_px"] for p in per]))
        rows[method] = row
    for key in ("profile_um", "systematic_um"):
        for row in rows.values():
            if key in row and good:
                row[f"{key}_vs_opencv"] = row[key] / rows["OpenCV"][key]
    return {"seeds": len(good), "failed": failed, "rows": rows}


def _cell(row: dict, key: str, fmt: str) -> str:
    return format(row[key], fmt) if key in row else "-"


def report(res: dict) -> str:
    """The markdown tables of :func:`run`'s result."""
    head = (
        "| method | normal err deg | sigma deg | err/sigma | mean chi2 (3) | distance err mm | sigma mm | err/sigma "
        "| profile um | / OpenCV | predicted um | systematic um | / OpenCV | predicted um |"
    )
    lines = [
        f"Laser sheet and profile, {res['seeds']} seeds of laser_scene (10 views, {NOISE_PX} px), RMS over the seeds",
        "",
        head,
        "|" + "---|" * (head.count("|") - 1),
    ]
    cols = (
        ("normal_deg", ".4f"), ("normal_sigma_deg", ".4f"), ("normal_ratio", ".2f"), ("chi2", ".2f"),
        ("distance_mm", ".4f"), ("distance_sigma_mm", ".4f"), ("distance_ratio", ".2f"),
        ("profile_um", ".1f"), ("profile_um_vs_opencv", ".2f"), ("profile_sigma_um", ".1f"),
        ("systematic_um", ".1f"), ("systematic_um_vs_opencv", ".2f"), ("systematic_sigma_um", ".1f"),
    )
    for method, row in res["rows"].items():
        lines.append(f"| {method} | " + " | ".join(_cell(row, k, f) for k, f in cols) + " |")
    lines += ["", "| method | calibration s/seed | sheet + profile s/seed |", "|---|---|---|"]
    for method, row in res["rows"].items():
        if "calibration_s" in row:
            lines.append(f"| {method} | {row['calibration_s']:.3f} | {row['sheet_s']:.3f} |")
    lines.append("")
    lines.append(f"OpenCV's undistortion: worst re-projection {res['rows']['OpenCV']['undistort_px']:.1e} px.")
    for seed, reason in res["failed"].items():
        lines.append(f"seed {seed} failed: {reason}")
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100, help="number of seeds (0, 1, ...; default 100)")
    parser.add_argument("--quick", action="store_true", help="5 seeds")
    parser.add_argument("--workers", type=int, default=None, help="dask worker processes (default: serial)")
    parser.add_argument("--output", type=Path, help="also write the markdown to this file")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    res = run(range(5 if args.quick else args.seeds), args.workers)
    text = report(res) + f"\n\nWall time {time.perf_counter() - t0:.1f} s.\n"
    print(text)
    if args.output:
        args.output.write_text(text)
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
