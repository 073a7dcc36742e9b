"""tiltcal.base.parallel.in_two_processes: half of the jobs in a forked child, its failures raised here."""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from tiltcal.base import parallel
from tiltcal.base.parallel import can_fork, in_two_processes
from tiltcal.base.progress import Progress

LINUX_2_CORES = sys.platform.startswith("linux") and len(os.sched_getaffinity(0)) >= 2
forks = pytest.mark.skipif(not LINUX_2_CORES, reason="forks on Linux with 2 cores only")


@pytest.fixture(autouse=True)
def _forking(request, monkeypatch):
    """The in-process tests fork although earlier tests of this process left idle threads (dask's offload thread):
    their jobs take no lock those threads could hold. The scripts run by the others fork on their own."""
    if request.node.get_closest_marker("skipif"):
        monkeypatch.setattr(parallel, "can_fork", lambda: True)


def _writer(path, text):
    return lambda: path.write_text(f"{text} {os.getpid()}")


@forks
def test_every_job_runs_once_half_of_them_in_another_process(tmp_path):
    paths = [tmp_path / f"{i}.txt" for i in range(5)]
    done = []
    in_two_processes([_writer(p, i) for i, p in enumerate(paths)], lambda: done.append(1))
    texts = [p.read_text().split() for p in paths]
    assert [t[0] for t in texts] == ["0", "1", "2", "3", "4"] and len(done) == 5
    pids = [int(t[1]) for t in texts]
    assert pids[0::2] == [os.getpid()] * 3 and len(set(pids[1::2])) == 1 and pids[1] != os.getpid()


@forks
def test_the_childs_failure_is_raised_here_with_its_type_and_file(tmp_path):
    def full():
        raise OSError(28, "No space left on device", str(tmp_path / "b.png"))

    with pytest.raises(OSError, match="No space") as info:
        in_two_processes([_writer(tmp_path / "a.txt", "a"), full])
    assert info.value.filename == str(tmp_path / "b.png") and (tmp_path / "a.txt").exists()


@forks
@pytest.mark.parametrize("exc", [KeyboardInterrupt(), ValueError(lambda: None)])  # a signal's; one not picklable
def test_a_signal_or_an_unpicklable_error_in_the_child_comes_back(exc):
    def fail():
        raise exc

    with pytest.raises((KeyboardInterrupt, RuntimeError)) as info:
        in_two_processes([lambda: None, fail])
    assert isinstance(info.value, KeyboardInterrupt) == isinstance(exc, KeyboardInterrupt)
    assert isinstance(exc, KeyboardInterrupt) or str(info.value).startswith("ValueError: <function")


@forks
def test_a_failure_here_stops_the_child_before_the_caller_goes_on(tmp_path):
    marker = tmp_path / "late.txt"

    def slow():
        time.sleep(3)
        marker.write_text("written after the caller cleaned up")

    def fail():
        raise ValueError("here")

    t0 = time.monotonic()
    with pytest.raises(ValueError, match="here"):
        in_two_processes([fail, slow])
    assert time.monotonic() - t0 < 2.5  # killed, not awaited
    time.sleep(0.2)
    assert not marker.exists()


@forks
def test_the_child_dies_with_its_parent(tmp_path):
    # the parent killed outright (SIGKILL): its child stops too, rather than writing on into a folder nobody cleans
    script = (
        "import os, sys, time\n"
        "from tiltcal.base.parallel import in_two_processes\n"
        "def parent(): print(os.getpid(), flush=True); time.sleep(30)\n"
        "def child(): open(sys.argv[1], 'w').write(str(os.getpid())); time.sleep(30)\n"
        "in_two_processes([parent, child])\n"
    )
    marker = tmp_path / "child.txt"
    proc = _started(script, marker)
    pid = int(proc.stdout.readline())
    deadline = time.monotonic() + 20
    while not marker.exists() or not marker.read_text():
        assert time.monotonic() < deadline
        time.sleep(0.02)
    child = int(marker.read_text())
    os.kill(pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 5
    while _running(child):
        assert time.monotonic() < deadline, "the child outlived its parent"
        time.sleep(0.02)


def _started(script: str, marker) -> subprocess.Popen:
    """``script`` run by a Python of its own (one thread: it forks), the path ``marker`` its argument."""
    return subprocess.Popen([sys.executable, "-c", script, str(marker)], stdout=subprocess.PIPE, text=True)


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # not a zombie
    except FileNotFoundError:
        return False


@forks
def test_a_signal_while_waiting_for_the_child_stops_it(tmp_path):
    # the parent's half done, a SIGTERM while it waits: the child was left drawing on, then a zombie
    script = (
        "import os, sys, time\n"
        "from tiltcal.base.parallel import in_two_processes\n"
        "from tiltcal.cli.signals import Terminated, signals_raise\n"
        "def child(): time.sleep(1.5); open(sys.argv[1], 'w').write('late')\n"
        "try:\n"
        "    with signals_raise():\n"
        "        in_two_processes([lambda: print('waiting', flush=True), child])\n"
        "except Terminated:\n"
        "    print(os.popen(f'ps --ppid {os.getpid()} -o stat= -o comm=').read().count('python'), flush=True)\n"
    )
    marker = tmp_path / "late.txt"
    proc = _started(script, marker)
    assert proc.stdout.readline() == "waiting\n"
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert out == "0\n"  # no child left, not even a zombie
    time.sleep(1.5)
    assert not marker.exists()


@forks
def test_a_child_killed_by_a_signal_is_an_error():
    with pytest.raises(ChildProcessError, match=r"^the second process ended before its jobs did \(killed by SIGKILL"):
        in_two_processes([lambda: None, lambda: os.kill(os.getpid(), signal.SIGKILL)])


@pytest.mark.parametrize("shown", [False, True])
def test_a_progress_bar_starts_no_thread(shown, capsys):
    before = set(threading.enumerate())
    bar = Progress(3, "x", enabled=shown)  # tqdm's monitor thread would keep report from forking
    bar.advance()
    assert set(threading.enumerate()) == before
    bar.stop()


def test_another_thread_running_means_no_fork():
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert not can_fork()
    finally:
        stop.set()
        t.join()


def test_without_fork_the_jobs_run_here_in_order(tmp_path, monkeypatch):
    monkeypatch.setattr("tiltcal.base.parallel.can_fork", lambda: False)
    order = []
    in_two_processes([lambda i=i: order.append(i) for i in range(3)])
    assert order == [0, 1, 2]
