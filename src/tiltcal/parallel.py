"""Running many independent tasks: in-process, or on a dask.distributed cluster.

``workers=N`` starts a local cluster of ``N`` single-threaded worker processes; ``scheduler``
(``tcp://HOST:PORT``) submits to an existing cluster. Both go through the same code path (a
``distributed.Client``); with neither, tasks run in this process, one after the other.
Tasks and their results travel as pickles, so they must be plain module-level functions of arrays
and numbers: workers never need this machine's files.

dask.distributed is imported only when a cluster is asked for (the ``cluster`` extra).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable, Sequence

__all__ = ["ClusterError", "Progress", "run_tasks"]


class ClusterError(RuntimeError):
    """The cluster could not be started or reached."""


class Progress:
    """A one-line progress bar on stderr when it is a terminal; silent otherwise."""

    def __init__(self, total: int, label: str, stream=None, enabled: bool | None = None):
        self.total, self.label, self.done = max(total, 1), label, 0
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.t0 = time.perf_counter()

    def advance(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        frac = self.done / self.total
        bar = "#" * int(30 * frac)
        elapsed = time.perf_counter() - self.t0
        self.stream.write(f"\r{self.label} [{bar:<30}] {self.done}/{self.total} {elapsed:5.1f} s")
        if self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def _client(workers: int | None, scheduler: str | None):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ClusterError("dask.distributed is not installed: pip install 'tiltcal[cluster]'") from None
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
            silence_logs=logging.CRITICAL,  # no tracebacks from shutting-down workers on the user's terminal
        )
        return Client(cluster), cluster
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"cannot reach the dask scheduler {scheduler or '(local)'}: {exc}") from None


def run_tasks(
    func: Callable,
    args: Sequence[tuple],
    workers: int | None = None,
    scheduler: str | None = None,
    label: str = "tasks",
    progress: bool | None = None,
) -> list:
    """``[func(*a) for a in args]``, in order, in-process or on a dask cluster.

    A task that raises is returned as its exception (callers decide what a failure means),
    so one failure never stops the others.
    """
    bar = Progress(len(args), label, enabled=progress)
    if not workers and not scheduler:
        out = []
        for a in args:
            try:
                out.append(func(*a))
            except Exception as exc:  # noqa: BLE001 (reported to the caller per task)
                out.append(exc)
            bar.advance()
        return out
    client, cluster = _client(workers, scheduler)
    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    try:
        from distributed import as_completed

        futures = [client.submit(func, *a, pure=False) for a in args]
        index = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(futures)
        for fut in as_completed(futures):
            i = index[fut.key]
            exc = fut.exception()
            out[i] = exc if exc is not None else fut.result()
            bar.advance()
        return out
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
