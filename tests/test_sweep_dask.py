"""Sweeps on a real Dask LocalCluster: two worker processes on 127.0.0.1, no dashboard."""
import os
import signal

from pathlib import Path

import numpy as np
import pytest

from heli_sitl.missions import load_mission
from heli_sitl.params import load_params
from heli_sitl.sweep import Plan, draw_samples, make_axes, run_in_process

pytestmark = [pytest.mark.slow, pytest.mark.network]
FIG14 = Path(__file__).resolve().parent.parent / "missions" / "fig14_angle_reversal.toml"


def _assert_local_and_no_dashboard(c):
    """Every listener of the scheduler and the workers is on 127.0.0.1; the HTTP port answers /health but has
    no dashboard page (and is not 8787)."""
    import urllib.error
    import urllib.request

    import psutil
    port = c.scheduler_info()["services"]["dashboard"]
    assert port != 8787
    assert urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5).read() == b"ok"
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=5)
    pids = set(c.run(os.getpid).values()) | {c.run_on_scheduler(os.getpid)}
    for pid in pids:
        for conn in psutil.Process(pid).net_connections(kind="tcp"):
            if conn.status == psutil.CONN_LISTEN:
                assert conn.laddr.ip == "127.0.0.1", (pid, conn)


@pytest.fixture(scope="module")
def client():
    from heli_sitl.sweep_dask import open_client
    c, cluster = open_client(n_workers=2)
    assert len(c.scheduler_info()["workers"]) == 2
    assert c.scheduler.address.startswith("tcp://127.0.0.1:")
    _assert_local_and_no_dashboard(c)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def plan_samples():
    m = load_mission(FIG14)
    axes = make_axes(load_params(), "table2")
    return Plan.build(m, [a.name for a in axes]), draw_samples(axes, 24, "lhs", 5)


def test_local_cluster_equals_in_process(client, plan_samples):
    from heli_sitl.sweep_dask import run_on_dask
    plan, s = plan_samples
    ref = run_in_process(plan, s, chunk=8, method="lhs", seed=5)
    res = run_on_dask(client, plan, s, chunk=3, method="lhs", seed=5)
    assert res.table().equals(ref.table())
    assert len({w for w in res.workers}) >= 1 and all(w.split(":")[-1] != str(os.getpid()) for w in res.workers)


def test_killed_worker_loses_only_its_chunk(client, plan_samples):
    from heli_sitl.sweep_dask import processing_counts, run_on_dask
    plan, s = plan_samples
    ref = run_in_process(plan, s, chunk=8, method="lhs", seed=5)
    killed = {}
    delivered = []

    def kill_one(res):
        delivered.append(res.start)
        # after the first chunk is back: SIGKILL a worker while it flies a chunk (its nanny restarts it)
        if killed:
            return
        for addr, keys in client.processing().items():
            if keys:
                # what the worker holds at the kill: the chunk it flies, and any result it finished that the
                # client has not gathered yet (as_completed fetches results one after the other, so a result
                # can still sit in the dying worker's memory; Dask then flies it again, as it must)
                held = set(keys) | set(client.has_what().get(addr, ()))
                pid = client.run(os.getpid, workers=[addr])[addr]
                os.kill(pid, signal.SIGKILL)
                killed.update(pid=pid, keys=set(keys), held=held, delivered=set(delivered))
                return

    res = run_on_dask(client, plan, s, chunk=3, method="lhs", seed=5, progress=kill_one)   # 8 chunks
    assert killed, "no worker was flying a chunk when the first result came back"
    assert res.table().equals(ref.table())
    counts = processing_counts(client)
    tag = next(iter(killed["keys"])).rsplit("-", 1)[0]
    mine = {k: v for k, v in counts.items() if k.startswith(tag)}
    assert len(mine) == 8
    again = {k for k, v in mine.items() if v > 1}
    starts_again = {int(k.rsplit("-", 1)[1]) for k in again}
    # something was lost and flown again, but never a result the client already had
    assert again and not starts_again & killed["delivered"], (again, killed)
    # and only what the dead worker held: worker-saturation 1 gives a worker one chunk at a time, so that is its
    # chunk in flight plus finished results not yet gathered; +1 because the scheduler's view (client.processing)
    # can lag by one chunk when the kill lands just after the worker reported one and began the next
    held = {k for k in killed["held"] if k.startswith(tag)}
    assert len(again) <= len(held) + 1, (again, held)
    assert len(again) < len(mine) // 2
    for start in starts_again:
        assert res.workers[start].split(":")[-1] != str(killed["pid"])  # it came back from a live worker


def _numba_threads(i):
    import time

    import numba
    time.sleep(0.05 * (5 - i))            # later items finish first
    return i, numba.config.NUMBA_NUM_THREADS


def test_map_in_order_through_a_scheduler_address(client):
    from heli_sitl.sweep_dask import map_in_order
    # as `--scheduler tcp://HOST:8786` connects: order kept; the workers' numba runs one thread
    addr = client.scheduler.address
    assert map_in_order(_numba_threads, range(5), scheduler=addr) == [(i, 1) for i in range(5)]
