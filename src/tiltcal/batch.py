"""Fleet calibration: many cameras, one points CSV each, in parallel (:mod:`tiltcal.parallel`).

The client reads every CSV, ships the arrays to the workers and writes every result itself, so
a remote cluster needs no access to this machine's files. One camera's failure never stops the
batch: it becomes a row with ``status = error`` and its message in ``summary.csv``.

Manifest ``file,sx,sy,width,height``: per-file pixel pitch (mm) and image size (px); paths are
relative to the manifest's folder. Files not in the manifest use the batch's default sizes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .atomic import write_json, write_text
from .calibration_file import CalibrationFile
from .io import InputError, make_output_dir, read_manifest_rows, read_points_csv, rows_to_csv
from .parallel import run_tasks
from .pipeline import CalibrationOptions

__all__ = [
    "Camera",
    "read_manifest",
    "plan_batch",
    "calibrate_arrays",
    "json_names",
    "summary_row",
    "run_batch",
    "SUMMARY_COLUMNS",
]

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
    "length_unit",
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


def calibrate_arrays(
    points_w, pixels, view, view_ids, pixel_size_mm, image_size, options: CalibrationOptions
) -> CalibrationFile:
    """One camera, on a worker: what its calibration JSON holds (raises on failure)."""
    from .pipeline import calibrate

    cal = calibrate(points_w, pixels, view, pixel_size_mm, image_size, view_ids=view_ids, **asdict(options))
    return cal.to_file()


def json_names(cams: list[Camera]) -> list[str]:
    """``stem.json`` per camera, unique within the batch (``stem-2.json``... when names collide)."""
    names: list[str] = []
    taken: set[str] = set()
    for c in cams:
        name, n = f"{c.path.stem}.json", 1
        while name in taken:
            n += 1
            name = f"{c.path.stem}-{n}.json"
        taken.add(name)
        names.append(name)
    return names


def summary_row(cf: CalibrationFile) -> dict:
    """The ``summary.csv`` columns of a calibrated camera (angles in degrees)."""
    intr = cf.intrinsics
    return {
        "status": "ok",
        "focal_length_mm": intr.focal_length_mm,
        "u0_px": intr.cod_px[0],
        "v0_px": intr.cod_px[1],
        "k1": intr.k1,
        "k2": intr.k2,
        "rho_deg": float(np.degrees(intr.rho)),
        "sigma_deg": float(np.degrees(intr.sigma)),
        "rms_px": cf.rms_px,
        "n_points": cf.n_points,
        "n_views": len(cf.views),
        "n_outliers": len(cf.outliers),
        "warnings": " | ".join(w["code"] for w in cf.warnings),
        "error": "",
        "length_unit": cf.length_unit,
    }


def run_batch(
    cams: list[Camera],
    out_dir,
    options: CalibrationOptions | None = None,
    workers=None,
    scheduler=None,
    progress=None,
) -> list[dict]:
    """Calibrate every camera, write ``DIR/<stem>.json`` for each success and ``DIR/summary.csv``.

    ``options`` are :func:`~tiltcal.pipeline.calibrate`'s choices, the same for every camera (default:
    its defaults). Returns the summary rows (``SUMMARY_COLUMNS``), in the order of ``cams``.
    """
    options = options or CalibrationOptions()
    out = make_output_dir(out_dir)
    names = json_names(cams)
    rows: list[dict] = [{"file": str(c.path), "status": "error", "json": ""} for c in cams]
    tasks, where = [], []
    for i, cam in enumerate(cams):
        try:
            if cam.pixel_size_mm is None or cam.image_size is None:
                raise InputError(f"{cam.path}: no pixel size or image size (neither in the manifest nor a default)")
            pts = read_points_csv(cam.path)
        except InputError as exc:
            rows[i]["error"] = str(exc)
            continue
        tasks.append((pts.points_w, pts.pixels, pts.view, pts.view_ids, cam.pixel_size_mm, cam.image_size, options))
        where.append(i)
    results = run_tasks(calibrate_arrays, tasks, workers, scheduler, "batch", progress)
    for i, res in zip(where, results):
        if isinstance(res, Exception):
            rows[i]["error"] = str(res).splitlines()[0] if str(res) else type(res).__name__
            continue
        write_json(out / names[i], res.to_dict())
        rows[i].update(summary_row(res), json=names[i])
    write_text(out / "summary.csv", rows_to_csv(rows, SUMMARY_COLUMNS))
    return rows
