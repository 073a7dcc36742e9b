"""Can a user trust the default's judgment? (issue 23.) Good captures refused, wrong answers let through.

Every capture is calibrated as a user would, ``calibrate`` with its defaults (the library call of ``tiltcal
calibrate``), and sorted into one outcome:

* ``refused``: a one-line :class:`~tiltcal.base.errors.CalibrationError` (exit 2);
* ``wrong``: returned (exit 0), and an intrinsic beyond 4 of its sigmas from the truth (``f``, ``u0``, ``v0``,
  and the tilt where the model has it), or, where the truth's centre is not what the data determine (a lens
  without distortion: its principal point is the equivalent frontal camera's), the projection beyond 4
  times its reported uncertainty (:func:`tiltcal.solve.uncertainty.aligned_errors` over the image grid);
* ``warned``: returned right, with a warning naming the imperfection (the case's ``named`` codes);
* ``right``: returned right, without one.

``wrong, unwarned`` counts the wrong answers with none of the case's warnings: the worst outcome. The targets
(issue 23): good captures neither refused nor wrong; imperfect ones never wrong and unwarned.

Good captures (the coverage panel's lens, ``bench_coverage.camera``: f 2400 px, 1280 x 1024 px, k1 -0.12,
k2 0.05; 15 planar views of an 11 x 8 board or 11 placements of a 2.5-D target; 0.1 px):

* ``clean plain``, ``clean tilted`` (3, -4 deg), ``clean 2.5-D``, ``correlated`` (smooth errors per image of
  1-3 times the noise, the panel's), ``correlated 2.5-D`` (the same on the 2.5-D capture, the lens plain or
  ``tilted``), ``no distortion`` (frontal and tilted), ``telephoto`` (f 20,000 px, no distortion);
* rendered images, detected by tiltcal (``rendered planar``: 10 views of a 9 x 6 board at 640 x 480;
  ``rendered 2.5-D``: 3 placements x 4 depths; ``circle grid`` 4 x 11; ``ChArUco`` 11 x 8), the paper's camera.

Imperfect ones (the plain lens, planar): ``pitch 0.3 % off`` and ``1 % off`` (sx typed wrong), ``print stretched
0.3 %`` (the board 0.3 % wider in x than declared), ``bowed 0.2 mm`` and ``0.5 mm`` (the board a paraboloid of that
sag over its half diagonal, declared flat), ``video stills`` (12 poses x 8 frames sharing one detector error),
``labels clash`` (two sessions of 6 views appended, their labels restarting at 0), ``image size swapped``
(1024 x 1280 given); with the 2.5-D capture's correlated errors, a misfit common to every image that those
errors must not hide: ``correlated 2.5-D, print stretched 0.3 %`` (x), ``pitch 0.3 % off`` and ``k2 asked, tilted``
(a frontal model asked by name for the tilted lens), ``k2+tilt asked, decentered`` (the data cannot tell the two
apart) and ``one depth 0.3 mm off`` (the target's third depth). And two options, good captures then: ``pitch 0.3 % off,
--free-aspect`` and ``print stretched 0.3 %, --refine-target``; ``clean plain, --refine-target`` measures the
option's false warnings.

The real sets (``real``): Zhang's points, OpenCV's left samples (corners from ``tiltcal detect``) and the Udacity
dash camera's corners (``tests/data/udacity_dashcam``), calibrated whole and in every leave-one-view-out fold:
the folds refused, the folds whose tilt lies in the other mirror minimum, and the held-out RMS against the best of
OpenCV's model families (``bench_models.FAMILIES``).

``python benchmarks/bench_trust.py [seeds] [rendered seeds] [--quick]`` (default 20 and 5; ``--quick`` 3 and 1,
no real sets);
``make bench`` runs it.
"""

from __future__ import annotations

import re
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

import bench_coverage as cov  # noqa: E402
from tiltcal.base.errors import CalibrationError, InputError  # noqa: E402
from tiltcal.model.camera import Intrinsics, Pose, project  # noqa: E402
from tiltcal.solve.pipeline import calibrate  # noqa: E402
from tiltcal.solve.uncertainty import aligned_errors, grid_pixels, projection_covariance  # noqa: E402

WRONG_Z = 4.0
SIZE = cov.IMAGE_SIZE
PITCH = cov.PIXEL_MM


@dataclass(frozen=True)
class Capture:
    points_w: np.ndarray
    pixels: np.ndarray
    view: np.ndarray
    truth: Intrinsics
    poses: tuple[Pose, ...]
    pixel_size_mm: tuple[float, float] = (PITCH, PITCH)
    image_size: tuple[int, int] = SIZE
    options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Case:
    name: str
    good: bool
    named: tuple[str, ...] = ()  # the warnings that name this imperfection
    projection_only: bool = False  # the truth's centre is not what the data determine: judge the projection


