"""Centre-of-distortion search: the paper's score E against the residual criterion (the default).

Same seeded trials for both: the paper's camera, 0.1 and 0.5 px noise; error of the closed-form
centre (before refinement) and wall time per search.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from tiltcal.sim.simulate import paper_dataset
from tiltcal.solve.cod import search_cod


def main(trials: int = 10, levels=(0.1, 0.5)):
    rows = []
    for noise in levels:
        for method in ("residual", "paper"):
            errs, times = [], []
            for seed in range(trials):
                d = paper_dataset(noise, seed=20_000 + seed)
                t0 = time.perf_counter()
                r = search_cod(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, method=method)
                times.append(time.perf_counter() - t0)
                errs.append(np.hypot(*(np.array(r.cod_px) - d.intrinsics.cod_px)))
            rows.append((noise, method, trials, float(np.sqrt(np.mean(np.square(errs)))), float(np.median(times))))
    return rows


def report(rows) -> str:
    lines = ["| noise px | method | trials | RMS CoD error (px) | median time |", "|---|---|---|---|---|"]
    lines += [f"| {n} | {m} | {t} | {e:.3f} | {s:.3f} s |" for n, m, t, e, s in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(main(int(sys.argv[1]) if len(sys.argv) > 1 else 10)))
