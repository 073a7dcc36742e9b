"""A laser profile sensor from its images: tiltcal's sheet, its sigmas, and a careful OpenCV user, against the truth.

``benchmarks/bench_laser.py`` on rendered images instead of simulated pixels. Each seed is one capture:
``simulate.laser_scene(seed=s)`` (the 12 mm camera, its sensor tilted 5 deg, ten checkerboard poses of an
11 x 8 board of 7 mm squares around the working point, a sphere cut by the sheet) rendered by
``simulate.render_laser_scene(scene, noise_gray=1.5, seed=s)``: per pose a board image and a laser-line image
(speckle 0.2, 1.5 grey of noise, 8 bits). Then, per seed, side by side:

* ``tiltcal two-step`` and ``tiltcal joint``: corners by ``detect.find_corners(..., "auto", refine="saddle")``
  (what ``tiltcal detect`` does), the laser lines by ``laser_line.detect_laser_line``, ``calibrate(model=
  "k2+tilt")``, ``CameraCovariance.from_calibration``, ``fit_sheet`` both ways;
* ``OpenCV``: corners by ``findChessboardCornersSB`` (``CALIB_CB_EXHAUSTIVE | CALIB_CB_ACCURACY``) as OpenCV
  returns them, no ``cornerSubPix``: on these images it makes the sector-based corners worse, not better
  (the ``corners`` table gives both), and OpenCV's documentation presents the sector-based detector as
  already sub-pixel. OpenCV has no laser-line detector: the OpenCV user gets tiltcal's detected laser
  pixels. The rest is ``bench_laser._opencv`` (imported, not copied): ``calibrateCamera`` with the tilted
  model and ``bench_laser.OPENCV_FLAGS``, the laser pixels undistorted exactly, each ray met with its
  board's plane, an SVD plane, its sigmas those of the plane fit's scatter (the camera taken as exact).

Figures over the seeds (RMS unless said): the sheet normal's angular error (deg) and distance error (mm),
the RMS reported one-sigma of each, their ratio (1: honest), for tiltcal the mean chi^2 of ``q = normal /
distance`` against ``fit.q_covariance`` (3 expected); the profile's systematic 3-D error (um): the true
test object's noise-free pixels (``project(true camera, identity, scene.profile_mm)``) measured through
each calibration, beside tiltcal's predicted calibration sigma (``measure_profile`` with ``noise_px=0``)
and as a ratio to OpenCV's; tiltcal's ``fit.noise_px`` and ``fit.line_correlation`` (mean). Detection:
each corner detector's RMS error against the true corners (px) and the detected laser centres' RMS
distance to the true line centre (px, ``LaserImage.truth_uv``). Seconds per capture: rendering, each
detector, each fit.

``python benchmarks/bench_laser_images.py [--seeds N | --quick] [--workers W] [--output FILE.md]``
(default 30 seeds on 2 worker processes, about 45 s of one idle core per seed, 35 s of it rendering).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_images import _aligned  # noqa: E402 (a detection in the truth's order, None when another board)
from bench_laser import _opencv, _sheet_errors  # noqa: E402
from tiltcal.images.detect import detect_corners, find_corners  # noqa: E402
from tiltcal.images.laser_line import detect_laser_line  # noqa: E402
from tiltcal.images.targets import Target  # noqa: E402
from tiltcal.laser.sheet import LaserPoints, fit_sheet, measure_profile  # noqa: E402
from tiltcal.model.camera import Pose, project  # noqa: E402
from tiltcal.model.covariance import CameraCovariance  # noqa: E402
from tiltcal.sim.simulate import laser_scene, render_laser_scene  # noqa: E402
from tiltcal.solve.pipeline import calibrate  # noqa: E402

MODEL = "k2+tilt"
NOISE_GRAY = 1.5
BOARD, SQUARE_MM = (11, 8), 7.0  # render_laser_scene's board
METHODS = ("tiltcal two-step", "tiltcal joint", "OpenCV")
DETECT_FIGURES = ("corner_rms_px", "laser_rms_px", "laser_view_bias_px", "laser_sigma_px", "laser_points")
_CAMERA = Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
_SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)


# --- detection -------------------------------------------------------------------------------------------


def _line_offset(uv: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Each point's signed distance (px) to the polyline ``truth`` (M, 2; about 1 px apart, in order), positive
    to the left of its direction."""
    from scipy.spatial import cKDTree

    if len(uv) == 0 or len(truth) < 2:
        return np.full(len(uv), np.nan)
    i = cKDTree(truth).query(uv)[1]
    best = np.full(len(uv), np.inf)
    for a in (i - 1, i):
        ok = (a >= 0) & (a + 1 < len(truth))
        a = np.clip(a, 0, len(truth) - 2)
        p, d = truth[a], truth[a + 1] - truth[a]
        t = np.clip(np.sum((uv - p) * d, axis=1) / np.sum(d * d, axis=1), 0.0, 1.0)
        r = uv - p - t[:, None] * d
        signed = (d[:, 0] * r[:, 1] - d[:, 1] * r[:, 0]) / np.linalg.norm(d, axis=1)
        best = np.where(ok & (np.abs(signed) < np.abs(best)), signed, best)
    return best


