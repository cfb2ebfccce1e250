"""A grid's runs on Dask distributed: a local cluster of worker processes, or an existing one.

Each run is one task (`experiments_runner.execute_run`: a hidden folder renamed when complete),
so the scheduler only hands out work and the results stay on disk; the answer carried back is
the run's KPIs and wall time. The runs start in the order given (`experiments.run_order`: seed
by seed, the longest first). `--cluster ADDRESS` connects to a running scheduler
(`dask scheduler`, with `dask worker ADDRESS` on each machine): its workers must see the same
results folder and scenario cache (`RIDEPOOL_CACHE_DIR`) at the same paths, and run this
package's code.

Worker processes are started non-daemonic, so that sampling's own sample processes
(`repositioner.sampling`, `--workers`) can start inside them; each worker has one thread (one
run at a time: a run is CPU-bound) and no memory limit (a whole-day run is not to be paused or
killed by the nanny while it holds its scenario).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from simulator_client.experiments.grid import RunSpec


@contextmanager
def dask_client(*, workers: int, address: str | None = None) -> Iterator[Any]:
    """A `distributed.Client` of a new local cluster of `workers` processes (closed on exit),
    or of the scheduler at `address` (left running)."""
    import dask
    from distributed import Client, LocalCluster

    if address is not None:
        with Client(address, timeout="30s") as client:
            yield client
        return
    with dask.config.set({"distributed.worker.daemon": False}):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            memory_limit=0,
            dashboard_address=":0",  # any free port (None still takes 8787, dask#8136)
            host="127.0.0.1",
        )
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def run_on_dask(
    todo: Sequence[RunSpec],
    runs_dir: Path,
    run_fn: Any,
    client: Any,
    *,
    progress: bool = True,
) -> Iterator[tuple[RunSpec, Any]]:
    """(spec, (kpis, wall_s) or the exception) for each run of `todo` as it finishes."""
    from distributed import as_completed
    from tqdm import tqdm

    from simulator_client.experiments.runner import execute_run

    futures = {
        client.submit(
            execute_run,
            run_fn,
            spec,
            runs_dir,
            key=f"run-{spec.name}",
            pure=False,
            priority=len(todo) - i,  # the first given runs first
        ): spec
        for i, spec in enumerate(todo)
    }
    bar = tqdm(total=len(todo), unit="run", disable=not progress, dynamic_ncols=True)
    try:
        for future in as_completed(futures):
            spec = futures[future]
            error = future.exception()
            bar.update(1)
            bar.set_postfix_str(spec.name, refresh=True)
            yield spec, error if error is not None else future.result()
    finally:
        bar.close()
        for future in futures:
            future.cancel()
