"""Hypothesis selection (docs/model.md section 3, step 5): Eq. 36 alone against reprojection after the
small ``(lambda, tz, k1, k2)`` solve, on the paper's camera, 40 seeded trials per noise level.

Counts how often each rule keeps the wrong tilt sign, and the smallest ratio of the second
hypothesis' Eq. 36 residual to the best one's (how decisive Eq. 36 is).
"""

import numpy as np

from tiltcal.sim.simulate import paper_dataset
from tiltcal.solve.grac import closed_form
from tiltcal.solve.pipeline import small_solve


def main(trials: int = 40, levels=(0.1, 0.5, 1.0, 2.0)):
    rows = []
    for noise in levels:
        wrong_rf = wrong_rp = 0
        ratios = []
        for seed in range(trials):
            d = paper_dataset(noise, seed=seed)
            hyps = closed_form(d.points_w, d.pixels, d.intrinsics.cod_px, d.intrinsics.pixel_size_mm)
            one = np.zeros(len(d.points_w), int)
            rms = [small_solve(d.points_w, d.pixels, one, h.intrinsics, [h.pose]).rms_px for h in hyps]
            truth = int(np.argmin([abs(h.intrinsics.sigma - d.intrinsics.sigma) for h in hyps]))
            wrong_rf += truth != 0
            wrong_rp += truth != int(np.argmin(rms))
            if len(hyps) > 1:
                ratios.append(hyps[1].radial_residual_mm / hyps[0].radial_residual_mm)
        rows.append((noise, trials, wrong_rf, wrong_rp, min(ratios)))
    return rows


def report(rows) -> str:
    lines = [
        "| noise px | trials | Eq. 36 wrong | reprojection wrong | min Eq. 36 ratio, 2nd/best |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {n} | {t} | {a} | {b} | {r:.2f} |" for n, t, a, b, r in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(main()))
