"""The paper's experiments (Sec. VI; docs/model.md section 7) as functions returning tables.

* :func:`noise_sweep`: Fig. 5, relative error of the closed form ("analytic": the gRAC closed form
  with its small ``(lambda, tz, k1, k2)`` solve) and of the refined calibration against pixel noise,
  with the Cramér-Rao bound of every parameter.
* :func:`rac_vs_grac`: Table I, RAC and gRAC, analytic and refined, on a simulated camera with the
  paper's real camera's parameters and on Zhang's real points.
* :func:`cod_study`: the centre-of-distortion scores over a grid, the search paths, and the two
  criteria compared on the same trials.

Relative errors are signed, ``100 (estimate - truth) / |truth|`` (mean = bias, std = spread);
``rho = 0`` has none, so its ``*_rel_*`` columns are NaN and ``mean_error`` / ``std_error`` (in the
parameter's unit, degrees for angles, mm for lengths) carry it. Figures are in :mod:`tiltcal.report.figures`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tiltcal.base.parallel import run_tasks
from tiltcal.formats.calibration_file import length_unit
from tiltcal.formats.datasets import load_zhang_msr
from tiltcal.model.camera import Intrinsics, Pose, project
from tiltcal.model.parameters import FOCAL_LENGTH, N_INTRINSICS, POSE_SIZE, TILT
from tiltcal.model.rotations import matrix_to_euler, rodrigues
from tiltcal.sim.simulate import multiview_dataset, paper_camera, paper_dataset
from tiltcal.solve.cod import score_grid, search_cod
from tiltcal.solve.pipeline import calibrate
from tiltcal.solve.refine import cramer_rao_bound

__all__ = [
    "SWEEP_PARAMETERS",
    "parse_levels",
    "sweep_trials",
    "noise_sweep",
    "sweep_crlb",
    "TABLE_ROWS",
    "table1_camera",
    "rac_vs_grac",
    "simulated_table1",
    "table1_report",
    "cod_study",
]

PAPER_MODELS = {"rac": "k2", "grac": "k2+tilt"}  # the paper's two models: Tsai's and its own
SWEEP_PARAMETERS = ("rho", "sigma", "theta", "phi", "psi", "tx", "ty", "tz", "lambda")
SWEEP_UNITS = ("deg", "deg", "deg", "deg", "deg", "mm", "mm", "mm", "mm")


MAX_LEVELS = 1000


def parse_levels(spec: str) -> np.ndarray:
    """``"0.05:1.0:0.05"`` (start:stop:step, stop included, at most ``MAX_LEVELS``) or ``"0.1,0.5"``, px."""
    try:
        if ":" in spec:
            a, b, c = (float(t) for t in spec.split(":"))
            if c <= 0 or b < a or (b - a) / c > MAX_LEVELS:
                raise ValueError
            levels = np.round(np.arange(a, b + 0.5 * c, c), 10)
        else:
            levels = np.array([float(t) for t in spec.split(",")])
    except ValueError:
        raise ValueError(f"noise levels {spec!r}: expected START:STOP:STEP or a comma-separated list") from None
    if levels.size == 0 or np.any(levels < 0) or not np.all(np.isfinite(levels)) or np.any(levels > 100):
        raise ValueError(f"noise levels {spec!r}: need at least one level, all in [0, 100] px")
    return levels


def _state(intr: Intrinsics, pose: Pose) -> np.ndarray:
    """``SWEEP_PARAMETERS`` of a calibration, degrees and mm."""
    euler = np.degrees(matrix_to_euler(pose.matrix))
    return np.concatenate([np.degrees([intr.rho, intr.sigma]), euler, pose.tvec_mm, [intr.focal_length_mm]])


def sweep_trials(level: float, seeds: tuple[int, ...]) -> np.ndarray:
    """Estimates ``(len(seeds), 2, 9)``: stage 0 analytic, 1 refined, for one noise level (a task)."""
    out = np.full((len(seeds), 2, len(SWEEP_PARAMETERS)), np.nan)
    for i, seed in enumerate(seeds):
        d = paper_dataset(noise_px=level, seed=int(seed))
        try:
            cal = calibrate(
                d.points_w, d.pixels, d.view, d.intrinsics.pixel_size_mm, d.image_size, model=PAPER_MODELS["grac"]
            )
        except ValueError:
            continue  # a failed trial stays NaN and is counted in n_failed
        out[i, 0] = _state(cal.analytic, cal.analytic_poses[0])
        out[i, 1] = _state(cal.intrinsics, cal.poses[0])
    return out


def sweep_crlb(level: float) -> np.ndarray:
    """Cramér-Rao sigma of ``SWEEP_PARAMETERS`` at the truth (Euler angles by the delta method)."""
    d = paper_dataset(noise_px=0.0)
    cov = cramer_rao_bound(d.points_w, d.view, d.intrinsics, d.poses, max(level, 1e-12)).joint(0)
    # the order of SWEEP_PARAMETERS: rho, sigma (rad), the pose of the view (rvec, tvec), lambda
    idx = np.r_[list(TILT), N_INTRINSICS : N_INTRINSICS + POSE_SIZE, list(FOCAL_LENGTH)]
    c = cov[np.ix_(idx, idx)]
    rvec = np.asarray(d.poses[0].rvec)
    jac = np.zeros((9, 9))
    jac[0, 0] = jac[1, 1] = np.degrees(1.0)
    h = 1e-7
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        jac[2:5, 2 + k] = np.degrees(matrix_to_euler(rodrigues(rvec + e)) - matrix_to_euler(rodrigues(rvec - e))) / (
            2 * h
        )
    jac[5:8, 5:8] = np.eye(3)
    jac[8, 8] = 1.0
    return np.sqrt(np.diag(jac @ c @ jac.T)) * (1.0 if level > 0 else 0.0)


def noise_sweep(
    levels,
    trials: int = 100,
    seed: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool | None = None,
) -> list[dict]:
    """Rows of ``noise_sweep.csv``: one per level, parameter and stage."""
    truth = _state(paper_camera(), paper_dataset(0.0).poses[0])
    levels = [float(v) for v in levels]
    seeds = [tuple(seed * 1_000_003 + 1000 * li + t for t in range(trials)) for li in range(len(levels))]
    results = run_tasks(sweep_trials, list(zip(levels, seeds)), workers, scheduler, "noise sweep", progress)
    rows = []
    for level, est in zip(levels, results):
        if isinstance(est, Exception):
            raise est
        crlb = sweep_crlb(level)
        err = est - truth  # (trials, 2, 9)
        for stage_i, stage in enumerate(("analytic", "refined")):
            for p, name in enumerate(SWEEP_PARAMETERS):
                e = err[:, stage_i, p]
                ok = np.isfinite(e)
                rel = 100.0 * e[ok] / abs(truth[p]) if truth[p] != 0 else np.full(ok.sum(), np.nan)
                rows.append(
                    {
                        "level_px": level,
                        "parameter": name,
                        "stage": stage,
                        "mean_rel_error_pct": float(np.mean(rel)) if ok.any() else np.nan,
                        "std_rel_error_pct": float(np.std(rel)) if ok.any() else np.nan,
                        "rms_abs_error": float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else np.nan,
                        "crlb_sigma": float(crlb[p]),
                        "mean_error": float(np.mean(e[ok])) if ok.any() else np.nan,
                        "std_error": float(np.std(e[ok])) if ok.any() else np.nan,
                        "unit": SWEEP_UNITS[p],
                        "truth": float(truth[p]),
                        "n_trials": int(ok.sum()),
                        "n_failed": int((~ok).sum()),
                    }
                )
    return rows


# --- Table I ----------------------------------------------------------------------------------

TABLE_ROWS = (
    "lambda_x (px)",
    "lambda_y (px)",
    "u0 (px)",
    "v0 (px)",
    "k1 (mm^-2)",
    "k2 (mm^-4)",
    "rho (deg)",
    "sigma (deg)",
    "reprojection error (px)",
)


def table_rows(length_unit: str = "mm") -> tuple[str, ...]:
    """``TABLE_ROWS`` with ``k1``, ``k2`` in the data's length unit (``px^-2`` when the pitch is unknown)."""
    return tuple(r.replace("(mm^", f"({length_unit}^") for r in TABLE_ROWS)


