"""Accuracy against the Cramér-Rao bound (issue 2, item 7), OpenCV side by side.

Monte Carlo on the paper's camera (one 2.5-D view, docs/model.md section 7): for each noise level,
``trials`` seeded noise draws; RMS error of every intrinsic divided by its Cramér-Rao bound
(``noise^2 (J^T J)^-1`` with the Jacobian at the truth, all poses free). OpenCV's calibrateCamera
(CALIB_TILTED_MODEL, same parameters, from a nominal guess) runs on the same draws. Also the mean
reported one-sigma over the CRLB (is the reported uncertainty honest?).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from opencv_calibrate import opencv_calibrate  # noqa: E402
from tiltcal.model.camera import INTRINSIC_NAMES, from_opencv  # noqa: E402
from tiltcal.sim.simulate import paper_camera, paper_dataset  # noqa: E402
from tiltcal.solve.pipeline import calibrate  # noqa: E402
from tiltcal.solve.refine import cramer_rao_bound  # noqa: E402


def main(trials: int = 100, levels=(0.1, 0.5)) -> dict:
    truth = paper_camera()
    clean = paper_dataset(noise_px=0.0)
    out = {}
    for noise in levels:
        crlb = np.sqrt(np.diag(cramer_rao_bound(clean.points_w, clean.view, truth, clean.poses, noise).intrinsic))
        ours, ref, sig = [], [], []
        for seed in range(trials):
            d = paper_dataset(noise_px=noise, seed=10_000 + seed)
            cal = calibrate(d.points_w, d.pixels, d.view, truth.pixel_size_mm, d.image_size, model="k2+tilt")
            ours.append(cal.intrinsics.vector() - truth.vector())
            sig.append(cal.intrinsic_sigma)
            _, k, dist, *_ = opencv_calibrate(d.points_w, d.pixels, d.view, 0.01, 0.01, 640, 480, 8.0)
            dist = dist.ravel().copy()
            dist[[2, 3, 4, 5, 6, 7, 8, 9, 10, 11]] = 0.0  # held at 0 by the flags
            k[0, 0] = k[1, 1]  # aspect ratio fixed at 1 by the flags
            ref.append(from_opencv(k, dist, truth.pixel_size_mm).vector() - truth.vector())
        out[noise] = {
            "crlb": crlb,
            "tiltcal": np.sqrt(np.mean(np.square(ours), axis=0)) / crlb,
            "opencv": np.sqrt(np.mean(np.square(ref), axis=0)) / crlb,
            "sigma_over_crlb": np.mean(sig, axis=0) / crlb,
            "spread_over_sigma": np.std(ours, axis=0) / np.mean(sig, axis=0),
            "trials": trials,
        }
    return out


def report(res: dict) -> str:
    lines = []
    for noise, r in res.items():
        lines += [
            f"Noise {noise} px, {r['trials']} trials: RMS error / Cramér-Rao bound (target <= 1.1)",
            "",
            "| intrinsic | CRLB (1 sigma) | tiltcal | OpenCV | tiltcal reported sigma / CRLB "
            "| empirical spread / reported sigma (target 0.85-1.15) |",
            "|---|---|---|---|---|---|",
        ]
        for i, name in enumerate(INTRINSIC_NAMES):
            f = np.degrees(1) if name in ("rho", "sigma") else 1.0
            unit = {"lambda": " mm", "u0": " px", "v0": " px", "k1": " mm^-2", "k2": " mm^-4"}.get(name, " deg")
            lines.append(
                f"| {name} | {r['crlb'][i] * f:.3g}{unit} | {r['tiltcal'][i]:.3f} | {r['opencv'][i]:.3f} | "
                f"{r['sigma_over_crlb'][i]:.3f} | {r['spread_over_sigma'][i]:.3f} |"
            )
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(main(int(sys.argv[1]) if len(sys.argv) > 1 else 100)))
