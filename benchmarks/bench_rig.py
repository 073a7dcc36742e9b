"""A stereo PIV rig calibrated by tiltcal and by OpenCV's best pipeline (issue 25).

The capture: :func:`tiltcal.sim.rig.stereo_piv_rig` (two cameras at +-35 deg from a light sheet, 5 deg
Scheimpflug tilts, 50 mm lenses focused at 450 mm, a 19 x 14 checkerboard of 1.9 mm squares traversed through the
sheet in 15 poses, the last two seen by one camera only), 0.1 px noise; ``seeds`` captures.

* tiltcal: ``calibrate_rig`` (the library call of ``tiltcal rig calibrate``) with the default ``--model auto`` and
  with ``k2+tilt`` named (the truth's family).
* OpenCV: each camera by ``cv2.calibrateCamera`` with ``CALIB_TILTED_MODEL`` (k1, k2, tauX, tauY, fx = fy: the
  truth's family; every pose the camera sees), then ``cv2.stereoCalibrate`` on the poses both see (the board points
  both see) with the intrinsics fixed (``CALIB_FIX_INTRINSIC``) and refined (``CALIB_USE_INTRINSIC_GUESS``, the same
  model); per capture the better of the two against the truth (an oracle's choice: OpenCV's best case).

Figures, over the captures: the RMS error of the relative rotation (deg) and translation (mm, camera 1's centre);
the RMS z of the six relative-pose parameters against tiltcal's sigmas; the RMS 3-D error of 200 held-out points
of the measurement volume (:func:`tiltcal.sim.rig.volume_points`, 0.1 px) triangulated by tiltcal
(``triangulate_rig``) and by OpenCV (``cv2.undistortPoints``, its default iterations, then
``cv2.triangulatePoints``), and
the reported sigma's ratio to the actual error; the time of each whole rig calibration (medians and min-max); and the
Cramer-Rao bound of the relative pose (:func:`cramer_rao`), the floor no pipeline fed these points reaches below.

``python benchmarks/bench_rig.py [seeds]`` (default 50); ``make bench`` runs it.
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np

from tiltcal.model.camera import Pose
from tiltcal.model.rotations import matrix_to_rodrigues, rodrigues
from tiltcal.sim.rig import point_sets, stereo_piv_rig, volume_points
from tiltcal.solve.pipeline import CalibrationOptions
from tiltcal.solve.rig import calibrate_rig, triangulate_rig

NOISE_PX = 0.1
HELD_OUT = 200
FIX = cv2.CALIB_TILTED_MODEL | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_ASPECT_RATIO
MODELS = ("auto", "k2+tilt")


def pose_errors(rvec, tvec, truth: Pose) -> tuple[float, float, np.ndarray]:
    """Rotation error (deg), camera-centre error (mm) and the six parameter errors of a relative pose."""
    r_err = rodrigues(np.asarray(rvec, float)) @ truth.matrix.T
    angle = float(np.degrees(np.linalg.norm(matrix_to_rodrigues(r_err))))
    centre = -rodrigues(np.asarray(rvec, float)).T @ np.asarray(tvec, float)
    true_centre = -truth.matrix.T @ np.asarray(truth.tvec_mm)
    return angle, float(np.linalg.norm(centre - true_centre)), np.r_[rvec, tvec] - truth.vector()


def opencv_rig(scene):
    """OpenCV's pipeline: ``(K, D)`` per camera and ``(R, T)`` fixed and refined."""
    size = scene.image_size
    cams = []
    for d in scene.captures:
        views = np.unique(d.view)
        obj = [d.points_w[d.view == v].astype(np.float32) for v in views]
        img = [d.pixels[d.view == v].astype(np.float32) for v in views]
        _, k, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, np.zeros(14), flags=FIX)
        cams.append((k, dist))
    obj, img1, img2 = [], [], []
    a, b = scene.captures
    for v in np.intersect1d(a.view, b.view):
        pa, pb = a.points_w[a.view == v], b.points_w[b.view == v]
        key_b = {tuple(np.round(p, 6)): i for i, p in enumerate(pb)}
        pairs = [(i, key_b[tuple(np.round(p, 6))]) for i, p in enumerate(pa) if tuple(np.round(p, 6)) in key_b]
        if len(pairs) < 6:
            continue
        ia, ib = np.array(pairs).T
        obj.append(pa[ia].astype(np.float32))
        img1.append(a.pixels[a.view == v][ia].astype(np.float32))
        img2.append(b.pixels[b.view == v][ib].astype(np.float32))
    (k1, d1), (k2, d2) = cams
    out = {}
    for name, flags in (("fixed", cv2.CALIB_FIX_INTRINSIC), ("refined", cv2.CALIB_USE_INTRINSIC_GUESS | FIX)):
        res = cv2.stereoCalibrate(obj, img1, img2, k1.copy(), d1.copy(), k2.copy(), d2.copy(), size, flags=flags)
        out[name] = res[1:5], res[5], res[6]  # (K1, D1, K2, D2), R, T
    return out


