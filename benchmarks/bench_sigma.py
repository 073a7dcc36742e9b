"""Are the reported sigmas true? (issue 9, item 3.)

Monte Carlo on the paper's camera: one 2.5-D view (docs/model.md section 7) and 11 camera placements
around the 2.5-D target (``simulate.multiview_dataset``), at 0.1, 1 and 5 px of noise. Every trial is
a fresh seeded noise draw calibrated with the defaults (outlier rejection on). For every intrinsic the
table gives the RMS over the trials of ``(estimate - truth) / reported sigma``: 1 when the reported
sigma is the true standard error, above 1 when it is overconfident (bias counts against it too).
A trial the acceptance gate refuses (exit 2) is counted, not scored.

``python benchmarks/bench_sigma.py [trials]`` (default 200; ``make bench`` runs it).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from tiltcal.model.parameters import INTRINSIC_NAMES
from tiltcal.sim.simulate import multiview_dataset, paper_camera, paper_dataset
from tiltcal.solve.pipeline import CalibrationError, calibrate

LEVELS_PX = (0.1, 1.0, 5.0)
VIEWS = (1, 11)


def _dataset(n_views: int, noise_px: float, seed: int):
    if n_views == 1:
        return paper_dataset(noise_px, seed)
    return multiview_dataset(paper_camera(), n_views, noise_px, seed)


def z_scores(n_views: int, noise_px: float, trials: int, seed0: int = 20_000) -> tuple[np.ndarray, int]:
    """``(estimate - truth) / sigma`` per trial and intrinsic, (T, 7), and the number of refused trials."""
    truth = paper_camera().vector()
    z, refused = [], 0
    for seed in range(seed0, seed0 + trials):
        d = _dataset(n_views, noise_px, seed)
        try:
            cal = calibrate(d.points_w, d.pixels, d.view, d.intrinsics.pixel_size_mm, d.image_size, model="k2+tilt")
        except CalibrationError:
            refused += 1
            continue
        z.append((cal.intrinsics.vector() - truth) / cal.intrinsic_sigma)
    return np.array(z).reshape(-1, len(INTRINSIC_NAMES)), refused


def main(trials: int = 200, views=VIEWS, levels=LEVELS_PX) -> list[dict]:
    rows = []
    for n_views in views:
        for noise in levels:
            t0 = time.perf_counter()
            z, refused = z_scores(n_views, noise, trials)
            rms = np.sqrt(np.mean(z**2, axis=0))
            row = {"views": n_views, "noise_px": noise, "trials": trials, "refused": refused}
            row.update({name: round(float(v), 2) for name, v in zip(INTRINSIC_NAMES, rms)})
            row["seconds"] = round(time.perf_counter() - t0, 1)
            rows.append(row)
    return rows


def report(rows: list[dict]) -> str:
    from tiltcal.base.files import rows_to_markdown

    return (
        "RMS of (estimate - truth) / reported sigma over the trials (1.00 = honest; 0.85-1.15 is the target):\n\n"
        + rows_to_markdown(rows)
    )


if __name__ == "__main__":
    print(report(main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)))
