"""Do the reported sigmas cover the errors? (issue 22.) A Monte Carlo over a panel of truths.

Every capture is a fresh seeded draw of the scene and its errors, calibrated as a user would: the library
call of ``tiltcal calibrate`` with its defaults (``model="auto"``) or a model by name. For every cell the table
gives, over the seeds, the RMS of ``z = (estimate - truth) / reported sigma`` of ``f`` (lambda), ``u0``, ``v0``,
the tilt ``rho, sigma``, ``k1`` and the three angles of each view's camera orientation (1 = the sigmas are
true, above 1 overconfident, below 1 too wide), the ratio of the reported projection uncertainty
(``projection_uncertainty``, frame-aligned) to the RMS actual error of the same projection
(:func:`tiltcal.solve.uncertainty.aligned_errors` of the estimate against the truth, along the map's major
axis, over the map's grid; ``proj_ratio_data`` where the data are), the captures refused and why, those whose model
held a true tilt at 0 (``tilt_dropped``, not in the tilt's RMS), and the verdicts.

The panel (issue 22): a lens with k1 -0.12, k2 0.05 (OpenCV's normalised units), f 2400 px, 1280 x 1024 px,

* truths: ``plain``; ``tilt`` (rho 3, sigma -4 deg); ``decentering`` (p1 8e-4, p2 -5e-4); ``both``; ``weak``
  (p1 2e-4, p2 -1.5e-4 and a tilt of (0.5, -0.4) deg);
* geometries: ``planar`` (15 views of an 11 x 8 board, 20 mm) and ``2.5-D`` (11 placements around a 21 x 21
  target of four depths);
* errors: ``white`` (0.1 px), ``correlated`` (plus a smooth field per image, quadratic in the image coordinates,
  of 1-3 times the noise), ``video`` (12 poses x 8 still frames that share one detector error per pose, each
  frame with 0.01 px of its own).

A cell where the model asked for by name cannot hold the truth (``k2+tilt`` on a decentered lens) is not
scored. ``python benchmarks/bench_coverage.py [seeds] [--quick]`` (default 50 seeds; ``make bench``).
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from tiltcal.model.camera import Intrinsics, Pose
from tiltcal.model.rotations import left_jacobian, matrix_to_rodrigues, rodrigues
from tiltcal.sim.simulate import board_points, look_at_pose, visible_pixels
from tiltcal.solve.pipeline import CalibrationError, calibrate
from tiltcal.solve.uncertainty import aligned_errors, grid_pixels, projection_covariance

IMAGE_SIZE = (1280, 1024)
PIXEL_MM = 0.005
LAMBDA_MM = 2400 * PIXEL_MM
NOISE_PX = 0.1
TRUTHS = {
    "plain": {},
    "tilt": {"rho": 3.0, "sigma": -4.0},
    "decentering": {"p1": 8e-4, "p2": -5e-4},
    "both": {"rho": 3.0, "sigma": -4.0, "p1": 8e-4, "p2": -5e-4},
    "weak": {"rho": 0.5, "sigma": -0.4, "p1": 2e-4, "p2": -1.5e-4},
}
GEOMETRIES = ("planar", "2.5-D")
ERRORS = ("white", "correlated", "video")
MODELS = ("auto", "k2+tilt", "k2+tangential+tilt")
SCORED = ("lambda", "u0", "v0", "rho", "sigma", "k1")


def camera(truth: str) -> Intrinsics:
    """The panel's lens, ``truth``'s tilt (deg) and decentering (OpenCV's normalised p1, p2)."""
    t = TRUTHS[truth]
    lam = LAMBDA_MM
    return Intrinsics(
        lam, (652.0, 498.0), -0.12 / lam**2, 0.05 / lam**4, np.radians(t.get("rho", 0.0)),
        np.radians(t.get("sigma", 0.0)), (PIXEL_MM, PIXEL_MM), p1=t.get("p1", 0.0) / lam, p2=t.get("p2", 0.0) / lam,
    )


@dataclass(frozen=True)
class Capture:
    points_w: np.ndarray
    pixels: np.ndarray
    view: np.ndarray
    intrinsics: Intrinsics
    poses: tuple[Pose, ...]


def _poses(rng, centre, distance, n_views, max_angle_deg=40.0, max_roll=0.5):
    out = []
    for _ in range(n_views):
        ang = np.radians(rng.uniform(5.0, max_angle_deg))
        az = rng.uniform(0, 2 * np.pi)
        direction = np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), -np.cos(ang)])
        out.append(look_at_pose(centre + distance * direction, centre, rng.uniform(-max_roll, max_roll)))
    return out


