"""Where a sweep's points run: this process, local processes, or a Dask cluster.

The points go out in batches (one task runs :func:`run_batch` on a batch) to
``concurrent.futures.ProcessPoolExecutor`` (spawned processes) or to an existing
``dask.distributed`` cluster; both run the same function on the same batches, so the rows are the
same point for point wherever they ran. Rows come back as batches finish, in any order; the
caller files them by key.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

from etmav.core.child import die_with_parent
from etmav.core.errors import ConfigError
from etmav.tools.sweep_points import SitlSettings, SweepRow, run_closed_loop, run_sitl
from etmav.tools.sweep_space import SweepPoint

OnRows = Callable[[list[SweepRow]], None]
# A batch is large enough that a task's overhead (pickling, scheduling) is spread over several
# points, small enough (several batches per worker) that the workers finish close together.
_MAX_BATCH = 32
_BATCHES_PER_WORKER = 8


def default_workers() -> int:
    """The CPUs this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def run_batch(
    batch: Sequence[tuple[int, SweepPoint]], sitl: SitlSettings | None = None
) -> list[SweepRow]:
    """Run each (index, point) of a batch; SITL flights take their ports from the index."""
    if sitl is None:
        return [run_closed_loop(p) for _, p in batch]
    return [run_sitl(p, sitl, slot=index % 1000) for index, p in batch]


def batches(
    points: Sequence[SweepPoint], workers: int, *, sitl: bool
) -> list[list[tuple[int, SweepPoint]]]:
    """Consecutive batches of (index, point); one point per batch for SITL flights."""
    size = 1 if sitl else max(1, min(_MAX_BATCH, len(points) // (workers * _BATCHES_PER_WORKER)))
    indexed = list(enumerate(points))
    return [indexed[i : i + size] for i in range(0, len(indexed), size)]


def execute(
    points: Sequence[SweepPoint],
    on_rows: OnRows,
    *,
    workers: int = 1,
    dask_address: str | None = None,
    sitl: SitlSettings | None = None,
) -> None:
    """Run every point; ``on_rows`` receives each finished batch's rows (in this process)."""
    if not points:
        return
    if dask_address is not None:
        _on_dask(points, on_rows, dask_address, sitl)
    elif workers == 1:
        for batch in batches(points, 1, sitl=sitl is not None):
            on_rows(run_batch(batch, sitl))
    else:
        _on_processes(points, on_rows, workers, sitl)


def _on_processes(
    points: Sequence[SweepPoint], on_rows: OnRows, workers: int, sitl: SitlSettings | None
) -> None:
    # spawn, not fork: the parent may hold threads (the progress bar's), which fork does not copy
    ctx = multiprocessing.get_context("spawn")
    jobs = batches(points, workers, sitl=sitl is not None)
    # a worker dies with this process (and its flight's ``etmav sitl`` with the worker)
    with ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)), mp_context=ctx, initializer=die_with_parent
    ) as pool:
        try:
            for rows in _completed(pool.submit(run_batch, b, sitl) for b in jobs):
                on_rows(rows)
        except BaseException:
            # stopped (a signal, an error): the points running now are not waited for; their
            # workers are stopped, each flight's etmav sitl with them (its parent-death signal)
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            raise


def _completed(futures: Iterator[Future[list[SweepRow]]]) -> Iterator[list[SweepRow]]:
    pending = set(futures)
    while pending:
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for fut in done:
            yield fut.result()


def _on_dask(
    points: Sequence[SweepPoint], on_rows: OnRows, address: str, sitl: SitlSettings | None
) -> None:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--dask", "needs dask.distributed: pip install 'etmav[sweep]'") from None
    try:
        client = Client(address, timeout=10)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        raise ConfigError(
            "--dask", f"cannot reach a Dask scheduler at {address!r}: {exc}"
        ) from None
    with client:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        jobs = batches(points, n_workers, sitl=sitl is not None)
        futures = client.map(run_batch, jobs, sitl=sitl, pure=False)
        try:
            for fut in as_completed(futures):  # type: ignore[no-untyped-call]
                on_rows(fut.result())
        except BaseException:
            client.cancel(futures)  # type: ignore[no-untyped-call]
            raise