def opencv_triangulate(k1, d1, k2, d2, r, t, pix1, pix2):
    n1 = cv2.undistortPoints(pix1.reshape(-1, 1, 2), k1, d1).reshape(-1, 2)
    n2 = cv2.undistortPoints(pix2.reshape(-1, 1, 2), k2, d2).reshape(-1, 2)
    x = cv2.triangulatePoints(np.eye(3, 4), np.hstack([r, t.reshape(3, 1)]), n1.T, n2.T)
    return (x[:3] / x[3]).T


def cramer_rao(rig, noise_px: float) -> tuple[float, float]:
    """The expected RMS rotation (deg) and centre (mm) errors of camera 1's rig pose that the joint least squares'
    covariance gives at the true noise: the Cramer-Rao bound of an unbiased estimator (first order, at the
    estimate), for any pipeline fed these points."""
    _, at = rig.layout
    r = slice(int(at[1]), int(at[1]) + 6)
    scale = (noise_px / np.mean(rig.noise_px)) ** 2
    cov = rig.covariance.intrinsic[r, r] * scale
    p = rig.rig_poses[1].vector()

    def centre(v):
        return -rodrigues(v[:3]).T @ v[3:]

    step = 1e-7
    jac = np.array([(centre(p + step * e) - centre(p - step * e)) / (2 * step) for e in np.eye(6)]).T
    return float(np.degrees(np.sqrt(np.trace(cov[:3, :3])))), float(np.sqrt(np.trace(jac @ cov @ jac.T)))


def one(seed: int) -> dict:
    scene = stereo_piv_rig(seed=seed, noise_px=NOISE_PX)
    truth = scene.rig_poses[1]
    rng = np.random.default_rng(10_000 + seed)
    held, pix = volume_points(scene, HELD_OUT, NOISE_PX, rng)
    both = np.all([np.isfinite(p[:, 0]) for p in pix], axis=0)
    sets = point_sets(scene)
    out = {}
    for model in MODELS:
        t0 = time.perf_counter()
        try:
            rig = calibrate_rig(sets, (scene.intrinsics[0].pixel_size_mm), [scene.image_size] * 2, scene.names,
                                CalibrationOptions(model=model))
        except Exception as exc:  # noqa: BLE001 (a refusal is an outcome)
            out[model] = {"refused": str(exc)[:120]}
            continue
        dt = time.perf_counter() - t0
        p = rig.rig_poses[1]
        angle, centre, err = pose_errors(p.rvec, p.tvec_mm, truth)
        point = np.repeat(np.arange(HELD_OUT), 2)
        camera = np.tile([0, 1], HELD_OUT)
        pixels = np.stack(pix, axis=1).reshape(-1, 2)
        keep = np.isfinite(pixels[:, 0]) & both[point]
        tri = triangulate_rig(rig.intrinsics, [c.model for c in rig.calibrations], rig.rig_poses, rig.noise_px,
                              rig.fit_covariance, point[keep], camera[keep], pixels[keep])
        e3 = np.linalg.norm(tri.points_mm[both] - held[both], axis=1)
        if model == "k2+tilt":
            out["bound"] = cramer_rao(rig, NOISE_PX)
        out[model] = {
            "time": dt, "angle": angle, "centre": centre, "z": err / rig.rig_pose_sigma(1),
            "tri": float(np.sqrt(np.mean(e3**2))), "tri_sigma": float(np.sqrt(np.mean(tri.sigma_mm[both] ** 2))),
        }
    t0 = time.perf_counter()
    cv = opencv_rig(scene)
    out["opencv_time"] = time.perf_counter() - t0
    best = None
    for name, ((k1, d1, k2, d2), r, t) in cv.items():
        angle, centre, _ = pose_errors(cv2.Rodrigues(r)[0].ravel(), t.ravel(), truth)
        x = opencv_triangulate(k1, d1, k2, d2, r, t, pix[0][both], pix[1][both])
        tri = float(np.sqrt(np.mean(np.sum((x - held[both]) ** 2, axis=1))))
        cell = {"angle": angle, "centre": centre, "tri": tri, "mode": name}
        if best is None or angle + centre / 100.0 < best["angle"] + best["centre"] / 100.0:
            best = cell
    out["opencv"] = best
    return out


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def run(seeds: int) -> list[dict]:
    """Every capture's outcomes (:func:`one`), on two workers."""
    with ProcessPoolExecutor(2) as pool:
        return list(pool.map(one, range(seeds)))


