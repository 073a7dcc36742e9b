"""The paper's experiments in miniature, the dask engine on a loopback cluster, fleet batches."""

import csv
import json

import numpy as np
import pytest

from tiltcal.cli.main import main
from tiltcal.fleet.batch import plan_batch, run_batch
from tiltcal.formats.points_csv import write_points_csv
from tiltcal.report.figures import plot_cod_study
from tiltcal.sim.experiments import SWEEP_PARAMETERS, cod_study, noise_sweep, parse_levels, simulated_table1
from tiltcal.sim.simulate import multiview_dataset, random_camera

# one worker runs this module (pytest -n 2 --dist loadgroup): its module fixtures are made once, not per worker
pytestmark = pytest.mark.xdist_group("experiments")

LEVELS = (0.1, 0.5, 1.0)


@pytest.fixture(scope="module")
def sweep():
    return noise_sweep(LEVELS, trials=8, seed=3, progress=False)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        protocol="tcp://",
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
    ) as c:
        yield c


def _get(rows, name, stage, level, key):
    return next(r[key] for r in rows if r["parameter"] == name and r["stage"] == stage and r["level_px"] == level)


def test_sweep_errors_grow_with_noise(sweep):
    for name in SWEEP_PARAMETERS:
        rms = [_get(sweep, name, "refined", lv, "rms_abs_error") for lv in LEVELS]
        assert rms[0] < rms[1] < rms[2], (name, rms)
        if name != "rho":  # rho = 0: no relative error
            std = [_get(sweep, name, "refined", lv, "std_rel_error_pct") for lv in LEVELS]
            assert std[0] < std[2], (name, std)
        else:
            assert np.isnan(_get(sweep, name, "refined", 0.5, "mean_rel_error_pct"))


def test_sweep_refined_within_1_5_cramer_rao(sweep):
    for name in SWEEP_PARAMETERS:
        z = [
            _get(sweep, name, "refined", lv, "rms_abs_error") / _get(sweep, name, "refined", lv, "crlb_sigma")
            for lv in LEVELS
        ]
        assert np.sqrt(np.mean(np.square(z))) <= 1.5, (name, z)  # pooled over the 24 trials
        assert max(z) <= 2.0, (name, z)


def test_sweep_on_a_loopback_cluster_equals_in_process(sweep, cluster):
    remote = noise_sweep(LEVELS[:2], trials=8, seed=3, scheduler=cluster.scheduler_address, progress=False)
    local = [r for r in sweep if r["level_px"] in LEVELS[:2]]
    for a, b in zip(remote, local):
        assert a["parameter"] == b["parameter"] and a["stage"] == b["stage"]
        assert a["rms_abs_error"] == pytest.approx(b["rms_abs_error"], rel=1e-9)


def test_table1_grac_beats_rac_on_the_tilted_camera():
    tab = simulated_table1(seed=1)
    cols = tab["columns"]
    v = dict(zip(cols, tab["values"].T))
    assert v["gRAC refined"][8] < 0.5 * v["RAC refined"][8]
    bias = lambda c: np.hypot(v[c][2] - v["truth"][2], v[c][3] - v["truth"][3])  # noqa: E731
    assert bias("RAC refined") > 10 * bias("gRAC refined")
    assert abs(v["gRAC refined"][7] - 4.23) < 0.05


def test_cod_study_and_figure(tmp_path):
    study = cod_study(grid=5, trials=1, half_width_px=20.0, progress=False)
    assert study["paper"].shape == (5, 5) and study["residual"].shape == (5, 5)
    # both criteria are lowest at the grid point nearest the truth (the grid centre)
    assert np.unravel_index(np.argmin(study["residual"]), (5, 5)) == (2, 2)
    assert np.unravel_index(np.argmin(study["paper"]), (5, 5)) == (2, 2)
    assert {r["method"] for r in study["comparison"]} == {"residual", "paper"}
    plot_cod_study(study, tmp_path / "cod.png")
    assert (tmp_path / "cod.png").stat().st_size > 10_000


def test_parse_levels():
    assert np.allclose(parse_levels("0.05:1.0:0.05"), np.arange(1, 21) * 0.05)
    assert np.allclose(parse_levels("0.1,0.3"), [0.1, 0.3])
    for bad in ["", "a:b:c", "1:0:0.1", "0.1:1:0", "-1"]:
        with pytest.raises(ValueError):
            parse_levels(bad)


