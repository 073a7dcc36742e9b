"""Lens models: ``model="auto"`` against OpenCV told the truth, and against OpenCV's families on real data.

1. **Synthetic lenses** (0.01 mm pixels, 640x480, 8.4 mm, the paper camera's ``k1, k2``): ``plain``
   (no tilt, no decentering), ``tilt`` (the paper camera's 4 deg), ``decentering`` (OpenCV
   ``p1 = 3e-3, p2 = -3e-3``, no tilt), ``both`` (the tilt and that decentering) and ``k3`` (OpenCV
   ``k3 = 0.5``, no tilt: about 2 px at the image corners), each on a planar capture (15 views of a
   9x6 board) and on a 2.5-D one (8 views of the 21x21x4 target), 0.1 px noise, seeded. tiltcal
   calibrates with its defaults (``model="auto"``); OpenCV's ``calibrateCamera`` is told the true
   family (:func:`opencv_flags`: tilted model, tangential terms and ``k3`` exactly when the truth has
   them; aspect ratio fixed; nominal guess as ``opencv_calibrate.py``). Each estimate is compared with
   the truth by the projection difference (:mod:`tiltcal.report.projection_diff`, from the truth to the
   estimate) over the grid the data cover (``covered_pixels``, 16 px), with and without the best
   rotation between the lens frames. Reported: the fraction of each tilt verdict, the models chosen,
   the median and min-max over seeds, and the median over seeds of the paired ratio tiltcal / OpenCV.
2. **Real data**: Zhang's points and OpenCV's left sample images (the corners from ``tiltcal detect``),
   leave-one-view-out: calibrate without a view, refit only its pose (the intrinsics fixed), measure
   its residual. For tiltcal auto (each fold chooses its own model) and OpenCV's families
   (:data:`FAMILIES`, each also with ``CALIB_TILTED_MODEL``, aspect ratio fixed, no guess: the views are
   planar). The held-out RMS is over every held-out point. tiltcal's held-out pose: ``cv2.solvePnP``
   with the exported camera, then ``tiltcal.solve.refine.refine`` of the pose alone; OpenCV's:
   ``solvePnP`` + ``solvePnPRefineLM``, the RMS from ``projectPoints``.
3. **The linearised criterion**: on the same real data, every candidate of tiltcal's model selection
   (its ``held_out_sse``, :func:`tiltcal.solve.model_selection.held_out_errors`) against the exact refit it
   approximates: the candidate's own fit without the view, from its optimum, then the view's pose.

``main`` returns the results, ``report`` the markdown tables, ``plot`` the figure
(``docs/figures/models.png``). ``workers`` processes share the synthetic trials and the folds.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from opencv_calibrate import nominal_camera  # noqa: E402
from tiltcal.base.errors import CalibrationError  # noqa: E402
from tiltcal.model.camera import Intrinsics, Pose, from_opencv, to_opencv  # noqa: E402
from tiltcal.report.projection_diff import covered_pixels, projection_diff  # noqa: E402
from tiltcal.sim.simulate import multiview_dataset, paper_camera, planar_dataset  # noqa: E402
from tiltcal.solve.model_selection import Candidate, radial_models, select_radial  # noqa: E402
from tiltcal.solve.pipeline import calibrate  # noqa: E402
from tiltcal.solve.refine import refine  # noqa: E402

HERE = Path(__file__).parent
LEFT_IMAGES = HERE.parent / "tests" / "data" / "opencv_left" / "images"
SIZE = (640, 480)
NOISE_PX = 0.1
STEP_PX = 16.0
SEED0 = 70_000
CASES = ("plain", "tilt", "decentering", "both", "k3")
GEOMETRIES = ("planar", "2.5-D")
N_VIEWS = {"planar": 15, "2.5-D": 8}
EXPECTED = {"plain": "neither", "tilt": "tilt", "decentering": "decentering", "both": "both", "k3": "neither"}
VERDICT_COLUMNS = ("tilt", "decentering", "both", "neither", "indistinguishable", "refused")
P_OPENCV = (3e-3, -3e-3)  # OpenCV's p1, p2 (dimensionless)
K3_OPENCV = 0.5
NOMINAL_F_MM = 8.0  # the guess OpenCV starts from (opencv_calibrate.py)
REAL_SETS = ("zhang", "opencv-left")

_COMMON = cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_FIX_S1_S2_S3_S4
_NO_RATIONAL = cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5 | cv2.CALIB_FIX_K6
# OpenCV's families on real data: name -> flags (each also run with CALIB_TILTED_MODEL, "+tilt")
BASE_FAMILIES = {
    "k1k2": cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST | _NO_RATIONAL,
    "k1k2k3": cv2.CALIB_ZERO_TANGENT_DIST | _NO_RATIONAL,
    "k1k2+p1p2": cv2.CALIB_FIX_K3 | _NO_RATIONAL,
    "k1k2k3+p1p2": _NO_RATIONAL,
    "rational+p1p2": cv2.CALIB_RATIONAL_MODEL,
}
FAMILIES = {
    **{k: v | _COMMON for k, v in BASE_FAMILIES.items()},
    **{f"{k}+tilt": v | _COMMON | cv2.CALIB_TILTED_MODEL for k, v in BASE_FAMILIES.items()},
}
PNP_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-12)


# --- 1. synthetic lenses --------------------------------------------------------------------------


def lens(case: str) -> Intrinsics:
    """The true camera of a case (module docstring): the paper camera's, tilt and terms as named."""
    base = paper_camera()
    lam = base.focal_length_mm
    tilt = case in ("tilt", "both")
    decentering = case in ("decentering", "both")
    return replace(
        base,
        sigma=base.sigma if tilt else 0.0,
        p1=P_OPENCV[0] / lam if decentering else 0.0,
        p2=P_OPENCV[1] / lam if decentering else 0.0,
        k3=K3_OPENCV / lam**6 if case == "k3" else 0.0,
    )


