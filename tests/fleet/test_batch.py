"""``batch`` loses nothing: unique output names, each JSON as its result arrives, a summary whatever happens.

In-process (no cluster) unless a test says otherwise; the cluster's failures are in test_cluster.py.
"""

import csv
import json
import re
import sys
import unicodedata
from pathlib import Path

import numpy as np
import pytest

from tiltcal.base.parallel import run_tasks
from tiltcal.cli.main import main
from tiltcal.fleet import batch
from tiltcal.fleet.batch import STATUSES, Camera, json_names, plan_batch, run_batch
from tiltcal.formats.points_csv import read_points_csv, write_points_csv
from tiltcal.sim.simulate import multiview_dataset, paper_camera
from tiltcal.solve.pipeline import CalibrationError

CALIBRATE = batch.calibrate_arrays
SIZES = ["--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]


def _cameras(tmp_path: Path, names) -> list[Path]:
    """A small points CSV per relative name, each from its own seed (so each JSON is its camera's)."""
    files = []
    for seed, name in enumerate(names, start=1):
        d = multiview_dataset(paper_camera(), n_views=3, noise_px=0.1, seed=seed, corners=9)
        files.append(tmp_path / name)
        files[-1].parent.mkdir(parents=True, exist_ok=True)
        write_points_csv(files[-1], ["a", "b", "c"], d.view, d.points_w, d.pixels)
    return files


def _summary(out: Path) -> list[dict]:
    return list(csv.DictReader((out / "summary.csv").open(encoding="utf-8")))


def _key(name: str) -> str:
    return unicodedata.normalize("NFC", name).casefold()


def test_json_names_unique_for_any_paths_even_casefolded():
    rng = np.random.default_rng(9)
    stems = ["good1", "GOOD1", "good1-2", "Good1-2", "good1-3", "a", "A", "a-2", "b", "caf\u00e9", "cafe\u0301"]
    folders = ["", "sub/", "x/y/", "SUB/"]
    for _ in range(500):
        picks = rng.integers(0, len(stems), rng.integers(1, 12))
        paths = [Path(folders[rng.integers(len(folders))] + stems[k] + ".csv") for k in picks]
        names = json_names([Camera(p, None, None) for p in paths])
        assert len({_key(n) for n in names}) == len(names), paths
        seen: set[str] = set()
        for p, n in zip(paths, names):
            # the first camera of a stem (casefolded) keeps <stem>.json; later ones <stem>-<n>.json
            first = _key(p.stem) not in seen
            seen.add(_key(p.stem))
            assert n == f"{p.stem}.json" if first else re.fullmatch(re.escape(p.stem) + r"-([2-9]|[1-9]\d+)\.json", n)
    # a file's own stem wins over another's "-2": good1-2.csv keeps good1-2.json
    cams = [Camera(Path(p), None, None) for p in ("good1.csv", "sub/good1.csv", "good1-2.csv")]
    assert json_names(cams) == ["good1.json", "good1-3.json", "good1-2.json"]
    assert json_names([Camera(Path(p), None, None) for p in ("A.csv", "a.csv")]) == ["A.json", "a-2.json"]


def test_colliding_inputs_each_get_their_own_json(tmp_path):
    files = _cameras(tmp_path, ["good1.csv", "sub/good1.csv", "good1-2.csv", "A.csv", "a.csv"])
    out = tmp_path / "out"
    rows = run_batch(plan_batch(files, (0.01, 0.01), (640, 480)), out, progress=False)
    assert [r["status"] for r in rows] == ["ok"] * 5
    assert [r["json"] for r in rows] == ["good1.json", "good1-3.json", "good1-2.json", "A.json", "a-2.json"]
    assert sorted(p.name for p in out.iterdir()) == sorted([r["json"] for r in rows] + ["summary.csv"])
    for row in _summary(out):  # every JSON is its own camera's, none overwritten by another
        assert float(row["rms_px"]) == pytest.approx(json.loads((out / row["json"]).read_text())["rms_px"])
    assert len({float(r["rms_px"]) for r in rows}) == 5


def test_summary_has_each_sigma_the_verdict_and_the_warning_codes(tmp_path):
    """A fleet is checked from summary.csv alone: every sigma, the model, the verdict, the warnings of its JSON."""
    files = _cameras(tmp_path, ["c1.csv", "c2.csv"])
    out = tmp_path / "out"
    run_batch(plan_batch(files, (0.01, 0.01), (640, 480)), out, progress=False)
    for row in _summary(out):
        doc = json.loads((out / row["json"]).read_text())
        sig = doc["uncertainty"]
        assert float(row["focal_length_mm_sigma"]) == pytest.approx(sig["focal_length_mm"], rel=1e-12)
        assert [float(row["u0_px_sigma"]), float(row["v0_px_sigma"])] == pytest.approx(sig["center_of_distortion_px"])
        assert float(row["rho_deg_sigma"]) == pytest.approx(sig["tilt_deg"]["rho"], rel=1e-9)
        assert float(row["sigma_deg_sigma"]) == pytest.approx(sig["tilt_deg"]["sigma"], rel=1e-9)
        for name in ("k1", "k2", "k3", "p1", "s4"):
            assert float(row[f"{name}_sigma"]) == pytest.approx(sig["distortion_mm"][name], rel=1e-12, abs=0)
        assert row["model"] == doc["model"] and row["verdict"] == doc["tilt_evidence"]["verdict"] != ""
        assert row["warnings"] == " | ".join(w["code"] for w in doc["warnings"])


def test_each_json_is_written_when_its_result_arrives(tmp_path, monkeypatch):
    files = _cameras(tmp_path, ["c1.csv", "c2.csv", "c3.csv"])
    out = tmp_path / "out"
    seen = []

    def calibrate_and_look(*args):
        # in-process the cameras run in order: when one starts, those before have their JSON and row
        seen.append((sorted(p.name for p in out.glob("*.json")), [r["status"] for r in _summary(out)]))
        return CALIBRATE(*args)

    monkeypatch.setattr(batch, "SUMMARY_EVERY_S", 0.0)
    monkeypatch.setattr(batch, "calibrate_arrays", calibrate_and_look)
    run_batch(plan_batch(files, (0.01, 0.01), (640, 480)), out, progress=False)
    assert seen == [
        ([], ["unfinished"] * 3),
        (["c1.json"], ["ok", "unfinished", "unfinished"]),
        (["c1.json", "c2.json"], ["ok", "ok", "unfinished"]),
    ]
    assert [r["status"] for r in _summary(out)] == ["ok"] * 3


def test_a_failed_calibration_is_never_ok(tmp_path, monkeypatch, capsys):
    files = _cameras(tmp_path, ["c1.csv", "c2.csv", "c3.csv"])

    def gate(*args):  # the acceptance gate rejects the second camera's fit
        if np.array_equal(args[1], read_points_csv(files[1]).pixels):
            raise CalibrationError("the fit failed the acceptance gate (rms 9 px)")
        return CALIBRATE(*args)

    monkeypatch.setattr(batch, "calibrate_arrays", gate)
    out = tmp_path / "out"
    assert main(["batch", *map(str, files), *SIZES, "-o", str(out)]) == 1
    assert [r["status"] for r in _summary(out)] == ["ok", "error", "ok"]
    assert _summary(out)[1]["error"] == "the fit failed the acceptance gate (rms 9 px)"
    assert sorted(p.name for p in out.iterdir()) == ["c1.json", "c3.json", "summary.csv"]
    assert capsys.readouterr().err == f"tiltcal: {files[1]}: the fit failed the acceptance gate (rms 9 px)\n"


def test_a_json_path_that_is_a_folder_is_that_cameras_error(tmp_path, capsys):
    files = _cameras(tmp_path, ["c1.csv", "c2.csv"])
    out = tmp_path / "out"
    (out / "c1.json").mkdir(parents=True)
    assert main(["batch", *map(str, files), *SIZES, "-o", str(out)]) == 1
    rows = _summary(out)
    assert [r["status"] for r in rows] == ["error", "ok"] and rows[0]["json"] == ""
    assert rows[0]["error"].startswith(f"cannot write {out / 'c1.json'}: ")
    assert (out / "c1.json").is_dir() and json.loads((out / "c2.json").read_text())["n_points"] > 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"tiltcal: {files[0]}: cannot write {out / 'c1.json'}")