def table1_camera() -> Intrinsics:
    """The paper's real camera (Table I, gRAC refined) as a simulated one: 640x480, 4.2 deg tilt.

    ``lambda_x = 854.56 px`` with ``sx = sy = 0.01 mm``, CoD ``(J0, I0) = (330.83, 238.91)``,
    ``k1 = -0.0022``, ``k2 = 3.37e-05``, ``rho = 0.13 deg``, ``sigma = 4.23 deg``.
    """
    return Intrinsics(8.5456, (330.83, 238.91), -0.0022, 3.37e-05, np.radians(0.13), np.radians(4.23), (0.01, 0.01))


def _column(intr: Intrinsics, poses, points_w, pixels, view) -> list[float]:
    rms = np.nan
    if poses:
        res = np.concatenate(
            [project(intr, poses[v], points_w[view == v]) - pixels[view == v] for v in range(len(poses))]
        )
        rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    sx, sy = intr.pixel_size_mm
    return [
        intr.focal_length_mm / sx,
        intr.focal_length_mm / sy,
        intr.cod_px[0],
        intr.cod_px[1],
        intr.k1,
        intr.k2,
        float(np.degrees(intr.rho)),
        float(np.degrees(intr.sigma)),
        rms,
    ]


def rac_vs_grac(
    points_w, pixels, view, pixel_size_mm, image_size, truth: Intrinsics | None = None, truth_poses=None
) -> dict:
    """Table I for one data set: ``{"columns": [...], "rows": table_rows(unit), "values": (9, C)}``.

    The rows' unit of ``k1``, ``k2`` is the data's: ``mm`` for a known pitch, ``px`` for ``(1, 1)``.
    """
    cols, vals = [], []
    if truth is not None:
        cols.append("truth")
        vals.append(_column(truth, truth_poses, points_w, pixels, view))
    cals = {}
    for method in ("rac", "grac"):
        # Table I shows what RAC does to a tilted sensor: the gate would refuse it (a frontal camera passes)
        cal = calibrate(
            points_w, pixels, view, pixel_size_mm, image_size, method, acceptance=method == "grac",
            model=PAPER_MODELS[method],
        )
        cals[method] = cal
        cols += [
            f"{method.upper() if method == 'rac' else 'gRAC'} analytic",
            f"{method.upper() if method == 'rac' else 'gRAC'} refined",
        ]
        vals.append(_column(cal.analytic, cal.analytic_poses, points_w, pixels, view))
        vals.append(_column(cal.intrinsics, cal.poses, points_w, pixels, view))
    sig = {m: c.uncertainty for m, c in cals.items()}
    return {
        "columns": cols,
        "rows": table_rows(length_unit(pixel_size_mm)),
        "values": np.array(vals).T,
        "init": cals["grac"].init,
        "sigma": sig,
        "calibrations": cals,
    }


