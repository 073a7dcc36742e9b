"""The visual report (tiltcal.report.html): it shows calibrate's numbers, marks the outliers, checks its inputs."""

import os
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.quiver import QuiverKey

from tiltcal.base.errors import InputError
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.points_csv import read_points_csv, write_points_csv
from tiltcal.model.camera import look_at_pose, project
from tiltcal.model.parameters import LENS_PARAMETER_NAMES
from tiltcal.model.points import PointSet
from tiltcal.report import html as rh
from tiltcal.report.figures import view_styles
from tiltcal.report.text import intrinsic_rows
from tiltcal.sim.simulate import board_points, multiview_dataset, paper_camera
from tiltcal.solve.pipeline import calibrate

LABELS = ("left", "right", "top", "bottom")
N_OUTLIERS = 6


@dataclass
class Case:
    cf: CalibrationFile
    pts: PointSet
    rows: np.ndarray  # the planted outliers, data rows of the CSV
    folder: Path


def _rms(res):
    return float(np.sqrt(np.mean(np.sum(res**2, axis=1))))


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> Case:
    """A calibration with outliers, its JSON and its points CSV, both read back from disk.

    Six pixels are moved by 20 px before calibrating; calibrate rejects exactly those six.
    """
    d = multiview_dataset(paper_camera(), n_views=4, noise_px=0.1, seed=1, corners=11)
    rng = np.random.default_rng(7)
    rows = np.sort(rng.choice(len(d.pixels), N_OUTLIERS, replace=False))
    ang = rng.uniform(0, 2 * np.pi, N_OUTLIERS)
    pix = d.pixels.copy()
    pix[rows] += 20.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    cal = calibrate(d.points_w, pix, np.array(LABELS)[d.view], (0.01, 0.01), d.image_size)
    assert np.array_equal(cal.outliers, rows)
    folder = tmp_path_factory.mktemp("report")
    CalibrationFile.from_calibration(cal).save(folder / "cal.json")
    write_points_csv(folder / "points.csv", LABELS, d.view, d.points_w, pix)
    return Case(CalibrationFile.load(folder / "cal.json"), read_points_csv(folder / "points.csv"), rows, folder)


@pytest.fixture(scope="module")
def report(case):
    """One report written to disk, every figure also kept (by file name) for inspection."""
    figures = {}
    real_save = rh.save_figure

    def keep(fig, path):
        figures[Path(path).name] = fig
        real_save(fig, path)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rh, "save_figure", keep)
        index = rh.write_report(case.cf, case.pts, case.folder / "out", processes=1)  # every figure drawn here
    return index, figures


