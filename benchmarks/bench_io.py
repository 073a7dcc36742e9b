"""Reading a 1,000,000-row points CSV: tiltcal against numpy.loadtxt, time and peak memory (issues 5 and 10).

Both readers read the same file, each run in a fresh process, alternating (tiltcal, numpy, tiltcal,
...) so that a slow spell of the machine hits both. numpy reads what a numpy user would: every
column as a float, the labels being integers (``np.loadtxt(path, delimiter=",", skiprows=1)``);
tiltcal also checks every row and maps the labels to view indices.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

# VmHWM (this process's own peak), not ru_maxrss, which Linux carries over exec from the parent
CODE = """
import sys, time
import numpy as np
from tiltcal.formats.points_csv import read_points_csv
read = {
    "tiltcal": read_points_csv,
    "numpy": lambda path: np.loadtxt(path, delimiter=",", skiprows=1),
    "none": lambda path: None,
}[sys.argv[1]]
t0 = time.perf_counter()
read(sys.argv[2])
dt = time.perf_counter() - t0
hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(dt, int(hwm.split()[1]) / 1024.0)
"""
READERS = ("tiltcal", "numpy")


def write_points(path: Path, rows: int) -> None:
    """A points CSV of ``rows`` rows: 20 views, 6 decimals (about 56 bytes a row)."""
    rng = np.random.default_rng(0)
    with path.open("w") as fh:
        fh.write("view,X,Y,Z,u,v\n")
        for start in range(0, rows, 100_000):
            n = min(100_000, rows - start)
            a = np.column_stack([rng.integers(0, 20, n), rng.uniform(0, 300, (n, 3)), rng.uniform(0, 640, (n, 2))])
            np.savetxt(fh, a, fmt=["%d", "%.6f", "%.6f", "%.6f", "%.6f", "%.6f"], delimiter=",")


def run(reader: str, path: Path) -> tuple[float, float]:
    """Seconds and peak memory (MB) of ``reader`` reading ``path`` in a fresh process."""
    out = subprocess.run([sys.executable, "-c", CODE, reader, str(path)], capture_output=True, text=True, check=True)
    dt, peak = (float(v) for v in out.stdout.split())
    return dt, peak


def _summary(samples: list[float]) -> dict:
    """The median, min and max of ``samples``."""
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples)}


def main(rows: int = 1_000_000, runs: int = 3) -> dict:
    """Time and peak memory of each reader, ``runs`` fresh processes each, alternating.

    Returns
    -------
    dict
        ``rows``, ``file_mb``, ``arrays_mb`` (tiltcal's output arrays), ``baseline_mb`` (the
        interpreter, numpy and tiltcal alone), ``peak_mb`` and ``seconds`` (tiltcal's medians), and
        per reader ``readers[name] = {"seconds": {...}, "peak_mb": {...}}`` with median, min and max.
    """
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.csv"
        write_points(path, rows)
        samples = {name: [] for name in READERS}
        for _ in range(runs):
            for name in READERS:
                samples[name].append(run(name, path))
        baseline = run("none", path)[1]
        file_mb = path.stat().st_size / 1e6
    readers = {
        name: {"seconds": _summary([t for t, _ in got]), "peak_mb": _summary([m for _, m in got])}
        for name, got in samples.items()
    }
    return {
        "rows": rows,
        "file_mb": file_mb,
        "arrays_mb": rows * (5 * 8 + 8) / 1e6,
        "baseline_mb": baseline,
        "seconds": readers["tiltcal"]["seconds"]["median"],
        "peak_mb": readers["tiltcal"]["peak_mb"]["median"],
        "runs": runs,
        "readers": readers,
    }


def _cell(s: dict, fmt: str, unit: str) -> str:
    """``median unit (min-max)``."""
    return f"{s['median']:{fmt}} {unit} ({s['min']:{fmt}}-{s['max']:{fmt}})"


def report(r: dict) -> str:
    """A Markdown table, a row per reader: median (min-max) time and peak memory over the runs."""
    calls = {
        "tiltcal": "`tiltcal.formats.points_csv.read_points_csv`",
        "numpy": '`numpy.loadtxt(path, delimiter=",", skiprows=1)`',
    }
    arrays = {"tiltcal": r["arrays_mb"], "numpy": r["rows"] * 6 * 8 / 1e6}  # numpy: six float columns
    lines = [
        f"| reader | rows | file | read time, median (min-max) of {r['runs']} | peak memory (process) "
        "| of which arrays | interpreter + numpy alone |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in r["readers"].items():
        lines.append(
            f"| {calls[name]} | {r['rows']:,} | {r['file_mb']:.0f} MB | {_cell(s['seconds'], '.2f', 's')} "
            f"| {_cell(s['peak_mb'], '.0f', 'MB')} | {arrays[name]:.0f} MB | {r['baseline_mb']:.0f} MB |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(main()))
