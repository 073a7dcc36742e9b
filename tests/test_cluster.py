"""``run_tasks(scheduler=...)`` against a real cluster: a scheduler and two workers in their own processes.

The cluster is started with the ``dask`` command line beside this interpreter, on the loopback
interface only, and always torn down (its process groups terminated, then killed) by the fixture.
"""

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

from tiltcal.camera import project  # noqa: E402 (after the skip)
from tiltcal.parallel import run_tasks  # noqa: E402
from tiltcal.simulate import paper_camera, paper_pose  # noqa: E402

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


@pytest.fixture(scope="module")
def scheduler_address(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("cluster")
    dask = _dask()
    sched_file = tmp_path / "scheduler.json"
    procs: list[subprocess.Popen] = []
    try:
        loopback = ["--host", "127.0.0.1", "--no-dashboard"]
        cmd = [dask, "scheduler", *loopback, "--port", "0", "--scheduler-file", str(sched_file)]
        procs.append(_start(cmd, tmp_path / "scheduler.log"))
        deadline = time.monotonic() + STARTUP_S
        while (address := _address(sched_file)) is None:
            if procs[0].poll() is not None or time.monotonic() > deadline:
                pytest.fail("the dask scheduler did not start:\n" + (tmp_path / "scheduler.log").read_text())
            time.sleep(0.1)
        assert address.startswith("tcp://127.0.0.1:"), address
        for k in range(2):
            cmd = [dask, "worker", *loopback, "--scheduler-file", str(sched_file), "--nthreads", "1"]
            cmd += ["--local-directory", str(tmp_path / f"w{k}"), "--death-timeout", "30"]
            procs.append(_start(cmd, tmp_path / f"worker{k}.log"))
        with distributed.Client(address, timeout="10s") as client:
            try:
                client.wait_for_workers(2, timeout=max(deadline - time.monotonic(), 1.0))
            except TimeoutError:
                logs = "\n".join((tmp_path / f"worker{k}.log").read_text() for k in range(2))
                pytest.fail("the dask workers did not start:\n" + logs)
            workers = client.scheduler_info()["workers"]
        assert len(workers) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in workers), workers
        yield address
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
    from tiltcal.cli import main
    from tiltcal.io import write_points_csv
    from tiltcal.simulate import multiview_dataset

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
