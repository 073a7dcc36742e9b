"""Signals and the standard streams: Ctrl-C and SIGTERM unwind the command and end the process with its code; write
errors name the stream, and a closed pipe only stops the printing."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import NoReturn


class Terminated(BaseException):
    """A terminating signal, raised in the main thread so that every ``finally`` runs.

    Not an ``Exception``: no ``except Exception`` of the library (or of dask) swallows it.
    """

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


_TERMINATING = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


# a signal's exception raised inside a finaliser is printed and dropped by Python (sys.unraisablehook):
# it is raised again at once; and a command still running GIVE_UP_S after the signal exits there
GIVE_UP_S = 15.0


@contextmanager
def signals_raise(exiting: bool = False) -> Iterator[None]:
    """SIGINT raises KeyboardInterrupt, SIGTERM and SIGHUP :class:`Terminated`, during the block.

    Only where their action is Python's default (an ignored signal stays ignored, as under ``nohup``),
    and only in the main thread, the one that runs signal handlers. The first signal raises; those after it are
    ignored while the command unwinds (a burst every 3 ms interrupted its clean-up and its last line). An exception
    Python drops (raised inside a finaliser) is raised again; ``GIVE_UP_S`` after the signal the process exits
    regardless. ``exiting`` (the process ends after the block): once stopped, the stop signals stay ignored after
    it instead of getting their handlers back, so that none lands before the process ends.
    """
    caught: list = []  # [signum, time of the signal]

    def exception(signum: int) -> BaseException:
        return KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum)

    def deliver(signum, frame):
        if caught:
            return  # the command is already unwinding
        caught[:] = [signum, time.monotonic()]
        signal.setitimer(signal.ITIMER_REAL, GIVE_UP_S)
        raise exception(signum)

    def again(_signum, frame):
        left = GIVE_UP_S - (time.monotonic() - caught[1])
        if left <= 0:
            from tiltcal.base.atomic import remove_pending  # deferred: start-up time (it imports NumPy)

            remove_pending()  # the command did not unwind in time: what it created goes all the same
            os._exit(stopped(caught[0]))
        signal.setitimer(signal.ITIMER_REAL, left)
        raise exception(caught[0])

    def dropped(unraisable):
        if caught and isinstance(unraisable.exc_value, KeyboardInterrupt | Terminated):
            signal.setitimer(signal.ITIMER_REAL, 0.001)  # raise it again, where it can unwind the command
        else:
            hook(unraisable)

    names = [signal.SIGINT, *_TERMINATING]
    defaults = {signal.SIGINT: signal.default_int_handler}
    installed = []
    if threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
        installed = [s for s in names if signal.getsignal(s) == defaults.get(s, signal.SIG_DFL)]
    saved = {s: signal.getsignal(s) for s in [*installed, *([signal.SIGALRM] if installed else [])]}
    hook = sys.unraisablehook
    for s in installed:
        signal.signal(s, deliver)
    if installed:
        signal.signal(signal.SIGALRM, again)
        sys.unraisablehook = dropped
    try:
        yield
    finally:
        if installed:
            signal.setitimer(signal.ITIMER_REAL, 0)
            sys.unraisablehook = hook
        for s, handler in saved.items():
            signal.signal(s, signal.SIG_IGN if exiting and caught and s != signal.SIGALRM else handler)


def exit_process(code: int) -> NoReturn:
    """End the process with ``code``: ``sys.exit``, or at once when the command was stopped by a signal (``code``
    128 + N): its standard streams flushed, the stop signals ignored, then ``os._exit``.

    Stopped, the command has unwound and said so; Python's own shut-down would put every signal's default action
    back, and a signal still in flight then ends the process by that signal instead of the code (once in CI:
    "interrupted" on stderr, then killed by SIGINT).
    """
    if code < 128:
        sys.exit(code)
    for s in (signal.SIGINT, *_TERMINATING):
        signal.signal(s, signal.SIG_IGN)
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def stopped(signum: int) -> int:
    """One line on stderr (if it is still there) and the exit code ``128 + signum``."""
    what = "interrupted" if signum == signal.SIGINT else "terminated"
    try:
        print(f"tiltcal: {what} ({signal.Signals(signum).name})", file=sys.stderr)
    except OSError:  # the terminal is gone (SIGHUP)
        pass
    return 128 + signum


class _NamedStream:
    """``sys.stdout`` whose write errors (a full disk) name it, as every OSError names its file, or ``sys.stderr``,
    whose write errors are dropped (there is nowhere left to report them; the exit code still says what happened).

    A reader that closes the pipe early (``| head``, also ``2>&1 | head``) only stops the printing: the command goes
    on, writes its files and exits with its own code, as the report it prints is not its output. Before, a warning
    written to a closed stderr ended the command with Python's exit code 1 (in 4 of 8 runs of ``tiltcal calibrate
    ... 2>&1 | head -1``, as the reader happened to close first).
    """

    def __init__(self, stream, name: str):
        self._stream = stream
        self._name = name
        self._closed_pipe = False
        self.failed: OSError | None = None  # stdout's first write error, named (also one a caller swallowed)

    def _call(self, method: str, *args):
        if self._closed_pipe:
            return len(args[0]) if args else None
        try:
            return getattr(self._stream, method)(*args)
        except OSError as exc:
            self._closed_pipe = True  # nothing more is written there
            try:  # what the stream still buffers is flushed again at exit: point it where a write cannot fail
                os.dup2(os.open(os.devnull, os.O_WRONLY), self._stream.fileno())
            except (AttributeError, OSError, ValueError):  # not a descriptor
                pass
            if isinstance(exc, BrokenPipeError) or self._name == "standard error":
                return len(args[0]) if args else None  # a reader gone, or a full stderr: the code stands
            self.failed = OSError(exc.errno, exc.strerror, self._name)
            raise self.failed from None  # a full stdout: the command failed

    def write(self, text: str) -> int:
        return self._call("write", text)

    def flush(self) -> None:
        self._call("flush")

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextmanager
def named_streams() -> Iterator[None]:
    """``sys.stdout`` and ``sys.stderr`` are :class:`_NamedStream` during the block, flushed at its end (a failed
    flush of stdout raises there only if the caller did not flush it first)."""
    saved = sys.stdout, sys.stderr
    # a stream closed when the process started is None (`>&-`): print writes nothing to a None stdout, but
    # print(..., file=None) writes to stdout, so a None stderr becomes one that discards
    sys.stdout = None if saved[0] is None else _NamedStream(saved[0], "standard output")
    sys.stderr = _Discarding() if saved[1] is None else _NamedStream(saved[1], "standard error")
    try:
        yield
    finally:  # also after SystemExit (argparse's --help)
        for stream in (sys.stdout, sys.stderr):
            try:
                if stream is not None:
                    stream.flush()
            except OSError:  # a failed standard output is the caller's to report (cli.main), once
                pass
        sys.stdout, sys.stderr = saved


def drop_stdout() -> None:
    """Point the process's standard output at the null device: what it still buffers goes nowhere, at once (a
    stopped command's flush into a pipe nobody reads waited for ever)."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (AttributeError, OSError, ValueError):  # None, or not a descriptor (a test's capture)
        pass


class _Discarding:
    """A closed stderr: writes go nowhere, and it is no terminal (no progress bar)."""

    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False