def opencv_flags(truth: Intrinsics) -> int:
    """``calibrateCamera``'s flags for the true family of ``truth`` (and a nominal guess)."""
    flags = _COMMON | _NO_RATIONAL | cv2.CALIB_USE_INTRINSIC_GUESS
    if truth.rho or truth.sigma:
        flags |= cv2.CALIB_TILTED_MODEL
    if not truth.tangential:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    if not truth.k3:
        flags |= cv2.CALIB_FIX_K3
    return flags


def dataset(geometry: str, truth: Intrinsics, seed: int):
    if geometry == "planar":
        return planar_dataset(truth, N_VIEWS["planar"], NOISE_PX, seed)
    return multiview_dataset(truth, N_VIEWS["2.5-D"], NOISE_PX, seed)


def _split(points_w, pixels, view, views):
    obj = [points_w[view == v].astype(np.float32) for v in views]
    img = [pixels[view == v].astype(np.float32) for v in views]
    return obj, img


def synthetic_trial(case: str, geometry: str, seed: int) -> dict:
    """One seeded dataset of one case: tiltcal auto and OpenCV told the truth, against the truth."""
    truth = lens(case)
    d = dataset(geometry, truth, seed)
    grid = covered_pixels(d.pixels, d.image_size, STEP_PX)
    out = {"case": case, "geometry": geometry, "seed": seed, "points": len(d.pixels), "grid": len(grid)}
    t0 = time.perf_counter()
    try:
        cal = calibrate(d.points_w, d.pixels, d.view, truth.pixel_size_mm, d.image_size)
        out.update(
            verdict=cal.tilt_evidence.verdict,
            model=cal.model.name,
            tiltcal_rot=projection_diff(truth, cal.intrinsics, grid, True).rms_px,
            tiltcal_norot=projection_diff(truth, cal.intrinsics, grid, False).rms_px,
        )
    except CalibrationError as exc:
        out.update(verdict="refused", model="refused", tiltcal_rot=np.nan, tiltcal_norot=np.nan, error=str(exc))
    out["tiltcal_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    obj, img = _split(d.points_w, d.pixels, d.view, np.unique(d.view))
    k0 = nominal_camera(*truth.pixel_size_mm, *d.image_size, NOMINAL_F_MM)
    try:
        _, k, dist, *_ = cv2.calibrateCamera(obj, img, d.image_size, k0, np.zeros(14), flags=opencv_flags(truth))
        est = from_opencv(k, dist, truth.pixel_size_mm)
        out.update(
            opencv_rot=projection_diff(truth, est, grid, True).rms_px,
            opencv_norot=projection_diff(truth, est, grid, False).rms_px,
        )
    except (cv2.error, ValueError) as exc:
        out.update(opencv_rot=np.nan, opencv_norot=np.nan, opencv_error=str(exc))
    out["opencv_s"] = time.perf_counter() - t0
    return out


def k3_corner_px() -> float:
    """The ``k3`` case's ``k3`` term at the image corner, px (how much it matters there)."""
    t = lens("k3")
    k, d = to_opencv(t)
    r = np.hypot(319.5, 239.5) / k[0, 0]  # normalised radius of the corner, ignoring k1, k2
    return float(k[0, 0] * r * d[4] * r**6)


# --- 2. real data: leave one view out ---------------------------------------------------------------


def real_points(name: str, workdir: str):
    """``(PointSet, pixel_size_mm)`` of a real set; the left images' corners from ``tiltcal detect``."""
    from tiltcal.formats.points_csv import read_points_csv

    if name == "zhang":
        from tiltcal.formats.datasets import load_zhang_msr

        return load_zhang_msr(), (1.0, 1.0)
    from tiltcal.cli.main import main as cli

    images = sorted(str(p) for p in LEFT_IMAGES.glob("*.jpg"))
    out = Path(workdir) / "left.csv"
    if cli(["detect", *images, "--board", "9x6", "--square-mm", "30", "-o", str(out)]) != 0:
        raise RuntimeError("tiltcal detect failed on OpenCV's left images")
    return read_points_csv(out), (1.0, 1.0)


def _without(pw, pix, view, v):
    keep = view != v
    rest = view[keep]
    return pw[keep], pix[keep], np.where(rest > v, rest - 1, rest)


def pose_refit_sse(intr: Intrinsics, model, pw, pix, start: Pose | None = None) -> float:
    """Held-out sum of squares (px^2) of one view: its pose alone fitted to ``intr`` (exact LM)."""
    if start is None:
        k, d = to_opencv(intr)
        _, rvec, tvec = cv2.solvePnP(pw.astype(np.float64), pix.astype(np.float64), k, d)
        start = Pose.from_arrays(rvec.ravel(), tvec.ravel())
    n_free = len(model.parameter_names)
    ref = refine(pw, pix, np.zeros(len(pw), int), intr, [start], free_intrinsics=np.zeros(n_free, bool), model=model)
    return float(np.sum(ref.residuals_px**2))


def fold_tiltcal(pw, pix, view, v, pixel_size_mm, image_size) -> dict:
    """tiltcal auto without view ``v``, then ``v``'s held-out sum of squares."""
    p, q, w = _without(pw, pix, view, v)
    sel = view == v
    try:
        cal = calibrate(p, q, w, pixel_size_mm, image_size)
    except CalibrationError:
        return {"sse": np.nan, "n": int(sel.sum()), "model": "refused", "verdict": "refused"}
    return {
        "sse": pose_refit_sse(cal.intrinsics, cal.model, pw[sel], pix[sel]),
        "n": int(sel.sum()),
        "model": cal.model.name,
        "verdict": cal.tilt_evidence.verdict,
    }


def _opencv_camera(obj, img, image_size, flags):
    k0 = nominal_camera(1.0, 1.0, *image_size, 1.0)  # only the ratio fx / fy = 1 is used (no guess)
    rms, k, d, *_ = cv2.calibrateCamera(obj, img, image_size, k0, np.zeros(14), flags=flags)
    return rms, k, d.ravel()


def fold_opencv(pw, pix, view, v, image_size, family: str) -> dict:
    """OpenCV's ``family`` without view ``v``, then ``v``'s held-out sum of squares (solvePnP + LM)."""
    views = np.unique(view)
    obj, img = _split(pw, pix, view, [u for u in views if u != v])
    try:
        _, k, d = _opencv_camera(obj, img, image_size, FAMILIES[family])
        o = pw[view == v].astype(np.float64)
        i = pix[view == v].astype(np.float64)
        _, rvec, tvec = cv2.solvePnP(o, i, k, d)
        rvec, tvec = cv2.solvePnPRefineLM(o, i, k, d, rvec, tvec, PNP_CRITERIA)
        proj = cv2.projectPoints(o, rvec, tvec, k, d)[0].reshape(-1, 2)
        sse = float(np.sum((proj - i) ** 2))
    except cv2.error:
        sse = np.nan
    return {"sse": sse, "n": int(np.sum(view == v))}


def fit_opencv_all(pw, pix, view, image_size, family: str) -> float:
    obj, img = _split(pw, pix, view, np.unique(view))
    return float(_opencv_camera(obj, img, image_size, FAMILIES[family])[0])


def exact_held_out(candidate: Candidate, pw, pix, view) -> np.ndarray:
    """The refit the linearised ``held_out_sse`` approximates: without each view from the candidate's
    optimum, then that view's pose alone from its fitted pose; (V,) px^2."""
    ref = candidate.refinement
    out = []
    for v in range(len(ref.poses)):
        p, q, w = _without(pw, pix, view, v)
        poses = [pose for u, pose in enumerate(ref.poses) if u != v]
        fit = refine(p, q, w, ref.intrinsics, poses, free_intrinsics=ref.free[: len(candidate.model.parameter_names)],
                     model=candidate.model)
        sel = view == v
        out.append(pose_refit_sse(fit.intrinsics, candidate.model, pw[sel], pix[sel], start=ref.poses[v]))
    return np.array(out)


def real_full(name: str, pts, pixel_size_mm) -> dict:
    """The full-data auto calibration of a real set and the linearised-against-exact check (part 3)."""
    pw, pix, view = pts.points_w, pts.pixels, pts.view
    cal = calibrate(pw, pix, view, pixel_size_mm, SIZE, view_ids=pts.view_ids)
    used = np.ones(len(pw), bool) if cal.inliers is None else cal.inliers
    rows = []
    radial_lin, radial_exact = [], []
    radial_step = set(radial_models(True))
    for c in cal.model_selection.candidates:
        if len(c.refinement.residuals_px) != int(used.sum()):
            continue  # fitted on another set of points (the outlier screen's): not comparable here
        exact = exact_held_out(c, pw[used], pix[used], view[used])
        rows.append({
            "model": c.model.name,
            "chosen": c.model == cal.model,
            "linearised": c.cv_rms_px,
            "exact": float(np.sqrt(np.sum(exact) / c.n_points)),
            "per_view_ratio": np.sqrt(c.held_out_sse / exact),
        })
        if c.model in radial_step:  # the candidates of the radial step
            radial_lin.append(c)
            radial_exact.append(Candidate(c.model, c.refinement, exact, c.n_points))
    radial_choice = {
        "linearised": select_radial(radial_lin)[0].model.name if radial_lin else None,
        "exact": select_radial(radial_exact)[0].model.name if radial_exact else None,
        "tiltcal": cal.model_selection.radial.name,
    }
    return {
        "name": name,
        "views": len(pts.view_ids),
        "points": len(pw),
        "outliers": int((~used).sum()),
        "model": cal.model.name,
        "verdict": cal.tilt_evidence.verdict,
        "sentence": cal.tilt_evidence.sentence,
        "rms_px": cal.rms_px,
        "check": rows,
        "radial_choice": radial_choice,
    }


# --- running ------------------------------------------------------------------------------------------


def _init_worker():
    cv2.setNumThreads(1)


def _call(task):
    fn, args = task
    return fn(*args)


def _run(tasks, workers: int):
    if workers <= 1:
        cv2.setNumThreads(1)
        return [_call(t) for t in tasks]
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker) as pool:
        return list(pool.map(_call, tasks, chunksize=1))


