"""Speed and memory against OpenCV, side by side in one run (issue 10).

1. Library call, ``tiltcal.calibrate`` against ``cv2.calibrateCamera(CALIB_TILTED_MODEL)`` (the same
   model, from a nominal guess: ``opencv_calibrate.py``) on the same arrays: planar 9x6 boards at
   10, 50, 200 and 1,000 views (the paper's tilted camera, 0.1 px noise), and the 11-view 2.5-D set.
   Runs alternate (tiltcal, OpenCV, tiltcal, ...); medians and the min-max range.
2. Whole process, ``tiltcal calibrate`` against ``opencv_calibrate.py`` (numpy reads the CSV), on the
   11-view 2.5-D CSV and a 12-view planar CSV, from the installed ``tiltcal`` (run ``pip install .``).
3. Points: 11 2.5-D views with 5x5 to 38x38 corners a plane, both libraries.
4. Peak memory (VmHWM) of ``tiltcal calibrate`` on 1,000 planar and 1,000 2.5-D views, fresh processes.
``plot`` draws time against views and against points, log-log (``docs/figures/speed.png``).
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
from tiltcal.formats.points_csv import write_points_csv  # noqa: E402
from tiltcal.sim.simulate import multiview_dataset, paper_camera, planar_dataset  # noqa: E402
from tiltcal.solve.pipeline import calibrate  # noqa: E402

HERE = Path(__file__).parent
SIZE = (640, 480)
VIEWS = (10, 50, 200, 1000)
CORNERS = (5, 10, 19, 38)

PEAK = """
import subprocess, sys
p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
peak = 0
while p.poll() is None:
    try:
        line = next(s for s in open(f"/proc/{p.pid}/status") if s.startswith("VmHWM"))
        peak = max(peak, int(line.split()[1]))
    except (OSError, StopIteration):
        pass
    __import__("time").sleep(0.005)