def detect(scene, images) -> dict:
    """Corners (tiltcal's, OpenCV's sector-based, that plus ``cornerSubPix``) and laser lines of every view.

    Views where either calibration detector misses the board are left out of both. Returns the arrays, the
    detection errors against the truth and the seconds of each detector.
    """
    b = scene.boards
    xy = Target("checkerboard", *BOARD, SQUARE_MM).points_mm()
    world = np.column_stack([xy, np.zeros(len(xy))])
    secs = {"tiltcal corners": 0.0, "sb corners": 0.0, "laser lines": 0.0}
    err = {"tiltcal": [], "sb": [], "sb + cornerSubPix": []}
    views, tc, sb, lpix, lview, ldist, lsigma = [], [], [], [], [], [], []
    for v, (board, line) in enumerate(images):
        truth = project(b.intrinsics, b.poses[v], world)
        t0 = time.perf_counter()
        c_t = _aligned(find_corners(board, BOARD, "auto", "saddle")[0], truth)
        t1 = time.perf_counter()
        c_s = _aligned(detect_corners(board, BOARD, "sb", refine="none"), truth)
        t2 = time.perf_counter()
        found = detect_laser_line(line.image)
        t3 = time.perf_counter()
        secs["tiltcal corners"] += t1 - t0
        secs["sb corners"] += t2 - t1
        secs["laser lines"] += t3 - t2
        if c_t is None or c_s is None or len(found) == 0:
            continue
        c_sp = cv2.cornerSubPix(board, c_s.astype(np.float32).reshape(-1, 1, 2), (5, 5), (-1, -1), _SUBPIX)
        for name, c in (("tiltcal", c_t), ("sb", c_s), ("sb + cornerSubPix", c_sp.reshape(-1, 2))):
            err[name].append(c - truth)
        k = len(views)
        views.append(v)
        tc.append(c_t)
        sb.append(c_s)
        lpix.append(found.uv)
        lview.append(np.full(len(found), k))
        ldist.append(_line_offset(found.uv, line.truth_uv))
        lsigma.append(found.sigma_px)
    n = len(xy)
    return {
        "views": views,
        "world": np.vstack([world] * len(views)),
        "corner_view": np.repeat(np.arange(len(views)), n),
        "tiltcal": np.vstack(tc),
        "sb": np.vstack(sb),
        "laser_pixels": np.vstack(lpix),
        "laser_view": np.concatenate(lview),
        "corner_rms_px": {k: float(np.sqrt(np.mean(np.sum(np.vstack(e) ** 2, axis=1)))) for k, e in err.items()},
        "laser_rms_px": float(np.sqrt(np.nanmean(np.concatenate(ldist) ** 2))),
        # each view's mean offset across the line: what no averaging along the line removes
        "laser_view_bias_px": float(np.sqrt(np.mean([np.nanmean(e) ** 2 for e in ldist]))),
        "laser_sigma_px": float(np.sqrt(np.mean(np.concatenate(lsigma) ** 2))),
        "laser_points": int(sum(len(p) for p in lpix)),
        "seconds": secs,
    }


def _subscene(scene, det: dict, corners: np.ndarray):
    """``scene`` with the detected views only, their detected corners and laser pixels (for ``bench_laser._opencv``)."""
    b = scene.boards
    boards = replace(b, points_w=det["world"], pixels=corners, view=det["corner_view"],
                     poses=tuple(b.poses[v] for v in det["views"]))
    return replace(scene, boards=boards, laser_pixels=det["laser_pixels"], laser_view=det["laser_view"])


# --- the methods ----------------------------------------------------------------------------------------


