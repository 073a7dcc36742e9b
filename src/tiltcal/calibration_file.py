"""The calibration file: the one module that writes and reads tiltcal's calibration JSON.

:class:`CalibrationFile` holds what the file holds, as typed fields; :meth:`CalibrationFile.to_dict`
and :meth:`CalibrationFile.from_dict` sit side by side and are each other's inverse (tested), and
:meth:`CalibrationFile.from_calibration` is the one way a :class:`~tiltcal.pipeline.Calibration`
becomes a document (``calibrate``, ``batch`` and the library's ``Calibration.save`` all use it).

Schema (``tiltcal-calibration/1``; angles in degrees, lengths in mm, pixels in px; with
``length_unit = "px"``, i.e. ``pixel_size_mm = [1, 1]`` for an unknown pitch, every "mm" below is a
pixel and ``k1, k2`` are in px^-2, px^-4; the key names stay, as scripts rely on them)::

    schema                   "tiltcal-calibration/1"
    method                   "grac" | "rac"
    image_size               [W, H] px
    pixel_size_mm            [sx, sy]
    length_unit              "mm" | "px"
    focal_length_mm          lambda
    center_of_distortion_px  [u0, v0]
    radial_mm                [k1 (mm^-2), k2 (mm^-4)]
    tilt_deg                 {rho, sigma}: R = Ry(sigma) Rx(rho)
    rms_px                   RMS of the 2-D residual norm over the points used (outliers excluded)
    n_points                 points read (outliers included)
    views                    [{id, n_points, rvec, tvec_mm, euler_deg [theta, phi, psi], rms_px, init}]
    opencv                   {camera_matrix 3x3, dist_coeffs (14), image_size, model}
    analytic                 the four intrinsic keys above, from the closed form before refinement
    uncertainty              one-sigma of the four intrinsic keys (0 for a parameter held fixed)
    uncertainty_3sigma       three times ``uncertainty``
    init                     "grac-closed-form" | "rac-closed-form" | "zhang-homography" | "mixed"
    cod_search               {method, cod_px, score, rounds} or null (every view planar)
    refinement               {iterations, converged}
    outlier_rejection        bool
    n_outliers, outliers     [{view (label), row (0-based data row), residual_px}]
    projection_uncertainty   {u, v (grid axes), sigma_px (rows x cols), max_px, median_px, at_centre_px}
    warnings                 [{code, message, parameters}]
    unidentifiable           the intrinsics the warnings name
    elapsed_s                wall time of the calibration (optional)

Non-finite numbers are written as ``null`` (strict JSON) and read back as NaN.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .atomic import write_json
from .camera import Intrinsics, Pose, to_opencv
from .io import InputError
from .parameters import INTRINSIC_NAMES, N_INTRINSICS
from .rotations import matrix_to_euler

if TYPE_CHECKING:
    from .pipeline import Calibration

__all__ = ["SCHEMA", "ViewRecord", "OutlierRecord", "CodSearchRecord", "CalibrationFile", "length_unit"]

SCHEMA = "tiltcal-calibration/1"
OPENCV_MODEL = "CALIB_TILTED_MODEL: k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tauX tauY"


def length_unit(pixel_size_mm) -> str:
    """``"px"`` for the unknown-pitch convention ``pixel_size_mm = (1, 1)``, else ``"mm"``."""
    return "px" if tuple(float(s) for s in pixel_size_mm) == (1.0, 1.0) else "mm"


@dataclass(frozen=True)
class ViewRecord:
    """One view of the file: its label, point count, pose, RMS (inliers) and initialisation."""

    id: str
    n_points: int
    pose: Pose
    rms_px: float
    init: str = ""


@dataclass(frozen=True)
class OutlierRecord:
    """A rejected point: its view's label, its 0-based data row in the input, its residual norm."""

    view: str
    row: int
    residual_px: float


@dataclass(frozen=True)
class CodSearchRecord:
    """How the centre search went: its criterion, result (px), final score and number of rounds."""

    method: str
    cod_px: tuple[float, float]
    score: float
    rounds: int


