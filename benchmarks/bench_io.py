"""Reading a 1,000,000-row points CSV: time and peak memory, each in a fresh process (issue 5)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

# VmHWM (this process's own peak), not ru_maxrss, which Linux carries over exec from the parent
CODE = """
import sys, time
from tiltcal.io import read_points_csv
t0 = time.perf_counter()
p = read_points_csv(sys.argv[1]) if len(sys.argv) > 1 else None
dt = time.perf_counter() - t0
hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(dt, int(hwm.split()[1]) / 1024.0)
"""


def main(rows: int = 1_000_000) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.csv"
        rng = np.random.default_rng(0)
        with path.open("w") as fh:
            fh.write("view,X,Y,Z,u,v\n")
            for start in range(0, rows, 100_000):
                n = min(100_000, rows - start)
                a = np.column_stack([rng.integers(0, 20, n), rng.uniform(0, 300, (n, 3)), rng.uniform(0, 640, (n, 2))])
                np.savetxt(fh, a, fmt=["%d", "%.6f", "%.6f", "%.6f", "%.6f", "%.6f"], delimiter=",")
        base = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, check=True).stdout.split()
        out = subprocess.run([sys.executable, "-c", CODE, str(path)], capture_output=True, text=True, check=True)
        dt, peak = (float(v) for v in out.stdout.split())
        return {
            "rows": rows,
            "file_mb": path.stat().st_size / 1e6,
            "seconds": dt,
            "peak_mb": peak,
            "baseline_mb": float(base[1]),
            "arrays_mb": rows * (5 * 8 + 8) / 1e6,
        }


def report(r: dict) -> str:
    return (
        "| rows | file | read time | peak memory (process) | of which arrays | interpreter + numpy alone |\n"
        "|---|---|---|---|---|---|\n"
        f"| {r['rows']:,} | {r['file_mb']:.0f} MB | {r['seconds']:.1f} s | {r['peak_mb']:.0f} MB | "
        f"{r['arrays_mb']:.0f} MB | {r['baseline_mb']:.0f} MB |"
    )


if __name__ == "__main__":
    print(report(main()))