def _tiltcal(scene, det: dict) -> dict:
    b = scene.boards
    t0 = time.perf_counter()
    cal = calibrate(det["world"], det["tiltcal"], det["corner_view"], b.intrinsics.pixel_size_mm, b.image_size,
                    model=MODEL)
    camera = CameraCovariance.from_calibration(cal)
    t_cal = time.perf_counter() - t0
    rows = len(det["laser_view"])
    laser = LaserPoints(det["laser_pixels"], det["laser_view"], np.zeros(rows), tuple(cal.view_ids), np.arange(rows))
    true_pix = project(b.intrinsics, _CAMERA, scene.profile_mm)
    out = {}
    for method in ("two-step", "joint"):
        t0 = time.perf_counter()
        fit = fit_sheet(cal.intrinsics, cal.poses, camera, laser, method)
        t_fit = time.perf_counter() - t0
        calib = measure_profile(fit.intrinsics, fit.names, fit.sheet, fit.covariance, 0.0, true_pix)
        dq = fit.sheet.q - scene.sheet.q
        out[f"tiltcal {method}"] = {
            "sheet": fit.sheet,
            "normal_sigma_deg": fit.normal_sigma_deg,
            "distance_sigma_mm": fit.distance_sigma_mm,
            "chi2": float(dq @ np.linalg.solve(fit.q_covariance, dq)),
            "systematic": calib.points_mm,
            "systematic_sigma_um": float(1e3 * np.sqrt(np.mean(calib.sigma_mm**2))),
            "noise_px": fit.noise_px,
            "line_correlation": fit.line_correlation,
            "corner_rms_px": cal.rms_px,
            "seconds": (t_cal, t_fit),
        }
    return out


def one_seed(seed: int, views: int = 10) -> dict:
    """One capture's figures: ``{"rows": {method: scalars}, "detect": ..., "seconds": ...}``."""
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    scene = laser_scene(n_views=views, seed=seed)
    images = render_laser_scene(scene, noise_gray=NOISE_GRAY, seed=seed)
    t_render = time.perf_counter() - t0
    det = detect(scene, images)
    found = _tiltcal(scene, det)
    cv = _opencv(_subscene(scene, det, det["sb"]))
    found["OpenCV"] = {k: cv[k] for k in ("sheet", "normal_sigma_deg", "distance_sigma_mm", "systematic", "seconds")}
    rows = {}
    for method, r in found.items():
        row = {k: v for k, v in r.items() if k not in ("sheet", "systematic")}
        row["normal_deg"], row["distance_mm"] = _sheet_errors(r["sheet"], scene.sheet)
        row["systematic_um"] = float(1e3 * np.sqrt(np.mean(np.sum((r["systematic"] - scene.profile_mm) ** 2, axis=1))))
        rows[method] = row
    info = {k: det[k] for k in DETECT_FIGURES}
    info["views"] = len(det["views"])
    return {"rows": rows, "detect": info, "seconds": {"render": t_render, **det["seconds"]}}


def _task(args):
    seed, views = args
    try:
        return seed, one_seed(seed, views)
    except Exception as exc:  # noqa: BLE001 - a refusal or crash is a result: reported by seed
        return seed, exc


# --- the Monte Carlo ------------------------------------------------------------------------------------


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def run(seeds, workers: int = 1, views: int = 10) -> dict:
    """The seeds' figures: ``{"seeds", "failed": {seed: reason}, "rows": {method: figures}, "detect", "seconds",
    "per_seed"}`` (module docstring); a seed where anything raised is left out of every row and reported."""
    tasks = [(int(s), views) for s in seeds]
    if workers > 1:
        with Pool(workers) as pool:
            results = dict(pool.imap_unordered(_task, tasks))
    else:
        results = dict(map(_task, tasks))
    return aggregate(results)


def aggregate(results: dict) -> dict:
    """:func:`run`'s result from ``{seed: one_seed(seed) or the exception it raised}``."""
    failed = {s: f"{type(r).__name__}: {r}" for s, r in sorted(results.items()) if isinstance(r, Exception)}
    good = {s: r for s, r in sorted(results.items()) if not isinstance(r, Exception)}
    per = list(good.values())
    rows = {}
    for method in METHODS:
        rs = [p["rows"][method] for p in per]
        row = {}
        if rs:
            for key in ("normal_deg", "distance_mm", "normal_sigma_deg", "distance_sigma_mm", "systematic_um",
                        "systematic_sigma_um"):
                if key in rs[0]:
                    row[key] = _rms([r[key] for r in rs])
            row["normal_ratio"] = row["normal_deg"] / row["normal_sigma_deg"]
            row["distance_ratio"] = row["distance_mm"] / row["distance_sigma_mm"]
            d = np.array([r["distance_mm"] for r in rs])  # signed: a bias of the distance shows in its mean
            row["distance_mean_mm"] = float(d.mean())
            row["distance_mean_se_mm"] = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
            for key in ("chi2", "noise_px", "line_correlation"):
                if key in rs[0]:
                    row[key] = float(np.mean([r[key] for r in rs]))
            row["calibration_s"] = float(np.mean([r["seconds"][0] for r in rs]))
            row["sheet_s"] = float(np.mean([r["seconds"][1] for r in rs]))
        rows[method] = row
    if per:
        for row in rows.values():
            row["systematic_vs_opencv"] = row["systematic_um"] / rows["OpenCV"]["systematic_um"]
    detect_rows = {}
    if per:
        for name in per[0]["detect"]["corner_rms_px"]:
            detect_rows[f"corners {name}"] = _rms([p["detect"]["corner_rms_px"][name] for p in per])
        for key in ("laser_rms_px", "laser_view_bias_px", "laser_sigma_px"):
            detect_rows[key] = _rms([p["detect"][key] for p in per])
        # what the laser pixels' noise and correlation along the line (the joint fit's) leave in a view's mean
        joint = [(p["rows"]["tiltcal joint"], p["detect"]) for p in per]
        detect_rows["laser_view_bias_expected_px"] = _rms(
            [r["noise_px"] * np.sqrt(r["line_correlation"] * d["views"] / d["laser_points"]) for r, d in joint])
        detect_rows["laser_points"] = float(np.mean([p["detect"]["laser_points"] for p in per]))
        detect_rows["views"] = float(np.mean([p["detect"]["views"] for p in per]))
    seconds = {k: float(np.mean([p["seconds"][k] for p in per])) for k in (per[0]["seconds"] if per else ())}
    return {"seeds": len(per), "failed": failed, "rows": rows, "detect": detect_rows, "seconds": seconds,
            "per_seed": good}


