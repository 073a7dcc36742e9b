"""Issue 3 benchmarks: the noise sweep's wall time on 1 and 2 workers, batch throughput on 1 and 2.

Both include starting the local dask cluster, as a user running the command would see it.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tiltcal.fleet.batch import plan_batch, run_batch
from tiltcal.formats.points_csv import write_points_csv
from tiltcal.sim.experiments import noise_sweep, parse_levels
from tiltcal.sim.simulate import multiview_dataset, random_camera


def main(trials: int = 100, levels: str = "0.05:1.0:0.05", cameras: int = 60, workers_tried=(1, 2)) -> dict:
    res = {"sweep": [], "batch": []}
    lv = parse_levels(levels)
    for workers in workers_tried:
        t0 = time.perf_counter()
        noise_sweep(lv, trials, 0, workers=workers, progress=False)
        res["sweep"].append((workers, trials, len(lv), time.perf_counter() - t0))
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for i in range(cameras):
            cam = random_camera(np.random.default_rng(i), max_tilt_deg=5)
            d = multiview_dataset(cam, n_views=5, noise_px=0.1, seed=i, corners=15)
            files.append(Path(tmp) / f"cam{i:03d}.csv")
            write_points_csv(files[-1], [str(v) for v in range(5)], d.view, d.points_w, d.pixels)
        n_points = len(d.pixels)
        for workers in workers_tried:
            t0 = time.perf_counter()
            rows = run_batch(
                plan_batch(files, (0.01, 0.01), (640, 480)),
                Path(tmp) / f"out{workers}",
                workers=workers,
                progress=False,
            )
            dt = time.perf_counter() - t0
            res["batch"].append((workers, cameras, n_points, dt, sum(r["status"] == "ok" for r in rows)))
    return res


def report(res: dict) -> str:
    lines = ["| noise sweep | workers | wall time | speed-up |", "|---|---|---|---|"]
    base = res["sweep"][0][3]
    for w, t, n, dt in res["sweep"]:
        lines.append(f"| {t} trials x {n} levels | {w} | {dt:.1f} s | {base / dt:.2f} |")
    lines += ["", "| batch | workers | wall time | cameras per second | calibrated |", "|---|---|---|---|---|"]
    for w, c, n, dt, ok in res["batch"]:
        lines.append(f"| {c} cameras x 5 views (~{n} points each) | {w} | {dt:.1f} s | {c / dt:.1f} | {ok}/{c} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(main(*(int(a) for a in sys.argv[1:2]))))