@dataclass(frozen=True)
class CalibrationFile:
    """Everything a calibration JSON holds, typed; angles in radians as in :class:`~tiltcal.camera.Intrinsics`."""

    method: str
    image_size: tuple[int, int]
    intrinsics: Intrinsics
    intrinsic_sigma: np.ndarray  # (7,) one-sigma in INTRINSIC_NAMES order, library units (rad)
    rms_px: float
    n_points: int
    views: tuple[ViewRecord, ...]
    analytic: Intrinsics | None = None
    init: str = ""
    cod_search: CodSearchRecord | None = None
    iterations: int = 0
    converged: bool = True
    outlier_rejection: bool = False
    outliers: tuple[OutlierRecord, ...] = ()
    warnings: tuple[dict, ...] = ()
    projection_uncertainty: dict | None = field(default=None, compare=False)
    elapsed_s: float | None = None

    # --- derived ---------------------------------------------------------------------------

    @property
    def poses(self) -> tuple[Pose, ...]:
        return tuple(v.pose for v in self.views)

    @property
    def view_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.views)

    @property
    def length_unit(self) -> str:
        return length_unit(self.intrinsics.pixel_size_mm)

    @property
    def uncertainty(self) -> dict[str, float]:
        """One-sigma of each intrinsic by name (``INTRINSIC_NAMES``; radians for the tilt)."""
        return dict(zip(INTRINSIC_NAMES, (float(s) for s in self.intrinsic_sigma)))

    @property
    def unidentifiable(self) -> list[str]:
        """The intrinsics the warnings name (pose parameters, ``rx[view]``..., left out)."""
        return sorted({p for w in self.warnings for p in w.get("parameters", []) if "[" not in p})

    # --- from a calibration -------------------------------------------------------------------

    @classmethod
    def from_calibration(cls, cal: Calibration, elapsed_s: float | None = None) -> CalibrationFile:
        """The document of a :class:`~tiltcal.pipeline.Calibration` (the projection-uncertainty map included)."""
        from .uncertainty import projection_uncertainty

        counts = np.bincount(cal.view_of_point, minlength=len(cal.poses))
        views = tuple(
            ViewRecord(str(vid), int(n), pose, float(rms), init)
            for vid, n, pose, rms, init in zip(cal.view_ids, counts, cal.poses, cal.view_rms_px, cal.view_init)
        )
        res = cal.refinement.residuals_px
        outliers = tuple(
            OutlierRecord(str(cal.view_ids[cal.view_of_point[i]]), int(i), float(np.hypot(*res[i])))
            for i in cal.outliers
        )
        cod = None
        if cal.cod_search is not None:
            cod = CodSearchRecord(
                cal.cod_method, cal.cod_search.cod_px, float(cal.cod_search.score), int(cal.cod_search.rounds)
            )
        return cls(
            method=cal.method,
            image_size=cal.image_size,
            intrinsics=cal.intrinsics,
            intrinsic_sigma=np.asarray(cal.intrinsic_sigma, float),
            rms_px=float(cal.rms_px),
            n_points=int(len(cal.view_of_point)),
            views=views,
            analytic=cal.analytic,
            init=cal.init,
            cod_search=cod,
            iterations=int(cal.refinement.iterations),
            converged=bool(cal.refinement.converged),
            outlier_rejection=cal.inliers is not None,
            outliers=outliers,
            warnings=tuple(cal.warnings),
            projection_uncertainty=projection_uncertainty(
                cal.intrinsics, cal.refinement.intrinsic_covariance, cal.image_size
            ),
            elapsed_s=elapsed_s,
        )

    # --- the JSON document ------------------------------------------------------------------

    def to_dict(self) -> dict:
        """The JSON document (see the module docstring); :meth:`from_dict` reads it back."""
        k, d = to_opencv(self.intrinsics)
        sig = self.intrinsic_sigma
        doc = {
            "schema": SCHEMA,
            "method": self.method,
            "image_size": [int(s) for s in self.image_size],
            "pixel_size_mm": [float(s) for s in self.intrinsics.pixel_size_mm],
            "length_unit": self.length_unit,
            **intrinsics_to_dict(self.intrinsics),
            "rms_px": float(self.rms_px),
            "n_points": int(self.n_points),
            "views": [
                {
                    "id": v.id,
                    "n_points": int(v.n_points),
                    "rvec": [float(t) for t in v.pose.rvec],
                    "tvec_mm": [float(t) for t in v.pose.tvec_mm],
                    "euler_deg": [float(t) for t in np.degrees(matrix_to_euler(v.pose.matrix))],
                    "rms_px": float(v.rms_px),
                    "init": v.init,
                }
                for v in self.views
            ],
            "opencv": {
                "camera_matrix": k.tolist(),
                "dist_coeffs": d.tolist(),
                "image_size": [int(s) for s in self.image_size],
                "model": OPENCV_MODEL,
            },
            "analytic": None if self.analytic is None else intrinsics_to_dict(self.analytic),
            "uncertainty": _values_to_dict(sig),
            "uncertainty_3sigma": _values_to_dict(3.0 * sig),
            "init": self.init,
            "cod_search": None
            if self.cod_search is None
            else {
                "method": self.cod_search.method,
                "cod_px": [float(c) for c in self.cod_search.cod_px],
                "score": float(self.cod_search.score),
                "rounds": int(self.cod_search.rounds),
            },
            "refinement": {"iterations": int(self.iterations), "converged": bool(self.converged)},
            "outlier_rejection": bool(self.outlier_rejection),
            "n_outliers": len(self.outliers),
            "outliers": [
                {"view": o.view, "row": int(o.row), "residual_px": float(o.residual_px)} for o in self.outliers
            ],
            "projection_uncertainty": self.projection_uncertainty,
            "warnings": [dict(w) for w in self.warnings],
            "unidentifiable": self.unidentifiable,
        }
        if self.elapsed_s is not None:
            doc["elapsed_s"] = float(self.elapsed_s)
        return doc

    @classmethod
    def from_dict(cls, doc: dict) -> CalibrationFile:
        """Inverse of :meth:`to_dict`. Raises ``KeyError``, ``TypeError`` or ``ValueError`` on a bad document.

        The intrinsics, ``pixel_size_mm`` and ``image_size`` are required; every other key is optional
        (files of older versions lack some), but a key that is present must be well formed.
        """
        if not isinstance(doc, dict):
            raise TypeError("the document is not a JSON object")
        intr = intrinsics_from_dict(doc, _pair(doc["pixel_size_mm"], float))
        size = _pair(doc["image_size"], int)
        if not (intr.focal_length_mm > 0 and min(intr.pixel_size_mm) > 0 and min(size) > 0):
            raise ValueError("focal length, pixel size and image size must be positive")
        if not (intr.focal_length_mm < 1e6 and max(intr.pixel_size_mm) < 1e6):
            raise ValueError("focal length and pixel size must be below 1e6 (mm, or px for an unknown pitch)")
        if not np.all(np.isfinite(intr.vector())):
            raise ValueError("non-finite intrinsics")
        views = tuple(
            ViewRecord(
                str(v["id"]),
                int(v.get("n_points", 0)),
                Pose.from_arrays(_floats(v["rvec"], 3), _floats(v["tvec_mm"], 3)),
                _float(v.get("rms_px")),
                str(v.get("init", "")),
            )
            for v in doc.get("views", [])
        )
        cod = doc.get("cod_search")
        ref = doc.get("refinement") or {}
        return cls(
            method=str(doc.get("method", "grac")),
            image_size=size,
            intrinsics=intr,
            intrinsic_sigma=_values_from_dict(doc["uncertainty"])
            if doc.get("uncertainty")
            else np.full(N_INTRINSICS, np.nan),
            rms_px=_float(doc.get("rms_px")),
            n_points=int(doc.get("n_points", sum(v.n_points for v in views))),
            views=views,
            analytic=intrinsics_from_dict(doc["analytic"], intr.pixel_size_mm) if doc.get("analytic") else None,
            init=str(doc.get("init", "")),
            cod_search=None if not cod else _cod_from_dict(cod),
            iterations=_count(ref.get("iterations", 0)),
            converged=bool(ref.get("converged", True)),
            outlier_rejection=bool(doc.get("outlier_rejection", False)),
            outliers=tuple(
                OutlierRecord(str(o["view"]), int(o["row"]), _float(o["residual_px"])) for o in doc.get("outliers", [])
            ),
            warnings=tuple(dict(w) for w in doc.get("warnings", [])),
            projection_uncertainty=_uncertainty_map(doc.get("projection_uncertainty")),
            elapsed_s=None if doc.get("elapsed_s") is None else _float(doc["elapsed_s"]),
        )

    # --- files ------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """Write the JSON atomically (a temporary file beside ``path``, renamed)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> CalibrationFile:
        """Read a calibration JSON. Raises :class:`~tiltcal.io.InputError` naming the file and the reason."""
        p = Path(path)
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{p}: not a JSON file ({exc})") from None
        try:
            return cls.from_dict(doc)
        except KeyError as exc:
            raise InputError(f"{p}: not a tiltcal calibration (missing key {exc})") from None
        except (TypeError, ValueError, IndexError, AttributeError) as exc:
            raise InputError(f"{p}: not a tiltcal calibration ({exc})") from None


