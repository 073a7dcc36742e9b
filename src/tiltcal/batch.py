"""Fleet calibration: many cameras, one points CSV each, in parallel (:mod:`tiltcal.parallel`).

The client reads every CSV, ships the arrays to the workers and writes every result itself, so
a remote cluster needs no access to this machine's files. One camera's failure never stops the
batch: it becomes a row with ``status = error`` and its message in ``summary.csv``.

Manifest ``file,sx,sy,width,height``: per-file pixel pitch (mm) and image size (px); paths are
relative to the manifest's folder. Files not in the manifest use ``--pixel-size`` / ``--image-size``.
"""

from __future__ import annotations

import csv
import io as _io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .io import InputError, read_manifest_rows, read_points_csv, write_atomic, write_json_atomic
from .parallel import run_tasks

__all__ = ["Camera", "read_manifest", "plan_batch", "calibrate_arrays", "run_batch", "SUMMARY_COLUMNS"]

SUMMARY_COLUMNS = (
    "file",
    "status",
    "json",
    "focal_length_mm",
    "u0_px",
    "v0_px",
    "k1",
    "k2",
    "rho_deg",
    "sigma_deg",
    "rms_px",
    "n_points",
    "n_views",
    "n_outliers",
    "warnings",
    "error",
)


@dataclass(frozen=True)
class Camera:
    path: Path
    pixel_size_mm: tuple[float, float] | None
    image_size: tuple[int, int] | None


def read_manifest(path) -> dict[Path, tuple[tuple[float, float], tuple[int, int]]]:
    """``{resolved file: ((sx, sy), (width, height))}``; raises :class:`InputError` on a bad manifest."""
    p = Path(path)
    rows = read_manifest_rows(p, ("file", "sx", "sy", "width", "height"))
    out = {}
    for i, row in enumerate(rows, start=1):
        try:
            sx, sy, w, h = float(row["sx"]), float(row["sy"]), int(row["width"]), int(row["height"])
        except ValueError:
            raise InputError(f"{p}: manifest row {i}: sx, sy, width, height must be numbers") from None
        if not (sx > 0 and sy > 0 and w > 0 and h > 0 and np.isfinite([sx, sy]).all()):
            raise InputError(f"{p}: manifest row {i}: sizes must be positive")
        out[(p.parent / row["file"]).resolve()] = ((sx, sy), (w, h))
    return out


def plan_batch(inputs, pixel_size_mm=None, image_size=None, manifest=None) -> list[Camera]:
    """The cameras to calibrate: ``inputs`` plus every manifest file not among them."""
    table = read_manifest(manifest) if manifest else {}
    paths = [Path(i).resolve() for i in inputs]
    paths += [f for f in table if f not in set(paths)]
    cams = []
    for path in paths:
        px, size = table.get(path, (pixel_size_mm, image_size))
        cams.append(Camera(path, tuple(px) if px else None, tuple(size) if size else None))
    return cams


def calibrate_arrays(points_w, pixels, view, view_ids, pixel_size_mm, image_size, method: str) -> dict:
    """One camera, on a worker: the calibration JSON document (raises on failure)."""
    from .identifiability import diagnose
    from .pipeline import calibrate
    from .report import calibration_to_dict

    cal = calibrate(points_w, pixels, view, pixel_size_mm, image_size, method=method)
    warnings = diagnose(cal, points_w, pixels, view, view_ids)
    return calibration_to_dict(cal, view_ids, np.bincount(view, minlength=len(view_ids)), "residual", warnings)


def _json_names(cams: list[Camera]) -> list[str]:
    """``stem.json``, made unique when two inputs share a stem."""
    names, seen = [], {}
    for c in cams:
        n = seen.get(c.path.stem, 0)
        seen[c.path.stem] = n + 1
        names.append(f"{c.path.stem}.json" if n == 0 else f"{c.path.stem}-{n + 1}.json")
    return names


def run_batch(cams: list[Camera], out_dir, method="grac", workers=None, scheduler=None, progress=None) -> list[dict]:
    """Calibrate every camera, write ``DIR/<stem>.json`` for each success and ``DIR/summary.csv``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = _json_names(cams)
    rows: list[dict] = [{} for _ in cams]
    tasks, where = [], []
    for i, cam in enumerate(cams):
        base = {"file": str(cam.path), "status": "error", "json": ""}
        try:
            if cam.pixel_size_mm is None or cam.image_size is None:
                raise InputError("no pixel size or image size (give --pixel-size/--image-size or a manifest row)")
            pts = read_points_csv(cam.path)
        except InputError as exc:
            rows[i] = {**base, "error": str(exc)}
            continue
        tasks.append(
            (pts.points_w, pts.pixels, pts.view, list(pts.view_ids), cam.pixel_size_mm, cam.image_size, method)
        )
        where.append(i)
    results = run_tasks(calibrate_arrays, tasks, workers, scheduler, "batch", progress)
    for i, res in zip(where, results):
        base = {"file": str(cams[i].path), "status": "error", "json": ""}
        if isinstance(res, Exception):
            msg = str(res).splitlines()[0] if str(res) else type(res).__name__
            rows[i] = {**base, "error": msg}
            continue
        write_json_atomic(out / names[i], res)
        rows[i] = {
            **base,
            "status": "ok",
            "json": names[i],
            "focal_length_mm": res["focal_length_mm"],
            "u0_px": res["center_of_distortion_px"][0],
            "v0_px": res["center_of_distortion_px"][1],
            "k1": res["radial_mm"][0],
            "k2": res["radial_mm"][1],
            "rho_deg": res["tilt_deg"]["rho"],
            "sigma_deg": res["tilt_deg"]["sigma"],
            "rms_px": res["rms_px"],
            "n_points": res["n_points"],
            "n_views": len(res["views"]),
            "n_outliers": res["n_outliers"],
            "warnings": " | ".join(w["code"] for w in res["warnings"]),
            "error": "",
        }
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, restval="", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_atomic(out / "summary.csv", buf.getvalue())
    return rows
