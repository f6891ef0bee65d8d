"""Model speed: RK4 steps/s stepping an input array inside one compiled call.

Prints the median of several repeats for: one vehicle with the rotating-frame flybar, one with the averaged
flybar, a batch of 1000 vehicles (per-vehicle throughput and the ratio to single), the interpreted path
(NUMBA_DISABLE_JIT=1, the same code run by CPython), and the start-up time of a fresh process (cached
compiled code) to its first step.

    .venv/bin/python benchmarks/bench_model.py [--steps 200000] [--repeats 5]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from heli_sitl.model import SimOptions  # noqa: E402
from heli_sitl.params import load_params, to_vector  # noqa: E402
from heli_sitl.sim import hover_trim, simulate, simulate_batch  # noqa: E402


def rate_single(p, o, n, repeats, every):
    tr = hover_trim(p, o, z=-50.0)
    d = np.tile(tr.delta, (n, 1))
    d[:, 1] += 1e-4 * np.sin(np.arange(n) * 0.01)
    simulate(p, o, tr.state, d[:10])
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(p, o, tr.state, d, every=every)
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def rate_batch(p, o, m, n, repeats, every):
    tr = hover_trim(p, o, z=-50.0)
    d = np.tile(tr.delta, (m, n, 1))
    pv = np.tile(to_vector(p), (m, 1))
    simulate_batch(pv[:2], o, tr.state, d[:2, :10])
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate_batch(pv, o, tr.state, d, every=every)
        rates.append(m * n / (time.perf_counter() - t0))
    return statistics.median(rates)


STARTUP = r"""
import time; t0 = time.perf_counter()
import numpy as np
from heli_sitl.params import load_params
from heli_sitl.model import SimOptions
from heli_sitl.sim import Simulator
sim = Simulator(load_params(), SimOptions())
sim.step([0.02, 0, 0, 0.08])
print(time.perf_counter() - t0)
"""

INTERP = r"""
import time, numpy as np
from heli_sitl.params import load_params
from heli_sitl.model import SimOptions
from heli_sitl.sim import hover_trim, simulate
p = load_params(); o = SimOptions()
tr = hover_trim(p, o, z=-50.0)
n = 300
d = np.tile(tr.delta, (n, 1))
t0 = time.perf_counter(); simulate(p, o, tr.state, d); print(n / (time.perf_counter() - t0))
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=1000)
    args = ap.parse_args()
    p = load_params()
    rot, avg = SimOptions(flybar="rotating"), SimOptions(flybar="averaged")
    res = {}
    res["single rotating (store every step)"] = rate_single(p, rot, args.steps, args.repeats, 1)
    res["single rotating (store every 10th)"] = rate_single(p, rot, args.steps, args.repeats, 10)
    res["single averaged (store every step)"] = rate_single(p, avg, args.steps, args.repeats, 1)
    nb = max(args.steps // args.batch, 50)
    res[f"batch {args.batch} rotating, per vehicle-step (every 10th)"] = rate_batch(p, rot, args.batch, nb,
                                                                                   args.repeats, 10)
    res[f"batch {args.batch} averaged, per vehicle-step (every 10th)"] = rate_batch(p, avg, args.batch, nb,
                                                                                   args.repeats, 10)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=ROOT)
    interp = float(subprocess.run([sys.executable, "-c", INTERP], env=env, capture_output=True, text=True,
                                  check=True).stdout.split()[-1])
    res["interpreted (NUMBA_DISABLE_JIT=1), rotating"] = interp
    env = dict(os.environ, PYTHONPATH=ROOT)
    starts = [float(subprocess.run([sys.executable, "-c", STARTUP], env=env, capture_output=True, text=True,
                                   check=True).stdout.split()[-1]) for _ in range(3)]
    print(f"{'case':58s} {'steps/s':>12s}")
    for k, v in res.items():
        print(f"{k:58s} {v:12,.0f}")
    single = res["single rotating (store every 10th)"]
    batch = res[f"batch {args.batch} rotating, per vehicle-step (every 10th)"]
    print(f"batch/single per-vehicle ratio (rotating): {batch / single:.2f}")
    print(f"compiled/interpreted ratio (rotating): {single / interp:,.0f}x")
    print(f"fresh process to first step (cached compiled code), median of 3: {statistics.median(starts):.2f} s")


if __name__ == "__main__":
    main()