def _field(pix: np.ndarray, rng) -> np.ndarray:
    """A smooth error field over one image: quadratic in the image coordinates, RMS 1-3 times the noise."""
    x = (pix - np.array(IMAGE_SIZE) / 2) / (np.array(IMAGE_SIZE) / 2)
    basis = np.column_stack([np.ones(len(x)), x[:, 0], x[:, 1], x[:, 0] * x[:, 1], x[:, 0] ** 2, x[:, 1] ** 2])
    f = basis @ rng.normal(size=(6, 2))
    return f * rng.uniform(1.0, 3.0) * NOISE_PX / np.sqrt(np.mean(np.sum(f**2, axis=1)) / 2)


def capture(truth: str, geometry: str, errors: str, seed: int, real=None) -> Capture:
    """One seeded capture of the panel (module docstring); ``real`` maps the declared target's points (K, 3) to the
    target as it really is (bench_trust's imperfect prints), row for row."""
    rng = np.random.default_rng([seed, GEOMETRIES.index(geometry), ERRORS.index(errors), list(TRUTHS).index(truth)])
    intr = camera(truth)
    if geometry == "planar":
        gx, gy = np.meshgrid(np.arange(11) * 20.0, np.arange(8) * 20.0)
        target = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        centre = np.array([100.0, 70.0, 0.0])
        distance = LAMBDA_MM * 200.0 / (0.7 * IMAGE_SIZE[0] * PIXEL_MM)
        n_views = 15
    else:
        target = board_points(21, 5.0, (0.0, 15.0, 30.0, 45.0))
        centre = np.array([50.0, 50.0, 22.5])
        distance = 200.0 + 22.5
        n_views = 11
    actual = target if real is None else real(target)
    n_poses = 12 if errors == "video" else n_views
    frames = 8 if errors == "video" else 1
    pts, pixs, views, poses = [], [], [], []
    for k, pose in enumerate(_poses(rng, centre, distance, n_poses)):
        pix = visible_pixels(intr, pose, actual, IMAGE_SIZE, NOISE_PX, rng)  # simulate_view's, of the real target
        seen = np.isfinite(pix[:, 0])
        pw, pix = target[seen], pix[seen]
        if errors == "correlated":
            pix = pix + _field(pix, rng)
        for f in range(frames):
            still = pix + (rng.normal(0.0, 0.01, pix.shape) if frames > 1 else 0.0)
            pts.append(pw)
            pixs.append(still)
            views.append(np.full(len(pw), k * frames + f))
            poses.append(pose)
    pix = np.vstack(pixs)
    inside = (pix[:, 0] >= 0) & (pix[:, 0] <= IMAGE_SIZE[0] - 1) & (pix[:, 1] >= 0) & (pix[:, 1] <= IMAGE_SIZE[1] - 1)
    return Capture(np.vstack(pts)[inside], pix[inside], np.concatenate(views)[inside], intr, tuple(poses))


def _rotation_z(cal, truth_poses) -> np.ndarray:
    """(V, 3): each view's orientation error (the rotation taking the true frame to the estimate) over its sigma."""
    est = np.array([p.rvec for p in cal.poses])
    tru = np.array([p.rvec for p in truth_poses])
    err = matrix_to_rodrigues(rodrigues(est) @ rodrigues(tru).transpose(0, 2, 1))
    cov = cal.camera_covariance.pose[:, :3, :3]
    jl = left_jacobian(est)
    sig = np.sqrt(np.diagonal(jl @ cov @ jl.transpose(0, 2, 1), axis1=1, axis2=2))
    return err.reshape(-1, 3) / sig


def trial(args) -> dict:
    """One capture calibrated with one model: its z-scores, the projection errors and prediction, the verdict."""
    truth, geometry, errors, model, seed = args
    cap = capture(truth, geometry, errors, seed)
    try:
        cal = calibrate(cap.points_w, cap.pixels, cap.view, (PIXEL_MM, PIXEL_MM), IMAGE_SIZE, model=model)
    except CalibrationError as exc:
        return {"refused": str(exc)}
    names = cal.model.parameter_names
    sigma = dict(zip(names, cal.intrinsic_sigma))
    z = {}
    for n in SCORED:
        err = cal.intrinsics.value(n) - cap.intrinsics.value(n)
        s = sigma.get(n, 0.0)
        z[n] = float(err / s) if s > 0 else (np.nan if abs(err) < 1e-12 else np.inf)
    views = np.unique(cap.view)
    poses = tuple(cap.poses[int(v)] for v in views) if len(views) < len(cap.poses) else cap.poses
    rz = _rotation_z(cal, poses)
    _, _, grid = grid_pixels(IMAGE_SIZE, (17, 13))
    near = _near_data(grid, cap.pixels)
    err = aligned_errors(cal.intrinsics, cal.poses, cap.intrinsics, poses, grid)
    cov = projection_covariance(cal.intrinsics, cal.poses, grid, cal.fit_camera_covariance)  # the map's
    vals, vecs = np.linalg.eigh(cov)
    major = vecs[..., -1]
    ev = cal.tilt_evidence
    return {
        "z": z,
        "rot_z": rz,
        "proj_err_major": np.sum(err * major, axis=1),  # the error along the reported major axis, px
        "proj_sigma": np.sqrt(np.maximum(vals[:, -1], 0.0)),
        "proj_mahalanobis2": np.einsum("pi,pij,pj->p", err, np.linalg.pinv(cov), err),
        "near": near,
        "verdict": None if ev is None else ev.verdict,
        "model": cal.model.name,
    }