def _texts(fig):
    """Every text of a figure: titles, legends, annotations, tick labels."""
    return [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text"))]


# --- the pair is checked --------------------------------------------------------------------


def test_check_pair_uses_the_files_numbers_and_inliers(case):
    res_all = rh.residuals(case.cf, case.pts)
    checked = rh.check_pair(case.cf, case.pts)
    assert np.array_equal(np.flatnonzero(~checked.inlier), case.rows)
    assert checked.rms_px == case.cf.rms_px
    assert np.array_equal(checked.view_rms_px, [v.rms_px for v in case.cf.views])
    # recomputed over the inliers, calibrate's RMS comes back; over every point it would not
    assert _rms(res_all[checked.inlier]) == pytest.approx(case.cf.rms_px, rel=1e-6)
    assert _rms(res_all) > 2 * case.cf.rms_px
    for v, rec in enumerate(case.cf.views):
        assert _rms(res_all[checked.inlier & (case.pts.view == v)]) == pytest.approx(rec.rms_px, rel=1e-6)


def _relabelled(case):
    return case.cf, replace(case.pts, view_ids=(*LABELS[:3], "other"))


def _row_dropped(case):
    last = int(np.flatnonzero(case.pts.view == 3)[-1])  # after every outlier row
    assert last > case.rows.max()
    keep = np.arange(len(case.pts.view)) != last
    p = case.pts
    return case.cf, PointSet(p.view_ids, p.view[keep], p.points_w[keep], p.pixels[keep])


def _other_noise(case):
    """Same views and counts, a CSV whose pixels carry other noise: only the RMS can tell."""
    p = case.pts
    pix = p.pixels + np.random.default_rng(3).normal(0.0, 0.05, p.pixels.shape)
    path = case.folder / "other_noise.csv"
    write_points_csv(path, p.view_ids, p.view, p.points_w, pix)
    return case.cf, read_points_csv(path)


def _outlier_in_another_view(case):
    o = case.cf.outliers[0]
    other = next(label for label in LABELS if label != o.view)
    return replace(case.cf, outliers=(replace(o, view=other), *case.cf.outliers[1:])), case.pts


def _view_rms_swapped(case):
    v = case.cf.views
    swapped = (replace(v[0], rms_px=v[1].rms_px), replace(v[1], rms_px=v[0].rms_px), *v[2:])
    return replace(case.cf, views=swapped), case.pts


@pytest.mark.parametrize(
    "make, reason",
    [
        (_relabelled, "labels differ"),
        (_row_dropped, "'bottom' has"),
        (_other_noise, "the RMS over the points used is"),
        (_outlier_in_another_view, "outlier row"),
        (_view_rms_swapped, "view 'left': RMS"),
    ],
)
def test_a_mismatched_pair_raises_before_creating_the_folder(case, tmp_path, make, reason):
    cf, pts = make(case)
    out = tmp_path / "never" / "made"
    with pytest.raises(InputError, match=reason) as err:
        rh.write_report(cf, pts, out)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "never").exists()


