"""From rendered images to intrinsics, with known truth (issue 12): detectors, calibration, sigmas.

Every image is rendered by :func:`tiltcal.sim.render.capture` (a 9x6 board of 10 mm squares seen from
220 mm, tilted 10-45 deg off the line of sight, 640x480, 8 bits) through a camera whose truth is
known, then:

(a) Corners. Each detector's 2-D error against the true projection of the corners
    (:func:`tiltcal.model.camera.project`): its RMS, and the length of its mean (the bias over a cell), on a
    grid of lens blur (0.4, 0.8, 1.5 px) x noise (1, 3 grey levels) x sensor tilt (0, 5, 10 deg), and
    a lens with strong barrel distortion (k1 = -0.003 mm^-2: the image corners move 23 px) at 0.8 px
    of blur. Detectors: OpenCV's sector-based one (``findChessboardCornersSB``, ACCURACY |
    EXHAUSTIVE), the classic one (``findChessboardCorners`` + ``cornerSubPix`` 5x5), both as OpenCV
    returns them (``detect_corners(..., refine="none")``), and tiltcal's refiner
    (``tiltcal.images.corners.refine_corners``, started from the sector-based corners), and how the refiner's
    errors compare with the covariance it reports. The same board poses in every cell.
(b) Calibration from detected corners: planar captures (10 board poses, each image its own view)
    and 2.5-D ones (2 camera placements, the board moved along its normal to 0, 15, 30, 45 mm), the
    errors of the centre ``|(u0, v0) - truth|`` (px), of the tilt (the angle between the true and
    the estimated sensor normal, deg) and of the focal length (%), for tiltcal (``k2+tilt`` and
    ``auto``) on tiltcal's corners and on OpenCV's, and OpenCV's ``calibrateCamera`` with
    ``CALIB_TILTED_MODEL`` (k1, k2, tauX, tauY, aspect fixed; planar captures without a guess,
    2.5-D ones from the nominal 8 mm, centre and no distortion) on the sector-based corners.
(c) Sigma honesty on the same captures: RMS over the captures of ``(estimate - truth) / sigma``
    for lambda, u0, v0, rho and sigma, tiltcal's reported sigmas and OpenCV's
    ``stdDeviationsIntrinsics`` (``calibrateCameraExtended``). 1 is honest.

Rendering. :func:`tiltcal.sim.render.render_target` at its default (a grid 4 times finer than the pixels,
the edges finer still, the lens blur before the pixels integrate): on noise-free images the saddle fit
is 0.0016 px from the truth (0.0015 px at 8 times finer), far below every error measured here
(``--supersample``, ``--supersample-cal`` change it).

``python benchmarks/bench_images.py [--quick] [--workers 2] [--parts ac] [--checkpoint FILE]``;
``--report FILE`` prints the tables of a checkpoint.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from opencv_calibrate import FLAGS, nominal_camera  # noqa: E402
from tiltcal.images.corners import half_window, refine_corners  # noqa: E402
from tiltcal.images.detect import detect_corners  # noqa: E402
from tiltcal.images.targets import Board
from tiltcal.model.camera import Intrinsics, project  # noqa: E402
from tiltcal.model.rotations import tilt_matrix  # noqa: E402
from tiltcal.sim.render import capture  # noqa: E402
from tiltcal.sim.simulate import paper_camera  # noqa: E402
from tiltcal.solve.pipeline import CalibrationError, calibrate  # noqa: E402

BOARD = Board(9, 6, 10.0)
SHAPE = (BOARD.cols, BOARD.rows)
IMAGE_SIZE = (640, 480)
BLURS = (0.4, 0.8, 1.5)
NOISES = (1.0, 3.0)
TILTS = (0.0, 5.0, 10.0)
STRONG_K1 = -0.003  # mm^-2, k2 = 0: barrel, -0.21 in OpenCV's units; see strong_shift_px()
CAMERAS = ("tilt 0", "tilt 5", "tilt 10", "tilt 5, strong barrel")
MAX_BOARD_ANGLE = 45.0
NOMINAL_F_MM = 8.0
CAPTURE_BLUR, CAPTURE_NOISE = 0.8, 2.0
SEED_A = 12
SEED_C = 1200
NAMES = ("lambda", "u0", "v0", "rho", "sigma")
WRONG_PX = 3.0  # a detection whose corners are this far off on average found another board: counted as missed


def camera(name: str) -> Intrinsics:
    """``"tilt T"``: the paper's camera, its sensor tilted ``T`` deg (rho, sigma = 0.6 T, 0.8 T); ``", strong barrel"``:
    k1 = :data:`STRONG_K1`, k2 = 0."""
    tilt = np.radians(float(name.split(",")[0].split()[1]))
    cam = replace(paper_camera(), rho=0.6 * tilt, sigma=0.8 * tilt)
    return replace(cam, k1=STRONG_K1, k2=0.0) if "strong" in name else cam


def strong_shift_px(name: str = CAMERAS[-1]) -> float:
    """How far the lens moves the image corners (px): the corner's ray projected without distortion."""
    from tiltcal.model.camera import pixels_to_normalized

    cam = camera(name)
    corner = np.array([[0.0, 0.0], [IMAGE_SIZE[0] - 1.0, IMAGE_SIZE[1] - 1.0]])
    n = pixels_to_normalized(cam, corner)
    ideal = project(replace(cam, k1=0.0, k2=0.0), _identity_pose(), np.column_stack([n, np.ones(2)]))
    return float(np.max(np.linalg.norm(ideal - corner, axis=1)))