def main(
    seeds: int = 10,
    cases=CASES,
    geometries=GEOMETRIES,
    real_sets=REAL_SETS,
    families=tuple(FAMILIES),
    workers: int = 2,
) -> dict:
    t_start = time.perf_counter()
    tasks = [(synthetic_trial, (c, g, SEED0 + s)) for g in geometries for c in cases for s in range(seeds)]
    with tempfile.TemporaryDirectory() as tmp:
        sets = {name: real_points(name, tmp) for name in real_sets}
    folds = []
    for name, (pts, px) in sets.items():
        args = (pts.points_w, pts.pixels, pts.view)
        for v in range(len(pts.view_ids)):
            folds.append(((name, "auto", v), (fold_tiltcal, (*args, v, px, SIZE))))
            folds += [((name, f, v), (fold_opencv, (*args, v, SIZE, f))) for f in families]
    done = _run(tasks + [t for _, t in folds] + [(real_full, (n, p, px)) for n, (p, px) in sets.items()], workers)
    synthetic = done[: len(tasks)]
    fold_results = done[len(tasks): len(tasks) + len(folds)]
    full = done[len(tasks) + len(folds):]
    real = {}
    for (name, family, _), r in zip((k for k, _ in folds), fold_results):
        real.setdefault(name, {}).setdefault(family, []).append(r)
    real_rows = []
    for (name, (pts, _)), f in zip(sets.items(), full):
        per = real[name]
        held = {fam: float(np.sqrt(np.sum([r["sse"] for r in rs]) / np.sum([r["n"] for r in rs])))
                for fam, rs in per.items()}
        in_sample = {fam: fit_opencv_all(pts.points_w, pts.pixels, pts.view, SIZE, fam) for fam in families}
        in_sample["auto"] = f["rms_px"]
        f.update(
            held_out=held,
            in_sample=in_sample,
            fold_models=[r["model"] for r in per["auto"]],
            fold_verdicts=[r["verdict"] for r in per["auto"]],
        )
        real_rows.append(f)
    return {
        "synthetic": synthetic,
        "real": real_rows,
        "seeds": seeds,
        "workers": workers,
        "k3_corner_px": k3_corner_px(),
        "elapsed_s": time.perf_counter() - t_start,
    }


