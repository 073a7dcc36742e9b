"""Gross outliers, tiltcal against OpenCV side by side (issue 5).

The paper's camera (one 2.5-D view, 0.1 px noise); a fraction of the points is moved by 5-30 px in
a random direction (a misdetected corner). For each fraction and seeded trial both calibrate the same
points: tiltcal with its defaults, OpenCV's calibrateCamera (CALIB_TILTED_MODEL, same parameters,
nominal guess). Error of each intrinsic in units of its Cramér-Rao bound (clean data, 0.1 px);
reported: the median over trials of the worst intrinsic, and how many outliers tiltcal found.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from opencv_calibrate import opencv_calibrate  # noqa: E402
from tiltcal.model.camera import from_opencv  # noqa: E402
from tiltcal.sim.simulate import paper_camera, paper_dataset  # noqa: E402
from tiltcal.solve.pipeline import calibrate  # noqa: E402
from tiltcal.solve.refine import cramer_rao_bound  # noqa: E402

FRACTIONS = (0.0, 0.01, 0.03, 0.05, 0.10, 0.20)


def contaminate(pixels: np.ndarray, fraction: float, rng) -> tuple[np.ndarray, np.ndarray]:
    pix = pixels.copy()
    idx = rng.choice(len(pix), int(round(fraction * len(pix))), replace=False)
    ang = rng.uniform(0, 2 * np.pi, len(idx))
    pix[idx] += rng.uniform(5, 30, len(idx))[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    np.clip(pix, 0, [639, 479], out=pix)  # a pixel outside the image is an input error, not an outlier
    return pix, idx


def main(trials: int = 20, fractions=FRACTIONS, noise_px: float = 0.1) -> list[dict]:
    truth = paper_camera()
    clean = paper_dataset(0.0)
    crlb = np.sqrt(np.diag(cramer_rao_bound(clean.points_w, clean.view, truth, clean.poses, noise_px).intrinsic))
    rows = []
    for f in fractions:
        z_ours, z_cv, found, true = [], [], [], []
        for t in range(trials):
            d = paper_dataset(noise_px, seed=30_000 + t)
            pix, idx = contaminate(d.pixels, f, np.random.default_rng(t))
            cal = calibrate(d.points_w, pix, d.view, truth.pixel_size_mm, d.image_size, model="k2+tilt")
            z_ours.append(np.abs(cal.intrinsics.vector() - truth.vector()) / crlb)
            found.append(len(np.intersect1d(cal.outliers, idx)))
            true.append(len(idx))
            _, k, dist, *_ = opencv_calibrate(d.points_w, pix, d.view, 0.01, 0.01, 640, 480, 8.0)
            dist = dist.ravel().copy()
            dist[2:12] = 0.0
            k[0, 0] = k[1, 1]
            z_cv.append(np.abs(from_opencv(k, dist, truth.pixel_size_mm).vector() - truth.vector()) / crlb)
        rows.append(
            {
                "fraction": f,
                "trials": trials,
                "tiltcal_z": float(np.median(np.max(z_ours, axis=1))),
                "opencv_z": float(np.median(np.max(z_cv, axis=1))),
                "tiltcal_z_p90": float(np.percentile(np.max(z_ours, axis=1), 90)),
                "outliers_found": int(np.sum(found)),
                "outliers_planted": int(np.sum(true)),
            }
        )
    return rows


def report(rows) -> str:
    lines = [
        "| outliers | tiltcal: worst intrinsic, median (90th pct.) | OpenCV: worst intrinsic, median | "
        "outliers found by tiltcal |",
        "|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {100 * r['fraction']:.0f} % | {r['tiltcal_z']:.2f} sigma ({r['tiltcal_z_p90']:.2f}) | "
            f"{r['opencv_z']:.1f} sigma | {r['outliers_found']} of {r['outliers_planted']} |"
        )
    return "\n".join(lines)


def plot(rows, path) -> None:
    from tiltcal.report.figures import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    x = [100 * r["fraction"] for r in rows]
    ax.semilogy(x, [max(r["tiltcal_z"], 1e-2) for r in rows], "o-", label="tiltcal (default: outliers rejected)")
    ax.semilogy(x, [r["opencv_z"] for r in rows], "s--", label="OpenCV calibrateCamera (tilted model)")
    ax.axhline(3.0, color="k", lw=0.8, ls=":", label="3 sigma (target)")
    ax.set(
        xlabel="gross outliers (% of points, moved 5-30 px)",
        ylabel="worst intrinsic error / Cramér-Rao sigma",
        title="Accuracy with outliers: the paper's camera, median of trials",
    )
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


if __name__ == "__main__":
    res = main()
    print(report(res))
    plot(res, Path(__file__).parents[1] / "docs" / "figures" / "outliers.png")