def _identity_pose():
    from tiltcal.model.camera import Pose

    return Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


# --- detectors --------------------------------------------------------------------------------------


def _half_window(start: np.ndarray) -> int:
    """``tiltcal.images.corners.half_window`` of the board's grid (rows, cols, 2)."""
    return half_window(start.reshape(BOARD.rows, BOARD.cols, 2))


def _aligned(c: np.ndarray | None, truth: np.ndarray) -> np.ndarray | None:
    """The detection in the truth's corner order (OpenCV may return the board turned by 180 deg), or None."""
    if c is None:
        return None
    c = np.asarray(c, float).reshape(-1, 2)
    if np.sum((c[::-1] - truth) ** 2) < np.sum((c - truth) ** 2):
        c = c[::-1]
    return c if np.mean(np.linalg.norm(c - truth, axis=1)) < WRONG_PX else None


@dataclass
class Detection:
    xy: np.ndarray | None  # (N, 2) in the truth's order, None when missed
    seconds: float
    covariance: np.ndarray | None = None  # (N, 2, 2), tiltcal's refiner only
    ok: np.ndarray | None = None  # (N,) bool, tiltcal's refiner only


def detect_all(gray: np.ndarray, truth: np.ndarray) -> dict[str, Detection]:
    """Every detector on one image: ``{"sb", "classic", "tiltcal"}``.

    OpenCV's corners as it returns them (``refine="none"``: ``detect_corners`` would otherwise refine
    them with tiltcal's saddle fit); tiltcal's refiner started from the sector-based corners (the
    classic ones where those are missing).
    """
    out = {}
    for method in ("sb", "classic"):
        t0 = time.perf_counter()
        c = detect_corners(gray, SHAPE, method, refine="none")
        out[method] = Detection(_aligned(c, truth), time.perf_counter() - t0)
    start = out["sb"].xy if out["sb"].xy is not None else out["classic"].xy
    if start is None:
        out["tiltcal"] = Detection(None, 0.0)
    else:
        t0 = time.perf_counter()
        fit = refine_corners(gray, start, _half_window(start))
        dt = time.perf_counter() - t0 + out["sb"].seconds
        out["tiltcal"] = Detection(np.asarray(fit.xy, float).reshape(-1, 2), dt,
                                   np.asarray(fit.covariance, float).reshape(-1, 2, 2),
                                   np.asarray(fit.ok, bool).reshape(-1))
    return out


# --- (a) corner accuracy -------------------------------------------------------------------------------


