"""Fleet calibration: many cameras, one points CSV each, in parallel (:mod:`tiltcal.base.parallel`).

The client reads every CSV, ships the arrays to the workers and writes every result itself, so
a remote cluster needs no access to this machine's files. One camera's failure never stops the
batch, and nothing that finished is lost:

- each camera's JSON is written the moment its result arrives;
- ``summary.csv`` is written (atomically) before the first task, rewritten at most every
  ``SUMMARY_EVERY_S`` seconds as results arrive, and once more at the end, whatever ended the run
  (a failed cluster, Ctrl-C), so even a killed client leaves a summary at most that far behind
  its JSON files.

Every camera's row has one ``status`` (``STATUSES``):

- ``ok``: calibrated; ``json`` names its file;
- ``error``: this camera failed, ``error`` says why: an unreadable CSV, no sizes, a failed
  calibration (:class:`~tiltcal.solve.pipeline.CalibrationError` or any other exception of the task),
  a worker that died on every attempt (:class:`~tiltcal.base.parallel.WorkerLost`), or a JSON that
  could not be written (its path is a folder, the disk is full...);
- ``unfinished``: no result, because the run stopped first: the cluster failed (``error`` holds
  its reason, the same for every such row) or the client was stopped (``error`` empty).

Manifest ``file,sx,sy,width,height``: per-file pixel pitch (mm) and image size (px); paths are
relative to the manifest's folder. Files not in the manifest use the batch's default sizes.
"""

from __future__ import annotations

import time
import unicodedata
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import check_outputs, write_json, write_text
from tiltcal.base.errors import InputError
from tiltcal.base.files import make_output_dir, read_manifest_rows, rows_to_csv
from tiltcal.base.parallel import ClusterError, run_tasks
from tiltcal.formats.calibration_file import DISTORTION_NAMES, CalibrationFile
from tiltcal.formats.points_csv import read_points_csv
from tiltcal.images.sidecar import sidecar_image_size
from tiltcal.solve.pipeline import CalibrationOptions, calibrate

__all__ = [
    "Camera",
    "read_manifest",
    "plan_batch",
    "calibrate_arrays",
    "json_names",
    "summary_row",
    "run_batch",
    "SUMMARY_COLUMNS",
    "STATUSES",
]

STATUSES = ("ok", "error", "unfinished")
SUMMARY_EVERY_S = 1.0  # summary.csv rewrites while results arrive: at most this often

# each intrinsic's one-sigma column in summary.csv, in the order and units of the value columns
SIGMA_COLUMNS = {
    "lambda": "focal_length_mm_sigma",
    "u0": "u0_px_sigma",
    "v0": "v0_px_sigma",
    "k1": "k1_sigma",
    "k2": "k2_sigma",
    "rho": "rho_deg_sigma",
    "sigma": "sigma_deg_sigma",
    **{n: f"{n}_sigma" for n in DISTORTION_NAMES[2:]},
}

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
    "model",  # the lens model, then its coefficients beyond k1, k2 (library units; 0 outside the model)
    *DISTORTION_NAMES[2:],
    "verdict",  # new in 0.3: the tilt evidence's verdict, then each value's one-sigma (0 outside the model)
    *SIGMA_COLUMNS.values(),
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
    """The cameras to calibrate: ``inputs`` plus every manifest file not among them.

    Raises :class:`InputError` when an input is given twice (by any spelling of its path).
    """
    table = read_manifest(manifest) if manifest else {}
    paths = [Path(i).resolve() for i in inputs]
    first: dict[Path, str] = {}
    for given, path in zip(inputs, paths):
        if path in first:
            raise InputError(f"{given}: given twice (as {first[path]} too): each camera is calibrated once")
        first[path] = str(given)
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
    cal = calibrate(points_w, pixels, view, pixel_size_mm, image_size, view_ids=view_ids, **asdict(options))
    return CalibrationFile.from_calibration(cal)


def _name_key(name: str) -> str:
    """What a case-insensitive, normalising file system (macOS, Windows) compares."""
    return unicodedata.normalize("NFC", name).casefold()


def json_names(cams: list[Camera]) -> list[str]:
    """A JSON file name per camera, unique within the batch even compared casefolded.

    A camera gets ``<stem>.json`` unless an earlier camera has the same stem; then the first free
    ``<stem>-2.json``, ``<stem>-3.json``... that no camera's own ``<stem>.json`` takes.
    """
    own = [f"{c.path.stem}.json" for c in cams]
    first: dict[str, int] = {}
    for i, name in enumerate(own):
        first.setdefault(_name_key(name), i)
    taken = set(first)
    names = []
    for i, c in enumerate(cams):
        name, n = own[i], 2
        if first[_name_key(name)] != i:
            while _name_key(name := f"{c.path.stem}-{n}.json") in taken:
                n += 1
            taken.add(_name_key(name))
        names.append(name)
    return names


