"""Running many independent tasks: in-process, or on a dask.distributed cluster.

``workers=N`` starts a local cluster of ``N`` single-threaded worker processes; ``scheduler``
(``tcp://HOST:PORT``) submits to an existing cluster. Both go through the same code path (a
``distributed.Client``); with neither, tasks run in this process, one after the other.
Tasks and their results travel as pickles, so they must be plain module-level functions of arrays
and numbers: workers never need this machine's files.

At most one task per worker thread is on the cluster at a time, so a worker that dies takes only
the task it was running with it. The scheduler runs that task again: once more on the local
cluster (``allowed-failures = 1``), as often as its own ``distributed.scheduler.allowed-failures``
says on a remote one (dask's default 3); a task whose every attempt killed its worker comes back
as a :class:`WorkerLost`. A failure of the cluster itself (scheduler lost, workers that cannot
start, closed connections...) raises :class:`ClusterError` after the results that arrived before it.
dask's log messages and tracebacks are silenced while tasks run.

dask.distributed is imported only when a cluster is asked for (the ``cluster`` extra).

:func:`in_two_processes` is the small case: a few jobs that write files (a report's figures), half of them in a
forked copy of this process.
"""

from __future__ import annotations

import logging
import os
import pickle
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import closing, contextmanager, suppress

from tiltcal.base.errors import ClusterError, WorkerLost
from tiltcal.base.progress import Progress

__all__ = ["ClusterError", "WorkerLost", "require_cluster", "run_tasks", "can_fork", "in_two_processes"]

LOCAL_ALLOWED_FAILURES = 1  # a task whose worker dies is run once more on the local cluster


def _reason(exc: BaseException) -> str:
    """The first line of an exception's message (a cancelled dask future: why), else its type."""
    text = getattr(exc, "msg", None) or str(exc)
    return text.splitlines()[0] if text.strip() else type(exc).__name__


@contextmanager
def _quiet_dask() -> Iterator[None]:
    """dask's own stderr handlers muted: no tracebacks of dying workers or a lost scheduler on the terminal."""
    saved = [(h, h.level) for name in ("distributed", "tornado") for h in logging.getLogger(name).handlers]
    for h, _ in saved:
        h.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for h, level in saved:
            h.setLevel(level)


def require_cluster() -> None:
    """Raise :class:`ClusterError` (one line) when dask.distributed, the ``cluster`` extra, is not installed.

    A command that was asked for ``--workers`` or ``--scheduler`` calls it before any work.
    """
    try:
        import distributed  # noqa: F401  # deferred: start-up time
    except ImportError:
        raise ClusterError(
            "--workers and --scheduler need dask.distributed, which is not installed: pip install 'tiltcal[cluster]'"
        ) from None


def _client(workers: int | None, scheduler: str | None):
    from distributed import Client, LocalCluster  # deferred: start-up time

    cluster = None
    try:
        if scheduler:
            return Client(scheduler, timeout="10s"), None
        cluster = LocalCluster(
            n_workers=int(workers),
            threads_per_worker=1,
            processes=True,
            dashboard_address="127.0.0.1:0",  # None still serves on 8787 and clashes with a running cluster
            worker_dashboard_address=None,
            host="127.0.0.1",
            silence_logs=logging.CRITICAL,  # the workers' logs too
            scheduler_kwargs={"allowed_failures": LOCAL_ALLOWED_FAILURES},
        )
        return Client(cluster), cluster
    except Exception as exc:  # noqa: BLE001 (distributed raises OSError, TimeoutError, RuntimeError...)
        if cluster is not None:
            cluster.close()
        where = f"reach the dask scheduler {scheduler}" if scheduler else f"start a local cluster of {workers} workers"
        raise ClusterError(f"cannot {where}: {_reason(exc)}") from None


def _close(client, cluster) -> None:
    """Close the client, then the local cluster; a broken cluster may fail to close, which loses nothing."""
    for part in (client, cluster):
        if part is not None:
            with suppress(Exception):
                part.close()


def _in_process(func: Callable, args: Sequence[tuple]) -> Iterator[tuple[int, object]]:
    """``(index, result or exception)`` of each task, run here one after the other."""
    for i, a in enumerate(args):
        try:
            yield i, func(*a)
        except Exception as exc:  # noqa: BLE001 (reported to the caller per task)
            yield i, exc


def _outcome(fut):
    """A finished future's result, or the exception its task raised (a dead worker: :class:`WorkerLost`)."""
    from distributed import KilledWorker  # deferred: start-up time

    if fut.status != "error":
        return fut.result()  # raises when the future was cancelled (the scheduler is lost)
    exc = fut.exception()
    if isinstance(exc, KilledWorker):
        attempts = exc.allowed_failures + 1
        return WorkerLost(f"its worker process died while running it, on all {attempts} attempts (dask KilledWorker)")
    return exc