def _lens(k: bool = True, tilt=(0.0, 0.0), f_px: float = 2400.0) -> Intrinsics:
    lam = f_px * PITCH
    return Intrinsics(lam, (652.0, 498.0), -0.12 / lam**2 if k else 0.0, 0.05 / lam**4 if k else 0.0,
                      np.radians(tilt[0]), np.radians(tilt[1]), (PITCH, PITCH))


def _board(nx=11, ny=8, pitch=20.0):
    gx, gy = np.meshgrid(np.arange(nx) * pitch, np.arange(ny) * pitch)
    return np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])


def _planar(intr: Intrinsics, rng, n_views=15, target_true=None, frames=1, noise=cov.NOISE_PX) -> Capture:
    """The panel's planar capture; ``target_true`` the board as it really is (the nominal one is declared)."""
    nominal = _board()
    real = nominal if target_true is None else target_true
    centre = np.array([100.0, 70.0, 0.0])
    distance = intr.focal_length_mm * 200.0 / (0.7 * SIZE[0] * PITCH)
    pts, pixs, views, poses = [], [], [], []
    for k, pose in enumerate(cov._poses(rng, centre, distance, n_views)):
        pix = project(intr, pose, real)
        keep = _inside(pix, 4.0 * noise) & (pose.to_lens(real)[:, 2] > 0)
        pix = pix[keep] + rng.normal(0.0, noise, (int(keep.sum()), 2))
        for f in range(frames):
            still = pix + (rng.normal(0.0, 0.01, pix.shape) if frames > 1 else 0.0)
            pts.append(nominal[keep])
            pixs.append(still)
            views.append(np.full(len(still), k * frames + f))
            poses.append(pose)
    pix = np.vstack(pixs)
    ok = _inside(pix)
    return Capture(np.vstack(pts)[ok], pix[ok], np.concatenate(views)[ok], intr, tuple(poses))


def _inside(pix, margin: float = 0.0):
    w, h = SIZE
    return (pix[:, 0] >= margin) & (pix[:, 0] <= w - 1 - margin) & (pix[:, 1] >= margin) & (pix[:, 1] <= h - 1 - margin)


def _from_coverage(truth, geometry, errors, seed, real=None) -> Capture:
    c = cov.capture(truth, geometry, errors, seed, real)
    return Capture(c.points_w, c.pixels, c.view, c.intrinsics, c.poses)


def _stretched(target: np.ndarray) -> np.ndarray:
    return target * [1.003, 1.0, 1.0]


def _one_depth_off(target: np.ndarray) -> np.ndarray:
    """The 2.5-D target with its third depth (30 mm) 0.3 mm deeper than declared."""
    return target + np.where(np.isclose(target[:, 2:], 30.0), [0.0, 0.0, 0.3], 0.0)


def _bowed(sag_mm: float):
    b = _board()
    r2 = np.sum((b[:, :2] - [100.0, 70.0]) ** 2, axis=1)
    return b + np.column_stack([np.zeros((len(b), 2)), sag_mm * (1.0 - r2 / np.max(r2))])


def _rendered(kind: str, seed: int) -> Capture:
    """Rendered images of the paper's camera, detected by tiltcal (the CLI's detection, in memory)."""
    from tiltcal.images.detect import detect_corners
    from tiltcal.images.targets import detect_target, parse_target
    from tiltcal.sim.render import capture
    from tiltcal.sim.simulate import paper_camera

    cam = paper_camera()
    spec = {"rendered planar": "9x6", "rendered 2.5-D": "9x6", "circle grid": "circles:4x11:5",
            "ChArUco": "charuco:11x8:6:4.5:DICT_5X5_100"}[kind]
    target = parse_target(spec, 10.0 if "x" in spec and ":" not in spec else None)
    geometry, n = ("2.5d", 3) if kind == "rendered 2.5-D" else ("planar", 10)
    shots = capture(cam, target, (640, 480), geometry, n, seed=seed, max_angle_deg=35.0)
    pts, pixs, views, poses, labels = [], [], [], [], {}
    xy = target.points_mm()
    for s in shots:
        if target.kind == "checkerboard":
            c = detect_corners(s.image, target.board)
            ids = None if c is None else np.arange(len(c))
        else:
            found = detect_target(s.image, target)
            ids, c = (None, None) if found is None else found
        if c is None:
            continue
        v = labels.setdefault(s.view, len(labels))
        if v == len(poses):
            poses.append(s.pose)
        pts.append(np.column_stack([xy[ids], np.full(len(ids), s.z_mm)]))
        pixs.append(c)
        views.append(np.full(len(c), v))
    return Capture(np.vstack(pts), np.vstack(pixs), np.concatenate(views), cam, tuple(poses), cam.pixel_size_mm,
                   (640, 480))