def _fleet(tmp_path):
    files = []
    for i in range(3):
        cam = random_camera(np.random.default_rng(i), max_tilt_deg=5)
        d = multiview_dataset(cam, n_views=3, noise_px=0.1, seed=i, corners=9)
        p = tmp_path / f"cam{i}.csv"
        write_points_csv(p, ["a", "b", "c"], d.view, d.points_w, d.pixels)
        files.append(p)
    (tmp_path / "short.csv").write_text("view,X,Y,Z,u,v\na,1,2,3\n")
    (tmp_path / "flat.csv").write_text(
        "view,X,Y,Z,u,v\n" + "".join(f"a,{i},{2 * i},{3 * i},{i},{2 * i}\n" for i in range(20))
    )
    return files + [tmp_path / "short.csv", tmp_path / "flat.csv", tmp_path / "missing.csv"]


def test_batch_mixed_good_and_bad_on_a_cluster(tmp_path, cluster):
    files = _fleet(tmp_path)
    out = tmp_path / "out"
    rows = run_batch(
        plan_batch(files, (0.01, 0.01), (640, 480)), out, scheduler=cluster.scheduler_address, progress=False
    )
    status = {r["file"].split("/")[-1]: r for r in rows}
    assert [status[f"cam{i}.csv"]["status"] for i in range(3)] == ["ok"] * 3
    assert "4 fields" in status["short.csv"]["error"] and "collinear" in status["flat.csv"]["error"]
    assert "cannot read" in status["missing.csv"]["error"]
    summary = list(csv.DictReader((out / "summary.csv").open()))
    assert len(summary) == 6 and sorted(p.name for p in out.iterdir()) == [
        "cam0.json",
        "cam1.json",
        "cam2.json",
        "summary.csv",
    ]
    doc = json.loads((out / "cam1.json").read_text())
    assert float(summary[1]["rms_px"]) == pytest.approx(doc["rms_px"])


def test_batch_cli_with_manifest_and_local_workers(tmp_path, capsys):
    files = _fleet(tmp_path)[:3]
    manifest = tmp_path / "m.csv"
    manifest.write_text("file,sx,sy,width,height\n" + "".join(f"{f.name},0.01,0.01,640,480\n" for f in files[1:]))
    rc = main(
        [
            "batch",
            str(files[0]),
            "--manifest",
            str(manifest),
            "--pixel-size",
            "0.01",
            "0.01",
            "--image-size",
            "640",
            "480",
            "-o",
            str(tmp_path / "o"),
            "--workers",
            "2",
        ]
    )
    assert rc == 0
    assert "3 of 3 cameras calibrated" in capsys.readouterr().out
    rc = main(["batch", str(tmp_path / "nothere.csv"), "-o", str(tmp_path / "o2")])
    assert rc == 1  # a failed camera: reported, not fatal
    assert "no pixel size" in capsys.readouterr().err


def test_experiment_commands_write_their_files(tmp_path, capsys):
    assert main(["experiment", "noise-sweep", "-o", str(tmp_path / "ns"), "--trials", "2", "--levels", "0.1,0.3"]) == 0
    rows = list(csv.DictReader((tmp_path / "ns" / "noise_sweep.csv").open()))
    assert len(rows) == 2 * 2 * len(SWEEP_PARAMETERS)
    assert (tmp_path / "ns" / "noise_sweep.png").stat().st_size > 20_000
    assert main(["experiment", "rac-vs-grac", "-o", str(tmp_path / "t")]) == 0
    md = (tmp_path / "t" / "table.md").read_text()
    assert "gRAC refined" in md and "reprojection error" in md
    simulated, zhang = md.split("### Real: Zhang")  # the simulated camera in mm, Zhang's points (pitch 1 1) in px
    assert "| k1 (mm^-2) |" in simulated and "| k1 (px^-2) |" in zhang and "| k2 (px^-4) |" in zhang
    assert "mm^-" not in zhang.split("\n\n")[1]
    assert main(["experiment", "noise-sweep", "-o", str(tmp_path / "x"), "--levels", "1:0:1"]) == 2
