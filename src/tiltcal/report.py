"""Text tables of calibrations for the terminal (the JSON is :mod:`tiltcal.calibration_file`).

Angles are shown in degrees; lengths in mm, or in px when the pixel pitch is the unknown-pitch
convention ``(1, 1)`` (``CalibrationFile.length_unit``).
"""

from __future__ import annotations

import numpy as np

from .calibration_file import CalibrationFile, length_unit
from .camera import Intrinsics

__all__ = ["format_table", "format_comparison", "intrinsic_rows"]

# (label, unit with L for the length unit, factor from the library's unit), in INTRINSIC_NAMES order
_ROWS = (
    ("focal length", "L", 1.0),
    ("u0", "px", 1.0),
    ("v0", "px", 1.0),
    ("k1", "L^-2", 1.0),
    ("k2", "L^-4", 1.0),
    ("rho", "deg", float(np.degrees(1.0))),
    ("sigma", "deg", float(np.degrees(1.0))),
)


def intrinsic_rows(values: np.ndarray, pixel_size_mm) -> list[tuple[str, float, str]]:
    """``(label, value in display units, unit)`` for values in ``INTRINSIC_NAMES`` order (library units)."""
    unit = length_unit(pixel_size_mm)
    return [(name, float(v) * f, u.replace("L", unit)) for (name, u, f), v in zip(_ROWS, np.asarray(values, float))]


def format_table(cf: CalibrationFile) -> str:
    """The intrinsics with one-sigma, and the RMS, as a short text table."""
    lines = [f"tiltcal {cf.method}: {cf.n_points} points, {len(cf.views)} view(s)"]
    lines.append(f"  {'parameter':<14}{'value':>16}  {'1-sigma':>12}  unit")
    values = intrinsic_rows(cf.intrinsics.vector(), cf.intrinsics.pixel_size_mm)
    sigmas = intrinsic_rows(cf.intrinsic_sigma, cf.intrinsics.pixel_size_mm)
    for (name, value, unit), (_, sigma, _) in zip(values, sigmas):
        lines.append(f"  {name:<14}{value:>16.8g}  {sigma:>12.3g}  {unit}")
    lines.append(f"  {'rms':<14}{cf.rms_px:>16.5f}  {'':>12}  px")
    if cf.projection_uncertainty:
        pu = cf.projection_uncertainty
        lines.append(
            f"  projection uncertainty: {pu['at_centre_px']:.3f} px at the centre, {pu['max_px']:.3f} px at worst"
        )
    if cf.outlier_rejection:
        lines.append(f"  outliers rejected: {len(cf.outliers)} of {cf.n_points} points")
    return "\n".join(lines)


def format_comparison(columns: dict[str, tuple[Intrinsics, float | None]]) -> str:
    """Intrinsics of several calibrations side by side: ``{title: (intrinsics, rms_px or None)}``."""
    titles = list(columns)
    table = {t: intrinsic_rows(columns[t][0].vector(), columns[t][0].pixel_size_mm) for t in titles}
    lines = [f"  {'parameter':<14}" + "".join(f"{t:>16}" for t in titles) + "  unit"]
    for i, (name, _, unit) in enumerate(table[titles[0]]):
        lines.append(f"  {name:<14}" + "".join(f"{table[t][i][1]:>16.7g}" for t in titles) + f"  {unit}")
    if any(columns[t][1] is not None for t in titles):
        rms = [columns[t][1] for t in titles]
        lines.append(f"  {'rms':<14}" + "".join(f"{'':>16}" if r is None else f"{r:>16.5f}" for r in rms) + "  px")
    return "\n".join(lines)
