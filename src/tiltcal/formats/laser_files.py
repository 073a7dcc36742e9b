"""The laser files: LASER.csv and PROFILE.csv in, PLANE.json and POINTS.csv out (docs/formats.md).

* LASER.csv, header ``view,u,v`` and an optional ``z_mm`` (any order): pixels of the laser line in
  calibration views (``view`` a label of the calibration JSON's ``views[].id``), the board surface at
  world ``Z = z_mm`` (default 0). :func:`read_laser_csv`.
* PROFILE.csv: columns ``u`` and ``v`` and any others, passed through. :func:`read_profile_csv`.
* POINTS.csv: PROFILE.csv's columns, then ``x_mm,y_mm,z_mm,sigma_mm``, in its row order.
  :func:`write_points_csv`.
* PLANE.json (:class:`PlaneFile`, schema ``tiltcal-laser-plane/1``)::

    schema          "tiltcal-laser-plane/1"
    method          "joint" | "two-step"
    plane           {normal: unit [nx, ny, nz], distance_mm}: normal . X = distance_mm for X in the camera frame
                    of the calibration JSON (OpenCV's, that of its rvec/tvec), mm
    uncertainty     {normal_deg: the normal's one-sigma direction error (RMS angle), distance_mm: one sigma},
                    the camera's uncertainty included
    rms_mm, rms_px  the laser pixels' board points' distance to the sheet (mm), and their distance to
                    the line's image (px)
    noise_px        the laser pixels' noise across the line, from the residuals
    line_correlation the factor (>= 1) by which errors correlated along the lines widen their share of the
                    covariance (tiltcal.laser.sheet.line_correlation; 1: independent)
    n_points        laser pixels used
    outlier_rows    0-based data rows of LASER.csv left out as outliers (beyond 5 sigma of their line), as the
                    calibration JSON's outliers count them
    views           [{id, n_points, rms_px, rms_mm, board_sheet_angle_deg}] the calibration views with laser pixels
    camera          {model, pixel_size_mm, image_size, intrinsics: the camera the sheet belongs with (refined by
                    "joint": laser measure uses it), calibration: the calibration JSON's intrinsics (checked)}
    covariance      {parameters: the model's intrinsics and q_x, q_y, q_z (q = normal / distance_mm, mm^-1),
                    matrix}: library units (mm, px, rad)
    two_step        {plane, uncertainty} of the two-step estimate when "joint" ran (for comparison), else null
    warnings        [{code, message}]

Each reader takes a regular file of at most ``MAX_FILE_BYTES``; a bad file is one line naming the file and
the row (numbered from 1 after the header) or the key.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import write_json, write_text
from tiltcal.base.errors import InputError, shorten
from tiltcal.base.files import is_decimal, read_csv_table, read_json_document
from tiltcal.formats.calibration_file import intrinsics_from_dict, intrinsics_to_dict
from tiltcal.formats.json_values import finite_number
from tiltcal.laser.sheet import METHODS, LaserPoints, Sheet, SheetFit
from tiltcal.model.camera import Intrinsics
from tiltcal.model.covariance import check_covariance
from tiltcal.model.parameters import LENS_PARAMETER_NAMES, lens_model

__all__ = [
    "MAX_FILE_BYTES",
    "LASER_COLUMNS",
    "POINT_COLUMNS",
    "PLANE_SCHEMA",
    "PlaneFile",
    "read_laser_csv",
    "laser_csv_text",
    "read_profile_csv",
    "write_points_csv",
]

MAX_FILE_BYTES = 1 << 30
LASER_COLUMNS = ("view", "u", "v")
POINT_COLUMNS = ("x_mm", "y_mm", "z_mm", "sigma_mm")
PLANE_SCHEMA = "tiltcal-laser-plane/1"


def _column_numbers(path: Path, rows: list[list[str]], col: int, name: str, width: int) -> np.ndarray:
    for i, r in enumerate(rows, start=1):
        if len(r) != width:
            raise InputError(f"{path}: row {i}: {len(r)} fields, expected {width} as in the header")
    cells = [r[col] for r in rows]
    try:
        values = np.array(cells, dtype=float)
    except ValueError:
        values = None
    if values is None or not np.all(np.isfinite(values)) or not all(map(is_decimal, cells)):
        for i, cell in enumerate(cells, start=1):
            if not (is_decimal(cell) and math.isfinite(float(cell))):
                raise InputError(f"{path}: row {i}: {name} = {shorten(cell)!r} is not a finite number")
    return values


def _check_in_image(path: Path, pixels: np.ndarray, image_size) -> None:
    w, h = image_size
    out = ~((pixels[:, 0] >= -0.5) & (pixels[:, 0] <= w - 0.5) & (pixels[:, 1] >= -0.5) & (pixels[:, 1] <= h - 0.5))
    if np.any(out):
        i = int(np.argmax(out))
        raise InputError(
            f"{path}: row {i + 1}: pixel ({pixels[i, 0]:.6g}, {pixels[i, 1]:.6g}) is outside the {w}x{h} image"
        )


def read_laser_csv(path: str | os.PathLike, view_ids, image_size) -> LaserPoints:
    """LASER.csv's pixels, each view a label of ``view_ids`` (the calibration's), inside the image.

    Raises :class:`~tiltcal.base.errors.InputError` naming the file and the row: a missing or unknown column, a
    number that is not finite, a label that is not a calibration view, a pixel outside the image.
    """
    p = Path(path)
    header, rows = read_csv_table(p, MAX_FILE_BYTES, "a CSV file")
    allowed = LASER_COLUMNS + ("z_mm",)
    names = set(header)
    if len(names) != len(header) or not set(LASER_COLUMNS) <= names or not names <= set(allowed):
        raise InputError(f"{p}: the header must be view,u,v or view,u,v,z_mm (got {shorten(','.join(header), 80)})")
    if not rows:
        raise InputError(f"{p}: no laser pixels (only a header)")
    col = {name: header.index(name) for name in header}
    width = len(header)
    u = _column_numbers(p, rows, col["u"], "u", width)
    v = _column_numbers(p, rows, col["v"], "v", width)
    z = _column_numbers(p, rows, col["z_mm"], "z_mm", width) if "z_mm" in col else np.zeros(len(rows))
    index = {label: k for k, label in enumerate(view_ids)}
    if len(index) != len(view_ids):
        twice = next(label for k, label in enumerate(view_ids) if index[label] != k)
        raise InputError(f"{p}: the calibration has two views labelled {shorten(twice)!r}: which board is theirs?")
    labels = [r[col["view"]].strip() for r in rows]
    view = np.array([index.get(label, -1) for label in labels], int)
    if np.any(view < 0):
        i = int(np.argmax(view < 0))
        raise InputError(
            f"{p}: row {i + 1}: view {shorten(labels[i])!r} is not a view of the calibration "
            f"(its views: {shorten(', '.join(view_ids), 80)})"
        )
    pixels = np.column_stack([u, v])
    _check_in_image(p, pixels, image_size)
    return LaserPoints(pixels, view, z, tuple(view_ids), np.arange(len(rows)))


@dataclass(frozen=True)
class ProfileRows:
    """PROFILE.csv: its ``header`` and raw ``rows`` (passed through) and the ``pixels`` (N, 2) of ``u``, ``v``."""

    header: list[str]
    rows: list[list[str]]
    pixels: np.ndarray


def read_profile_csv(path: str | os.PathLike, image_size) -> ProfileRows:
    """PROFILE.csv: columns ``u``, ``v`` and any others (none named as an output column), pixels inside the image."""
    p = Path(path)
    header, rows = read_csv_table(p, MAX_FILE_BYTES, "a CSV file")
    if "u" not in header or "v" not in header:
        raise InputError(f"{p}: the header must have columns u and v (got {shorten(','.join(header), 80)})")
    clash = [c for c in header if c in POINT_COLUMNS]
    if clash:
        raise InputError(f"{p}: column {clash[0]} is one tiltcal writes; rename it")
    if len(set(header)) != len(header):
        raise InputError(f"{p}: a column name appears twice in the header")
    if not rows:
        raise InputError(f"{p}: no profile rows (only a header)")
    u = _column_numbers(p, rows, header.index("u"), "u", len(header))
    v = _column_numbers(p, rows, header.index("v"), "v", len(header))
    pixels = np.column_stack([u, v])
    _check_in_image(p, pixels, image_size)
    return ProfileRows(header, rows, pixels)


def laser_csv_text(lines) -> str:
    """LASER.csv's text from ``(view label, pixels (M, 2))`` pairs, in that order."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(LASER_COLUMNS)
    for label, uv in lines:
        w.writerows([label, repr(u), repr(v)] for u, v in np.asarray(uv, float).tolist())
    return buf.getvalue()


