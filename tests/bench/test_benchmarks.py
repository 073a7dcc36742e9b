"""Miniature runs of the benchmarks, so that they keep working with the library (not timings)."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))

import bench_accuracy  # noqa: E402
import bench_cod  # noqa: E402
import bench_experiments  # noqa: E402
import bench_io  # noqa: E402
import bench_models  # noqa: E402
import bench_outliers  # noqa: E402
import bench_rig  # noqa: E402
import bench_selection  # noqa: E402
import bench_speed  # noqa: E402


def test_accuracy_benchmark_runs_and_is_near_the_bound():
    res = bench_accuracy.main(trials=4, levels=(0.2,))
    r = res[0.2]
    assert np.all(r["tiltcal"] < 2.5) and np.all(np.abs(r["sigma_over_crlb"] - 1) < 0.05)
    assert "| sigma |" in bench_accuracy.report(res)


def test_cod_and_selection_benchmarks_run():
    rows = bench_cod.main(trials=1, levels=(0.1,))
    assert [r[1] for r in rows] == ["residual", "paper"] and all(r[3] < 10 for r in rows)
    sel = bench_selection.main(trials=2, levels=(0.5,))
    assert sel[0][2] == 0 and sel[0][3] == 0
    assert "Eq. 36" in bench_selection.report(sel)


def test_speed_benchmark_runs_side_by_side_and_plots(tmp_path):
    d = bench_speed.dataset(5)
    assert len(d.poses) == 11 and 900 < len(d.pixels) < 1200
    res = bench_speed.main(views=(10,), corners=(5,), repeats=1, process_repeats=1, memory_views=12,
                           detect_repeats=1, detect_images=1, full_25d=False)
    first = res["views"][0]
    assert first["views"] == 10 and first["ref"] > 0
    assert all(first[k] > 0 for k in bench_speed.CONFIGS) and [r["data"] for r in res["views"]] == ["10"]
    assert all(r["exit"] == 0 and r["peak_mb"] > 0 for r in res["memory"].values())
    assert res["detect"]["images"] == 1 and res["detect"]["ours"] > 0 and res["detect"]["ref"] > 0
    assert all(r["default_first"] > 0 and r["k2+tilt"] > 0 for r in res["process"].values())
    text = bench_speed.report(res)
    assert "| 10 views |" in text and "12 planar views" in text and "peak memory" in text and "cornerSubPix" in text
    bench_speed.plot(res, tmp_path / "speed.png")
    assert (tmp_path / "speed.png").stat().st_size > 1000


def test_render_and_report_timings_run():
    text = bench_speed.render_and_report(repeats=1, n_images=1, report_views=5)
    assert "| rendering one 640 x 480 checkerboard image |" in text and "`tiltcal report` of 5 planar views" in text


def test_experiments_benchmark_runs_on_local_workers():
    res = bench_experiments.main(trials=2, levels="0.1,0.2", cameras=3, workers_tried=(2,))  # one cluster each
    assert [r[0] for r in res["sweep"]] == [2] and all(r[4] == 3 for r in res["batch"])
    assert "cameras per second" in bench_experiments.report(res)


def test_outlier_and_io_benchmarks_run(tmp_path):
    rows = bench_outliers.main(trials=2, fractions=(0.0, 0.05))
    assert rows[1]["outliers_found"] == rows[1]["outliers_planted"] > 0
    assert rows[1]["tiltcal_z"] < 3 < rows[1]["opencv_z"]
    bench_outliers.plot(rows, tmp_path / "o.png")
    assert "OpenCV" in bench_outliers.report(rows) and (tmp_path / "o.png").exists()
    io = bench_io.main(rows=20_000)
    assert io["rows"] == 20_000 and io["peak_mb"] > 0


def test_sigma_benchmark_runs():
    import bench_sigma

    rows = bench_sigma.main(trials=3, views=(1,), levels=(1.0,))
    assert rows[0]["refused"] == 0 and 0.1 < rows[0]["lambda"] < 3.0
    assert "| views |" in bench_sigma.report(rows)


def test_models_benchmark_runs_and_auto_is_right_on_clear_cases(tmp_path):
    res = bench_models.main(seeds=1, cases=("plain", "tilt"), geometries=("planar",), real_sets=("zhang",),
                            families=("k1k2", "k1k2+p1p2+tilt"), workers=1)
    rows = {r["case"]: r for r in res["synthetic"]}
    assert rows["plain"]["verdict"] == "neither" and rows["tilt"]["verdict"] == "tilt"
    for r in rows.values():
        errors = [r[k] for k in ("tiltcal_rot", "tiltcal_norot", "opencv_rot", "opencv_norot")]
        assert np.all(np.isfinite(errors)) and r["tiltcal_rot"] < 0.5 and r["tiltcal_rot"] < 1.5 * r["opencv_rot"]
    real = res["real"][0]
    assert set(real["held_out"]) == {"auto", "k1k2", "k1k2+p1p2+tilt"}
    assert all(0.2 < h < 0.5 for h in real["held_out"].values())
    assert real["held_out"]["auto"] <= 1.01 * min(real["held_out"].values())
    assert all(0.95 < c["linearised"] / c["exact"] < 1.05 for c in real["check"])
    text = bench_models.report(res)
    assert "| tiltcal auto |" in text and "| plain | planar | neither |" in text
    bench_models.plot(res, tmp_path / "m.png")
    assert (tmp_path / "m.png").stat().st_size > 1000


def test_image_benchmark_runs_seeded():
    """Issue 12's benchmark in miniature: one rendered pose for the corners, one planar capture calibrated."""
    import bench_images

    cfg = bench_images.Config(cameras=("tilt 5",), blurs=(0.8,), noises=(1.0,), images=1, captures=1, supersample=4,
                              supersample_cal=4, planar_views=4, workers=1)
    res = bench_images.main(cfg)
    stats = {d: bench_images.corner_stats(e) for d, e in res["cells"][0]["errors"].items()}
    assert set(stats) == {"sb", "classic", "tiltcal"}
    assert stats["sb"]["missed"] == stats["classic"]["missed"] == stats["tiltcal"]["missed"] == 0
    assert 0.005 < stats["sb"]["rms"] < 0.06 and 0.005 < stats["classic"]["rms"] < 0.08
    # OpenCV's own corners (refine="none"), which tiltcal's refiner must beat by half
    assert stats["tiltcal"]["dropped"] == 0 and stats["tiltcal"]["rms"] < 0.5 * stats["sb"]["rms"]
    assert 0.5 < res["cells"][0]["z_rms"] < 2
    cap = res["captures"][0]
    assert cap["kind"] == "planar" and cap["camera"] == "tilt 5" and cap["images"] == 4
    assert cap["corner_rms"]["tiltcal"] < 0.5 * cap["corner_rms"]["sb"]
    ocv = cap["results"]["OpenCV, sb corners"]
    assert ocv["centre_px"] < 3 and ocv["tilt_deg"] < 0.3 and abs(ocv["f_pct"]) < 0.5
    fit = cap["results"]["tiltcal k2+tilt, tiltcal corners"]
    assert fit["centre_px"] < 3 and fit["tilt_deg"] < 0.3
    text = bench_images.report(res)
    assert "(a) Corner error" in text and "(c) Sigma honesty" in text and "| planar | tilt 5 | 1 |" in text