# --- report -------------------------------------------------------------------------------------------


def _groups(results):
    out = {}
    for r in results["synthetic"]:
        out.setdefault((r["case"], r["geometry"]), []).append(r)
    return out


def _spread(x) -> str:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return "-"
    return f"{np.median(x):.3f} ({np.min(x):.3f}-{np.max(x):.3f})"


def _ratio(a, b) -> str:
    r = np.asarray(a, float) / np.asarray(b, float)
    r = r[np.isfinite(r)]
    return f"{np.median(r):.2f} ({np.min(r):.2f}-{np.max(r):.2f})" if r.size else "-"


def _models(rows) -> str:
    names, counts = np.unique([r["model"] for r in rows], return_counts=True)
    order = np.argsort(-counts, kind="stable")
    return ", ".join(f"{names[i]} {counts[i]}" for i in order)


def report(results) -> str:
    groups = _groups(results)
    n_seeds = results["seeds"]
    lines = [
        f"Synthetic lenses (8.4 mm, 0.01 mm pixels, 640x480, 0.1 px noise; planar: {N_VIEWS['planar']} views of a "
        f"9x6 board, 2.5-D: {N_VIEWS['2.5-D']} views of the 21x21x4 target), {n_seeds} seeds a case. Decentering: "
        f"OpenCV p1, p2 = {P_OPENCV[0]:g}, {P_OPENCV[1]:g}; k3: OpenCV k3 = {K3_OPENCV:g} "
        f"({results['k3_corner_px']:.1f} px at the image corner). Tilt verdict of `model=\"auto\"` (fraction of "
        "seeds) and the models it chose:",
        "",
        "| lens | target | expected | " + " | ".join(VERDICT_COLUMNS) + " | models chosen (seeds) |",
        "|---|---|---|" + "---|" * len(VERDICT_COLUMNS) + "---|",
    ]
    for (case, geo), rows in groups.items():
        verdicts = [r["verdict"] for r in rows]
        frac = [f"{verdicts.count(v) / len(rows):.1f}" if verdicts.count(v) else "0" for v in VERDICT_COLUMNS]
        lines.append(f"| {case} | {geo} | {EXPECTED[case]} | " + " | ".join(frac) + f" | {_models(rows)} |")
    lines += [
        "",
        "Projection error against the truth over the covered region (RMS px over a 16 px grid; median (min-max) over "
        "seeds). tiltcal: `model=\"auto\"`; OpenCV: `calibrateCamera` told the true family. Ratio: the median "
        "(min-max) over seeds of tiltcal / OpenCV on the same data (below 1: tiltcal closer to the truth).",
        "",
        "| lens | target | tiltcal, rotation fitted | OpenCV, rotation fitted | ratio | tiltcal, no rotation | "
        "OpenCV, no rotation | ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (case, geo), rows in groups.items():
        col = lambda k, rows=rows: [r[k] for r in rows]  # noqa: E731
        lines.append(
            f"| {case} | {geo} | {_spread(col('tiltcal_rot'))} | {_spread(col('opencv_rot'))} | "
            f"{_ratio(col('tiltcal_rot'), col('opencv_rot'))} | {_spread(col('tiltcal_norot'))} | "
            f"{_spread(col('opencv_norot'))} | {_ratio(col('tiltcal_norot'), col('opencv_norot'))} |"
        )
    t_ours = [r["tiltcal_s"] for r in results["synthetic"]]
    t_cv = [r["opencv_s"] for r in results["synthetic"]]
    if t_ours:
        lines += ["", f"Time per synthetic calibration (median): tiltcal auto {np.median(t_ours):.2f} s, "
                  f"OpenCV told the family {np.median(t_cv):.2f} s."]
    if results["real"]:
        lines += _report_real(results["real"])
    lines += ["", f"Whole benchmark: {results['elapsed_s']:.0f} s on {results['workers']} worker process(es)."]
    return "\n".join(lines)


def _report_real(real) -> list[str]:
    families = [f for f in real[0]["held_out"] if f != "auto"]
    lines = [
        "",
        "Real data, leave one view out: calibrate without a view, refit only its pose, its residual; the held-out "
        "RMS (px) over every held-out point, and the RMS of the fit to all views (in-sample). OpenCV: "
        "`calibrateCamera` with the aspect ratio fixed, each family also with `CALIB_TILTED_MODEL`.",
        "",
        "| model | " + " | ".join(f"{r['name']} held-out | {r['name']} in-sample" for r in real) + " |",
        "|---|" + "---|---|" * len(real),
    ]
    for fam in ["auto", *families]:
        label = "tiltcal auto" if fam == "auto" else f"OpenCV {fam}"
        cells = [f"{r['held_out'][fam]:.4f} | {r['in_sample'][fam]:.4f}" for r in real]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("")
    for r in real:
        best = min(families, key=lambda f: r["held_out"][f] if np.isfinite(r["held_out"][f]) else np.inf)
        names, counts = np.unique(r["fold_models"], return_counts=True)
        lines.append(
            f"- {r['name']} ({r['views']} views, {r['points']} points, {r['outliers']} outliers rejected): best "
            f"OpenCV family {best} ({r['held_out'][best]:.4f} px); tiltcal auto {r['held_out']['auto']:.4f} px, "
            f"ratio auto / best {r['held_out']['auto'] / r['held_out'][best]:.3f}. On all views auto chose "
            f"{r['model']}, verdict {r['verdict']} ({r['sentence']}). In the folds it chose "
            + ", ".join(f"{n} {c}x" for n, c in zip(names, counts)) + "."
        )
    lines += [
        "",
        "The linearised held-out error of model selection (`held_out_sse`) against the exact refit it approximates "
        "(the candidate without the view, from its optimum, then the view's pose), per candidate: held-out RMS px, "
        "and the ratio linearised / exact (of the RMS; per view: min-max).",
        "",
        "| set | candidate | linearised | exact | ratio | per view |",
        "|---|---|---|---|---|---|",
    ]
    for r in real:
        for c in r["check"]:
            pv = c["per_view_ratio"]
            mark = " (chosen)" if c["chosen"] else ""
            lines.append(
                f"| {r['name']} | {c['model']}{mark} | {c['linearised']:.4f} | {c['exact']:.4f} | "
                f"{c['linearised'] / c['exact']:.4f} | {np.min(pv):.3f}-{np.max(pv):.3f} |"
            )
    lines.append("")
    for r in real:
        rc = r["radial_choice"]
        if rc["linearised"] is None:  # the candidates saw the outlier screen's points, the final fit fewer
            lines.append(f"- {r['name']}: not compared: the final fit rejected points the candidates were fitted "
                         f"on (tiltcal's radial choice: {rc['tiltcal']}).")
            continue
        lines.append(f"- {r['name']}: the radial step chooses {rc['linearised']} with the linearised errors, "
                     f"{rc['exact']} with the exact ones (tiltcal's choice: {rc['tiltcal']}).")
    return lines


def plot(results, path) -> None:
    from tiltcal.report.figures import pyplot, save_figure

    plt = pyplot()
    groups = _groups(results)
    keys = list(groups)
    fig, ax = plt.subplots(figsize=(8.0, 4.2))
    x = np.arange(len(keys))
    for off, key, label, marker in ((-0.12, "tiltcal_rot", "tiltcal auto", "o"),
                                    (0.12, "opencv_rot", "OpenCV told the true family", "s")):
        vals = [np.asarray([r[key] for r in groups[k]], float) for k in keys]
        med = np.array([np.nanmedian(v) for v in vals])
        lo = med - np.array([np.nanmin(v) for v in vals])
        hi = np.array([np.nanmax(v) for v in vals]) - med
        ax.errorbar(x + off, med, yerr=[lo, hi], fmt=marker, capsize=3, label=label)
    ax.set_xticks(x, [f"{c}\n{g}" for c, g in keys], fontsize=8)
    ax.set_yscale("log")
    ax.set(ylabel="projection error vs truth, RMS px (rotation fitted)",
           title="Lens models: median and min-max over seeds, 0.1 px noise")
    ax.grid(alpha=0.3, which="both", axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


if __name__ == "__main__":
    res = main(int(sys.argv[1]) if len(sys.argv) > 1 else 10, workers=int(os.environ.get("BENCH_WORKERS", 2)))
    print(report(res))
    plot(res, HERE.parent / "docs" / "figures" / "models.png")