def simulated_table1(noise_px: float = 0.05, seed: int = 0) -> dict:
    """Table I on the simulated :func:`table1_camera`, 11 placements of a 2.5-D board."""
    cam = table1_camera()
    d = multiview_dataset(cam, n_views=11, noise_px=noise_px, seed=seed, corners=21, pitch_mm=5.0)
    return rac_vs_grac(d.points_w, d.pixels, d.view, cam.pixel_size_mm, d.image_size, cam, list(d.poses))


_FMT = ("{:.2f}", "{:.2f}", "{:.2f}", "{:.2f}", "{:.4g}", "{:.4g}", "{:.3f}", "{:.3f}", "{:.4f}")


def _table_md(title: str, table: dict, note: str) -> str:
    cols = table["columns"]
    lines = [f"### {title}", "", "| | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for i, row in enumerate(table["rows"]):
        vals = [
            "-" if not np.isfinite(x) or (i >= 6 and c.startswith("RAC") and i < 8) else _FMT[i].format(x)
            for c, x in zip(cols, table["values"][i])
        ]
        lines.append(f"| {row} | " + " | ".join(vals) + " |")
    return "\n".join(lines + ["", note, ""])


def table1_report(data_dir=None, seed: int = 0) -> tuple[str, str]:
    """``table.md`` and ``table.csv``: Table I on the simulated camera and on Zhang's real points.

    Parameters
    ----------
    data_dir : path, optional
        A data folder holding a ``zhang_msr`` folder. Default: Zhang's points shipped with tiltcal
        (:func:`tiltcal.formats.datasets.zhang_msr_dir`).
    seed : int
        Seed of the simulated table.

    Raises
    ------
    InputError
        When ``data_dir`` holds no readable Zhang points.
    """
    sim = simulated_table1(seed=seed)
    g, r = sim["values"][:, 4], sim["values"][:, 2]
    truth = sim["values"][:, 0]
    md = [
        "## Table I: RAC against gRAC",
        "",
        _table_md(
            "Simulated: the paper's real camera (Table I, gRAC refined) as truth, 11 placements of a 2.5-D board, "
            "0.05 px noise",
            sim,
            f"gRAC refined reprojection error {g[8]:.4f} px against {r[8]:.4f} px for RAC refined; RAC's centre is "
            f"off by {np.hypot(r[2] - truth[2], r[3] - truth[3]):.1f} px (it absorbs the tilt), gRAC's by "
            f"{np.hypot(g[2] - truth[2], g[3] - truth[3]):.2f} px.",
        ),
    ]
    rows = [
        ("simulated", c, name, float(v))
        for j, c in enumerate(sim["columns"])
        for name, v in zip(sim["rows"], sim["values"][:, j])
    ]
    pts = load_zhang_msr(Path(data_dir) / "zhang_msr" if data_dir else None)
    z = rac_vs_grac(pts.points_w, pts.pixels, pts.view, (1.0, 1.0), (640, 480))
    sig = z["sigma"]["grac"]
    zv = z["values"]
    ref = _opencv_zhang_reference(pts)
    note = (
        "Planar views: the analytic columns are Zhang's homography initialisation (tilt 0, no distortion), "
        "not the (g)RAC closed form. A frontal camera: gRAC finds "
        f"rho = {zv[6, 3]:.3f} +- {np.degrees(sig['rho']):.3f} deg, sigma = {zv[7, 3]:.3f} +- "
        f"{np.degrees(sig['sigma']):.3f} deg, and lowers the RMS from {zv[8, 1]:.4f} to {zv[8, 3]:.4f} px. "
        f"tiltcal rejects {len(z['calibrations']['grac'].outliers)} of {len(pts.pixels)} corners (beyond 5 robust "
        "sigmas); the reprojection errors are over every corner. "
        f"OpenCV's tilted model on every corner: rho = {ref['rho_deg']:.3f}, sigma = {ref['sigma_deg']:.3f} "
        f"deg, RMS {ref['rms_tilted']:.4f} px. OpenCV with tangential terms instead: p1 = {ref['p1']:.5f} +- "
        f"{ref['p1_sigma']:.5f}, p2 = {ref['p2']:.5f} +- {ref['p2_sigma']:.5f}, RMS {ref['rms_tangential']:.4f} "
        "px: the tilt absorbs the lens' decentering distortion, so it is not zero within its uncertainty. "
        "RAC refined agrees with OpenCV's frontal fit (k1, k2, no skew) quoted in tiltcal/data/README.md "
        "(fx 832.21, cx 304.07, cy 206.37, RMS 0.337)."
    )
    title = "Real: Zhang's 1998 points (5 planar views; pixel size unknown, 1 px = 1 unit: k1, k2 in px^-2, px^-4)"
    md.append(_table_md(title, z, note))
    rows += [
        ("zhang_msr", c, name, float(v)) for j, c in enumerate(z["columns"]) for name, v in zip(z["rows"], zv[:, j])
    ]
    csv_text = "dataset,column,row,value\n" + "".join(f"{a},{b},{c},{d:.10g}\n" for a, b, c, d in rows)
    return "\n".join(md), csv_text


def _opencv_zhang_reference(pts) -> dict:
    """OpenCV on Zhang's points, computed here: its tilted model, and k1 k2 p1 p2 (decentering)."""
    import cv2  # deferred: start-up time

    obj = [pts.points_w[pts.view == v].astype(np.float32) for v in range(len(pts.view_ids))]
    img = [pts.pixels[pts.view == v].astype(np.float32) for v in range(len(pts.view_ids))]
    base = cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_USE_INTRINSIC_GUESS
    k0 = np.array([[830.0, 0, 319.5], [0, 830.0, 239.5], [0, 0, 1]])
    tilted = base | cv2.CALIB_TILTED_MODEL | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_S1_S2_S3_S4
    tilted |= cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5 | cv2.CALIB_FIX_K6
    rms_t, _, d_t, *_ = cv2.calibrateCamera(obj, img, (640, 480), k0.copy(), np.zeros(14), flags=tilted)
    res = cv2.calibrateCameraExtended(obj, img, (640, 480), k0.copy(), np.zeros(5), flags=base)
    d, sd = res[2].ravel(), res[5].ravel()
    return {
        "rho_deg": float(np.degrees(-d_t.ravel()[12])),
        "sigma_deg": float(np.degrees(-d_t.ravel()[13])),
        "rms_tilted": float(rms_t),
        "p1": float(d[2]),
        "p2": float(d[3]),
        "p1_sigma": float(sd[6]),
        "p2_sigma": float(sd[7]),
        "rms_tangential": float(res[0]),
    }


# --- centre of distortion ------------------------------------------------------------------------


def cod_study(
    noise_px: float = 0.1,
    seed: int = 0,
    half_width_px: float = 80.0,
    grid: int = 17,
    trials: int = 10,
    workers=None,
    scheduler=None,
    progress=None,
) -> dict:
    """Both centre criteria over a grid around the truth, their search paths, and a comparison.

    Returns ``{"u", "v", "paper", "residual", "truth", "paths", "comparison"}``; ``comparison``
    has one row per criterion: RMS error of the closed-form centre and median time over ``trials``.
    """
    d = paper_dataset(noise_px=noise_px, seed=seed)
    sxy = d.intrinsics.pixel_size_mm
    u = d.intrinsics.cod_px[0] + np.linspace(-half_width_px, half_width_px, grid)
    v = d.intrinsics.cod_px[1] + np.linspace(-half_width_px, half_width_px, grid)
    uu, vv = np.meshgrid(u, v)
    cand = np.column_stack([uu.ravel(), vv.ravel()])
    scores = {
        m: score_grid(d.points_w, d.pixels, d.view, sxy, cand, m).reshape(uu.shape) for m in ("paper", "residual")
    }
    # start the searches away from the truth so that their paths show (the default start is the
    # image centre, which for this camera is the truth itself)
    start = (d.intrinsics.cod_px[0] + 0.6 * half_width_px, d.intrinsics.cod_px[1] - 0.5 * half_width_px)
    span = half_width_px / max(d.image_size)
    paths = {
        m: np.vstack([start, search_cod(d.points_w, d.pixels, d.view, sxy, d.image_size, m, start, span).path_px])
        for m in scores
    }
    args = [(m, noise_px, 50_000 + t) for m in ("residual", "paper") for t in range(trials)]
    res = run_tasks(_cod_trial, args, workers, scheduler, "cod trials", progress)
    comparison = []
    for m in ("residual", "paper"):
        # (error px, time s) of the trials that ran; none (every task failed): NaN, not an IndexError
        r = np.array([x for a, x in zip(args, res) if a[0] == m and not isinstance(x, Exception)]).reshape(-1, 2)
        comparison.append(
            {
                "method": m,
                "noise_px": noise_px,
                "trials": len(r),
                "rms_cod_error_px": float(np.sqrt(np.mean(r[:, 0] ** 2))),
                "median_time_s": float(np.median(r[:, 1])),
            }
        )
    return {"u": u, "v": v, "truth": d.intrinsics.cod_px, "paths": paths, "comparison": comparison, **scores}


def _cod_trial(method: str, noise_px: float, seed: int) -> tuple[float, float]:
    d = paper_dataset(noise_px=noise_px, seed=seed)
    t0 = time.perf_counter()
    r = search_cod(d.points_w, d.pixels, d.view, d.intrinsics.pixel_size_mm, d.image_size, method=method)
    dt = time.perf_counter() - t0
    return float(np.hypot(*(np.array(r.cod_px) - d.intrinsics.cod_px))), dt
