"""Sweeps on Dask (dask.distributed): a LocalCluster on every core of this machine, or a running cluster
(``tcp://HOST:8786``). docs/scale.md says how to start one and what travels to the workers.

Each task is one chunk of samples: ``heli_sitl.sweep.fly_chunk(plan, start, rows)``, flown on the worker with
the compiled batch path (one thread per worker process: the worker count is the parallelism). The plan (the
parsed mission and each variant's options and params, a few kB) and the chunk's rows go with each task; the
result (check values and passes, tens of bytes per sample) comes back and is released at once, so a worker
that dies holds no finished result: only the chunk it was flying is lost, and the scheduler runs it again
on another worker (up to ``distributed.scheduler.allowed-failures`` times; an exception in the task itself
is retried ``retries`` times).
"""
from __future__ import annotations

import logging
import os
import uuid

import numpy as np

from heli_sitl.sweep import Plan, SweepResult, assemble, chunk_rows, fly_chunk

LOCAL_HOST = "127.0.0.1"


def local_cluster(n_workers: int | None = None, dashboard: str | None = None, host: str = LOCAL_HOST,
                  memory_limit="auto"):
    """A LocalCluster of single-threaded worker processes (default one per core) listening on `host` only, on
    free ports; the dashboard is off unless an address is given (the scheduler's plain HTTP routes, health and
    metrics, then go to a free port on `host`, not to 8787). Each worker takes one task at a time
    (worker-saturation 1.0), so a lost worker loses one chunk, never a queue of them. Workers run numba on one
    thread (NUMBA_NUM_THREADS=1): the processes are the parallelism, and code that spreads its own batches over
    threads (the gap diagnosis) does not oversubscribe the cores."""
    import dask
    from distributed import LocalCluster
    http = {} if dashboard else {"dashboard_address": f"{host}:0"}
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        return LocalCluster(n_workers=n_workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                            host=host, dashboard_address=dashboard, silence_logs=logging.ERROR,
                            memory_limit=memory_limit, scheduler_kwargs=http,
                            env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})


def open_client(scheduler: str | None = None, n_workers: int | None = None, dashboard: str | None = None):
    """(client, cluster): a Client of the scheduler at `scheduler`, or of a new LocalCluster (cluster is then
    returned too, for the caller to close)."""
    from distributed import Client
    if scheduler:
        return Client(scheduler), None
    cluster = local_cluster(n_workers, dashboard)
    return Client(cluster), cluster


def run_on_dask(client, plan: Plan, samples: np.ndarray, chunk: int, method: str = "random", seed: int = 0,
                progress=None, retries: int = 2) -> SweepResult:
    """The sweep as one task per chunk on `client`'s cluster; results gathered as they finish."""
    from distributed import as_completed
    tag = uuid.uuid4().hex[:8]
    pieces = chunk_rows(samples, chunk)
    # one graph (client.map): with more chunks than twice the worker threads the scheduler queues them and
    # hands each worker one at a time
    futs = client.map(fly_chunk, [plan] * len(pieces), [s for s, _ in pieces], [r for _, r in pieces],
                      [1] * len(pieces), key=[f"heli-sweep-{tag}-{s:07d}" for s, _ in pieces], pure=False,
                      retries=retries)
    out = []
    try:
        for fut, res in as_completed(futs, with_results=True):
            out.append(res)
            fut.release()
            if progress is not None:
                progress(res)
    finally:
        for f in futs:
            f.release()
    return assemble(plan, samples, out, method, seed)


def map_in_order(fn, items, scheduler: str | None = None, n_workers: int | None = None, retries: int = 2,
                 progress=None) -> list:
    """[fn(item) for item in items] as one Dask task per item (on a new LocalCluster, or the scheduler at
    `scheduler`), in the order of items. For jobs that are not sweeps (benchmarks/bench_gap.py)."""
    from distributed import as_completed
    client, cluster = open_client(scheduler, n_workers)
    try:
        futs = client.map(fn, list(items), pure=False, retries=retries)
        index = {f.key: i for i, f in enumerate(futs)}
        out: list = [None] * len(futs)
        for fut, res in as_completed(futs, with_results=True):
            out[index[fut.key]] = res
            fut.release()
            if progress is not None:
                progress(res)
        return out
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def processing_counts(client, prefix: str = "heli-sweep-") -> dict[str, int]:
    """How many times the scheduler sent each sweep task to a worker (from its transition log): 1 for a chunk
    flown once, 2 or more for one that was lost with its worker and flown again."""
    def count(dask_scheduler=None):
        n: dict[str, int] = {}
        for rec in dask_scheduler.transition_log:
            key, finish = rec[0], rec[2]
            if isinstance(key, str) and key.startswith(prefix) and finish == "processing":
                n[key] = n.get(key, 0) + 1
        return n
    return client.run_on_scheduler(count)


__all__ = ["local_cluster", "open_client", "run_on_dask", "map_in_order", "processing_counts"]