def build(case: str, seed: int) -> Capture:
    """One seeded capture of ``case`` (module docstring)."""
    rng = np.random.default_rng([seed, sum(map(ord, case))])
    plain = _lens()
    if case == "clean plain":
        return _planar(plain, rng)
    if case == "clean tilted":
        return _planar(_lens(tilt=(3.0, -4.0)), rng)
    if case == "clean 2.5-D":
        return _from_coverage("plain", "2.5-D", "white", seed)
    if case == "correlated":
        return _from_coverage("plain", "planar", "correlated", seed)
    if case.startswith("correlated 2.5-D"):
        truth = "tilt" if "tilted" in case else "decentering" if "decentered" in case else "plain"
        real = _stretched if "stretched" in case else _one_depth_off if "depth" in case else None
        c = _from_coverage(truth, "2.5-D", "correlated", seed, real)
        if "pitch" in case:
            return replace(c, pixel_size_mm=(PITCH * 1.003, PITCH))
        asked = re.search(r"(k2\S*) asked", case)
        return replace(c, options={"model": asked.group(1)}) if asked else c
    if case == "no distortion":
        return _planar(_lens(k=False), rng)
    if case == "no distortion, tilted":
        return _planar(_lens(k=False, tilt=(3.0, -4.0)), rng)
    if case == "telephoto":
        return _planar(_lens(k=False, f_px=20000.0), rng)
    if case in ("rendered planar", "rendered 2.5-D", "circle grid", "ChArUco"):
        return _rendered(case, seed)
    if case.startswith("pitch"):
        c = _planar(plain, rng)
        off = 1.01 if "1 %" in case else 1.003
        return replace(c, pixel_size_mm=(PITCH * off, PITCH), options={"free_aspect": "free-aspect" in case})
    if case.startswith("print stretched 0.3 %"):
        c = _planar(plain, rng, target_true=_board() * [1.003, 1.0, 1.0])
        return replace(c, options={"refine_target": "refine-target" in case})
    if case == "clean plain, --refine-target":
        return replace(_planar(plain, rng), options={"refine_target": True})
    if case.startswith("bowed"):
        return _planar(plain, rng, target_true=_bowed(0.5 if "0.5" in case else 0.2))
    if case == "video stills":
        return _planar(plain, rng, n_views=12, frames=8)
    if case == "labels clash":
        a, b = _planar(plain, rng, n_views=6), _planar(plain, rng, n_views=6)
        return Capture(np.vstack([a.points_w, b.points_w]), np.vstack([a.pixels, b.pixels]), np.r_[a.view, b.view],
                       plain, a.poses)
    if case == "image size swapped":
        return replace(_planar(plain, rng), image_size=(SIZE[1], SIZE[0]))
    raise ValueError(case)


CASES = (
    Case("clean plain", True),
    Case("clean tilted", True),
    Case("clean 2.5-D", True),
    Case("correlated", True),
    Case("correlated 2.5-D", True),
    Case("correlated 2.5-D, tilted", True),
    Case("no distortion", True, ("no-distortion",)),
    Case("no distortion, tilted", True, ("no-distortion",), projection_only=True),
    Case("telephoto", True, ("no-distortion",)),
    Case("rendered planar", True),
    Case("rendered 2.5-D", True),
    Case("circle grid", True),
    Case("ChArUco", True),
    Case("pitch 0.3 % off, --free-aspect", True, ("pixel-aspect",)),
    Case("print stretched 0.3 %, --refine-target", True, ("target-points",)),
    Case("clean plain, --refine-target", True),
    Case("pitch 0.3 % off", False, ("pixel-aspect",)),
    Case("pitch 1 % off", False, ("pixel-aspect",)),
    Case("print stretched 0.3 %", False, ("target-stretch", "pixel-aspect", "systematic-residuals")),
    Case("bowed 0.2 mm", False, ("target-warp", "systematic-residuals")),
    Case("bowed 0.5 mm", False, ("target-warp", "systematic-residuals")),
    Case("video stills", False, ("same-pose",)),
    Case("labels clash", False, ("repeated-points",)),
    Case("image size swapped", False),
    Case("correlated 2.5-D, print stretched 0.3 %", False, ("target-stretch", "pixel-aspect")),
    Case("correlated 2.5-D, pitch 0.3 % off", False, ("pixel-aspect",)),
    Case("correlated 2.5-D, k2 asked, tilted", False),
    Case("correlated 2.5-D, k2+tilt asked, decentered", False),
    Case("correlated 2.5-D, one depth 0.3 mm off", False, ("target-depth",)),
)
RENDERED = ("rendered planar", "rendered 2.5-D", "circle grid", "ChArUco")


