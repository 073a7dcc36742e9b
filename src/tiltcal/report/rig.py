"""The report of a rig (``tiltcal report RIG.json CAM1.csv CAM2.csv ...``): the rig's page, one report per camera.

The output folder holds ``rig.png`` (every camera's frustum and the target in each pose, in the reference camera's
frame), ``index.html`` (the cameras, their poses in the rig with sigmas, the target poses, the warnings) and, per
camera ``i`` of the rig (from 1), the folder ``camera_i`` with the single camera's report
(:func:`tiltcal.report.html.write_report`: its residuals, distortion, poses and projection uncertainty). Each
folder is replaced whole, the rig's ``index.html`` last; the points CSVs are checked against the rig file first.
"""

from __future__ import annotations

import html
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import output_dir, output_files, write_text
from tiltcal.base.errors import InputError, shorten
from tiltcal.formats.rig_file import RigFile
from tiltcal.model.points import PointSet
from tiltcal.report.html import check_pair, plot_poses, write_report

__all__ = ["RIG_FILES", "camera_folder", "write_rig_report"]

RIG_FILES = ("rig.png", "index.html")


def camera_folder(i: int) -> str:
    """Camera ``i``'s (0-based) folder in a rig's report: ``camera_1``, ``camera_2``... (a name may not be a path)."""
    return f"camera_{i + 1}"


def check_rig_points(rig: RigFile, captures: Sequence[PointSet]) -> None:
    """Refuse points CSVs that are not the rig's cameras', in its order (one line naming the camera)."""
    if len(captures) != len(rig.cameras):
        raise InputError(f"{len(captures)} points CSV(s) for a rig of {len(rig.cameras)} cameras: give one per "
                         f"camera, in the rig's order ({', '.join(shorten(n) for n in rig.names)})")
    for cam, pts in zip(rig.cameras, captures):
        try:
            check_pair(cam.calibration, pts)
        except InputError as exc:
            raise InputError(f"camera {shorten(cam.name)}: not its points CSV: {exc}") from None


def target_points(rig: RigFile, captures: Sequence[PointSet]) -> np.ndarray:
    """Every camera's target points in each view's target pose, in the reference camera's frame (N, 3), mm."""
    index = {v: i for i, v in enumerate(rig.view_ids)}
    out = []
    for pts in captures:
        for k, label in enumerate(pts.view_ids):
            pose = rig.target_poses[index[label]]
            out.append(pose.to_lens(pts.points_w[pts.view == k]))
    return np.vstack(out)


def write_rig_report(
    rig: RigFile, captures: Sequence[PointSet], out_dir: str | os.PathLike, progress: bool | None = None
) -> Path:
    """Check the CSVs (:func:`check_rig_points`), then write each camera's report, ``rig.png`` and ``index.html``."""
    check_rig_points(rig, captures)
    with output_dir(out_dir) as out:
        for i, (cam, pts) in enumerate(zip(rig.cameras, captures)):
            write_report(cam.calibration, pts, out / camera_folder(i), progress)
        with output_files(out, RIG_FILES) as stage:
            plot_poses([c.rig_pose for c in rig.cameras], rig.names, target_points(rig, captures),
                       [c.calibration.intrinsics for c in rig.cameras],
                       [c.calibration.image_size for c in rig.cameras], stage / RIG_FILES[0])
            write_text(stage / RIG_FILES[1], rig_page(rig))
    return Path(out_dir) / RIG_FILES[1]


def rig_page(rig: RigFile) -> str:
    """The rig's ``index.html``."""
    doc = rig.to_dict()
    rows = []
    for i, (cam, entry) in enumerate(zip(rig.cameras, doc["cameras"])):
        cf = cam.calibration
        pose = entry["rig_pose"]
        angle = np.degrees(np.linalg.norm(pose["rvec"]))
        sigma = np.degrees(max(pose["rvec_sigma"]))
        where = "reference" if i == 0 else (
            f"{doc['baseline_mm'][cam.name]:.5g} mm away, turned {angle:.4g} deg (rotation +- {sigma:.2g} deg, "
            f"translation +- {max(pose['tvec_sigma_mm']):.2g} mm)"
        )
        rows.append(
            f"<tr><td><a href='{camera_folder(i)}/index.html'>{html.escape(cam.name)}</a></td>"
            f"<td>{html.escape(cf.model.name)}</td><td>{cf.intrinsics.focal_length_mm:.6g} mm</td>"
            f"<td>{cf.rms_px:.4f} px</td><td>{len(cf.views)}</td><td>{html.escape(where)}</td></tr>"
        )
    warnings = "".join(f"<li>{html.escape(w['message'])}</li>" for w in rig.warnings)
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>tiltcal rig report</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}td,th{{padding:2px 10px;text-align:left}}</style>
</head><body>
<h1>Rig of {len(rig.cameras)} cameras</h1>
<p>{len(rig.view_ids)} target poses; RMS {rig.rms_px:.4f} px over every camera's points used. Poses in the rig are
camera-from-reference, the reference being the first camera; each camera's page has its residuals.</p>
<table><tr><th>camera</th><th>model</th><th>focal length</th><th>RMS</th><th>views</th><th>pose in the rig</th></tr>
{''.join(rows)}</table>
{f'<h2>Warnings</h2><ul>{warnings}</ul>' if warnings else ''}
<h2>The rig</h2>
<p>Every camera's frustum and the target in each pose, in the reference camera's frame (mm).</p>
<img src="{RIG_FILES[0]}" alt="the rig">
</body></html>
"""
