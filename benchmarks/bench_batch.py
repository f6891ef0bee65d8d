"""Parallel batch: vehicle-steps/s of simulate_batch over 1, 2 and N numba threads beside one vehicle
(docs/scale.md).

Each case is the median of --repeats runs of the same batch (rotating flybar, hover trim with a small cyclic
wiggle, outputs stored every 10th step). Prints the per-vehicle throughput, its ratio to the serial batch and
to the single vehicle, numba's threading layer, thread count and cache folder, and checks the parallel arrays
equal the serial ones bit for bit.

    python benchmarks/bench_batch.py [--vehicles 64] [--steps 4000] [--repeats 5] [--flybar rotating]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numba  # noqa: E402

from heli_sitl.model import SimOptions  # noqa: E402
from heli_sitl.params import load_params, to_vector  # noqa: E402
from heli_sitl.sim import hover_trim, simulate, simulate_batch  # noqa: E402


def timed(fn, repeats):
    fn()                                   # compile / load from cache, warm the caches
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=64)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--flybar", default="rotating", choices=("rotating", "averaged"))
    a = ap.parse_args(argv)
    p, o = load_params(), SimOptions(flybar=a.flybar)
    tr = hover_trim(p, o, z=-50.0)
    M, n = a.vehicles, a.steps
    d = np.tile(tr.delta, (M, n, 1))
    d[..., 1] += 1e-4 * np.sin(np.arange(n) * 0.01)
    pv = np.tile(to_vector(p), (M, 1))
    pv[:, 2] *= np.linspace(0.9, 1.1, M)
    n_all = numba.config.NUMBA_NUM_THREADS
    single = n / timed(lambda: simulate(p, o, tr.state, d[0], every=10), a.repeats)
    rates = {}
    outs = {}
    for k in sorted({1, 2, n_all}):
        if k > n_all:
            continue
        rates[k] = M * n / timed(lambda k=k: outs.__setitem__(k, simulate_batch(pv, o, tr.state, d, every=10,
                                                                               threads=k)), a.repeats)
    same = all(np.array_equal(outs[k][0], outs[1][0]) and np.array_equal(outs[k][1], outs[1][1]) for k in outs)
    print(f"numba {numba.__version__}, threading layer {numba.threading_layer()}, NUMBA_NUM_THREADS {n_all}, "
          f"os.cpu_count {os.cpu_count()}, cache "
          f"{os.environ.get('NUMBA_CACHE_DIR') or '__pycache__ beside the sources (stamped by heli_sitl/jit.py)'}")
    print(f"{a.flybar} flybar, {M} vehicles x {n} steps, store every 10th, median of {a.repeats}")
    print(f"{'case':34s} {'vehicle-steps/s':>16s} {'x serial batch':>15s} {'x single':>9s}")
    print(f"{'single vehicle (simulate)':34s} {single:16,.0f} {'':>15s} {1.0:9.2f}")
    for k, r in rates.items():
        print(f"{f'batch, {k} thread(s)':34s} {r:16,.0f} {r / rates[1]:15.2f} {r / single:9.2f}")
    print(f"parallel arrays equal the serial ones bit for bit: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