def summary_row(cf: CalibrationFile) -> dict:
    """The ``summary.csv`` columns of a calibrated camera (angles in degrees; sigmas blank when unknown)."""
    intr = cf.intrinsics
    sigma = {} if cf.intrinsic_sigma is None else cf.uncertainty
    in_degrees = {"rho", "sigma"}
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
        "model": cf.model.name,
        **{n: intr.value(n) for n in DISTORTION_NAMES[2:]},
        "verdict": (cf.tilt_evidence or {}).get("verdict", ""),
        **{
            col: (float(np.degrees(sigma[n])) if n in in_degrees else sigma[n]) if n in sigma else ""
            for n, col in SIGMA_COLUMNS.items()
        },
    }


def _task(cam: Camera, options: CalibrationOptions) -> tuple:
    """The arguments of :func:`calibrate_arrays` for one camera; raises :class:`InputError`.

    Without an image size (neither the manifest's nor ``--image-size``) the camera's is the
    ``image_size`` of the sidecar ``tiltcal detect`` wrote beside its CSV; a size given that
    disagrees with the sidecar's is refused (:func:`tiltcal.images.sidecar.sidecar_image_size`).
    """
    if cam.pixel_size_mm is None:
        raise InputError(f"{cam.path}: no pixel size or image size (neither in the manifest nor a default)")
    pts = read_points_csv(cam.path)
    size = sidecar_image_size(cam.path, pts.view_ids, cam.image_size)
    return pts.points_w, pts.pixels, pts.view, pts.view_ids, cam.pixel_size_mm, size, options


def _finish(result, path: Path) -> dict:
    """The summary fields of a camera whose task ended; writes its JSON to ``path`` on success."""
    if isinstance(result, Exception):
        text = str(result).strip()
        return {"status": "error", "error": text.splitlines()[0] if text else type(result).__name__}
    try:
        write_json(path, result.to_dict())
    except OSError as exc:
        return {"status": "error", "error": f"cannot write {path}: {exc.strerror or exc}"}
    return {**summary_row(result), "json": path.name}


class _Summary:
    """``summary.csv`` of ``rows`` (updated in place), rewritten atomically, at most every ``SUMMARY_EVERY_S``."""

    def __init__(self, path: Path, rows: list[dict]):
        self.path, self.rows = path, rows
        self.write()

    def write(self) -> None:
        write_text(self.path, rows_to_csv(self.rows, SUMMARY_COLUMNS))
        self.written = time.monotonic()

    def refresh(self) -> None:
        if time.monotonic() - self.written >= SUMMARY_EVERY_S:
            self.write()


def run_batch(
    cams: list[Camera],
    out_dir,
    options: CalibrationOptions | None = None,
    workers=None,
    scheduler=None,
    progress=None,
    inputs=(),
) -> list[dict]:
    """Calibrate every camera, write ``DIR/<name>.json`` as each succeeds and ``DIR/summary.csv``.

    ``options`` are :func:`~tiltcal.solve.pipeline.calibrate`'s choices, the same for every camera (default:
    its defaults). Returns the summary rows (``SUMMARY_COLUMNS``), in the order of ``cams``; a
    cluster that fails leaves its cameras ``unfinished`` (never raises for it). ``inputs`` are the
    other files the batch read (its manifest): like the cameras' CSVs, no output may be one of them
    (:func:`tiltcal.base.atomic.check_outputs`, raised before anything is written). Raises
    :class:`InputError` or ``OSError`` only when ``DIR`` or ``DIR/summary.csv`` cannot be written.
    """
    options = options or CalibrationOptions()
    names = json_names(cams)
    outputs = [Path(out_dir) / n for n in [*names, "summary.csv"]]
    # never a camera's CSV or the manifest; a JSON path that is a folder is only that camera's error
    check_outputs([o for o in outputs if not o.is_dir()], [*(c.path for c in cams), *inputs], folders="created")
    out = make_output_dir(out_dir)
    rows: list[dict] = [{"file": str(c.path), "status": "unfinished", "json": "", "error": ""} for c in cams]
    tasks, where = [], []
    for i, cam in enumerate(cams):
        try:
            tasks.append(_task(cam, options))
            where.append(i)
        except InputError as exc:
            rows[i].update(status="error", error=str(exc))
    summary = _Summary(out / "summary.csv", rows)

    def arrived(k: int, result) -> None:
        i = where[k]
        rows[i].update(_finish(result, out / names[i]))
        summary.refresh()

    try:
        run_tasks(calibrate_arrays, tasks, workers, scheduler, "batch", progress, on_result=arrived)
    except ClusterError as exc:
        for row in rows:
            if row["status"] == "unfinished":
                row["error"] = str(exc)
    finally:
        summary.write()
    return rows
