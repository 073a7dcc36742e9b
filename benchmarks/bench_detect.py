"""Corner detectors on rendered images with known corners (issue 4): which one to use by default.

8 planar poses of a 9x6 board (10 mm squares) through the paper's tilted camera, rendered with 3x3
supersampling, at three lens blurs, 1.5 grey levels of noise. RMS of the 2-D corner error against
the true projection, and the median detection time per image.
"""

from __future__ import annotations

import time

import numpy as np

from tiltcal.camera import project
from tiltcal.detect import DETECTORS, detect_corners
from tiltcal.render import Board, capture
from tiltcal.simulate import paper_camera


def main(blurs=(0.4, 0.8, 1.2), n_views: int = 8) -> list[tuple]:
    cam, board = paper_camera(), Board(9, 6, 10.0)
    rows = []
    for blur in blurs:
        shots = capture(cam, board, kind="planar", n_views=n_views, blur_px=blur, seed=7)
        for method in DETECTORS:
            err, times, missed = [], [], 0
            for s in shots:
                t0 = time.perf_counter()
                c = detect_corners(s.image, (9, 6), method)
                times.append(time.perf_counter() - t0)
                if c is None:
                    missed += 1
                    continue
                err.append(c - project(cam, s.pose, board.corners()))
            e = np.vstack(err)
            rows.append((blur, method, float(np.sqrt(np.mean(np.sum(e**2, axis=1)))), missed, float(np.median(times))))
    return rows


def report(rows) -> str:
    lines = [
        "| blur (px) | detector | RMS corner error (px) | missed | median time per image |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {b} | {m} | {e:.4f} | {n} | {t * 1000:.0f} ms |" for b, m, e, n, t in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(main()))
