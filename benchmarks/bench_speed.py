"""Speed and memory against OpenCV, side by side in one run (issues 10 and 24).

1. Library call, ``tiltcal.calibrate`` three ways against ``cv2.calibrateCamera(CALIB_TILTED_MODEL)`` (the
   paper's model, from a nominal guess: ``opencv_calibrate.py``) on the same arrays: the default (``auto``: the
   model choice, the tilt evidence, the verdict and the uncertainty), ``k2+tilt`` with its tilt evidence and
   ``k2+tilt`` without; planar 9x6 boards at 10, 50, 200 and 1,000 views (the paper's tilted camera, 0.1 px
   noise) and the 11-view 2.5-D set. Runs alternate (default, named, named without evidence, OpenCV, ...);
   medians and the min-max range.
2. Points: 11 2.5-D views with 5x5 to 38x38 corners a plane, ``k2+tilt`` without evidence against OpenCV.
3. Whole process, ``tiltcal calibrate`` (default and ``--model k2+tilt``) against ``opencv_calibrate.py``
   (numpy reads the CSV), on the 11-view 2.5-D CSV and a 12-view planar CSV, from the installed ``tiltcal``
   (run ``pip install .``): the first run of each command (cold: nothing of it in memory yet) and the
   median of the next ones (warm).
4. Detection per image: ``tiltcal.images.detect.detect_images`` (the default: the sector-based detector
   with its accuracy and exhaustive flags, the saddle refinement) against OpenCV's
   ``findChessboardCornersSB`` (default flags) then ``cornerSubPix`` (11 x 11), on OpenCV's 13 sample images
   (``tests/data/opencv_left``), alternating.
5. Peak memory (VmHWM) of ``tiltcal calibrate`` on 1,000 planar and 1,000 2.5-D views, fresh processes.
``plot`` draws time against views and against points, log-log (``docs/figures/speed.png``).
``python benchmarks/bench_speed.py render``: seconds per rendered checkerboard image and for ``tiltcal report`` of
1,000 views (:func:`render_and_report`).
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
IMAGES = HERE.parent / "tests" / "data" / "opencv_left" / "images"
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


# the library call three ways: everything the default judges, the named model with its evidence, and without
CONFIGS = {"default": {}, "k2+tilt": {"model": "k2+tilt"}, "k2+tilt, no evidence": {"model": "k2+tilt",
                                                                                   "tilt_evidence": False}}


def _library(d, options=CONFIGS["k2+tilt, no evidence"]):
    return calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), SIZE, **options)


def _opencv(d):
    return opencv_calibrate(d.points_w, d.pixels, d.view, 0.01, 0.01, *SIZE, 8.0)


def side_by_side(ours, ref, repeats: int) -> dict:
    """Alternating timed runs of two callables: medians and ranges (s)."""
    out = alternating({"ours": ours, "ref": ref}, repeats)
    return {"ours": out["ours"], "ours_range": out["ours_range"], "ref": out["ref"], "ref_range": out["ref_range"]}


def alternating(calls: dict, repeats: int) -> dict:
    """Each callable of ``calls`` in turn, ``repeats`` rounds: ``{name_first: the first run, name: the median of the
    others, name_range: their min and max}`` (s; with one round, that run's time for all three)."""
    times: dict = {k: [] for k in calls}
    for _ in range(repeats):
        for name, f in calls.items():
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    out: dict = {}
    for name, t in times.items():
        warm = t[1:] or t  # the first run warms caches and imports: it is the cold figure, not a warm one
        out[name], out[f"{name}_range"], out[f"{name}_first"] = statistics.median(warm), (min(warm), max(warm)), t[0]
    return out


def _opencv_detect(files) -> None:
    import cv2

    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    for f in files:
        gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCornersSB(gray, (9, 6))
        if ok:
            cv2.cornerSubPix(gray, c, (11, 11), (-1, -1), criteria)


def detection(repeats: int, n_images: int | None = None) -> dict:
    """Seconds per image, ``detect_images`` (default) against OpenCV's SB + cornerSubPix, alternating."""
    from tiltcal.images.detect import detect_images

    files = sorted(IMAGES.glob("*.jpg"))[:n_images]
    r = alternating({"ours": lambda: detect_images(files, (9, 6), progress=False),
                     "ref": lambda: _opencv_detect(files)}, repeats)
    per = {k: (v / len(files) if not k.endswith("_range") else tuple(x / len(files) for x in v)) for k, v in r.items()}
    return {"images": len(files), **per}


def _write(d, path: Path) -> Path:
    write_points_csv(path, [str(i) for i in range(len(d.poses))], d.view, d.points_w, d.pixels)
    return path


def _commands(csv: Path, out: Path):
    """The default ``tiltcal calibrate`` of ``csv`` and the OpenCV script's command."""
    tiltcal_exe = str(Path(sys.executable).with_name("tiltcal"))
    ours = [tiltcal_exe, "calibrate", str(csv), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480",
            "-o", str(out)]
    ref = [sys.executable, str(HERE / "opencv_calibrate.py"), str(csv), "0.01", "0.01", "640", "480", "8.0"]
    return ours, ref


def _run(cmd) -> None:
    subprocess.run(cmd, check=True, capture_output=True)


def peak_mb(cmd) -> tuple[float, int]:
    """Peak resident memory (MB) and exit code of a command, sampled from /proc."""
    out = subprocess.run([sys.executable, "-c", PEAK, *cmd], check=True, capture_output=True, text=True)
    mb, code = out.stdout.split()
    return float(mb), int(code)


def main(views=VIEWS, corners=CORNERS, repeats: int = 5, process_repeats: int = 7, memory_views: int = 1000,
         detect_repeats: int = 3, detect_images: int | None = None, full_25d: bool = True) -> dict:
    """Every table (module docstring); ``full_25d=False`` (the tests' miniature) leaves out the 11-view 2.5-D set."""
    res: dict = {"views": [], "points": [], "process": {}, "memory": {}}
    sets = [(f"{n}", planar(n)) for n in views] + ([("11-view 2.5-D", dataset(19))] if full_25d else [])
    for name, d in sets:
        calls = {k: (lambda d=d, o=o: _library(d, o)) for k, o in CONFIGS.items()}
        calls["ref"] = lambda d=d: _opencv(d)
        r = alternating(calls, (repeats if len(d.pixels) < 50_000 else 3) + 1)  # and a first, warming run
        res["views"].append({"data": name, "views": len(d.poses), "points": len(d.pixels), **r,
                             "ours": r["k2+tilt, no evidence"], "ours_range": r["k2+tilt, no evidence_range"]})
    for c in corners:
        d = dataset(c)
        r = side_by_side(lambda d=d: _library(d), lambda d=d: _opencv(d), repeats + 1)
        res["points"].append({"corners": c, "points": len(d.pixels), **r})
    if not process_repeats:  # the library's tables alone
        return res
    with tempfile.TemporaryDirectory() as tmp:
        for name, d in (("11-view 2.5-D", dataset(19)),) * full_25d + (("12 planar views", planar(12)),):
            default, ref = _commands(_write(d, Path(tmp) / "p.csv"), Path(tmp) / "c.json")
            named = [*default, "--model", "k2+tilt"]
            r = alternating({"default": lambda c=default: _run(c), "k2+tilt": lambda c=named: _run(c),
                             "ref": lambda c=ref: _run(c)}, process_repeats + 1)
            res["process"][name] = {"points": len(d.pixels), **r}
        for name, d in ((f"{memory_views} planar views", planar(memory_views)),
                        (f"{memory_views} 2.5-D views", dataset(6, n_views=memory_views))):
            ours, _ = _commands(_write(d, Path(tmp) / "m.csv"), Path(tmp) / "m.json")
            ours = [*ours, "--model", "k2+tilt", "--no-tilt-evidence"]
            t0 = time.perf_counter()
            mb, code = peak_mb(ours)
            res["memory"][name] = {"points": len(d.pixels), "peak_mb": mb, "seconds": time.perf_counter() - t0,
                                   "exit": code}
    res["detect"] = detection(detect_repeats, detect_images)
    return res


def _span(r, key) -> str:
    lo, hi = r[f"{key}_range"]
    return f"{r[key]:.3f} s ({lo:.3f}-{hi:.3f})"


def _ratio(r, key, ref="ref") -> str:
    return f"{r[key] / r[ref]:.2f}"


def report(res: dict) -> str:
    lines = [
        "Library call (planar 9x6 boards through the paper's camera, 0.1 px noise, and the 11-view 2.5-D set); "
        "medians of alternating runs (range), ratio to OpenCV:",
        "",
        "| data | points | default | ratio | `k2+tilt` | ratio | `k2+tilt`, no evidence | ratio | "
        "`cv2.calibrateCamera` |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [f"| {r['data'] + ' views' if r['data'].isdigit() else r['data']} | {r['points']} | "
              f"{_span(r, 'default')} | {_ratio(r, 'default')} | {_span(r, 'k2+tilt')} | {_ratio(r, 'k2+tilt')} | "
              f"{_span(r, 'k2+tilt, no evidence')} | {_ratio(r, 'k2+tilt, no evidence')} | {_span(r, 'ref')} |"
              for r in res["views"]]
    lines += ["", "Library call, 11 2.5-D views, more corners a plane (`k2+tilt`, no evidence):", "",
              "| corners a plane | points | `tiltcal.calibrate` | `cv2.calibrateCamera` | ratio |",
              "|---|---|---|---|---|"]
    lines += [f"| {r['corners']}x{r['corners']} | {r['points']} | {_span(r, 'ours')} | {_span(r, 'ref')} | "
              f"{r['ours'] / r['ref']:.2f} |" for r in res["points"]]
    lines += ["", "Whole process (`tiltcal calibrate` vs `benchmarks/opencv_calibrate.py`, numpy reads the CSV): "
              "the first run (cold) and the median of the others (warm):", "",
              "| data | points | default, cold | warm | ratio to OpenCV, cold / warm | `--model k2+tilt`, cold | "
              "warm | ratio to OpenCV, cold / warm | OpenCV script, cold | warm |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in res["process"].items():
        cells = []
        for key in ("default", "k2+tilt"):
            cells += [f"{r[key + '_first']:.3f} s", _span(r, key),
                      f"{r[key + '_first'] / r['ref_first']:.2f} / {r[key] / r['ref']:.2f}"]
        lines.append(f"| {name} | {r['points']} | {' | '.join(cells)} | {r['ref_first']:.3f} s | {_span(r, 'ref')} |")
    det = res.get("detect")
    if det:
        lines += ["", f"Detection, OpenCV's {det['images']} sample images (640 x 480), seconds per image:", "",
                  "| `detect_images` (SB with accuracy + exhaustive, saddle refinement) | OpenCV SB + cornerSubPix | "
                  "ratio |", "|---|---|---|",
                  f"| {_span(det, 'ours')} | {_span(det, 'ref')} | {det['ours'] / det['ref']:.2f} |"]
    lines += ["", "Peak memory of `tiltcal calibrate --model k2+tilt --no-tilt-evidence` (VmHWM, fresh process):", "",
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
    planar_rows = [r for r in res["views"] if r["data"].isdigit()]
    for ax, rows, key, title in ((axes[0], planar_rows, "views", "planar 9x6 boards"),
                                 (axes[1], res["points"], "points", "11 2.5-D views")):
        x = [r[key] for r in rows]
        series = [("ours", "tiltcal, k2+tilt, no evidence", "o-"), ("ref", "cv2.calibrateCamera", "s--")]
        if key == "views":
            series[:0] = [("default", "tiltcal, default (auto)", "^-"), ("k2+tilt", "tiltcal, k2+tilt", "v-")]
        for who, label, style in series:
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


def library_only(repeats: int = 3) -> str:
    """The library table alone (``python benchmarks/bench_speed.py library``): run it from two installations,
    alternately, to compare them (docs/benchmarks.md's before and after)."""
    res = main(views=VIEWS[:3], corners=(), repeats=repeats, process_repeats=0, memory_views=0, detect_repeats=0)
    return report({"views": res["views"], "points": [], "process": {}, "memory": {}})


def render_and_report(repeats: int = 3, n_images: int = 6, report_views: int = 1000) -> str:
    """Seconds per rendered 640 x 480 checkerboard image (``capture`` of ``n_images``) and for ``tiltcal report`` of
    ``report_views`` planar views (the installed command, its calibration made first): medians of ``repeats`` runs
    and their range (``python benchmarks/bench_speed.py render``)."""
    from tiltcal.sim.render import Board, capture

    render = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        capture(paper_camera(), Board(9, 6, 10.0), n_views=n_images, seed=0, progress=False)
        render.append((time.perf_counter() - t0) / n_images)
    with tempfile.TemporaryDirectory() as tmp:
        csv, cal = _write(planar(report_views), Path(tmp) / "p.csv"), Path(tmp) / "c.json"
        calibrate_cmd, _ = _commands(csv, cal)
        _run([*calibrate_cmd, "--model", "k2+tilt", "--no-tilt-evidence"])
        exe = str(Path(sys.executable).with_name("tiltcal"))
        report = []
        for k in range(repeats):
            t0 = time.perf_counter()
            _run([exe, "report", str(cal), str(csv), "-o", str(Path(tmp) / f"r{k}"), "-q"])
            report.append(time.perf_counter() - t0)
    return "\n".join([
        "| what | median | range |", "|---|---|---|",
        f"| rendering one 640 x 480 checkerboard image | {statistics.median(render):.3f} s | "
        f"{min(render):.3f}-{max(render):.3f} s |",
        f"| `tiltcal report` of {report_views:,} planar views | {statistics.median(report):.2f} s | "
        f"{min(report):.2f}-{max(report):.2f} s |",
    ])


if __name__ == "__main__" and sys.argv[1:] == ["library"]:
    print(library_only())
elif __name__ == "__main__" and sys.argv[1:] == ["render"]:
    print(render_and_report())
elif __name__ == "__main__":
    result = main()
    print(report(result))
    plot(result, HERE.parent / "docs" / "figures" / "speed.png")
