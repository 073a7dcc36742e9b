"""Text tables of calibrations for the terminal (the JSON is :mod:`tiltcal.formats.calibration_file`).

Angles are shown in degrees; lengths in mm, or in px when the pixel pitch is the unknown-pitch
convention ``(1, 1)`` (``CalibrationFile.length_unit``). A calibration's table has a row for each
parameter of its lens model (``k3``, ``p1``... only when the model has them).
"""

from __future__ import annotations

import numpy as np

from tiltcal.base.errors import shorten
from tiltcal.formats.calibration_file import CalibrationFile, length_unit
from tiltcal.model.camera import Intrinsics
from tiltcal.model.parameters import DEFAULT_MODEL, INTRINSIC_NAMES, LENS_PARAMETER_NAMES, LensModel, lens_model

__all__ = ["format_table", "format_views", "format_comparison", "intrinsic_rows", "MAX_PRINTED_VIEWS"]

MAX_PRINTED_VIEWS = 20  # more views: format_views shows the worst ones by RMS

_DEG = float(np.degrees(1.0))
# (label, unit with L for the length unit, factor from the library's unit) of each of LENS_PARAMETER_NAMES
_ROWS = {
    "lambda": ("focal length", "L", 1.0),
    "u0": ("u0", "px", 1.0),
    "v0": ("v0", "px", 1.0),
    **{f"k{i}": (f"k{i}", f"L^-{2 * ((i - 1) % 3 + 1)}", 1.0) for i in range(1, 7)},
    "p1": ("p1", "L^-1", 1.0),
    "p2": ("p2", "L^-1", 1.0),
    **{f"s{i}": (f"s{i}", "L^-1" if i % 2 else "L^-3", 1.0) for i in range(1, 5)},
    "rho": ("rho", "deg", _DEG),  # the paper's tilt angles; the uncertainty column is "std. dev.", not "sigma"
    "sigma": ("sigma", "deg", _DEG),
}


def _rows(names, values, pixel_size_mm) -> list[tuple[str, float, str]]:
    unit = length_unit(pixel_size_mm)
    out = []
    for name, v in zip(names, values):
        label, u, f = _ROWS[name]
        out.append((label, float(v) * f, u.replace("L", unit)))
    return out


def intrinsic_rows(
    values: np.ndarray, pixel_size_mm, model: LensModel | str = DEFAULT_MODEL
) -> list[tuple[str, float, str]]:
    """``(label, value in display units, unit)`` for each parameter of ``model`` (default the paper's seven).

    ``values`` (library units) are the model's, in ``model.parameter_names`` order (C,), or all 17 in
    ``LENS_PARAMETER_NAMES`` order (``Intrinsics.vector(LENS_PARAMETER_NAMES)``, ``CalibrationFile.intrinsic_sigma``),
    of which the model's are shown.
    """
    model = lens_model(model)
    v = np.asarray(values, float)
    if v.shape == (len(LENS_PARAMETER_NAMES),):
        v = model.select(v)
    elif v.shape != (model.n_parameters,):
        raise ValueError(f"{v.shape} values for the {model.n_parameters} parameters of {model.name} (or all 17)")
    return _rows(model.parameter_names, v, pixel_size_mm)


def px(value) -> str:
    """A map's number in px, or ``undetermined`` (null in the file: no finite value)."""
    return "undetermined" if value is None or not np.isfinite(value) else f"{value:.3f} px"


def format_table(cf: CalibrationFile) -> str:
    """The intrinsics with their standard deviations, and the RMS, as a short text table."""
    lines = [f"tiltcal {cf.method}: {cf.n_points} points, {len(cf.views)} view(s), lens model {cf.model.name}"]
    lines.append(f"  {'parameter':<14}{'value':>16}  {'std. dev.':>12}  unit")
    values = intrinsic_rows(cf.intrinsics.vector(LENS_PARAMETER_NAMES), cf.intrinsics.pixel_size_mm, cf.model)
    sigmas = intrinsic_rows(cf.intrinsic_sigma, cf.intrinsics.pixel_size_mm, cf.model)
    for (name, value, unit), (_, sigma, _) in zip(values, sigmas):
        lines.append(f"  {name:<14}{value:>16.8g}  {sigma:>12.3g}  {unit}")
    if cf.aspect_estimated:  # --free-aspect: the focal length above is along y, lambda / sy
        pa = cf.pixel_aspect
        lines.append(f"  {'pitch ratio':<14}{pa['ratio']:>16.8g}  {pa['sigma']:>12.3g}  sx/sy, estimated "
                     f"({pa['given_ratio']:.6g} given)")
    lines.append(f"  {'rms':<14}{cf.rms_px:>16.5f}  {'':>12}  px")
    if cf.projection_uncertainty:
        pu = cf.projection_uncertainty
        what = "directions" if pu.get("distance_mm") is None else f"points at {pu['distance_mm']:g} {cf.length_unit}"
        frame = "frame-aligned" if pu.get("definition") == "frame-aligned" else "camera frame fixed"
        lines.append(
            f"  projection uncertainty ({what}, {frame}): {px(pu['at_centre_px'])} at the centre, "
            f"{px(pu['median_px'])} median, {px(pu['max_px'])} at worst"
        )
    if cf.outlier_rejection:
        lines.append(f"  outliers rejected: {len(cf.outliers)} of {cf.n_points} points")
    return "\n".join(lines)