def _uncertainty_map(pu) -> dict | None:
    """The ``projection_uncertainty`` block, checked: grid axes, a rows x cols grid of numbers or nulls."""
    if pu is None:
        return None
    if not isinstance(pu, dict):
        raise TypeError("projection_uncertainty is not an object")
    u, v, grid = pu["u"], pu["v"], pu["sigma_px"]
    if not (isinstance(u, list) and isinstance(v, list) and isinstance(grid, list) and len(u) >= 2 and len(v) >= 2):
        raise ValueError("projection_uncertainty: u, v and sigma_px must be lists (a grid of at least 2 x 2)")
    _floats(u, len(u))
    _floats(v, len(v))
    if len(grid) != len(v) or any(not isinstance(row, list) or len(row) != len(u) for row in grid):
        raise ValueError(f"projection_uncertainty: sigma_px must be {len(v)} rows of {len(u)} values")
    for row in grid:
        _floats(row, len(u))
    for key in ("max_px", "median_px", "at_centre_px"):
        _float(pu[key])
    return pu


def _cod_from_dict(cod: dict) -> CodSearchRecord:
    return CodSearchRecord(str(cod["method"]), _pair(cod["cod_px"], float), _float(cod["score"]), _count(cod["rounds"]))


def _count(x) -> int:
    """A non-negative whole JSON number."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not (0 <= x < 2**31) or x != int(x):
        raise ValueError(f"{x!r} is not a count")
    return int(x)


# --- the intrinsic keys ---------------------------------------------------------------------------


def intrinsics_to_dict(intr: Intrinsics) -> dict:
    """The four intrinsic keys of the document (degrees for the tilt)."""
    return {
        "focal_length_mm": float(intr.focal_length_mm),
        "center_of_distortion_px": [float(intr.cod_px[0]), float(intr.cod_px[1])],
        "radial_mm": [float(intr.k1), float(intr.k2)],
        "tilt_deg": {"rho": float(np.degrees(intr.rho)), "sigma": float(np.degrees(intr.sigma))},
    }


def intrinsics_from_dict(doc: dict, pixel_size_mm) -> Intrinsics:
    """Inverse of :func:`intrinsics_to_dict`."""
    return Intrinsics.from_vector(_values_from_dict(doc), pixel_size_mm)


def _values_to_dict(values: np.ndarray) -> dict:
    """Values in ``INTRINSIC_NAMES`` order (library units) under the document's four intrinsic keys."""
    v = np.asarray(values, float)
    return intrinsics_to_dict(Intrinsics.from_vector(v, (1.0, 1.0)))