def report(runs: list[dict]) -> str:
    """The table of :func:`run`'s outcomes (Markdown)."""
    cv = [r["opencv"] for r in runs]
    cv_angle, cv_centre = rms([c["angle"] for c in cv]), rms([c["centre"] for c in cv])
    cv_tri = rms([c["tri"] for c in cv])
    cv_time = [r["opencv_time"] for r in runs]
    lines = [
        f"stereo PIV rig, {len(runs)} captures, {NOISE_PX} px. OpenCV's best (fixed "
        f"{sum(c['mode'] == 'fixed' for c in cv)}, refined {sum(c['mode'] == 'refined' for c in cv)}): rotation "
        f"{cv_angle:.4g} deg, centre {cv_centre:.4g} mm, held-out points {cv_tri:.4g} mm, time "
        f"{np.median(cv_time):.3f} s ({min(cv_time):.3f}-{max(cv_time):.3f})",
        "",
        "| tiltcal | refused | rotation error, deg (ratio to OpenCV) | centre error, mm (ratio) | RMS z of the "
        "relative pose (rx ry rz tx ty tz) | held-out points, mm (ratio) | sigma / error | time, s (ratio) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    bounds = np.array([r["bound"] for r in runs if "bound" in r])
    if len(bounds):
        b_angle, b_centre = rms(bounds[:, 0]), rms(bounds[:, 1])
        lines.insert(
            1,
            f"Cramer-Rao bound (k2+tilt's joint least squares at {NOISE_PX} px): rotation {b_angle:.4g} deg, "
            f"centre {b_centre:.4g} mm; OpenCV's best is {cv_angle / b_angle:.2f}x and "
            f"{cv_centre / b_centre:.2f}x the bound",
        )
    for model in MODELS:
        ok = [r[model] for r in runs if "refused" not in r[model]]
        refused = len(runs) - len(ok)
        if not ok:
            lines.append(f"| {model} | {refused} | | | | | | |")
            continue
        angle, centre = rms([c["angle"] for c in ok]), rms([c["centre"] for c in ok])
        z = np.sqrt(np.mean(np.square([c["z"] for c in ok]), axis=0))
        tri, tri_sigma = rms([c["tri"] for c in ok]), rms([c["tri_sigma"] for c in ok])
        times = [c["time"] for c in ok]
        speed = np.median(times) / np.median(cv_time)
        lines.append(
            f"| {model} | {refused} | {angle:.4g} ({angle / cv_angle:.2f}) | {centre:.4g} ({centre / cv_centre:.2f}) "
            f"| {' '.join(f'{v:.2f}' for v in z)} | {tri:.4g} ({tri / cv_tri:.2f}) | {tri_sigma / tri:.2f} | "
            f"{np.median(times):.2f} ({min(times):.2f}-{max(times):.2f}; {speed:.1f}x) |"
        )
    lines += [f"- {model}, seed {s} refused: {r[model]['refused']}" for model in MODELS for s, r in enumerate(runs)
              if "refused" in r[model]]
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    seeds = int(argv[0]) if argv else 50
    t0 = time.perf_counter()
    runs = run(seeds)
    print(report(runs))
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main(sys.argv[1:])