def format_views(cf: CalibrationFile, points_w: np.ndarray | None = None, limit: int = MAX_PRINTED_VIEWS) -> str:
    """A line per view: its points, those rejected, its RMS and its worst point (row, world point, residual).

    ``points_w`` (the points CSV's world points, rows as the file's) adds the worst point's ``(X, Y, Z)``.
    Beyond ``limit`` views only the ``limit`` of largest RMS are shown, in file order, and a line says
    how many more the JSON holds. Excluded views (``--exclude-views``) get a line of their own.
    """
    rejected: dict[str, int] = {}
    for o in cf.outliers:
        rejected[o.view] = rejected.get(o.view, 0) + 1
    width = min(24, max([4, *(len(v.id) for v in cf.views)]))
    lines = [
        f"  {'view':<{width}}  {'points':>7}  {'rejected':>8}  {'rms px':>9}  worst point: data row (0-based), "
        "X Y Z, residual px"
    ]
    shown = range(len(cf.views))
    if len(cf.views) > limit:
        rms = np.array([v.rms_px for v in cf.views], float)
        shown = sorted(np.argsort(-np.nan_to_num(rms, nan=np.inf), kind="stable")[:limit])
    for i in shown:
        v = cf.views[i]
        label = v.id if len(v.id) <= width else v.id[: width - 1] + "…"
        worst = "none used"
        if v.worst_row is not None:
            where = ""
            if points_w is not None and 0 <= v.worst_row < len(points_w):
                where = " (" + ", ".join(f"{x:.6g}" for x in points_w[v.worst_row]) + ")"
            worst = f"row {v.worst_row}{where}, {v.worst_residual_px:.3f} px"
        lines.append(f"  {label:<{width}}  {v.n_points:>7}  {rejected.get(v.id, 0):>8}  {v.rms_px:>9.5f}  {worst}")
    if len(cf.views) > limit:
        lines.append(f"  ... the {limit} views of largest RMS of {len(cf.views)}; every view is in the JSON")
    if cf.excluded_views:
        named = ", ".join(shorten(v) for v in cf.excluded_views[:limit])
        more = ", ..." if len(cf.excluded_views) > limit else ""
        lines.append(f"  excluded views ({len(cf.excluded_views)}): {named}{more}")
    return "\n".join(lines)


def format_comparison(columns: dict[str, tuple[Intrinsics, float | None]]) -> str:
    """Intrinsics of several calibrations side by side: ``{title: (intrinsics, rms_px or None)}``.

    The rows are the paper's seven parameters and every coefficient not 0 in some column.
    """
    titles = list(columns)
    names = [
        n for n in LENS_PARAMETER_NAMES if n in INTRINSIC_NAMES or any(columns[t][0].value(n) != 0 for t in titles)
    ]
    table = {t: _rows(names, columns[t][0].vector(names), columns[t][0].pixel_size_mm) for t in titles}
    lines = [f"  {'parameter':<14}" + "".join(f"{t:>16}" for t in titles) + "  unit"]
    for i, (name, _, unit) in enumerate(table[titles[0]]):
        lines.append(f"  {name:<14}" + "".join(f"{table[t][i][1]:>16.7g}" for t in titles) + f"  {unit}")
    if any(columns[t][1] is not None for t in titles):
        rms = [columns[t][1] for t in titles]
        lines.append(f"  {'rms':<14}" + "".join(f"{'':>16}" if r is None else f"{r:>16.5f}" for r in rms) + "  px")
    return "\n".join(lines)