def trial(args) -> dict:
    """One capture of one case: its outcome, the largest |z|, the warnings, the reason of a refusal."""
    name, seed = args
    case = next(c for c in CASES if c.name == name)
    cap = build(name, seed)
    try:
        cal = calibrate(cap.points_w, cap.pixels, cap.view, cap.pixel_size_mm, cap.image_size, **cap.options)
    except (CalibrationError, InputError) as exc:
        return {"outcome": "refused", "reason": str(exc)}
    names = [n for n in ("lambda", "u0", "v0", "rho", "sigma") if n in cal.model.parameter_names]
    sigma = dict(zip(cal.model.parameter_names, cal.intrinsic_sigma))
    z = max(abs(cal.intrinsics.value(n) - cap.truth.value(n)) / sigma[n] for n in names)
    proj_z = _projection_z(cal, cap)
    wrong = (proj_z if case.projection_only else max(z, proj_z)) > WRONG_Z
    codes = sorted({w["code"] for w in cal.warnings})
    named = bool(set(codes) & set(case.named))
    outcome = "wrong" if wrong else ("warned" if named else "right")
    return {"outcome": outcome, "z": float(z), "proj_z": float(proj_z), "codes": codes, "named": named,
            "model": cal.model.name, "verdict": None if cal.tilt_evidence is None else cal.tilt_evidence.verdict}


def _projection_z(cal, cap: Capture) -> float:
    """RMS over the grid of the aligned projection error over the reported uncertainty along it (Mahalanobis)."""
    views = np.unique(cap.view)
    poses = tuple(cap.poses[int(v)] for v in views) if len(cap.poses) > len(views) else cap.poses
    if len(poses) != len(cal.poses):  # labels that do not map to poses (the clash): not judged this way
        return 0.0
    _, _, grid = grid_pixels(cap.image_size, (17, 13))
    err = aligned_errors(cal.intrinsics, cal.poses, cap.truth, poses, grid)
    cov_p = projection_covariance(cal.intrinsics, cal.poses, grid, cal.fit_camera_covariance)
    m2 = np.einsum("pi,pij,pj->p", err, np.linalg.pinv(cov_p), err)
    return float(np.sqrt(np.mean(m2) / 2))


def cell(case: Case, seeds, pool=None) -> dict:
    jobs = [(case.name, s) for s in seeds]
    results = list(pool.map(trial, jobs, chunksize=1) if pool else map(trial, jobs))
    n = len(results)
    count = {k: sum(r["outcome"] == k for r in results) for k in ("refused", "wrong", "warned", "right")}
    unwarned = sum(r["outcome"] == "wrong" and not r["named"] for r in results)
    reasons = [re.sub(r"\d[\d.e+-]*", "#", r["reason"])[:60] for r in results if r["outcome"] == "refused"]
    codes = [c for r in results for c in r.get("codes", ())]
    return {
        "case": case.name, "good": case.good, "seeds": n, **count, "wrong_unwarned": unwarned,
        "max_z": round(max((r["z"] for r in results if "z" in r), default=float("nan")), 1),
        "warnings": " ".join(f"{c}:{codes.count(c)}" for c in sorted(set(codes))),
        "refusals": "; ".join(f"{x} ({reasons.count(x)})" for x in sorted(set(reasons))),
    }


# --- the real sets ---------------------------------------------------------------------------------


def real_sets(workdir: str) -> dict:
    """name -> (PointSet, pixel size, image size)."""
    import bench_models
    from tiltcal.formats.points_csv import read_points_csv

    out = {}
    for name in ("zhang", "opencv-left"):
        pts, px = bench_models.real_points(name, workdir)
        out[name] = (pts, px, (640, 480))
    dash = read_points_csv(HERE.parent / "tests" / "data" / "udacity_dashcam" / "corners.csv")
    out["udacity-dashcam"] = (dash, (1.0, 1.0), (1280, 720))
    return out