def _near_data(grid: np.ndarray, pixels: np.ndarray, radius_px: float = 48.0) -> np.ndarray:
    """The grid points within ``radius_px`` of a measured pixel: where the data are (the map's claim there)."""
    d2 = np.min(np.sum((grid[:, None, :] - pixels[None, ::7, :]) ** 2, axis=-1), axis=1)
    return d2 <= radius_px**2


def _rms(x) -> float:
    """RMS over the seeds that estimate the parameter (NaN: held at a true 0; inf: held at 0, not the truth)."""
    x = np.asarray([v for v in x if np.isfinite(v)], float)
    return float(np.sqrt(np.mean(x**2))) if len(x) else float("nan")


def cell(truth, geometry, errors, model, seeds, pool=None) -> dict:
    jobs = [(truth, geometry, errors, model, s) for s in seeds]
    results = list(pool.map(trial, jobs, chunksize=2) if pool else map(trial, jobs))
    done = [r for r in results if "z" in r]
    row = {"truth": truth, "geometry": geometry, "errors": errors, "model": model, "seeds": len(seeds),
           "refused": len(results) - len(done)}
    for n in SCORED:
        row[n if n != "lambda" else "f"] = round(_rms([r["z"][n] for r in done]), 2)
    row["tilt_dropped"] = int(sum(np.isinf(r["z"]["rho"]) or np.isinf(r["z"]["sigma"]) for r in done))
    rot = np.concatenate([r["rot_z"] for r in done]) if done else np.zeros((0, 3))
    for k, axis in enumerate("xyz"):
        row[f"frame_{axis}"] = round(_rms(rot[:, k]), 2)
    if done:
        err = np.concatenate([r["proj_err_major"] for r in done])
        pred = np.concatenate([r["proj_sigma"] for r in done])
        near = np.concatenate([r["near"] for r in done])
        row["proj_ratio"] = round(float(np.sqrt(np.mean(pred**2)) / np.sqrt(np.mean(err**2))), 2)
        row["proj_ratio_data"] = round(float(np.sqrt(np.mean(pred[near] ** 2)) / np.sqrt(np.mean(err[near] ** 2))), 2)
        mahalanobis2 = np.concatenate([r["proj_mahalanobis2"] for r in done])
        row["proj_mahal"] = round(float(np.sqrt(np.mean(mahalanobis2) / 2)), 2)
    reasons = [r["refused"][:48] for r in results if "refused" in r]
    row["refusals"] = "; ".join(f"{x} ({reasons.count(x)})" for x in sorted(set(reasons)))
    verdicts = [r["verdict"] for r in done if r["verdict"]]
    row["verdicts"] = " ".join(f"{v}:{verdicts.count(v)}" for v in sorted(set(verdicts)))
    return row


def scored(truth: str, model: str) -> bool:
    """Whether ``model`` can hold the truth (a named model without decentering cannot hold a decentered lens)."""
    return model == "auto" or "tangential" in model or not TRUTHS[truth].get("p1")


def main(n_seeds: int = 50, truths=tuple(TRUTHS), geometries=GEOMETRIES, errors=ERRORS, models=MODELS) -> list[dict]:
    rows = []
    with ProcessPoolExecutor(2) as pool:
        for g in geometries:
            for e in errors:
                for t in truths:
                    for m in models:
                        if not scored(t, m):
                            continue
                        t0 = time.perf_counter()
                        row = cell(t, g, e, m, range(n_seeds), pool)
                        row["seconds"] = round(time.perf_counter() - t0, 1)
                        print(row, file=sys.stderr, flush=True)
                        rows.append(row)
    return rows


def report(rows: list[dict]) -> str:
    from tiltcal.base.files import rows_to_markdown

    return (
        "RMS of (estimate - truth) / reported sigma over the seeds (1.00 = true sigmas; target 0.8-1.25); proj_ratio "
        "= reported projection uncertainty / RMS actual error (target 0.8-1.25):\n\n" + rows_to_markdown(_aligned(rows))
    )


def _aligned(rows: list[dict]) -> list[dict]:
    """Every row with every column (a cell whose captures were all refused has no projection figures: NaN)."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return [{k: r.get(k, float("nan")) for k in keys} for r in rows]


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    print(report(main(int(args[0]) if args else 50)))