def corner_cell(cam_name: str, blur: float, noise: float, n_images: int, supersample: int) -> dict:
    """One cell of (a): per detector the errors (n_images, N, 2; NaN where missed or not ok) and times."""
    _one_thread()
    cam = camera(cam_name)
    shots = capture(cam, BOARD, IMAGE_SIZE, "planar", n_images, max_angle_deg=MAX_BOARD_ANGLE, seed=SEED_A,
                    supersample=supersample, blur_px=blur, noise_gray=noise)
    n = BOARD.cols * BOARD.rows
    err, secs, z2 = {}, {}, []
    for k, s in enumerate(shots):
        truth = project(cam, s.pose, BOARD.corners())
        for name, d in detect_all(s.image, truth).items():
            e = err.setdefault(name, np.full((n_images, n, 2), np.nan))
            secs.setdefault(name, []).append(d.seconds)
            if d.xy is None:
                continue
            good = np.ones(n, bool) if d.ok is None else d.ok
            e[k, good] = d.xy[good] - truth[good]
            if d.covariance is not None:
                r = d.xy[good] - truth[good]
                z2.extend(np.einsum("ni,nij,nj->n", r, np.linalg.inv(d.covariance[good]), r) / 2)
    return {"camera": cam_name, "blur": blur, "noise": noise, "errors": err, "seconds": secs,
            "z_rms": float(np.sqrt(np.mean(z2))) if z2 else np.nan}


def corner_stats(e: np.ndarray) -> dict:
    """RMS, bias (|mean|), missed images, points dropped, and the intra-image correlation of (n_images, N, 2)."""
    found = ~np.all(np.isnan(e[..., 0]), axis=1)
    flat = e[found].reshape(-1, 2)
    flat = flat[~np.isnan(flat[:, 0])]
    if not len(flat):
        return {"rms": np.nan, "bias": np.nan, "missed": int((~found).sum()), "dropped": 0, "icc": np.nan}
    rms = float(np.sqrt(np.mean(np.sum(flat**2, axis=1))))
    bias = float(np.linalg.norm(flat.mean(axis=0)))
    dropped = int(np.isnan(e[found][..., 0]).sum())
    # intraclass correlation of the errors within an image (0: independent corners, 1: one shift per image)
    means = np.nanmean(e[found], axis=1)  # (images, 2)
    m = e[found].shape[1]
    centre = flat.mean(axis=0)
    ratio = m * np.mean(np.sum((means - centre) ** 2, axis=1)) / np.mean(np.sum((flat - centre) ** 2, axis=1))
    icc = float((ratio - 1) / (m - 1))
    return {"rms": rms, "bias": bias, "missed": int((~found).sum()), "dropped": dropped, "icc": icc}


# --- (b), (c) calibration -------------------------------------------------------------------------------