def test_the_report_drawn_in_two_processes_is_the_one_drawn_in_one(case, report, tmp_path):
    # the command, in a process of its own (one thread: it forks; this test process may hold other tests' threads)
    script = (
        "import os, sys\n"
        "from tiltcal.cli.main import main\n"
        "forks, real = [], os.fork\n"
        "os.fork = lambda: forks.append(1) or real()\n"
        "rc = main(['report', sys.argv[1], sys.argv[2], '-o', sys.argv[3], '-q'])\n"
        "print(rc, len(forks))\n"
    )
    two = tmp_path / "two"
    cmd = [sys.executable, "-c", script, str(case.folder / "cal.json"), str(case.folder / "points.csv"), str(two)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    forked = sys.platform.startswith("linux") and len(os.sched_getaffinity(0)) >= 2
    assert run.stdout.split()[-2:] == ["0", "1" if forked else "0"], run.stderr
    one = report[0].parent
    assert sorted(p.name for p in two.iterdir()) == sorted(rh.REPORT_FILES)
    assert all((two / n).read_bytes() == (one / n).read_bytes() for n in rh.REPORT_FILES)


# --- the page -------------------------------------------------------------------------------------


def test_the_page_shows_calibrates_rms_and_counts_the_outliers(case, report):
    index, _ = report
    page = index.read_text()
    n_used = case.cf.n_points - N_OUTLIERS
    assert f"RMS reprojection error over the {n_used} points used ({N_OUTLIERS} outliers rejected)" in page
    assert f"<td>{case.cf.rms_px:.5f}</td>" in page
    assert f"{_rms(rh.residuals(case.cf, case.pts)):.5f}" not in page  # never the RMS over every point
    for v in case.cf.views:
        assert f"<td>{v.rms_px:.5f}</td>" in page
    for o in case.cf.outliers:  # the table of rejected points
        assert f"<tr><td>{o.view}</td><td>{o.row}</td><td>{o.residual_px:.3f}</td></tr>" in page
        assert 19 < o.residual_px < 21
    for name, _ in rh.FIGURES:
        assert f'src="{name}"' in page
        assert (index.parent / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_parameter_table_uses_the_display_units(case):
    mm = rh.html_page(case.cf)
    px_cf = replace(case.cf, intrinsics=replace(case.cf.intrinsics, pixel_size_mm=(1.0, 1.0)))
    px = rh.html_page(px_cf)
    model = case.cf.model  # a row for each of the file's model's parameters
    mm_rows = intrinsic_rows(case.cf.intrinsics.vector(LENS_PARAMETER_NAMES), (0.01, 0.01), model)
    px_rows = intrinsic_rows(px_cf.intrinsics.vector(LENS_PARAMETER_NAMES), (1, 1), model)
    assert len(mm_rows) == len(px_rows) == model.n_parameters >= 7
    for (name, value, unit), page in zip((*mm_rows, *px_rows), [mm] * len(mm_rows) + [px] * len(px_rows)):
        assert f"<td>{name}</td><td>{value:.8g}</td>" in page and f"<td>{unit}</td>" in page
    assert "<td>px^-2</td>" in px and "mm" not in px.split("<table>")[1].split("</table>")[0]
    assert "<td>mm^-2</td>" in mm
    sigma_deg = np.degrees(case.cf.intrinsics.sigma)
    assert f"<td>sigma</td><td>{sigma_deg:.8g}</td>" in mm and 3 < sigma_deg < 5  # degrees, not radians
    assert "six PNG figures" in rh.__doc__ and len(rh.FIGURES) == 6


def test_the_page_says_when_outlier_rejection_was_off(case):
    page = rh.html_page(replace(case.cf, outlier_rejection=False, outliers=()))
    assert f"over the {case.cf.n_points} points used (outlier rejection off)" in page


# --- the figures ------------------------------------------------------------------------------------


def test_scatter_marks_outliers_and_counts_those_beyond_the_axes(case, report):
    fig = report[1]["residual_scatter.png"]
    ax = fig.axes[0]
    checked = rh.check_pair(case.cf, case.pts)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert f"{rh.OUTLIER_LABEL}: {N_OUTLIERS}" in labels
    assert any(f"RMS {case.cf.rms_px:.3f} px" in t for t in labels)
    assert set(LABELS) <= set(labels)
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    outl = lines[f"{rh.OUTLIER_LABEL}: {N_OUTLIERS}"]
    assert np.allclose(outl.get_xydata(), checked.px[~checked.inlier])
    assert outl.get_marker() != lines[LABELS[0]].get_marker()
    # the views' series hold the inliers only, all of them inside the axes
    assert sum(len(lines[label].get_xdata()) for label in LABELS) == case.cf.n_points - N_OUTLIERS
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    inl = checked.px[checked.inlier]
    assert x0 < inl[:, 0].min() and inl[:, 0].max() < x1 and y0 < inl[:, 1].min() and inl[:, 1].max() < y1
    outside = np.sum((np.abs(checked.px[:, 0]) > x1) | (np.abs(checked.px[:, 1]) > y1))
    assert outside == N_OUTLIERS
    assert f"beyond the axes: {outside} {rh.OUTLIER_LABEL}" in " ".join(t.get_text() for t in ax.texts)


def test_scatter_with_every_point_inside_says_nothing_is_beyond(tmp_path, monkeypatch):
    figs = []
    monkeypatch.setattr(rh, "save_figure", lambda fig, path: figs.append(fig))
    res = np.random.default_rng(0).normal(0, 0.1, (200, 2))
    rh.plot_residual_scatter(res, np.zeros(200, int), ["a"], np.ones(200, bool), _rms(res), tmp_path / "s.png")
    assert not figs[0].axes[0].texts and not any(rh.OUTLIER_LABEL in t for t in _texts(figs[0]))


def test_vectors_draw_inliers_as_arrows_and_outliers_apart(case, report):
    ax = report[1]["residual_vectors.png"].axes[0]
    (quiver,) = ax.collections
    assert len(quiver.U) == case.cf.n_points - N_OUTLIERS
    (outl,) = [ln for ln in ax.get_lines() if ln.get_label().startswith(rh.OUTLIER_LABEL)]
    assert np.allclose(outl.get_xydata(), case.pts.pixels[case.rows])
    (key,) = [a for a in ax.get_children() if isinstance(a, QuiverKey)]
    assert key.U == case.cf.rms_px and key.text.get_text() == f"{case.cf.rms_px:.3f} px (RMS)"


def test_view_bars_are_the_files_per_view_rms(case, report):
    fig = report[1]["view_rms.png"]
    ax = fig.axes[0]
    heights = [p.get_height() for p in ax.patches]
    assert heights == [v.rms_px for v in case.cf.views]
    (line,) = ax.get_lines()
    assert line.get_ydata()[0] == case.cf.rms_px
    rejected = np.bincount(case.pts.view[case.rows], minlength=4)
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    for label, k, tick in zip(LABELS, rejected, ticks):
        assert tick == (label if k == 0 else f"{label}\n{k} rejected")


def test_observed_points_are_visible_on_the_uncertainty_map(case, report):
    ax = report[1]["projection_uncertainty.png"].axes[0]
    used = [ln for ln in ax.get_lines() if ln.get_label().startswith("observed point used")]
    (pts,) = used
    assert pts.get_marker() == "o" and pts.get_markersize() >= 3 and pts.get_markeredgewidth() > 0
    assert pts.get_markeredgecolor() not in ("none", pts.get_markerfacecolor())
    assert len(pts.get_xdata()) == case.cf.n_points - N_OUTLIERS
    assert any(ln.get_label().startswith(rh.OUTLIER_LABEL) for ln in ax.get_lines())


def test_poses_figure_has_frustums_equal_scale_and_labels(case, report):
    ax = report[1]["poses.png"].axes[0]
    spans = np.array([np.ptp(ax.get_xlim3d()), np.ptp(ax.get_ylim3d()), np.ptp(ax.get_zlim3d())])
    aspect = np.asarray(ax.get_box_aspect())
    assert np.allclose(aspect / aspect[0], spans / spans[0])  # one mm as long on every axis
    # per camera: 4 edges from the centre, the 4 sides of the base, the optic axis (three collections)
    segments = [len(c.get_segments()) for c in ax.collections if hasattr(c, "get_segments")]
    assert sorted(segments) == sorted([4 * len(case.cf.views), 4 * len(case.cf.views), len(case.cf.views)])
    assert sorted(t.get_text() for t in ax.texts) == sorted(LABELS)
    # drawn over the frusta: mplot3d gives its collections zorders by depth when it draws
    FigureCanvasAgg(report[1]["poses.png"]).draw()
    assert min(t.get_zorder() for t in ax.texts) > max(c.get_zorder() for c in ax.collections)


def test_camera_frustum_reaches_the_image_corners(case):
    pose, intr, (w, h) = case.cf.poses[0], case.cf.intrinsics, case.cf.image_size
    f = rh.camera_frustum(intr, pose, (w, h), 40.0)
    assert np.allclose(f[0], rh.camera_centre(pose))
    assert np.allclose(pose.to_lens(f[1:])[:, 2], 40.0)
    assert np.allclose(project(intr, pose, f[1:]), [[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], atol=1e-6)


def test_pose_labels_never_overlap(tmp_path, monkeypatch):
    figs = []
    monkeypatch.setattr(rh, "save_figure", lambda fig, path: figs.append(fig))
    target = np.array([30.0, 30.0, 0.0])
    rng = np.random.default_rng(4)
    centres = target + np.column_stack([rng.normal(0, 15, (30, 2)), np.full(30, -200.0)])  # a tight cluster
    poses = [look_at_pose(c, target) for c in centres]
    ids = [f"view{v:02d}" for v in range(30)]
    rh.plot_poses(poses, ids, board_points(7, 10.0, (0.0, 20.0)), paper_camera(), (640, 480), tmp_path / "p.png")
    fig = figs[0]
    ax = fig.axes[0]
    renderer = FigureCanvasAgg(fig).get_renderer()  # closed figures lose their canvas
    boxes = [t.get_window_extent(renderer) for t in ax.texts]
    assert 1 <= len(boxes) <= rh.MAX_POSE_LABELS
    assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1 :])
    assert f"{len(boxes)} of 30 cameras labelled" in ax.get_title()


def test_view_styles_are_distinct_and_not_paired_pastels():
    styles = view_styles(25)
    assert len(set(styles)) == 25
    first = np.array([c for c, _ in styles[:10]])
    assert len({m for _, m in styles[:10]}) == 1 and styles[10][1] != styles[0][1]
    gaps = np.linalg.norm(first[:, None, :3] - first[None, :, :3], axis=2)
    assert gaps[~np.eye(10, dtype=bool)].min() > 0.2  # no light/dark pairs of one hue


def test_a_mismatched_pair_names_both_files(case, tmp_path, capsys):
    from tiltcal.cli.main import main

    cf, pts = _other_noise(case)
    cam, csv = tmp_path / "cam.json", tmp_path / "pts.csv"
    cf.save(cam)
    write_points_csv(csv, pts.view_ids, pts.view, pts.points_w, pts.pixels)
    assert main(["report", str(cam), str(csv), "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tiltcal: error: {csv} is not the points CSV of {cam}: the RMS") and err.count("\n") == 1


def test_an_undetermined_map_is_said_not_formatted(tmp_path):
    """A map with no finite value (null in the file) reads "undetermined" in the table and the report."""
    from tiltcal.report.text import format_table
    from tiltcal.sim.simulate import planar_dataset
    from tiltcal.solve.pipeline import calibrate

    d = planar_dataset(paper_camera(), 6, 0.1, seed=1)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size, model="k2+tilt", tilt_evidence=False)
    cf = CalibrationFile.from_calibration(cal)
    pu = dict(cf.projection_uncertainty, at_centre_px=None, median_px=None, max_px=None)
    pu["sigma_px"] = [[None] * len(pu["u"]) for _ in pu["v"]]
    blank = replace(cf, projection_uncertainty=pu)
    assert "undetermined at the centre, undetermined median" in format_table(blank)
    rh.plot_projection_uncertainty(pu, d.pixels, np.ones(len(d.pixels), bool), d.image_size, tmp_path / "u.png")
    assert (tmp_path / "u.png").stat().st_size > 0


def test_a_figure_of_very_many_points_draws_every_kth_and_says_so(tmp_path, monkeypatch):
    figs = []
    monkeypatch.setattr(rh, "save_figure", lambda fig, path: figs.append(fig))
    monkeypatch.setattr(rh, "MAX_ARROWS", 100)
    rng = np.random.default_rng(0)
    n = 1000
    pix, res = rng.uniform(0, 600, (n, 2)), rng.normal(0, 0.1, (n, 2))
    inlier = np.ones(n, bool)
    inlier[::97] = False
    rh.plot_residual_vectors(pix, res, inlier, 0.14, (320.0, 240.0), (640, 480), tmp_path / "v.png")
    ax = figs[-1].axes[0]
    quiver = next(c for c in ax.collections if hasattr(c, "U"))
    assert 90 <= len(quiver.U) <= 100 and "every 10th of 989 points drawn" in ax.get_title(loc="left")
    mask, k = rh.every_kth(inlier, 5000)
    assert k == 1 and np.array_equal(mask, inlier)  # few points: all of them
    mask, k = rh.every_kth(inlier, 100)
    assert k == 10 and mask.sum() == 99 and not mask[~inlier].any()


def test_thinned_figures_say_every_kth_in_english():
    assert [rh.ordinal(k) for k in (1, 2, 3, 4, 11, 12, 13, 21, 22, 102, 111)] == [
        "1st", "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "102nd", "111th"]
    assert rh._drawn(2, 18874) == "; every 2nd of 18,874 points drawn"
