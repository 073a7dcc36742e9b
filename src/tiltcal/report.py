"""Reports: the calibration JSON and the human-readable table.

JSON keys (angles in degrees, lengths in mm, pixels in px)::

    method, image_size [W, H], pixel_size_mm [sx, sy], focal_length_mm,
    center_of_distortion_px [u0, v0], radial_mm [k1 (mm^-2), k2 (mm^-4)], tilt_deg {rho, sigma},
    rms_px (over the points used), n_points, views [{id, n_points, rvec, tvec_mm, euler_deg
    [theta, phi, psi], rms_px}], outlier_rejection, n_outliers, outliers [{view, row, residual_px}],
    warnings [{code, message, parameters}], unidentifiable [intrinsic names],
    projection_uncertainty {u, v, sigma_px (grid), max_px, median_px, at_centre_px},
    opencv {camera_matrix, dist_coeffs (14), image_size},
    analytic {the intrinsic keys, from the closed form before refinement},
    uncertainty {the intrinsic keys: one-sigma}, uncertainty_3sigma {three-sigma},
    init ("grac-closed-form", "rac-closed-form", "zhang-homography" or "mixed"; also per view),
    cod_search {method, cod_px, score, rounds} or null (all views planar), refinement {iterations, converged}

``rms_px`` is the root mean square of the 2-D residual norm over the points used (outliers excluded); a parameter held
fixed (the tilt, for ``rac``) has uncertainty 0.
"""

from __future__ import annotations

import numpy as np

from .camera import Intrinsics, to_opencv
from .pipeline import Calibration
from .rotations import matrix_to_euler
from .uncertainty import projection_uncertainty

__all__ = ["intrinsics_dict", "calibration_to_dict", "format_table", "format_comparison"]


def intrinsics_dict(intr: Intrinsics) -> dict:
    """The intrinsic keys of the JSON for one set of intrinsics."""
    return {
        "focal_length_mm": float(intr.focal_length_mm),
        "center_of_distortion_px": [float(intr.cod_px[0]), float(intr.cod_px[1])],
        "radial_mm": [float(intr.k1), float(intr.k2)],
        "tilt_deg": {"rho": float(np.degrees(intr.rho)), "sigma": float(np.degrees(intr.sigma))},
    }


def _sigma_dict(sig: np.ndarray, factor: float = 1.0) -> dict:
    s = np.asarray(sig) * factor
    return {
        "focal_length_mm": float(s[0]),
        "center_of_distortion_px": [float(s[1]), float(s[2])],
        "radial_mm": [float(s[3]), float(s[4])],
        "tilt_deg": {"rho": float(np.degrees(s[5])), "sigma": float(np.degrees(s[6]))},
    }


def calibration_to_dict(cal: Calibration, view_ids, n_points_per_view, cod_method: str, warnings=None) -> dict:
    """The JSON document of a calibration (see the module docstring).

    ``warnings``: the list of :func:`tiltcal.identifiability.diagnose`; the intrinsics they name
    are listed under ``unidentifiable``.
    """
    k, d = to_opencv(cal.intrinsics)
    views = []
    for vid, pose, rms, n, init in zip(view_ids, cal.poses, cal.view_rms_px, n_points_per_view, cal.view_init):
        views.append(
            {
                "id": str(vid),
                "n_points": int(n),
                "rvec": [float(t) for t in pose.rvec],
                "tvec_mm": [float(t) for t in pose.tvec_mm],
                "euler_deg": [float(t) for t in np.degrees(matrix_to_euler(pose.matrix))],
                "rms_px": float(rms),
                "init": init,
            }
        )
    out = {
        "method": cal.method,
        "image_size": list(cal.image_size),
        "pixel_size_mm": list(cal.intrinsics.pixel_size_mm),
    }
    out.update(intrinsics_dict(cal.intrinsics))
    out.update(
        {
            "rms_px": float(cal.rms_px),
            "n_points": int(sum(n_points_per_view)),
            "views": views,
            "opencv": {
                "camera_matrix": k.tolist(),
                "dist_coeffs": d.tolist(),
                "image_size": list(cal.image_size),
                "model": "CALIB_TILTED_MODEL: k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tauX tauY",
            },
            "analytic": intrinsics_dict(cal.analytic),
            "uncertainty": _sigma_dict(cal.intrinsic_sigma),
            "uncertainty_3sigma": _sigma_dict(cal.intrinsic_sigma, 3.0),
            "init": cal.init,
            "cod_search": None
            if cal.cod_search is None
            else {
                "method": cod_method if cal.method == "grac" else "residual",
                "cod_px": list(cal.cod_search.cod_px),
                "score": float(cal.cod_search.score),
                "rounds": int(cal.cod_search.rounds),
            },
            "refinement": {"iterations": int(cal.refinement.iterations), "converged": bool(cal.refinement.converged)},
            "outlier_rejection": cal.inliers is not None,
            "n_outliers": int(len(cal.outliers)),
            "outliers": _outliers(cal, view_ids),
            "projection_uncertainty": projection_uncertainty(
                cal.intrinsics, cal.refinement.covariance[:7, :7], cal.image_size
            ),
            "warnings": list(warnings or []),
            "unidentifiable": sorted({p for w in warnings or [] for p in w["parameters"] if "[" not in p}),
        }
    )
    return out


