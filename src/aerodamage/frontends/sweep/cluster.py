"""Running sweep points on a Dask cluster (``dask.distributed``, imported only here and only
when a sweep runs on a cluster).

A ``LocalCluster`` (processes, one thread per worker, single-threaded BLAS, loopback) by
default, or an existing cluster given by its scheduler address. Points are submitted with
``Client.submit`` a window at a time and collected with ``as_completed``; each row is handed
to the caller the moment it arrives. A worker that dies mid-task loses nothing: the
scheduler reschedules its tasks (``distributed.scheduler.allowed-failures``, 3 by default);
``retries`` re-runs tasks that raised. On an existing cluster the workers need the same
``aerodamage`` installed (and fmpy for the FMU backend, whose FMU is shipped to them by a
worker plugin, :func:`fmu_plugin`); start them with one thread each
(``dask worker --nthreads 1``).
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from ...checks import fail
from .backends import error_text, run_point, shipped_fmu_name
from .points import FmuOptions, SweepPoint

#: environment of the LocalCluster's workers: one BLAS thread each (the matrices are small)
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: prefix of the Dask keys of sweep tasks: ``aerodamage-sweep-<point key>-<uuid>``
TASK_PREFIX = "aerodamage-sweep"


def local_cluster(n_workers: int = 2) -> Any:
    """A ``distributed.LocalCluster`` for sweeps: ``n_workers`` processes with one thread
    each and single-threaded BLAS (:data:`WORKER_ENV`), scheduler, workers and the (status
    only, no dashboard) HTTP server on 127.0.0.1 with free ports."""
    import dask
    from distributed import LocalCluster

    # Two Dask defaults slow down the evolution's many small numpy operations:
    # MALLOC_TRIM_THRESHOLD_ switches off glibc's dynamic mmap threshold, so every large
    # temporary array is mmap-ed and unmapped again; the workers' statistical profiler
    # samples the running task's stack every 10 ms. Both are off in the sweep's workers.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                          "distributed.worker.profile.enabled": False}):
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address=None,
                            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                            env=WORKER_ENV)


def fmu_plugin(opts: FmuOptions) -> Any:
    """A Dask worker plugin that writes the FMU into each worker's local directory (so a
    remote cluster needs no shared file system), named :func:`~.backends.shipped_fmu_name`,
    where the FMU backend looks first."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class ShipFmu(WorkerPlugin):
        name = f"aerodamage-fmu-{opts.sha256[:16]}"

        def __init__(self, data: bytes, filename: str) -> None:
            self.data = data
            self.filename = filename

        def setup(self, worker: Any) -> None:
            target = Path(worker.local_directory) / self.filename
            if not target.is_file():
                tmp = target.with_suffix(f".tmp{os.getpid()}")
                tmp.write_bytes(self.data)
                os.replace(tmp, target)

    return ShipFmu(Path(opts.path).read_bytes(), shipped_fmu_name(opts.sha256))


def point_key_of_task(task_key: Any) -> str:
    """The point key in the Dask key of a sweep task (:data:`TASK_PREFIX`)."""
    return str(task_key).split("-")[2]


@contextlib.contextmanager
def _connected(scheduler: str | None, n_workers: int, client: Any) -> Iterator[Any]:
    """``client`` if given (left open), else a Client of the scheduler at ``scheduler``,
    else of a new :func:`local_cluster` of ``n_workers`` (both closed on exit)."""
    if client is not None:
        yield client
        return
    try:
        from distributed import Client
    except ImportError as exc:
        raise ImportError("sweep: a cluster needs dask.distributed (pip install "
                          "'aerodamage[sweep]'), or run serially with n_workers = 0") from exc
    cluster = None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, ValueError) as exc:
            fail("scheduler", f"the address of a reachable Dask scheduler ({error_text(exc)})",
                 scheduler)
    else:
        if n_workers < 1:
            fail("n_workers", "an integer >= 1 for a local cluster (0: serial)", n_workers)
        cluster = local_cluster(n_workers)
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _submit_in_windows(client: Any, todo: Sequence[Any], window: int, retries: int,
                       record: Callable[[Mapping[str, Any]], None],
                       lose: Callable[[str], None],
                       task: Callable[[Any], Mapping[str, Any]] = run_point) -> None:
    """Keep ``window`` tasks in flight, submitting the next point as each result arrives;
    rows go to ``record``, tasks that raised (or kept losing their workers) to ``lose``
    (as a message naming the point). Pending tasks are cancelled if this is interrupted."""
    from distributed import as_completed

    queue = iter(todo)
    pending: set[Any] = set()
    ac = as_completed()

    def submit_next() -> None:
        p = next(queue, None)
        if p is None:
            return
        # a fresh Dask key per submission (pure=False): a task cancelled by an interrupted
        # sweep can never be confused with its resubmission
        fut = client.submit(task, p, key=f"{TASK_PREFIX}-{p.key}-{uuid.uuid4().hex}",
                            retries=retries)
        pending.add(fut)
        ac.add(fut)

    try:
        for _ in range(window):
            submit_next()
        for fut in ac:
            pending.discard(fut)
            try:
                row = fut.result()
            except Exception as exc:  # a lost task must not stop the sweep
                lose(f"point {point_key_of_task(fut.key)}: {type(exc).__name__}: "
                     f"{error_text(exc)}")
            else:
                record(row)
            fut.release()
            submit_next()
    finally:
        if pending:
            client.cancel(list(pending))


def run_on_dask(todo: Sequence[Any], record: Callable[[Mapping[str, Any]], None],
                lose: Callable[[str], None], *, scheduler: str | None, n_workers: int,
                client: Any, retries: int, max_in_flight: int | None,
                task: Callable[[Any], Mapping[str, Any]] = run_point) -> int:
    """Run ``todo`` on a Dask cluster (see :func:`_connected` for which), handing each row to
    ``record`` as it completes and each lost task's message to ``lose``; returns the number
    of worker threads. The FMUs of FMU points are shipped to the workers first.

    max_in_flight : tasks submitted at once (default 4 per worker thread, at least 8).
    task : task(point) -> row, run on the workers (:func:`~.backends.run_point`, or the
        allowables' :func:`~.allowables.run_allowable`); every point has a ``key``.
    """
    with _connected(scheduler, n_workers, client) as c:
        fmus = {p.fmu.sha256: p.fmu for p in todo if isinstance(p, SweepPoint)
                and p.backend == "fmu" and p.fmu is not None}
        for opts in fmus.values():
            c.register_plugin(fmu_plugin(opts))
        threads = max(1, sum(c.nthreads().values()))
        window = max_in_flight or max(8, 4 * threads)
        _submit_in_windows(c, todo, window, retries, record, lose, task)
        return threads