def test_coverage_benchmark_runs_and_scores_a_cell():
    import bench_coverage

    row = bench_coverage.cell("tilt", "planar", "white", "k2+tilt", range(3))
    assert row["seeds"] == 3 and row["refused"] == 0 and 0 < row["rho"] < 4 and row["proj_ratio"] > 0
    assert row["verdicts"] == "tilt:3" and "| truth |" in bench_coverage.report([row])
    refused = {k: v for k, v in row.items() if not k.startswith("proj_")}  # a cell whose captures were all refused
    assert bench_coverage.report([row, refused]).splitlines()[-1].count("nan") >= 3
    video = bench_coverage.capture("plain", "planar", "video", 0)
    assert len(np.unique(video.view)) == 96 and len(video.poses) == 96


def test_trust_benchmark_sorts_outcomes():
    import bench_trust

    cases = {c.name: c for c in bench_trust.CASES}
    rows = [bench_trust.cell(cases[n], range(1)) for n in ("clean plain", "pitch 0.3 % off", "bowed 0.5 mm")]
    assert [r["right"] for r in rows] == [1, 0, 0]
    assert rows[1]["refused"] == 1 and "pixel pitch ratio" in rows[1]["refusals"]
    assert rows[2]["warned"] == 1 and "target-warp:1" in rows[2]["warnings"]
    text = bench_trust.report({"cases": rows, "real": [], "seconds": 1})
    assert "Good captures" in text and "| pitch 0.3 % off | 1 | 1 |" in text


def test_the_trust_panels_once_refused_captures_are_calibrated_right():
    import bench_trust

    telephoto = bench_trust.trial(("telephoto", 10))  # k3 chosen left u0 free (near-singular): refused
    assert telephoto["outcome"] == "warned" and telephoto["model"] == "k2" and telephoto["codes"] == ["no-distortion"]
    stretched = bench_trust.trial(("print stretched 0.3 %", 0))  # refused as systematic, or wrong
    assert stretched["outcome"] == "warned" and stretched["codes"] == ["target-stretch"] and stretched["z"] < 4


def test_rig_benchmark_runs_and_scores_a_capture():
    run = bench_rig.one(1)
    for model in bench_rig.MODELS:
        assert "refused" not in run[model] and np.all(np.abs(run[model]["z"]) < 5)
        assert run[model]["tri"] < 3 * run["opencv"]["tri"] + 0.1
    assert run["opencv"]["mode"] in ("fixed", "refined")
    assert "| k2+tilt | 0 |" in bench_rig.report([run])