def test_a_cluster_that_cannot_start_leaves_a_summary(tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")

    def nanny_fails(*args, **kwargs):
        raise RuntimeError("Nanny failed to start.")

    monkeypatch.setattr(distributed, "LocalCluster", nanny_fails)
    files = [*_cameras(tmp_path, ["c1.csv", "c2.csv"]), tmp_path / "missing.csv"]
    out = tmp_path / "out"
    assert main(["batch", *map(str, files), *SIZES, "-o", str(out), "--workers", "2"]) == 2
    rows = _summary(out)
    assert [r["status"] for r in rows] == ["unfinished", "unfinished", "error"]
    reason = "cannot start a local cluster of 2 workers: Nanny failed to start."
    assert rows[0]["error"] == rows[1]["error"] == reason
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == f"tiltcal: error: 2 of 3 cameras unfinished: {reason}" and len(err) == 2
    assert sorted(p.name for p in out.iterdir()) == ["summary.csv"]


def test_run_tasks_hands_each_result_over_as_it_arrives():
    got = []
    out = run_tasks(divmod, [(7, 2), (1, 0), (9, 3)], on_result=lambda i, r: got.append((i, r)))
    assert out[0] == (3, 1) and isinstance(out[1], ZeroDivisionError) and out[2] == (3, 0)
    assert got == list(enumerate(out)) and run_tasks(divmod, []) == []


def test_statuses_are_documented():
    section = (Path(__file__).parents[2] / "docs" / "fleet.md").read_text(encoding="utf-8")
    for status in STATUSES:
        assert f"``{status}``" in batch.__doc__ and f"`{status}`" in section


def test_batch_refuses_to_overwrite_an_input(tmp_path):
    from tiltcal.sim.simulate import paper_dataset

    d = paper_dataset(0.1, seed=3)
    out = tmp_path / "out"
    out.mkdir()
    csv = out / "summary.csv"  # the input is where the summary would go
    write_points_csv(csv, ["0"], d.view, d.points_w, d.pixels)
    before = csv.read_bytes()
    with pytest.raises(OSError, match="is also an input"):
        run_batch(plan_batch([csv], (0.01, 0.01), (640, 480)), out)
    manifest = out / "m.json"  # a manifest where a camera's JSON would go
    manifest.write_text("file,sx,sy,width,height\n")
    (tmp_path / "m.csv").write_text("view,X,Y,Z,u,v\n")
    with pytest.raises(OSError, match="is also an input.*m.json"):
        run_batch(plan_batch([tmp_path / "m.csv"], (0.01, 0.01), (640, 480)), out, inputs=[str(manifest)])
    assert csv.read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["m.json", "summary.csv"]


def test_batch_refuses_an_input_given_twice(tmp_path):
    from tiltcal.base.errors import InputError

    (tmp_path / "cam1.csv").write_text("view,X,Y,Z,u,v\n")
    with pytest.raises(InputError, match=r"given twice \(as .*cam1.csv too\)"):
        plan_batch([tmp_path / "cam1.csv", tmp_path / "sub" / ".." / "cam1.csv"], (0.01, 0.01), (640, 480))


def test_workers_without_the_cluster_extra_is_one_line_and_nothing_written(tmp_path, monkeypatch, capsys):
    files = _cameras(tmp_path, ["c1.csv"])
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if the cluster extra were not installed
    out = tmp_path / "fleet"
    args = ["batch", str(files[0]), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "-o", str(out)]
    assert main([*args, "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'tiltcal[cluster]'" in err and not out.exists()
    noise = ["experiment", "noise-sweep", "-o", str(tmp_path / "ns"), "--trials", "1", "--workers", "2"]
    assert main(noise) == 2 and "tiltcal[cluster]" in capsys.readouterr().err
