"""The visual report of a calibration: five PNG figures and one ``index.html`` that shows them.

Residuals are recomputed here from the calibration JSON and the points CSV (measured minus
projected), so the report checks the file it describes.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from .camera import project
from .export import CameraFile
from .figures import _pyplot, _save
from .io import InputError, PointSet, make_output_dir, write_atomic
from .undistort import distort_points

__all__ = ["FIGURES", "residuals", "write_report"]

FIGURES = (
    ("residual_scatter.png", "Residuals (measured minus projected), every point, by view"),
    ("residual_vectors.png", "Residual vectors over the image, magnified"),
    ("view_rms.png", "RMS reprojection error of each view"),
    ("distortion.png", "Distortion field: where the lens and tilt move each pixel of a frontal pinhole image"),
    ("poses.png", "The target and the camera placements (world frame, mm)"),
    ("projection_uncertainty.png", "Projection uncertainty: how far each pixel's ray may move (1 sigma, px)"),
)


def residuals(cam: CameraFile, pts: PointSet) -> np.ndarray:
    """Measured minus projected pixels ``(N, 2)`` with the file's intrinsics and poses."""
    if len(cam.poses) != len(pts.view_ids):
        raise InputError(f"the calibration has {len(cam.poses)} views, the points CSV {len(pts.view_ids)}")
    if tuple(cam.view_ids) != tuple(pts.view_ids):
        raise InputError("the views of the points CSV are not those of the calibration (labels differ)")
    res = np.empty_like(pts.pixels)
    for v, pose in enumerate(cam.poses):
        m = pts.view == v
        res[m] = pts.pixels[m] - project(cam.intrinsics, pose, pts.points_w[m])
    return res


def write_report(cam: CameraFile, pts: PointSet, out_dir) -> Path:
    """Write the figures and ``index.html`` into ``out_dir``; return the HTML's path."""
    res = residuals(cam, pts)  # validates the pair before anything is written
    out = make_output_dir(out_dir)
    plt = _pyplot()
    colours = plt.get_cmap("tab10" if len(cam.poses) <= 10 else "tab20")
    n_views = len(cam.poses)
    w, h = cam.image_size
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))

    fig, ax = plt.subplots(figsize=(6, 6))
    for v in range(n_views):
        m = pts.view == v
        ax.plot(
            res[m, 0],
            res[m, 1],
            ".",
            ms=2.5,
            color=colours(v % colours.N),
            label=cam.view_ids[v] if n_views <= 12 else None,
        )
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(rms * np.cos(t), rms * np.sin(t), "k--", lw=1, label=f"RMS {rms:.3f} px")
    lim = max(4 * rms, np.percentile(np.abs(res), 99.5)) * 1.1
    ax.set(
        xlim=(-lim, lim),
        ylim=(-lim, lim),
        xlabel="du (px)",
        ylabel="dv (px)",
        aspect="equal",
        title="Residuals, measured - projected",
    )
    ax.axhline(0, color="0.7", lw=0.5)
    ax.axvline(0, color="0.7", lw=0.5)
    ax.legend(fontsize=7, loc="upper right", markerscale=3)
    fig.tight_layout()
    _save(fig, out / FIGURES[0][0])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 6.3))
    scale = 0.05 * max(w, h) / max(np.percentile(np.hypot(res[:, 0], res[:, 1]), 95), 1e-12)
    ax.quiver(
        pts.pixels[:, 0],
        pts.pixels[:, 1],
        res[:, 0],
        res[:, 1],
        angles="xy",
        scale_units="xy",
        scale=1.0 / scale,
        width=0.0015,
        color="tab:red",
    )
    ax.plot([0.05 * w, 0.05 * w + scale * rms], [0.95 * h, 0.95 * h], "k-", lw=2)
    ax.text(0.05 * w, 0.93 * h, f"{rms:.3f} px (RMS), magnified {scale:.0f}x", fontsize=8)
    ax.plot(*cam.intrinsics.cod_px, "b+", ms=12, mew=2, label="centre of distortion")
    ax.set(
        xlim=(0, w),
        ylim=(h, 0),
        xlabel="u (px)",
        ylabel="v (px)",
        aspect="equal",
        title="Residual vectors over the image (systematic patterns mean a model error)",
    )
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    _save(fig, out / FIGURES[1][0])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(max(5, 0.5 * n_views + 2), 4))
    view_rms = [np.sqrt(np.mean(np.sum(res[pts.view == v] ** 2, axis=1))) for v in range(n_views)]
    ax.bar(range(n_views), view_rms, color=[colours(v % colours.N) for v in range(n_views)])
    ax.axhline(rms, color="k", ls="--", lw=1, label=f"all points: {rms:.3f} px")
    ax.set_xticks(range(n_views), cam.view_ids, rotation=45 if n_views > 6 else 0, fontsize=8)
    ax.set(xlabel="view", ylabel="RMS reprojection error (px)", title="Per-view RMS")
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out / FIGURES[2][0])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 6.3))
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 25), np.linspace(0, h - 1, 19))
    grid = np.column_stack([gu.ravel(), gv.ravel()])
    disp = distort_points(cam.intrinsics, grid) - grid
    mag = np.hypot(disp[:, 0], disp[:, 1])
    fu, fv = np.meshgrid(np.linspace(0, w - 1, 160), np.linspace(0, h - 1, 120))
    fine = np.column_stack([fu.ravel(), fv.ravel()])
    fmag = np.hypot(*(distort_points(cam.intrinsics, fine) - fine).T).reshape(fu.shape)
    cs = ax.contourf(fu, fv, fmag, levels=12, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="displacement (px)")
    ax.quiver(
        grid[:, 0], grid[:, 1], disp[:, 0], disp[:, 1], angles="xy", scale_units="xy", scale=1.0, color="w", width=0.002
    )
    ax.plot(*cam.intrinsics.cod_px, "r+", ms=14, mew=2, label="centre of distortion")
    ax.plot((w - 1) / 2, (h - 1) / 2, "wx", ms=9, mew=1.5, label="image centre")
    ax.set(
        xlim=(0, w - 1),
        ylim=(h - 1, 0),
        xlabel="u (px)",
        ylabel="v (px)",
        aspect="equal",
        title=f"Distortion and tilt: max {mag.max():.1f} px (arrows to scale, 1:1)",
    )
    ax.legend(fontsize=8, loc="upper right")
    _save(fig, out / FIGURES[3][0])
    plt.close(fig)

    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    pw = pts.points_w
    ax.scatter(pw[:, 0], pw[:, 1], pw[:, 2], s=1, c="0.4", label="target points")
    centroid = pw.mean(axis=0)
    everything = [pw]
    for v, pose in enumerate(cam.poses):
        s_mat = pose.matrix
        c = -s_mat.T @ np.asarray(pose.tvec_mm)
        everything.append(c[None])
        # the optic axis, drawn from the camera to the depth of the target's centroid
        axis = s_mat.T @ np.array([0, 0, 0.9 * float(s_mat[2] @ (centroid - c))])
        ax.scatter(*c, color=colours(v % colours.N), s=25)
        ax.plot(*np.column_stack([c, c + axis]), color=colours(v % colours.N), lw=1.5)
        ax.text(*c, f" {cam.view_ids[v]}", fontsize=7)
    ax.set(xlabel="X (mm)", ylabel="Y (mm)", zlabel="Z (mm)", title="Camera centres and optic axes")
    ax.set_box_aspect(np.maximum(np.ptp(np.vstack(everything), axis=0), 1e-9))  # true proportions
    ax.legend(fontsize=8, loc="upper left")
    _save(fig, out / FIGURES[4][0])
    plt.close(fig)

    pu = cam.doc.get("projection_uncertainty")
    fig, ax = plt.subplots(figsize=(8, 6.3))
    if pu:
        z = np.array([[np.nan if x is None else x for x in row] for row in pu["sigma_px"]])
        cs = ax.contourf(pu["u"], pu["v"], z, levels=12, cmap="magma")
        fig.colorbar(cs, ax=ax, label="1-sigma, major axis (px)")
        ax.plot(pts.pixels[:, 0], pts.pixels[:, 1], ",", color="c", alpha=0.5)
        ax.set_title(
            f"Projection uncertainty: {pu['at_centre_px']:.3f} px at the centre, {pu['max_px']:.3f} px at worst"
        )
    else:
        ax.text(0.5, 0.5, "no projection_uncertainty in this calibration file", ha="center", transform=ax.transAxes)
    ax.set(xlim=(0, w - 1), ylim=(h - 1, 0), xlabel="u (px)", ylabel="v (px)", aspect="equal")
    fig.tight_layout()
    _save(fig, out / FIGURES[5][0])
    plt.close(fig)

    write_atomic(out / "index.html", _html(cam, rms, len(res)))
    return out / "index.html"


