"""``run_tasks(scheduler=...)`` against a real cluster: a scheduler and two workers in their own processes.

The cluster is started with the ``dask`` command line beside this interpreter, on the loopback
interface only, and always torn down (its process groups terminated, then killed) by the fixture.
A batch whose workers die (a local cluster) or whose scheduler is lost (its own small cluster)
still writes every finished JSON and its summary. The tasks defined here are closures, which travel
by value (cloudpickle), so neither the scheduler nor the workers import this file.
"""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from tiltcal.base.parallel import run_tasks  # noqa: E402
from tiltcal.cli.main import main  # noqa: E402
from tiltcal.fleet import batch  # noqa: E402 (after the skip)
from tiltcal.formats.calibration_file import CalibrationFile  # noqa: E402
from tiltcal.formats.points_csv import write_points_csv  # noqa: E402
from tiltcal.model.camera import project  # noqa: E402
from tiltcal.sim.simulate import multiview_dataset, paper_camera, paper_pose  # noqa: E402

SIZES = ["--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]

STARTUP_S = 20.0  # a bound for the scheduler and the workers to come up
TASKS_S = 30.0  # a bound for the tasks themselves


def _dask() -> str:
    exe = Path(sys.executable).with_name("dask")
    if not exe.exists():
        pytest.skip(f"no dask command line beside {sys.executable}")
    return str(exe)


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    """A process in its own group (a worker's nanny has a child), output to ``log``."""
    with log.open("wb") as fh:
        return subprocess.Popen(
            cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )


def _stop(proc: subprocess.Popen) -> None:
    """Terminate the process group of ``proc`` (started here), then kill whatever is left of it."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        pass
    try:  # the group may outlive its leader (the nanny's worker process)
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(5)


def _address(sched_file: Path) -> str | None:
    """The scheduler's address once it has written its file (completely), else None."""
    try:
        return json.loads(sched_file.read_text())["address"]
    except (OSError, ValueError, KeyError):
        return None


def _cluster(tmp_path: Path, n_workers: int, procs: list[subprocess.Popen]) -> str:
    """Start a scheduler and ``n_workers`` workers (appended to ``procs``, to stop); the scheduler's address."""
    dask = _dask()
    sched_file = tmp_path / "scheduler.json"
    loopback = ["--host", "127.0.0.1", "--no-dashboard"]
    cmd = [dask, "scheduler", *loopback, "--port", "0", "--scheduler-file", str(sched_file)]
    procs.append(scheduler := _start(cmd, tmp_path / "scheduler.log"))
    deadline = time.monotonic() + STARTUP_S
    while (address := _address(sched_file)) is None:
        if scheduler.poll() is not None or time.monotonic() > deadline:
            pytest.fail("the dask scheduler did not start:\n" + (tmp_path / "scheduler.log").read_text())
        time.sleep(0.1)
    assert address.startswith("tcp://127.0.0.1:"), address
    for k in range(n_workers):
        cmd = [dask, "worker", *loopback, "--scheduler-file", str(sched_file), "--nthreads", "1"]
        cmd += ["--local-directory", str(tmp_path / f"w{k}"), "--death-timeout", "30"]
        procs.append(_start(cmd, tmp_path / f"worker{k}.log"))
    with distributed.Client(address, timeout="10s") as client:
        try:
            client.wait_for_workers(n_workers, timeout=max(deadline - time.monotonic(), 1.0))
        except TimeoutError:
            logs = "\n".join((tmp_path / f"worker{k}.log").read_text() for k in range(n_workers))
            pytest.fail("the dask workers did not start:\n" + logs)
        workers = client.scheduler_info()["workers"]
    assert len(workers) == n_workers and all(w.startswith("tcp://127.0.0.1:") for w in workers), workers
    return address


@pytest.fixture(scope="module")
def scheduler_address(tmp_path_factory):
    procs: list[subprocess.Popen] = []
    try:
        yield _cluster(tmp_path_factory.mktemp("cluster"), 2, procs)
    finally:
        for proc in reversed(procs):
            _stop(proc)


def _bounded(func, *args, timeout: float):
    """``func(*args)`` in a daemon thread, failing the test after ``timeout`` seconds (a hung cluster)."""
    out: dict = {}

    def run():
        try:
            out["value"] = func(*args)
        except BaseException as exc:  # noqa: BLE001 (re-raised in the test's thread)
            out["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        pytest.fail(f"the tasks did not finish within {timeout:.0f} s")
    if "error" in out:
        raise out["error"]
    return out["value"]


def test_run_tasks_on_a_real_cluster_equals_in_process(scheduler_address):
    rng = np.random.default_rng(7)
    cam, pose = paper_camera(), paper_pose()
    args = [(cam, pose, rng.uniform([0, 0, 0], [100, 80, 40], (50, 3))) for _ in range(6)]
    local = run_tasks(project, args)
    remote = _bounded(run_tasks, project, args, None, scheduler_address, timeout=TASKS_S)
    assert len(remote) == len(local) == 6
    for a, b in zip(local, remote):
        assert isinstance(b, np.ndarray) and np.array_equal(a, b)

    # a failing task comes back as its exception, in its place, without stopping the others
    hyp = [(3.0, 4.0), ("x", 1.0), (5.0, 12.0)]
    remote = _bounded(run_tasks, math.hypot, hyp, None, scheduler_address, timeout=TASKS_S)
    assert remote[0] == 5.0 and remote[2] == 13.0
    assert isinstance(remote[1], TypeError) and type(run_tasks(math.hypot, hyp)[1]) is TypeError


def test_batch_cli_on_a_real_cluster_equals_in_process(scheduler_address, tmp_path):
    from tiltcal.cli.main import main
    from tiltcal.formats.points_csv import write_points_csv
    from tiltcal.sim.simulate import multiview_dataset

    files = []
    for seed in (1, 2):
        d = multiview_dataset(paper_camera(), n_views=3, noise_px=0.1, seed=seed, corners=9)
        files.append(tmp_path / f"cam{seed}.csv")
        write_points_csv(files[-1], ["a", "b", "c"], d.view, d.points_w, d.pixels)
    common = [*map(str, files), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]
    assert main(["batch", *common, "-o", str(tmp_path / "local")]) == 0
    remote = ["batch", *common, "-o", str(tmp_path / "remote"), "--scheduler", scheduler_address]
    assert _bounded(main, remote, timeout=TASKS_S) == 0
    for name in ("cam1.json", "cam2.json", "summary.csv"):
        assert (tmp_path / "remote" / name).read_text() == (tmp_path / "local" / name).read_text()


def _cameras(tmp_path: Path, first_views) -> list[Path]:
    """A small points CSV per camera, named cam<k>.csv; a camera's first view is named ``first_views[k]``."""
    files = []
    for k, first in enumerate(first_views):
        d = multiview_dataset(paper_camera(), n_views=3, noise_px=0.1, seed=k + 1, corners=9)
        files.append(tmp_path / f"cam{k}.csv")
        write_points_csv(files[-1], [first, "b", "c"], d.view, d.points_w, d.pixels)
    return files


def _task(before):
    """:func:`tiltcal.fleet.batch.calibrate_arrays` that first calls ``before(name of the camera's first view)``."""

    def task(points_w, pixels, view, view_ids, pixel_size_mm, image_size, options):
        from dataclasses import asdict

        from tiltcal.solve.pipeline import calibrate

        before(view_ids[0])
        cal = calibrate(points_w, pixels, view, pixel_size_mm, image_size, view_ids=view_ids, **asdict(options))
        return CalibrationFile.from_calibration(cal)

    return task


def _worker_dies(marker: Path):
    """Kill the worker on a camera whose first view is ``die``, or ``die-once`` the first time only."""

    def before(first: str) -> None:
        if first == "die" or (first == "die-once" and not marker.exists()):
            marker.touch()
            os._exit(1)

    return before


def _scheduler_dies(scheduler_pid: int):
    """Kill the scheduler on a camera whose first view is ``kill-scheduler``."""

    def before(first: str) -> None:
        if first == "kill-scheduler":
            os.kill(scheduler_pid, signal.SIGKILL)

    return before


def _statuses(out: Path) -> list[str]:
    return [r["status"] for r in csv.DictReader((out / "summary.csv").open(encoding="utf-8"))]


def test_batch_survives_workers_that_die(tmp_path, monkeypatch, capfd):
    files = _cameras(tmp_path, ["a", "die", "die-once", "a"])
    monkeypatch.setattr(batch, "calibrate_arrays", _task(_worker_dies(tmp_path / "died-once")))
    out = tmp_path / "out"
    cmd = ["batch", *map(str, files), *SIZES, "-o", str(out), "--workers", "2"]
    assert _bounded(main, cmd, timeout=TASKS_S) == 1
    # the camera that killed its worker once was run again; the one that always does is an error
    assert _statuses(out) == ["ok", "error", "ok", "ok"]
    assert sorted(p.name for p in out.iterdir()) == ["cam0.json", "cam2.json", "cam3.json", "summary.csv"]
    captured = capfd.readouterr()  # the workers' output too: no tracebacks, no dask logs
    reason = "its worker process died while running it, on all 2 attempts (dask KilledWorker)"
    assert captured.err == f"tiltcal: {files[1]}: {reason}\n"
    assert captured.out == f"3 of 4 cameras calibrated; wrote {out}/summary.csv\n"


def test_batch_writes_its_summary_when_the_scheduler_is_lost(tmp_path, monkeypatch, capfd):
    procs: list[subprocess.Popen] = []
    try:
        address = _cluster(tmp_path, 1, procs)
        files = [*_cameras(tmp_path, ["a", "a", "kill-scheduler", "a"]), tmp_path / "missing.csv"]
        monkeypatch.setattr(batch, "calibrate_arrays", _task(_scheduler_dies(procs[0].pid)))
        out = tmp_path / "out"
        cmd = ["batch", *map(str, files), *SIZES, "-o", str(out), "--scheduler", address]
        assert _bounded(main, cmd, timeout=TASKS_S) == 2
    finally:
        for proc in reversed(procs):
            _stop(proc)
    # one worker thread: the cameras run in order, and the third one's task killed the scheduler
    assert _statuses(out) == ["ok", "ok", "unfinished", "unfinished", "error"]
    assert sorted(p.name for p in out.iterdir()) == ["cam0.json", "cam1.json", "summary.csv"]
    err = capfd.readouterr().err.splitlines()
    assert len(err) == 2 and err[0].startswith(f"tiltcal: {files[4]}: ")
    assert err[1].startswith("tiltcal: error: 2 of 5 cameras unfinished: the dask cluster failed mid-run: ")