def capture_spec(i: int, cameras=CAMERAS) -> tuple[str, str, int]:
    """Capture ``i``: (kind, camera, seed); kinds alternate, cameras cycle every two."""
    return ("planar", "2.5d")[i % 2], cameras[(i // 2) % len(cameras)], SEED_C + i


def tilt_error_deg(est: Intrinsics, truth: Intrinsics) -> float:
    """Angle between the true and the estimated sensor normal (the third row of ``R = Ry(sigma) Rx(rho)``)."""
    a, b = tilt_matrix(est.rho, est.sigma)[2], tilt_matrix(truth.rho, truth.sigma)[2]
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def _tiltcal(points_w, pixels, view, model):
    cal = calibrate(points_w, pixels, view, (0.01, 0.01), IMAGE_SIZE, model=model)
    sig = dict(zip(cal.model.parameter_names, cal.intrinsic_sigma))
    return cal.intrinsics, {n: float(sig[n]) if sig.get(n, 0) > 0 else np.nan for n in NAMES}, cal.model.name


def _opencv(points_w, pixels, view, kind):
    import cv2

    from tiltcal.model.camera import from_opencv

    ids = np.unique(view)
    obj = [points_w[view == v].astype(np.float32) for v in ids]
    img = [pixels[view == v].astype(np.float32) for v in ids]
    flags = FLAGS if kind == "2.5d" else FLAGS & ~cv2.CALIB_USE_INTRINSIC_GUESS
    k0 = nominal_camera(0.01, 0.01, *IMAGE_SIZE, NOMINAL_F_MM)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    res = cv2.calibrateCameraExtended(obj, img, IMAGE_SIZE, k0, np.zeros(14), flags=flags, criteria=crit)
    k, d, std = res[1], res[2], np.asarray(res[5], float).ravel()
    intr = from_opencv(k, d, (0.01, 0.01))
    # stdDeviationsIntrinsics: fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tauX tauY
    sig = {"lambda": std[1] * 0.01, "u0": std[2], "v0": std[3], "rho": std[16], "sigma": std[17]}
    return intr, sig, "opencv k2+tilt"


METHODS = ("tiltcal k2+tilt, tiltcal corners", "tiltcal auto, tiltcal corners", "tiltcal k2+tilt, sb corners",
           "OpenCV, sb corners")


def calibration_case(i: int, supersample: int, planar_views: int = 10, placements: int = 2, cameras=CAMERAS) -> dict:
    """One capture of (b)/(c): every method's errors and z-scores (or the reason it failed)."""
    _one_thread()
    kind, cam_name, seed = capture_spec(i, cameras)
    cam = camera(cam_name)
    t0 = time.perf_counter()
    shots = capture(cam, BOARD, IMAGE_SIZE, kind, planar_views if kind == "planar" else placements,
                    max_angle_deg=MAX_BOARD_ANGLE, seed=seed, supersample=supersample,
                    blur_px=CAPTURE_BLUR, noise_gray=CAPTURE_NOISE)
    t_render = time.perf_counter() - t0
    pts = {"sb": ([], [], []), "tiltcal": ([], [], [])}
    corner_err = {"sb": [], "tiltcal": []}
    for s in shots:
        world = BOARD.corners(s.z_mm)
        truth = project(cam, s.pose, world)
        for name, d in detect_all(s.image, truth).items():
            if name not in pts or d.xy is None:
                continue
            good = np.ones(len(world), bool) if d.ok is None else d.ok
            pts[name][0].append(world[good])
            pts[name][1].append(d.xy[good])
            pts[name][2].append([s.view] * int(good.sum()))
            corner_err[name].append(d.xy[good] - truth[good])
    spread = {n: max(r) / min(r) for n, r in ((n, [np.sqrt(np.mean(np.sum(e**2, 1))) for e in es])
                                                for n, es in corner_err.items()) if len(r) > 1}
    out = {"i": i, "kind": kind, "camera": cam_name, "seed": seed, "images": len(shots), "render_s": t_render,
           "results": {}, "corner_rms": {}, "image_rms_spread": spread}
    for name, (w, _, _) in pts.items():
        if w:
            e = np.vstack(corner_err[name])
            out["corner_rms"][name] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    runs = [(METHODS[0], "tiltcal", "k2+tilt"), (METHODS[1], "tiltcal", "auto"), (METHODS[2], "sb", "k2+tilt"),
            (METHODS[3], "sb", "opencv")]
    for method, det, model in runs:
        w, p, v = pts[det]
        if not w:
            out["results"][method] = "no corners"
            continue
        w, p = np.vstack(w), np.vstack(p)
        _, v = np.unique(np.concatenate(v), return_inverse=True)
        t1 = time.perf_counter()
        try:
            intr, sig, chosen = _opencv(w, p, v, kind) if model == "opencv" else _tiltcal(w, p, v, model)
        except CalibrationError as exc:
            out["results"][method] = f"refused: {str(exc)[:80]}"
            continue
        except Exception as exc:  # noqa: BLE001 - a library mid-change must not lose the other captures
            out["results"][method] = f"error: {type(exc).__name__}: {str(exc)[:80]}"
            continue
        est = {n: intr.value(n) for n in NAMES}
        true = {n: cam.value(n) for n in NAMES}
        out["results"][method] = {
            "centre_px": float(np.hypot(est["u0"] - true["u0"], est["v0"] - true["v0"])),
            "tilt_deg": tilt_error_deg(intr, cam),
            "f_pct": float(100 * (est["lambda"] - true["lambda"]) / true["lambda"]),
            "z": {n: (est[n] - true[n]) / sig[n] for n in NAMES},
            "model": chosen,
            "seconds": time.perf_counter() - t1,
        }
    return out


def _one_thread():
    import cv2

    cv2.setNumThreads(1)


# --- driver ---------------------------------------------------------------------------------------------


@dataclass
class Config:
    cameras: tuple = CAMERAS
    blurs: tuple = BLURS
    strong_blurs: tuple = (0.8,)  # the strong-barrel lens at this blur only
    noises: tuple = NOISES
    images: int = 5
    captures: int = 32
    supersample: int = 4  # (a), the renderer's default (module docstring)
    supersample_cal: int = 4  # (b), (c)
    planar_views: int = 10
    placements: int = 2
    workers: int = 2
    parts: str = "ac"  # "a": corners; "c": calibrations (b) and sigmas (c)
    checkpoint: str | None = None  # a pickle of the results so far, rewritten after every task


QUICK = Config(cameras=("tilt 5",), blurs=(0.8,), noises=(1.0,), images=3, captures=2, supersample=4,
               supersample_cal=4, planar_views=8, placements=2, workers=1)


def main(cfg: Config | None = None) -> dict:
    cfg = cfg or Config()
    t0 = time.perf_counter()
    cells = [(c, b, n) for c in cfg.cameras for b in (cfg.strong_blurs if "strong" in c else cfg.blurs)
             for n in cfg.noises] if "a" in cfg.parts else []
    tasks_a = [partial(corner_cell, c, b, n, cfg.images, cfg.supersample) for c, b, n in cells]
    tasks_c = [partial(calibration_case, i, cfg.supersample_cal, cfg.planar_views, cfg.placements, cfg.cameras)
               for i in range(cfg.captures if "c" in cfg.parts else 0)]
    tasks = tasks_a + tasks_c

    def result(done):
        return {"config": cfg, "cells": [d for d in done if "errors" in d], "captures": [d for d in done if "i" in d],
                "seconds": time.perf_counter() - t0}

    done = []
    if cfg.workers > 1:
        import multiprocessing as mp

        with ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("fork")) as ex:
            for d in ex.map(_run, tasks):
                done.append(d)
                _checkpoint(cfg, result(done), len(tasks))
    else:
        for t in tasks:
            done.append(t())
            _checkpoint(cfg, result(done), len(tasks))
    return result(done)


def _checkpoint(cfg: Config, res: dict, n_tasks: int) -> None:
    n = len(res["cells"]) + len(res["captures"])
    print(f"bench_images: {n}/{n_tasks} tasks, {res['seconds']:.0f} s", file=sys.stderr, flush=True)
    if cfg.checkpoint:
        import pickle

        with open(cfg.checkpoint + ".tmp", "wb") as fh:
            pickle.dump(res, fh)
        os.replace(cfg.checkpoint + ".tmp", cfg.checkpoint)


def _run(task):
    return task()


def _f(x, digits=3):
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def report(res: dict) -> str:
    """Every table of the run (markdown)."""
    return "\n".join(t for t in (report_corners(res), report_calibrations(res)) if t) + (
        f"\nTotal {res['seconds']:.0f} s with {res['config'].workers} worker(s).")


def report_corners(res: dict) -> str:
    """The header and the table of (a)."""
    cfg = res["config"]
    dets = ["sb", "classic", "tiltcal"]
    out = [f"Rendered at supersample {cfg.supersample} in (a), {cfg.supersample_cal} in (b) and (c); "
           f"{cfg.images} board poses per cell (tilted 10-45 deg), 9x6 board; strong barrel: k1 = {STRONG_K1} mm^-2, "
           f"k2 = 0 (the image corners move {strong_shift_px():.0f} px)."]
    if not res["cells"]:
        return "\n".join(out)
    out += ["", "(a) Corner error against the true projection, px: RMS (|mean|, the bias over the cell); "
            "a dash = not measured; missed images in brackets", ""]
    head = "| camera | blur (px) | noise (grey) | " + " | ".join(dets) + " | tiltcal / sb | tiltcal error / its sigma |"
    out += [head, "|" + "---|" * (head.count("|") - 1)]
    icc = {d: [] for d in dets}
    times = {d: [] for d in dets}
    for cell in res["cells"]:
        st = {d: corner_stats(cell["errors"][d]) for d in dets}
        cols = []
        for d in dets:
            s = st[d]
            miss = f" [{s['missed']} missed]" if s["missed"] else ""
            cols.append(f"{_f(s['rms'], 4)} ({_f(s['bias'], 4)}){miss}")
            icc[d].append(s["icc"])
            times[d].extend(cell["seconds"][d])
        ratio = st["tiltcal"]["rms"] / st["sb"]["rms"]
        out.append(f"| {cell['camera']} | {cell['blur']} | {cell['noise']:g} | " + " | ".join(cols)
                   + f" | {_f(ratio, 2)} | {_f(cell['z_rms'], 2)} |")
    out += ["", "Median time per image: " + ", ".join(f"{d} {1000 * np.median(times[d]):.0f} ms" for d in dets)
            + " (tiltcal: the sector-based search it starts from included)"
            + "; intra-image correlation of the corner errors (median over cells; 0 = independent corners, "
            "1 = one shift per image): " + ", ".join(f"{d} {np.nanmedian(icc[d]):.2f}" for d in dets), ""]
    return "\n".join(out)


def _fits(caps, method):
    return [c["results"][method] for c in caps if isinstance(c["results"].get(method), dict)]


def report_calibrations(res: dict) -> str:
    """The tables of (b) and (c)."""
    cfg, caps, out = res["config"], res["captures"], []
    if not caps:
        return ""
    kinds = sorted({c["kind"] for c in caps}, key=lambda k: k != "planar")
    groups = [(k, cam) for k in kinds for cam in cfg.cameras
              if any(c["kind"] == k and c["camera"] == cam for c in caps)]
    methods = [m for m in METHODS if any(isinstance(c["results"].get(m), dict) for c in caps)]
    n_planar = sum(c["kind"] == "planar" for c in caps)
    out += [f"(b) Calibration from detected corners: {n_planar} planar captures ({cfg.planar_views} poses), "
            f"{len(caps) - n_planar} 2.5-D ones ({cfg.placements} placements x 4 depths), blur {CAPTURE_BLUR} px, "
            f"noise {CAPTURE_NOISE:g} grey levels. RMS over the captures of each group; refusals in brackets.", ""]
    for key, title, digits in (("centre_px", "centre error |(u0, v0) - truth|, px", 3),
                               ("tilt_deg", "tilt error (angle between the sensor normals), deg", 4),
                               ("f_pct", "focal length error, %", 4)):
        out += [f"{title}:", "", "| capture | camera | n | " + " | ".join(methods) + " |",
                "|---|---|---|" + "---|" * len(methods)]
        for k, cam in groups + [(k, None) for k in kinds]:
            sel = [c for c in caps if c["kind"] == k and (cam is None or c["camera"] == cam)]
            cols = []
            for m in methods:
                vals = [c["results"][m][key] for c in sel if isinstance(c["results"].get(m), dict)]
                bad = sum(1 for c in sel if isinstance(c["results"].get(m), str))
                cols.append(_f(float(np.sqrt(np.mean(np.square(vals)))) if vals else np.nan, digits)
                            + (f" [{bad}]" if bad else ""))
            out.append(f"| {k} | {cam or '**all**'} | {len(sel)} | " + " | ".join(cols) + " |")
        out.append("")
    out += ["(c) Sigma honesty: RMS over the captures of (estimate - truth) / reported sigma (1 = honest; "
            "tiltcal's target 0.8-1.25):", "",
            "| method | captures | n | " + " | ".join(NAMES) + " |", "|---|---|---|" + "---|" * len(NAMES)]
    for m in methods:
        for k in kinds + ["all"]:
            sel = [c["results"][m] for c in caps
                   if (k == "all" or c["kind"] == k) and isinstance(c["results"].get(m), dict)]
            if not sel:
                continue
            z = np.array([[r["z"][n] for n in NAMES] for r in sel], float)
            cols = [_f(float(np.sqrt(np.nanmean(z[:, j] ** 2))) if np.any(np.isfinite(z[:, j])) else np.nan, 2)
                    for j in range(len(NAMES))]
            out.append(f"| {m} | {k} | {len(sel)} | " + " | ".join(cols) + " |")
    auto = [c["results"][METHODS[1]]["model"] for c in caps if isinstance(c["results"].get(METHODS[1]), dict)]
    if auto:
        from collections import Counter

        out += ["", "auto chose: " + ", ".join(f"{m} {n}" for m, n in Counter(auto).most_common())]
    cr = {d: [c["corner_rms"][d] for c in caps if d in c["corner_rms"]] for d in ("sb", "tiltcal")}
    out += ["", "Corner RMS in the captures (median over captures): "
            + ", ".join(f"{d} {np.median(v):.4f} px" for d, v in cr.items() if v)
            + "; largest over smallest per-image corner RMS in a capture (median over captures): "
            + ", ".join(f"{d} {np.median([c['image_rms_spread'][d] for c in caps if d in c['image_rms_spread']]):.2f}"
                        for d, v in cr.items() if v) + ".",
            f"Render {np.median([c['render_s'] / c['images'] for c in caps]):.2f} s per image (median); "
            "calibration time (median): " + ", ".join(
                f"{m} {np.median([r['seconds'] for r in _fits(caps, m)]):.2f} s" for m in methods) + "."]
    for k in kinds:
        sel = [c for c in caps if c["kind"] == k]
        ratio = {}
        for key in ("centre_px", "tilt_deg"):
            ours = [c["results"][METHODS[0]][key] for c in sel if isinstance(c["results"].get(METHODS[0]), dict)]
            ref = [c["results"][METHODS[3]][key] for c in sel if isinstance(c["results"].get(METHODS[3]), dict)]
            if ours and ref:
                ratio[key] = np.sqrt(np.mean(np.square(ours))) / np.sqrt(np.mean(np.square(ref)))
        if ratio:
            out.append(f"{k}: {METHODS[0]} over {METHODS[3]} (RMS over the captures; target <= 0.5): "
                       + ", ".join(f"{key.split('_')[0]} {v:.2f}" for key, v in ratio.items()) + ".")
    errors = sorted({r for c in caps for r in c["results"].values() if isinstance(r, str)})
    if errors:
        out += ["", "Failures: " + "; ".join(errors[:5])]
    return "\n".join(out)


def parse(argv) -> Config:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a small seeded run (about a minute)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--supersample", type=int, default=None,
                   help="render on a grid this many times finer than the pixels in (a)")
    p.add_argument("--supersample-cal", type=int, default=None, help="the same in (b) and (c)")
    p.add_argument("--captures", type=int, default=None)
    p.add_argument("--images", type=int, default=None, help="board poses per cell of (a)")
    p.add_argument("--parts", default=None, help="a: corner tables; c: calibration and sigma tables (default ac)")
    p.add_argument("--checkpoint", default=None, help="pickle the results so far to this file after every task")
    p.add_argument("--report", default=None, metavar="PICKLE", help="print the tables of a checkpoint and exit")
    a = p.parse_args(argv)
    if a.report:
        import pickle

        with open(a.report, "rb") as fh:
            print(report(pickle.load(fh)))
        raise SystemExit(0)
    cfg = QUICK if a.quick else Config()
    for k in ("workers", "supersample", "supersample_cal", "captures", "images", "parts", "checkpoint"):
        if getattr(a, k) is not None:
            cfg = replace(cfg, **{k: getattr(a, k)})
    return cfg


if __name__ == "__main__":
    print(report(main(parse(sys.argv[1:]))))
