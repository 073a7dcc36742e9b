"""The rig's point tables: PIXELS.csv (``tiltcal rig triangulate``'s input) and POINTS.csv (its output).

PIXELS.csv has the header ``point,camera,u,v`` (any order, other columns ignored): ``point`` a label of the 3-D
point, ``camera`` a camera of the rig by name or by index (0 the first), ``u, v`` its pixel (column, row, OpenCV's
origin); a point needs two cameras or more. POINTS.csv has one row per point, in order of first appearance:
``point,x_mm,y_mm,z_mm,sigma_mm,rms_px,n_cameras,sigma_pixels_mm,sigma_rig_mm,p_value`` with the point in the
reference camera's frame, ``sigma_mm`` the RMS of its 3-D error, ``rms_px`` its reprojection RMS, then the two parts
of ``sigma_mm`` (the pixels' noise, independent between points; the rig's calibration, shared by nearby points) and
the reprojection's chi-square tail under the pixel noise (tiny for a wrong correspondence); empty fields for a
point that could not be triangulated.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import write_text
from tiltcal.base.errors import InputError, shorten
from tiltcal.base.files import read_csv_table
from tiltcal.formats.rig_file import RigFile

__all__ = ["PIXEL_COLUMNS", "POINT_COLUMNS", "RigPixels", "read_rig_pixels", "write_rig_points"]

PIXEL_COLUMNS = ("point", "camera", "u", "v")
POINT_COLUMNS = ("point", "x_mm", "y_mm", "z_mm", "sigma_mm", "rms_px", "n_cameras", "sigma_pixels_mm", "sigma_rig_mm",
                 "p_value")
MAX_FILE_BYTES = 1 << 30


@dataclass(frozen=True)
class RigPixels:
    """PIXELS.csv: ``point`` (M,) indexes ``point_ids``; ``camera`` (M,) the rig's camera index; ``pixels`` (M, 2)."""

    point_ids: tuple[str, ...]
    point: np.ndarray
    camera: np.ndarray
    pixels: np.ndarray


def read_rig_pixels(path: str | os.PathLike, rig: RigFile) -> RigPixels:
    """Read PIXELS.csv for ``rig``; one :class:`InputError` line naming the file and the row otherwise.

    Each pixel must lie in its camera's image; a point with one camera only, or a camera twice, is refused.
    """
    p = Path(path)
    header, rows = read_csv_table(p, MAX_FILE_BYTES, "a pixels CSV")
    missing = [c for c in PIXEL_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{p}: the header must have the columns point,camera,u,v (missing {missing[0]})")
    if not rows:
        raise InputError(f"{p}: no pixel rows (only a header)")
    col = [header.index(c) for c in PIXEL_COLUMNS]
    index: dict[str, int] = {}
    point, camera, uv = [], [], []
    for n, row in enumerate(rows, start=1):
        if len(row) != len(header):
            raise InputError(f"{p}: data row {n}: {len(row)} fields, the header has {len(header)}")
        label, cam, u, v = (row[i].strip() for i in col)
        if not label:
            raise InputError(f"{p}: data row {n}: an empty point label")
        try:
            c = rig.camera(cam)
        except ValueError as exc:
            raise InputError(f"{p}: data row {n}: {exc}") from None
        try:
            pix = (float(u), float(v))
        except ValueError:
            shown = f"{shorten(u, 20)}, {shorten(v, 20)}"
            raise InputError(f"{p}: data row {n}: u, v must be numbers (got {shown})") from None
        w, h = rig.cameras[c].calibration.image_size
        if not (-0.5 <= pix[0] <= w - 0.5 and -0.5 <= pix[1] <= h - 0.5):
            raise InputError(f"{p}: data row {n}: pixel ({u}, {v}) outside camera {rig.names[c]}'s {w}x{h} image")
        point.append(index.setdefault(label, len(index)))
        camera.append(c)
        uv.append(pix)
    point, camera = np.array(point), np.array(camera)
    pair = point * len(rig.cameras) + camera
    order = np.argsort(pair, kind="stable")
    twice = np.flatnonzero(pair[order][1:] == pair[order][:-1])
    if len(twice):
        r = int(order[twice[0] + 1])
        raise InputError(f"{p}: data row {r + 1}: point {shorten(rows[r][col[0]])!r} in camera "
                         f"{rig.names[camera[r]]} a second time")
    counts = np.bincount(point, minlength=len(index))
    if np.any(counts < 2):
        alone = list(index)[int(np.flatnonzero(counts < 2)[0])]
        raise InputError(f"{p}: point {shorten(alone)!r} is seen by one camera only: triangulation needs two or more")
    return RigPixels(tuple(index), point, camera, np.array(uv, float))


def write_rig_points(path: str | os.PathLike, point_ids, result) -> None:
    """Write POINTS.csv atomically from a :class:`~tiltcal.solve.rig.RigPoints`."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(POINT_COLUMNS)
    for i, label in enumerate(point_ids):
        values = [*result.points_mm[i], result.sigma_mm[i], result.rms_px[i]]
        more = [result.sigma_pixels_mm[i], result.sigma_rig_mm[i], result.p_value[i]]
        ok = bool(result.converged[i])
        w.writerow([label, *(repr(float(t)) if ok else "" for t in values), int(result.n_cameras[i]),
                    *(repr(float(t)) if ok else "" for t in more)])
    write_text(path, buf.getvalue())