def _outliers(cal: Calibration, view_ids) -> list[dict]:
    """Rejected points: ``view`` label, ``row`` (0-based data row of the input), ``residual_px``."""
    if cal.view_of_point is None:
        return []
    res = cal.refinement.residuals_px
    return [
        {"view": str(view_ids[cal.view_of_point[i]]), "row": int(i), "residual_px": float(np.hypot(*res[i]))}
        for i in cal.outliers
    ]


_ROWS = (
    ("focal length", "mm", lambda d: d["focal_length_mm"]),
    ("u0", "px", lambda d: d["center_of_distortion_px"][0]),
    ("v0", "px", lambda d: d["center_of_distortion_px"][1]),
    ("k1", "mm^-2", lambda d: d["radial_mm"][0]),
    ("k2", "mm^-4", lambda d: d["radial_mm"][1]),
    ("rho", "deg", lambda d: d["tilt_deg"]["rho"]),
    ("sigma", "deg", lambda d: d["tilt_deg"]["sigma"]),
)


def format_table(doc: dict) -> str:
    """The intrinsics with one-sigma, and the RMS, as a short text table."""
    lines = [f"tiltcal {doc['method']}: {doc['n_points']} points, {len(doc['views'])} view(s)"]
    lines.append(f"  {'parameter':<14}{'value':>16}  {'1-sigma':>12}  unit")
    for name, unit, get in _ROWS:
        lines.append(f"  {name:<14}{get(doc):>16.8g}  {get(doc['uncertainty']):>12.3g}  {unit}")
    lines.append(f"  {'rms':<14}{doc['rms_px']:>16.5f}  {'':>12}  px")
    if "projection_uncertainty" in doc:
        pu = doc["projection_uncertainty"]
        lines.append(
            f"  projection uncertainty: {pu['at_centre_px']:.3f} px at the centre, {pu['max_px']:.3f} px at worst"
        )
    if doc.get("outlier_rejection"):
        lines.append(f"  outliers rejected: {doc['n_outliers']} of {doc['n_points']} points")
    return "\n".join(lines)


def format_comparison(columns: dict[str, dict]) -> str:
    """Intrinsics of several calibrations side by side (``{title: intrinsics dict}``)."""
    titles = list(columns)
    lines = [f"  {'parameter':<14}" + "".join(f"{t:>16}" for t in titles) + "  unit"]
    for name, unit, get in _ROWS:
        lines.append(f"  {name:<14}" + "".join(f"{get(columns[t]):>16.7g}" for t in titles) + f"  {unit}")
    if any("rms_px" in columns[t] for t in titles):
        lines.append(
            f"  {'rms':<14}"
            + "".join(f"{columns[t]['rms_px']:>16.5f}" if "rms_px" in columns[t] else f"{'':>16}" for t in titles)
            + "  px"
        )
    return "\n".join(lines)
