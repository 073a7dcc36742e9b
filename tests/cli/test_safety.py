"""Never destroy data: inputs are never overwritten, odd destinations are refused, and errors and
signals leave no temporary file, no half-written set of files and no empty output folder."""

import errno
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from matplotlib.figure import Figure

from tiltcal.base.atomic import UnsafeOutputError, check_outputs, destination, output_dir, output_files, write_text
from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.points_csv import read_points_csv, write_points_csv
from tiltcal.report import html as rh
from tiltcal.sim.simulate import multiview_dataset, paper_camera
from tiltcal.solve.pipeline import calibrate

CAL = ["--pixel-size", "0.01", "0.01", "--image-size", "640", "480"]
needs_fifo = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
posix = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def _one_error(err: str, *names) -> None:
    assert err.startswith("tiltcal: error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert all(str(n) in err for n in names), err


def _leftovers(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob("*") if ".tmp" in p.name]


@pytest.fixture
def points(tmp_path) -> Path:
    d = multiview_dataset(paper_camera(), n_views=2, noise_px=0.1, seed=1, corners=7)
    p = tmp_path / "points.csv"
    write_points_csv(p, ["a", "b"], d.view, d.points_w, d.pixels)
    return p


# --- an input is never an output ----------------------------------------------------------------


@pytest.mark.parametrize("spelling", ["same", "dotted", "absolute", "symlink", "hardlink"])
def test_calibrate_refuses_to_overwrite_its_input(points, tmp_path, monkeypatch, capsys, spelling):
    monkeypatch.chdir(tmp_path)
    before = points.read_bytes()
    out = {"same": "points.csv", "dotted": "./x/../points.csv", "absolute": str(points)}.get(spelling, "other.csv")
    (tmp_path / "x").mkdir()
    if spelling == "symlink":
        os.symlink("points.csv", "other.csv")
    elif spelling == "hardlink":
        os.link("points.csv", "other.csv")
    rc, err = _run(capsys, "calibrate", "points.csv", *CAL, "-o", out)
    assert rc == 2
    _one_error(err, out, "refusing to overwrite")
    assert points.read_bytes() == before and not _leftovers(tmp_path)


def test_export_and_report_refuse_their_inputs(tmp_path, capsys):
    cam = tmp_path / "cal.json"
    cam.write_text("{}")  # refused before it is read
    page = tmp_path / "index.html"
    page.write_text("points")
    rc, err = _run(capsys, "export", cam, "-o", cam)
    assert rc == 2
    _one_error(err, cam, "is also an input")
    rc, err = _run(capsys, "report", cam, page, "-o", tmp_path)
    assert rc == 2
    _one_error(err, page, "is also an input")
    assert cam.read_text() == "{}" and page.read_text() == "points"


def test_two_outputs_must_be_two_files(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rc, err = _run(capsys, "simulate", "-o", "a.csv", "--truth", "./a.csv")
    assert rc == 2
    _one_error(err, "./a.csv", "give different output files")
    assert not list(tmp_path.iterdir())


def test_check_outputs_compares_files_not_spellings(tmp_path):
    a = tmp_path / "a.csv"
    a.write_text("a")
    check_outputs([tmp_path / "b.csv"], [a])  # a new file beside an input
    with pytest.raises(UnsafeOutputError, match="the same file"):
        check_outputs([tmp_path / "sub" / ".." / "a.csv"], [a], folders="created")  # not as spelled: resolved
    with pytest.raises(UnsafeOutputError, match="given twice"):
        check_outputs([tmp_path / "b.csv", tmp_path / "b.csv"])


# --- odd destinations ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "out, reason",
    [("", "the output path is empty"), (".", ".: names a folder"), ("sub/", "sub/: names a folder")],
)
def test_an_output_file_that_is_no_file_name_is_one_clear_line(points, tmp_path, monkeypatch, capsys, out, reason):
    monkeypatch.chdir(tmp_path)
    for argv in (["calibrate", points, *CAL, "-o", out], ["simulate", "-o", out]):
        rc, err = _run(capsys, *argv)
        assert rc == 2
        _one_error(err, reason)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["points.csv"]


def test_an_existing_folder_is_no_output_file(tmp_path, capsys):
    rc, err = _run(capsys, "simulate", "-o", tmp_path)
    assert rc == 2
    _one_error(err, tmp_path, "is a folder")


def test_devices_are_never_replaced():
    with pytest.raises(UnsafeOutputError, match="not a regular file"):
        destination(os.devnull)  # a check only: nothing is written


@needs_fifo
def test_a_fifo_is_refused_before_any_work(tmp_path, capsys):
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    rc, err = _run(capsys, "simulate", "-o", fifo)
    assert rc == 2
    _one_error(err, fifo, "not a regular file")
    with pytest.raises(UnsafeOutputError):
        write_text(fifo, "x")
    assert Path(fifo).is_fifo() and not _leftovers(tmp_path)


def test_a_symlink_is_kept_and_the_file_it_points_to_written(tmp_path, capsys):
    target = tmp_path / "real.csv"
    target.write_text("old")
    link = tmp_path / "link.csv"
    link.symlink_to(target.name)
    rc, _ = _run(capsys, "simulate", "-o", link)
    assert rc == 0
    assert link.is_symlink() and target.read_text().startswith("view,X,Y,Z,u,v")
    assert not _leftovers(tmp_path)


# --- errors name their file and leave nothing behind ---------------------------------------------


def _full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")  # no file name, as libraries raise it


@pytest.mark.parametrize("existing", [False, True])
def test_a_full_disk_names_the_file_and_leaves_the_folder_as_it_was(tmp_path, monkeypatch, capsys, existing):
    out = tmp_path / "new" / "sweep"
    if existing:
        out.mkdir(parents=True)
        (out / "noise_sweep.csv").write_text("previous")
    monkeypatch.setattr(Figure, "savefig", _full_disk)
    rc, err = _run(capsys, "experiment", "noise-sweep", "--levels", "0.1", "--trials", "1", "-o", out)
    assert rc == 2
    _one_error(err, out / "noise_sweep.png", "No space left on device")
    if existing:
        assert [p.name for p in out.iterdir()] == ["noise_sweep.csv"]
        assert (out / "noise_sweep.csv").read_text() == "previous"
    else:
        assert not (tmp_path / "new").exists()  # the folders it created, removed again


class _FullStream:
    def write(self, text):
        raise OSError(errno.ENOSPC, "No space left on device")

    def flush(self):
        pass


def test_a_full_standard_output_is_named(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdout", _FullStream())
    rc, err = _run(capsys, "simulate", "-o", tmp_path / "p.csv")
    assert rc == 2
    _one_error(err, "standard output: No space left on device")


def test_a_full_or_closed_standard_error_leaves_the_exit_code(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "stderr", _FullStream())  # the warnings and the verdict cannot be written
    d = multiview_dataset(paper_camera(), n_views=3, noise_px=0.1, seed=5, corners=13, depths_mm=(0.0, 2.0))
    write_points_csv(tmp_path / "p.csv", ["a", "b", "c"], d.view, d.points_w, d.pixels)  # a little-depth warning
    assert main(["calibrate", str(tmp_path / "p.csv"), *CAL, "-o", str(tmp_path / "c.json")]) == 0
    assert (tmp_path / "c.json").exists()
    monkeypatch.undo()
    # `tiltcal calibrate ... 2>&1 | head -1`: exit 1 in 4 of 8 runs when a warning met the closed pipe
    p = subprocess.Popen([sys.executable, "-m", "tiltcal.cli", "calibrate", str(tmp_path / "p.csv"), *CAL, "-o",
                          str(tmp_path / "d.json")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    p.stdout.close()  # the reader is gone before the first line, of either stream
    assert p.wait(timeout=60) == 0 and (tmp_path / "d.json").exists()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full here")
def test_a_closed_or_full_standard_output_at_start(tmp_path):
    """``>&-`` (sys.stdout None: an AttributeError traceback, exit 1) and ``> /dev/full`` (an OSError traceback)."""
    csv = tmp_path / "p.csv"
    d = multiview_dataset(paper_camera(), n_views=3, noise_px=0.1, seed=5, corners=13, depths_mm=(0.0, 2.0))
    write_points_csv(csv, ["a", "b", "c"], d.view, d.points_w, d.pixels)
    cli = [sys.executable, "-m", "tiltcal.cli"]
    calibrate = [*cli, "calibrate", str(csv), *CAL, "-o"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered, as users run it
    for argv, code in (([*cli, "--version"], 0), ([*calibrate, str(tmp_path / "a.json")], 0)):
        r = subprocess.run(argv, stdout=None, stderr=subprocess.PIPE, text=True, timeout=120, env=env,
                           preexec_fn=lambda: os.close(1))  # started with stdout closed
        assert r.returncode == code and "Traceback" not in r.stderr
    with open("/dev/full", "w") as full:
        for argv in ([*cli, "--version"], [*calibrate, str(tmp_path / "b.json")], [*cli, "--help"]):
            for mode in (env, {**env, "PYTHONUNBUFFERED": "1"}):  # the write or the last flush fails
                r = subprocess.run(argv, stdout=full, stderr=subprocess.PIPE, text=True, timeout=120, env=mode)
                # once "Exception ignored ... OSError" too and exit 120 (Python flushed the buffer again at exit), a
                # traceback (--version, unbuffered) or exit 0 (--help: argparse drops its write errors)
                assert r.returncode == 2 and r.stderr == "tiltcal: error: standard output: No space left on device\n"
        r = subprocess.run([*cli, "export", str(tmp_path / "b.json"), "-o", str(tmp_path / "b.yml")],
                           stdout=subprocess.DEVNULL, stderr=full, timeout=120, env=env)
        assert r.returncode == 0 and (tmp_path / "b.yml").exists()  # a full stderr: once exit 120
    r = subprocess.run([*cli, "calibrate", str(tmp_path / "none.csv"), *CAL, "-o", str(tmp_path / "n.json")],
                       stdout=subprocess.PIPE, text=True, timeout=120, env=env, preexec_fn=lambda: os.close(2))
    assert r.returncode == 2 and r.stdout == ""  # stderr closed: its error line once went to stdout
    help_ = subprocess.Popen([*cli, "--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    help_.stdout.close()
    assert help_.wait(timeout=60) == 0 and help_.stderr.read() == b""  # once "Exception ignored", exit 120


@pytest.mark.skipif(sys.platform != "linux", reason="F_SETPIPE_SZ")
def test_a_signal_while_stdout_is_blocked_stops_the_command():
    """A full pipe nobody reads (``| less`` not scrolled): Ctrl-C once gave a KeyboardInterrupt traceback and death
    by SIGINT, and, handled, the stopped command's flush waited for ever."""
    import fcntl

    r, w = os.pipe()
    try:
        fcntl.fcntl(w, 1031, 4096)  # F_SETPIPE_SZ: a small pipe, filled but for a few bytes
        os.write(w, b"x" * 4090)
        env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
        p = subprocess.Popen([sys.executable, "-m", "tiltcal.cli", "--version"], stdout=w, stderr=subprocess.PIPE,
                             env=env)
        time.sleep(1.5)  # started, blocked in its flush
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=30) == 130 and p.stderr.read() == b"tiltcal: interrupted (SIGINT)\n"
    finally:
        os.close(r)
        os.close(w)


def test_a_failed_report_leaves_the_previous_one(tmp_path, monkeypatch):
    d = multiview_dataset(paper_camera(), n_views=2, noise_px=0.1, seed=1, corners=7)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size)
    write_points_csv(tmp_path / "p.csv", ["0", "1"], d.view, d.points_w, d.pixels)
    pts = read_points_csv(tmp_path / "p.csv")
    out = tmp_path / "report"
    out.mkdir()
    for name in rh.REPORT_FILES:
        (out / name).write_text("previous")
    monkeypatch.setattr(rh, "plot_poses", _full_disk)  # the fifth figure: four are written by then
    with pytest.raises(OSError, match="No space"):
        rh.write_report(CalibrationFile.from_calibration(cal), pts, out)
    assert sorted(p.name for p in out.iterdir()) == sorted(rh.REPORT_FILES)
    assert all((out / n).read_text() == "previous" for n in rh.REPORT_FILES)


def test_output_files_appear_together_in_order(tmp_path, monkeypatch):
    moved = []
    real_move = shutil.move
    monkeypatch.setattr(shutil, "move", lambda src, dst: (moved.append(Path(src).name), real_move(src, dst)))
    names = ["b.png", "a.png", "index.html"]
    with output_files(tmp_path / "out", names) as stage:
        for n in names:
            write_text(stage / n, n)
        assert not (tmp_path / "out" / "b.png").exists()  # nothing shows before the block ends
    assert moved == names
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(names)


def test_output_dir_removes_only_what_it_created_and_left_empty(tmp_path):
    with pytest.raises(KeyboardInterrupt), output_dir(tmp_path / "a" / "b"):
        raise KeyboardInterrupt
    assert not (tmp_path / "a").exists()
    with pytest.raises(ValueError), output_dir(tmp_path / "c" / "d") as out:
        (out / "kept.txt").write_text("x")
        raise ValueError
    assert (tmp_path / "c" / "d" / "kept.txt").exists()


# --- signals --------------------------------------------------------------------------------------


@posix
@pytest.mark.parametrize("sig, code, line", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_a_signal_mid_run_exits_cleanly(tmp_path, sig, code, line):
    out = tmp_path / "new" / "sweep"
    cmd = [sys.executable, "-m", "tiltcal.cli", "experiment", "noise-sweep", "--trials", "1000", "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not _leftovers(tmp_path):  # the staging folder: the run has begun
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.02)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, err.decode()[-2000:]  # what the run printed, should it die otherwise
    assert err.decode() == f"tiltcal: {line} ({signal.Signals(sig).name})\n"
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    assert left == [], (left, err.decode())  # no temporary file, no folder created by the run


@posix
def test_a_second_signal_does_not_interrupt_the_clean_up_of_the_first():
    # a burst (a signal every 3 ms) raised again in every clean-up; and one landing after the handlers came back ended
    # the process by the signal (-2 and a traceback, 2 in 20 runs): with exiting=True they stay ignored after a stop
    from tiltcal.cli.signals import signals_raise

    cleaned = []
    stops = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
    saved = {s: signal.getsignal(s) for s in stops}
    try:
        with pytest.raises(KeyboardInterrupt), signals_raise(exiting=True):
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(5)
            finally:
                os.kill(os.getpid(), signal.SIGINT)  # the second, during the clean-up
                time.sleep(0.05)
                cleaned.append(True)
        assert cleaned == [True] and all(signal.getsignal(s) == signal.SIG_IGN for s in stops)
    finally:
        for s, handler in saved.items():  # this test process goes on
            signal.signal(s, handler)


@posix
@pytest.mark.parametrize("code", [130, 2])
def test_a_stopped_command_ends_with_its_code_whatever_arrives_during_shut_down(code):
    # a signal whose default action is back (Python's shut-down puts them back) ends a process by that signal: once in
    # CI "interrupted" then SIGINT (-2); stopped, the process exits at once, with its code
    child = (
        "import atexit, os, signal, sys\n"
        "from tiltcal.cli.signals import exit_process\n"
        "atexit.register(lambda: (signal.signal(signal.SIGINT, signal.SIG_DFL), os.kill(os.getpid(), signal.SIGINT)))\n"
        "print('flushed', end='')\n"
        f"exit_process({code})\n"
    )
    proc = subprocess.run([sys.executable, "-c", child], capture_output=True, timeout=60)
    assert proc.returncode == (code if code >= 128 else -signal.SIGINT) and proc.stdout == b"flushed"


def test_signal_handlers_are_restored(capsys, tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    assert main(["simulate", "-o", str(tmp_path / "p.csv")]) == 0
    assert signal.getsignal(signal.SIGTERM) == before


@posix
def test_a_signal_dropped_inside_a_finaliser_is_raised_again():
    """Python drops an exception raised in ``__del__``: the CLI raises it again (once flaky in CI)."""
    import threading

    from tiltcal.cli import signals

    class Slow:
        def __del__(self):
            time.sleep(0.2)  # the signal arrives here, where Python would drop its exception

    threading.Timer(0.05, lambda: os.kill(os.getpid(), signal.SIGTERM)).start()
    with pytest.raises(signals.Terminated), signals.signals_raise():
        for _ in range(100):  # 25 s if the exception stayed dropped
            Slow()
            time.sleep(0.05)


def test_a_clean_up_interrupted_by_a_second_signal_still_finishes(tmp_path, monkeypatch):
    import shutil

    from tiltcal.base import atomic

    calls = []
    real = shutil.rmtree

    def interrupted_once(path, ignore_errors=False):
        calls.append(path)
        if len(calls) == 1:
            raise KeyboardInterrupt  # the second signal lands in the middle of the clean-up
        real(path, ignore_errors=ignore_errors)

    monkeypatch.setattr(atomic.shutil, "rmtree", interrupted_once)
    with pytest.raises(KeyboardInterrupt), atomic.output_files(tmp_path / "new" / "out", ["a.txt"]) as stage:
        (stage / "a.txt").write_text("x")
        raise KeyboardInterrupt  # the first signal
    assert len(calls) == 2 and list(tmp_path.iterdir()) == []  # staging folder and created folders all gone


def test_a_signal_right_after_the_staging_folder_is_made_leaves_nothing(tmp_path, monkeypatch):
    from pathlib import Path

    from tiltcal.base import atomic

    real_mkdir = Path.mkdir

    def mkdir_then_signal(self, *args, **kwargs):
        real_mkdir(self, *args, **kwargs)
        if self.name.startswith(".tiltcal."):
            raise KeyboardInterrupt  # the folder exists, its name not yet handed back (the CI race)

    monkeypatch.setattr(Path, "mkdir", mkdir_then_signal)
    with pytest.raises(KeyboardInterrupt), atomic.output_files(tmp_path / "new" / "out", ["a.txt"]):
        pass
    real_close = atomic.os.close

    def close_then_signal(fd):
        real_close(fd)
        raise KeyboardInterrupt  # the temporary file exists

    monkeypatch.setattr(atomic.os, "close", close_then_signal)
    with pytest.raises(KeyboardInterrupt), atomic.atomic_path(tmp_path / "b.txt"):
        pass
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def test_what_a_run_created_goes_when_the_process_must_exit_at_once(tmp_path):
    """The give-up path after a signal (os._exit, no unwinding) removes what the blocks created."""
    from tiltcal.base.atomic import _PENDING, atomic_path, output_files, remove_pending

    out = tmp_path / "new" / "run"
    assert _PENDING == []  # every block before this one cleaned its entries, however it ended
    with output_files(out, ["a.txt"]) as stage:
        (stage / "a.txt").write_text("x")
        with atomic_path(tmp_path / "other.txt") as tmp:
            Path(tmp).write_text("y")
            assert len(_PENDING) == 4  # two new folders, the staging folder, the temporary file
            remove_pending()
            assert sorted(p.name for p in tmp_path.rglob("*")) == [] and _PENDING == []
            Path(tmp).write_text("y")  # the block goes on in this test: let it finish normally
        (stage / "a.txt").parent.mkdir(parents=True, exist_ok=True)
        (stage / "a.txt").write_text("x")
    assert _PENDING == [] and (out / "a.txt").read_text() == "x"