def points_csv_text(profile: ProfileRows, points_mm: np.ndarray, sigma_mm: np.ndarray) -> str:
    """POINTS.csv's text: the profile's columns, then ``x_mm,y_mm,z_mm,sigma_mm`` (``repr`` precision)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(profile.header + list(POINT_COLUMNS))
    for row, x, s in zip(profile.rows, points_mm.tolist(), sigma_mm.tolist()):
        w.writerow(row + [repr(x[0]), repr(x[1]), repr(x[2]), repr(s)])
    return buf.getvalue()


def write_points_csv(path: str | os.PathLike, profile: ProfileRows, points_mm: np.ndarray, sigma_mm) -> None:
    """Write POINTS.csv atomically."""
    write_text(path, points_csv_text(profile, points_mm, sigma_mm))


# --- PLANE.json ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlaneFile:
    """What PLANE.json holds (module docstring), typed."""

    method: str
    sheet: Sheet
    normal_sigma_deg: float
    distance_sigma_mm: float
    rms_mm: float
    rms_px: float
    noise_px: float
    line_correlation: float
    n_points: int
    views: tuple[dict, ...]
    model: str
    pixel_size_mm: tuple[float, float]
    image_size: tuple[int, int]
    intrinsics: Intrinsics
    calibration_intrinsics: Intrinsics
    parameters: tuple[str, ...]
    covariance: np.ndarray
    two_step: dict | None = None
    warnings: tuple[dict, ...] = ()
    outlier_rows: tuple[int, ...] = ()

    @classmethod
    def from_fit(cls, fit: SheetFit, laser: LaserPoints, camera, two_step: SheetFit | None, warnings=()) -> PlaneFile:
        """The document of ``fit`` on ``laser``; ``camera`` a
        :class:`~tiltcal.formats.calibration_file.CalibrationFile`."""
        laser = fit.laser if fit.laser is not None else laser
        views = []
        for k in np.unique(laser.view):
            sel = laser.view == k
            views.append(
                {
                    "id": laser.view_ids[k],
                    "n_points": int(np.count_nonzero(sel)),
                    "rms_px": float(np.sqrt(np.mean(fit.residual_px[sel] ** 2))),
                    "rms_mm": float(np.sqrt(np.mean(fit.residual_mm[sel] ** 2))),
                    "board_sheet_angle_deg": float(fit.board_sheet_angle_deg[k]),
                }
            )
        other = None
        if two_step is not None:
            other = {
                "plane": _plane_record(two_step.sheet),
                "uncertainty": {"normal_deg": two_step.normal_sigma_deg, "distance_mm": two_step.distance_sigma_mm},
            }
        return cls(
            fit.method,
            fit.sheet,
            fit.normal_sigma_deg,
            fit.distance_sigma_mm,
            fit.rms_mm,
            fit.rms_px,
            fit.noise_px,
            fit.line_correlation,
            len(laser.view),
            tuple(views),
            camera.model.name,
            tuple(camera.intrinsics.pixel_size_mm),
            tuple(camera.image_size),
            fit.intrinsics,
            camera.intrinsics,
            tuple(fit.names) + ("q_x", "q_y", "q_z"),
            fit.covariance,
            other,
            tuple(warnings),
            tuple(fit.outlier_rows),
        )

    def belongs_to(self, camera) -> bool:
        """Whether this sheet was calibrated with ``camera`` (a CalibrationFile): its model, image size,
        pixel pitch and intrinsics, to 1e-12 (the tilt goes through degrees in the files)."""
        a = self.calibration_intrinsics.vector(LENS_PARAMETER_NAMES)
        b = camera.intrinsics.vector(LENS_PARAMETER_NAMES)
        same = np.allclose(a, b, rtol=1e-12, atol=1e-15) and self.model == camera.model.name
        same = same and self.image_size == tuple(camera.image_size)
        return bool(same and self.pixel_size_mm == tuple(camera.intrinsics.pixel_size_mm))

    @property
    def names(self) -> tuple[str, ...]:
        """The intrinsics of the covariance (without ``q``)."""
        return self.parameters[:-3]

    def to_dict(self) -> dict:
        return {
            "schema": PLANE_SCHEMA,
            "method": self.method,
            "plane": _plane_record(self.sheet),
            "uncertainty": {"normal_deg": self.normal_sigma_deg, "distance_mm": self.distance_sigma_mm},
            "rms_mm": self.rms_mm,
            "rms_px": self.rms_px,
            "noise_px": self.noise_px,
            "line_correlation": self.line_correlation,
            "n_points": self.n_points,
            "outlier_rows": list(self.outlier_rows),
            "views": [dict(v) for v in self.views],
            "camera": {
                "model": self.model,
                "pixel_size_mm": list(self.pixel_size_mm),
                "image_size": list(self.image_size),
                "intrinsics": intrinsics_to_dict(self.intrinsics),
                "calibration": intrinsics_to_dict(self.calibration_intrinsics),
            },
            "covariance": {"parameters": list(self.parameters), "matrix": self.covariance.tolist()},
            "two_step": self.two_step,
            "warnings": [dict(w) for w in self.warnings],
        }

    @classmethod
    def from_dict(cls, doc) -> PlaneFile:
        """Inverse of :meth:`to_dict`; ``KeyError``/``TypeError``/``ValueError`` on a bad document."""
        if not isinstance(doc, dict) or doc.get("schema") != PLANE_SCHEMA:
            raise ValueError(f"schema is not {PLANE_SCHEMA!r}")
        plane, cam, cov = doc["plane"], doc["camera"], doc["covariance"]
        normal = np.array([finite_number(x, "plane.normal") for x in plane["normal"]])
        distance = finite_number(plane["distance_mm"], "plane.distance_mm")
        if normal.shape != (3,) or not np.all(np.isfinite(normal)) or abs(np.linalg.norm(normal) - 1.0) > 1e-9:
            raise ValueError("plane.normal: expected a unit 3-vector")
        if not (math.isfinite(distance) and distance > 0):
            raise ValueError("plane.distance_mm: expected a positive number")
        model = lens_model(cam["model"])
        pixel = tuple(finite_number(x, "camera.pixel_size_mm") for x in cam["pixel_size_mm"])
        size = tuple(cam["image_size"])
        if len(pixel) != 2 or min(pixel) <= 0:
            raise ValueError("camera.pixel_size_mm: expected two positive numbers")
        if len(size) != 2 or not all(type(x) is int and x > 0 for x in size):
            raise ValueError("camera.image_size: expected two positive whole numbers")
        if doc["method"] not in METHODS:
            raise ValueError(f"method: {shorten(doc['method'])!r}, expected one of {', '.join(METHODS)}")
        noise = finite_number(doc["noise_px"], "noise_px")
        corr = finite_number(doc.get("line_correlation", 1.0), "line_correlation")
        if not (noise > 0 and corr >= 1):
            raise ValueError("noise_px must be positive and line_correlation at least 1")
        params = tuple(str(x) for x in cov["parameters"])
        matrix = np.array(cov["matrix"], float)
        if params[:-3] != model.parameter_names or params[-3:] != ("q_x", "q_y", "q_z"):
            raise ValueError("covariance.parameters: expected the model's intrinsics, then q_x, q_y, q_z")
        if matrix.shape != (len(params),) * 2 or not np.all(np.isfinite(matrix)):
            raise ValueError(f"covariance.matrix: expected {len(params)} x {len(params)} finite numbers")
        check_covariance(matrix, "covariance.matrix")
        if np.any(np.diag(matrix)[-3:] <= 0):
            raise ValueError("covariance.matrix: the sheet's variances must be positive")
        unc = doc["uncertainty"]
        return cls(
            str(doc["method"]),
            Sheet(tuple(float(x) for x in normal), distance),
            float(unc["normal_deg"]),
            float(unc["distance_mm"]),
            float(doc["rms_mm"]),
            float(doc["rms_px"]),
            noise,
            corr,
            int(doc["n_points"]),
            tuple(dict(v) for v in doc.get("views", [])),
            model.name,
            pixel,
            size,
            intrinsics_from_dict(cam["intrinsics"], pixel, "camera.intrinsics"),
            intrinsics_from_dict(cam["calibration"], pixel, "camera.calibration"),
            params,
            matrix,
            doc.get("two_step"),
            tuple(dict(w) for w in doc.get("warnings", [])),
            tuple(int(r) for r in doc.get("outlier_rows", [])),
        )

    def save(self, path: str | os.PathLike) -> None:
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> PlaneFile:
        """Read PLANE.json (at most 64 MiB); one :class:`~tiltcal.base.errors.InputError` line naming it and the key."""
        return read_json_document(path, 64 << 20, "a laser plane file", "tiltcal laser plane", cls.from_dict)


def _plane_record(sheet: Sheet) -> dict:
    return {"normal": [float(x) for x in sheet.normal], "distance_mm": float(sheet.distance_mm)}