def _cell(row: dict, key: str, fmt: str) -> str:
    return format(row[key], fmt) if key in row else "-"


def report(res: dict) -> str:
    """The markdown tables of :func:`run`'s result."""
    head = ("| method | normal err deg | sigma deg | err/sigma | distance err mm | sigma mm | err/sigma "
            "| mean chi2 (3) | systematic um | / OpenCV | predicted um | noise px | line corr |")
    lines = [
        f"Laser sheet and profile from rendered images: {res['seeds']} captures of laser_scene + render_laser_scene "
        f"(10 views, {NOISE_GRAY} grey, speckle), RMS over the captures",
        "",
        head,
        "|" + "---|" * (head.count("|") - 1),
    ]
    cols = (("normal_deg", ".4f"), ("normal_sigma_deg", ".4f"), ("normal_ratio", ".2f"), ("distance_mm", ".4f"),
            ("distance_sigma_mm", ".4f"), ("distance_ratio", ".2f"), ("chi2", ".2f"), ("systematic_um", ".1f"),
            ("systematic_vs_opencv", ".2f"), ("systematic_sigma_um", ".1f"), ("noise_px", ".4f"),
            ("line_correlation", ".2f"))
    for method, row in res["rows"].items():
        lines.append(f"| {method} | " + " | ".join(_cell(row, k, f) for k, f in cols) + " |")
    d = res["detect"]
    if d:
        lines += [
            "",
            "| detection (RMS over the captures) | px |",
            "|---|---|",
            *(f"| {k} error | {v:.4f} |" for k, v in d.items() if k.startswith("corners ")),
            f"| laser centres' distance to the true line | {d['laser_rms_px']:.4f} |",
            f"| laser centres' mean offset per view | {d['laser_view_bias_px']:.4f} |",
            f"| ... expected from tiltcal's noise_px and line_correlation | {d['laser_view_bias_expected_px']:.4f} |",
            f"| laser detector's own sigma_px (image noise only) | {d['laser_sigma_px']:.4f} |",
            "",
            f"{d['laser_points']:.0f} laser pixels and {d['views']:.1f} views per capture (mean).",
        ]
    s = res["seconds"]
    if s:
        lines += ["", "| seconds per capture (mean) | s |", "|---|---|"]
        lines += [f"| {k} | {v:.2f} |" for k, v in s.items()]
        for method, row in res["rows"].items():
            if "calibration_s" in row:
                lines.append(f"| {method}: calibration, sheet | {row['calibration_s']:.3f}, {row['sheet_s']:.3f} |")
    lines += ["", "Mean signed distance error (a bias), mm: " + "; ".join(
        f"{m} {row['distance_mean_mm']:+.4f} +- {row['distance_mean_se_mm']:.4f}"
        for m, row in res["rows"].items() if "distance_mean_mm" in row) + "."]
    for seed, reason in res["failed"].items():
        lines.append(f"seed {seed} failed: {reason}")
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=30, help="number of captures (seeds 0, 1, ...; default 30)")
    parser.add_argument("--quick", action="store_true", help="2 seeds")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--output", type=Path, help="also write the markdown to this file")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    res = run(range(2 if args.quick else args.seeds), args.workers)
    text = report(res) + f"\n\nWall time {time.perf_counter() - t0:.1f} s on {args.workers} worker(s).\n"
    print(text)
    if args.output:
        args.output.write_text(text)
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