def _html(cam: CameraFile, rms: float, n_points: int) -> str:
    d, u = cam.doc, cam.doc.get("uncertainty", {})

    def row(name, value, sigma, unit):
        s = "" if sigma is None else f"{sigma:.3g}"
        return f"<tr><td>{name}</td><td>{value:.8g}</td><td>{s}</td><td>{unit}</td></tr>"

    def g(doc, *keys):
        try:
            for k in keys:
                doc = doc[k]
            return float(doc)
        except (KeyError, IndexError, TypeError, ValueError):
            return None

    rows = [
        row("focal length", d["focal_length_mm"], g(u, "focal_length_mm"), "mm"),
        row("u0 (centre of distortion)", d["center_of_distortion_px"][0], g(u, "center_of_distortion_px", 0), "px"),
        row("v0", d["center_of_distortion_px"][1], g(u, "center_of_distortion_px", 1), "px"),
        row("k1", d["radial_mm"][0], g(u, "radial_mm", 0), "mm^-2"),
        row("k2", d["radial_mm"][1], g(u, "radial_mm", 1), "mm^-4"),
        row("tilt rho", d["tilt_deg"]["rho"], g(u, "tilt_deg", "rho"), "deg"),
        row("tilt sigma", d["tilt_deg"]["sigma"], g(u, "tilt_deg", "sigma"), "deg"),
        row("RMS reprojection error (recomputed)", rms, None, "px"),
    ]
    figs = "\n".join(
        f'<figure><img src="{html.escape(f)}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}</figcaption></figure>'
        for f, c in FIGURES
    )
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>tiltcal calibration report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}
td:first-child{{text-align:left}}figure{{margin:2em 0}}img{{max-width:100%}}figcaption{{color:#555}}</style>
</head><body>
<h1>Calibration report</h1>
<p>Method <b>{html.escape(str(d.get("method", "?")))}</b>, initialisation {html.escape(str(d.get("init", "?")))},
{n_points} points in {len(cam.poses)} view(s), image {cam.image_size[0]} x {cam.image_size[1]} px,
pixel pitch {cam.intrinsics.pixel_size_mm[0]:g} x {cam.intrinsics.pixel_size_mm[1]:g} mm.</p>
<table><tr><th>parameter</th><th>value</th><th>1-sigma</th><th>unit</th></tr>
{"".join(rows)}
</table>
{figs}
</body></html>
"""