def _values_from_dict(doc: dict) -> np.ndarray:
    """Inverse of :func:`_values_to_dict`: (7,) in ``INTRINSIC_NAMES`` order, radians for the tilt."""
    cod, radial, tilt = doc["center_of_distortion_px"], doc["radial_mm"], doc["tilt_deg"]
    return np.array(
        [
            _float(doc["focal_length_mm"]),
            *_pair(cod, float),
            *_pair(radial, float),
            np.radians(_float(tilt["rho"])),
            np.radians(_float(tilt["sigma"])),
        ]
    )


def _float(x) -> float:
    """A JSON number, ``null`` read as NaN; anything else is a ``TypeError``."""
    if x is None:
        return float("nan")
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise TypeError(f"{x!r} is not a number")
    return float(x)


def _floats(values, n: int) -> list[float]:
    if not isinstance(values, list | tuple) or len(values) != n:
        raise ValueError(f"expected {n} numbers, got {values!r}")
    return [_float(x) for x in values]


def _pair(values, kind) -> tuple:
    a, b = _floats(values, 2)
    if kind is int:
        if not (np.isfinite([a, b]).all() and abs(a) < 2**31 and abs(b) < 2**31) or a != int(a) or b != int(b):
            raise ValueError(f"expected two whole numbers, got {values!r}")
        return int(a), int(b)
    return a, b