print(peak / 1024.0, p.returncode)
"""


def dataset(corners: int, seed: int = 0, n_views: int = 11):
    """The 11-view 2.5-D set: the same 90 mm target, finer grids for more points."""
    pitch = 90.0 / (corners - 1)
    return multiview_dataset(paper_camera(), n_views, 0.1, seed, corners=corners, pitch_mm=pitch)


def planar(n_views: int, seed: int = 0):
    return planar_dataset(paper_camera(), n_views, 0.1, seed)


def _library(d):
    # OpenCV's model and no tests beyond it: like for like (auto's cost is measured by bench_models.py)
    return calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), SIZE, model="k2+tilt", tilt_evidence=False)


def _opencv(d):
    return opencv_calibrate(d.points_w, d.pixels, d.view, 0.01, 0.01, *SIZE, 8.0)


def side_by_side(ours, ref, repeats: int) -> dict:
    """Alternating timed runs of two callables: medians and ranges (s)."""
    a, b = [], []
    for _ in range(repeats):
        for f, out in ((ours, a), (ref, b)):
            t0 = time.perf_counter()
            f()
            out.append(time.perf_counter() - t0)
    return {"ours": statistics.median(a), "ours_range": (min(a), max(a)),
            "ref": statistics.median(b), "ref_range": (min(b), max(b))}


def _write(d, path: Path) -> Path:
    write_points_csv(path, [str(i) for i in range(len(d.poses))], d.view, d.points_w, d.pixels)
    return path


def _commands(csv: Path, out: Path):
    tiltcal_exe = str(Path(sys.executable).with_name("tiltcal"))
    ours = [tiltcal_exe, "calibrate", str(csv), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480",
            "--model", "k2+tilt", "--no-tilt-evidence", "-o", str(out)]
    ref = [sys.executable, str(HERE / "opencv_calibrate.py"), str(csv), "0.01", "0.01", "640", "480", "8.0"]
    return ours, ref


def _run(cmd) -> None:
    subprocess.run(cmd, check=True, capture_output=True)


def peak_mb(cmd) -> tuple[float, int]:
    """Peak resident memory (MB) and exit code of a command, sampled from /proc."""
    out = subprocess.run([sys.executable, "-c", PEAK, *cmd], check=True, capture_output=True, text=True)
    mb, code = out.stdout.split()
    return float(mb), int(code)


def main(views=VIEWS, corners=CORNERS, repeats: int = 5, process_repeats: int = 7, memory_views: int = 1000) -> dict:
    res: dict = {"views": [], "points": [], "process": {}, "memory": {}}
    for n in views:
        d = planar(n)
        r = side_by_side(lambda d=d: _library(d), lambda d=d: _opencv(d), repeats if n < 1000 else 3)
        res["views"].append({"views": n, "points": len(d.pixels), **r})
    for c in corners:
        d = dataset(c)
        r = side_by_side(lambda d=d: _library(d), lambda d=d: _opencv(d), repeats)
        res["points"].append({"corners": c, "points": len(d.pixels), **r})
    with tempfile.TemporaryDirectory() as tmp:
        for name, d in (("11-view 2.5-D", dataset(19)), ("12 planar views", planar(12))):
            ours, ref = _commands(_write(d, Path(tmp) / "p.csv"), Path(tmp) / "c.json")
            r = side_by_side(lambda ours=ours: _run(ours), lambda ref=ref: _run(ref), process_repeats)
            res["process"][name] = {"points": len(d.pixels), **r}
        for name, d in ((f"{memory_views} planar views", planar(memory_views)),
                        (f"{memory_views} 2.5-D views", dataset(6, n_views=memory_views))):
            ours, _ = _commands(_write(d, Path(tmp) / "m.csv"), Path(tmp) / "m.json")
            t0 = time.perf_counter()
            mb, code = peak_mb(ours)
            res["memory"][name] = {"points": len(d.pixels), "peak_mb": mb, "seconds": time.perf_counter() - t0,
                                   "exit": code}
    return res


def _span(r, key) -> str:
    lo, hi = r[f"{key}_range"]
    return f"{r[key]:.3f} s ({lo:.3f}-{hi:.3f})"


def report(res: dict) -> str:
    lines = [
        "Library call, planar 9x6 boards (paper camera, 0.1 px noise); medians of alternating runs (range):",
        "",
        "| views | points | `tiltcal.calibrate` | `cv2.calibrateCamera` | ratio |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {r['views']} | {r['points']} | {_span(r, 'ours')} | {_span(r, 'ref')} | {r['ours'] / r['ref']:.2f} |"
              for r in res["views"]]
    lines += ["", "Library call, 11 2.5-D views, more corners a plane:", "",
              "| corners a plane | points | `tiltcal.calibrate` | `cv2.calibrateCamera` | ratio |",
              "|---|---|---|---|---|"]
    lines += [f"| {r['corners']}x{r['corners']} | {r['points']} | {_span(r, 'ours')} | {_span(r, 'ref')} | "
              f"{r['ours'] / r['ref']:.2f} |" for r in res["points"]]
    lines += ["", "Whole process (`tiltcal calibrate` vs `benchmarks/opencv_calibrate.py`, numpy reads the CSV):", "",
              "| data | points | tiltcal | OpenCV script | ratio |", "|---|---|---|---|---|"]
    lines += [f"| {name} | {r['points']} | {_span(r, 'ours')} | {_span(r, 'ref')} | {r['ours'] / r['ref']:.2f} |"
              for name, r in res["process"].items()]
    lines += ["", "Peak memory of `tiltcal calibrate` (VmHWM, fresh process):", "",
              "| data | points | peak memory | wall time | exit |", "|---|---|---|---|---|"]
    lines += [f"| {name} | {r['points']} | {r['peak_mb']:.0f} MB | {r['seconds']:.1f} s | {r['exit']} |"
              for name, r in res["memory"].items()]
    return "\n".join(lines)


def plot(res: dict, path: Path) -> None:
    """Time against views and against points, log-log, both libraries."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, rows, key, title in ((axes[0], res["views"], "views", "planar 9x6 boards"),
                                 (axes[1], res["points"], "points", "11 2.5-D views")):
        x = [r[key] for r in rows]
        for who, label, style in (("ours", "tiltcal.calibrate", "o-"), ("ref", "cv2.calibrateCamera", "s--")):
            y = [r[who] for r in rows]
            err = [[r[who] - r[f"{who}_range"][0] for r in rows], [r[f"{who}_range"][1] - r[who] for r in rows]]
            ax.errorbar(x, y, yerr=err, fmt=style, label=label, capsize=3)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(key)
        ax.set_ylabel("seconds (median, min-max)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    result = main()
    print(report(result))
    plot(result, HERE.parent / "docs" / "figures" / "speed.png")
