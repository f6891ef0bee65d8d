"""Sweep cost as it grows (docs/scale.md): 10, 100, 1,000 and 10,000 Table II samples of a
10 s open-loop mission, in process (numba threads) and on a Dask LocalCluster (one worker process per core).

Prints per size and mode the wall time, the cost per sample and where the time goes:
  compile   loading the compiled model (numba cache) at the first call: in process once, on the cluster once
            per worker process (both measured as the first call's excess over a warm call), plus the cluster's
            start-up
  setup     per-sample trims and input arrays before the batch (summed over chunks; on the cluster divided
            by the workers)
  batch     the compiled batch calls (same accounting)
  checks    evaluating the mission checks on each sample's runs (same accounting)
  schedule  the rest of the wall time of the sweep: drawing the design, task submission, pickling, transfers
            and idle workers at the end
  output    writing samples.parquet, samples.csv and summary.csv

    python benchmarks/bench_sweep.py [--sizes 10,100,1000,10000] [--workers 2] [--flybar averaged]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

MISSION = """
[mission]
name = "bench: 10 s of pitch and roll doublets from hover"
duration_s = 10.0

[options]
flybar = "{flybar}"
ground = false

[initial]
from = "trim"
z_m = -50.0

[[inputs]]
channel = "delta_theta"
type = "doublet"
t_s = 1.0
duration_s = 1.0
amplitude = 0.001

[[inputs]]
channel = "delta_phi"
type = "doublet"
t_s = 5.0
duration_s = 1.0
amplitude = 0.0006

[[checks]]
name = "pitch stays within 25 deg"
signal = "theta_deg"
op = "max_abs"
below = 25.0

[[checks]]
name = "roll stays within 25 deg"
signal = "phi_deg"
op = "max_abs"
below = 25.0

[[checks]]
name = "drift under 20 m"
signal = "dist_xy_m"
op = "final"
below = 20.0
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10,100,1000,10000")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--flybar", default="averaged", choices=("averaged", "rotating"))
    ap.add_argument("--modes", default="inprocess,local")
    a = ap.parse_args(argv)
    sizes = [int(s) for s in a.sizes.split(",")]
    modes = a.modes.split(",")
    from heli_sitl.missions import load_mission
    from heli_sitl.sweep import Plan, draw_samples, make_axes, run_in_process, write_table
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    mp = tmp / "mission.toml"
    mp.write_text(MISSION.format(flybar=a.flybar))
    t0 = time.perf_counter()
    m = load_mission(mp)
    plan0 = Plan.build(m, ())
    axes = make_axes(next(iter(plan0.variants.values()))[1], "table2")
    plan = Plan(m, tuple(x.name for x in axes), plan0.variants)
    t_load = time.perf_counter() - t0

    def chunk_for(n):
        return max(1, min(64, -(-n // (4 * a.workers))))

    # compile / cache load in this process: first call minus a warm call of the same one-sample chunk
    from heli_sitl.sweep import fly_chunk
    one = draw_samples(axes, 2, "random", 99)      # two: the threaded kernel loads too
    t0 = time.perf_counter()
    fly_chunk(plan, 0, one, None)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    fly_chunk(plan, 0, one, None)
    t_compile_ip = t_first - (time.perf_counter() - t0)
    print(f"mission {a.flybar} flybar, 10 s ({int(round(10 / plan0.variants['main'][0].step_s))} steps), "
          f"{len(axes)} Table II axes, {plan.bytes_per_sample() / 1e6:.2f} MB per sample in flight; "
          f"{a.workers} workers; parse + trim set-up {t_load:.2f} s")
    rows = []
    client = cluster = None
    t_cluster = t_compile_cl = 0.0
    if "local" in modes:
        from heli_sitl.sweep_dask import open_client, run_on_dask
        t0 = time.perf_counter()
        client, cluster = open_client(None, a.workers)
        client.wait_for_workers(a.workers)
        t_cluster = time.perf_counter() - t0
        # first task on each worker (import + cache load) minus the warm figure measured here
        warm = client.run(_first_call_excess, plan, one)
        t_compile_cl = float(np.mean(list(warm.values())))
    try:
        for n in sizes:
            s = draw_samples(axes, n, "random", 1)
            for mode in modes:
                ch = chunk_for(n)
                t0 = time.perf_counter()
                if mode == "inprocess":
                    res, chunks = _timed(lambda cb: run_in_process(plan, s, ch, None, progress=cb))
                    par = 1
                else:
                    res, chunks = _timed(lambda cb: run_on_dask(client, plan, s, ch, progress=cb))
                    par = a.workers
                wall = time.perf_counter() - t0
                t0 = time.perf_counter()
                write_table(res, tmp / f"{mode}_{n}")
                t_out = time.perf_counter() - t0
                fly = sum(c.t_fly_s for c in chunks) / par
                bat = sum(c.t_batch_s for c in chunks) / par
                chk = sum(c.t_checks_s for c in chunks) / par
                rows.append((n, mode, ch, wall, fly - bat, bat, chk, max(0.0, wall - fly - chk), t_out,
                             float(np.mean(np.all(res.passed, axis=1)))))
                print(f"  {mode:9s} {n:6d} samples: {wall:7.2f} s", flush=True)
    finally:
        if client is not None:
            client.close()
            cluster.close()
    print(f"\ncompile: in process {t_compile_ip:.2f} s (first call over warm); cluster start {t_cluster:.2f} s, "
          f"first task per worker {t_compile_cl:.2f} s over warm")
    print(f"{'samples':>8s} {'mode':>10s} {'chunk':>6s} {'wall s':>8s} {'ms/sample':>10s} {'setup s':>8s} "
          f"{'batch s':>8s} {'checks s':>9s} {'schedule s':>11s} {'output s':>9s} {'pass':>6s}")
    for n, mode, ch, wall, setup, bat, chk, sch, out, pr in rows:
        print(f"{n:8d} {mode:>10s} {ch:6d} {wall:8.2f} {1e3 * wall / n:10.2f} {setup:8.2f} {bat:8.2f} {chk:9.2f} "
              f"{sch:11.2f} {out:9.2f} {100 * pr:5.1f}%")
    for n in sizes:
        w = {mode: wall for nn, mode, _, wall, *_ in rows if nn == n}
        if "inprocess" in w and "local" in w:
            print(f"{n:8d} samples: LocalCluster / in process wall = {w['local'] / w['inprocess']:.2f}")
    return 0


def _timed(run):
    chunks = []
    res = run(chunks.append)
    return res, chunks


def _first_call_excess(plan, one):
    """On a worker: the first fly_chunk's time over a second, warm one."""
    from heli_sitl.sweep import fly_chunk
    t0 = time.perf_counter()
    fly_chunk(plan, 0, one, 1)
    t1 = time.perf_counter()
    fly_chunk(plan, 0, one, 1)
    return (t1 - t0) - (time.perf_counter() - t1)


if __name__ == "__main__":
    sys.exit(main())
