"""A whole sweep: skip the points already in the output, compute the others (serially in
this process or on a Dask cluster), write each row as it arrives, and say what was done."""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ...checks import check_integer
from .backends import run_point
from .cluster import run_on_dask
from .points import COLUMNS
from .store import Columns, open_sink


@dataclass(frozen=True)
class SweepSummary:
    """What :func:`run_sweep` did.

    total : points asked for; skipped : already in the output (resumed); computed : rows
    written now; error_rows : of those, rows with ``error`` set (an invalid case);
    lost : tasks that raised or whose workers kept dying (not written: a rerun retries them);
    elapsed_s : wall time [s]; threads : worker threads (0: serial, in this process).
    """

    out: str
    total: int
    skipped: int
    computed: int
    error_rows: int
    lost: int
    elapsed_s: float
    threads: int
    lost_messages: tuple[str, ...] = ()

    @property
    def throughput(self) -> float:
        """Points computed per second [1/s]."""
        return self.computed / self.elapsed_s if self.elapsed_s > 0 else math.nan

    def as_dict(self) -> dict[str, Any]:
        """The summary as a JSON-able dict."""
        d = {k: getattr(self, k) for k in ("out", "total", "skipped", "computed", "error_rows",
                                           "lost", "elapsed_s", "threads")}
        d["points_per_s"] = self.throughput
        d["lost_messages"] = list(self.lost_messages)
        return d


def run_sweep(points: Sequence[Any], out: str | os.PathLike[str], *,
              scheduler: str | None = None, n_workers: int = 2, client: Any = None,
              progress: Callable[[int, int], None] | None = None, retries: int = 2,
              max_in_flight: int | None = None,
              log: Callable[[str], None] | None = None,
              task: Callable[[Any], Mapping[str, Any]] = run_point,
              columns: Columns = COLUMNS) -> SweepSummary:
    """Run ``points`` and write one row per point to ``out`` (``.csv`` or ``.parquet``) as
    each arrives, skipping the points whose keys are already there.

    scheduler : address of an existing Dask scheduler (``tcp://HOST:PORT``); None starts a
        ``LocalCluster`` of ``n_workers`` processes (one thread each, BLAS single-threaded,
        on 127.0.0.1) for the sweep. ``n_workers = 0`` runs the points serially in this
        process without Dask.
    client : an existing ``distributed.Client`` to use instead (not closed here).
    progress : called as progress(done, total) after each point (done includes the points
        skipped as already written).
    retries : re-runs of a task that raised (a worker that dies is handled by the
        scheduler, which reschedules its tasks).
    max_in_flight : tasks submitted at once (default 4 per worker thread, at least 8); more
        are submitted as results arrive.
    log : called with a line of text for each lost task (default: printed to stderr).
    task, columns : what computes a point's row, and the output's columns: the sweep's
        :func:`~.backends.run_point` and :data:`~.points.COLUMNS` (default), or another
        task of points with a ``key`` (the allowables, :mod:`.allowables`).
    On KeyboardInterrupt the pending tasks are cancelled and the rows written so far stay
    in ``out`` (the parquet parts unconsolidated): rerun to resume.
    """
    n_workers = check_integer("n_workers", n_workers, 0)
    pts = list({p.key: p for p in points}.values())  # each point once, in order
    sink = open_sink(out, columns)
    order = {p.key: i for i, p in enumerate(pts)}
    done = sink.finished_keys()
    todo = [p for p in pts if p.key not in done]
    total = len(pts)
    skipped = total - len(todo)
    t0 = time.perf_counter()
    computed = error_rows = 0
    lost: list[str] = []
    say = log if log is not None else (lambda msg: print(msg, file=sys.stderr))

    def tick() -> None:
        if progress is not None:
            progress(skipped + computed + len(lost), total)

    def record(row: Mapping[str, Any]) -> None:
        nonlocal computed, error_rows
        sink.write(row)
        computed += 1
        error_rows += bool(row.get("error"))
        tick()

    def lose(msg: str) -> None:
        lost.append(msg)
        say(f"sweep: lost {msg} (rerun to retry)")
        tick()

    if progress is not None:
        progress(skipped, total)
    threads = 0
    try:
        if todo and client is None and scheduler is None and n_workers == 0:
            for p in todo:
                record(task(p))
        elif todo:
            threads = run_on_dask(todo, record, lose, scheduler=scheduler,
                                  n_workers=n_workers, client=client, retries=retries,
                                  max_in_flight=max_in_flight, task=task)
    finally:
        sink.close()
    sink.finish(order)
    return SweepSummary(out=str(out), total=total, skipped=skipped, computed=computed,
                        error_rows=error_rows, lost=len(lost),
                        elapsed_s=time.perf_counter() - t0, threads=threads,
                        lost_messages=tuple(lost))