def real_fold(args) -> dict:
    """One leave-one-view-out fold of a real set (tiltcal auto, or an OpenCV family)."""
    import bench_models

    name, who, pw, pix, view, v, px, size = args
    if who == "auto":
        p, q, w = bench_models._without(pw, pix, view, v)
        sel = view == v
        try:
            cal = calibrate(p, q, w, px, size)
        except CalibrationError as exc:
            return {"sse": np.nan, "n": int(sel.sum()), "refused": str(exc)[:80]}
        board = pw[sel]  # the held-out view sees the board the calibration fitted (bowed, if it fitted a warp)
        if cal.target_warp is not None and cal.target_warp.estimated:
            board = cal.target_warp.board(board)
        sse = bench_models.pose_refit_sse(cal.intrinsics, cal.model, board, pix[sel])
        return {"sse": sse, "n": int(sel.sum()), "sigma_sign": float(np.sign(cal.intrinsics.sigma)),
                "tilted": cal.model.has("tilt"), "mirror": cal.mirror is not None}
    return bench_models.fold_opencv(pw, pix, view, v, size, who)


def real(pool=None) -> list[dict]:
    import bench_models

    with tempfile.TemporaryDirectory() as tmp:
        sets = real_sets(tmp)
    rows = []
    for name, (pts, px, size) in sets.items():
        args = (pts.points_w, pts.pixels, pts.view)
        whole = calibrate(*args, px, size, view_ids=pts.view_ids)
        families = tuple(bench_models.FAMILIES)
        jobs = [(name, who, *args, v, px, size) for v in range(len(pts.view_ids)) for who in ("auto", *families)]
        done = list(pool.map(real_fold, jobs, chunksize=1) if pool else map(real_fold, jobs))
        per: dict = {}
        for (_, who, *_rest), r in zip(jobs, done):
            per.setdefault(who, []).append(r)
        held = {w: float(np.sqrt(np.nansum([r["sse"] for r in rs]) / np.sum([r["n"] for r in rs if
                                                                              np.isfinite(r["sse"])])))
                for w, rs in per.items()}
        best = min(families, key=lambda f: held[f])
        auto = per["auto"]
        refused = [r["refused"] for r in auto if "refused" in r]
        signs = [r["sigma_sign"] for r in auto if r.get("tilted")]
        whole_sign = np.sign(whole.intrinsics.sigma) if whole.model.has("tilt") else None
        rows.append({
            "set": name, "views": len(pts.view_ids), "model": whole.model.name,
            "verdict": whole.tilt_evidence.verdict if whole.tilt_evidence else None,
            "folds_refused": len(refused), "folds_tilted": len(signs),
            "folds_other_minimum": int(sum(s != whole_sign for s in signs)) if whole_sign is not None else 0,
            "held_out_auto_px": round(held["auto"], 4), "best_opencv": best,
            "held_out_best_px": round(held[best], 4), "ratio": round(held["auto"] / held[best], 4),
            "refusals": "; ".join(sorted(set(refused))),
        })
    return rows


def main(n_seeds: int = 20, cases=CASES, with_real: bool = True, rendered_seeds: int | None = None) -> dict:
    t0 = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(2) as pool:
        for case in cases:
            seeds = range(rendered_seeds if rendered_seeds is not None and case.name in RENDERED else n_seeds)
            t = time.perf_counter()
            row = cell(case, seeds, pool)
            row["seconds"] = round(time.perf_counter() - t, 1)
            print(row, file=sys.stderr, flush=True)
            rows.append(row)
        reals = real(pool) if with_real else []
    for r in reals:
        print(r, file=sys.stderr, flush=True)
    return {"cases": rows, "real": reals, "seconds": round(time.perf_counter() - t0)}


def report(res: dict) -> str:
    from tiltcal.base.files import rows_to_markdown

    cols = ["case", "seeds", "refused", "wrong", "wrong_unwarned", "warned", "right", "max_z", "warnings",
            "refusals"]
    good = [{k: r[k] for k in cols} for r in res["cases"] if r["good"]]
    bad = [{k: r[k] for k in cols} for r in res["cases"] if not r["good"]]
    out = ["Good captures (targets: none refused, none wrong):\n", rows_to_markdown(good),
           "\nImperfect captures (target: none wrong and unwarned):\n", rows_to_markdown(bad)]
    if res["real"]:
        out += ["\nReal sets, every leave-one-view-out fold (target: none refused, the lowest minimum, a held-out "
                "RMS at most the best OpenCV family's + 1 %):\n", rows_to_markdown(res["real"])]
    out.append(f"\n{res['seconds']} s in all.")
    return "\n".join(out)


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    numbers = [int(a) for a in sys.argv[1:] if a.isdigit()]
    seeds = 3 if quick else (numbers[0] if numbers else 20)
    rendered = 1 if quick else (numbers[1] if len(numbers) > 1 else 5)  # a rendered capture takes 15-70 s
    print(report(main(seeds, with_real=not quick, rendered_seeds=rendered)))