def _on_cluster(func: Callable, args: Sequence[tuple], workers, scheduler) -> Iterator[tuple[int, object]]:
    """``(index, outcome)`` as tasks finish, never more tasks submitted than the cluster has threads."""
    require_cluster()
    from distributed import as_completed  # deferred: start-up time

    with _quiet_dask():
        client, cluster = _client(workers, scheduler)
        try:
            todo = list(range(len(args)))[::-1]
            running: dict = {}
            done = as_completed()

            def submit() -> None:
                while todo and len(running) < max(1, sum(client.nthreads().values())):
                    i = todo.pop()
                    fut = client.submit(func, *args[i], pure=False)
                    running[fut.key] = i
                    done.add(fut)

            submit()
            for fut in done:
                yield running.pop(fut.key), _outcome(fut)
                submit()
        except Exception as exc:  # noqa: BLE001 (any failure of distributed itself ends the run)
            raise ClusterError(f"the dask cluster failed mid-run: {_reason(exc)}") from None
        finally:
            _close(client, cluster)


def run_tasks(
    func: Callable,
    args: Sequence[tuple],
    workers: int | None = None,
    scheduler: str | None = None,
    label: str = "tasks",
    progress: bool | None = None,
    on_result: Callable[[int, object], None] | None = None,
) -> list:
    """``[func(*a) for a in args]``, in order, in-process or on a dask cluster.

    A task that raises is returned as its exception (callers decide what a failure means),
    so one failure never stops the others; a task that killed its worker on every attempt is
    returned as a :class:`WorkerLost`. ``on_result(i, result)`` is called in this process as each
    task finishes (in the order they finish). Raises :class:`ClusterError` when the cluster cannot
    be started or fails mid-run, after ``on_result`` got every result that arrived before.
    """
    if not args:
        return []
    bar = Progress(len(args), label, enabled=progress)
    results = _on_cluster(func, args, workers, scheduler) if workers or scheduler else _in_process(func, args)
    out: list = [None] * len(args)
    try:
        with closing(results):
            for i, res in results:
                out[i] = res
                if on_result is not None:
                    on_result(i, res)
                bar.advance()
    finally:
        bar.stop()
    return out


def can_fork() -> bool:
    """Linux, two cores or more for this process, and no other Python thread: :func:`in_two_processes` forks
    (macOS's system libraries are not fork-safe, Windows cannot fork, and a lock another thread holds at the fork
    stays held in the child)."""
    return (sys.platform.startswith("linux") and len(os.sched_getaffinity(0)) >= 2
            and threading.active_count() == 1)


def in_two_processes(jobs: Sequence[Callable[[], object]], on_done: Callable[[], None] | None = None,
                     fork: bool = True) -> None:
    """Run ``jobs``, whose effects are their output (files written), every second one in a forked child.

    What the child raises is raised here (pickled back; a signal's exception too: ``KeyboardInterrupt``, the CLI's
    ``Terminated``) after both halves have ended: a failure here kills the child first, so the caller's clean-up
    never runs while it writes. The child never unwinds this process's frames (their ``finally`` blocks are the
    parent's): it leaves by ``os._exit``, and is killed when this process ends, even by SIGKILL. ``on_done()`` is
    called after each job (the child's at the end). In order, here, with ``fork`` False or where :func:`can_fork`
    is.
    """
    done = on_done or (lambda: None)
    if len(jobs) < 2 or not (fork and can_fork()):
        for job in jobs:
            job()
            done()
        return
    read_end, write_end = os.pipe()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child
        code = 0
        try:
            os.close(read_end)
            _die_with(parent)
            for job in jobs[1::2]:
                job()
        except BaseException as exc:  # noqa: BLE001 (every failure goes to the parent)
            code = 1
            _send(write_end, exc)
        finally:
            os._exit(code)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as pipe:
        try:
            for job in jobs[0::2]:
                job()
                done()
            failure = pipe.read()  # until the child ends (a signal here too: it must not outlive the caller)
            _, status = os.waitpid(pid, 0)
        except BaseException:
            _stop(pid)
            raise
    if status and failure:
        raise pickle.loads(failure)
    if status:  # killed (the out-of-memory killer's SIGKILL) or crashed: an OSError, one line from the CLI
        how = (f"killed by {signal.Signals(os.WTERMSIG(status)).name}" if os.WIFSIGNALED(status)
               else f"exit status {os.WEXITSTATUS(status)}")
        raise ChildProcessError(f"the second process ended before its jobs did ({how})")
    for _ in jobs[1::2]:
        done()


def _stop(pid: int) -> None:
    """The child ``pid`` killed and reaped, the stop signals held meanwhile (one then is raised after)."""
    stops = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, stops)
    try:
        with suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        with suppress(ChildProcessError):
            os.waitpid(pid, 0)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _die_with(parent: int) -> None:
    """This (forked) process is killed when ``parent`` ends (Linux's ``PR_SET_PDEATHSIG``): a parent killed outright
    leaves no child writing on."""
    import ctypes  # deferred: only a forked child needs it

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    if os.getppid() != parent:  # the parent ended before the request
        os._exit(1)


def _send(fd: int, exc: BaseException) -> None:
    """The exception ``exc``, pickled, down the pipe ``fd`` (its type and message when it cannot be pickled)."""
    try:
        payload = pickle.dumps(exc)
    except Exception:  # noqa: BLE001
        payload = pickle.dumps(RuntimeError(f"{type(exc).__name__}: {exc}"))
    with os.fdopen(fd, "wb") as pipe:
        pipe.write(payload)
