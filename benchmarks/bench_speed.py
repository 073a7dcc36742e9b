"""Speed against OpenCV, side by side in one run (issue 2, item 7).

1. Whole process: ``tiltcal calibrate`` against ``opencv_calibrate.py`` (OpenCV calibrateCamera with
   CALIB_TILTED_MODEL from a nominal guess) on the same 11-view 2.5-D CSV of about 16,000 points.
2. Library call: ``tiltcal.calibrate`` against ``cv2.calibrateCamera`` on the same arrays.
Medians of alternating runs. Then tiltcal's time and peak memory (a fresh process each) against
the number of points: 1k, 4k, 16k, 64k.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from opencv_calibrate import opencv_calibrate  # noqa: E402
from tiltcal.io import write_points_csv  # noqa: E402
from tiltcal.pipeline import calibrate  # noqa: E402
from tiltcal.simulate import multiview_dataset, paper_camera  # noqa: E402

HERE = Path(__file__).parent
SIZE = (640, 480)


def dataset(corners: int, seed: int = 0):
    pitch = 90.0 / (corners - 1)  # the same 90 mm board, finer grids for more points
    return multiview_dataset(paper_camera(), 11, 0.1, seed, corners=corners, pitch_mm=pitch)


def _run(cmd) -> tuple[float, int]:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def peak_rss_mb(cmd) -> float:
    """Peak resident memory of a child process, MB (a fresh interpreter to measure it alone)."""
    code = (
        "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, capture_output=True); "
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    out = subprocess.run([sys.executable, "-c", code, *cmd], check=True, capture_output=True, text=True)
    return int(out.stdout.strip()) / 1024.0


def main(repeats: int = 7) -> dict:
    tiltcal_exe = str(Path(sys.executable).with_name("tiltcal"))
    res: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        data = dataset(19)
        csv = Path(tmp) / "points.csv"
        write_points_csv(csv, [str(i) for i in range(11)], data.view, data.points_w, data.pixels)
        n = len(data.pixels)
        ours = [
            tiltcal_exe,
            "calibrate",
            str(csv),
            "--pixel-size",
            "0.01",
            "0.01",
            "--image-size",
            "640",
            "480",
            "-o",
            str(Path(tmp) / "c.json"),
        ]
        ref = [sys.executable, str(HERE / "opencv_calibrate.py"), str(csv), "0.01", "0.01", "640", "480", "8.0"]
        t_ours, t_ref = [], []
        for _ in range(repeats):
            t_ours.append(_run(ours))
            t_ref.append(_run(ref))
        res["process"] = (n, statistics.median(t_ours), statistics.median(t_ref))
        l_ours, l_ref = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), SIZE)
            l_ours.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            opencv_calibrate(data.points_w, data.pixels, data.view, 0.01, 0.01, *SIZE, 8.0)
            l_ref.append(time.perf_counter() - t0)
        res["library"] = (n, statistics.median(l_ours), statistics.median(l_ref))

        scaling = []
        for corners in (5, 10, 19, 38):
            d = dataset(corners)
            p = Path(tmp) / f"p{corners}.csv"
            write_points_csv(p, [str(i) for i in range(11)], d.view, d.points_w, d.pixels)
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), SIZE)
                times.append(time.perf_counter() - t0)
            cmd = [tiltcal_exe, "calibrate", str(p), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]
            scaling.append((len(d.pixels), statistics.median(times), peak_rss_mb(cmd)))
        res["scaling"] = scaling
    return res


def report(res: dict) -> str:
    n, a, b = res["process"]
    lines = [
        f"Speed: 11-view 2.5-D set, {n} points, paper camera, 0.1 px noise (medians of alternating runs)",
        "",
        "| what | tiltcal | OpenCV | ratio tiltcal/OpenCV |",
        "|---|---|---|---|",
        f"| whole process (`tiltcal calibrate` vs `opencv_calibrate.py`) | {a:.3f} s | {b:.3f} s | {a / b:.2f} |",
    ]
    n, a, b = res["library"]
    lines.append(
        f"| library call (`tiltcal.calibrate` vs `cv2.calibrateCamera`) | {a:.3f} s | {b:.3f} s | {a / b:.2f} |"
    )
    lines += [
        "",
        "| points | library time | time per 1k points | peak memory of `tiltcal calibrate` |",
        "|---|---|---|---|",
    ]
    for n, t, mb in res["scaling"]:
        lines.append(f"| {n} | {t:.3f} s | {1000 * t / n:.4f} s | {mb:.0f} MB |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(main()))
